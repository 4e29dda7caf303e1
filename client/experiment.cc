#include "client/experiment.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <ostream>
#include <sstream>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_replace.h"
#include "client/brush_painting.h"
#include "client/builtin_shapes.h"
#include "client/plot.h"
#include "common/brush/shape.h"
#include "common/environment.h"
#include "common/environments/brush.h"
#include "common/rollout_backend.h"
#include "proto/convert.h"

namespace rpgpe {
namespace {

// ------------------------------------------------------------ statistics

std::string FormatMeanSe(const MeanSe& m, int digits = 3) {
  return absl::StrFormat("%.*f ± %.*f", digits, m.mean, digits, m.se);
}

// ------------------------------------------------------------ job building

struct Variant {
  std::string label;              // as in the paper: "PGPE", "R-PGPE_OB", ...
  std::string method;             // job spec name
  std::string variance_gradient;  // "paper" or "exact"
};

const Variant kPgpe{"PGPE", "pgpe", "paper"};
const Variant kPgpeOb{"PGPE_OB", "pgpe-ob", "paper"};
const Variant kRPgpe{"R-PGPE", "r-pgpe", "paper"};
const Variant kRPgpeOb{"R-PGPE_OB", "r-pgpe-ob", "paper"};
const Variant kRPgpeExact{"R-PGPE (exact grad V)", "r-pgpe", "exact"};
const Variant kRPgpeObExact{"R-PGPE_OB (exact grad V)", "r-pgpe-ob", "exact"};

const std::vector<Variant>& PaperVariants() {
  static const auto* v = new std::vector<Variant>{kPgpe, kPgpeOb, kRPgpe, kRPgpeOb};
  return *v;
}
const std::vector<Variant>& VariantsWithExact() {
  static const auto* v =
      new std::vector<Variant>{kPgpe, kPgpeOb, kRPgpe, kRPgpeOb, kRPgpeExact, kRPgpeObExact};
  return *v;
}

// The paper's colours: PGPE green, PGPE_OB blue, R-PGPE black, R-PGPE_OB
// red (the exact-grad-V variants are drawn dashed in their method's colour).
std::string ColourOf(const Variant& v) {
  if (v.method == "pgpe") return "#2ca02c";
  if (v.method == "pgpe-ob") return "#1f77b4";
  if (v.method == "r-pgpe") return "#000000";
  return "#d62728";
}

uint64_t SplitMix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

// The seed of run `run` from start `start` of `experiment`; `tag` separates
// a run's training job (0) from its probe jobs (1, ...). Shared by every
// method. Below 2^53 so JSON readers keep it exact.
uint64_t RunSeed(uint64_t base, const std::string& experiment, int start, int run, int tag) {
  uint64_t h = SplitMix64(base);
  for (char c : experiment) h = SplitMix64(h ^ static_cast<unsigned char>(c));
  h = SplitMix64(h ^ static_cast<uint64_t>(start));
  h = SplitMix64(h ^ static_cast<uint64_t>(run));
  h = SplitMix64(h ^ static_cast<uint64_t>(tag));
  return (h & ((uint64_t{1} << 53) - 1)) | 1;
}

struct ExperimentJob {
  int variant = 0;
  int start = 0;
  int run = 0;
  uint64_t seed = 0;
  JobSpec spec;
};

absl::StatusOr<JobSpec> ToSpec(const v1::JobSpec& proto, const std::string& what) {
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(JobRequestFromProto(proto));
  if (!spec.ok()) {
    return absl::InternalError(
        absl::StrCat("experiment job ", what, ": ", spec.status().message()));
  }
  return spec;
}

// ------------------------------------------------------------ output

class ExperimentOutput {
 public:
  ExperimentOutput(const ExperimentOptions& options, std::string name)
      : options_(options), name_(std::move(name)), dir_(options.out_dir + "/" + name_) {}

  absl::Status Prepare() {
    std::error_code ec;
    std::filesystem::create_directories(dir_, ec);
    if (ec) {
      return absl::InvalidArgumentError(
          absl::StrCat("--out: cannot create '", dir_, "': ", ec.message()));
    }
    return absl::OkStatus();
  }

  const std::string& dir() const { return dir_; }

  // Writes `text` to dir/file and remembers it.
  absl::Status Write(const std::string& file, const std::string& text) {
    std::ofstream out(dir_ + "/" + file, std::ios::trunc);
    out << text;
    out.close();
    if (!out) return absl::DataLossError(absl::StrCat("cannot write ", dir_, "/", file));
    files_.push_back(name_ + "/" + file);
    return absl::OkStatus();
  }

  // Writes the gnuplot script and, when plotting, runs it; `pngs` are the
  // images it draws.
  absl::Status Plot(const std::string& script, const std::vector<std::string>& pngs) {
    const std::string file = name_ + ".gp";
    if (absl::Status s = Write(file, script); !s.ok()) return s;
    if (!options_.plot) return absl::OkStatus();
    if (absl::Status s = RunGnuplot(options_.gnuplot, dir_, file); !s.ok()) return s;
    for (const std::string& png : pngs) {
      std::error_code ec;
      if (std::filesystem::file_size(dir_ + "/" + png, ec) == 0 || ec) {
        return absl::InternalError(absl::StrCat("gnuplot did not draw ", dir_, "/", png));
      }
      files_.push_back(name_ + "/" + png);
    }
    return absl::OkStatus();
  }

  // Records a file written by someone else into dir().
  void Add(const std::string& file) { files_.push_back(name_ + "/" + file); }

  std::vector<std::string> files() const { return files_; }

 private:
  const ExperimentOptions& options_;
  const std::string name_;
  const std::string dir_;
  std::vector<std::string> files_;
};

std::string Num(double x) {
  if (!std::isfinite(x)) return "";
  return absl::StrFormat("%.17g", x);
}

// Appends the CSV rows of one job: one per iteration, then a final row at
// iteration K holding the final test return and rho_K.
void AppendCsvRows(const std::string& experiment, const Variant& variant, const ExperimentJob& job,
                   const JobOutcome& outcome, std::string* csv, double final_v_hat = NAN) {
  auto row = [&](int64_t iteration, double mean_return, std::optional<double> test_return,
                 double lambda, double v_hat, double baseline, const SearchDistribution& dist) {
    absl::StrAppend(
        csv, experiment, ",\"", variant.label, "\",", variant.method, ",",
        variant.variance_gradient, ",", job.start, ",", job.run, ",", job.seed, ",", iteration, ",",
        Num(mean_return), ",", test_return ? Num(*test_return) : std::string(), ",", Num(lambda),
        ",", Num(v_hat), ",", Num(baseline), ",", dist.eta.size() > 0 ? Num(dist.eta[0]) : "", ",",
        dist.tau.size() > 0 ? Num(dist.tau[0]) : "", "\n");
  };
  for (const IterationRecord& r : outcome.records) {
    row(r.iteration, r.mean_return, r.test_return, r.lambda, r.v_hat, r.baseline, r.before);
  }
  row(static_cast<int64_t>(outcome.records.size()), NAN, outcome.result.test_return, NAN,
      final_v_hat, NAN, outcome.result.dist);
}

// Shows "name: done/total jobs" on `log`, rewriting one line on a terminal
// and printing every ~10% otherwise.
ProgressCallback Progress(std::ostream& log, const std::string& what) {
  const bool tty = isatty(STDERR_FILENO) != 0;
  auto last_tenth = std::make_shared<int>(-1);
  return [&log, what, tty, last_tenth](int done, int total) {
    if (tty) {
      log << "\r  " << what << ": " << done << "/" << total << " jobs done" << std::flush;
      if (done == total) log << "\n";
      return;
    }
    const int tenth = total > 0 ? done * 10 / total : 10;
    if (tenth != *last_tenth || done == total) {
      *last_tenth = tenth;
      log << "  " << what << ": " << done << "/" << total << " jobs done" << std::endl;
    }
  };
}

absl::StatusOr<std::vector<JobOutcome>> RunJobs(JobRunner& runner,
                                                const std::vector<ExperimentJob>& jobs,
                                                const std::string& label, std::ostream& log) {
  std::vector<JobSpec> specs;
  specs.reserve(jobs.size());
  for (const ExperimentJob& job : jobs) specs.push_back(job.spec);
  absl::StatusOr<std::vector<JobOutcome>> outcomes =
      runner.RunAll(specs, label, Progress(log, label));
  if (!outcomes.ok()) return outcomes.status();
  for (size_t i = 0; i < outcomes->size(); ++i) {
    if (!(*outcomes)[i].status.ok()) {
      return absl::AbortedError(absl::StrCat(label, " job ", i, " (start ", jobs[i].start, ", run ",
                                             jobs[i].run, "): ", (*outcomes)[i].status.message()));
    }
  }
  return outcomes;
}

std::string ClaimsTable(const std::vector<ClaimResult>& claims) {
  std::string md =
      "| claim of the paper | measured (paired mean difference ± s.e.) | verdict |\n"
      "|---|---|---|\n";
  for (const ClaimResult& c : claims) {
    absl::StrAppend(&md, "| ", c.claim, " | ", c.measured, " | ", c.verdict, " |\n");
  }
  return md;
}

ClaimResult Claim(std::string text, const std::vector<double>& a, const std::vector<double>& b) {
  std::vector<double> d(a.size());
  for (size_t i = 0; i < a.size(); ++i) d[i] = a[i] - b[i];
  const MeanSe m = Summarize(d);
  return ClaimResult{std::move(text),
                     absl::StrFormat("%+.4g ± %.4g (%d paired runs)", m.mean, m.se, m.n),
                     PairedVerdict(a, b)};
}

// "exact grad V vs the paper's form": whether it changes the outcome.
ClaimResult ExactVsPaper(const std::string& label, const std::vector<double>& exact,
                         const std::vector<double>& paper) {
  std::vector<double> d(exact.size());
  for (size_t i = 0; i < exact.size(); ++i) d[i] = exact[i] - paper[i];
  const MeanSe m = Summarize(d);
  std::string verdict;
  if (m.n < 2) {
    verdict = "inconclusive (fewer than 2 runs)";
  } else if (std::abs(m.mean) <= 2 * m.se || (m.mean == 0 && m.se == 0)) {
    verdict = absl::StrCat("no detectable change at ", m.n, " runs");
  } else {
    verdict = m.mean > 0 ? "exact form is better" : "exact form is worse";
  }
  return ClaimResult{absl::StrCat("(ours) ", label, ": exact grad V vs the paper's form"),
                     absl::StrFormat("%+.4g ± %.4g (%d paired runs)", m.mean, m.se, m.n), verdict};
}

// ------------------------------------------------------------ J(eta, tau) grid

struct Grid {
  std::vector<double> etas, taus;
  std::vector<std::vector<double>> j;  // [eta index][tau index]
};

// J(eta, tau) of the 1-D lq task, each point from `episodes` test episodes.
absl::StatusOr<Grid> LqReturnGrid(double eta_min, double eta_max, double tau_min, double tau_max,
                                  int eta_points, int tau_points, int episodes, int threads,
                                  uint64_t seed) {
  v1::JobSpec proto;
  proto.mutable_env()->set_name("lq");
  proto.set_seed(seed);
  absl::StatusOr<JobSpec> spec = ToSpec(proto, "J grid");
  if (!spec.ok()) return spec.status();
  InProcessBackend backend(threads);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(*spec, &backend);
  if (!trainer.ok()) return trainer.status();
  Grid grid;
  for (int i = 0; i < eta_points; ++i) {
    grid.etas.push_back(eta_min + (eta_max - eta_min) * i / (eta_points - 1));
  }
  for (int k = 0; k < tau_points; ++k) {
    grid.taus.push_back(tau_min + (tau_max - tau_min) * k / (tau_points - 1));
  }
  grid.j.assign(eta_points, std::vector<double>(tau_points));
  for (int i = 0; i < eta_points; ++i) {
    for (int k = 0; k < tau_points; ++k) {
      SearchDistribution dist;
      dist.eta = Eigen::VectorXd::Constant(1, grid.etas[i]);
      dist.tau = Eigen::VectorXd::Constant(1, grid.taus[k]);
      absl::StatusOr<double> j = (*trainer)->TestReturn(dist, i * tau_points + k, episodes);
      if (!j.ok()) return j.status();
      grid.j[i][k] = *j;
    }
  }
  return grid;
}

std::string GridDat(const Grid& grid) {
  std::string dat = "# eta tau J\n";
  for (size_t i = 0; i < grid.etas.size(); ++i) {
    for (size_t k = 0; k < grid.taus.size(); ++k) {
      absl::StrAppend(&dat, Num(grid.etas[i]), " ", Num(grid.taus[k]), " ", Num(grid.j[i][k]),
                      "\n");
    }
    dat += "\n";
  }
  return dat;
}

// gnuplot lines that turn J.dat into contour lines (contours.dat).
std::string ContourPreamble(const std::string& grid_file) {
  return absl::StrCat(
      "set contour base\nset cntrparam levels 14\nunset surface\nset view map\n"
      "set table 'contours.dat'\nsplot '",
      grid_file, "' using 1:2:3 with lines\nunset table\nunset contour\nset surface\n");
}

// ------------------------------------------------------------ learning curves

struct CurvesConfig {
  std::string name;
  std::string title;
  std::vector<Variant> variants;
  v1::JobSpec base;  // everything but method, variance_gradient and seed
  int default_runs = 20;
  std::string paper_claims_note;
  // Paper claims as (better, worse) variant labels; every pair must be in
  // `variants`.
  std::vector<std::pair<std::string, std::string>> claims;
  // Runs after the curves with every job and outcome; appends to the
  // markdown (e.g. the brush experiment's renderings).
  std::function<absl::Status(const std::vector<ExperimentJob>&, const std::vector<JobOutcome>&,
                             ExperimentOutput&, std::string*)>
      extra;
};

std::vector<std::pair<std::string, std::string>> PaperLearningCurveClaims() {
  return {{kRPgpe.label, kPgpe.label},
          {kRPgpeOb.label, kPgpeOb.label},
          {kPgpeOb.label, kPgpe.label},
          {kRPgpeOb.label, kPgpe.label},
          {kRPgpeOb.label, kRPgpe.label}};
}

// Final test return per variant and run, and the curve data.
absl::StatusOr<ExperimentReport> RunCurves(const CurvesConfig& config, JobRunner& runner,
                                           const ExperimentOptions& options, std::ostream& log) {
  const int runs = options.runs > 0 ? options.runs : config.default_runs;
  ExperimentOutput out(options, config.name);
  if (absl::Status s = out.Prepare(); !s.ok()) return s;

  std::vector<ExperimentJob> jobs;
  for (int v = 0; v < static_cast<int>(config.variants.size()); ++v) {
    for (int run = 0; run < runs; ++run) {
      v1::JobSpec proto = config.base;
      if (options.lambda0 > 0) proto.mutable_lambda()->set_lambda0(options.lambda0);
      proto.set_method(config.variants[v].method);
      proto.set_variance_gradient(config.variants[v].variance_gradient);
      ExperimentJob job{v, 0, run, RunSeed(options.seed, config.name, 0, run, 0), {}};
      proto.set_seed(job.seed);
      absl::StatusOr<JobSpec> spec = ToSpec(proto, config.name);
      if (!spec.ok()) return spec.status();
      job.spec = *spec;
      jobs.push_back(std::move(job));
    }
  }
  absl::StatusOr<std::vector<JobOutcome>> outcomes = RunJobs(runner, jobs, config.name, log);
  if (!outcomes.ok()) return outcomes.status();

  const int iterations = config.base.iterations();
  std::string csv = absl::StrCat(kCsvHeader, "\n");
  // test[v][k][run]: J at iteration k (k = iterations: final).
  std::vector<std::vector<std::vector<double>>> test(
      config.variants.size(), std::vector<std::vector<double>>(iterations + 1));
  std::vector<std::vector<double>> final_return(config.variants.size(), std::vector<double>(runs));
  for (size_t i = 0; i < jobs.size(); ++i) {
    const ExperimentJob& job = jobs[i];
    const JobOutcome& outcome = (*outcomes)[i];
    AppendCsvRows(config.name, config.variants[job.variant], job, outcome, &csv);
    for (const IterationRecord& r : outcome.records) {
      if (r.test_return) test[job.variant][r.iteration].push_back(*r.test_return);
    }
    test[job.variant][iterations].push_back(outcome.result.test_return);
    final_return[job.variant][job.run] = outcome.result.test_return;
  }
  if (absl::Status s = out.Write(config.name + ".csv", csv); !s.ok()) return s;

  std::string dat;
  std::string curves_csv = "variant,iteration,test_return_mean,test_return_se,runs\n";
  for (size_t v = 0; v < config.variants.size(); ++v) {
    absl::StrAppend(&dat, "# ", config.variants[v].label, "\n# iteration mean se n\n");
    for (int k = 0; k <= iterations; ++k) {
      if (test[v][k].empty()) continue;
      const MeanSe m = Summarize(test[v][k]);
      absl::StrAppend(&dat, k, " ", Num(m.mean), " ", Num(m.se), " ", m.n, "\n");
      absl::StrAppend(&curves_csv, "\"", config.variants[v].label, "\",", k, ",", Num(m.mean), ",",
                      Num(m.se), ",", m.n, "\n");
    }
    dat += "\n\n";
  }
  if (absl::Status s = out.Write(config.name + "-curves.dat", dat); !s.ok()) return s;
  if (absl::Status s = out.Write(config.name + "-curves.csv", curves_csv); !s.ok()) return s;

  std::vector<std::string> titles;
  for (const Variant& v : config.variants) titles.push_back(v.label);
  const std::string png = config.name + ".png";
  std::string script = absl::StrCat(
      "set terminal pngcairo size 900,600 noenhanced font 'Sans,11'\nset output '", png, "'\n",
      "set title '", config.title, " (mean of ", runs, " runs, bars: standard error)'\n",
      "set xlabel 'iteration'\nset ylabel 'test return'\nset key bottom right\nset grid\n",
      "set style data yerrorlines\n");
  script += "plot ";
  for (size_t v = 0; v < titles.size(); ++v) {
    const Variant& variant = config.variants[v];
    absl::StrAppend(&script, v ? ", \\\n     " : "", "'", config.name, "-curves.dat' index ", v,
                    " using 1:2:3 title '", titles[v], "' lw 2 lc rgb '", ColourOf(variant), "'",
                    variant.variance_gradient == "exact" ? " dt 2 pt 6" : " pt 7 ps 0.5");
  }
  script += "\n";
  if (absl::Status s = out.Plot(script, {png}); !s.ok()) return s;

  // Summary and claims.
  std::map<std::string, int> index;
  for (size_t v = 0; v < config.variants.size(); ++v) index[config.variants[v].label] = v;
  ExperimentReport report;
  report.name = config.name;
  report.title = config.title;
  std::string md = "| method | final test return (mean ± s.e.) | runs |\n|---|---|---|\n";
  for (size_t v = 0; v < config.variants.size(); ++v) {
    absl::StrAppend(&md, "| ", config.variants[v].label, " | ",
                    FormatMeanSe(Summarize(final_return[v])), " | ", runs, " |\n");
  }
  auto F = [&](const Variant& v) { return final_return[index.at(v.label)]; };
  for (const auto& [better, worse] : config.claims) {
    report.claims.push_back(Claim(absl::StrCat(better, " outperforms ", worse),
                                  final_return[index.at(better)], final_return[index.at(worse)]));
  }
  if (index.count(kRPgpeExact.label) && index.count(kRPgpe.label)) {
    report.claims.push_back(ExactVsPaper("R-PGPE", F(kRPgpeExact), F(kRPgpe)));
  }
  if (index.count(kRPgpeObExact.label) && index.count(kRPgpeOb.label)) {
    report.claims.push_back(ExactVsPaper("R-PGPE_OB", F(kRPgpeObExact), F(kRPgpeOb)));
  }
  absl::StrAppend(&md, "\n", ClaimsTable(report.claims), "\n", config.paper_claims_note, "\n![",
                  config.title, "](@DIR@", png, ")\n");
  if (config.extra) {
    if (absl::Status s = config.extra(jobs, *outcomes, out, &md); !s.ok()) return s;
  }
  report.markdown = md;
  report.files = out.files();
  return report;
}

// ------------------------------------------------------------ Fig. 1

constexpr double kLqStarts[] = {-1.6, -0.8, -0.1};
// Test episodes per point of the J(eta, tau) background (its Monte Carlo
// error is about 0.1 / sqrt(1000) of a return of 10 to 19).
constexpr int kGridEpisodes = 1000;

absl::StatusOr<ExperimentReport> RunTrajectories(JobRunner& runner,
                                                 const ExperimentOptions& options,
                                                 std::ostream& log) {
  const std::string name = "trajectories";
  const int runs = options.runs > 0 ? options.runs : 20;
  ExperimentOutput out(options, name);
  if (absl::Status s = out.Prepare(); !s.ok()) return s;
  const std::vector<Variant>& variants = PaperVariants();
  std::vector<ExperimentJob> jobs;
  for (int v = 0; v < static_cast<int>(variants.size()); ++v) {
    for (int start = 0; start < 3; ++start) {
      for (int run = 0; run < runs; ++run) {
        v1::JobSpec proto;
        proto.mutable_env()->set_name("lq");
        proto.set_method(variants[v].method);
        proto.set_variance_gradient(variants[v].variance_gradient);
        proto.set_samples(10);
        proto.set_iterations(20);
        proto.add_initial_eta(kLqStarts[start]);
        proto.set_initial_tau(1.0);
        proto.mutable_lambda()->set_lambda0(options.lambda0 > 0 ? options.lambda0 : 1e-5);
        proto.set_test_episodes(100);
        ExperimentJob job{v, start, run, RunSeed(options.seed, name, start, run, 0), {}};
        proto.set_seed(job.seed);
        absl::StatusOr<JobSpec> spec = ToSpec(proto, name);
        if (!spec.ok()) return spec.status();
        job.spec = *spec;
        jobs.push_back(std::move(job));
      }
    }
  }
  absl::StatusOr<std::vector<JobOutcome>> outcomes = RunJobs(runner, jobs, name, log);
  if (!outcomes.ok()) return outcomes.status();

  std::string csv = absl::StrCat(kCsvHeader, "\n");
  std::vector<std::vector<double>> final_j(variants.size());
  // Paths of run 0 per variant and start, and the bounds of all of them.
  double eta_lo = -2.0, eta_hi = 0.2, tau_hi = 1.2;
  std::vector<std::string> paths(variants.size());
  for (size_t i = 0; i < jobs.size(); ++i) {
    const ExperimentJob& job = jobs[i];
    const JobOutcome& o = (*outcomes)[i];
    AppendCsvRows(name, variants[job.variant], job, o, &csv);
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
  if (absl::Status s = out.Write(name + ".csv", csv); !s.ok()) return s;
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
      LqReturnGrid(eta_lo - 0.1, eta_hi + 0.1, 0.01, tau_hi + 0.1, 51, 40, kGridEpisodes,
                   options.grid_threads, RunSeed(options.seed, name, 99, 0, 7));
  if (!grid.ok()) return grid.status();
  if (absl::Status s = out.Write("J.dat", GridDat(*grid)); !s.ok()) return s;

  const std::string png = name + ".png";
  std::string script = absl::StrCat(
      "set terminal pngcairo size 1200,1000 noenhanced font 'Sans,11'\nset output '", png, "'\n",
      ContourPreamble("J.dat"),
      "set multiplot layout 2,2 title 'Fig. 1: parameter paths over 20 iterations (lq, N = 10; "
      "background: J(eta, tau))'\n",
      "set xlabel 'eta'\nset ylabel 'tau'\nset xrange [", Num(grid->etas.front()), ":",
      Num(grid->etas.back()), "]\nset yrange [", Num(grid->taus.front()), ":",
      Num(grid->taus.back()), "]\nset palette rgb 33,13,10\nunset key\n");
  for (size_t v = 0; v < variants.size(); ++v) {
    absl::StrAppend(&script, "set title '", variants[v].label, "'\n",
                    "plot 'J.dat' using 1:2:3 with image, 'contours.dat' with lines lc rgb "
                    "'#606060', for [s=0:2] '",
                    name, "-path-", variants[v].method,
                    ".dat' index s with linespoints pt 7 ps 0.6 lw 2 lc s+1\n");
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
  absl::StrAppend(&md, ClaimsTable(report.claims),
                  "\nThe paper's Fig. 1 shows one path per start; the figure shows run 0 of each "
                  "start, the table all runs (J from 100 fresh episodes at rho_20).\n\n![",
                  report.title, "](@DIR@", png, ")\n");
  report.markdown = md;
  report.files = out.files();
  return report;
}

// ------------------------------------------------------------ Figs. 2 and 3

absl::StatusOr<ExperimentReport> RunOneStep(JobRunner& runner, const ExperimentOptions& options,
                                            std::ostream& log) {
  const std::string name = "one-step";
  const int runs = options.runs > 0 ? options.runs : 100;
  ExperimentOutput out(options, name);
  if (absl::Status s = out.Prepare(); !s.ok()) return s;
  const std::vector<Variant>& variants = PaperVariants();

  // Phase 1: one update with N = 10; J(rho_1) from 100 fresh test episodes.
  std::vector<ExperimentJob> steps;
  for (int v = 0; v < static_cast<int>(variants.size()); ++v) {
    for (int start = 0; start < 3; ++start) {
      for (int run = 0; run < runs; ++run) {
        v1::JobSpec proto;
        proto.mutable_env()->set_name("lq");
        proto.set_method(variants[v].method);
        proto.set_samples(10);
        proto.set_iterations(1);
        proto.add_initial_eta(kLqStarts[start]);
        proto.set_initial_tau(0.5);
        proto.mutable_lambda()->set_lambda0(options.lambda0 > 0 ? options.lambda0 : 1e-5);
        proto.set_test_episodes(100);
        ExperimentJob job{v, start, run, RunSeed(options.seed, name, start, run, 0), {}};
        proto.set_seed(job.seed);
        absl::StatusOr<JobSpec> spec = ToSpec(proto, name);
        if (!spec.ok()) return spec.status();
        job.spec = *spec;
        steps.push_back(std::move(job));
      }
    }
  }
  absl::StatusOr<std::vector<JobOutcome>> stepped = RunJobs(runner, steps, name, log);
  if (!stepped.ok()) return stepped.status();

  // Phase 2: V(rho_1) from 100 fresh samples at rho_1: V-hat of one batch
  // of N = 100 (with the optimal baseline for the _OB methods, whose
  // regularizer is the variance of the baselined estimator).
  std::vector<ExperimentJob> probes;
  for (size_t i = 0; i < steps.size(); ++i) {
    const ExperimentJob& s = steps[i];
    const SearchDistribution& rho1 = (*stepped)[i].result.dist;
    v1::JobSpec proto;
    proto.mutable_env()->set_name("lq");
    const bool baseline = variants[s.variant].method.find("-ob") != std::string::npos;
    proto.set_method(baseline ? "pgpe-ob" : "pgpe");
    proto.set_samples(100);
    proto.set_iterations(1);
    proto.add_initial_eta(rho1.eta[0]);
    proto.add_initial_tau_vector(rho1.tau[0]);
    proto.set_test_episodes(0);
    ExperimentJob probe{
        s.variant, s.start, s.run, RunSeed(options.seed, name, s.start, s.run, 1), {}};
    proto.set_seed(probe.seed);
    absl::StatusOr<JobSpec> spec = ToSpec(proto, name + " probe");
    if (!spec.ok()) return spec.status();
    probe.spec = *spec;
    probes.push_back(std::move(probe));
  }
  absl::StatusOr<std::vector<JobOutcome>> probed = RunJobs(runner, probes, name + "-variance", log);
  if (!probed.ok()) return probed.status();

  std::string csv = absl::StrCat(kCsvHeader, "\n");
  // j[v][start][run], var[v][start][run]
  std::vector<std::vector<std::vector<double>>> j(
      variants.size(), std::vector<std::vector<double>>(3, std::vector<double>(runs)));
  auto var = j;
  std::string arrows;
  for (size_t i = 0; i < steps.size(); ++i) {
    const ExperimentJob& s = steps[i];
    const JobOutcome& o = (*stepped)[i];
    const double v1_hat = (*probed)[i].records.at(0).v_hat;
    AppendCsvRows(name, variants[s.variant], s, o, &csv, v1_hat);
    j[s.variant][s.start][s.run] = o.result.test_return;
    var[s.variant][s.start][s.run] = v1_hat;
  }
  if (absl::Status s = out.Write(name + ".csv", csv); !s.ok()) return s;

  // Fig. 2: rho_0 -> rho_1 arrows of the first 5 runs; Fig. 3: J and V.
  std::string arrow_dat;
  std::string bars;
  for (size_t v = 0; v < variants.size(); ++v) {
    absl::StrAppend(&arrow_dat, "# ", variants[v].label, "\n");
    absl::StrAppend(&bars, "# ", variants[v].label, "\n# start J se V se\n");
    for (size_t i = 0; i < steps.size(); ++i) {
      const ExperimentJob& s = steps[i];
      if (s.variant != static_cast<int>(v) || s.run >= 5) continue;
      const SearchDistribution& r1 = (*stepped)[i].result.dist;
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
  if (absl::Status s = out.Write(name + "-bars.dat", bars); !s.ok()) return s;
  log << "  one-step: J(eta, tau) grid for the arrows\n";
  absl::StatusOr<Grid> grid =
      LqReturnGrid(-2.0, 0.3, 0.01, 1.0, 47, 34, kGridEpisodes, options.grid_threads,
                   RunSeed(options.seed, name, 99, 0, 7));
  if (!grid.ok()) return grid.status();
  if (absl::Status s = out.Write("J.dat", GridDat(*grid)); !s.ok()) return s;

  const std::string png_arrows = name + "-arrows.png";
  const std::string png_bars = name + ".png";
  std::string script = absl::StrCat(
      "set terminal pngcairo size 900,650 noenhanced font 'Sans,11'\nset output '", png_arrows,
      "'\n", ContourPreamble("J.dat"), "set title 'Fig. 2: one update from rho_0 (first 5 of ",
      runs,
      " runs per start; background J(eta, tau))'\nset xlabel 'eta'\nset ylabel 'tau'\n"
      "set xrange [-2:0.3]\nset yrange [0.01:1]\nset palette rgb 33,13,10\nset key outside\n"
      "plot 'J.dat' using 1:2:3 with image notitle, 'contours.dat' with lines lc rgb '#606060' "
      "notitle");
  for (size_t v = 0; v < variants.size(); ++v) {
    absl::StrAppend(&script, ", '", name, "-arrows.dat' index ", v,
                    " using 1:2:3:4 with vectors head filled lw 2 lc rgb '", ColourOf(variants[v]),
                    "' title '", variants[v].label, "'");
  }
  absl::StrAppend(&script, "\nset output '", png_bars,
                  "'\nset terminal pngcairo size 1100,450 noenhanced font 'Sans,11'\n"
                  "unset xrange\nunset yrange\nset key inside\n"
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
  if (absl::Status s = out.Plot(script, {png_arrows, png_bars}); !s.ok()) return s;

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
  for (int start = 0; start < 3; ++start) {
    const std::string at = absl::StrCat(" at rho_0 = (", kLqStarts[start], ", 0.5)");
    report.claims.push_back(Claim("J(rho_1): R-PGPE_OB > PGPE_OB" + at, j[3][start], j[1][start]));
    report.claims.push_back(Claim("J(rho_1): R-PGPE > PGPE" + at, j[2][start], j[0][start]));
    report.claims.push_back(
        Claim("V(rho_1): R-PGPE_OB < PGPE_OB" + at, var[1][start], var[3][start]));
    report.claims.push_back(Claim("V(rho_1): R-PGPE < PGPE" + at, var[0][start], var[2][start]));
  }
  absl::StrAppend(&md, "\n", ClaimsTable(report.claims),
                  "\n(For the V claims the measured difference is V(non-regularized) - "
                  "V(regularized).)\n\n![Fig. 2](@DIR@",
                  png_arrows, ")\n\n![Fig. 3](@DIR@", png_bars, ")\n");
  report.markdown = md;
  report.files = out.files();
  return report;
}

// ------------------------------------------------------------ Figs. 4 and 5

CurvesConfig LqCurves() {
  CurvesConfig c;
  c.name = "lq";
  c.title = "Fig. 4: illustrative task";
  c.variants = VariantsWithExact();
  c.base.mutable_env()->set_name("lq");
  c.base.set_samples(2);
  c.base.set_iterations(50);
  c.base.mutable_lambda()->set_lambda0(1e-5);
  c.base.set_test_episodes(100);
  c.base.set_test_interval(1);
  c.claims = PaperLearningCurveClaims();
  c.paper_claims_note =
      "Paper (Fig. 4): R-PGPE outperforms PGPE, R-PGPE_OB outperforms PGPE_OB, PGPE_OB "
      "outperforms PGPE, and R-PGPE_OB is best. eta_0 ~ N(0, 1), tau_0 = 1 (the paper does not "
      "give the starting point of this experiment).\n";
  return c;
}

CurvesConfig MountainCarCurves() {
  CurvesConfig c;
  c.name = "mountain-car";
  c.title = "Fig. 5: mountain car";
  c.variants = VariantsWithExact();
  c.base.mutable_env()->set_name("mountain-car");
  c.base.set_samples(10);
  c.base.set_horizon(40);
  c.base.set_iterations(50);
  c.base.mutable_lambda()->set_lambda0(1e-6);
  c.base.set_eta_init("normal");
  c.base.set_initial_tau(1.0);
  c.base.set_test_episodes(100);
  c.base.set_test_interval(1);
  c.claims = PaperLearningCurveClaims();
  c.paper_claims_note =
      "Paper (Fig. 5): the regularized methods consistently outperform their counterparts and "
      "R-PGPE_OB performs best. A car that never reaches the goal scores -17.4 "
      "(-sum_{t<40} 0.95^t).\n";
  return c;
}

// ------------------------------------------------------------ Fig. 7

// The composite drawing's shapes: the file $RPGPE_COMPOSITE_SHAPES names,
// or the copy of docs/brush/kanji.shapes built into the binary.
absl::StatusOr<std::vector<brush::StrokeShape>> CompositeShapes() {
  const char* env = std::getenv("RPGPE_COMPOSITE_SHAPES");
  if (env != nullptr && *env != '\0') return brush::LoadShapes(env);
  return brush::ParseShapes(kKanjiShapes);
}

absl::Status RenderBrushExamples(const std::vector<ExperimentJob>& jobs,
                                 const std::vector<JobOutcome>& outcomes, ExperimentOutput& out,
                                 std::string* md) {
  // The R-PGPE_OB run with the median final test return: a representative
  // policy, not the luckiest.
  std::vector<std::pair<double, size_t>> runs;
  for (size_t i = 0; i < jobs.size(); ++i) {
    if (jobs[i].spec.method == Method::kRPgpeOb)
      runs.push_back({outcomes[i].result.test_return, i});
  }
  if (runs.empty()) return absl::OkStatus();
  std::sort(runs.begin(), runs.end());
  const size_t median = runs[runs.size() / 2].second;
  const Eigen::VectorXd theta = outcomes[median].result.dist.eta;
  absl::StatusOr<BrushParams> params =
      BrushParams::FromEnvParams(jobs[median].spec.problem.env.params);
  if (!params.ok()) return params.status();

  PaintOptions paint;
  paint.params = *params;
  paint.render.width = 960;
  paint.render.height = 720;
  absl::StatusOr<Painting> tests = PaintStrokes(theta, brush::TestShapes(), paint);
  if (!tests.ok()) return tests.status();
  if (absl::Status s = brush::WritePng(tests->strokes, out.dir() + "/brush-strokes.png"); !s.ok()) {
    return s;
  }
  out.Add("brush-strokes.png");
  // Fig. 8: one stroke and its trajectory.
  PaintOptions one = paint;
  one.render.width = 720;
  one.render.height = 540;
  absl::StatusOr<Painting> single =
      PaintStrokes(theta, {brush::TestShapes().at(2)}, one);  // oblique-45
  if (!single.ok()) return single.status();
  if (absl::Status s = brush::WritePng(single->strokes, out.dir() + "/brush-stroke.png"); !s.ok()) {
    return s;
  }
  if (absl::Status s = brush::WritePng(single->trajectory, out.dir() + "/brush-trajectory.png");
      !s.ok()) {
    return s;
  }
  out.Add("brush-stroke.png");
  out.Add("brush-trajectory.png");
  absl::StrAppend(
      md, "\nStrokes painted by the median R-PGPE_OB run's policy (eta of run ", jobs[median].run,
      ", final test return ", absl::StrFormat("%.3f", outcomes[median].result.test_return),
      ") on the oblique test strokes, one stroke with its brush trajectory (Fig. 8)",
      ":\n\n![test strokes](@DIR@brush-strokes.png)\n\n",
      "![one stroke](@DIR@brush-stroke.png) ![its trajectory](@DIR@brush-trajectory.png)\n");

  absl::StatusOr<std::vector<brush::StrokeShape>> shapes = CompositeShapes();
  if (!shapes.ok()) return shapes.status();
  PaintOptions composite = paint;
  composite.grid_layout = false;
  composite.render.width = 1000;
  composite.render.height = 520;
  absl::StatusOr<Painting> drawing = PaintStrokes(theta, *shapes, composite);
  if (!drawing.ok()) return drawing.status();
  if (absl::Status s = brush::WritePng(drawing->strokes, out.dir() + "/brush-composite.png");
      !s.ok()) {
    return s;
  }
  out.Add("brush-composite.png");
  absl::StrAppend(md,
                  "\nA composite drawing (Fig. 10's idea): the kanji 木 and 人 from "
                  "docs/brush/kanji.shapes, each stroke painted by the same policy:\n\n"
                  "![composite](@DIR@brush-composite.png)\n");
  return absl::OkStatus();
}

CurvesConfig BrushCurves() {
  CurvesConfig c;
  c.name = "brush";
  c.title = "Fig. 7: sumi-e brush strokes (our reconstruction)";
  c.variants = {kPgpeOb, kRPgpeOb, kRPgpeObExact};
  c.base.mutable_env()->set_name("brush");
  c.base.set_samples(60);
  c.base.set_horizon(30);
  c.base.set_discount(0.99);
  c.base.set_iterations(50);
  c.base.mutable_lambda()->set_lambda0(1e-6);
  c.base.set_eta_init("zero");
  c.base.set_initial_tau(1.0);
  c.base.set_test_episodes(60);
  c.base.set_test_interval(1);
  c.claims = {{kRPgpeOb.label, kPgpeOb.label}};
  c.paper_claims_note =
      "Paper (Fig. 7): R-PGPE_OB outperforms PGPE_OB and its updates are more reliable. The "
      "environment is our reconstruction (docs/brush.md), so the returns are not comparable with "
      "the paper's in scale. Test returns are over 60 episodes on the oblique test strokes.\n";
  c.extra = RenderBrushExamples;
  return c;
}

using ExperimentFn = std::function<absl::StatusOr<ExperimentReport>(
    JobRunner&, const ExperimentOptions&, std::ostream&)>;

std::map<std::string, ExperimentFn>& Registry() {
  static auto* registry = new std::map<std::string, ExperimentFn>{
      {"trajectories", RunTrajectories},
      {"one-step", RunOneStep},
      {"lq", [](JobRunner& r, const ExperimentOptions& o,
                std::ostream& l) { return RunCurves(LqCurves(), r, o, l); }},
      {"mountain-car", [](JobRunner& r, const ExperimentOptions& o,
                          std::ostream& l) { return RunCurves(MountainCarCurves(), r, o, l); }},
      {"brush", [](JobRunner& r, const ExperimentOptions& o, std::ostream& l) {
         return RunCurves(BrushCurves(), r, o, l);
       }}};
  return *registry;
}

}  // namespace

MeanSe Summarize(const std::vector<double>& values) {
  MeanSe m;
  m.n = static_cast<int>(values.size());
  if (m.n == 0) return m;
  double sum = 0;
  for (double x : values) sum += x;
  m.mean = sum / m.n;
  if (m.n < 2) return m;
  double ss = 0;
  for (double x : values) ss += (x - m.mean) * (x - m.mean);
  m.se = std::sqrt(ss / (m.n - 1) / m.n);
  return m;
}

std::string PairedVerdict(const std::vector<double>& a, const std::vector<double>& b) {
  std::vector<double> d(a.size());
  for (size_t i = 0; i < a.size() && i < b.size(); ++i) d[i] = a[i] - b[i];
  const MeanSe m = Summarize(d);
  if (m.n < 2) return "inconclusive (fewer than 2 runs)";
  if (m.se == 0.0) {
    if (m.mean > 0) return "reproduced";
    return m.mean < 0 ? "not reproduced (the opposite holds)" : "not reproduced (no difference)";
  }
  if (m.mean > 2 * m.se) return "reproduced";
  if (m.mean < -2 * m.se) return "not reproduced (the opposite holds)";
  return absl::StrCat("inconclusive at ", m.n, " runs");
}

std::vector<std::string> ExperimentNames() {
  std::vector<std::string> names = {"trajectories", "one-step", "lq", "mountain-car", "brush"};
  for (const auto& [name, fn] : Registry()) {
    if (std::find(names.begin(), names.end(), name) == names.end()) names.push_back(name);
  }
  return names;
}

absl::StatusOr<ExperimentReport> RunExperiment(const std::string& name, JobRunner& runner,
                                               const ExperimentOptions& options,
                                               std::ostream& log) {
  auto it = Registry().find(name);
  if (it == Registry().end()) {
    return absl::InvalidArgumentError(absl::StrCat("experiment: unknown name '", name, "'; one of ",
                                                   absl::StrJoin(ExperimentNames(), ", "),
                                                   ", all"));
  }
  if (options.runs < 0 || options.runs > 10000) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--runs: must be in [1, 10000] (or 0 for the paper's count), got ", options.runs));
  }
  log << "experiment " << name << " via " << runner.Describe() << "\n";
  const auto start = std::chrono::steady_clock::now();
  absl::StatusOr<ExperimentReport> report = it->second(runner, options, log);
  if (!report.ok()) return report.status();
  report->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

}  // namespace rpgpe
