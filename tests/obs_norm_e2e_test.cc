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
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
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
// With a test every 10 iterations, so that the best test so far moves.
std::vector<std::string> NormalizedFlags(int iterations, int seed) {
  std::vector<std::string> flags = LinearFlags(iterations, seed, true);
  flags.push_back("--test-interval");
  flags.push_back("10");
  return flags;
}

// The best test of a job whose history is trace[0, end) and whose final test
// (at iteration `end`) returned `final_return`: the first of the highest
// (common/trainer.h, BestIterate), as {iteration, test return}.
std::pair<int64_t, double> ExpectedBest(const std::vector<nlohmann::json>& trace, size_t end,
                                        double final_return) {
  std::pair<int64_t, double> best = {-1, 0.0};
  for (size_t k = 0; k < end; ++k) {
    const nlohmann::json& t = trace[k].at("test_return");
    if (t.is_null()) continue;
    if (best.first < 0 || t.get<double>() > best.second) best = {static_cast<int64_t>(k), t};
  }
  if (best.first < 0 || final_return > best.second)
    best = {static_cast<int64_t>(end), final_return};
  return best;
}

// The job's best, as its status and its result give it, equals `expected`.
void ExpectBest(const v1::Job& job, std::pair<int64_t, double> expected) {
  ASSERT_TRUE(job.has_best());
  EXPECT_EQ(job.best().iteration(), expected.first);
  EXPECT_EQ(job.best().test_return(), expected.second);
  EXPECT_EQ(job.best().eta_size(), 0);  // the status carries no vectors
  ASSERT_TRUE(job.result().has_best());
  EXPECT_EQ(job.result().best().iteration(), expected.first);
  EXPECT_EQ(job.result().best().test_return(), expected.second);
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
  nlohmann::json local_result;
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref", &local_result);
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
  // Its final test at 30 is the 120-iteration run's test of record 30.
  EXPECT_EQ(short_job.result().test_return(), trace[30].at("test_return").get<double>());
  ExpectBest(short_job, ExpectedBest(trace, 30, short_job.result().test_return()));

  // A fork continues from the finished job's checkpoint, its observation
  // totals included: iterations [30, 60) of the long run.
  CommandResult fork = cluster.Cli({"fork", short_id, "--iterations", "30"});
  ASSERT_EQ(fork.exit_code, 0) << fork.err;
  const std::string fork_id = Trimmed(fork.out);
  const v1::Job forked = WaitForState(stub.get(), fork_id, IsFinal, 120000);
  ASSERT_EQ(forked.state(), v1::JOB_STATE_SUCCEEDED) << forked.error();
  ExpectHistoryEqualsTrace(History(stub.get(), fork_id), Slice(trace, 30, 60));
  // The fork continues its parent's best: over the tests of 0 .. 50 and its own final one.
  ExpectBest(forked, ExpectedBest(trace, 60, forked.result().test_return()));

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
  // Through the kills and the restart, the best is `rpgpe local`'s, its
  // distribution to the bit.
  EXPECT_EQ(job.result().test_return(), local_result.at("test_return").get<double>());
  const std::pair<int64_t, double> best =
      ExpectedBest(trace, kIterations, job.result().test_return());
  ExpectBest(job, best);
  ASSERT_FALSE(local_result.at("best").is_null());
  EXPECT_EQ(local_result.at("best").at("iteration").get<int64_t>(), best.first);
  EXPECT_EQ(local_result.at("best").at("test_return").get<double>(), best.second);
  // `rpgpe result` (GetResult) carries the best test's vectors; the status does not.
  EXPECT_EQ(job.result().best().eta_size(), 0);
  CommandResult result = cluster.Cli({"result", id, "--output", "json"});
  ASSERT_EQ(result.exit_code, 0) << result.err;
  const nlohmann::json served = nlohmann::json::parse(result.out);
  EXPECT_EQ(served.at("best"), local_result.at("best"));
  if (best.first < kIterations) {  // a record's test: that record's distribution
    EXPECT_EQ(local_result.at("best").at("eta"), trace[best.first].at("eta"));
  }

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
  // `rpgpe status` shows the normalization and the best test.
  CommandResult status = cluster.Cli({"status", id});
  EXPECT_EQ(status.exit_code, 0) << status.err;
  EXPECT_THAT(status.out, HasSubstr("observation normalization running"));
  EXPECT_THAT(status.out,
              HasSubstr(absl::StrCat("best test return ", absl::StrFormat("%.6g", best.second),
                                     " at iteration ", best.first)));
  CommandResult list = cluster.Cli({"list", "--output", "json"});
  ASSERT_EQ(list.exit_code, 0) << list.err;
  bool listed = false;
  const nlohmann::json listing = nlohmann::json::parse(list.out);
  for (const nlohmann::json& j : listing.at("items")) {
    if (j.at("id").get<std::string>() != id) continue;
    listed = true;
    EXPECT_EQ(j.at("best_iteration").get<int64_t>(), best.first);
    EXPECT_EQ(j.at("best_test_return").get<double>(), best.second);
  }
  EXPECT_TRUE(listed) << id << " not in " << list.out;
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
  EXPECT_THAT(status.out, HasSubstr("policy linear, features rbf (7 x 7 centres, widths 1,1), "
                                    "bias true, d = 50"));
}

}  // namespace
}  // namespace rpgpe
