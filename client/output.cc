#include "client/output.h"

#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"

namespace rpgpe {

absl::StatusOr<OutputFormat> ParseOutputFormat(absl::string_view flag, absl::string_view text) {
  if (text == "text") return OutputFormat::kText;
  if (text == "json") return OutputFormat::kJson;
  return absl::InvalidArgumentError(absl::StrCat(flag, ": must be text or json, got '", text, "'"));
}

nlohmann::json VectorToJson(const Eigen::VectorXd& v) {
  nlohmann::json out = nlohmann::json::array();
  for (Eigen::Index i = 0; i < v.size(); ++i) out.push_back(v[i]);
  return out;
}

std::string FormatIterationText(const IterationRecord& record) {
  std::string line =
      absl::StrFormat("iter %3d  mean %.3f  lambda %.1e  baseline %.1f  |d| %.3g", record.iteration,
                      record.mean_return, record.lambda, record.baseline, record.direction_norm);
  if (record.test_return.has_value())
    absl::StrAppendFormat(&line, "  test %.3f", *record.test_return);
  return line;
}

nlohmann::json RecordToJson(const IterationRecord& record, bool include_timing) {
  nlohmann::json j;
  j["iteration"] = record.iteration;
  j["mean_return"] = record.mean_return;
  j["lambda"] = record.lambda;
  j["baseline"] = record.baseline;
  j["direction_norm"] = record.direction_norm;
  j["grad_j_norm"] = record.grad_j_norm;
  j["v_hat"] = record.v_hat;
  j["total_steps"] = record.total_steps;
  j["eta"] = VectorToJson(record.before.eta);
  j["tau"] = VectorToJson(record.before.tau);
  j["eta_next"] = VectorToJson(record.after.eta);
  j["tau_next"] = VectorToJson(record.after.tau);
  if (record.test_return.has_value()) j["test_return"] = *record.test_return;
  if (include_timing) j["seconds"] = record.seconds;
  return j;
}

nlohmann::json ResultToJson(const TrainingResult& result) {
  nlohmann::json j;
  j["test_return"] = result.test_return;
  j["eta"] = VectorToJson(result.dist.eta);
  j["tau"] = VectorToJson(result.dist.tau);
  j["iterations"] = result.iterations;
  return j;
}

namespace {

std::string FormatVector(const Eigen::VectorXd& v) {
  std::vector<std::string> entries;
  entries.reserve(v.size());
  for (Eigen::Index i = 0; i < v.size(); ++i) entries.push_back(absl::StrFormat("%.6g", v[i]));
  return absl::StrCat("[", absl::StrJoin(entries, ", "), "]");
}

}  // namespace

std::string FormatResultText(const TrainingResult& result, int test_episodes) {
  std::string out = test_episodes > 0 ? absl::StrFormat("test return over %d episodes: %.3f",
                                                        test_episodes, result.test_return)
                                      : std::string("test return: not measured (0 test episodes)");
  absl::StrAppend(&out, "\neta = ", FormatVector(result.dist.eta),
                  "\ntau = ", FormatVector(result.dist.tau));
  return out;
}

nlohmann::json TraceToJson(const IterationRecord& record, uint64_t seed, int samples,
                           Sampling sampling) {
  // Regenerated one sample at a time, only when a trace is asked for.
  nlohmann::json rows = nlohmann::json::array();
  Eigen::VectorXd theta(record.before.dim());
  for (int n = 0; n < samples; ++n) {
    SampleTheta(record.before, seed, record.iteration, n, sampling, StreamId::kParameterNoise,
                theta);
    nlohmann::json row = nlohmann::json::array();
    for (Eigen::Index i = 0; i < theta.size(); ++i) row.push_back(theta[i]);
    rows.push_back(std::move(row));
  }
  nlohmann::json j;
  j["iteration"] = record.iteration;
  j["eta"] = VectorToJson(record.before.eta);
  j["tau"] = VectorToJson(record.before.tau);
  j["lambda"] = record.lambda;
  j["baseline"] = record.baseline;
  j["thetas"] = std::move(rows);
  j["returns"] = VectorToJson(record.returns);
  j["direction"] = VectorToJson(record.direction);
  j["eta_next"] = VectorToJson(record.after.eta);
  j["tau_next"] = VectorToJson(record.after.tau);
  j["mean_return"] = record.mean_return;
  return j;
}

}  // namespace rpgpe
