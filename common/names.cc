#include "common/names.h"

namespace rpgpe {
namespace {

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

}  // namespace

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

}  // namespace rpgpe
