#include "common/names.h"

#include <utility>

namespace rpgpe {
namespace {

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

}  // namespace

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

}  // namespace rpgpe
