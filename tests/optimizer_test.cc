// Specification of the step rules and the lambda schedule (common/optimizer.h).
//
// Rounding: a step computes delta (a few roundings per entry) and then
// rho + delta (one more), so each rho entry moves by delta_i within
// u (|rho_i| + |delta_i|) + 4u |delta_i|, u = 2^-53; reading the step back as
// (new - old) adds one rounding of a value <= |new| + |old|. The bounds below
// are these sums, written out.
#include "common/optimizer.h"

#include <cmath>
#include <limits>
#include <string>

#include "common/names.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/support/numerics.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::kU;

using ::testing::HasSubstr;

SearchDistribution StartDist() {
  SearchDistribution dist;
  dist.eta = Eigen::Vector3d(0.5, -1.0, 2.0);
  dist.tau = Eigen::Vector3d(1.0, 0.75, 2.0);
  return dist;
}

Eigen::VectorXd Rho(const SearchDistribution& dist) {
  Eigen::VectorXd rho(2 * dist.dim());
  rho << dist.eta, dist.tau;
  return rho;
}

// Per-entry bound on |(rho_new - rho_old) - delta| (see the file comment).
Eigen::VectorXd StepRoundingBound(const Eigen::VectorXd& before, const Eigen::VectorXd& delta) {
  return (6.0 * kU) * (2.0 * before.cwiseAbs() + 2.0 * delta.cwiseAbs());
}

StepRule Rule(StepKind kind) {
  StepRule rule;
  rule.kind = kind;
  rule.alpha = 0.25;
  rule.learning_rate = 0.125;
  return rule;
}

TEST(ApplyStep, NormalizedStepHasLengthAlpha) {
  SearchDistribution dist = StartDist();
  const Eigen::VectorXd before = Rho(dist);
  Eigen::VectorXd direction(6);
  direction << 3.0, -4.0, 0.5, 1e-3, -2.0, 0.25;  // no tau pushed below the floor
  OptimizerState state;
  const StepRule rule = Rule(StepKind::kNormalized);
  ASSERT_TRUE(ApplyStep(rule, direction, &state, &dist).ok());
  const Eigen::VectorXd step = Rho(dist) - before;
  const Eigen::VectorXd expected = rule.alpha * direction / direction.norm();
  // Per entry: the norm and the scale add <= 2d + 4 roundings relative to
  // |delta_i|, on top of StepRoundingBound.
  const Eigen::VectorXd bound =
      StepRoundingBound(before, expected) + (16.0 * kU) * expected.cwiseAbs();
  for (int i = 0; i < 6; ++i) EXPECT_NEAR(step[i], expected[i], bound[i]) << i;
  EXPECT_NEAR(step.norm(), rule.alpha, bound.norm() + 8 * kU * rule.alpha);
}

// Including finite directions whose squared norm over- or underflows a double
// (|d| > ~1.3e154 or < ~1.5e-154): the step is still alpha d / |d|.
TEST(ApplyStep, NormalizedStepLengthDoesNotDependOnTheDirectionScale) {
  for (double scale : {1e-170, 1e-12, 1.0, 1e12, 1e170}) {
    SearchDistribution dist = StartDist();
    const Eigen::VectorXd before = Rho(dist);
    Eigen::VectorXd direction(6);
    direction << 1.0, 2.0, -2.0, 0.5, 0.5, -0.5;
    OptimizerState state;
    ASSERT_TRUE(ApplyStep(Rule(StepKind::kNormalized), scale * direction, &state, &dist).ok());
    const Eigen::VectorXd step = Rho(dist) - before;
    EXPECT_NEAR(step.norm(), 0.25, StepRoundingBound(before, step).norm() + 32 * kU) << scale;
  }
}

TEST(ApplyStep, ConstantStepIsLearningRateTimesDirection) {
  SearchDistribution dist = StartDist();
  const Eigen::VectorXd before = Rho(dist);
  Eigen::VectorXd direction(6);
  direction << 3.0, -4.0, 0.5, 1e-3, -2.0, 0.25;
  OptimizerState state;
  const StepRule rule = Rule(StepKind::kConstant);
  ASSERT_TRUE(ApplyStep(rule, direction, &state, &dist).ok());
  const Eigen::VectorXd step = Rho(dist) - before;
  const Eigen::VectorXd expected = rule.learning_rate * direction;
  const Eigen::VectorXd bound = StepRoundingBound(before, expected);
  for (int i = 0; i < 6; ++i) EXPECT_NEAR(step[i], expected[i], bound[i]) << i;
}

// First Adam step: m1 = (1 - b1) d, v1 = (1 - b2) d^2; bias correction gives
// m-hat = d, v-hat = d^2, so delta = lr d / (|d| + eps) = lr sign(d) (1 - eps /
// (|d| + eps)): lr sign(d) up to the relative epsilon effect eps / |d|.
TEST(ApplyStep, AdamFirstStepIsLearningRateTimesSignOfDirection) {
  SearchDistribution dist = StartDist();
  const Eigen::VectorXd before = Rho(dist);
  Eigen::VectorXd direction(6);
  direction << 3.0, -4.0, 0.5, 1e-3, -2.0, 0.25;
  OptimizerState state;
  const StepRule rule = Rule(StepKind::kAdam);
  ASSERT_TRUE(ApplyStep(rule, direction, &state, &dist).ok());
  const Eigen::VectorXd step = Rho(dist) - before;
  for (int i = 0; i < 6; ++i) {
    const double d = direction[i];
    const double sign = d > 0 ? 1.0 : -1.0;
    const double exact = rule.learning_rate * d / (std::abs(d) + rule.epsilon);
    // Roundings relative to |delta|: the moment updates and the sqrt, sum
    // and divisions take ~12; the bias corrections 1 / (1 - beta^t) take pow's
    // error (<= 1 ulp of beta^t) amplified by beta^t / (1 - beta^t) <=
    // 1 / (1 - beta) (beta2 = 0.999: x1000), plus 2. 24 / (1 - beta2)
    // covers both moments.
    const double rounding =
        StepRoundingBound(before.segment(i, 1), Eigen::VectorXd::Constant(1, exact))[0] +
        (24.0 / (1.0 - rule.beta2)) * kU * std::abs(exact);
    EXPECT_NEAR(step[i], exact, rounding) << i;
    EXPECT_NEAR(step[i], rule.learning_rate * sign,
                rule.learning_rate * rule.epsilon / std::abs(d) + rounding)
        << i;
  }
  EXPECT_EQ(state.t, 1);
  ASSERT_EQ(state.m.size(), 6);
  ASSERT_EQ(state.v.size(), 6);
}

// Second step, written out from Kingma & Ba (Algorithm 1).
TEST(ApplyStep, AdamSecondStepUsesBiasCorrectedMoments) {
  SearchDistribution dist = StartDist();
  Eigen::VectorXd d1(6), d2(6);
  d1 << 1.0, -2.0, 0.5, 0.25, -1.0, 2.0;
  d2 << -1.0, 1.0, 0.5, 2.0, 0.125, -3.0;
  OptimizerState state;
  const StepRule rule = Rule(StepKind::kAdam);
  ASSERT_TRUE(ApplyStep(rule, d1, &state, &dist).ok());
  const Eigen::VectorXd before = Rho(dist);
  ASSERT_TRUE(ApplyStep(rule, d2, &state, &dist).ok());
  const Eigen::VectorXd step = Rho(dist) - before;
  const double b1 = rule.beta1, b2 = rule.beta2;
  for (int i = 0; i < 6; ++i) {
    const double m = (b1 * (1 - b1) * d1[i] + (1 - b1) * d2[i]) / (1 - b1 * b1);
    const double v = (b2 * (1 - b2) * d1[i] * d1[i] + (1 - b2) * d2[i] * d2[i]) / (1 - b2 * b2);
    const double exact = rule.learning_rate * m / (std::sqrt(v) + rule.epsilon);
    const double rounding =
        StepRoundingBound(before.segment(i, 1), Eigen::VectorXd::Constant(1, exact))[0] +
        (48.0 / (1.0 - b2)) * kU * rule.learning_rate * (std::abs(d1[i]) + std::abs(d2[i])) /
            (std::sqrt(v) + rule.epsilon);
    EXPECT_NEAR(step[i], exact, rounding) << i;
  }
  EXPECT_EQ(state.t, 2);
}

TEST(ApplyStep, ZeroDirectionChangesNothingForEveryRule) {
  for (StepKind kind :
       {StepKind::kNormalized, StepKind::kConstant, StepKind::kAdam, StepKind::kClipUp}) {
    SearchDistribution dist = StartDist();
    OptimizerState state;
    ASSERT_TRUE(ApplyStep(Rule(kind), Eigen::VectorXd::Zero(6), &state, &dist).ok())
        << StepKindName(kind);
    EXPECT_EQ(dist.eta, StartDist().eta) << StepKindName(kind);
    EXPECT_EQ(dist.tau, StartDist().tau) << StepKindName(kind);
    EXPECT_TRUE(dist.eta.allFinite() && dist.tau.allFinite()) << StepKindName(kind);
    // No Adam moment update either.
    EXPECT_EQ(state.t, 0) << StepKindName(kind);
    EXPECT_EQ(state.m.size(), 0) << StepKindName(kind);
  }
}

// A zero direction after Adam has moments: still no step, moments untouched.
TEST(ApplyStep, ZeroDirectionLeavesAdamMomentsUntouched) {
  SearchDistribution dist = StartDist();
  OptimizerState state;
  const StepRule rule = Rule(StepKind::kAdam);
  ASSERT_TRUE(ApplyStep(rule, Eigen::VectorXd::Ones(6), &state, &dist).ok());
  const OptimizerState saved = state;
  const SearchDistribution after_first = dist;
  ASSERT_TRUE(ApplyStep(rule, Eigen::VectorXd::Zero(6), &state, &dist).ok());
  EXPECT_EQ(state.t, saved.t);
  EXPECT_EQ(state.m, saved.m);
  EXPECT_EQ(state.v, saved.v);
  EXPECT_EQ(dist.eta, after_first.eta);
  EXPECT_EQ(dist.tau, after_first.tau);
}

TEST(ApplyStep, RejectsNonFiniteDirectionsAndLeavesRhoUnchanged) {
  for (StepKind kind :
       {StepKind::kNormalized, StepKind::kConstant, StepKind::kAdam, StepKind::kClipUp}) {
    for (double bad : {std::nan(""), std::numeric_limits<double>::infinity()}) {
      SearchDistribution dist = StartDist();
      OptimizerState state;
      Eigen::VectorXd direction = Eigen::VectorXd::Ones(6);
      direction[4] = bad;
      const absl::Status status = ApplyStep(Rule(kind), direction, &state, &dist);
      EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << StepKindName(kind);
      EXPECT_THAT(std::string(status.message()), HasSubstr("direction"));
      EXPECT_EQ(dist.eta, StartDist().eta);
      EXPECT_EQ(dist.tau, StartDist().tau);
      EXPECT_EQ(state.t, 0);
    }
  }
}

TEST(ApplyStep, RejectsADirectionOfTheWrongSize) {
  SearchDistribution dist = StartDist();
  OptimizerState state;
  const absl::Status status =
      ApplyStep(Rule(StepKind::kConstant), Eigen::VectorXd::Ones(5), &state, &dist);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(status.message()), HasSubstr("direction"));
}

// A step that would take tau_2 to 0.75 - 0.125 * 10 = -0.5 leaves it at the
// floor exactly; the other entries take their ordinary step.
TEST(ApplyStep, TauFloorCatchesAStepThatWouldMakeTauNegative) {
  for (StepKind kind : {StepKind::kNormalized, StepKind::kConstant, StepKind::kAdam}) {
    SearchDistribution dist = StartDist();
    StepRule rule = Rule(kind);
    rule.alpha = 10.0;         // normalized: the step is ~10 along tau_2
    rule.learning_rate = 1.0;  // adam: 1 per entry; constant: 10 along tau_2
    Eigen::VectorXd direction = Eigen::VectorXd::Zero(6);
    direction[4] = -10.0;  // tau_2 (index d + 1)
    direction[0] = 1e-3;
    OptimizerState state;
    ASSERT_TRUE(ApplyStep(rule, direction, &state, &dist).ok()) << StepKindName(kind);
    EXPECT_EQ(dist.tau[1], rule.tau_floor) << StepKindName(kind);
    EXPECT_EQ(dist.tau[0], StartDist().tau[0]) << StepKindName(kind);
    EXPECT_EQ(dist.tau[2], StartDist().tau[2]) << StepKindName(kind);
    EXPECT_GT(dist.eta[0], StartDist().eta[0]) << StepKindName(kind);
  }
}

TEST(ApplyStep, TauFloorRaisesATauThatLandsBetweenZeroAndTheFloor) {
  SearchDistribution dist = StartDist();
  StepRule rule = Rule(StepKind::kConstant);
  rule.learning_rate = 1.0;
  rule.tau_floor = 0.5;
  Eigen::VectorXd direction = Eigen::VectorXd::Zero(6);
  direction[3] = -0.75;  // tau_1: 1 -> 0.25, positive but below the floor
  OptimizerState state;
  ASSERT_TRUE(ApplyStep(rule, direction, &state, &dist).ok());
  EXPECT_EQ(dist.tau[0], 0.5);
}

TEST(ValidateStepRule, AcceptsTheDefaults) { EXPECT_TRUE(ValidateStepRule(StepRule{}).ok()); }

TEST(ValidateStepRule, NamesTheOffendingField) {
  struct Case {
    void (*mutate)(StepRule*);
    const char* field;
  };
  const Case cases[] = {
      {[](StepRule* r) { r->alpha = 0.0; }, "step.alpha"},
      {[](StepRule* r) { r->alpha = std::nan(""); }, "step.alpha"},
      {[](StepRule* r) { r->learning_rate = -0.1; }, "step.learning_rate"},
      {[](StepRule* r) { r->learning_rate = std::numeric_limits<double>::infinity(); },
       "step.learning_rate"},
      {[](StepRule* r) { r->beta1 = 1.0; }, "step.beta1"},
      {[](StepRule* r) { r->beta1 = -0.1; }, "step.beta1"},
      {[](StepRule* r) { r->beta2 = 1.0; }, "step.beta2"},
      {[](StepRule* r) { r->beta2 = std::nan(""); }, "step.beta2"},
      {[](StepRule* r) { r->epsilon = 0.0; }, "step.epsilon"},
      {[](StepRule* r) { r->tau_floor = 0.0; }, "step.tau_floor"},
      {[](StepRule* r) { r->tau_floor = -1.0; }, "step.tau_floor"},
  };
  for (const Case& c : cases) {
    StepRule rule;
    c.mutate(&rule);
    const absl::Status status = ValidateStepRule(rule);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.field;
    EXPECT_THAT(std::string(status.message()), HasSubstr(c.field));
  }
}

TEST(ValidateStepRule, AcceptsBetaZero) {
  StepRule rule;
  rule.beta1 = 0.0;
  rule.beta2 = 0.0;
  EXPECT_TRUE(ValidateStepRule(rule).ok());
}

TEST(StepKind, NamesRoundTrip) {
  for (StepKind k :
       {StepKind::kNormalized, StepKind::kConstant, StepKind::kAdam, StepKind::kClipUp}) {
    const absl::StatusOr<StepKind> parsed = ParseStepKind(StepKindName(k));
    ASSERT_TRUE(parsed.ok()) << parsed.status();
    EXPECT_EQ(*parsed, k);
  }
  const absl::StatusOr<StepKind> bad = ParseStepKind("sgd");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(bad.status().message()), HasSubstr("step.kind"));
}

// ---------------------------------------------------------------------------
// The lambda schedule.

LambdaSchedule Adaptive() {
  LambdaSchedule s;
  s.kind = LambdaKind::kAdaptive;
  s.lambda0 = 1e-5;
  s.factor = 10.0;
  s.min = 1e-8;
  s.max = 1e-2;
  return s;
}

TEST(NextLambda, MultipliesByTheFactorAfterProgress) {
  EXPECT_EQ(NextLambda(Adaptive(), 1e-5, /*progress=*/true), 1e-5 * 10.0);
}

TEST(NextLambda, DividesByTheFactorWithoutProgress) {
  EXPECT_EQ(NextLambda(Adaptive(), 1e-5, /*progress=*/false), 1e-5 / 10.0);
}

TEST(NextLambda, StaysWithinMinAndMax) {
  const LambdaSchedule s = Adaptive();
  EXPECT_EQ(NextLambda(s, s.max, true), s.max);
  EXPECT_EQ(NextLambda(s, s.min, false), s.min);
  EXPECT_EQ(NextLambda(s, 5e-3, true), s.max);   // 5e-2 clamped
  EXPECT_EQ(NextLambda(s, 5e-8, false), s.min);  // 5e-9 clamped
  // A long run of either outcome saturates at the bounds.
  double lambda = s.lambda0;
  for (int i = 0; i < 20; ++i) lambda = NextLambda(s, lambda, true);
  EXPECT_EQ(lambda, s.max);
  for (int i = 0; i < 20; ++i) lambda = NextLambda(s, lambda, false);
  EXPECT_EQ(lambda, s.min);
}

TEST(NextLambda, FixedScheduleNeverChangesLambda) {
  LambdaSchedule s = Adaptive();
  s.kind = LambdaKind::kFixed;
  for (double lambda : {0.0, 1e-9, 1e-5, 0.5}) {
    EXPECT_EQ(NextLambda(s, lambda, true), lambda);
    EXPECT_EQ(NextLambda(s, lambda, false), lambda);
  }
}

TEST(ValidateLambdaSchedule, AcceptsThePaperSchedule) {
  EXPECT_TRUE(ValidateLambdaSchedule(Adaptive()).ok());
  EXPECT_TRUE(ValidateLambdaSchedule(LambdaSchedule{}).ok());
}

TEST(ValidateLambdaSchedule, FixedScheduleNeedsOnlyANonNegativeLambda0) {
  LambdaSchedule s = Adaptive();
  s.kind = LambdaKind::kFixed;
  s.lambda0 = 0.5;  // outside [min, max]: fine for a fixed lambda
  s.factor = 0.5;   // ignored
  EXPECT_TRUE(ValidateLambdaSchedule(s).ok());
  s.lambda0 = 0.0;
  EXPECT_TRUE(ValidateLambdaSchedule(s).ok());
  s.lambda0 = -1e-6;
  const absl::Status status = ValidateLambdaSchedule(s);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(status.message()), HasSubstr("lambda.lambda0"));
}

TEST(ValidateLambdaSchedule, NamesTheOffendingField) {
  struct Case {
    void (*mutate)(LambdaSchedule*);
    const char* field;
  };
  const Case cases[] = {
      {[](LambdaSchedule* s) { s->lambda0 = -1.0; }, "lambda.lambda0"},
      {[](LambdaSchedule* s) { s->lambda0 = std::nan(""); }, "lambda.lambda0"},
      {[](LambdaSchedule* s) { s->lambda0 = 0.5; }, "lambda.lambda0"},   // above max
      {[](LambdaSchedule* s) { s->lambda0 = 1e-9; }, "lambda.lambda0"},  // below min
      {[](LambdaSchedule* s) { s->min = 0.0; }, "lambda.min"},
      {[](LambdaSchedule* s) { s->max = 1e-9; }, "lambda.max"},  // below min
      {[](LambdaSchedule* s) { s->max = std::numeric_limits<double>::infinity(); }, "lambda.max"},
      {[](LambdaSchedule* s) { s->factor = 1.0; }, "lambda.factor"},
      {[](LambdaSchedule* s) { s->factor = std::nan(""); }, "lambda.factor"},
  };
  for (const Case& c : cases) {
    LambdaSchedule s = Adaptive();
    c.mutate(&s);
    const absl::Status status = ValidateLambdaSchedule(s);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.field;
    EXPECT_THAT(std::string(status.message()), HasSubstr(c.field));
  }
}

TEST(LambdaKind, NamesRoundTrip) {
  for (LambdaKind k : {LambdaKind::kFixed, LambdaKind::kAdaptive}) {
    const absl::StatusOr<LambdaKind> parsed = ParseLambdaKind(LambdaKindName(k));
    ASSERT_TRUE(parsed.ok()) << parsed.status();
    EXPECT_EQ(*parsed, k);
  }
  const absl::StatusOr<LambdaKind> bad = ParseLambdaKind("exponential");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(bad.status().message()), HasSubstr("lambda.kind"));
}

}  // namespace
}  // namespace rpgpe

namespace rpgpe {
namespace {

TEST(ApplyStep, AStepWhoseResultOverflowsIsRejectedAndLeavesRhoUnchanged) {
  StepRule rule;
  rule.kind = StepKind::kConstant;
  rule.learning_rate = 1e308;
  SearchDistribution dist;
  dist.eta = Eigen::VectorXd::Constant(3, 1.0);
  dist.tau = Eigen::VectorXd::Constant(3, 1.0);
  const SearchDistribution before = dist;
  OptimizerState state;
  Eigen::VectorXd direction = Eigen::VectorXd::Constant(6, 10.0);  // finite
  const absl::Status status = ApplyStep(rule, direction, &state, &dist);
  EXPECT_EQ(status.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(status.message()), ::testing::HasSubstr("non-finite"));
  EXPECT_EQ(dist.eta, before.eta);
  EXPECT_EQ(dist.tau, before.tau);
  EXPECT_EQ(state.t, 0);
}

}  // namespace
}  // namespace rpgpe
