// The names of every enumerated setting, in one table each: what job specs,
// flags, the wire format and output use (lower-case, hyphenated), and the
// parsers that turn them back. A parse error is InvalidArgument naming the
// field and every accepted name, e.g.
//   "method: unknown 'rpgpe'; accepted: pgpe, pgpe-ob, r-pgpe, r-pgpe-ob".
// Values echoed into messages are shortened (QuoteForMessage, common/text.h),
// so a hostile 100 KB value cannot blow up an error reply. The job states'
// names are the service's (service/job.h, JobStateName), written with the
// same NameTable.
#ifndef RPGPE_COMMON_NAMES_H_
#define RPGPE_COMMON_NAMES_H_

#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/string_view.h"
#include "absl/types/span.h"
#include "common/estimator.h"
#include "common/job_spec.h"
#include "common/optimizer.h"
#include "common/rollout.h"
#include "common/search_distribution.h"
#include "common/text.h"

namespace rpgpe {

// One enum's name table: `field` names it in parse errors. Constant-
// initialized over a constexpr array of (value, name) pairs, e.g.
//   constexpr std::pair<Sampling, const char*> kSamplingNames[] = {
//       {Sampling::kIid, "iid"}, {Sampling::kSymmetric, "symmetric"}};
//   constexpr NameTable<Sampling> kSamplings{"sampling", kSamplingNames};
template <typename Enum>
struct NameTable {
  const char* field;
  absl::Span<const std::pair<Enum, const char*>> entries;

  // The name of `value`, or "unknown" when the table has none.
  std::string Name(Enum value) const {
    for (const auto& [e, name] : entries) {
      if (e == value) return name;
    }
    return "unknown";
  }

  // The value named `name`, or InvalidArgument "FIELD: unknown 'NAME';
  // accepted: a, b, c".
  absl::StatusOr<Enum> Parse(absl::string_view name) const {
    for (const auto& [e, n] : entries) {
      if (name == n) return e;
    }
    std::vector<std::string> accepted;
    for (const auto& [e, n] : entries) accepted.emplace_back(n);
    return absl::InvalidArgumentError(absl::StrCat(field, ": unknown ", QuoteForMessage(name),
                                                   "; accepted: ", absl::StrJoin(accepted, ", ")));
  }
};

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

}  // namespace rpgpe

#endif  // RPGPE_COMMON_NAMES_H_
