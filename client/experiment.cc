// The experiment registry, and the statistics every experiment shares.
// The experiments themselves live in client/experiments/, one file each.
#include "client/experiment.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <map>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "client/experiments/experiments.h"

namespace rpgpe {
namespace {

using ExperimentFn = std::function<absl::StatusOr<ExperimentReport>(
    JobRunner&, const ExperimentOptions&, std::ostream&)>;

std::map<std::string, ExperimentFn>& Registry() {
  static auto* registry =
      new std::map<std::string, ExperimentFn>{{"trajectories", RunTrajectories},
                                              {"one-step", RunOneStep},
                                              {"lq", RunLqCurves},
                                              {"mountain-car", RunMountainCarCurves},
                                              {"brush", RunBrushCurves}};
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
