#include "experiments/curves.h"

#include <map>
#include <string>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/optimizer.h"

namespace rpgpe {

JobRequest CurvesRequest(std::string env, int samples, double lambda0) {
  JobRequest r;
  r.env.name = std::move(env);
  r.samples = samples;
  r.iterations = 50;
  r.lambda.lambda0 = lambda0;
  r.test_episodes = 100;
  r.test_interval = 1;
  return r;
}

std::vector<std::pair<std::string, std::string>> PaperLearningCurveClaims() {
  return {{kRPgpe.label, kPgpe.label},
          {kRPgpeOb.label, kPgpeOb.label},
          {kPgpeOb.label, kPgpe.label},
          {kRPgpeOb.label, kPgpe.label},
          {kRPgpeOb.label, kRPgpe.label}};
}

namespace {

// Variant v's request for one run: the base with the variant's overrides
// (and options.lambda0 when given); the seed is set by MakeJob.
JobRequest VariantRequest(const CurvesConfig& config, const Variant& variant,
                          const ExperimentOptions& options) {
  JobRequest request = config.base;
  if (options.lambda0 > 0) request.lambda.lambda0 = (options.lambda0);
  request.method = (variant.method);
  request.variance_gradient = (variant.variance_gradient);
  if (!variant.sampling.empty()) request.sampling = variant.sampling;
  if (!variant.fitness_shaping.empty()) request.fitness_shaping = variant.fitness_shaping;
  if (!variant.step.empty()) request.step.kind = variant.step;
  if (const double scale = variant.lambda_scale; scale != 1.0) {
    const LambdaSchedule defaults;
    request.lambda.lambda0 = scale * request.lambda.lambda0.value_or(defaults.lambda0);
    request.lambda.min = scale * request.lambda.min.value_or(defaults.min);
    request.lambda.max = scale * request.lambda.max.value_or(defaults.max);
  }
  return request;
}

// Every variant's `runs` runs, variant by variant.
absl::StatusOr<std::vector<ExperimentJob>> CurvesJobs(const CurvesConfig& config,
                                                      const ExperimentOptions& options, int runs) {
  const std::string& seed_name = config.seed_name.empty() ? config.name : config.seed_name;
  std::vector<ExperimentJob> jobs;
  for (int v = 0; v < static_cast<int>(config.variants.size()); ++v) {
    for (int run = 0; run < runs; ++run) {
      absl::StatusOr<ExperimentJob> job =
          MakeJob(v, 0, run, RunSeed(options.seed, seed_name, config.seed_stream, run, 0),
                  VariantRequest(config, config.variants[v], options), config.name);
      if (!job.ok()) return job.status();
      jobs.push_back(*std::move(job));
    }
  }
  return jobs;
}

// The test returns of every run, by variant.
struct CurveSamples {
  // test[v][k]: the runs' J at iteration k (k = iterations: final);
  // seconds[v][k]: each of those runs' wall time before iteration k (the sum
  // of records 0..k-1).
  std::vector<std::vector<std::vector<double>>> test, seconds;
  std::vector<std::vector<double>> final_return;  // [v][run]
};

CurveSamples CollectCurveSamples(const CurvesConfig& config, int runs, int iterations,
                                 const std::vector<ExperimentJob>& jobs,
                                 const std::vector<JobOutcome>& outcomes) {
  CurveSamples c;
  c.test.assign(config.variants.size(), std::vector<std::vector<double>>(iterations + 1));
  c.seconds = c.test;
  c.final_return.assign(config.variants.size(), std::vector<double>(runs));
  for (size_t i = 0; i < jobs.size(); ++i) {
    const ExperimentJob& job = jobs[i];
    const JobOutcome& outcome = outcomes[i];
    double elapsed = 0.0;
    for (const IterationRecord& r : outcome.records) {
      if (r.test_return) {
        c.test[job.variant][r.iteration].push_back(*r.test_return);
        c.seconds[job.variant][r.iteration].push_back(elapsed);
      }
      elapsed += r.seconds;
    }
    c.test[job.variant][iterations].push_back(outcome.result.test_return);
    c.seconds[job.variant][iterations].push_back(elapsed);
    c.final_return[job.variant][job.run] = outcome.result.test_return;
  }
  return c;
}

// The curves (NAME-curves.dat for gnuplot, NAME-curves.csv): per variant,
// per iteration k with a test return, the iteration, the training episodes
// so far (k N), the mean and standard error over runs, the runs, and with
// --x-axis seconds the runs' mean wall time so far (only then: it differs
// from run to run of the command).
absl::Status WriteCurves(const CurvesConfig& config, const ExperimentOptions& options,
                         const CurveSamples& c, ExperimentOutput& out) {
  const int iterations = config.base.iterations.value_or(0);
  const int samples = config.base.samples.value_or(0);
  const bool seconds_axis = options.x_axis == "seconds";
  std::string dat;
  std::string curves_csv =
      absl::StrCat("variant,iteration,episodes,test_return_mean,test_return_se,runs",
                   seconds_axis ? ",seconds_mean" : "", "\n");
  for (size_t v = 0; v < config.variants.size(); ++v) {
    absl::StrAppend(&dat, "# ", config.variants[v].label, "\n# iteration episodes mean se n",
                    seconds_axis ? " seconds" : "", "\n");
    for (int k = 0; k <= iterations; ++k) {
      if (c.test[v][k].empty()) continue;
      const MeanSe m = Summarize(c.test[v][k]);
      const int64_t episodes = static_cast<int64_t>(k) * samples;
      absl::StrAppend(&dat, k, " ", episodes, " ", Num(m.mean), " ", Num(m.se), " ", m.n);
      absl::StrAppend(&curves_csv, "\"", config.variants[v].label, "\",", k, ",", episodes, ",",
                      Num(m.mean), ",", Num(m.se), ",", m.n);
      if (seconds_axis) {
        const std::string sec = Num(Summarize(c.seconds[v][k]).mean);
        absl::StrAppend(&dat, " ", sec);
        absl::StrAppend(&curves_csv, ",", sec);
      }
      dat += "\n";
      curves_csv += "\n";
    }
    dat += "\n\n";
  }
  if (absl::Status s = out.Write(config.name + "-curves.dat", dat); !s.ok()) return s;
  return out.Write(config.name + "-curves.csv", curves_csv);
}

// The figure's gnuplot script: each variant a band of mean -+ one standard
// error (transparent), then its mean as a line on top (the exact-grad-V
// variants dashed).
std::string CurvesScript(const CurvesConfig& config, const ExperimentOptions& options, int runs,
                         const std::string& png) {
  const int samples = config.base.samples.value_or(0);
  const int x_column = options.x_axis == "iterations" ? 1 : options.x_axis == "episodes" ? 2 : 6;
  const std::string x_label =
      options.x_axis == "iterations" ? "iteration"
      : options.x_axis == "episodes"
          ? absl::StrCat("training episodes (N = ", samples, " per iteration)")
          : "wall-clock seconds of the job (mean over runs; not reproducible)";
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
  return script;
}

// The claims on the final test returns (final_return[v][run]): the
// config's claims and comparisons, and exact vs paper grad V when both
// forms ran; decided as one family.
std::vector<ClaimResult> CurvesClaims(const CurvesConfig& config,
                                      const std::vector<std::vector<double>>& final_return) {
  std::map<std::string, int> index;
  for (size_t v = 0; v < config.variants.size(); ++v) index[config.variants[v].label] = v;
  std::vector<ClaimResult> claims;
  auto F = [&](const Variant& v) { return final_return[index.at(v.label)]; };
  for (const auto& [better, worse] : config.claims) {
    claims.push_back(Claim(absl::StrCat(better, " outperforms ", worse),
                           final_return[index.at(better)], final_return[index.at(worse)]));
  }
  for (const auto& [a, b] : config.comparisons) {
    claims.push_back(HeadToHead(a, final_return[index.at(a)], b, final_return[index.at(b)]));
  }
  if (config.exact_vs_paper && index.count(kRPgpeExact.label) && index.count(kRPgpe.label)) {
    claims.push_back(ExactVsPaper("R-PGPE", F(kRPgpeExact), F(kRPgpe)));
  }
  if (config.exact_vs_paper && index.count(kRPgpeObExact.label) && index.count(kRPgpeOb.label)) {
    claims.push_back(ExactVsPaper("R-PGPE_OB", F(kRPgpeObExact), F(kRPgpeOb)));
  }
  DecideClaims(&claims);
  return claims;
}

}  // namespace

absl::StatusOr<ExperimentReport> RunCurves(const CurvesConfig& config, JobRunner& runner,
                                           const ExperimentOptions& options, std::ostream& log) {
  const int runs = config.runs > 0    ? config.runs
                   : options.runs > 0 ? options.runs
                                      : config.default_runs;
  ExperimentOutput out(options, config.name);
  if (absl::Status s = out.Prepare(); !s.ok()) return s;
  absl::StatusOr<std::vector<ExperimentJob>> jobs = CurvesJobs(config, options, runs);
  if (!jobs.ok()) return jobs.status();
  absl::StatusOr<std::vector<JobOutcome>> outcomes = RunJobs(runner, *jobs, config.name, log);
  if (!outcomes.ok()) return outcomes.status();

  if (absl::Status s =
          out.Write(config.name + ".csv", RunsCsv(config.name, config.variants, *jobs, *outcomes));
      !s.ok()) {
    return s;
  }
  const CurveSamples samples =
      CollectCurveSamples(config, runs, config.base.iterations.value_or(0), *jobs, *outcomes);
  if (absl::Status s = WriteCurves(config, options, samples, out); !s.ok()) return s;
  const std::string png = config.name + ".png";
  if (absl::Status s = out.Plot(CurvesScript(config, options, runs, png), {png}); !s.ok()) {
    return s;
  }

  // Summary and claims.
  ExperimentReport report;
  report.name = config.name;
  report.title = config.title;
  std::string md = config.table_note.empty() ? "" : config.table_note + "\n\n";
  absl::StrAppend(&md, "| method | final test return (mean ± s.e.) | runs |\n|---|---|---|\n");
  for (size_t v = 0; v < config.variants.size(); ++v) {
    absl::StrAppend(&md, "| ", config.variants[v].label, " | ",
                    FormatMeanSe(Summarize(samples.final_return[v])), " | ", runs, " |\n");
  }
  report.claims = CurvesClaims(config, samples.final_return);
  absl::StrAppend(&md, "\n", ClaimsTable(report.claims), "\n", config.paper_claims_note, "\n![",
                  config.title, "](@DIR@", png, ")\n");
  if (config.extra) {
    if (absl::Status s = config.extra(*jobs, *outcomes, out, &md); !s.ok()) return s;
  }
  report.markdown = md;
  report.files = out.files();
  return report;
}

}  // namespace rpgpe
