// Mountain car (paper 4.2): hand-worked dynamics, walls, goal, returns,
// force limit and parameter validation.
#include <Eigen/Core>
#include <cmath>
#include <memory>
#include <numbers>
#include <utility>

#include "absl/status/status.h"
#include "common/environment.h"
#include "common/random.h"
#include "common/rollout.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

std::unique_ptr<Environment> MakeCar(const EnvSpec& spec = {"mountain-car", {}}) {
  absl::StatusOr<std::unique_ptr<Environment>> env = EnvironmentRegistry::Global().Create(spec);
  EXPECT_TRUE(env.ok()) << env.status();
  return env.ok() ? *std::move(env) : nullptr;
}

RandomStream Stream() { return RandomStream(1, 0, 0, StreamId::kRollout); }

Eigen::VectorXd Vec(std::initializer_list<double> values) {
  Eigen::VectorXd v(values.size());
  int i = 0;
  for (double value : values) v[i++] = value;
  return v;
}

TEST(MountainCar, DimensionsAndDefaults) {
  absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info("mountain-car");
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->state_dim, 2);
  EXPECT_EQ(info->action_dim, 1);
  EXPECT_EQ(info->defaults.horizon, 40);
  EXPECT_EQ(info->defaults.discount, 0.95);
  EXPECT_EQ(info->defaults.features, "rbf");
  EXPECT_FALSE(info->defaults.bias);
}

TEST(MountainCar, StartsAtTheValleyBottomAtRest) {
  auto env = MakeCar();
  RandomStream rng = Stream();
  Eigen::VectorXd s(2);
  env->Reset(rng, &s);
  EXPECT_EQ(s[0], -std::numbers::pi / 6.0);
  EXPECT_EQ(s[1], 0.0);
}

// Constant action a = 0.5 with w = 0.2, k = 0.3, dt = 0.1 (a / w = 2.5):
//   step 1: x0 = -pi/6 = -0.5235987755982988, v0 = 0, cos(3 x0) = cos(-pi/2) ~ 6e-17
//           v1 = 0 + (-1.96 * 0 + 2.5 - 0.3 * 0) * 0.1              = 0.25
//           x1 = -0.5235987755982988 + 0.25 * 0.1                    = -0.4985987755982988
//   step 2: cos(3 x1) = cos(-1.4957963267948964) = sin(0.075)        = 0.0749297072727426
//           v2 = 0.25 + (-1.96 * 0.0749297072727426 + 2.5 - 0.075) * 0.1
//              = 0.25 + (-0.1468622262545755 + 2.425) * 0.1          = 0.4778137773745425
//           x2 = -0.4985987755982988 + 0.04778137773745425           = -0.4508173978608445
//   step 3: cos(3 x2) = cos(-1.3524521935825336)                     = 0.2166133684635787
//           v3 = 0.4778137773745425
//                + (-1.96 * 0.2166133684635787 + 2.5 - 0.3 * 0.4778137773745425) * 0.1
//              = 0.4778137773745425 + (-0.4245622021886143 + 2.5 - 0.1433441332123628) * 0.1
//              = 0.4778137773745425 + 0.1932093664599023             = 0.6710231438344447
//           x3 = -0.4508173978608445 + 0.06710231438344447           = -0.3837150834774000
// No step reaches the goal: rewards -1, not done.
TEST(MountainCar, HandWorkedTrajectory) {
  auto env = MakeCar();
  RandomStream rng = Stream();
  Eigen::VectorXd s(2);
  env->Reset(rng, &s);
  const Eigen::VectorXd a = Vec({0.5});
  const double expected_x[] = {-0.4985987755982988, -0.4508173978608445, -0.3837150834774000};
  const double expected_v[] = {0.25, 0.4778137773745425, 0.6710231438344447};
  for (int t = 0; t < 3; ++t) {
    const StepOutcome outcome = env->Step(a, rng, &s);
    EXPECT_NEAR(s[0], expected_x[t], 1e-12) << "step " << t + 1;
    EXPECT_NEAR(s[1], expected_v[t], 1e-12) << "step " << t + 1;
    EXPECT_EQ(outcome.reward, -1.0);
    EXPECT_FALSE(outcome.done);
  }
}

// From (x, v) = (-1.15, -1), a = 0:
//   v' = -1 + (-1.96 cos(-3.45) + 0.3) * 0.1 = -1 + (1.8675... + 0.3) * 0.1 = -0.783...
//   x' = -1.15 - 0.0783... = -1.228... <= -1.2: the car stops at the wall.
TEST(MountainCar, LeftWallStopsTheCar) {
  auto env = MakeCar();
  RandomStream rng = Stream();
  Eigen::VectorXd s(2);
  env->Reset(rng, &s);
  s << -1.15, -1.0;
  const StepOutcome outcome = env->Step(Vec({0.0}), rng, &s);
  EXPECT_EQ(s[0], -1.2);
  EXPECT_EQ(s[1], 0.0);
  EXPECT_EQ(outcome.reward, -1.0);
  EXPECT_FALSE(outcome.done);
}

TEST(MountainCar, VelocityIsClippedAndRightEdgeIsClamped) {
  auto env = MakeCar();
  RandomStream rng = Stream();
  Eigen::VectorXd s(2);
  env->Reset(rng, &s);
  // a = 100: v' = (~0 + 500) * 0.1 = 50, clipped to 1.5.
  env->Step(Vec({100.0}), rng, &s);
  EXPECT_EQ(s[1], 1.5);
  EXPECT_DOUBLE_EQ(s[0], -std::numbers::pi / 6.0 + 0.15);
  // From (0.4, 1.5), a = 0: v' = 1.5 + (-1.96 cos(1.2) - 0.45) * 0.1 = 1.3839...,
  // x' = 0.538... > 0.5 is clamped to 0.5, which is past the goal.
  s << 0.4, 1.5;
  const StepOutcome outcome = env->Step(Vec({0.0}), rng, &s);
  EXPECT_EQ(s[0], 0.5);
  EXPECT_NEAR(s[1], 1.5 + (-1.96 * std::cos(1.2) - 0.45) * 0.1, 1e-15);
  EXPECT_EQ(outcome.reward, 1.0);
  EXPECT_TRUE(outcome.done);
}

// Reaching means x' >= goal: a step landing exactly on the goal counts.
TEST(MountainCar, GoalIsReachedAtExactlyTheThreshold) {
  RandomStream rng = Stream();
  const auto landing = [&rng](double goal) {
    auto env = MakeCar({"mountain-car", {{"goal", goal}}});
    Eigen::VectorXd s(2);
    env->Reset(rng, &s);
    s << 0.1, 0.8;
    const StepOutcome outcome = env->Step(Vec({0.0}), rng, &s);
    return std::make_pair(s[0], outcome);
  };
  const double x_next = landing(0.45).first;
  ASSERT_LT(x_next, 0.45);
  const auto [x_at, at_goal] = landing(x_next);
  EXPECT_EQ(x_at, x_next);
  EXPECT_EQ(at_goal.reward, 1.0);
  EXPECT_TRUE(at_goal.done);
  const auto [x_short, short_of_goal] = landing(std::nextafter(x_next, 1.0));
  EXPECT_EQ(short_of_goal.reward, -1.0);
  EXPECT_FALSE(short_of_goal.done);
}

RolloutProblem MountainCarProblem(PolicySpec policy = {}) {
  RolloutProblem problem;
  problem.env = {"mountain-car", {}};
  problem.policy = std::move(policy);
  problem.horizon = 40;
  problem.discount = 0.95;
  problem.seed = 7;
  return problem;
}

// A constant force a = 10 (a / w = 50) saturates v at 1.5 from the first step
// (the acceleration stays >= 50 - 1.96 - 0.45 > 0), so x_t = -pi/6 + 0.15 t:
// x_6 = 0.3764 < 0.45 and x_7 = 0.5264 -> clamped 0.5 >= 0.45. The episode ends
// at step 7 with rewards -1 x 6, then +1:
//   return = -(1 + 0.95 + ... + 0.95^5) + 0.95^6.
TEST(MountainCar, ReachingTheGoalEndsTheEpisodeWithPlusOne) {
  PolicySpec policy;
  policy.features = "identity";
  policy.bias = true;  // a = theta . (x, v, 1)
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner =
      RolloutRunner::Create(MountainCarProblem(policy));
  ASSERT_TRUE(runner.ok()) << runner.status();
  ASSERT_EQ((*runner)->num_params(), 3);
  RandomStream rng = Stream();
  absl::StatusOr<RolloutResult> result = (*runner)->Run(Vec({0.0, 0.0, 10.0}), rng);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->steps, 7);
  double expected = 0.0;
  for (int t = 1; t <= 6; ++t) expected -= std::pow(0.95, t - 1);
  expected += std::pow(0.95, 6);
  EXPECT_NEAR(result->ret, expected, 1e-12);
}

// With theta = 0 the car never moves off the valley bottom: 40 steps of -1,
//   return = -sum_{t=0}^{39} 0.95^t = -(1 - 0.95^40) / 0.05 = -17.4298...
TEST(MountainCar, NeverReachingTheGoalReturnsMinusTheDiscountedHorizon) {
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner =
      RolloutRunner::Create(MountainCarProblem());
  ASSERT_TRUE(runner.ok()) << runner.status();
  ASSERT_EQ((*runner)->num_params(), 12);
  RandomStream rng = Stream();
  absl::StatusOr<RolloutResult> result = (*runner)->Run(Eigen::VectorXd::Zero(12), rng);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->steps, 40);
  double expected = 0.0;
  double weight = 1.0;
  for (int t = 0; t < 40; ++t) {
    expected -= weight;
    weight *= 0.95;
  }
  EXPECT_EQ(result->ret, expected);
  EXPECT_NEAR(result->ret, -(1.0 - std::pow(0.95, 40)) / 0.05, 1e-12);
  EXPECT_NEAR(result->ret, -17.43, 0.005);
}

TEST(MountainCar, MaxForceClipsTheAction) {
  auto limited = MakeCar({"mountain-car", {{"max_force", 1.0}}});
  auto unlimited = MakeCar();
  RandomStream rng = Stream();
  const auto step = [&rng](Environment& env, double a) {
    Eigen::VectorXd s(2);
    env.Reset(rng, &s);
    env.Step(Vec({a}), rng, &s);
    return s;
  };
  EXPECT_EQ(step(*limited, 10.0), step(*unlimited, 1.0));
  EXPECT_EQ(step(*limited, -10.0), step(*unlimited, -1.0));
  EXPECT_EQ(step(*limited, 0.5), step(*unlimited, 0.5));
  EXPECT_NE(step(*unlimited, 10.0), step(*unlimited, 1.0));
}

absl::Status CreateStatus(const EnvSpec& spec) {
  return EnvironmentRegistry::Global().Create(spec).status();
}

TEST(MountainCar, RejectsBadParametersNamingTheField) {
  struct Case {
    const char* param;
    double value;
    const char* message;
  };
  const Case cases[] = {
      {"dt", -1.0, "env.params.dt: must be finite and > 0, got -1"},
      {"dt", 0.0, "env.params.dt: must be finite and > 0, got 0"},
      {"mass", 0.0, "env.params.mass: must be finite and > 0, got 0"},
      {"friction", -0.1, "env.params.friction: must be finite and >= 0, got -0.1"},
      {"goal", 0.6, "env.params.goal: must be finite and in (-1.2, 0.5], got 0.6"},
      {"goal", -1.2, "env.params.goal: must be finite and in (-1.2, 0.5], got -1.2"},
      {"max_force", -1.0, "env.params.max_force: must be finite and >= 0, got -1"},
      {"dt", std::nan(""), "env.params.dt: must be a finite number, got nan"},
      {"mass", INFINITY, "env.params.mass: must be a finite number, got inf"},
  };
  for (const Case& c : cases) {
    const absl::Status status = CreateStatus({"mountain-car", {{c.param, c.value}}});
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.message;
    EXPECT_EQ(status.message(), c.message);
  }
}

TEST(MountainCar, RejectsUnknownParameterAndName) {
  absl::Status status = CreateStatus({"mountain-car", {{"foo", 1.0}}});
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(),
            "env.params: unknown parameter 'foo' for mountain-car; accepted: dt, friction, goal, "
            "mass, max_force");
  status = CreateStatus({"x", {}});
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("env.name: unknown 'x'; accepted: "));
  EXPECT_THAT(status.message(), HasSubstr("lq, mountain-car"));
}

}  // namespace
}  // namespace rpgpe
