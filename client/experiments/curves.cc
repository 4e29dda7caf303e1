#include "client/experiments/curves.h"

#include <map>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/optimizer.h"

namespace rpgpe {

std::vector<std::pair<std::string, std::string>> PaperLearningCurveClaims() {
  return {{kRPgpe.label, kPgpe.label},
          {kRPgpeOb.label, kPgpeOb.label},
          {kPgpeOb.label, kPgpe.label},
          {kRPgpeOb.label, kPgpe.label},
          {kRPgpeOb.label, kRPgpe.label}};
}

absl::StatusOr<ExperimentReport> RunCurves(const CurvesConfig& config, JobRunner& runner,
                                           const ExperimentOptions& options, std::ostream& log) {
  const int runs = config.runs > 0    ? config.runs
                   : options.runs > 0 ? options.runs
                                      : config.default_runs;
  const std::string& seed_name = config.seed_name.empty() ? config.name : config.seed_name;
  ExperimentOutput out(options, config.name);
  if (absl::Status s = out.Prepare(); !s.ok()) return s;

  std::vector<ExperimentJob> jobs;
  for (int v = 0; v < static_cast<int>(config.variants.size()); ++v) {
    for (int run = 0; run < runs; ++run) {
      JobRequest request = config.base;
      if (options.lambda0 > 0) request.lambda.lambda0 = (options.lambda0);
      request.method = (config.variants[v].method);
      request.variance_gradient = (config.variants[v].variance_gradient);
      if (!config.variants[v].sampling.empty()) request.sampling = config.variants[v].sampling;
      if (!config.variants[v].fitness_shaping.empty()) {
        request.fitness_shaping = config.variants[v].fitness_shaping;
      }
      if (!config.variants[v].step.empty()) request.step.kind = config.variants[v].step;
      if (const double scale = config.variants[v].lambda_scale; scale != 1.0) {
        const LambdaSchedule defaults;
        request.lambda.lambda0 = scale * request.lambda.lambda0.value_or(defaults.lambda0);
        request.lambda.min = scale * request.lambda.min.value_or(defaults.min);
        request.lambda.max = scale * request.lambda.max.value_or(defaults.max);
      }
      ExperimentJob job{
          v, 0, run, RunSeed(options.seed, seed_name, config.seed_stream, run, 0), {}};
      request.seed = (job.seed);
      absl::StatusOr<JobSpec> spec = ToSpec(request, config.name);
      if (!spec.ok()) return spec.status();
      job.spec = *spec;
      jobs.push_back(std::move(job));
    }
  }
  absl::StatusOr<std::vector<JobOutcome>> outcomes = RunJobs(runner, jobs, config.name, log);
  if (!outcomes.ok()) return outcomes.status();

  const int iterations = config.base.iterations.value_or(0);
  const int samples = config.base.samples.value_or(0);
  const bool seconds_axis = options.x_axis == "seconds";
  std::string csv = absl::StrCat(kCsvHeader, "\n");
  // test[v][k][run]: J at iteration k (k = iterations: final); seconds[v][k]:
  // each run's wall time before iteration k (the sum of records 0..k-1).
  std::vector<std::vector<std::vector<double>>> test(
      config.variants.size(), std::vector<std::vector<double>>(iterations + 1));
  auto seconds = test;
  std::vector<std::vector<double>> final_return(config.variants.size(), std::vector<double>(runs));
  for (size_t i = 0; i < jobs.size(); ++i) {
    const ExperimentJob& job = jobs[i];
    const JobOutcome& outcome = (*outcomes)[i];
    AppendCsvRows(config.name, config.variants[job.variant], job, outcome, &csv);
    double elapsed = 0.0;
    for (const IterationRecord& r : outcome.records) {
      if (r.test_return) {
        test[job.variant][r.iteration].push_back(*r.test_return);
        seconds[job.variant][r.iteration].push_back(elapsed);
      }
      elapsed += r.seconds;
    }
    test[job.variant][iterations].push_back(outcome.result.test_return);
    seconds[job.variant][iterations].push_back(elapsed);
    final_return[job.variant][job.run] = outcome.result.test_return;
  }
  if (absl::Status s = out.Write(config.name + ".csv", csv); !s.ok()) return s;

  // The curves: per variant, per iteration k with a test return, the
  // iteration, the training episodes so far (k N), the mean and standard
  // error over runs, the runs, and with --x-axis seconds the runs' mean wall
  // time so far (only then: it differs from run to run of the command).
  std::string dat;
  std::string curves_csv =
      absl::StrCat("variant,iteration,episodes,test_return_mean,test_return_se,runs",
                   seconds_axis ? ",seconds_mean" : "", "\n");
  for (size_t v = 0; v < config.variants.size(); ++v) {
    absl::StrAppend(&dat, "# ", config.variants[v].label, "\n# iteration episodes mean se n",
                    seconds_axis ? " seconds" : "", "\n");
    for (int k = 0; k <= iterations; ++k) {
      if (test[v][k].empty()) continue;
      const MeanSe m = Summarize(test[v][k]);
      const int64_t episodes = static_cast<int64_t>(k) * samples;
      absl::StrAppend(&dat, k, " ", episodes, " ", Num(m.mean), " ", Num(m.se), " ", m.n);
      absl::StrAppend(&curves_csv, "\"", config.variants[v].label, "\",", k, ",", episodes, ",",
                      Num(m.mean), ",", Num(m.se), ",", m.n);
      if (seconds_axis) {
        const std::string sec = Num(Summarize(seconds[v][k]).mean);
        absl::StrAppend(&dat, " ", sec);
        absl::StrAppend(&curves_csv, ",", sec);
      }
      dat += "\n";
      curves_csv += "\n";
    }
    dat += "\n\n";
  }
  if (absl::Status s = out.Write(config.name + "-curves.dat", dat); !s.ok()) return s;
  if (absl::Status s = out.Write(config.name + "-curves.csv", curves_csv); !s.ok()) return s;

  // Each variant: a band of mean -+ one standard error (transparent), then
  // its mean as a line on top (the exact-grad-V variants dashed).
  const int x_column = options.x_axis == "iterations" ? 1 : options.x_axis == "episodes" ? 2 : 6;
  const std::string x_label =
      options.x_axis == "iterations" ? "iteration"
      : options.x_axis == "episodes"
          ? absl::StrCat("training episodes (N = ", samples, " per iteration)")
          : "wall-clock seconds of the job (mean over runs; not reproducible)";
  const std::string png = config.name + ".png";
  // The paper's experiments (up to 6 variants) keep their figure; more
  // variants get a wider figure with the key in two columns.
  const bool many = config.variants.size() > 6;
  std::string script = absl::StrCat(
      "set terminal pngcairo size ", many ? "1000,650" : "900,600",
      " noenhanced font 'Sans,11'\nset output '", png, "'\n", "set title '", config.title,
      " (mean of ", runs, " runs, shaded: mean ± 1 standard error)'\n", "set xlabel '", x_label,
      "'\nset ylabel 'test return'\nset key below horizontal", many ? " maxcols 2" : "",
      "\nset grid\n", "set style fill transparent solid 0.18 noborder\n");
  script += "plot ";
  for (size_t v = 0; v < config.variants.size(); ++v) {
    const Variant& variant = config.variants[v];
    absl::StrAppend(&script, v ? ", \\\n     " : "", "'", config.name, "-curves.dat' index ", v,
                    " using ", x_column, ":($3-$4):($3+$4) with filledcurves lc rgb '",
                    ColourOf(variant), "' notitle");
  }
  for (size_t v = 0; v < config.variants.size(); ++v) {
    const Variant& variant = config.variants[v];
    absl::StrAppend(&script, ", \\\n     '", config.name, "-curves.dat' index ", v, " using ",
                    x_column, ":3 with lines title '", variant.label, "' lw 2 lc rgb '",
                    ColourOf(variant), "'",
                    variant.dash > 0                       ? absl::StrCat(" dt ", variant.dash)
                    : variant.variance_gradient == "exact" ? std::string(" dt 2")
                                                           : std::string());
  }
  script += "\n";
  if (absl::Status s = out.Plot(script, {png}); !s.ok()) return s;

  // Summary and claims.
  std::map<std::string, int> index;
  for (size_t v = 0; v < config.variants.size(); ++v) index[config.variants[v].label] = v;
  ExperimentReport report;
  report.name = config.name;
  report.title = config.title;
  std::string md = config.table_note.empty() ? "" : config.table_note + "\n\n";
  absl::StrAppend(&md, "| method | final test return (mean ± s.e.) | runs |\n|---|---|---|\n");
  for (size_t v = 0; v < config.variants.size(); ++v) {
    absl::StrAppend(&md, "| ", config.variants[v].label, " | ",
                    FormatMeanSe(Summarize(final_return[v])), " | ", runs, " |\n");
  }
  auto F = [&](const Variant& v) { return final_return[index.at(v.label)]; };
  for (const auto& [better, worse] : config.claims) {
    report.claims.push_back(Claim(absl::StrCat(better, " outperforms ", worse),
                                  final_return[index.at(better)], final_return[index.at(worse)]));
  }
  for (const auto& [a, b] : config.comparisons) {
    report.claims.push_back(HeadToHead(a, final_return[index.at(a)], b, final_return[index.at(b)]));
  }
  if (config.exact_vs_paper && index.count(kRPgpeExact.label) && index.count(kRPgpe.label)) {
    report.claims.push_back(ExactVsPaper("R-PGPE", F(kRPgpeExact), F(kRPgpe)));
  }
  if (config.exact_vs_paper && index.count(kRPgpeObExact.label) && index.count(kRPgpeOb.label)) {
    report.claims.push_back(ExactVsPaper("R-PGPE_OB", F(kRPgpeObExact), F(kRPgpeOb)));
  }
  DecideClaims(&report.claims);
  absl::StrAppend(&md, "\n", ClaimsTable(report.claims), "\n", config.paper_claims_note, "\n![",
                  config.title, "](@DIR@", png, ")\n");
  if (config.extra) {
    if (absl::Status s = config.extra(jobs, *outcomes, out, &md); !s.ok()) return s;
  }
  report.markdown = md;
  report.files = out.files();
  return report;
}

}  // namespace rpgpe
