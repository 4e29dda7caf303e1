#include "common/names.h"

#include <algorithm>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/types/span.h"

namespace rpgpe {
namespace {

// One enum's table: `field` names it in parse errors. Constant-initialized
// over a constexpr array of (value, name) pairs.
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

  // The value named `name`, or InvalidArgument naming `field` and listing
  // the accepted names.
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

constexpr std::pair<Method, const char*> kMethodNames[] = {{Method::kPgpe, "pgpe"},
                                                           {Method::kPgpeOb, "pgpe-ob"},
                                                           {Method::kRPgpe, "r-pgpe"},
                                                           {Method::kRPgpeOb, "r-pgpe-ob"},
                                                           {Method::kSysPgpe, "sys-pgpe"}};
constexpr NameTable<Method> kMethods{"method", kMethodNames};

constexpr std::pair<FitnessShaping, const char*> kFitnessShapingNames[] = {
    {FitnessShaping::kNone, "none"}, {FitnessShaping::kCenteredRanks, "centered-ranks"}};
constexpr NameTable<FitnessShaping> kFitnessShapings{"fitness_shaping", kFitnessShapingNames};

constexpr std::pair<VarianceGradient, const char*> kVarianceGradientNames[] = {
    {VarianceGradient::kPaper, "paper"}, {VarianceGradient::kExact, "exact"}};
constexpr NameTable<VarianceGradient> kVarianceGradients{"variance_gradient",
                                                         kVarianceGradientNames};

constexpr std::pair<StepKind, const char*> kStepKindNames[] = {
    {StepKind::kNormalized, "normalized"},
    {StepKind::kConstant, "constant"},
    {StepKind::kAdam, "adam"},
    {StepKind::kClipUp, "clipup"}};
constexpr NameTable<StepKind> kStepKinds{"step.kind", kStepKindNames};

constexpr std::pair<LambdaKind, const char*> kLambdaKindNames[] = {
    {LambdaKind::kFixed, "fixed"}, {LambdaKind::kAdaptive, "adaptive"}};
constexpr NameTable<LambdaKind> kLambdaKinds{"lambda.kind", kLambdaKindNames};

constexpr std::pair<Sampling, const char*> kSamplingNames[] = {{Sampling::kIid, "iid"},
                                                               {Sampling::kSymmetric, "symmetric"}};
constexpr NameTable<Sampling> kSamplings{"sampling", kSamplingNames};

constexpr std::pair<EtaInit, const char*> kEtaInitNames[] = {{EtaInit::kNormal, "normal"},
                                                             {EtaInit::kZero, "zero"}};
constexpr NameTable<EtaInit> kEtaInits{"eta_init", kEtaInitNames};

constexpr std::pair<SampleKind, const char*> kSampleKindNames[] = {{SampleKind::kTrain, "train"},
                                                                   {SampleKind::kTest, "test"}};
constexpr NameTable<SampleKind> kSampleKinds{"kind", kSampleKindNames};

constexpr std::pair<JobState, const char*> kJobStateNames[] = {
    {JobState::kPending, "pending"}, {JobState::kWaitingForWorkers, "waiting_for_workers"},
    {JobState::kRunning, "running"}, {JobState::kSucceeded, "succeeded"},
    {JobState::kFailed, "failed"},   {JobState::kCancelled, "cancelled"}};
constexpr NameTable<JobState> kJobStates{"state", kJobStateNames};

}  // namespace

std::string QuoteForMessage(absl::string_view text) {
  constexpr size_t kShown = 64;
  std::string out = "'";
  for (size_t i = 0; i < text.size() && i < kShown; ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    out.push_back(c >= 0x20 && c < 0x7f ? static_cast<char>(c) : '?');
  }
  if (text.size() > kShown) return absl::StrCat(out, "...' (", text.size(), " bytes)");
  return out + "'";
}

std::string SanitizeForLog(absl::string_view text, size_t max_length) {
  std::string out;
  out.reserve(std::min(text.size(), max_length) + 3);
  for (size_t i = 0; i < text.size() && i < max_length; ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    out.push_back(c >= 0x20 && c < 0x7f ? static_cast<char>(c) : '?');
  }
  if (text.size() > max_length) out += "...";
  return out;
}

std::string MethodName(Method v) { return kMethods.Name(v); }
absl::StatusOr<Method> ParseMethod(absl::string_view n) { return kMethods.Parse(n); }
std::string FitnessShapingName(FitnessShaping v) { return kFitnessShapings.Name(v); }
absl::StatusOr<FitnessShaping> ParseFitnessShaping(absl::string_view n) {
  return kFitnessShapings.Parse(n);
}
std::string VarianceGradientName(VarianceGradient v) { return kVarianceGradients.Name(v); }
absl::StatusOr<VarianceGradient> ParseVarianceGradient(absl::string_view n) {
  return kVarianceGradients.Parse(n);
}
std::string StepKindName(StepKind v) { return kStepKinds.Name(v); }
absl::StatusOr<StepKind> ParseStepKind(absl::string_view n) { return kStepKinds.Parse(n); }
std::string LambdaKindName(LambdaKind v) { return kLambdaKinds.Name(v); }
absl::StatusOr<LambdaKind> ParseLambdaKind(absl::string_view n) { return kLambdaKinds.Parse(n); }
std::string SamplingName(Sampling v) { return kSamplings.Name(v); }
absl::StatusOr<Sampling> ParseSampling(absl::string_view n) { return kSamplings.Parse(n); }
std::string EtaInitName(EtaInit v) { return kEtaInits.Name(v); }
absl::StatusOr<EtaInit> ParseEtaInit(absl::string_view n) { return kEtaInits.Parse(n); }
std::string SampleKindName(SampleKind v) { return kSampleKinds.Name(v); }
absl::StatusOr<SampleKind> ParseSampleKind(absl::string_view n) { return kSampleKinds.Parse(n); }
std::string JobStateName(JobState v) { return kJobStates.Name(v); }
absl::StatusOr<JobState> ParseJobState(absl::string_view n) { return kJobStates.Parse(n); }

}  // namespace rpgpe
