// Figs. 2 and 3: one update of each method from three starts; J and V
// at the updated distribution.
#include <algorithm>
#include <limits>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "experiments/experiments.h"
#include "experiments/support.h"

namespace rpgpe {

namespace {

// The variance probes of phase 2: per step job, V-hat of one batch of
// N = 100 fresh samples at its rho_1 (with the optimal baseline for the _OB
// methods, whose regularizer is the variance of the baselined estimator).
absl::StatusOr<std::vector<ExperimentJob>> VarianceProbes(const std::string& name,
                                                          const ExperimentOptions& options,
                                                          const std::vector<Variant>& variants,
                                                          const std::vector<ExperimentJob>& steps,
                                                          const std::vector<JobOutcome>& stepped) {
  std::vector<ExperimentJob> probes;
  for (size_t i = 0; i < steps.size(); ++i) {
    const ExperimentJob& s = steps[i];
    const SearchDistribution& rho1 = stepped[i].result.dist;
    const bool baseline = variants[s.variant].method.find("-ob") != std::string::npos;
    JobRequest request = LqStartRequest(baseline ? kPgpeOb : kPgpe, /*samples=*/100,
                                        /*iterations=*/1, rho1.eta[0], /*tau0=*/1.0,
                                        /*lambda0=*/1e-6, /*test_episodes=*/0);
    request.initial_tau.reset();
    request.lambda.lambda0.reset();
    request.initial_tau_vector = {rho1.tau[0]};
    absl::StatusOr<ExperimentJob> probe =
        MakeJob(s.variant, s.start, s.run, RunSeed(options.seed, name, s.start, s.run, 1),
                std::move(request), name + " probe");
    if (!probe.ok()) return probe.status();
    probes.push_back(*std::move(probe));
  }
  return probes;
}

// [variant][start][run]
using ByStart = std::vector<std::vector<std::vector<double>>>;

// Fig. 2's data (NAME-arrows.dat: rho_0 -> rho_1 arrows of the first 5 runs)
// and Fig. 3's (NAME-bars.dat: J and V, mean and standard error per start).
absl::Status WriteOneStepData(const std::string& name, const std::vector<Variant>& variants,
                              const std::vector<ExperimentJob>& steps,
                              const std::vector<JobOutcome>& stepped, const ByStart& j,
                              const ByStart& var, ExperimentOutput& out) {
  std::string arrow_dat;
  std::string bars;
  for (size_t v = 0; v < variants.size(); ++v) {
    absl::StrAppend(&arrow_dat, "# ", variants[v].label, "\n");
    absl::StrAppend(&bars, "# ", variants[v].label, "\n# start J se V se\n");
    for (size_t i = 0; i < steps.size(); ++i) {
      const ExperimentJob& s = steps[i];
      if (s.variant != static_cast<int>(v) || s.run >= 5) continue;
      const SearchDistribution& r1 = stepped[i].result.dist;
      absl::StrAppend(&arrow_dat, Num(kLqStarts[s.start]), " 0.5 ",
                      Num(r1.eta[0] - kLqStarts[s.start]), " ", Num(r1.tau[0] - 0.5), "\n");
    }
    arrow_dat += "\n\n";
    for (int start = 0; start < 3; ++start) {
      const MeanSe mj = Summarize(j[v][start]);
      const MeanSe mv = Summarize(var[v][start]);
      absl::StrAppend(&bars, start + 1, " ", Num(mj.mean), " ", Num(mj.se), " ", Num(mv.mean), " ",
                      Num(mv.se), "\n");
    }
    bars += "\n\n";
  }
  if (absl::Status s = out.Write(name + "-arrows.dat", arrow_dat); !s.ok()) return s;
  return out.Write(name + "-bars.dat", bars);
}

// Figs. 2 (the arrows over J(eta, tau)) and 3 (J and V bars, two panels).
std::string OneStepScript(const std::string& name, const std::vector<Variant>& variants, int runs,
                          const std::string& png_arrows, const std::string& png_bars) {
  std::string script = absl::StrCat(
      "set terminal pngcairo size 900,650 noenhanced font 'Sans,11'\nset output '", png_arrows,
      "'\n", ContourPreamble("J.dat"), "set title 'Fig. 2: one update from rho_0 (first 5 of ",
      runs,
      " runs per start; background J(eta, tau))'\nset xlabel 'eta'\nset ylabel 'tau'\n"
      "set xrange [-2:0.3]\nset yrange [0.01:1]\nset palette rgb 33,13,10\nset key outside\n",
      kGridBackgroundPlot);
  for (size_t v = 0; v < variants.size(); ++v) {
    absl::StrAppend(&script, ", '", name, "-arrows.dat' index ", v,
                    " using 1:2:3:4 with vectors head filled lw 2 lc rgb '", ColourOf(variants[v]),
                    "' title '", variants[v].label, "'");
  }
  // Fig. 3's legend goes below the panels, off the data.
  absl::StrAppend(&script,
                  "\nset terminal pngcairo size 1100,500 noenhanced font 'Sans,11'\n"
                  "set output '",
                  png_bars,
                  "'\nunset xrange\nunset yrange\nset key below horizontal\n"
                  "set multiplot layout 1,2 title 'Fig. 3: J(rho_1) and V(rho_1) from 100 fresh "
                  "samples, mean of ",
                  runs,
                  " runs (bars: standard error)'\nset xtics ('(-1.6, 0.5)' 1, '(-0.8, 0.5)' 2, "
                  "'(-0.1, 0.5)' 3)\nset xrange [0.5:3.5]\nset xlabel 'rho_0'\nset grid\n");
  for (int panel = 0; panel < 2; ++panel) {
    absl::StrAppend(&script, "set title '", panel == 0 ? "J(rho_1)" : "V(rho_1)", "'\n",
                    "set ylabel '", panel == 0 ? "J(rho_1)" : "V(rho_1) (log scale)", "'\n",
                    panel == 1 ? "set logscale y\n" : "", "plot ");
    for (size_t v = 0; v < variants.size(); ++v) {
      absl::StrAppend(&script, v ? ", " : "", "'", name, "-bars.dat' index ", v, " using ($1+",
                      Num(-0.15 + 0.1 * v), "):", panel == 0 ? "2:3" : "4:5",
                      " with yerrorbars pt 7 lw 2 lc rgb '", ColourOf(variants[v]), "' title '",
                      variants[v].label, "'");
    }
    script += "\n";
  }
  script += "unset multiplot\n";
  return script;
}

// The paper's claims at each start (variants in PaperVariants' order:
// PGPE, PGPE_OB, R-PGPE, R-PGPE_OB), decided as one family.
std::vector<ClaimResult> OneStepClaims(const ByStart& j, const ByStart& var) {
  std::vector<ClaimResult> claims;
  for (int start = 0; start < 3; ++start) {
    const std::string at = absl::StrCat(" at rho_0 = (", kLqStarts[start], ", 0.5)");
    claims.push_back(Claim("J(rho_1): R-PGPE_OB > PGPE_OB" + at, j[3][start], j[1][start]));
    claims.push_back(Claim("J(rho_1): R-PGPE > PGPE" + at, j[2][start], j[0][start]));
    claims.push_back(Claim("V(rho_1): R-PGPE_OB < PGPE_OB" + at, var[1][start], var[3][start]));
    claims.push_back(Claim("V(rho_1): R-PGPE < PGPE" + at, var[0][start], var[2][start]));
  }
  DecideClaims(&claims);
  return claims;
}

}  // namespace

absl::StatusOr<ExperimentReport> RunOneStep(JobRunner& runner, const ExperimentOptions& options,
                                            std::ostream& log) {
  const std::string name = "one-step";
  const int runs = options.runs > 0 ? options.runs : 100;
  ExperimentOutput out(options, name);
  if (absl::Status s = out.Prepare(); !s.ok()) return s;
  const std::vector<Variant>& variants = PaperVariants();

  // Phase 1: one update with N = 10; J(rho_1) from 100 fresh test episodes.
  absl::StatusOr<std::vector<ExperimentJob>> made =
      LqStartJobs(name, options, variants, runs, /*iterations=*/1, /*tau0=*/0.5);
  if (!made.ok()) return made.status();
  const std::vector<ExperimentJob>& steps = *made;
  absl::StatusOr<std::vector<JobOutcome>> stepped = RunJobs(runner, steps, name, log);
  if (!stepped.ok()) return stepped.status();

  // Phase 2: V(rho_1) from 100 fresh samples at rho_1.
  absl::StatusOr<std::vector<ExperimentJob>> probes =
      VarianceProbes(name, options, variants, steps, *stepped);
  if (!probes.ok()) return probes.status();
  absl::StatusOr<std::vector<JobOutcome>> probed =
      RunJobs(runner, *probes, name + "-variance", log);
  if (!probed.ok()) return probed.status();

  ByStart j(variants.size(), std::vector<std::vector<double>>(3, std::vector<double>(runs)));
  ByStart var = j;
  std::vector<double> v1_hat(steps.size());
  for (size_t i = 0; i < steps.size(); ++i) {
    const ExperimentJob& s = steps[i];
    v1_hat[i] = (*probed)[i].records.at(0).v_hat;
    j[s.variant][s.start][s.run] = (*stepped)[i].result.test_return;
    var[s.variant][s.start][s.run] = v1_hat[i];
  }
  if (absl::Status s = out.Write(name + ".csv", RunsCsv(name, variants, steps, *stepped, v1_hat));
      !s.ok()) {
    return s;
  }
  if (absl::Status s = WriteOneStepData(name, variants, steps, *stepped, j, var, out); !s.ok()) {
    return s;
  }
  log << "  one-step: J(eta, tau) grid for the arrows\n";
  absl::StatusOr<Grid> grid = WriteLqReturnGrid(out, options, name, -2.0, 0.3, 0.01, 1.0, 47, 34);
  if (!grid.ok()) return grid.status();
  const std::string png_arrows = name + "-arrows.png";
  const std::string png_bars = name + ".png";
  if (absl::Status s = out.Plot(OneStepScript(name, variants, runs, png_arrows, png_bars),
                                {png_arrows, png_bars});
      !s.ok()) {
    return s;
  }

  ExperimentReport report;
  report.name = name;
  report.title = "Figs. 2 and 3: one update from three starts";
  std::string md =
      absl::StrCat("| rho_0 | method | J(rho_1) | V(rho_1) | runs |\n|---|---|---|---|---|\n");
  for (int start = 0; start < 3; ++start) {
    for (size_t v = 0; v < variants.size(); ++v) {
      absl::StrAppend(&md, "| (", kLqStarts[start], ", 0.5) | ", variants[v].label, " | ",
                      FormatMeanSe(Summarize(j[v][start])), " | ",
                      FormatMeanSe(Summarize(var[v][start]), 2), " | ", runs, " |\n");
    }
  }
  report.claims = OneStepClaims(j, var);
  absl::StrAppend(&md, "\n", ClaimsTable(report.claims),
                  "\n(For the V claims the measured difference is V(non-regularized) - "
                  "V(regularized).)\n\n![Fig. 2](@DIR@",
                  png_arrows, ")\n\n![Fig. 3](@DIR@", png_bars, ")\n");
  report.markdown = md;
  report.files = out.files();
  return report;
}

}  // namespace rpgpe
