// The per-step reward range of environment descriptors (issue 27, point 4):
// its validation, ReturnBounds (common/rollout.h) against hand-computed
// cases, and, for each built-in environment, random rollouts (random
// parameters within their ranges, random actions of every scale) whose
// every reward stays within the declared range and whose every return stays
// within ReturnBounds.
#include <Eigen/Core>
#include <cmath>
#include <limits>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "common/environment.h"
#include "common/random.h"
#include "common/rollout.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kU = 0x1.0p-53;

EnvironmentInfo RangeInfo(double reward_min, double reward_max) {
  EnvironmentInfo info;
  info.name = "ranged";
  info.state_dim = 1;
  info.action_dim = 1;
  info.reward_min = reward_min;
  info.reward_max = reward_max;
  return info;
}

TEST(RewardRange, TheDefaultIsNoRangeAndValid) {
  const EnvironmentInfo info = RangeInfo(-kInf, kInf);
  EXPECT_FALSE(info.has_reward_range());
  EXPECT_TRUE(ValidateEnvironmentInfo(info).ok());
  EXPECT_TRUE(RangeInfo(-kInf, 0.0).has_reward_range());
  EXPECT_TRUE(RangeInfo(0.0, kInf).has_reward_range());
  EXPECT_TRUE(ValidateEnvironmentInfo(RangeInfo(-kInf, 0.0)).ok());
  EXPECT_TRUE(ValidateEnvironmentInfo(RangeInfo(1.0, 1.0)).ok());
}

TEST(RewardRange, ValidationRefusesNanAndDisorderNamingTheFieldAndTheRange) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  struct Case {
    double min, max;
    const char* field;
    const char* range;
  };
  for (const Case& c : {Case{nan, 1.0, "reward_min", "[-inf, reward_max]"},
                        Case{kInf, kInf, "reward_min", "[-inf, reward_max]"},
                        Case{0.0, nan, "reward_max", "[reward_min, +inf]"},
                        Case{-kInf, -kInf, "reward_max", "[reward_min, +inf]"},
                        Case{2.0, 1.0, "reward_max", ">= reward_min (2)"}}) {
    const absl::Status s = ValidateEnvironmentInfo(RangeInfo(c.min, c.max));
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << c.min << " " << c.max;
    EXPECT_THAT(s.message(), HasSubstr(c.field));
    EXPECT_THAT(s.message(), HasSubstr(c.range));
  }
}

// slack(R) = 8 T u T R (rollout.cc's derivation).
double Slack(int horizon, double r) { return 8.0 * horizon * kU * horizon * r; }

TEST(ReturnBounds, NoRangeIsNoBound) {
  const ReturnInterval b = ReturnBounds(RangeInfo(-kInf, kInf), 10, 0.99);
  EXPECT_EQ(b.low, -kInf);
  EXPECT_EQ(b.high, kInf);
}

TEST(ReturnBounds, UndiscountedPositiveRange) {
  // lq's [1, 2], T = 10, gamma = 1: S = 10, so [0, 20] widened by the slack
  // (rewards >= 1 > 0: the lower side is min(0, 1) S = 0, exactly).
  const ReturnInterval b = ReturnBounds(RangeInfo(1.0, 2.0), 10, 1.0);
  EXPECT_EQ(b.low, 0.0);
  EXPECT_DOUBLE_EQ(b.high, 20.0 + Slack(10, 2.0));
  EXPECT_GT(b.high, 20.0);
  EXPECT_LT(b.high, 20.0 + 1e-12);
}

TEST(ReturnBounds, DiscountedSymmetricRange) {
  // [-1, 1], T = 3, gamma = 0.5: S = 1 + 0.5 + 0.25 = 1.75.
  const ReturnInterval b = ReturnBounds(RangeInfo(-1.0, 1.0), 3, 0.5);
  EXPECT_DOUBLE_EQ(b.low, -1.75 - Slack(3, 1.0));
  EXPECT_DOUBLE_EQ(b.high, 1.75 + Slack(3, 1.0));
  EXPECT_LT(b.low, -1.75);
  EXPECT_GT(b.high, 1.75);
}

TEST(ReturnBounds, DiscountedNegativeRange) {
  // [-4, -1], T = 2, gamma = 0.5: S = 1.5; the upper side is max(0, -1) S = 0
  // (an episode may end after one step, so -1.5 is no bound).
  const ReturnInterval b = ReturnBounds(RangeInfo(-4.0, -1.0), 2, 0.5);
  EXPECT_DOUBLE_EQ(b.low, -6.0 - Slack(2, 4.0));
  EXPECT_EQ(b.high, 0.0);
}

TEST(ReturnBounds, HalfInfiniteRangesBoundTheirFiniteSideExactly) {
  // synthetic's [-inf, 0]: no lower bound, and 0 exactly above (a sum of
  // non-positive terms stays <= 0, no slack needed).
  const ReturnInterval below = ReturnBounds(RangeInfo(-kInf, 0.0), 5, 0.9);
  EXPECT_EQ(below.low, -kInf);
  EXPECT_EQ(below.high, 0.0);
  // brush's [0, inf].
  const ReturnInterval above = ReturnBounds(RangeInfo(0.0, kInf), 30, 0.99);
  EXPECT_EQ(above.low, 0.0);
  EXPECT_EQ(above.high, kInf);
  // [-inf, 3], T = 4, gamma = 0.5: S = 1.875; the finite side keeps its slack.
  const ReturnInterval half = ReturnBounds(RangeInfo(-kInf, 3.0), 4, 0.5);
  EXPECT_EQ(half.low, -kInf);
  EXPECT_DOUBLE_EQ(half.high, 3.0 * 1.875 + Slack(4, 3.0));
}

TEST(ReturnBounds, TheWorstLegalSumStaysInsideAtALongHorizon) {
  // The rollout loop's own sum with every reward at the bound, T = 100000.
  for (const double gamma : {1.0, 0.999999, 0.99}) {
    constexpr int kT = 100000;
    const double r = 0.1;  // not a power of two: every product rounds
    double ret = 0.0, weight = 1.0;
    for (int t = 1; t <= kT; ++t) {
      ret += weight * r;
      weight *= gamma;
    }
    const ReturnInterval b = ReturnBounds(RangeInfo(-r, r), kT, gamma);
    EXPECT_LE(ret, b.high) << gamma;
    EXPECT_GE(-ret, b.low) << gamma;
    EXPECT_LT(b.high - ret, 1e-3 * ret) << "the slack is tiny next to the bound";
  }
}

// --- every built-in: random rollouts stay within the declared range

// A value of `p` drawn within its range: the default half of the time, else
// uniform on a finite range or the default scaled by e^N(0, 2) on a
// half-infinite one (clipped back in).
double DrawParam(const EnvParam& p, RandomStream& rng) {
  if (rng.Uniform() < 0.5) return p.default_value;
  double v;
  if (std::isfinite(p.min) && std::isfinite(p.max)) {
    v = p.min + (p.max - p.min) * rng.Uniform();
  } else {
    const double base = p.default_value != 0.0 ? p.default_value : 1.0;
    v = base * std::exp(2.0 * rng.Normal());
  }
  if (v < p.min || (p.min_exclusive && v <= p.min)) v = p.default_value;
  if (v > p.max || (p.max_exclusive && v >= p.max)) v = p.default_value;
  return v;
}

// Episodes of `name` with random parameters and random actions (normal, of
// a random scale from 1e-3 to 1e4 per episode, sometimes held constant):
// every finite reward (RolloutRunner rejects the others) within the
// declared range. `fixed` parameters are not drawn. Returns how many
// rewards were checked.
int64_t CheckRandomEpisodes(const std::string& name, int episodes, int steps,
                            const std::map<std::string, double>& fixed = {}) {
  const EnvironmentRegistry& registry = EnvironmentRegistry::Global();
  const EnvironmentInfo info = *registry.Info(name);
  EXPECT_TRUE(info.has_reward_range()) << name << " declares no reward range";
  EXPECT_TRUE(ValidateEnvironmentInfo(info).ok()) << name;
  RandomStream draws(27, 4, 0, StreamId::kEnvironmentSetup);
  int64_t checked = 0;
  for (int e = 0; e < episodes; ++e) {
    EnvSpec spec{name, {}};
    for (const EnvParam& p : info.params) spec.params[p.name] = DrawParam(p, draws);
    for (const auto& [param, value] : fixed) spec.params[param] = value;
    absl::StatusOr<std::unique_ptr<Environment>> env = registry.Create(spec);
    if (!env.ok()) continue;  // e.g. brush's r_max < r_min
    RandomStream rng(27, 4, static_cast<uint64_t>(e),
                     e % 2 == 0 ? StreamId::kRollout : StreamId::kTestRollout);
    Eigen::VectorXd state(info.state_dim), action(info.action_dim);
    (*env)->Reset(rng, &state);
    const double scale = std::pow(10.0, -3.0 + 7.0 * draws.Uniform());
    const bool constant = draws.Uniform() < 0.3;
    for (int i = 0; i < info.action_dim; ++i) action[i] = scale * draws.Normal();
    for (int t = 1; t <= steps && state.allFinite(); ++t) {
      if (!constant) {
        for (int i = 0; i < info.action_dim; ++i) action[i] = scale * draws.Normal();
      }
      const StepOutcome out = (*env)->Step(action, rng, &state);
      if (!std::isfinite(out.reward)) break;
      ++checked;
      EXPECT_GE(out.reward, info.reward_min) << name << " episode " << e << " step " << t;
      EXPECT_LE(out.reward, info.reward_max) << name << " episode " << e << " step " << t;
      if (out.done) break;
    }
  }
  return checked;
}

// RolloutRunner's returns of random thetas at the environment's defaults
// within ReturnBounds.
void CheckRunnerReturns(const std::string& name, int episodes) {
  const EnvironmentInfo info = *EnvironmentRegistry::Global().Info(name);
  RolloutProblem problem;
  problem.env = {name, {}};
  problem.horizon = info.defaults.horizon;
  problem.discount = info.defaults.discount;
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  ASSERT_TRUE(runner.ok()) << runner.status();
  const ReturnInterval bounds = ReturnBounds(info, problem.horizon, problem.discount);
  RandomStream draws(27, 5, 0, StreamId::kEnvironmentSetup);
  Eigen::VectorXd theta((*runner)->num_params());
  for (int e = 0; e < episodes; ++e) {
    const double scale = std::pow(10.0, -2.0 + 4.0 * draws.Uniform());
    for (int i = 0; i < theta.size(); ++i) theta[i] = scale * draws.Normal();
    RandomStream rng(27, 5, static_cast<uint64_t>(e), StreamId::kRollout);
    absl::StatusOr<RolloutResult> r = (*runner)->Run(theta, rng);
    if (!r.ok()) continue;  // non-finite: never an answer
    EXPECT_GE(r->ret, bounds.low) << name << " episode " << e;
    EXPECT_LE(r->ret, bounds.high) << name << " episode " << e;
  }
}

TEST(BuiltInRewardRange, EveryBuiltInIsCoveredHere) {
  // A new built-in needs its range derived and a test below.
  EXPECT_THAT(EnvironmentRegistry::Global().Names(),
              ::testing::ElementsAre("brush", "lq", "mountain-car", "synthetic"));
}

TEST(BuiltInRewardRange, Lq) {
  const EnvironmentInfo info = *EnvironmentRegistry::Global().Info("lq");
  EXPECT_EQ(info.reward_min, 1.0);
  EXPECT_EQ(info.reward_max, 2.0);
  EXPECT_GT(CheckRandomEpisodes("lq", 400, 50), 10000);
  CheckRunnerReturns("lq", 200);
}

TEST(BuiltInRewardRange, MountainCar) {
  const EnvironmentInfo info = *EnvironmentRegistry::Global().Info("mountain-car");
  EXPECT_EQ(info.reward_min, -1.0);
  EXPECT_EQ(info.reward_max, 1.0);
  EXPECT_GT(CheckRandomEpisodes("mountain-car", 400, 100), 10000);
  CheckRunnerReturns("mountain-car", 200);
}

TEST(BuiltInRewardRange, Synthetic) {
  const EnvironmentInfo info = *EnvironmentRegistry::Global().Info("synthetic");
  EXPECT_EQ(info.reward_min, -kInf);
  EXPECT_EQ(info.reward_max, 0.0);
  // step_us 0: its busy wait changes nothing but the time.
  EXPECT_GT(CheckRandomEpisodes("synthetic", 400, 20, {{"step_us", 0.0}}), 4000);
  CheckRunnerReturns("synthetic", 200);
}

TEST(BuiltInRewardRange, Brush) {
  const EnvironmentInfo info = *EnvironmentRegistry::Global().Info("brush");
  EXPECT_EQ(info.reward_min, 0.0);
  EXPECT_EQ(info.reward_max, kInf);
  EXPECT_GT(CheckRandomEpisodes("brush", 300, 30), 3000);
  CheckRunnerReturns("brush", 100);
}

}  // namespace
}  // namespace rpgpe
