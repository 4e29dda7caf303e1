// The illustrative task (paper 4.1): reward, dynamics, initial state
// statistics and the default policy.
#include <Eigen/Core>
#include <cmath>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "common/environment.h"
#include "common/policy.h"
#include "common/random.h"
#include "common/rollout.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

std::unique_ptr<Environment> MakeLq(std::map<std::string, double> params = {}) {
  absl::StatusOr<std::unique_ptr<Environment>> env =
      EnvironmentRegistry::Global().Create({"lq", std::move(params)});
  EXPECT_TRUE(env.ok()) << env.status();
  return env.ok() ? *std::move(env) : nullptr;
}

Eigen::VectorXd Scalar(double value) { return Eigen::VectorXd::Constant(1, value); }

TEST(Lq, DimensionsAndDefaults) {
  absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info("lq");
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->state_dim, 1);
  EXPECT_EQ(info->action_dim, 1);
  EXPECT_EQ(info->defaults.horizon, 10);
  EXPECT_EQ(info->defaults.discount, 0.99);
  EXPECT_EQ(info->defaults.features, "identity");
  EXPECT_FALSE(info->defaults.bias);
  EXPECT_EQ(info->DefaultParams().at("noise"), 0.3);
  EXPECT_EQ(info->DefaultParams().at("initial_std"), 1.0);
}

// The paper's policy a = theta s: d = 1.
TEST(Lq, DefaultPolicyIsThetaTimesState) {
  absl::StatusOr<std::unique_ptr<Policy>> policy = MakePolicy({}, "lq");
  ASSERT_TRUE(policy.ok()) << policy.status();
  EXPECT_EQ((*policy)->num_params(), 1);
  Eigen::VectorXd a(1);
  (*policy)->Act(Scalar(2.0), Scalar(1.5), &a);
  EXPECT_EQ(a[0], 3.0);
}

// s = 0.5, a = -0.3: r = exp(-0.25/2 - 0.09/2) + 1 = exp(-0.17) + 1 = 1.8436648165963838,
// computed on the state before the step.
TEST(Lq, RewardIsComputedOnStateAndAction) {
  auto env = MakeLq();
  RandomStream rng(3, 0, 0, StreamId::kRollout);
  Eigen::VectorXd s(1);
  env->Reset(rng, &s);
  s[0] = 0.5;
  const StepOutcome outcome = env->Step(Scalar(-0.3), rng, &s);
  EXPECT_NEAR(outcome.reward, 1.8436648165963838, 1e-15);
  EXPECT_EQ(outcome.reward, std::exp(-0.5 * 0.25 - 0.5 * 0.09) + 1.0);
  EXPECT_FALSE(outcome.done);
}

TEST(Lq, NoiselessDynamicsAreExact) {
  auto env = MakeLq({{"noise", 0.0}});
  RandomStream rng(3, 0, 0, StreamId::kRollout);
  Eigen::VectorXd s(1);
  env->Reset(rng, &s);
  for (double a : {0.25, -1.5, 3.0}) {
    const double before = s[0];
    env->Step(Scalar(a), rng, &s);
    EXPECT_EQ(s[0], before + a);
  }
}

// With noise 0 and theta, s_{t+1} = (1 + theta) s_t and the return is
// sum_t gamma^(t-1) (exp(-s_t^2/2 - (theta s_t)^2/2) + 1) over all T steps.
TEST(Lq, NoiselessReturnMatchesTheClosedRecursion) {
  RolloutProblem problem;
  problem.env = {"lq", {{"noise", 0.0}}};
  problem.horizon = 10;
  problem.discount = 0.99;
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  ASSERT_TRUE(runner.ok()) << runner.status();
  const double theta = -0.4;

  RandomStream reset_rng(11, 2, 5, StreamId::kRollout);
  double s = reset_rng.Normal();  // s_1, the first draw of the stream
  double expected = 0.0;
  double weight = 1.0;
  for (int t = 1; t <= 10; ++t) {
    const double a = theta * s;
    expected += weight * (std::exp(-0.5 * s * s - 0.5 * a * a) + 1.0);
    s = s + a;
    weight *= 0.99;
  }
  RandomStream rng(11, 2, 5, StreamId::kRollout);
  absl::StatusOr<RolloutResult> result = (*runner)->Run(Scalar(theta), rng);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->steps, 10);
  EXPECT_NEAR(result->ret, expected, 1e-12);
}

// Mean and variance of a sample of n draws, and the 5-sigma CLT tolerances
// for a normal population of variance var: sd(mean) = sqrt(var / n),
// sd(sample variance) ~ var sqrt(2 / n).
struct Moments {
  double mean = 0.0;
  double var = 0.0;
};

Moments SampleMoments(const std::vector<double>& xs) {
  Moments m;
  for (double x : xs) m.mean += x;
  m.mean /= xs.size();
  for (double x : xs) m.var += (x - m.mean) * (x - m.mean);
  m.var /= xs.size() - 1;
  return m;
}

TEST(Lq, InitialStateIsStandardNormal) {
  constexpr int kEpisodes = 20000;
  for (double std_dev : {1.0, 2.0}) {
    auto env = MakeLq({{"initial_std", std_dev}});
    std::vector<double> s1;
    Eigen::VectorXd s(1);
    for (int i = 0; i < kEpisodes; ++i) {
      RandomStream rng(17, 0, i, StreamId::kRollout);
      env->Reset(rng, &s);
      s1.push_back(s[0]);
    }
    const Moments m = SampleMoments(s1);
    const double var = std_dev * std_dev;
    EXPECT_NEAR(m.mean, 0.0, 5.0 * std::sqrt(var / kEpisodes)) << std_dev;
    EXPECT_NEAR(m.var, var, 5.0 * var * std::sqrt(2.0 / kEpisodes)) << std_dev;
  }
}

TEST(Lq, TransitionNoiseHasStandardDeviationNoise) {
  constexpr int kSteps = 20000;
  auto env = MakeLq();
  std::vector<double> eps;
  Eigen::VectorXd s(1);
  RandomStream rng(19, 0, 0, StreamId::kRollout);
  env->Reset(rng, &s);
  for (int i = 0; i < kSteps; ++i) {
    s[0] = 0.1 * (i % 7);
    const double before = s[0];
    env->Step(Scalar(0.2), rng, &s);
    eps.push_back(s[0] - before - 0.2);
  }
  const Moments m = SampleMoments(eps);
  const double var = 0.3 * 0.3;
  EXPECT_NEAR(m.mean, 0.0, 5.0 * std::sqrt(var / kSteps));
  EXPECT_NEAR(m.var, var, 5.0 * var * std::sqrt(2.0 / kSteps));
}

TEST(Lq, RejectsBadParametersNamingTheField) {
  absl::Status status = EnvironmentRegistry::Global().Create({"lq", {{"noise", -0.1}}}).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(), "env.params.noise: must be finite and >= 0, got -0.1");
  status = EnvironmentRegistry::Global().Create({"lq", {{"initial_std", -1.0}}}).status();
  EXPECT_EQ(status.message(), "env.params.initial_std: must be finite and >= 0, got -1");
  status = EnvironmentRegistry::Global().Create({"lq", {{"noise", INFINITY}}}).status();
  EXPECT_EQ(status.message(), "env.params.noise: must be a finite number, got inf");
  status = EnvironmentRegistry::Global().Create({"lq", {{"dt", 0.1}}}).status();
  EXPECT_EQ(status.message(),
            "env.params: unknown parameter 'dt' for lq; accepted: initial_std, noise");
}

}  // namespace
}  // namespace rpgpe
