// Fig. 1: parameter paths of the four methods on the illustrative task.
#include <algorithm>
#include <limits>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "experiments/experiments.h"
#include "experiments/support.h"

namespace rpgpe {

absl::StatusOr<ExperimentReport> RunTrajectories(JobRunner& runner,
                                                 const ExperimentOptions& options,
                                                 std::ostream& log) {
  const std::string name = "trajectories";
  const int runs = options.runs > 0 ? options.runs : 20;
  ExperimentOutput out(options, name);
  if (absl::Status s = out.Prepare(); !s.ok()) return s;
  const std::vector<Variant>& variants = PaperVariants();
  absl::StatusOr<std::vector<ExperimentJob>> made =
      LqStartJobs(name, options, variants, runs, /*iterations=*/20, /*tau0=*/1.0);
  if (!made.ok()) return made.status();
  const std::vector<ExperimentJob>& jobs = *made;
  absl::StatusOr<std::vector<JobOutcome>> outcomes = RunJobs(runner, jobs, name, log);
  if (!outcomes.ok()) return outcomes.status();

  if (absl::Status s = out.Write(name + ".csv", RunsCsv(name, variants, jobs, *outcomes));
      !s.ok()) {
    return s;
  }
  std::vector<std::vector<double>> final_j(variants.size());
  // Paths of run 0 per variant and start, and the bounds of all of them.
  double eta_lo = -2.0, eta_hi = 0.2, tau_hi = 1.2;
  std::vector<std::string> paths(variants.size());
  for (size_t i = 0; i < jobs.size(); ++i) {
    const ExperimentJob& job = jobs[i];
    const JobOutcome& o = (*outcomes)[i];
    final_j[job.variant].push_back(o.result.test_return);
    if (job.run != 0) continue;
    absl::StrAppend(&paths[job.variant], "# start ", kLqStarts[job.start], "\n");
    auto point = [&](const SearchDistribution& d) {
      absl::StrAppend(&paths[job.variant], Num(d.eta[0]), " ", Num(d.tau[0]), "\n");
      eta_lo = std::min(eta_lo, d.eta[0]);
      eta_hi = std::max(eta_hi, d.eta[0]);
      tau_hi = std::max(tau_hi, d.tau[0]);
    };
    for (const IterationRecord& r : o.records) point(r.before);
    point(o.result.dist);
    paths[job.variant] += "\n\n";
  }
  for (size_t v = 0; v < variants.size(); ++v) {
    if (absl::Status s =
            out.Write(absl::StrCat(name, "-path-", variants[v].method, ".dat"), paths[v]);
        !s.ok()) {
      return s;
    }
  }
  log << "  trajectories: J(eta, tau) on a 51 x 40 grid, " << kGridEpisodes
      << " episodes per point\n";
  absl::StatusOr<Grid> grid =
      WriteLqReturnGrid(out, options, name, eta_lo - 0.1, eta_hi + 0.1, 0.01, tau_hi + 0.1, 51, 40);
  if (!grid.ok()) return grid.status();

  const std::string png = name + ".png";
  std::string script = absl::StrCat(
      "set terminal pngcairo size 1200,1000 noenhanced font 'Sans,11'\nset output '", png, "'\n",
      ContourPreamble("J.dat"),
      "set multiplot layout 2,2 title 'Fig. 1: parameter paths over 20 iterations (lq, N = 10; "
      "background: J(eta, tau))'\n",
      "set xlabel 'eta'\nset ylabel 'tau'\nset xrange [", Num(grid->etas.front()), ":",
      Num(grid->etas.back()), "]\nset yrange [", Num(grid->taus.front()), ":",
      Num(grid->taus.back()),
      "]\nset palette rgb 33,13,10\n"
      // The key names each path's start (its colour), below each panel, off
      // the data.
      "set key below horizontal samplen 2 title 'start (eta_0, tau_0):'\n");
  // The start colours: purple, green, orange (distinct from the palette's
  // red and from each other).
  const char* kStartColours[] = {"#7b3294", "#008837", "#e66101"};
  for (size_t v = 0; v < variants.size(); ++v) {
    absl::StrAppend(&script, "set title '", variants[v].label, "'\n", kGridBackgroundPlot);
    for (int s = 0; s < 3; ++s) {
      absl::StrAppend(&script, ", '", name, "-path-", variants[v].method, ".dat' index ", s,
                      " with linespoints pt 7 ps 0.6 lw 2 lc rgb '", kStartColours[s], "' title '(",
                      kLqStarts[s], ", 1)'");
    }
    script += "\n";
  }
  script += "unset multiplot\n";
  if (absl::Status s = out.Plot(script, {png}); !s.ok()) return s;

  ExperimentReport report;
  report.name = name;
  report.title = "Fig. 1: trajectories on the illustrative task";
  std::string md = absl::StrCat("| method | J(rho_20), mean ± s.e. over 3 starts x ", runs,
                                " runs | \n|---|---|\n");
  for (size_t v = 0; v < variants.size(); ++v) {
    absl::StrAppend(&md, "| ", variants[v].label, " | ", FormatMeanSe(Summarize(final_j[v])),
                    " |\n");
  }
  double best = -std::numeric_limits<double>::infinity();
  for (const auto& row : grid->j) best = std::max(best, *std::max_element(row.begin(), row.end()));
  absl::StrAppend(&md, "\nLargest J on the grid: ", absl::StrFormat("%.3f", best), "\n\n");
  report.claims.push_back(
      Claim("R-PGPE reaches higher J than PGPE within 20 iterations", final_j[2], final_j[0]));
  report.claims.push_back(Claim("R-PGPE_OB reaches higher J than PGPE_OB within 20 iterations",
                                final_j[3], final_j[1]));
  report.claims.push_back(
      Claim("PGPE_OB reaches higher J than PGPE within 20 iterations", final_j[1], final_j[0]));
  DecideClaims(&report.claims);
  absl::StrAppend(&md, ClaimsTable(report.claims),
                  "\nThe paper's Fig. 1 shows one path per start; the figure shows run 0 of each "
                  "start, the table all runs (J from 100 fresh episodes at rho_20).\n\n![",
                  report.title, "](@DIR@", png, ")\n");
  report.markdown = md;
  report.files = out.files();
  return report;
}

}  // namespace rpgpe
