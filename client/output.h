// How `rpgpe` prints training progress and results. Shared by `local` and
// the coordinator commands (`watch`, `history`, `result`), so the same spec
// prints the same lines whichever way it ran.
//
// Formats:
//   text   one human-readable line per iteration, e.g.
//            iter   3  mean -12.345  lambda 1.0e-05  baseline -11.2  |d| 3.21
//          (plus "  test -10.123" on test iterations), then a summary.
//   json   one JSON object per line (RecordToJson) and a final object
//          (ResultToJson). Doubles are printed by nlohmann::json's default
//          dump, the shortest text that parses back to the same double, so
//          the lines round-trip exactly.
//   trace  (--trace FILE) one JSON object per iteration with the samples
//          themselves (TraceToJson), for offline analysis.
#ifndef RPGPE_CLIENT_OUTPUT_H_
#define RPGPE_CLIENT_OUTPUT_H_

#include <Eigen/Core>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/search_distribution.h"
#include "common/trainer.h"

namespace rpgpe {

enum class OutputFormat { kText, kJson };

// "text" or "json"; InvalidArgument naming `flag` otherwise.
absl::StatusOr<OutputFormat> ParseOutputFormat(absl::string_view flag, absl::string_view text);

nlohmann::json VectorToJson(const Eigen::VectorXd& v);

// The text line of one iteration (no trailing newline):
//   "iter %3d  mean %.3f  lambda %.1e  baseline %.1f  |d| %.3g[  test %.3f]".
std::string FormatIterationText(const IterationRecord& record);

// The JSON object of one iteration with keys iteration, mean_return, lambda,
// baseline, direction_norm, grad_j_norm, v_hat, total_steps, eta, tau
// (the distribution sampled from), eta_next, tau_next (after the step),
// test_return (only when the record has one) and, when include_timing,
// seconds. `seconds` is the only timing field: every other value is a pure
// function of the job spec, so two runs of the same spec (any threads,
// in-process or through the coordinator) give identical objects once
// `seconds` is left out. `rpgpe history ID --output json` prints these same
// objects.
nlohmann::json RecordToJson(const IterationRecord& record, bool include_timing);

// The final JSON object: test_return, eta, tau, iterations.
nlohmann::json ResultToJson(const TrainingResult& result);

// The final text lines (no trailing newline), e.g.
//   "test return over 100 episodes: -12.3\neta = [...]\ntau = [...]".
// `test_episodes` is the number of episodes result.test_return averages
// (0: not measured).
std::string FormatResultText(const TrainingResult& result, int test_episodes);

// The trace object of one iteration: iteration, eta, tau, lambda, baseline,
// thetas (N arrays of d: the samples, regenerated one at a time from
// record.before and the job's seed/N/sampling), returns (N), direction (2d,
// eta part first, before normalisation), eta_next, tau_next, mean_return.
nlohmann::json TraceToJson(const IterationRecord& record, uint64_t seed, int samples,
                           Sampling sampling);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_OUTPUT_H_
