// What users and workers can do to a running service, end to end on the
// real binaries (loopback, ephemeral ports), one test per promise of
// docs/reliability.md:
//   * limits: a job the coordinator cannot hold is refused at submit, jobs
//     beyond the total memory wait with the reason, a stored job that no
//     longer fits fails on recovery instead of crashing every restart;
//   * one coordinator per job store, and none on a read-only one;
//   * bad workers (errors, absurd returns, answers to another request,
//     plausible lies under --verify-fraction, stalls) are blamed and
//     quarantined while every job's history stays bit-identical to
//     `rpgpe local`; two workers that keep disagreeing fail the job;
//   * a non-finite step fails the job before anything is stored;
//   * bounded sizes (names, values, --spec files);
//   * a cancelled job's worker stops within one rollout;
//   * malformed --coordinator addresses are usage errors at once.
// The idle-minute keepalive test is registered as its own ctest entry.
#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/history.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::Call;
using ::rpgpe::testing::ChildProcess;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::Connect;
using ::rpgpe::testing::ExpectHistoryEqualsTrace;
using ::rpgpe::testing::History;
using ::rpgpe::testing::IsFinal;
using ::rpgpe::testing::LocalTrace;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::MillisecondsSince;
using ::rpgpe::testing::MountainCarFlags;
using ::rpgpe::testing::ReadFile;
using ::rpgpe::testing::RunCommand;
using ::rpgpe::testing::Submit;
using ::rpgpe::testing::WaitForState;
using ::rpgpe::testing::Workers;
using ::testing::HasSubstr;
using ::testing::Not;
using Clock = std::chrono::steady_clock;

constexpr int kJobTimeoutMs = 120000;

CommandResult Cli(const std::string& address, std::vector<std::string> args) {
  std::vector<std::string> argv = {BinDir() + "/rpgpe"};
  argv.insert(argv.end(), args.begin(), args.end());
  argv.insert(argv.end(), {"--coordinator", address});
  return RunCommand(argv);
}

// `rpgpe submit` with the given flags, expected to be refused.
CommandResult SubmitRefused(const std::string& address, std::vector<std::string> job_flags) {
  std::vector<std::string> args = {"submit"};
  args.insert(args.end(), job_flags.begin(), job_flags.end());
  return Cli(address, args);
}

// The coordinator answers and lists jobs: it did not crash.
void ExpectCoordinatorUp(const std::string& address) {
  const CommandResult list = Cli(address, {"list", "--output", "json"});
  EXPECT_EQ(list.exit_code, 0) << list.err;
}

v1::WorkerInfo WorkerNamed(v1::Coordinator::Stub* stub, const std::string& name) {
  for (const v1::WorkerInfo& w : Workers(stub)) {
    if (w.name() == name) return w;
  }
  ADD_FAILURE() << "no worker named " << name;
  return {};
}

// Runs `job_flags` through the cluster and expects the history of `rpgpe local`.
void ExpectJobEqualsLocal(Cluster& cluster, v1::Coordinator::Stub* stub,
                          const std::vector<std::string>& job_flags, const std::string& tag) {
  const std::vector<nlohmann::json> trace = LocalTrace(job_flags, cluster.dir(), tag);
  const std::string id = Submit(cluster.address(), job_flags);
  ASSERT_FALSE(id.empty());
  const v1::Job job = WaitForState(stub, id, IsFinal, kJobTimeoutMs);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << tag << ": " << job.error();
  ExpectHistoryEqualsTrace(History(stub, id), trace);
}

// A job whose d makes memory matter: the synthetic environment (4 state
// variables) with an MLP of one hidden layer of `width` (d = 6 width + 1).
std::vector<std::string> SyntheticFlags(int samples, const std::string& hidden,
                                        int iterations = 2) {
  return {"--env",     "synthetic", "--policy",        "mlp",
          "--hidden",  hidden,      "--samples",       std::to_string(samples),
          "--horizon", "5",         "--iterations",    std::to_string(iterations),
          "--seed",    "3",         "--test-episodes", "2"};
}

// A worker that offers the built-in environments (so jobs on them are
// accepted and bound) but never answers a chunk: jobs stay where they are.
int StartStallingWorker(Cluster& cluster) {
  const int index =
      cluster.StartWorker(1, {"--fault", "stall", "--name", "stalling"}, "rpgpe-faulty-worker");
  EXPECT_TRUE(cluster.WaitForWorkers(1, 20000));
  return index;
}

// ------------------------------------------------------------------ 1. limits

TEST(Limits, AJobOverTheMemoryLimitsIsRefusedAtSubmitNamingTheFlag) {
  const std::string dir = MakeTempDir("rpgpe-limits");
  Cluster cluster(dir, {"--max-job-memory", "64M", "--max-message-mb", "1"});
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  StartStallingWorker(cluster);  // the limits apply once synthetic is offered

  // d = 6001, N = 1e6: the estimator's per-sample partial sums alone (N per
  // group of chunks: 47 groups of one chunk of 128 columns) are 359 MiB.
  CommandResult r = SubmitRefused(cluster.address(), SyntheticFlags(1000000, "1000"));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  EXPECT_THAT(r.err, HasSubstr("INVALID_ARGUMENT"));
  EXPECT_THAT(r.err, HasSubstr("samples: N = 1000000 with d = 6001"));
  EXPECT_THAT(r.err, HasSubstr("--max-job-memory"));

  // d = 92101: chunks of 1.4 MiB, over a 1 MiB message limit.
  r = SubmitRefused(cluster.address(), SyntheticFlags(10, "300,300"));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  EXPECT_THAT(r.err, HasSubstr("policy: d = 92101"));
  EXPECT_THAT(r.err, HasSubstr("--max-message-mb"));

  ExpectCoordinatorUp(cluster.address());
  auto stub = Connect(cluster.address());
  v1::ListJobsResponse jobs;
  ASSERT_TRUE(
      Call(stub.get(), &v1::Coordinator::Stub::ListJobs, v1::ListJobsRequest(), &jobs).ok());
  EXPECT_EQ(jobs.jobs_size(), 0) << "a refused job was stored";
}

TEST(Limits, TheLargestValidSpecIsRefusedAndTheCoordinatorLives) {
  const std::string dir = MakeTempDir("rpgpe-limits-default");
  // A coordinator with 1 GiB for its jobs (the default is 75% of the
  // machine's memory, enough for it on most machines).
  Cluster cluster(dir, {"--max-total-memory", "1G"});
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  StartStallingWorker(cluster);
  // N = 1e6 and d = 1e6 are each accepted; together they need about 2 GB
  // (64 N partial sums of the estimator, 60 d-vectors, chunk messages).
  const CommandResult r = SubmitRefused(cluster.address(), SyntheticFlags(1000000, "1000,996"));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  EXPECT_THAT(r.err, HasSubstr("of coordinator memory"));
  ExpectCoordinatorUp(cluster.address());
}

TEST(Limits, JobsBeyondTheTotalMemoryWaitWithTheReasonThenRun) {
  const std::string dir = MakeTempDir("rpgpe-limits-total");
  // One synthetic job of d = 6001 and N = 1000 needs about 14.5 MiB (most of
  // it 64 chunk messages of 170 KiB in flight, at most): one fits in 20 MiB,
  // two do not.
  Cluster cluster(dir, {"--max-total-memory", "20M"});
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  auto stub = Connect(cluster.address());
  // The only worker never answers: the first job holds its memory while its
  // chunks wait on it.
  const int stalling = StartStallingWorker(cluster);
  const std::string first = Submit(cluster.address(), SyntheticFlags(1000, "1000"));
  const std::string second = Submit(cluster.address(), SyntheticFlags(1000, "1000"));
  ASSERT_FALSE(first.empty() || second.empty());
  auto waits = [](const v1::Job& j) { return j.state() == v1::JOB_STATE_RUNNING; };
  auto pending = [](const v1::Job& j) {
    return j.state() == v1::JOB_STATE_PENDING && !j.reason().empty();
  };
  // Whichever was admitted runs (stalled); the other waits for memory.
  v1::Job a = WaitForState(
      stub.get(), first, [&](const v1::Job& j) { return waits(j) || pending(j); }, 20000);
  const bool first_admitted = waits(a);
  const v1::Job held = WaitForState(stub.get(), first_admitted ? second : first, pending, 20000);
  EXPECT_THAT(held.reason(), HasSubstr("waiting for coordinator memory"));
  EXPECT_THAT(held.reason(), HasSubstr("--max-total-memory"));
  const CommandResult status = Cli(cluster.address(), {"status", held.id()});
  EXPECT_THAT(status.out, HasSubstr("waiting for coordinator memory"));

  cluster.KillWorker(stalling, SIGKILL);  // its chunks go to the next worker at once
  cluster.StartWorker(1);
  for (const std::string& id : {first, second}) {
    const v1::Job done = WaitForState(stub.get(), id, IsFinal, kJobTimeoutMs);
    EXPECT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.error();
    EXPECT_EQ(done.reason(), "");
  }
}

TEST(Limits, AStoredJobThatNoLongerFitsFailsOnRecoveryInsteadOfACrashLoop) {
  const std::string dir = MakeTempDir("rpgpe-limits-recover");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  // Stored (bound) while this coordinator has room; it makes no progress.
  StartStallingWorker(cluster);
  const std::string id = Submit(cluster.address(), SyntheticFlags(1000, "1000"));
  ASSERT_FALSE(id.empty());
  auto stub = Connect(cluster.address());
  WaitForState(
      stub.get(), id, [](const v1::Job& j) { return j.state() == v1::JOB_STATE_RUNNING; }, 20000);
  cluster.KillCoordinator(SIGKILL);

  // Restarted with less memory than the job needs: it is failed with the
  // reason, once, and the coordinator serves; a further restart is quiet.
  cluster.set_coordinator_flags({"--max-job-memory", "8M"});  // the job needs about 14.5 MiB
  for (int restart = 0; restart < 2; ++restart) {
    ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
    stub = Connect(cluster.address());
    const v1::Job job = WaitForState(stub.get(), id, IsFinal, 20000);
    EXPECT_EQ(job.state(), v1::JOB_STATE_FAILED);
    EXPECT_THAT(job.error(), HasSubstr("cannot be resumed by this coordinator"));
    EXPECT_THAT(job.error(), HasSubstr("--max-job-memory"));
    ExpectCoordinatorUp(cluster.address());
    if (restart == 0) cluster.KillCoordinator(SIGTERM);
  }
}

// ------------------------------------------------------------------ 2. one owner per store

TEST(StoreOwner, ASecondCoordinatorOnTheSameDbRefusesToStartAndTheFirstIsUnharmed) {
  const std::string dir = MakeTempDir("rpgpe-two-coordinators");
  const std::vector<std::string> flags = MountainCarFlags(150, 21);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  const std::string id = Submit(cluster.address(), flags);
  WaitForState(
      stub.get(), id, [](const v1::Job& j) { return j.iteration() >= 10 || IsFinal(j); }, 60000);

  const Clock::time_point start = Clock::now();
  const CommandResult second = RunCommand(
      {BinDir() + "/rpgpe-coordinator", "--listen", "127.0.0.1:0", "--db", cluster.db()});
  EXPECT_LT(MillisecondsSince(start), 10000);
  EXPECT_NE(second.exit_code, 0);
  const std::string said = second.out + second.err;
  EXPECT_THAT(said, HasSubstr(cluster.db()));
  EXPECT_THAT(said, HasSubstr(absl::StrCat("pid ", cluster.coordinator_pid())));

  const v1::Job job = WaitForState(stub.get(), id, IsFinal, kJobTimeoutMs);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
}

TEST(StoreOwner, AReadOnlyDbIsRefusedAtStart) {
  const std::string dir = MakeTempDir("rpgpe-readonly");
  {
    Cluster cluster(dir);
    ASSERT_FALSE(cluster.StartCoordinator().empty());
    std::vector<std::string> flags = MountainCarFlags(2, 1);
    flags.push_back("--wait-for-env");  // stored without a worker
    ASSERT_FALSE(Submit(cluster.address(), flags).empty());
    cluster.KillCoordinator(SIGTERM);
  }
  const std::string db = dir + "/jobs.db";
  std::vector<std::string> argv;
  if (geteuid() == 0) {
    // Root writes any file: run the coordinator as nobody, on a database it
    // may read but not write, in a directory where it may create the lock.
    ASSERT_EQ(chmod(dir.c_str(), 0777), 0);
    ASSERT_EQ(chmod(db.c_str(), 0644), 0);
    ASSERT_EQ(unlink((db + ".lock").c_str()), 0);  // root's; nobody makes its own
    argv = {"/usr/bin/setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"};
    ASSERT_EQ(access(argv[0].c_str(), X_OK), 0) << "setpriv (util-linux) is needed as root";
  } else {
    ASSERT_EQ(chmod(db.c_str(), 0444), 0);
  }
  argv.insert(argv.end(), {BinDir() + "/rpgpe-coordinator", "--listen", "127.0.0.1:0", "--db", db});
  const Clock::time_point start = Clock::now();
  const CommandResult r = RunCommand(argv);
  EXPECT_LT(MillisecondsSince(start), 10000);
  EXPECT_NE(r.exit_code, 0);
  EXPECT_THAT(r.out + r.err, HasSubstr("read-only"));
  EXPECT_THAT(r.out + r.err, HasSubstr(db));
}

// ------------------------------------------------------------------ 3, 5. bad workers

// A cluster of honest workers and one rpgpe-faulty-worker.
class BadWorker : public ::testing::Test {
 protected:
  void Start(std::vector<std::string> coordinator_flags, int honest, const std::string& fault) {
    dir_ = MakeTempDir("rpgpe-bad-worker");
    cluster_ = std::make_unique<Cluster>(dir_, std::move(coordinator_flags));
    ASSERT_FALSE(cluster_->StartCoordinator().empty());
    for (int i = 0; i < honest; ++i) cluster_->StartWorker(1);
    faulty_ = cluster_->StartWorker(1, {"--fault", fault, "--fault-log", dir_ + "/faults.log"},
                                    "rpgpe-faulty-worker");
    faulty_name_ = "test-worker-" + std::to_string(faulty_);
    ASSERT_TRUE(cluster_->WaitForWorkers(honest + 1, 20000));
    stub_ = Connect(cluster_->address());
  }

  int Faults() const {
    std::istringstream log(ReadFile(dir_ + "/faults.log"));
    int n = 0;
    for (std::string line; std::getline(log, line);) n += line.rfind("FAULT ", 0) == 0;
    return n;
  }

  void ExpectFaultyQuarantined() {
    const v1::WorkerInfo w = WorkerNamed(stub_.get(), faulty_name_);
    EXPECT_TRUE(w.quarantined()) << w.DebugString();
    EXPECT_THAT(w.identity(), HasSubstr(faulty_name_ + "@127.0.0.1"));
    for (const v1::WorkerInfo& other : Workers(stub_.get())) {
      if (other.name() != faulty_name_) {
        EXPECT_FALSE(other.quarantined()) << other.DebugString();
      }
    }
  }

  // One liar beside one honest worker: nobody can tell which lies, so the
  // job waits (RUNNING, the reason in its status) for a third worker to
  // decide; it does not fail. The third joins, the liar is quarantined, and
  // the history is `rpgpe local`'s.
  void ExpectHeldUntilAThirdWorkerDecides(const std::vector<std::string>& flags,
                                          const std::string& tag) {
    const std::vector<nlohmann::json> trace = LocalTrace(flags, cluster_->dir(), tag);
    const std::string id = Submit(cluster_->address(), flags);
    ASSERT_FALSE(id.empty());
    const v1::Job held = WaitForState(
        stub_.get(), id,
        [](const v1::Job& job) {
          return IsFinal(job) ||
                 job.reason().find("waiting for a third worker to decide") != std::string::npos;
        },
        kJobTimeoutMs);
    ASSERT_EQ(held.state(), v1::JOB_STATE_RUNNING) << held.error();
    EXPECT_THAT(held.reason(), HasSubstr("differently, bit for bit, twice"));
    cluster_->StartWorker(1);
    const v1::Job job = WaitForState(stub_.get(), id, IsFinal, kJobTimeoutMs);
    ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
    EXPECT_EQ(job.reason(), "");
    ExpectHistoryEqualsTrace(History(stub_.get(), id), trace);
    ExpectFaultyQuarantined();
  }

  std::string dir_;
  std::unique_ptr<Cluster> cluster_;
  int faulty_ = -1;
  std::string faulty_name_;
  std::unique_ptr<v1::Coordinator::Stub> stub_;
};

TEST_F(BadWorker, OneAnsweringErrorsFailsNoJobIsQuarantinedAndCanBeReleased) {
  Start({"--quarantine-after", "3"}, 2, "error");
  // Ten jobs one after the other, as users would submit them: before the
  // fix, the first error failed the job and every later one with it.
  for (int k = 0; k < 10; ++k) {
    ExpectJobEqualsLocal(*cluster_, stub_.get(), MountainCarFlags(8, 100 + k),
                         "job" + std::to_string(k));
  }
  EXPECT_GE(Faults(), 1);
  ExpectFaultyQuarantined();

  // `rpgpe workers` shows it, and `--release` lifts the quarantine.
  const CommandResult list = Cli(cluster_->address(), {"workers"});
  EXPECT_THAT(list.out, HasSubstr("QUARANTINED"));
  EXPECT_THAT(list.out, HasSubstr("quarantined identities"));
  const std::string identity = WorkerNamed(stub_.get(), faulty_name_).identity();
  const CommandResult release = Cli(cluster_->address(), {"workers", "--release", identity});
  EXPECT_EQ(release.exit_code, 0) << release.err;
  EXPECT_THAT(release.out, HasSubstr("released " + identity));
  EXPECT_FALSE(WorkerNamed(stub_.get(), faulty_name_).quarantined());
  const CommandResult again = Cli(cluster_->address(), {"workers", "--release", identity});
  EXPECT_EQ(again.exit_code, 1) << "a second release finds no quarantine: " << again.err;
  EXPECT_THAT(again.err, HasSubstr("NOT_FOUND"));
}

// Absurd returns (1e308) the reward range cannot catch: brush's rewards are
// bounded below only (reward_min = 0), so they reach the trainer, whose
// non-finite step has the batch evaluated again (issue 27, point 3).
std::vector<std::string> UnboundedAboveFlags(int iterations, int seed) {
  return {"--env",           "brush",
          "--method",        "r-pgpe-ob",
          "--samples",       "10",
          "--horizon",       "10",
          "--iterations",    std::to_string(iterations),
          "--seed",          std::to_string(seed),
          "--lambda0",       "1e-6",
          "--test-episodes", "10"};
}

TEST_F(BadWorker, AbsurdReturnsAreReEvaluatedAndBlamedOnTheirWorker) {
  Start({"--quarantine-after", "1"}, 2, "absurd");
  ExpectJobEqualsLocal(*cluster_, stub_.get(), UnboundedAboveFlags(20, 7), "absurd");
  EXPECT_GE(Faults(), 1);
  ExpectFaultyQuarantined();
}

// Issue 27, point 4: absurd but finite returns, 1e150 x (i + 1) for sample
// i, distinct so that no step looks degenerate, at the coordinator's
// default settings (no verification). The job's bound descriptor declares
// the reward range, so every such answer is malformed (outside ReturnBounds):
// blamed, sent elsewhere, and the history is `rpgpe local`'s bit for bit.
TEST_F(BadWorker, HugeReturnsOutsideTheRewardRangeAreRejectedAtDefaultSettings) {
  Start({}, 2, "huge");
  ExpectJobEqualsLocal(*cluster_, stub_.get(), MountainCarFlags(20, 15), "huge-mountain-car");
  ExpectJobEqualsLocal(*cluster_, stub_.get(),
                       {"--env", "lq", "--samples", "10", "--iterations", "10", "--seed", "16",
                        "--test-episodes", "10"},
                       "huge-lq");
  EXPECT_GE(Faults(), 3);  // the default --quarantine-after
  ExpectFaultyQuarantined();
  EXPECT_THAT(WorkerNamed(stub_.get(), faulty_name_).quarantine_reason(),
              HasSubstr("implausible return"));
}

TEST_F(BadWorker, AnAnswerToAnotherRequestIsRejectedAndBlamed) {
  Start({"--quarantine-after", "1"}, 1, "wrong-binding");
  ExpectJobEqualsLocal(*cluster_, stub_.get(), MountainCarFlags(20, 8), "wrong-binding");
  EXPECT_GE(Faults(), 1);
  ExpectFaultyQuarantined();
}

TEST_F(BadWorker, PlausibleLiesAreCaughtByVerificationAndOutvoted) {
  Start({"--verify-fraction", "1", "--quarantine-after", "1"}, 2, "wrong-values");
  ExpectJobEqualsLocal(*cluster_, stub_.get(), MountainCarFlags(20, 9), "wrong-values");
  EXPECT_GE(Faults(), 1);
  ExpectFaultyQuarantined();
}

TEST_F(BadWorker, ResultsInTheWrongOrderAreCaughtByVerification) {
  Start({"--verify-fraction", "1", "--quarantine-after", "1"}, 2, "reversed");
  ExpectJobEqualsLocal(*cluster_, stub_.get(), MountainCarFlags(20, 10), "reversed");
  EXPECT_GE(Faults(), 1);
  ExpectFaultyQuarantined();
}

TEST_F(BadWorker, ALiarBesideOneHonestWorkerWaitsForAThirdUnderVerification) {
  Start({"--verify-fraction", "1", "--quarantine-after", "1"}, 1, "wrong-values");
  ExpectHeldUntilAThirdWorkerDecides(MountainCarFlags(8, 11), "liar");
}

TEST_F(BadWorker, AbsurdReturnsBesideOneHonestWorkerWaitForAThirdAtDefaultSettings) {
  Start({"--quarantine-after", "1"}, 1, "absurd");
  ExpectHeldUntilAThirdWorkerDecides(UnboundedAboveFlags(8, 12), "absurd-lone");
}

TEST_F(BadWorker, AStallingWorkerMissesItsDeadlinesAndTheJobGoesOn) {
  // Without hedging: a hedge that wins cancels the stalled attempt before
  // its deadline, and a slow worker is not a faulty one.
  // Deadlines of about 1.8 s: the slack plus the job's 200 ms budget per
  // round of rollouts (AttemptDeadlineMs).
  Start({"--deadline-slack-ms", "1000", "--quarantine-after", "2", "--no-hedge"}, 1, "stall");
  std::vector<std::string> flags = MountainCarFlags(10, 12);
  flags.insert(flags.end(), {"--rollout-budget-ms", "200"});
  ExpectJobEqualsLocal(*cluster_, stub_.get(), flags, "stall");
  EXPECT_GE(Faults(), 1);
  ExpectFaultyQuarantined();
}

TEST_F(BadWorker, ASilentWorkerIsQuarantinedByItsHedgedChunksAndTheJobIsNotHeldUp) {
  // Hedging on (the default): a chunk whose first attempt is still silent
  // when its hedge answers is blamed on the silent worker, so it is
  // quarantined after three hedged chunks, long before any deadline (a
  // deadline here is 10 s of slack plus the job's 14 s budget per round).
  Start({"--quarantine-after", "3"}, 2, "stall");
  const auto start = Clock::now();
  ExpectJobEqualsLocal(*cluster_, stub_.get(), MountainCarFlags(20, 14), "silent");
  const double seconds = std::chrono::duration<double>(Clock::now() - start).count();
  EXPECT_GE(Faults(), 1);
  ExpectFaultyQuarantined();
  // A liveness bound, not a latency claim: three hedged chunks cost about
  // 3 x 0.5 s; one missed deadline alone would cost over 24 s.
  EXPECT_LT(seconds, 20.0 * testing::kBuildSlowdown) << "the silent worker held the job up";
}

// ------------------------------------------------------------------ 9. rollout budgets

// Slow rollouts: the synthetic environment busy for 0.3 s a step, 20 steps
// (6 s an episode) against a budget of 700 ms.
std::vector<std::string> SlowFlags() {
  return {"--env",
          "synthetic",
          "--env-param",
          "step_us=300000",
          "--horizon",
          "20",
          "--samples",
          "4",
          "--iterations",
          "2",
          "--seed",
          "5",
          "--test-episodes",
          "1",
          "--rollout-budget-ms",
          "700"};
}

TEST(RolloutBudget, ASlowJobFailsNamingTheBudgetAndQuarantinesNobody) {
  const std::string dir = MakeTempDir("rpgpe-budget");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  for (int i = 0; i < 3; ++i) cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(3, 20000));
  auto stub = Connect(cluster.address());
  const std::string slow = Submit(cluster.address(), SlowFlags());
  ASSERT_FALSE(slow.empty());
  // An unrelated job meanwhile runs on the same workers as if alone.
  ExpectJobEqualsLocal(
      cluster, stub.get(),
      {"--env", "lq", "--iterations", "30", "--seed", "8", "--test-episodes", "10"}, "lq");
  const v1::Job job = WaitForState(stub.get(), slow, IsFinal, kJobTimeoutMs);
  EXPECT_EQ(job.state(), v1::JOB_STATE_FAILED);
  EXPECT_THAT(job.error(), HasSubstr("environment 'synthetic': sample "));
  EXPECT_THAT(job.error(), HasSubstr("ran past its rollout budget of 700 ms (rollout_budget_ms)"));
  EXPECT_THAT(job.error(), HasSubstr("reproduced on workers"));
  for (const v1::WorkerInfo& w : Workers(stub.get())) {
    EXPECT_FALSE(w.quarantined()) << w.DebugString();
  }
}

TEST(RolloutBudget, TheBudgetIsInTheSpecAndOutOfRangeIsRefusedNamingTheField) {
  const std::string dir = MakeTempDir("rpgpe-budget-spec");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  for (const char* bad : {"0", "-1", "604800001"}) {
    const CommandResult r =
        Cli(cluster.address(), {"submit", "--env", "lq", "--rollout-budget-ms", bad});
    EXPECT_EQ(r.exit_code, 2) << bad << ": " << r.out << r.err;
    EXPECT_THAT(r.err, HasSubstr("rollout_budget_ms: must be in [1, 604800000] (ms)")) << bad;
  }
  // The default derives from the horizon: 10 s + 100 ms x T.
  const std::string id = Submit(cluster.address(), {"--env", "lq", "--horizon", "30"});
  ASSERT_FALSE(id.empty());
  v1::GetJobRequest request;
  request.set_job_id(id);
  v1::Job job;
  grpc::ClientContext context;
  ASSERT_TRUE(stub->GetJob(&context, request, &job).ok());
  EXPECT_EQ(job.spec().rollout_budget_ms(), 13'000);
}

// ------------------------------------------------------------------ 4. non-finite steps

TEST(NonFiniteStep, FailsTheJobBeforeAnythingIsStoredLocallyAndRemotely) {
  const std::vector<std::string> flags = {"--env",           "lq",    "--step",       "constant",
                                          "--learning-rate", "1e308", "--iterations", "5",
                                          "--seed",          "2",     "--output",     "json"};
  std::vector<std::string> local = {BinDir() + "/rpgpe", "local"};
  local.insert(local.end(), flags.begin(), flags.end());
  const CommandResult r = RunCommand(local);
  EXPECT_EQ(r.exit_code, 1) << r.out << r.err;
  EXPECT_THAT(r.err, HasSubstr("non-finite"));
  EXPECT_THAT(r.out, Not(HasSubstr("null")));

  const std::string dir = MakeTempDir("rpgpe-nonfinite");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  const std::string id =
      Submit(cluster.address(), std::vector<std::string>(flags.begin(), flags.end() - 2));
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, kJobTimeoutMs);
  EXPECT_EQ(job.state(), v1::JOB_STATE_FAILED);
  EXPECT_THAT(job.error(), HasSubstr("non-finite"));
  for (const v1::IterationRecord& record : History(stub.get(), id)) {
    for (double x : record.eta_next()) EXPECT_TRUE(std::isfinite(x));
  }
  for (double x : job.eta()) EXPECT_TRUE(std::isfinite(x));
  // The worker did nothing wrong.
  for (const v1::WorkerInfo& w : Workers(stub.get())) EXPECT_FALSE(w.quarantined());
}

// ------------------------------------------------------------------ 7. sizes

TEST(Sizes, HugeNamesAndValuesAreInvalidArgumentAndSpecFilesAreBounded) {
  const std::string dir = MakeTempDir("rpgpe-sizes");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  auto stub = Connect(cluster.address());

  v1::SubmitJobRequest request;
  request.mutable_spec()->mutable_env()->set_name("lq");
  request.mutable_spec()->set_name(std::string(10 << 20, 'n'));  // 10 MB
  v1::SubmitJobResponse response;
  grpc::Status s = Call(stub.get(), &v1::Coordinator::Stub::SubmitJob, request, &response);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(), HasSubstr("name: at most 256 bytes"));
  ExpectCoordinatorUp(cluster.address());

  request.mutable_spec()->set_name("ok");
  request.mutable_spec()->mutable_env()->set_name(std::string(100 << 10, 'e'));  // 100 KB
  s = Call(stub.get(), &v1::Coordinator::Stub::SubmitJob, request, &response);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << s.error_message();
  EXPECT_THAT(s.error_message(), HasSubstr("env.name"));
  EXPECT_LT(s.error_message().size(), 1024u) << "the value is echoed in full";

  for (const char* command : {"submit", "local"}) {
    const Clock::time_point start = Clock::now();
    std::vector<std::string> argv = {BinDir() + "/rpgpe", command, "--spec", "/dev/zero"};
    if (std::string(command) == "submit")
      argv.insert(argv.end(), {"--coordinator", cluster.address()});
    const CommandResult r = RunCommand(argv);
    EXPECT_LT(MillisecondsSince(start), 10000);
    EXPECT_EQ(r.exit_code, 2) << command << ": " << r.err;
    EXPECT_THAT(r.err, HasSubstr("--spec"));
  }
  ExpectCoordinatorUp(cluster.address());
}

// ------------------------------------------------------------------ 8. abandoned work

// CPU seconds (user + system) the process has used so far.
double CpuSeconds(pid_t pid) {
  std::istringstream stat(ReadFile("/proc/" + std::to_string(pid) + "/stat"));
  std::string field;
  // Fields 14 and 15 (utime, stime), after "(comm)", which has no spaces here.
  for (int i = 1; i <= 13 && stat >> field; ++i) {
  }
  long utime = 0, stime = 0;
  stat >> utime >> stime;
  return static_cast<double>(utime + stime) / static_cast<double>(sysconf(_SC_CLK_TCK));
}

TEST(Cancel, TheWorkerStopsWithinOneRollout) {
  const std::string dir = MakeTempDir("rpgpe-cancel");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  const int worker = cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  // Rollouts of 0.5 s of busy CPU each (100 steps of 5 ms), 8 per batch.
  const std::string id =
      Submit(cluster.address(), {"--env", "synthetic", "--env-param", "step_us=5000", "--horizon",
                                 "100", "--samples", "8", "--iterations", "3"});
  WaitForState(
      stub.get(), id, [](const v1::Job& j) { return j.state() == v1::JOB_STATE_RUNNING; }, 20000);
  std::this_thread::sleep_for(std::chrono::milliseconds(700));  // mid-batch
  const CommandResult cancel = Cli(cluster.address(), {"cancel", id});
  ASSERT_EQ(cancel.exit_code, 0) << cancel.err;
  // One rollout (0.5 s) may finish; after that the worker is idle.
  std::this_thread::sleep_for(std::chrono::milliseconds(1000));
  const double before = CpuSeconds(cluster.worker_pid(worker));
  std::this_thread::sleep_for(std::chrono::milliseconds(2000));
  const double spent = CpuSeconds(cluster.worker_pid(worker)) - before;
  EXPECT_LT(spent, 0.3) << "the worker kept computing the cancelled batch";
}

// ------------------------------------------------------------------ 10. addresses

TEST(Addresses, AMalformedCoordinatorAddressIsAUsageErrorAtOnceForTheWorker) {
  for (const std::string& address : {std::string(""), std::string("127.0.0.1"),
                                     std::string("127.0.0.1:abc"), std::string("h:99999")}) {
    const Clock::time_point start = Clock::now();
    const CommandResult r =
        RunCommand({BinDir() + "/rpgpe-worker", "--coordinator", address, "--threads", "1"});
    EXPECT_LT(MillisecondsSince(start), 5000) << address;
    EXPECT_EQ(r.exit_code, 2) << "'" << address << "': " << r.err;
    EXPECT_THAT(r.out + r.err, HasSubstr("--coordinator")) << address;
  }
}

// ------------------------------------------------------------------ 6. keepalive

// An idle minute with production heartbeat and keepalive settings: nobody
// leaves, no id changes, no error or warning in any log, and the next job
// runs at once. (Its own ctest entry: reliability_keepalive_test.)
TEST(Keepalive, AnIdleMinuteDropsNoWorkerAndLogsNoError) {
  const std::string dir = MakeTempDir("rpgpe-keepalive");
  Cluster cluster(dir);
  cluster.set_fast_heartbeats(false);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  auto stub = Connect(cluster.address());
  ExpectJobEqualsLocal(cluster, stub.get(), MountainCarFlags(5, 31), "before");
  std::set<std::string> ids_before;
  for (const v1::WorkerInfo& w : Workers(stub.get())) ids_before.insert(w.worker_id());

  std::this_thread::sleep_for(std::chrono::seconds(65));

  std::set<std::string> ids_after;
  for (const v1::WorkerInfo& w : Workers(stub.get())) ids_after.insert(w.worker_id());
  EXPECT_EQ(ids_after, ids_before);
  const Clock::time_point start = Clock::now();
  ExpectJobEqualsLocal(cluster, stub.get(), MountainCarFlags(5, 32), "after");
  EXPECT_LT(MillisecondsSince(start), 20000);

  // No warning or error of ours, and no raw gRPC log line (E1215 ...) on
  // stderr: gRPC's own lines go through spdlog.
  const std::regex raw_grpc_line(R"(^[EWIF]\d{4} )");
  for (const std::string& log :
       {cluster.coordinator_log(), cluster.worker_log(0), cluster.worker_log(1)}) {
    std::istringstream lines(log);
    for (std::string line; std::getline(lines, line);) {
      EXPECT_THAT(line, Not(HasSubstr("[warning]")));
      EXPECT_THAT(line, Not(HasSubstr("[error]")));
      EXPECT_THAT(line, Not(HasSubstr("too_many_pings")));
      EXPECT_THAT(line, Not(HasSubstr(" left")));
      EXPECT_FALSE(std::regex_search(line, raw_grpc_line)) << line;
    }
  }
}

}  // namespace
}  // namespace rpgpe
