// Environment plugins through a coordinator: jobs on plugin environments
// served by plugin-loading workers (rpgpe-worker --plugin), including
// plugins that crash their host or whose step never returns (the rollout
// budget).
//
// The coordinator resolves these jobs against the catalog its workers
// announce (it has no plugin of its own).
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <string>
#include <vector>

#include "absl/strings/str_format.h"
#include "common/search_distribution.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/history.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::Connect;
using ::rpgpe::testing::ExpectHistoryEqualsTrace;
using ::rpgpe::testing::History;
using ::rpgpe::testing::IsFinal;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::PluginPath;
using ::rpgpe::testing::Submit;
using ::rpgpe::testing::WaitForState;
using ::rpgpe::testing::Workers;
using ::testing::HasSubstr;

constexpr int kPluginJobTimeoutMs = 240'000;

// `rpgpe local --plugin ... JOB_FLAGS --trace`: the reference history.
std::vector<nlohmann::json> LocalPluginTrace(const std::vector<std::string>& job_flags,
                                             const std::string& dir, const std::string& tag) {
  std::vector<std::string> flags = {"--plugin", PluginPath("cartpole"), "--plugin",
                                    PluginPath("crashing_plugin")};
  flags.insert(flags.end(), job_flags.begin(), job_flags.end());
  return ::rpgpe::testing::LocalTrace(flags, dir, tag);
}

// A coordinator and two workers loading both plugins (and `more_plugins`).
void StartPluginCluster(Cluster& cluster, const std::vector<std::string>& more_plugins = {}) {
  ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
  std::vector<std::string> flags = {"--plugin", PluginPath("cartpole"), "--plugin",
                                    PluginPath("crashing_plugin")};
  for (const std::string& name : more_plugins) {
    flags.push_back("--plugin");
    flags.push_back(PluginPath(name));
  }
  for (int w = 0; w < 2; ++w) cluster.StartWorker(2, flags);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 60'000));
}

TEST(PluginJob, CartPoleThroughTwoWorkersEqualsLocalBitForBit) {
  const std::string dir = MakeTempDir("rpgpe-plugin-e2e");
  Cluster cluster(dir);
  StartPluginCluster(cluster);
  const std::vector<std::string> flags = {"--env",     "cartpole", "--iterations",    "5",
                                          "--samples", "16",       "--horizon",       "200",
                                          "--seed",    "21",       "--test-episodes", "4"};
  const std::vector<nlohmann::json> trace = LocalPluginTrace(flags, dir, "cartpole");
  ASSERT_EQ(trace.size(), 5u);
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  auto stub = Connect(cluster.address());
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, kPluginJobTimeoutMs);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
}

// One crash of a plugin host (the first rollout of any worker aborts, once)
// is a failure of one chunk: it is retried, and the history is unchanged.
TEST(PluginJob, OneHostCrashIsRetriedAndTheHistoryIsUnchanged) {
  const std::string dir = MakeTempDir("rpgpe-plugin-once");
  const std::vector<std::string> flags = {"--env",     "crashy", "--iterations", "3",
                                          "--samples", "8",      "--seed",       "5"};
  const std::vector<nlohmann::json> trace = LocalPluginTrace(flags, dir, "crashy");
  ASSERT_EQ(trace.size(), 3u);
  // The workers inherit the variable; the file appears only once they have
  // joined (their start-up probe rollouts run the plugin too, in the hosts
  // that describe it).
  const std::string once = dir + "/crash-once";
  ASSERT_EQ(setenv("RPGPE_TEST_CRASH_ONCE_FILE", once.c_str(), 1), 0);
  Cluster cluster(dir);
  StartPluginCluster(cluster);
  unsetenv("RPGPE_TEST_CRASH_ONCE_FILE");
  { std::ofstream(once) << "x\n"; }
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  auto stub = Connect(cluster.address());
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, kPluginJobTimeoutMs);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
  EXPECT_FALSE(std::ifstream(once).good()) << "a host should have crashed (and removed the file)";
  std::string logs = cluster.worker_log(0) + cluster.worker_log(1);
  EXPECT_THAT(logs, HasSubstr("crashed the plugin host (killed by signal 6 (SIGABRT))"));
}

// A plugin that crashes on one particular sample kills a host on every
// worker in turn: after crashes on two distinct workers the job fails with
// a message naming the plugin, the iteration and the sample.
TEST(PluginJob, ACrashOnOneSampleFailsTheJobNamingPluginIterationAndSample) {
  const std::string dir = MakeTempDir("rpgpe-plugin-crash");
  // Iteration 0 with eta = 0, tau = 1, i.i.d.: theta_0 of each sample is
  // known here; crash only the largest (the threshold halfway to the next).
  const uint64_t seed = 9;
  const int n = 8;
  const SearchDistribution dist{Eigen::VectorXd::Zero(1), Eigen::VectorXd::Constant(1, 1.0)};
  std::vector<double> theta0;
  Eigen::VectorXd theta(1);
  for (int i = 0; i < n; ++i) {
    SampleTheta(dist, seed, 0, i, Sampling::kIid, StreamId::kParameterNoise, theta);
    theta0.push_back(theta[0]);
  }
  std::vector<double> sorted = theta0;
  std::sort(sorted.begin(), sorted.end());
  const double threshold = 0.5 * (sorted[n - 2] + sorted[n - 1]);
  const int crasher = std::max_element(theta0.begin(), theta0.end()) - theta0.begin();

  Cluster cluster(dir);
  StartPluginCluster(cluster);
  const std::vector<std::string> flags = {
      "--env",           "crashy",
      "--env-param",     absl::StrFormat("crash_when_action_above=%.17g", threshold),
      "--iterations",    "2",
      "--samples",       std::to_string(n),
      "--sampling",      "iid",
      "--seed",          std::to_string(seed),
      "--initial-eta",   "0",
      "--initial-tau",   "1",
      "--test-episodes", "0"};
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  auto stub = Connect(cluster.address());
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, kPluginJobTimeoutMs);
  ASSERT_EQ(job.state(), v1::JOB_STATE_FAILED);
  EXPECT_THAT(job.error(), HasSubstr("plugin " + PluginPath("crashing_plugin")));
  EXPECT_THAT(job.error(), HasSubstr("in iteration 0"));
  EXPECT_THAT(job.error(), HasSubstr("at sample " + std::to_string(crasher) + ";"));
  // Both workers met the crash, and both are still alive.
  EXPECT_THAT(cluster.worker_log(0), HasSubstr("crashed the plugin host"));
  EXPECT_THAT(cluster.worker_log(1), HasSubstr("crashed the plugin host"));
  EXPECT_EQ(::kill(cluster.worker_pid(0), 0), 0);
  EXPECT_EQ(::kill(cluster.worker_pid(1), 0), 0);
}

// A plugin whose step never returns: each worker kills the stuck host past
// the rollout budget and answers with the budget error; the same error from
// both workers fails the job, and no worker is blamed for it.
TEST(PluginJob, AStepThatNeverReturnsFailsTheJobOnTheBudgetBlamingNoWorker) {
  const std::string dir = MakeTempDir("rpgpe-plugin-loop");
  Cluster cluster(dir);
  StartPluginCluster(cluster, {"looping_plugin"});
  const std::vector<std::string> flags = {
      "--env",        "looper", "--env-param",         "loop_at_step=2",
      "--iterations", "1",      "--samples",           "4",
      "--horizon",    "5",      "--rollout-budget-ms", "500",
      "--seed",       "3",      "--test-episodes",     "0"};
  const std::vector<std::string> lq = {"--env",  "lq", "--iterations",    "20",
                                       "--seed", "8",  "--test-episodes", "10"};
  const std::vector<nlohmann::json> trace = testing::LocalTrace(lq, dir, "lq");
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  // An unrelated job meanwhile runs on the same workers as if alone.
  const std::string lq_id = Submit(cluster.address(), lq);
  ASSERT_FALSE(lq_id.empty());
  auto stub = Connect(cluster.address());
  const v1::Job lq_job = WaitForState(stub.get(), lq_id, IsFinal, kPluginJobTimeoutMs);
  ASSERT_EQ(lq_job.state(), v1::JOB_STATE_SUCCEEDED) << lq_job.error();
  testing::ExpectHistoryEqualsTrace(testing::History(stub.get(), lq_id), trace);
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, kPluginJobTimeoutMs);
  ASSERT_EQ(job.state(), v1::JOB_STATE_FAILED) << job.error();
  EXPECT_THAT(job.error(), HasSubstr("environment 'looper'"));
  EXPECT_THAT(job.error(), HasSubstr("ran past its rollout budget of 500 ms"));
  std::vector<v1::QuarantineInfo> quarantined;
  const std::vector<v1::WorkerInfo> workers = Workers(stub.get(), &quarantined);
  EXPECT_EQ(workers.size(), 2u);
  for (const v1::WorkerInfo& w : workers) {
    EXPECT_FALSE(w.quarantined()) << w.name() << ": " << w.quarantine_reason();
  }
  EXPECT_TRUE(quarantined.empty()) << quarantined.size() << " quarantined";
  EXPECT_EQ(::kill(cluster.worker_pid(0), 0), 0);
  EXPECT_EQ(::kill(cluster.worker_pid(1), 0), 0);
}

}  // namespace
}  // namespace rpgpe
