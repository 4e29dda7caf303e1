// End to end: deterministic running observation normalization (JobSpec
// obs_norm "running", docs/observation-normalization.md) through the real
// rpgpe-coordinator and rpgpe-worker binaries on loopback.
//
// The property: a job's history through the coordinator equals the
// in-process trainer's trace (`rpgpe local --trace`) bit for bit, for 1 and
// 3 workers, with every chunk verified by a second worker (the answers'
// counted states compared too), across a worker and a coordinator SIGKILLed
// mid-job (the running totals come back from the checkpoint), a cancel and
// resume, and a fork (which continues from its parent's totals).
#include <signal.h>

#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/history.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::Connect;
using ::rpgpe::testing::ExpectHistoryEqualsTrace;
using ::rpgpe::testing::History;
using ::rpgpe::testing::IsFinal;
using ::rpgpe::testing::LocalTrace;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::MountainCarFlags;
using ::rpgpe::testing::Submit;
using ::rpgpe::testing::WaitForState;
using ::testing::HasSubstr;

// Mountain car (2 state dimensions of very different scales: position about
// [-1.2, 0.6], velocity [-0.07, 0.07]) seen by a linear policy of the state
// and a bias, with normalized states (or, `normalized` false, without).
std::vector<std::string> LinearFlags(int iterations, int seed, bool normalized) {
  std::vector<std::string> flags = MountainCarFlags(iterations, seed);
  for (const char* f : {"--features", "identity", "--bias", "true"}) flags.push_back(f);
  if (normalized) {
    flags.push_back("--obs-norm");
    flags.push_back("running");
  }
  return flags;
}
std::vector<std::string> NormalizedFlags(int iterations, int seed) {
  return LinearFlags(iterations, seed, true);
}

std::string Trimmed(std::string s) {
  while (!s.empty() && (s.back() == '\n' || s.back() == ' ')) s.pop_back();
  return s;
}

std::vector<nlohmann::json> Slice(const std::vector<nlohmann::json>& trace, size_t begin,
                                  size_t end) {
  return std::vector<nlohmann::json>(trace.begin() + begin, trace.begin() + end);
}

TEST(ObservationNormalization, HistoryEqualsLocalTraceAcrossWorkersKillsResumeAndFork) {
  const std::string dir = MakeTempDir("rpgpe-obsnorm");
  constexpr int kIterations = 120;
  const std::vector<std::string> flags = NormalizedFlags(kIterations, 23);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  ASSERT_EQ(trace.size(), static_cast<size_t>(kIterations));
  // Normalization changes the history (else nothing below could tell whether
  // the workers normalized): the same job without it differs by iteration 1.
  const std::vector<nlohmann::json> plain =
      LocalTrace(LinearFlags(3, 23, /*normalized=*/false), dir, "plain");
  ASSERT_EQ(plain.size(), 3u);
  EXPECT_EQ(plain[0].at("eta"), trace[0].at("eta"));  // iteration 0: the identity
  EXPECT_NE(plain[1].at("mean_return"), trace[1].at("mean_return"));

  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());

  // One worker, a short job.
  const std::string short_id = Submit(cluster.address(), NormalizedFlags(30, 23));
  ASSERT_FALSE(short_id.empty());
  const v1::Job short_job = WaitForState(stub.get(), short_id, IsFinal, 120000);
  ASSERT_EQ(short_job.state(), v1::JOB_STATE_SUCCEEDED) << short_job.error();
  EXPECT_EQ(short_job.spec().obs_norm(), "running");
  ExpectHistoryEqualsTrace(History(stub.get(), short_id), Slice(trace, 0, 30));

  // A fork continues from the finished job's checkpoint, its observation
  // totals included: iterations [30, 60) of the long run.
  CommandResult fork = cluster.Cli({"fork", short_id, "--iterations", "30"});
  ASSERT_EQ(fork.exit_code, 0) << fork.err;
  const std::string fork_id = Trimmed(fork.out);
  const v1::Job forked = WaitForState(stub.get(), fork_id, IsFinal, 120000);
  ASSERT_EQ(forked.state(), v1::JOB_STATE_SUCCEEDED) << forked.error();
  ExpectHistoryEqualsTrace(History(stub.get(), fork_id), Slice(trace, 30, 60));

  // Three workers, and from now on every chunk verified by a second worker:
  // answers (returns, steps and counted states) must agree bit for bit, or
  // a worker is quarantined. One worker is SIGKILLed mid-job, then the
  // coordinator.
  cluster.KillCoordinator(SIGTERM);
  cluster.set_coordinator_flags({"--verify-fraction", "1"});
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  stub = Connect(cluster.address());
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(3, 20000));
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  v1::Job mid = WaitForState(
      stub.get(), id, [](const v1::Job& j) { return j.iteration() >= 15 || IsFinal(j); }, 120000);
  ASSERT_FALSE(IsFinal(mid)) << "the job finished before a worker could be killed";
  cluster.KillWorker(0, SIGKILL);
  mid = WaitForState(
      stub.get(), id, [](const v1::Job& j) { return j.iteration() >= 40 || IsFinal(j); }, 120000);
  ASSERT_FALSE(IsFinal(mid)) << "the job finished before the coordinator could be killed";
  cluster.KillCoordinator(SIGKILL);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  stub = Connect(cluster.address());
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 240000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);

  // Cancelled and resumed: the same run again. Without a worker the job makes
  // no progress, so the cancel stops it at a well-defined iteration (as
  // job_commands_test's Resume does).
  const std::string resumed_id = Submit(cluster.address(), NormalizedFlags(60, 23));
  ASSERT_FALSE(resumed_id.empty());
  const v1::Job running = WaitForState(
      stub.get(), resumed_id, [](const v1::Job& j) { return j.iteration() >= 10 || IsFinal(j); },
      120000);
  ASSERT_FALSE(IsFinal(running)) << "the job finished before its workers could be stopped";
  cluster.KillWorker(1, SIGKILL);
  cluster.KillWorker(2, SIGKILL);
  const v1::Job waiting = WaitForState(
      stub.get(), resumed_id,
      [](const v1::Job& j) { return j.state() == v1::JOB_STATE_WAITING_FOR_WORKERS || IsFinal(j); },
      60000);
  ASSERT_EQ(waiting.state(), v1::JOB_STATE_WAITING_FOR_WORKERS);
  CommandResult cancel = cluster.Cli({"cancel", resumed_id});
  ASSERT_EQ(cancel.exit_code, 0) << cancel.err;
  const v1::Job cancelled = WaitForState(stub.get(), resumed_id, IsFinal, 60000);
  ASSERT_EQ(cancelled.state(), v1::JOB_STATE_CANCELLED);
  ASSERT_LT(cancelled.iteration(), 60);
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  CommandResult resume = cluster.Cli({"resume", resumed_id});
  ASSERT_EQ(resume.exit_code, 0) << resume.err;
  const v1::Job done = WaitForState(stub.get(), resumed_id, IsFinal, 120000);
  ASSERT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.error();
  ExpectHistoryEqualsTrace(History(stub.get(), resumed_id), Slice(trace, 0, 60));

  // No worker was quarantined: every verified pair of answers agreed.
  CommandResult workers = cluster.Cli({"workers", "--output", "json"});
  ASSERT_EQ(workers.exit_code, 0) << workers.err;
  EXPECT_EQ(nlohmann::json::parse(workers.out).at("quarantined"), nlohmann::json::array())
      << workers.out;
  // `rpgpe status` shows the normalization.
  CommandResult status = cluster.Cli({"status", id});
  EXPECT_EQ(status.exit_code, 0) << status.err;
  EXPECT_THAT(status.out, HasSubstr("observation normalization running"));
}

// --preset field with nothing but the environment: the coordinator resolves
// the policy's inputs when it binds the job to the workers' descriptor
// (normalized states, a bias, features auto: mountain car's 2 dimensions get
// the 7 x 7 grid over +-3 standard deviations), the same as `rpgpe local`
// does against its own registry, and the history is the local trace's.
TEST(ObservationNormalization, TheFieldPresetsInputsAreResolvedAtBindingAsLocally) {
  const std::string dir = MakeTempDir("rpgpe-obsnorm-field");
  const std::vector<std::string> flags = {"--env",           "mountain-car",
                                          "--preset",        "field",
                                          "--samples",       "10",
                                          "--iterations",    "8",
                                          "--seed",          "9",
                                          "--horizon",       "40",
                                          "--test-episodes", "10"};
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "field");
  ASSERT_EQ(trace.size(), 8u);
  ASSERT_EQ(trace[0].at("eta").size(), 7u * 7u + 1u);  // 49 kernels and the bias
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  auto stub = Connect(cluster.address());
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
  EXPECT_EQ(job.spec().obs_norm(), "running");
  EXPECT_EQ(job.spec().policy().features(), "rbf");
  ASSERT_EQ(job.spec().policy().rbf_centers_size(), 2);
  EXPECT_EQ(job.spec().policy().rbf_centers(1).values_size(), 7);
  EXPECT_EQ(job.spec().policy().rbf_centers(1).values(0), -3.0);
  CommandResult status = cluster.Cli({"status", id});
  EXPECT_EQ(status.exit_code, 0) << status.err;
  EXPECT_THAT(status.out, HasSubstr("preset=field"));
  EXPECT_THAT(status.out, HasSubstr("policy linear, features rbf (7 x 7 centres), bias true"));
}

}  // namespace
}  // namespace rpgpe
