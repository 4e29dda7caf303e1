#include "experiments/support.h"

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/rollout_backend.h"
#include "common/trainer.h"
#include "experiments/plot.h"

namespace rpgpe {

std::string FormatMeanSe(const MeanSe& m, int digits) {
  return absl::StrFormat("%.*f ± %.*f", digits, m.mean, digits, m.se);
}

std::string ReplaceExtension(const std::string& png, const std::string& format) {
  const size_t dot = png.rfind('.');
  return (dot == std::string::npos ? png : png.substr(0, dot)) + "." + format;
}

std::string FigureScript(const std::string& png_script, const std::string& format) {
  std::string out;
  size_t pos = 0;
  while (pos < png_script.size()) {
    size_t end = png_script.find('\n', pos);
    if (end == std::string::npos) end = png_script.size();
    std::string line = png_script.substr(pos, end - pos);
    pos = end + 1;
    constexpr absl::string_view kTerminal = "set terminal pngcairo size ";
    constexpr absl::string_view kOutput = "set output '";
    if (absl::StartsWith(line, kTerminal)) {
      const std::string rest = line.substr(kTerminal.size());
      const size_t space = rest.find(' ');
      const std::string size = rest.substr(0, space);
      const std::string options = space == std::string::npos ? "" : rest.substr(space);
      int w = 0, h = 0;
      if (std::sscanf(size.c_str(), "%d,%d", &w, &h) != 2) {
        out += line + "\n";
        continue;
      }
      if (format == "svg") {
        line =
            absl::StrCat("set terminal svg size ", w, ",", h, options, " background rgb 'white'");
      } else {
        line = absl::StrFormat("set terminal pdfcairo size %.3fin,%.3fin%s", w / 72.0, h / 72.0,
                               options);
      }
    } else if (absl::StartsWith(line, kOutput) && absl::EndsWith(line, ".png'")) {
      line = ReplaceExtension(line.substr(0, line.size() - 1), format) + "'";
    }
    out += line + "\n";
  }
  return out;
}

const std::vector<Variant>& PaperVariants() {
  static const auto* v = new std::vector<Variant>{kPgpe, kPgpeOb, kRPgpe, kRPgpeOb};
  return *v;
}
const std::vector<Variant>& VariantsWithExact() {
  static const auto* v =
      new std::vector<Variant>{kPgpe, kPgpeOb, kRPgpe, kRPgpeOb, kRPgpeExact, kRPgpeObExact};
  return *v;
}

std::string ColourOf(const Variant& v) {
  if (!v.colour.empty()) return v.colour;
  if (v.method == "pgpe") return "#2ca02c";
  if (v.method == "pgpe-ob") return "#1f77b4";
  if (v.method == "r-pgpe") return "#000000";
  return "#d62728";
}

namespace {

uint64_t SplitMix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

}  // namespace

uint64_t RunSeed(uint64_t base, const std::string& experiment, int start, int run, int tag) {
  uint64_t h = SplitMix64(base);
  for (char c : experiment) h = SplitMix64(h ^ static_cast<unsigned char>(c));
  h = SplitMix64(h ^ static_cast<uint64_t>(start));
  h = SplitMix64(h ^ static_cast<uint64_t>(run));
  h = SplitMix64(h ^ static_cast<uint64_t>(tag));
  return (h & ((uint64_t{1} << 53) - 1)) | 1;
}

absl::StatusOr<JobSpec> ToSpec(const JobRequest& request, const std::string& what) {
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request);
  if (!spec.ok()) {
    return absl::InternalError(
        absl::StrCat("experiment job ", what, ": ", spec.status().message()));
  }
  return spec;
}

absl::StatusOr<ExperimentJob> MakeJob(int variant, int start, int run, uint64_t seed,
                                      JobRequest request, const std::string& what) {
  ExperimentJob job{variant, start, run, seed, {}};
  request.seed = job.seed;
  absl::StatusOr<JobSpec> spec = ToSpec(request, what);
  if (!spec.ok()) return spec.status();
  job.spec = *spec;
  return job;
}

JobRequest LqRequest() {
  JobRequest request;
  request.env.name = "lq";
  return request;
}

JobRequest LqStartRequest(const Variant& variant, int samples, int iterations, double start,
                          double tau0, double lambda0, int test_episodes) {
  JobRequest request = LqRequest();
  request.method = variant.method;
  request.variance_gradient = variant.variance_gradient;
  request.samples = samples;
  request.iterations = iterations;
  request.initial_eta = {start};
  request.initial_tau = tau0;
  request.lambda.lambda0 = lambda0;
  request.test_episodes = test_episodes;
  return request;
}

std::string Num(double x) {
  if (!std::isfinite(x)) return "";
  return absl::StrFormat("%.17g", x);
}

void AppendCsvRows(const std::string& experiment, const Variant& variant, const ExperimentJob& job,
                   const JobOutcome& outcome, std::string* csv, double final_v_hat) {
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

std::string RunsCsv(const std::string& experiment, const std::vector<Variant>& variants,
                    const std::vector<ExperimentJob>& jobs, const std::vector<JobOutcome>& outcomes,
                    const std::vector<double>& final_v_hat) {
  std::string csv = absl::StrCat(kCsvHeader, "\n");
  for (size_t i = 0; i < jobs.size(); ++i) {
    AppendCsvRows(experiment, variants[jobs[i].variant], jobs[i], outcomes[i], &csv,
                  final_v_hat.empty() ? NAN : final_v_hat[i]);
  }
  return csv;
}

std::string SignedNum4(double x) {
  return std::isnan(x) ? std::string("n/a") : absl::StrFormat("%+.4g", x);
}

namespace {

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

}  // namespace

absl::StatusOr<std::vector<ExperimentJob>> LqStartJobs(const std::string& name,
                                                       const ExperimentOptions& options,
                                                       const std::vector<Variant>& variants,
                                                       int runs, int iterations, double tau0) {
  std::vector<ExperimentJob> jobs;
  for (int v = 0; v < static_cast<int>(variants.size()); ++v) {
    for (int start = 0; start < 3; ++start) {
      for (int run = 0; run < runs; ++run) {
        absl::StatusOr<ExperimentJob> job =
            MakeJob(v, start, run, RunSeed(options.seed, name, start, run, 0),
                    LqStartRequest(variants[v], /*samples=*/10, iterations, kLqStarts[start], tau0,
                                   options.lambda0 > 0 ? options.lambda0 : 1e-5,
                                   /*test_episodes=*/100),
                    name);
        if (!job.ok()) return job.status();
        jobs.push_back(*std::move(job));
      }
    }
  }
  return jobs;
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
  const auto num = SignedNum4;
  auto pv = [](double x) {
    return std::isnan(x) ? std::string("n/a") : absl::StrFormat("%.3g", x);
  };
  const bool head_to_head = !claims.empty() && claims[0].kind == ClaimKind::kHeadToHead;
  std::string md = absl::StrCat("| ", head_to_head ? "comparison" : "claim of the paper",
                                " | n | mean difference | 95% CI | p | p (Holm) | verdict |\n"
                                "|---|---|---|---|---|---|---|\n");
  for (const ClaimResult& c : claims) {
    absl::StrAppend(&md, "| ", c.claim, " | ", c.n, " | ", num(c.mean), " | [", num(c.ci_low), ", ",
                    num(c.ci_high), "] | ", pv(c.p), " | ", pv(c.p_holm), " | ", c.verdict, " |\n");
  }
  return md;
}

ClaimResult Claim(std::string text, const std::vector<double>& a, const std::vector<double>& b) {
  return TestClaim(std::move(text), a, b, ClaimKind::kPaper);
}

ClaimResult ExactVsPaper(const std::string& label, const std::vector<double>& exact,
                         const std::vector<double>& paper) {
  return TestClaim(absl::StrCat("(ours) ", label, ": exact grad V vs the paper's form"), exact,
                   paper, ClaimKind::kComparison);
}

absl::StatusOr<Grid> LqReturnGrid(double eta_min, double eta_max, double tau_min, double tau_max,
                                  int eta_points, int tau_points, int episodes, int threads,
                                  uint64_t seed) {
  JobRequest request = LqRequest();
  request.seed = seed;
  absl::StatusOr<JobSpec> spec = ToSpec(request, "J grid");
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

absl::StatusOr<Grid> WriteLqReturnGrid(ExperimentOutput& out, const ExperimentOptions& options,
                                       const std::string& experiment, double eta_min,
                                       double eta_max, double tau_min, double tau_max,
                                       int eta_points, int tau_points) {
  absl::StatusOr<Grid> grid =
      LqReturnGrid(eta_min, eta_max, tau_min, tau_max, eta_points, tau_points, kGridEpisodes,
                   options.grid_threads, RunSeed(options.seed, experiment, 99, 0, 7));
  if (!grid.ok()) return grid.status();
  if (absl::Status s = out.Write("J.dat", GridDat(*grid)); !s.ok()) return s;
  return grid;
}

std::string ContourPreamble(const std::string& grid_file) {
  return absl::StrCat(
      "set contour base\nset cntrparam levels 14\nunset surface\nset view map\n"
      "set table 'contours.dat'\nsplot '",
      grid_file, "' using 1:2:3 with lines\nunset table\nunset contour\nset surface\n");
}

}  // namespace rpgpe
