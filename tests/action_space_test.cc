// Declared action spaces (common/action_space.h, EnvironmentInfo's
// action_low/action_high/discrete_actions) and RBF grids over observation
// bounds (common/policy.h's RbfGridFromBounds): the map itself, the
// descriptor's validation, the digest of descriptors that declare nothing
// (unchanged, so stored jobs still match their workers), the policy's outputs,
// and RolloutRunner stepping an environment with the mapped action.
#include "common/action_space.h"

#include <Eigen/Core>
#include <cmath>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "common/environment.h"
#include "common/environment_fingerprint.h"
#include "common/policy.h"
#include "common/random.h"
#include "common/rollout.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

constexpr double kNoBound = std::numeric_limits<double>::infinity();
constexpr double kNotANumber = std::numeric_limits<double>::quiet_NaN();

EnvironmentInfo ActionsInfo(int state_dim, int action_dim) {
  EnvironmentInfo info;
  info.name = "actions-test";
  info.state_dim = state_dim;
  info.action_dim = action_dim;
  return info;
}

Eigen::VectorXd VectorOf(std::vector<double> values) {
  return Eigen::Map<Eigen::VectorXd>(values.data(), static_cast<Eigen::Index>(values.size()));
}

// ------------------------------------------------------------- the map

TEST(ActionMap, NothingDeclaredIsTheIdentity) {
  const ActionMap map(ActionsInfo(2, 3));
  EXPECT_TRUE(map.identity());
  EXPECT_EQ(map.policy_outputs(), 3);
  Eigen::VectorXd action(3);
  map.Apply(VectorOf({7.0, -1e300, kNotANumber}), &action);
  EXPECT_EQ(action[0], 7.0);
  EXPECT_EQ(action[1], -1e300);
  EXPECT_TRUE(std::isnan(action[2]));
}

TEST(ActionMap, BoundsClipEachDimensionAndAnInfiniteSideIsNoBound) {
  EnvironmentInfo info = ActionsInfo(1, 3);
  info.action_low = {-1.0, -kNoBound, 0.0};
  info.action_high = {1.0, 2.0, kNoBound};
  const ActionMap map(info);
  EXPECT_FALSE(map.identity());
  Eigen::VectorXd action(3);
  map.Apply(VectorOf({5.0, -1e9, -3.0}), &action);
  EXPECT_EQ(action[0], 1.0);
  EXPECT_EQ(action[1], -1e9);  // no lower bound
  EXPECT_EQ(action[2], 0.0);
  map.Apply(VectorOf({-5.0, 9.0, 1e9}), &action);
  EXPECT_EQ(action[0], -1.0);
  EXPECT_EQ(action[1], 2.0);
  EXPECT_EQ(action[2], 1e9);  // no upper bound
  // Inside the bounds the output is passed bit for bit (-0.0 stays -0.0).
  map.Apply(VectorOf({-0.0, 0.25, 0.5}), &action);
  EXPECT_TRUE(std::signbit(action[0]));
  EXPECT_EQ(action[1], 0.25);
  EXPECT_EQ(action[2], 0.5);
  // A NaN output reaches the environment unchanged (it judges it).
  map.Apply(VectorOf({kNotANumber, 0.0, 0.0}), &action);
  EXPECT_TRUE(std::isnan(action[0]));
}

TEST(ActionMap, DiscreteIsTheIndexOfTheLargestOutputTheFirstOfEquals) {
  EnvironmentInfo info = ActionsInfo(2, 1);
  info.discrete_actions = 4;
  const ActionMap map(info);
  EXPECT_TRUE(map.discrete());
  EXPECT_EQ(map.policy_outputs(), 4);
  EXPECT_EQ(map.action_dim(), 1);
  Eigen::VectorXd action(1);
  map.Apply(VectorOf({0.1, 0.7, -2.0, 0.3}), &action);
  EXPECT_EQ(action[0], 1.0);
  map.Apply(VectorOf({0.5, 0.5, 0.5, 0.5}), &action);
  EXPECT_EQ(action[0], 0.0);
  map.Apply(VectorOf({-1.0, 2.0, 2.0, 1.0}), &action);
  EXPECT_EQ(action[0], 1.0);
  // NaN is never the largest; all NaN is 0.
  EXPECT_EQ(ActionMap::ArgMax(VectorOf({kNotANumber, -5.0, kNotANumber, -6.0})), 1);
  EXPECT_EQ(ActionMap::ArgMax(VectorOf({kNotANumber, kNotANumber})), 0);
  EXPECT_EQ(ActionMap::ArgMax(VectorOf({-kNoBound, -1e308})), 1);
}

// ------------------------------------------------------------- validation

TEST(ActionSpaceValidation, DescriptorsNamingTheFieldAndTheAcceptedRange) {
  struct Case {
    std::string what;
    EnvironmentInfo info;
    std::string message;
  };
  std::vector<Case> cases;
  {
    EnvironmentInfo info = ActionsInfo(2, 2);
    info.action_low = {-1.0};
    info.action_high = {1.0};
    cases.push_back({"one bound for two dimensions", info, "one per action dimension (2), got 1"});
  }
  {
    EnvironmentInfo info = ActionsInfo(2, 1);
    info.action_low = {-1.0};
    cases.push_back({"low without high", info, "both be given, or neither"});
  }
  {
    EnvironmentInfo info = ActionsInfo(2, 1);
    info.action_low = {1.0};
    info.action_high = {-1.0};
    cases.push_back({"unordered", info, "action bounds[0]: need low <= high"});
  }
  {
    EnvironmentInfo info = ActionsInfo(2, 1);
    info.action_low = {kNotANumber};
    info.action_high = {1.0};
    cases.push_back({"NaN", info, "no NaN"});
  }
  {
    EnvironmentInfo info = ActionsInfo(2, 1);
    info.discrete_actions = 1;
    cases.push_back({"Discrete(1)", info,
                     "discrete_actions: must be 0 (continuous actions) or in "
                     "[2, 65536], got 1"});
  }
  {
    EnvironmentInfo info = ActionsInfo(2, 1);
    info.discrete_actions = -3;
    cases.push_back({"negative", info, "discrete_actions"});
  }
  {
    EnvironmentInfo info = ActionsInfo(2, 2);
    info.discrete_actions = 3;
    cases.push_back({"two indices", info, "action_dim: must be 1 with discrete_actions"});
  }
  {
    EnvironmentInfo info = ActionsInfo(2, 1);
    info.discrete_actions = 3;
    info.action_low = {0.0};
    info.action_high = {1.0};
    cases.push_back({"bounds on a discrete space", info, "must be empty with discrete_actions"});
  }
  {
    EnvironmentInfo info = ActionsInfo(2, 1);
    info.observation_low = {0.0, kNotANumber};
    info.observation_high = {1.0, 1.0};
    cases.push_back({"NaN observation bound", info, "observation bounds[1]"});
  }
  for (const Case& c : cases) {
    const absl::Status s = ValidateEnvironmentInfo(c.info);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << c.what;
    EXPECT_THAT(s.message(), HasSubstr(c.message)) << c.what;
  }
  EnvironmentInfo fine = ActionsInfo(2, 1);
  fine.discrete_actions = 65536;
  fine.observation_low = {-kNoBound, 0.0};  // an infinite side is "unbounded", not an error
  fine.observation_high = {kNoBound, 0.0};
  EXPECT_TRUE(ValidateEnvironmentInfo(fine).ok());
}

// ------------------------------------------------------------- digests

// What the built-ins' descriptors hashed to before action spaces existed
// (`rpgpe envs --local --output json` at d987414): a descriptor that declares
// nothing keeps its digest, and the probe rollouts their fingerprint, so the
// jobs stored with them still find their workers.
TEST(ActionSpaceDigest, DescriptorsThatDeclareNothingKeepTheirDigestsAndFingerprints) {
  const std::vector<std::vector<std::string>> before = {
      {"brush", "d1:85d7f72b95f20c05", "p1:286322cfe6b4c5e9"},
      {"lq", "d1:c95564d519f95aea", "p1:ae2716f74a8f88cf"},
      {"mountain-car", "d1:a52746e3951b82a7", "p1:51e349b8031ff953"},
      {"synthetic", "d1:b9f5166898cf67b7", "p1:ad85367acc961168"},
  };
  for (const std::vector<std::string>& env : before) {
    absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(env[0]);
    ASSERT_TRUE(info.ok()) << info.status();
    EXPECT_FALSE(info->declares_actions()) << env[0];
    EXPECT_EQ(DescriptorDigest(*info), env[1]) << env[0];
    absl::StatusOr<std::string> fingerprint = EnvironmentFingerprint(env[0]);
    ASSERT_TRUE(fingerprint.ok()) << fingerprint.status();
    EXPECT_EQ(*fingerprint, env[2]) << env[0];
  }
}

TEST(ActionSpaceDigest, EveryDeclaredFieldChangesTheDigest) {
  const EnvironmentInfo plain = ActionsInfo(2, 1);
  EnvironmentInfo bounded = plain;
  bounded.action_low = {-1.0};
  bounded.action_high = {1.0};
  EnvironmentInfo wider = bounded;
  wider.action_high = {2.0};
  EnvironmentInfo discrete = plain;
  discrete.discrete_actions = 2;
  EnvironmentInfo discrete3 = plain;
  discrete3.discrete_actions = 3;
  const std::vector<std::string> digests = {DescriptorDigest(plain), DescriptorDigest(bounded),
                                            DescriptorDigest(wider), DescriptorDigest(discrete),
                                            DescriptorDigest(discrete3)};
  for (size_t i = 0; i < digests.size(); ++i) {
    for (size_t j = i + 1; j < digests.size(); ++j) EXPECT_NE(digests[i], digests[j]) << i << j;
  }
}

// ------------------------------------------------------------- policies

TEST(ActionSpacePolicy, ADiscreteSpaceOfNActionsGivesThePolicyNOutputs) {
  EnvironmentInfo info = ActionsInfo(3, 1);
  info.discrete_actions = 4;
  PolicySpec linear;
  absl::StatusOr<int> d = PolicyDimension(linear, info);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(*d, 4 * 3);
  PolicySpec mlp;
  mlp.kind = "mlp";
  mlp.hidden = {5};
  d = PolicyDimension(mlp, info);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(*d, 3 * 5 + 5 + 5 * 4 + 4);
  // Bounds do not change the outputs.
  EnvironmentInfo bounded = ActionsInfo(3, 2);
  bounded.action_low = {-1.0, -1.0};
  bounded.action_high = {1.0, 1.0};
  d = PolicyDimension(linear, bounded);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(*d, 2 * 3);
}

// ------------------------------------------------------------- RBF grids

TEST(RbfGridFromBounds, KCentresPerDimensionSpacedEvenlyWithTheSpacingAsWidth) {
  EnvironmentInfo info = ActionsInfo(2, 1);
  info.observation_low = {-1.0, 0.0};
  info.observation_high = {1.0, 8.0};
  absl::StatusOr<RbfGrid> grid = RbfGridFromBounds(info, 5);
  ASSERT_TRUE(grid.ok()) << grid.status();
  EXPECT_THAT(grid->centers[0], ElementsAre(-1.0, -0.5, 0.0, 0.5, 1.0));
  EXPECT_THAT(grid->centers[1], ElementsAre(0.0, 2.0, 4.0, 6.0, 8.0));
  EXPECT_THAT(grid->widths, ElementsAre(0.5, 2.0));
  grid = RbfGridFromBounds(info, 1);
  ASSERT_TRUE(grid.ok()) << grid.status();
  EXPECT_THAT(grid->centers[0], ElementsAre(0.0));
  EXPECT_THAT(grid->centers[1], ElementsAre(4.0));
  EXPECT_THAT(grid->widths, ElementsAre(1.0, 4.0));
  // A degenerate dimension gets width 1.
  info.observation_low[1] = info.observation_high[1] = 3.0;
  grid = RbfGridFromBounds(info, 3);
  ASSERT_TRUE(grid.ok()) << grid.status();
  EXPECT_THAT(grid->centers[1], ElementsAre(3.0, 3.0, 3.0));
  EXPECT_EQ(grid->widths[1], 1.0);
}

TEST(RbfGridFromBounds, ErrorsNameTheUnboundedDimensionsAndTheSizeLimit) {
  EnvironmentInfo info = ActionsInfo(4, 1);
  absl::Status s = RbfGridFromBounds(info, 5).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("policy.rbf_centers"));
  EXPECT_THAT(s.message(), HasSubstr("declares no observation bounds"));
  info.observation_low = {-2.4, -kNoBound, -0.21, -kNoBound};
  info.observation_high = {2.4, kNoBound, 0.21, kNoBound};
  s = RbfGridFromBounds(info, 5).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("infinite in state dimensions 1, 3"));
  info.observation_low = {0, 0, 0, 0};
  info.observation_high = {1, 1, 1, 1};
  EXPECT_TRUE(RbfGridFromBounds(info, 16).ok());  // 16^4 = 65536 kernels
  s = RbfGridFromBounds(info, 17).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("policy.rbf_grid"));
  EXPECT_THAT(s.message(), HasSubstr("more than 65536 kernels"));
  for (int k : {0, -1, kMaxRbfGridPerDimension + 1}) {
    s = RbfGridFromBounds(info, k).status();
    EXPECT_THAT(s.message(), HasSubstr("policy.rbf_grid: must be in [1, 4096]")) << k;
  }
}

// The kernels of a grid from the bounds against their closed form:
// phi_k(s) = exp(-sum_i ((s_i - c_i) / w_i)^2 / 2), the first dimension
// slowest; rbf_width scales every width.
TEST(RbfGridFromBounds, TheFeatureMapEvaluatesPerDimensionKernels) {
  EnvironmentInfo info = ActionsInfo(2, 1);
  info.observation_low = {-1.0, 0.0};
  info.observation_high = {1.0, 8.0};
  for (double scale : {1.0, 0.5}) {
    PolicySpec spec;
    spec.features = "rbf";
    spec.rbf_grid = 3;
    spec.rbf_width = scale;
    absl::StatusOr<std::unique_ptr<FeatureMap>> phi = MakeFeatureMap(spec, info);
    ASSERT_TRUE(phi.ok()) << phi.status();
    ASSERT_EQ((*phi)->output_dim(), 9);
    const Eigen::VectorXd s = VectorOf({0.3, 5.0});
    Eigen::VectorXd out(9);
    (*phi)->Map(s, &out);
    const double c0[3] = {-1.0, 0.0, 1.0}, c1[3] = {0.0, 4.0, 8.0};
    const double w0 = 1.0 * scale, w1 = 4.0 * scale;
    for (int a = 0; a < 3; ++a) {
      for (int b = 0; b < 3; ++b) {
        const double z0 = (s[0] - c0[a]) / w0, z1 = (s[1] - c1[b]) / w1;
        // The widths are powers of two, so the map's (c - s) * (1 / w) and
        // this (s - c) / w are the same numbers up to sign, summed in the
        // same order: the same bits.
        EXPECT_EQ(out[3 * a + b], std::exp(-0.5 * (z0 * z0 + z1 * z1)))
            << scale << " " << a << " " << b;
      }
    }
  }
  // Explicit per-dimension widths win over the grid's spacing.
  PolicySpec spec;
  spec.features = "rbf";
  spec.rbf_grid = 2;
  spec.rbf_widths = {0.5, 0.25};
  absl::StatusOr<std::unique_ptr<FeatureMap>> phi = MakeFeatureMap(spec, info);
  ASSERT_TRUE(phi.ok()) << phi.status();
  Eigen::VectorXd out(4);
  (*phi)->Map(VectorOf({-1.0, 8.0}), &out);         // centres (-1, 0) (-1, 8) (1, 0) (1, 8)
  EXPECT_EQ(out[1], 1.0);                           // at the centre (-1, 8)
  EXPECT_EQ(out[0], std::exp(-0.5 * 32.0 * 32.0));  // (8 - 0) / 0.25 = 32 exactly
  // Errors name the field.
  spec.rbf_widths = {0.5};
  EXPECT_THAT(MakeFeatureMap(spec, info).status().message(),
              HasSubstr("policy.rbf_widths: need one width per state dimension (2), got 1"));
  spec.rbf_widths = {0.5, -1.0};
  EXPECT_THAT(MakeFeatureMap(spec, info).status().message(),
              HasSubstr("policy.rbf_widths[1]: must be finite and > 0"));
  spec.rbf_widths.clear();
  spec.rbf_centers = {{0.0}, {1.0}};
  EXPECT_THAT(MakeFeatureMap(spec, info).status().message(),
              HasSubstr("policy.rbf_grid: give rbf_grid"));
}

TEST(RbfGridFromBounds, UsedOnlyWhenNeitherTheJobNorTheEnvironmentGivesCentres) {
  // Mountain car has a default grid: rbf without centres keeps it (its
  // histories do not change); rbf_grid asks for a grid from its bounds.
  absl::StatusOr<EnvironmentInfo> car = EnvironmentRegistry::Global().Info("mountain-car");
  ASSERT_TRUE(car.ok());
  ASSERT_FALSE(car->defaults.default_rbf_centers.empty());
  PolicySpec spec;
  spec.features = "rbf";
  absl::StatusOr<std::unique_ptr<FeatureMap>> phi = MakeFeatureMap(spec, *car);
  ASSERT_TRUE(phi.ok());
  int64_t kernels = 1;
  for (const auto& grid : car->defaults.default_rbf_centers) kernels *= grid.size();
  EXPECT_EQ((*phi)->output_dim(), kernels + (car->defaults.bias ? 1 : 0));
  spec.rbf_grid = 4;
  phi = MakeFeatureMap(spec, *car);
  ASSERT_TRUE(phi.ok()) << phi.status();
  EXPECT_EQ((*phi)->output_dim(), 16 + (car->defaults.bias ? 1 : 0));
  // Without a default grid and without bounds: the error names what to give.
  PolicySpec lq;
  lq.features = "rbf";
  EXPECT_THAT(MakePolicy(lq, "lq").status().message(), HasSubstr("declares no observation bounds"));
}

// ------------------------------------------------------------- rollouts

// Records the actions Step receives; the reward is action[0], the state 1.
class RecordsActions : public Environment {
 public:
  explicit RecordsActions(int action_dim) : action_dim_(action_dim) {}
  int state_dim() const override { return 1; }
  int action_dim() const override { return action_dim_; }
  void Reset(RandomStream&, Eigen::VectorXd* state) override { (*state)[0] = 1.0; }
  StepOutcome Step(const Eigen::VectorXd& action, RandomStream&, Eigen::VectorXd*) override {
    seen().push_back(std::vector<double>(action.data(), action.data() + action.size()));
    return {.reward = action[0], .done = false};
  }
  static std::vector<std::vector<double>>& seen() {
    static std::vector<std::vector<double>> actions;
    return actions;
  }

 private:
  const int action_dim_;
};

void RegisterRecorders() {
  static const bool registered = [] {
    EnvironmentInfo clipped = ActionsInfo(1, 2);
    clipped.name = "records-clipped-actions";
    clipped.action_low = {-1.0, -kNoBound};
    clipped.action_high = {1.0, 0.5};
    EnvironmentRegistry::Global().Register(
        clipped, [](const EnvSpec&) -> absl::StatusOr<std::unique_ptr<Environment>> {
          return std::make_unique<RecordsActions>(2);
        });
    EnvironmentInfo discrete = ActionsInfo(1, 1);
    discrete.name = "records-discrete-actions";
    discrete.discrete_actions = 3;
    EnvironmentRegistry::Global().Register(
        discrete, [](const EnvSpec&) -> absl::StatusOr<std::unique_ptr<Environment>> {
          return std::make_unique<RecordsActions>(1);
        });
    return true;
  }();
  (void)registered;
}

TEST(ActionSpaceRollout, StepReceivesTheClippedActionAndTheReturnIsItsReward) {
  RegisterRecorders();
  RolloutProblem problem;
  problem.env = {"records-clipped-actions", {}};
  problem.horizon = 2;
  problem.discount = 1.0;
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  ASSERT_TRUE(runner.ok()) << runner.status();
  ASSERT_EQ((*runner)->num_params(), 2);  // identity features of the state 1: a = theta
  RecordsActions::seen().clear();
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  absl::StatusOr<RolloutResult> r = (*runner)->Run(VectorOf({3.0, 7.0}), rng);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->ret, 2.0);  // two steps of reward clip(3) = 1
  ASSERT_EQ(RecordsActions::seen().size(), 2u);
  EXPECT_THAT(RecordsActions::seen()[0], ElementsAre(1.0, 0.5));
  RecordsActions::seen().clear();
  r = (*runner)->Run(VectorOf({-0.25, -9.0}), rng);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->ret, -0.5);
  EXPECT_THAT(RecordsActions::seen()[0], ElementsAre(-0.25, -9.0));
}

TEST(ActionSpaceRollout, ADiscreteEnvironmentReceivesTheIndexOfTheLargestOutput) {
  RegisterRecorders();
  RolloutProblem problem;
  problem.env = {"records-discrete-actions", {}};
  problem.horizon = 1;
  problem.discount = 1.0;
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  ASSERT_TRUE(runner.ok()) << runner.status();
  ASSERT_EQ((*runner)->num_params(), 3);  // 3 outputs of one feature
  for (const auto& [theta, index] : std::vector<std::pair<std::vector<double>, double>>{
           {{0.1, 0.9, 0.2}, 1.0}, {{2.0, -1.0, 2.0}, 0.0}, {{-3.0, -2.0, -1.0}, 2.0}}) {
    RecordsActions::seen().clear();
    RandomStream rng(1, 0, 0, StreamId::kRollout);
    absl::StatusOr<RolloutResult> r = (*runner)->Run(VectorOf(theta), rng);
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ(r->ret, index);
    ASSERT_EQ(RecordsActions::seen().size(), 1u);
    EXPECT_THAT(RecordsActions::seen()[0], ElementsAre(index));
  }
}

}  // namespace
}  // namespace rpgpe
