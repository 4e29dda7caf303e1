#include "common/names.h"

#include <algorithm>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

namespace rpgpe {
namespace {

// One enum's table: `field` names it in parse errors.
template <typename Enum>
struct NameTable {
  const char* field;
  std::vector<std::pair<Enum, const char*>> entries;

  std::string Name(Enum value) const {
    for (const auto& [e, name] : entries) {
      if (e == value) return name;
    }
    return "unknown";
  }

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

const NameTable<Method>& Methods() {
  static const auto* table = new NameTable<Method>{"method",
                                                   {{Method::kPgpe, "pgpe"},
                                                    {Method::kPgpeOb, "pgpe-ob"},
                                                    {Method::kRPgpe, "r-pgpe"},
                                                    {Method::kRPgpeOb, "r-pgpe-ob"},
                                                    {Method::kSysPgpe, "sys-pgpe"}}};
  return *table;
}

const NameTable<FitnessShaping>& FitnessShapings() {
  static const auto* table = new NameTable<FitnessShaping>{
      "fitness_shaping",
      {{FitnessShaping::kNone, "none"}, {FitnessShaping::kCenteredRanks, "centered-ranks"}}};
  return *table;
}

const NameTable<VarianceGradient>& VarianceGradients() {
  static const auto* table = new NameTable<VarianceGradient>{
      "variance_gradient",
      {{VarianceGradient::kPaper, "paper"}, {VarianceGradient::kExact, "exact"}}};
  return *table;
}

const NameTable<StepKind>& StepKinds() {
  static const auto* table = new NameTable<StepKind>{"step.kind",
                                                     {{StepKind::kNormalized, "normalized"},
                                                      {StepKind::kConstant, "constant"},
                                                      {StepKind::kAdam, "adam"},
                                                      {StepKind::kClipUp, "clipup"}}};
  return *table;
}

const NameTable<LambdaKind>& LambdaKinds() {
  static const auto* table = new NameTable<LambdaKind>{
      "lambda.kind", {{LambdaKind::kFixed, "fixed"}, {LambdaKind::kAdaptive, "adaptive"}}};
  return *table;
}

const NameTable<Sampling>& Samplings() {
  static const auto* table = new NameTable<Sampling>{
      "sampling", {{Sampling::kIid, "iid"}, {Sampling::kSymmetric, "symmetric"}}};
  return *table;
}

const NameTable<EtaInit>& EtaInits() {
  static const auto* table =
      new NameTable<EtaInit>{"eta_init", {{EtaInit::kNormal, "normal"}, {EtaInit::kZero, "zero"}}};
  return *table;
}

const NameTable<SampleKind>& SampleKinds() {
  static const auto* table = new NameTable<SampleKind>{
      "kind", {{SampleKind::kTrain, "train"}, {SampleKind::kTest, "test"}}};
  return *table;
}

const NameTable<JobState>& JobStates() {
  static const auto* table =
      new NameTable<JobState>{"state",
                              {{JobState::kPending, "pending"},
                               {JobState::kWaitingForWorkers, "waiting_for_workers"},
                               {JobState::kRunning, "running"},
                               {JobState::kSucceeded, "succeeded"},
                               {JobState::kFailed, "failed"},
                               {JobState::kCancelled, "cancelled"}}};
  return *table;
}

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

std::string MethodName(Method v) { return Methods().Name(v); }
absl::StatusOr<Method> ParseMethod(absl::string_view n) { return Methods().Parse(n); }
std::string FitnessShapingName(FitnessShaping v) { return FitnessShapings().Name(v); }
absl::StatusOr<FitnessShaping> ParseFitnessShaping(absl::string_view n) {
  return FitnessShapings().Parse(n);
}
std::string VarianceGradientName(VarianceGradient v) { return VarianceGradients().Name(v); }
absl::StatusOr<VarianceGradient> ParseVarianceGradient(absl::string_view n) {
  return VarianceGradients().Parse(n);
}
std::string StepKindName(StepKind v) { return StepKinds().Name(v); }
absl::StatusOr<StepKind> ParseStepKind(absl::string_view n) { return StepKinds().Parse(n); }
std::string LambdaKindName(LambdaKind v) { return LambdaKinds().Name(v); }
absl::StatusOr<LambdaKind> ParseLambdaKind(absl::string_view n) { return LambdaKinds().Parse(n); }
std::string SamplingName(Sampling v) { return Samplings().Name(v); }
absl::StatusOr<Sampling> ParseSampling(absl::string_view n) { return Samplings().Parse(n); }
std::string EtaInitName(EtaInit v) { return EtaInits().Name(v); }
absl::StatusOr<EtaInit> ParseEtaInit(absl::string_view n) { return EtaInits().Parse(n); }
std::string SampleKindName(SampleKind v) { return SampleKinds().Name(v); }
absl::StatusOr<SampleKind> ParseSampleKind(absl::string_view n) { return SampleKinds().Parse(n); }
std::string JobStateName(JobState v) { return JobStates().Name(v); }
absl::StatusOr<JobState> ParseJobState(absl::string_view n) { return JobStates().Parse(n); }

}  // namespace rpgpe
