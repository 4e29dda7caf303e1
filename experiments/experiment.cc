// The experiment registry, and the statistics every experiment shares.
// The experiments themselves live beside it in experiments/, one file each.
#include "experiments/experiment.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <map>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "experiments/experiments.h"

namespace rpgpe {
namespace {

std::map<std::string, Experiment*>& Registry() {
  static auto* registry =
      new std::map<std::string, Experiment*>{{"trajectories", RunTrajectories},
                                             {"one-step", RunOneStep},
                                             {"lq", RunLqCurves},
                                             {"mountain-car", RunMountainCarCurves},
                                             {"brush", RunBrushCurves},
                                             {"head-to-head", RunHeadToHead}};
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

namespace {

// "+1.23", "-0.000735", "nan".
std::string Signed(double x) {
  if (std::isnan(x)) return "nan";
  return absl::StrFormat("%+.4g", x);
}
std::string PValue(double p) {
  if (std::isnan(p)) return "n/a";
  return absl::StrFormat("%.3g", p);
}

}  // namespace

std::string ClaimResult::Measured() const {
  return absl::StrCat("mean ", Signed(mean), ", 95% CI [", Signed(ci_low), ", ", Signed(ci_high),
                      "], p = ", PValue(p), ", Holm p = ", PValue(p_holm), ", n = ", n);
}

ClaimResult TestClaim(std::string claim, const std::vector<double>& a, const std::vector<double>& b,
                      ClaimKind kind) {
  ClaimResult c;
  c.claim = std::move(claim);
  c.kind = kind;
  c.n = static_cast<int>(std::min(a.size(), b.size()));
  c.se = c.ci_low = c.ci_high = c.p = c.p_holm = NAN;
  absl::StatusOr<PairedTTestResult> t = PairedTTest(a, b);
  if (t.ok()) {
    c.mean = t->mean;
    c.se = t->se;
    c.ci_low = t->ci_low;
    c.ci_high = t->ci_high;
    c.p = t->p;
  } else if (c.n == 1) {
    c.mean = a[0] - b[0];
  }
  return c;
}

ClaimResult HeadToHead(const std::string& a_label, const std::vector<double>& a,
                       const std::string& b_label, const std::vector<double>& b) {
  ClaimResult c = TestClaim(absl::StrCat(a_label, " vs ", b_label), a, b, ClaimKind::kHeadToHead);
  c.a_label = a_label;
  c.b_label = b_label;
  return c;
}

void DecideClaims(std::vector<ClaimResult>* claims) {
  std::vector<size_t> family;
  std::vector<double> p;
  for (size_t i = 0; i < claims->size(); ++i) {
    const ClaimResult& c = (*claims)[i];
    if (c.n >= kMinRunsForVerdict && !std::isnan(c.p)) {
      family.push_back(i);
      p.push_back(c.p);
    }
  }
  // Every p from PairedTTest is in [0, 1], so the adjustment cannot fail.
  const std::vector<double> adjusted = HolmAdjust(p).value();
  for (ClaimResult& c : *claims) {
    c.p_holm = NAN;
    c.verdict = absl::StrCat("too few runs (n = ", c.n, " < ", kMinRunsForVerdict, ")");
  }
  for (size_t k = 0; k < family.size(); ++k) {
    ClaimResult& c = (*claims)[family[k]];
    c.p_holm = adjusted[k];
    const bool significant = c.p_holm < kFamilyAlpha;
    if (c.kind == ClaimKind::kPaper) {
      c.verdict = !significant ? "not reproduced" : c.mean > 0 ? "reproduced" : "opposite";
    } else if (c.kind == ClaimKind::kHeadToHead) {
      c.verdict = !significant ? "no detectable difference"
                               : absl::StrCat(c.mean > 0 ? c.a_label : c.b_label, " is better");
    } else {
      c.verdict = !significant ? "no detectable change"
                  : c.mean > 0 ? "exact form is better"
                               : "exact form is worse";
    }
  }
}

std::vector<std::string> ExperimentNames() {
  return {"trajectories", "one-step", "lq", "mountain-car", "brush"};
}

std::vector<std::string> AllExperimentNames() {
  std::vector<std::string> names = ExperimentNames();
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
                                                   absl::StrJoin(AllExperimentNames(), ", "),
                                                   ", all"));
  }
  if (options.runs < 0 || options.runs > 10000) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--runs: must be in [1, 10000] (or 0 for the paper's count), got ", options.runs));
  }
  if (options.pilot_runs < 0 || options.pilot_runs > 10000) {
    return absl::InvalidArgumentError(
        absl::StrCat("--pilot-runs: must be in [0, 10000], got ", options.pilot_runs));
  }
  if (options.max_runs < 1 || options.max_runs > 10000) {
    return absl::InvalidArgumentError(
        absl::StrCat("--max-runs: must be in [1, 10000], got ", options.max_runs));
  }
  if (options.x_axis != "iterations" && options.x_axis != "episodes" &&
      options.x_axis != "seconds") {
    return absl::InvalidArgumentError(
        absl::StrCat("--x-axis: one of iterations, episodes, seconds; got '", options.x_axis, "'"));
  }
  for (const std::string& f : options.figure_formats) {
    if (f != "png" && f != "svg" && f != "pdf") {
      return absl::InvalidArgumentError(
          absl::StrCat("--figure-format: each of png, svg, pdf; got '", f, "'"));
    }
  }
  log << "experiment " << name << " via " << runner.Describe() << "\n";
  const auto start = std::chrono::steady_clock::now();
  absl::StatusOr<ExperimentReport> report = it->second(runner, options, log);
  if (!report.ok()) return report.status();
  report->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

}  // namespace rpgpe
