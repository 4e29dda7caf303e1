// The plugin ABI's revisions (common/include/rpgpe/env_plugin.h): a plugin
// built with the version-1 header (tests/support/abi_v1, the header as it
// was) still loads and is the very environment it was, digest and
// fingerprint included; version 2's action space (the Discrete(2) cart-pole
// of examples/plugins/cartpole) reaches the policy and the rollout loop; an
// invalid action space is refused naming the field.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "common/env_plugin_loader.h"
#include "common/environment.h"
#include "common/environment_fingerprint.h"
#include "common/policy.h"
#include "common/random.h"
#include "common/rollout.h"
#include "tests/support/process.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::PluginPath;
using ::rpgpe::testing::RunCommand;
using ::testing::HasSubstr;

// What cartpole.so's descriptor and probe rollouts hashed to at d987414,
// before the ABI's second version (`rpgpe envs --local --plugin cartpole.so
// --output json`).
constexpr char kCartpoleDigest[] = "d1:45fa7a9f673e5366";
constexpr char kCartpoleFingerprint[] = "p1:f6e7010754310f52";

// The three cart-poles, loaded once into the process-wide registry:
// "cartpole" (cartpole.so, this header), "cartpole-discrete"
// (cartpole_discrete.so). cartpole_abi_v1.so is the same source as
// cartpole.so built with the version-1 header, so it registers "cartpole"
// too: it goes into a registry of its own.
void LoadCartPolesOnce() {
  static const bool loaded = [] {
    EXPECT_TRUE(LoadEnvironmentPlugin(PluginPath("cartpole"), &EnvironmentRegistry::Global()).ok());
    EXPECT_TRUE(
        LoadEnvironmentPlugin(PluginPath("cartpole_discrete"), &EnvironmentRegistry::Global())
            .ok());
    return true;
  }();
  (void)loaded;
}

TEST(PluginAbi, ThisRpgpeSpeaksVersionTwo) { EXPECT_EQ(EnvironmentPluginAbiVersion(), 2u); }

TEST(PluginAbi, AVersionOnePluginLoadsAsTheEnvironmentItWas) {
  LoadCartPolesOnce();
  EnvironmentRegistry old_registry;
  std::string name;
  ASSERT_TRUE(LoadEnvironmentPlugin(PluginPath("cartpole_abi_v1"), &old_registry, &name).ok());
  EXPECT_EQ(name, "cartpole");
  absl::StatusOr<EnvironmentInfo> old_info = old_registry.Info("cartpole");
  absl::StatusOr<EnvironmentInfo> new_info = EnvironmentRegistry::Global().Info("cartpole");
  ASSERT_TRUE(old_info.ok() && new_info.ok());
  // Version 1 has no action space; rebuilt with the version-2 header, the
  // same source's zero-initialized fields declare none either.
  EXPECT_FALSE(old_info->declares_actions());
  EXPECT_FALSE(new_info->declares_actions());
  EXPECT_EQ(DescriptorDigest(*old_info), kCartpoleDigest);
  EXPECT_EQ(DescriptorDigest(*new_info), kCartpoleDigest);
  // The fingerprint of the version-2 build (the probes run through
  // RolloutRunner and its action map) is what it was.
  absl::StatusOr<std::string> fingerprint = EnvironmentFingerprint("cartpole");
  ASSERT_TRUE(fingerprint.ok()) << fingerprint.status();
  EXPECT_EQ(*fingerprint, kCartpoleFingerprint);
  // And the version-1 build's episodes are the version-2 build's, bit for bit.
  absl::StatusOr<std::unique_ptr<Environment>> old_env = old_registry.Create({"cartpole", {}});
  absl::StatusOr<std::unique_ptr<Environment>> new_env =
      EnvironmentRegistry::Global().Create({"cartpole", {}});
  ASSERT_TRUE(old_env.ok() && new_env.ok());
  RandomStream old_rng(7, 0, 0, StreamId::kRollout), new_rng(7, 0, 0, StreamId::kRollout);
  Eigen::VectorXd old_state(4), new_state(4), action(1);
  (*old_env)->Reset(old_rng, &old_state);
  (*new_env)->Reset(new_rng, &new_state);
  for (int t = 0; t < 50; ++t) {
    action[0] = 3.0 * std::sin(0.7 * t);
    const StepOutcome a = (*old_env)->Step(action, old_rng, &old_state);
    const StepOutcome b = (*new_env)->Step(action, new_rng, &new_state);
    ASSERT_EQ(a.done, b.done) << t;
    ASSERT_EQ(a.reward, b.reward) << t;
    for (int i = 0; i < 4; ++i) ASSERT_EQ(old_state[i], new_state[i]) << t << " " << i;
    if (a.done) break;
  }
}

// The same through the CLI binary: `rpgpe envs --local --plugin` on the
// version-1 build announces what the version-2 build does, and a job on it
// trains (`rpgpe local`) to the same history.
TEST(PluginAbi, TheCliServesAVersionOnePluginAsTheSameBuild) {
  const auto describe = [](const std::string& plugin) {
    const CommandResult r = RunCommand({BinDir() + "/rpgpe", "envs", "cartpole", "--local",
                                        "--plugin", PluginPath(plugin), "--output", "json"});
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return nlohmann::json::parse(r.out)["items"][0]["environment"];
  };
  const nlohmann::json v1 = describe("cartpole_abi_v1"), v2 = describe("cartpole");
  EXPECT_EQ(v1["fingerprint"], kCartpoleFingerprint);
  EXPECT_EQ(v1["digest"], v2["digest"]);
  EXPECT_EQ(v1["fingerprint"], v2["fingerprint"]);
  EXPECT_EQ(v1["discrete_actions"], 0);
  const auto train = [](const std::string& plugin) {
    const CommandResult r =
        RunCommand({BinDir() + "/rpgpe", "local", "--plugin", PluginPath(plugin), "--env",
                    "cartpole", "--samples", "6", "--iterations", "3", "--horizon", "60",
                    "--test-episodes", "2", "--seed", "4", "--output", "json"});
    EXPECT_EQ(r.exit_code, 0) << r.err;
    std::vector<nlohmann::json> lines;  // every record, less its wall time
    std::istringstream in(r.out);
    for (std::string line; std::getline(in, line);) {
      nlohmann::json record = nlohmann::json::parse(line);
      record.erase("seconds");
      lines.push_back(std::move(record));
    }
    EXPECT_EQ(lines.size(), 4u);  // 3 iterations and the result
    return lines;
  };
  EXPECT_EQ(train("cartpole_abi_v1"), train("cartpole"));
}

TEST(PluginAbi, VersionTwosDiscreteSpaceGivesThePolicyOneOutputPerAction) {
  LoadCartPolesOnce();
  absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info("cartpole-discrete");
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->discrete_actions, 2);
  EXPECT_EQ(info->action_dim, 1);
  EXPECT_TRUE(info->action_low.empty());
  absl::StatusOr<int> d = PolicyDimension(PolicySpec{}, *info);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(*d, 2 * 4);
  PolicySpec biased;
  biased.bias = true;
  d = PolicyDimension(biased, *info);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, 2 * 5);
}

// Discrete index 0 is a force of -force_max, 1 of +force_max: the same
// episodes, bit for bit, as the continuous cart-pole pushed by a constant
// action that its clipping turns into -force_max or +force_max.
TEST(PluginAbi, TheDiscreteCartPolesEpisodesAreTheContinuousOnesAtFullForce) {
  LoadCartPolesOnce();
  const auto run = [](const std::string& env, const std::vector<double>& theta) {
    RolloutProblem problem;
    problem.env = {env, {}};
    problem.policy.bias = true;  // theta's last column: a constant output
    problem.horizon = 500;
    problem.discount = 0.99;
    absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
    EXPECT_TRUE(runner.ok()) << runner.status();
    RandomStream rng(11, 3, 5, StreamId::kRollout);
    absl::StatusOr<RolloutResult> result = (*runner)->Run(
        Eigen::Map<const Eigen::VectorXd>(theta.data(), static_cast<Eigen::Index>(theta.size())),
        rng);
    EXPECT_TRUE(result.ok()) << result.status();
    return *result;
  };
  // Outputs (1, 0): index 0, force -10; outputs (0, 1): index 1, force +10.
  const RolloutResult left = run("cartpole-discrete", {0, 0, 0, 0, 1, 0, 0, 0, 0, 0});
  const RolloutResult right = run("cartpole-discrete", {0, 0, 0, 0, 0, 0, 0, 0, 0, 1});
  const RolloutResult pushed_left = run("cartpole", {0, 0, 0, 0, -100});
  const RolloutResult pushed_right = run("cartpole", {0, 0, 0, 0, 100});
  EXPECT_TRUE(SameResults({left, right}, {pushed_left, pushed_right}))
      << left.ret << "/" << left.steps << " " << right.ret << "/" << right.steps << " vs "
      << pushed_left.ret << "/" << pushed_left.steps << " " << pushed_right.ret << "/"
      << pushed_right.steps;
  // A pole pushed at full force falls within a few dozen steps.
  EXPECT_GT(left.steps, 1);
  EXPECT_LT(left.steps, 100);
}

// `rpgpe envs NAME` says what a descriptor declares of its actions.
TEST(PluginAbi, TheCliShowsTheDeclaredActionSpace) {
  const auto text = [](const std::string& plugin, const std::string& env) {
    const CommandResult r =
        RunCommand({BinDir() + "/rpgpe", "envs", env, "--local", "--plugin", PluginPath(plugin)});
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return r.out;
  };
  EXPECT_THAT(text("cartpole_discrete", "cartpole-discrete"),
              HasSubstr("actions: Discrete(2), the index of the largest of 2 policy outputs"));
  EXPECT_THAT(text("mountain_car_continuous", "mountain-car-continuous"),
              HasSubstr("actions clipped to: in [-1, 1]"));
  EXPECT_THAT(text("cartpole", "cartpole"), ::testing::Not(HasSubstr("actions")));
}

TEST(PluginAbi, AnInvalidActionSpaceIsRefusedNamingTheField) {
  EnvironmentRegistry registry;
  const std::string path = PluginPath("bad_actions_plugin");
  const absl::Status s = LoadEnvironmentPlugin(path, &registry);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr(path));
  EXPECT_THAT(s.message(), HasSubstr("action_dim: must be 1 with discrete_actions"));
  EXPECT_TRUE(registry.Names().empty());
}

}  // namespace
}  // namespace rpgpe
