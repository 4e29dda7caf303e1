// The names of every enumerated setting, in one table each: what job specs,
// flags, the wire format and output use (lower-case, hyphenated), and the
// parsers that turn them back. A parse error is InvalidArgument naming the
// field and every accepted name, e.g.
//   "method: unknown 'rpgpe'; accepted: pgpe, pgpe-ob, r-pgpe, r-pgpe-ob".
// Values echoed into messages are shortened (QuoteForMessage), so a hostile
// 100 KB value cannot blow up an error reply.
#ifndef RPGPE_COMMON_NAMES_H_
#define RPGPE_COMMON_NAMES_H_

#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/estimator.h"
#include "common/job.h"
#include "common/job_spec.h"
#include "common/optimizer.h"
#include "common/rollout.h"
#include "common/search_distribution.h"

namespace rpgpe {

// "'text'" for short text; the first 64 bytes, "...'" and the length for
// longer text; non-printable bytes as '?'.
std::string QuoteForMessage(absl::string_view text);

// `text` safe for a log line: printable ASCII kept, every other byte
// (newlines, escapes, UTF-8) as '?', at most `max_length` bytes (then
// "...").
std::string SanitizeForLog(absl::string_view text, size_t max_length = 256);

// "pgpe", "pgpe-ob", "r-pgpe", "r-pgpe-ob", "sys-pgpe"
std::string MethodName(Method method);
absl::StatusOr<Method> ParseMethod(absl::string_view name);

std::string FitnessShapingName(FitnessShaping shaping);  // "none", "centered-ranks"
absl::StatusOr<FitnessShaping> ParseFitnessShaping(absl::string_view name);

std::string VarianceGradientName(VarianceGradient form);  // "paper", "exact"
absl::StatusOr<VarianceGradient> ParseVarianceGradient(absl::string_view name);

std::string StepKindName(StepKind kind);  // "normalized", "constant", "adam", "clipup"
absl::StatusOr<StepKind> ParseStepKind(absl::string_view name);

std::string LambdaKindName(LambdaKind kind);  // "fixed", "adaptive"
absl::StatusOr<LambdaKind> ParseLambdaKind(absl::string_view name);

std::string SamplingName(Sampling sampling);  // "iid", "symmetric"
absl::StatusOr<Sampling> ParseSampling(absl::string_view name);

std::string EtaInitName(EtaInit init);  // "normal", "zero"
absl::StatusOr<EtaInit> ParseEtaInit(absl::string_view name);

std::string SampleKindName(SampleKind kind);  // "train", "test"
absl::StatusOr<SampleKind> ParseSampleKind(absl::string_view name);

// "pending", "waiting_for_workers", "running", "succeeded", "failed",
// "cancelled".
std::string JobStateName(JobState state);
absl::StatusOr<JobState> ParseJobState(absl::string_view name);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_NAMES_H_
