// Environment plugins (common/include/rpgpe/env_plugin.h): loading and its
// errors, the cart-pole example's dynamics against closed forms and its
// determinism, `rpgpe local --plugin` and `rpgpe envs --local --plugin`, and
// the worker's plugin hosts (worker/plugin_sandbox.h): a real rpgpe-worker,
// driven by a coordinator of the test's own (FakeHub), survives a plugin
// that crashes and answers the chunk with FAILED_PRECONDITION naming the
// plugin, the environment, the iteration, the sample and the signal; and
// PluginSandboxBackend itself on the rollout budget: a host whose step never
// returns is killed and the batch answered with RolloutBudgetExceeded.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "common/env_plugin_loader.h"
#include "common/environment.h"
#include "common/random.h"
#include "common/rollout.h"
#include "common/rollout_backend.h"
#include "common/search_distribution.h"
#include "proto/convert.h"
#include "tests/support/process.h"
#include "tests/support/session.h"
#include "worker/plugin_sandbox.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::ChildProcess;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::FakeHub;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::MillisecondsSince;
using ::rpgpe::testing::PluginPath;
using ::rpgpe::testing::RunCommand;
using ::testing::HasSubstr;

// The plugins loaded once into the process-wide registry (it may not be
// changed while shared; a second load of one name is AlreadyExists).
void LoadGlobalPluginsOnce() {
  static const bool loaded = [] {
    EXPECT_TRUE(LoadEnvironmentPlugin(PluginPath("cartpole"), &EnvironmentRegistry::Global()).ok());
    EXPECT_TRUE(
        LoadEnvironmentPlugin(PluginPath("crashing_plugin"), &EnvironmentRegistry::Global()).ok());
    EXPECT_TRUE(
        LoadEnvironmentPlugin(PluginPath("looping_plugin"), &EnvironmentRegistry::Global()).ok());
    return true;
  }();
  (void)loaded;
}

// ------------------------------------------------------------- loading

TEST(PluginLoading, AMissingFileIsNotFoundNamingThePath) {
  EnvironmentRegistry registry;
  const absl::Status s = LoadEnvironmentPlugin("/nonexistent/dir/env.so", &registry);
  EXPECT_EQ(s.code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(s.message(), HasSubstr("/nonexistent/dir/env.so"));
  EXPECT_THAT(s.message(), HasSubstr("no such file"));
  EXPECT_TRUE(registry.Names().empty());
}

TEST(PluginLoading, ALibraryWithoutTheEntryPointIsRefused) {
  EnvironmentRegistry registry;
  const std::string path = PluginPath("not_a_plugin");
  const absl::Status s = LoadEnvironmentPlugin(path, &registry);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr(path));
  EXPECT_THAT(s.message(), HasSubstr("does not export rpgpe_env_plugin_v1"));
}

TEST(PluginLoading, AFileThatIsNoLibraryIsRefusedWithDlopensMessage) {
  const std::string dir = MakeTempDir("rpgpe-plugin-text");
  const std::string path = dir + "/text.so";
  {
    std::ofstream out(path);
    out << "not an ELF file\n";
  }
  EnvironmentRegistry registry;
  const absl::Status s = LoadEnvironmentPlugin(path, &registry);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr(path));
  EXPECT_THAT(s.message(), HasSubstr("cannot load"));
}

TEST(PluginLoading, AWrongAbiVersionNamesThePathAndBothVersions) {
  EnvironmentRegistry registry;
  const std::string path = PluginPath("wrong_abi_plugin");
  const absl::Status s = LoadEnvironmentPlugin(path, &registry);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr(path));
  EXPECT_THAT(s.message(), HasSubstr("ABI version 99"));
  EXPECT_THAT(s.message(), HasSubstr("speaks version 1 to 2"));
  EXPECT_EQ(EnvironmentPluginAbiVersion(), 2u);
  EXPECT_TRUE(registry.Names().empty());
}

TEST(PluginLoading, AnInvalidDescriptorGivesValidateEnvironmentInfosMessage) {
  EnvironmentRegistry registry;
  const std::string path = PluginPath("bad_descriptor_plugin");
  const absl::Status s = LoadEnvironmentPlugin(path, &registry);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr(path));
  EXPECT_THAT(s.message(), HasSubstr("params.gain"));
  EXPECT_THAT(s.message(), HasSubstr("the default is outside its own range"));
  EXPECT_TRUE(registry.Names().empty());
}

TEST(PluginLoading, AnEnvironmentNameIsRegisteredOnce) {
  EnvironmentRegistry registry;
  ASSERT_TRUE(LoadEnvironmentPlugin(PluginPath("cartpole"), &registry).ok());
  const absl::Status again = LoadEnvironmentPlugin(PluginPath("cartpole"), &registry);
  EXPECT_EQ(again.code(), absl::StatusCode::kAlreadyExists);
  EXPECT_THAT(again.message(), HasSubstr("'cartpole' is already registered"));
}

TEST(PluginLoading, TheDescriptorBecomesTheEnvironmentInfo) {
  EnvironmentRegistry registry;
  std::map<std::string, std::string> plugin_of_env;
  ASSERT_TRUE(LoadEnvironmentPlugins({PluginPath("cartpole"), PluginPath("crashing_plugin")},
                                     &registry, &plugin_of_env)
                  .ok());
  EXPECT_EQ(plugin_of_env.at("cartpole"), PluginPath("cartpole"));
  EXPECT_EQ(plugin_of_env.at("crashy"), PluginPath("crashing_plugin"));
  absl::StatusOr<EnvironmentInfo> info = registry.Info("cartpole");
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->version, "1");
  EXPECT_EQ(info->state_dim, 4);
  EXPECT_EQ(info->action_dim, 1);
  EXPECT_EQ(info->defaults.horizon, 500);
  EXPECT_EQ(info->defaults.discount, 0.99);
  EXPECT_EQ(info->defaults.features, "identity");
  std::vector<std::string> names;
  for (const EnvParam& p : info->params) names.push_back(p.name);
  EXPECT_THAT(names, ::testing::ElementsAre("dt", "force_max", "gravity", "length", "masscart",
                                            "masspole", "theta_threshold", "x_threshold"));
  EXPECT_EQ(info->DefaultParams().at("force_max"), 10.0);
  EXPECT_EQ(info->DefaultParams().at("gravity"), 9.8);
  EXPECT_EQ(info->observation_low.size(), 4u);
  EXPECT_EQ(info->observation_high[0], 2.4);
  // cartpole exports the optional reward range (1 per step); the crashy
  // plugin, built without it, loads as before with no range.
  EXPECT_EQ(info->reward_min, 1.0);
  EXPECT_EQ(info->reward_max, 1.0);
  absl::StatusOr<EnvironmentInfo> crashy = registry.Info("crashy");
  ASSERT_TRUE(crashy.ok()) << crashy.status();
  EXPECT_FALSE(crashy->has_reward_range());
  // The schema's ranges check a job's parameters with the usual messages.
  absl::StatusOr<std::map<std::string, double>> bad =
      ResolveEnvParams(*info, {{"force_max", -1.0}});
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(bad.status().message(), HasSubstr("env.params.force_max: must be finite and > 0"));
}

// ------------------------------------------------------- cart-pole dynamics

class CartPole : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(LoadEnvironmentPlugin(PluginPath("cartpole"), &registry_).ok());
  }
  std::unique_ptr<Environment> Make(std::map<std::string, double> params = {}) {
    absl::StatusOr<std::unique_ptr<Environment>> env = registry_.Create({"cartpole", params});
    EXPECT_TRUE(env.ok()) << env.status();
    return env.ok() ? *std::move(env) : nullptr;
  }
  EnvironmentRegistry registry_;
};

// |computed - exact| <= 16 u |exact|: each quantity is at most a dozen
// correctly rounded operations from exact inputs, each a relative error of
// at most u = 2^-53.
void ExpectClose(double computed, double exact) {
  const double u = std::ldexp(1.0, -53);
  EXPECT_NEAR(computed, exact, 16 * u * std::abs(exact)) << "exact " << exact;
}

// From rest with the full force F = 10 (Gymnasium's constants): sin = 0 and
// cos = 1, so temp = F / 1.1 = 100/11, the denominator is
// l (4/3 - 0.1/1.1) = 41/66, theta'' = -600/41, x'' = 100/11 + 300/451 =
// 4400/451; one Euler step of dt = 0.02 leaves x = theta = 0 and gives
// x' = 88/451, theta' = -12/41.
TEST_F(CartPole, OneStepFromRestMatchesTheClosedForm) {
  std::unique_ptr<Environment> env = Make();
  ASSERT_NE(env, nullptr);
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  Eigen::VectorXd state = Eigen::VectorXd::Zero(4), action(1);
  action << 10.0;
  const StepOutcome outcome = env->Step(action, rng, &state);
  EXPECT_EQ(state[0], 0.0);
  ExpectClose(state[1], 88.0 / 451.0);
  EXPECT_EQ(state[2], 0.0);
  ExpectClose(state[3], -12.0 / 41.0);
  EXPECT_EQ(outcome.reward, 1.0);
  EXPECT_FALSE(outcome.done);

  // The force is clipped to [-force_max, force_max]: 25 acts as 10, and
  // -25 as -10 (the mirror image).
  Eigen::VectorXd clipped = Eigen::VectorXd::Zero(4);
  action << 25.0;
  env->Step(action, rng, &clipped);
  EXPECT_EQ(clipped, state);
  Eigen::VectorXd mirrored = Eigen::VectorXd::Zero(4);
  action << -25.0;
  env->Step(action, rng, &mirrored);
  EXPECT_EQ(mirrored, -state);

  // force_max = 2: a force of 2 from rest gives a fifth of the above.
  std::unique_ptr<Environment> weak = Make({{"force_max", 2.0}});
  Eigen::VectorXd small = Eigen::VectorXd::Zero(4);
  action << 7.0;
  weak->Step(action, rng, &small);
  ExpectClose(small[1], 88.0 / 451.0 / 5.0);
  ExpectClose(small[3], -12.0 / 41.0 / 5.0);
}

// A state off the equilibrium with no force: the Euler step's positions are
// x + dt x' and theta + dt w exactly as computed by one multiply-add
// rounded twice; the velocities follow the equations of the header.
TEST_F(CartPole, OneStepOffEquilibriumFollowsTheEquations) {
  std::unique_ptr<Environment> env = Make();
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  const double x = 0.1, x_dot = -0.2, th = 0.05, w = 0.3;
  Eigen::VectorXd state(4), action(1);
  state << x, x_dot, th, w;
  action << 0.0;
  env->Step(action, rng, &state);
  // Reference in long double: the double result must be within the
  // rounding of the dozen operations (and of sin/cos, faithful) of it.
  const long double mp = 0.1L, mc = 1.0L, l = 0.5L, g = 9.8L, dt = 0.02L;
  const long double s = std::sin(static_cast<long double>(th)),
                    c = std::cos(static_cast<long double>(th));
  const long double temp = (mp * l * w * w * s) / (mp + mc);
  const long double thacc = (g * s - c * temp) / (l * (4.0L / 3.0L - mp * c * c / (mp + mc)));
  const long double xacc = temp - mp * l * thacc * c / (mp + mc);
  ExpectClose(state[0], static_cast<double>(x + dt * x_dot));
  ExpectClose(state[1], static_cast<double>(x_dot + dt * xacc));
  ExpectClose(state[2], static_cast<double>(th + dt * w));
  ExpectClose(state[3], static_cast<double>(w + dt * thacc));
}

TEST_F(CartPole, TheEpisodeEndsPastTheThresholds) {
  std::unique_ptr<Environment> env = Make();
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  Eigen::VectorXd action(1);
  action << 0.0;
  Eigen::VectorXd state(4);
  state << 2.39, 1.0, 0.0, 0.0;  // x' = 2.39 + 0.02 > 2.4
  StepOutcome out = env->Step(action, rng, &state);
  EXPECT_TRUE(out.done);
  EXPECT_EQ(out.reward, 1.0);     // the last step is rewarded too
  state << 0.0, 0.0, -0.2, -1.0;  // theta' = -0.22 < -12 degrees
  EXPECT_TRUE(env->Step(action, rng, &state).done);
  state << 0.0, 0.0, 0.2, 0.0;  // inside
  EXPECT_FALSE(env->Step(action, rng, &state).done);
}

// Reset draws each component uniform on (-0.05, 0.05) from the rollout's
// stream: -0.05 + 0.1 u with the stream's next four uniforms.
TEST_F(CartPole, ResetDrawsTheInitialStateFromTheRolloutStream) {
  std::unique_ptr<Environment> env = Make();
  RandomStream rng(42, 3, 7, StreamId::kRollout), copy(42, 3, 7, StreamId::kRollout);
  Eigen::VectorXd state(4);
  env->Reset(rng, &state);
  for (int i = 0; i < 4; ++i) EXPECT_EQ(state[i], -0.05 + 0.1 * copy.Uniform()) << i;
  // The stream continues where the plugin left it.
  EXPECT_EQ(rng.NextU64(), copy.NextU64());
}

TEST(CartPoleRollouts, AreDeterministicWhateverTheThreads) {
  LoadGlobalPluginsOnce();
  RolloutProblem problem;
  problem.env = {"cartpole", {}};
  problem.horizon = 200;
  problem.discount = 0.99;
  problem.seed = 11;
  SearchDistribution dist{Eigen::VectorXd::Zero(4), Eigen::VectorXd::Constant(4, 2.0)};
  std::vector<std::vector<RolloutResult>> runs;
  for (int threads : {1, 3}) {
    InProcessBackend backend(threads);
    RolloutBatch batch{&problem, &dist, Sampling::kSymmetric, SampleKind::kTrain, 2, 0, 12};
    absl::StatusOr<std::vector<RolloutResult>> results = backend.Evaluate(batch);
    ASSERT_TRUE(results.ok()) << results.status();
    runs.push_back(*results);
  }
  EXPECT_TRUE(SameResults(runs[0], runs[1]));
  // Every episode lasts at least one step and at most the horizon, and
  // with reward 1 per step its return is sum_{t<T} 0.99^t.
  bool some_differ = false;
  for (const RolloutResult& r : runs[0]) {
    ASSERT_GE(r.steps, 1);
    ASSERT_LE(r.steps, 200);
    double expected = 0.0, weight = 1.0;
    for (int t = 0; t < r.steps; ++t, weight *= 0.99) expected += weight;
    EXPECT_EQ(r.ret, expected);
    some_differ = some_differ || r.steps != runs[0][0].steps;
  }
  EXPECT_TRUE(some_differ) << "thetas of tau = 2 should not all balance alike";
}

TEST(CrashyPlugin, AnErrorCodeFailsTheRolloutWithThePluginsMessage) {
  LoadGlobalPluginsOnce();
  RolloutProblem problem;
  problem.env = {"crashy", {{"crash_mode", 2.0}, {"crash_when_action_above", 0.0}}};
  problem.horizon = 5;
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  ASSERT_TRUE(runner.ok()) << runner.status();
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  Eigen::VectorXd theta(1);
  theta << 0.75;
  absl::StatusOr<RolloutResult> result = (*runner)->Run(theta, rng);
  EXPECT_EQ(result.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(result.status().message(),
              HasSubstr("environment 'crashy' produced a non-finite reward at step 2: the "
                        "plugin's step failed: action 0.75 is above crash_when_action_above"));
  // At or below the threshold it runs: with theta = 0 every action is 0, so
  // r_t = -0.25 + 0.01 z_t with z_t the stream's normals, discounted by 0.99.
  theta << 0.0;
  RandomStream rng2(1, 0, 0, StreamId::kRollout), copy(1, 0, 0, StreamId::kRollout);
  absl::StatusOr<RolloutResult> fine = (*runner)->Run(theta, rng2);
  ASSERT_TRUE(fine.ok()) << fine.status();
  EXPECT_EQ(fine->steps, 5);
  double ret = 0.0, weight = 1.0;
  for (int t = 0; t < 5; ++t, weight *= 0.99) ret += weight * (-0.25 + 0.01 * copy.Normal());
  EXPECT_EQ(fine->ret, ret);
}

// ------------------------------------------------------------------- CLI

std::vector<nlohmann::json> JsonLinesWithoutTiming(const std::string& out) {
  std::vector<nlohmann::json> lines;
  std::istringstream in(out);
  for (std::string line; std::getline(in, line);) {
    if (line.empty()) continue;
    nlohmann::json j = nlohmann::json::parse(line);
    j.erase("seconds");
    lines.push_back(j);
  }
  return lines;
}

TEST(PluginCli, LocalTrainingOnCartPoleGivesTheSameHistoryTwice) {
  const std::vector<std::string> args = {BinDir() + "/rpgpe",
                                         "local",
                                         "--plugin",
                                         PluginPath("cartpole"),
                                         "--env",
                                         "cartpole",
                                         "--iterations",
                                         "4",
                                         "--samples",
                                         "8",
                                         "--horizon",
                                         "100",
                                         "--seed",
                                         "17",
                                         "--threads",
                                         "2",
                                         "--output",
                                         "json"};
  const CommandResult first = RunCommand(args);
  ASSERT_EQ(first.exit_code, 0) << first.err;
  std::vector<std::string> again_args = args;
  again_args[again_args.size() - 3] = "1";  // one thread: the same history
  const CommandResult second = RunCommand(again_args);
  ASSERT_EQ(second.exit_code, 0) << second.err;
  const std::vector<nlohmann::json> a = JsonLinesWithoutTiming(first.out);
  const std::vector<nlohmann::json> b = JsonLinesWithoutTiming(second.out);
  ASSERT_EQ(a.size(), 5u) << first.out;  // 4 records and the result
  EXPECT_EQ(a, b);
}

TEST(PluginCli, LocalRefusesABadPluginWithItsMessage) {
  const CommandResult r = RunCommand({BinDir() + "/rpgpe", "local", "--plugin",
                                      PluginPath("wrong_abi_plugin"), "--env", "cartpole"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("ABI version 99"));
}

TEST(PluginCli, EnvsLocalListsThePluginsEnvironmentWithItsParameters) {
  const CommandResult r = RunCommand(
      {BinDir() + "/rpgpe", "envs", "--local", "--plugin", PluginPath("cartpole"), "cartpole"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_THAT(r.out, HasSubstr("cartpole 1 (p1:"));
  EXPECT_THAT(r.out, HasSubstr("force_max"));
  EXPECT_THAT(r.out, HasSubstr("> 0"));
  EXPECT_THAT(r.out, HasSubstr("largest force magnitude"));
  const CommandResult remote = RunCommand({BinDir() + "/rpgpe", "envs", "--plugin",
                                           PluginPath("cartpole"), "--coordinator", "127.0.0.1:1"});
  EXPECT_EQ(remote.exit_code, 2);
  EXPECT_THAT(remote.err, HasSubstr("--plugin: only with --local"));
}

// ------------------------------------------------------ the worker's hosts

// A chunk of `env` on the linear policy (d = 1 for crashy).
v1::CoordinatorMessage Chunk(uint64_t id, const std::string& env,
                             const std::map<std::string, double>& params, int64_t iteration,
                             int64_t begin, int64_t end, const SearchDistribution& dist) {
  RolloutProblem problem;
  problem.env = {env, params};
  problem.horizon = 5;
  problem.discount = 1.0;
  problem.seed = 99;
  problem.policy.kind = "linear";
  RolloutBatch batch{&problem, &dist, Sampling::kIid, SampleKind::kTrain, iteration, begin, end};
  v1::CoordinatorMessage m;
  *m.mutable_chunk() = ChunkRequestToProto(id, "job-plugin", batch);
  return m;
}

class WorkerWithCrashingPlugin : public ::testing::Test {
 protected:
  void SetUp() override {
    LoadGlobalPluginsOnce();
    dir_ = MakeTempDir("rpgpe-plugin-worker");
    worker_ = ChildProcess::Start({BinDir() + "/rpgpe-worker", "--coordinator", hub_.address(),
                                   "--threads", "2", "--plugin", PluginPath("crashing_plugin")},
                                  dir_ + "/worker.log");
    v1::WorkerHello hello;
    ASSERT_TRUE(hub_.WaitForHello(std::chrono::seconds(30), &hello));
    bool offered = false;
    for (const v1::EnvironmentDescriptor& e : hello.environments()) {
      offered = offered || e.name() == "crashy";
    }
    ASSERT_TRUE(offered) << "the hello should offer the plugin's environment";
  }

  // The theta_0 of samples [0, n) of iteration k (d = 1, seed 99, iid).
  std::vector<double> Theta0(const SearchDistribution& dist, int64_t k, int n) {
    std::vector<double> out;
    Eigen::VectorXd theta(1);
    for (int i = 0; i < n; ++i) {
      SampleTheta(dist, 99, k, i, Sampling::kIid, StreamId::kParameterNoise, theta);
      out.push_back(theta[0]);
    }
    return out;
  }

  FakeHub hub_;
  std::string dir_;
  std::unique_ptr<ChildProcess> worker_;
};

TEST_F(WorkerWithCrashingPlugin, ACrashFailsTheChunkNamingItAndTheWorkerGoesOn) {
  const SearchDistribution dist{Eigen::VectorXd::Zero(1), Eigen::VectorXd::Constant(1, 1.0)};
  const int64_t k = 3;
  const int n = 8;
  // Crash exactly the sample whose theta_0 is largest: the threshold is
  // halfway between the largest and the second largest.
  const std::vector<double> theta0 = Theta0(dist, k, n);
  std::vector<double> sorted = theta0;
  std::sort(sorted.begin(), sorted.end());
  ASSERT_LT(sorted[n - 2], sorted[n - 1]);
  const double threshold = 0.5 * (sorted[n - 2] + sorted[n - 1]);
  const int64_t crasher = std::max_element(theta0.begin(), theta0.end()) - theta0.begin();

  const std::map<std::string, double> crashing = {{"crash_when_action_above", threshold}};
  ASSERT_TRUE(hub_.Send(Chunk(1, "crashy", crashing, k, 0, n, dist)));
  std::optional<v1::ChunkResult> result = hub_.ResultFor(1, std::chrono::seconds(60));
  ASSERT_TRUE(result.has_value());
  EXPECT_EQ(result->error_code(), static_cast<int>(absl::StatusCode::kFailedPrecondition));
  const std::string& message = result->error_message();
  EXPECT_THAT(message, HasSubstr("plugin " + PluginPath("crashing_plugin")));
  EXPECT_THAT(message, HasSubstr("environment 'crashy'"));
  EXPECT_THAT(message, HasSubstr("in iteration 3"));
  EXPECT_THAT(message, HasSubstr("at sample " + std::to_string(crasher) + ";"));
  EXPECT_THAT(message, HasSubstr("killed by signal 6 (SIGABRT)"));
  EXPECT_EQ(result->binding().job_id(), "job-plugin");
  EXPECT_FALSE(worker_->Exited()) << "the worker must survive its plugin's crash";

  // The same worker then evaluates the chunk without the crash (a new
  // host), with exactly the in-process results.
  ASSERT_TRUE(hub_.Send(Chunk(2, "crashy", {}, k, 0, n, dist)));
  std::optional<v1::ChunkResult> good = hub_.ResultFor(2, std::chrono::seconds(60));
  ASSERT_TRUE(good.has_value());
  ASSERT_EQ(good->error_code(), 0) << good->error_message();
  RolloutProblem problem;
  problem.env = {"crashy", {}};
  problem.horizon = 5;
  problem.discount = 1.0;
  problem.seed = 99;
  InProcessBackend local(1);
  absl::StatusOr<std::vector<RolloutResult>> expected =
      local.Evaluate(RolloutBatch{&problem, &dist, Sampling::kIid, SampleKind::kTrain, k, 0, n});
  ASSERT_TRUE(expected.ok()) << expected.status();
  ASSERT_EQ(good->results_size(), n);
  for (int i = 0; i < n; ++i) {
    EXPECT_EQ(good->results(i).ret(), (*expected)[i].ret) << i;
    EXPECT_EQ(good->results(i).steps(), (*expected)[i].steps) << i;
  }

  // An exit instead of a signal is named as such.
  ASSERT_TRUE(hub_.Send(Chunk(
      3, "crashy", {{"crash_when_action_above", threshold}, {"crash_mode", 1.0}}, k, 0, n, dist)));
  std::optional<v1::ChunkResult> exited = hub_.ResultFor(3, std::chrono::seconds(60));
  ASSERT_TRUE(exited.has_value());
  EXPECT_EQ(exited->error_code(), static_cast<int>(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(exited->error_message(), HasSubstr("exited with status 3"));
  EXPECT_THAT(exited->error_message(), HasSubstr("at sample " + std::to_string(crasher) + ";"));

  // Built-in environments still run (in process).
  SearchDistribution lq_dist{Eigen::VectorXd::Zero(1), Eigen::VectorXd::Constant(1, 1.0)};
  ASSERT_TRUE(hub_.Send(Chunk(4, "lq", {}, 0, 0, 4, lq_dist)));
  std::optional<v1::ChunkResult> lq = hub_.ResultFor(4, std::chrono::seconds(60));
  ASSERT_TRUE(lq.has_value());
  EXPECT_EQ(lq->error_code(), 0) << lq->error_message();
  EXPECT_EQ(lq->results_size(), 4);
  EXPECT_FALSE(worker_->Exited());
}

// ------------------------------------------------ the rollout budget in hosts

// Children of this process named rpgpe-worker (plugin hosts), zombies
// included.
int PluginHostChildren() {
  int count = 0;
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator("/proc", ec)) {
    const std::string pid = entry.path().filename().string();
    if (pid.find_first_not_of("0123456789") != std::string::npos) continue;
    std::ifstream in(entry.path() / "stat");
    std::string stat;
    if (!std::getline(in, stat)) continue;
    // "PID (COMM) STATE PPID ...", COMM possibly holding spaces or parens.
    const size_t open = stat.find('('), close = stat.rfind(')');
    if (open == std::string::npos || close == std::string::npos || close < open) continue;
    std::istringstream rest(stat.substr(close + 1));
    char state = 0;
    pid_t ppid = -1;
    rest >> state >> ppid;
    if (ppid == ::getpid() && stat.substr(open + 1, close - open - 1) == "rpgpe-worker") ++count;
  }
  return count;
}

class SandboxBudget : public ::testing::Test {
 protected:
  void SetUp() override {
    LoadGlobalPluginsOnce();
    options_.host.binary = BinDir() + "/rpgpe-worker";
    options_.plugin_of_env = {{"looper", PluginPath("looping_plugin")}};
    options_.hosts = 1;
    Eigen::VectorXd theta(1);
    for (int i = 0; i < kSamples; ++i) {
      SampleTheta(dist_, kSeed, kIteration, i, Sampling::kIid, StreamId::kParameterNoise, theta);
      theta0_.push_back(theta[0]);
    }
    // Sample 0 runs normally; the first later sample whose theta_0 exceeds
    // its stalls at step 2 (and so does every one after it above that).
    staller_ = 1;
    while (staller_ < kSamples && theta0_[staller_] <= theta0_[0]) ++staller_;
    ASSERT_LT(staller_, kSamples) << "seed " << kSeed << ": no sample above sample 0";
  }

  RolloutProblem Problem(std::map<std::string, double> params, int64_t budget_ms) const {
    RolloutProblem problem;
    problem.env = {"looper", std::move(params)};
    problem.horizon = 5;
    problem.discount = 1.0;
    problem.seed = kSeed;
    problem.rollout_budget_ms = budget_ms;
    return problem;
  }

  RolloutBatch Batch(const RolloutProblem& problem) const {
    return RolloutBatch{&problem,   &dist_, Sampling::kIid, SampleKind::kTrain,
                        kIteration, 0,      kSamples};
  }

  static constexpr uint64_t kSeed = 99;
  static constexpr int64_t kIteration = 2;
  static constexpr int kSamples = 6;
  const SearchDistribution dist_{Eigen::VectorXd::Zero(1), Eigen::VectorXd::Constant(1, 1.0)};
  std::vector<double> theta0_;
  int64_t staller_ = 0;
  PluginSandboxOptions options_;
  InProcessBackend in_process_{1};
};

TEST_F(SandboxBudget, AStepThatNeverReturnsKillsTheHostWithTheBudgetError) {
  const int before = PluginHostChildren();
  {
    PluginSandboxBackend backend(options_, &in_process_);
    const RolloutProblem looping =
        Problem({{"loop_at_step", 2.0}, {"loop_when_action_above", theta0_[0]}}, 300);
    const auto start = std::chrono::steady_clock::now();
    absl::StatusOr<std::vector<RolloutResult>> stuck = backend.Evaluate(Batch(looping));
    const int64_t ms = MillisecondsSince(start);
    EXPECT_EQ(stuck.status(),
              RolloutBudgetExceeded("looper", SampleKind::kTrain, kIteration, staller_, 300));
    EXPECT_GE(ms, 300);
    EXPECT_LT(ms, 5000) << "the worker should kill the host 1 s past the budget";
    EXPECT_EQ(PluginHostChildren(), before) << "the stuck host must be killed and reaped";
    EXPECT_EQ(backend.hosts_started(), 1);

    // The next batch gets a new host, and exactly the in-process results.
    const RolloutProblem normal = Problem({}, 300);
    absl::StatusOr<std::vector<RolloutResult>> fine = backend.Evaluate(Batch(normal));
    ASSERT_TRUE(fine.ok()) << fine.status();
    EXPECT_EQ(backend.hosts_started(), 2);
    absl::StatusOr<std::vector<RolloutResult>> expected = in_process_.Evaluate(Batch(normal));
    ASSERT_TRUE(expected.ok()) << expected.status();
    EXPECT_TRUE(SameResults(*fine, *expected));
  }
  EXPECT_EQ(PluginHostChildren(), before) << "the backend reaps its hosts";
}

TEST_F(SandboxBudget, TheHostsOwnBudgetErrorPassesThroughAndKeepsTheHost) {
  const int before = PluginHostChildren();
  PluginSandboxBackend backend(options_, &in_process_);
  // A step that returns after 400 ms: past the 300 ms budget, within the
  // grace, so the host's own check answers.
  const RolloutProblem slow = Problem(
      {{"loop_at_step", 2.0}, {"loop_when_action_above", theta0_[0]}, {"stall_ms", 400.0}}, 300);
  absl::StatusOr<std::vector<RolloutResult>> late = backend.Evaluate(Batch(slow));
  EXPECT_EQ(late.status(),
            RolloutBudgetExceeded("looper", SampleKind::kTrain, kIteration, staller_, 300));
  EXPECT_EQ(in_process_.Evaluate(Batch(slow)).status(), late.status());
  const RolloutProblem normal = Problem({}, 300);
  EXPECT_TRUE(backend.Evaluate(Batch(normal)).ok());
  EXPECT_EQ(backend.hosts_started(), 1) << "a cooperative overrun does not kill the host";
  EXPECT_EQ(PluginHostChildren(), before + 1) << "the host is alive, idle";
}

}  // namespace
}  // namespace rpgpe
