// End-to-end tests of the distributed service: the real rpgpe-coordinator,
// rpgpe-worker and rpgpe binaries started on loopback with ephemeral ports.
//
// The central property: a job's history through the coordinator equals the
// in-process trainer's trace (`rpgpe local --trace`) for the same spec and
// seed, bit for bit, for any number of workers and across worker and
// coordinator crashes.
#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <chrono>
#include <fstream>
#include <functional>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/history.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::Call;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::Connect;
using ::rpgpe::testing::Doubles;
using ::rpgpe::testing::ExpectHistoryEqualsTrace;
using ::rpgpe::testing::History;
using ::rpgpe::testing::IsFinal;
using ::rpgpe::testing::JsonLines;
using ::rpgpe::testing::LocalTrace;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::MountainCarFlags;
using ::rpgpe::testing::ReadJsonLines;
using ::rpgpe::testing::RunCommand;
using ::rpgpe::testing::Submit;
using ::rpgpe::testing::WaitForState;
using ::testing::HasSubstr;

class DistributedRun : public ::testing::TestWithParam<int> {};

TEST_P(DistributedRun, HistoryEqualsLocalTraceBitForBit) {
  const int workers = GetParam();
  const std::string dir = MakeTempDir("rpgpe-dist");
  const std::vector<std::string> flags = MountainCarFlags(50, 11);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  ASSERT_EQ(trace.size(), 50u);

  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  for (int i = 0; i < workers; ++i) cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(workers, 20000));
  auto stub = Connect(cluster.address());

  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  // `rpgpe watch` follows the job to the end; its exit code is the outcome.
  CommandResult watch =
      RunCommand({BinDir() + "/rpgpe", "watch", id, "--coordinator", cluster.address()});
  EXPECT_EQ(watch.exit_code, 0) << watch.out << watch.err;
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 60000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);

  // The result equals the local run's final line.
  CommandResult local = RunCommand([&] {
    std::vector<std::string> argv = {BinDir() + "/rpgpe", "local", "--output", "json"};
    argv.insert(argv.end(), flags.begin(), flags.end());
    return argv;
  }());
  ASSERT_EQ(local.exit_code, 0) << local.err;
  std::istringstream lines(local.out);
  std::string line, last;
  while (std::getline(lines, line)) {
    if (!line.empty()) last = line;
  }
  const nlohmann::json final_line = nlohmann::json::parse(last);
  ASSERT_EQ(final_line.at("type"), "result") << last;
  v1::GetResultRequest request;
  request.set_job_id(id);
  v1::JobResult result;
  ASSERT_TRUE(Call(stub.get(), &v1::Coordinator::Stub::GetResult, request, &result).ok());
  EXPECT_EQ(result.test_return(), final_line.at("test_return").get<double>());
  EXPECT_EQ(Doubles(result.eta()), final_line.at("eta").get<std::vector<double>>());
  EXPECT_EQ(Doubles(result.tau()), final_line.at("tau").get<std::vector<double>>());

  // `rpgpe history --output json` prints the same lines as `rpgpe local
  // --output json` (its per-iteration lines), timing aside.
  CommandResult history = RunCommand(
      {BinDir() + "/rpgpe", "history", id, "--output", "json", "--coordinator", cluster.address()});
  ASSERT_EQ(history.exit_code, 0) << history.err;
  auto iteration_lines = [](const std::string& out) {
    std::vector<nlohmann::json> records;
    std::istringstream in(out);
    std::string text;
    while (std::getline(in, text)) {
      if (text.empty()) continue;
      nlohmann::json j = nlohmann::json::parse(text);
      if (j.at("type") != "iteration") continue;  // local's final result line
      j.erase("seconds");
      records.push_back(j);
    }
    return records;
  };
  const std::vector<nlohmann::json> remote_lines = iteration_lines(history.out);
  const std::vector<nlohmann::json> local_lines = iteration_lines(local.out);
  ASSERT_EQ(remote_lines.size(), 50u);
  ASSERT_EQ(remote_lines.size(), local_lines.size());
  for (size_t i = 0; i < local_lines.size(); ++i) {
    EXPECT_EQ(remote_lines[i], local_lines[i]) << "line " << i;
  }
}

INSTANTIATE_TEST_SUITE_P(Workers, DistributedRun, ::testing::Values(1, 2, 3));

// The field's configuration (issue 17: SyS-PGPE, ClipUp, centered ranks)
// through a coordinator and 2 workers equals `rpgpe local` bit for bit; a
// fork continues from its parent's checkpoint (the ClipUp velocity
// included) and a coordinator SIGKILLed mid-job recovers, both to the same
// history.
std::vector<std::string> FieldFlags(int iterations, int seed) {
  std::vector<std::string> flags = MountainCarFlags(iterations, seed);
  for (const char* f : {"--method", "sys-pgpe", "--sampling", "symmetric", "--step", "clipup",
                        "--learning-rate", "0.05", "--momentum", "0.8", "--tau-learning-rate",
                        "0.02", "--tau-max-change", "0.1", "--fitness-shaping", "centered-ranks"}) {
    flags.push_back(f);
  }
  return flags;
}

TEST(FieldConfiguration, HistoryEqualsLocalTraceBitForBitAndSurvivesACoordinatorCrash) {
  const std::string dir = MakeTempDir("rpgpe-field");
  const std::vector<std::string> flags = FieldFlags(300, 17);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  ASSERT_EQ(trace.size(), 300u);
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  auto stub = Connect(cluster.address());

  const std::string short_id = Submit(cluster.address(), FieldFlags(12, 17));
  ASSERT_FALSE(short_id.empty());
  const v1::Job short_job = WaitForState(stub.get(), short_id, IsFinal, 60000);
  ASSERT_EQ(short_job.state(), v1::JOB_STATE_SUCCEEDED) << short_job.error();
  const std::vector<v1::IterationRecord> short_history = History(stub.get(), short_id);
  ASSERT_EQ(short_history.size(), 12u);
  ExpectHistoryEqualsTrace(short_history,
                           std::vector<nlohmann::json>(trace.begin(), trace.begin() + 12));
  // A fork continues from the finished job's checkpoint (distribution and
  // ClipUp velocity): its history is iterations [12, 30) of the long run.
  CommandResult fork = RunCommand({BinDir() + "/rpgpe", "fork", short_id, "--iterations", "18",
                                   "--coordinator", cluster.address()});
  ASSERT_EQ(fork.exit_code, 0) << fork.err;
  std::string fork_id = fork.out;
  while (!fork_id.empty() && fork_id.back() == '\n') fork_id.pop_back();
  const v1::Job forked = WaitForState(stub.get(), fork_id, IsFinal, 60000);
  ASSERT_EQ(forked.state(), v1::JOB_STATE_SUCCEEDED) << forked.error();
  ExpectHistoryEqualsTrace(History(stub.get(), fork_id),
                           std::vector<nlohmann::json>(trace.begin() + 12, trace.begin() + 30));

  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  const v1::Job mid = WaitForState(
      stub.get(), id, [](const v1::Job& j) { return j.iteration() >= 20 || IsFinal(j); }, 60000);
  ASSERT_FALSE(IsFinal(mid)) << "job finished before the coordinator could be killed";
  cluster.KillCoordinator(SIGKILL);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  stub = Connect(cluster.address());
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  EXPECT_EQ(job.spec().method(), "sys-pgpe");
  EXPECT_EQ(job.spec().fitness_shaping(), "centered-ranks");
  EXPECT_EQ(job.spec().step().kind(), "clipup");
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);

  // `rpgpe status` shows the configuration.
  CommandResult status =
      RunCommand({BinDir() + "/rpgpe", "status", id, "--coordinator", cluster.address()});
  EXPECT_EQ(status.exit_code, 0) << status.err;
  EXPECT_THAT(status.out, HasSubstr("sys-pgpe"));
  EXPECT_THAT(status.out, HasSubstr("step clipup: step size 0.05, momentum 0.8, max speed 0.1"));
  EXPECT_THAT(status.out, HasSubstr("fitness shaping centered-ranks"));
}

// The catalog: every worker announces the built-in environments with their
// fingerprints, and `rpgpe envs` lists them with the workers that offer them
// (the same fingerprints `rpgpe envs --local` computes in-process).
TEST(Catalog, EnvsListsWhatTheWorkersOfferWithTheLocalFingerprints) {
  const std::string dir = MakeTempDir("rpgpe-envs");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  const CommandResult remote = RunCommand(
      {BinDir() + "/rpgpe", "envs", "--output", "json", "--coordinator", cluster.address()});
  ASSERT_EQ(remote.exit_code, 0) << remote.err;
  const CommandResult local =
      RunCommand({BinDir() + "/rpgpe", "envs", "--local", "--output", "json"});
  ASSERT_EQ(local.exit_code, 0) << local.err;
  std::map<std::string, std::string> local_fingerprints;
  // One object each: {"items": [offer, ...]}.
  const nlohmann::json local_catalog = nlohmann::json::parse(local.out);
  for (const nlohmann::json& o : local_catalog.at("items")) {
    local_fingerprints[o["environment"]["name"]] = o["environment"]["fingerprint"];
  }
  const nlohmann::json offers = nlohmann::json::parse(remote.out).at("items");
  ASSERT_EQ(offers.size(), local_fingerprints.size()) << remote.out;
  for (const nlohmann::json& o : offers) {
    const std::string name = o["environment"]["name"];
    EXPECT_EQ(o["environment"]["fingerprint"], local_fingerprints[name]) << name;
    EXPECT_EQ(o["worker_ids"].size(), 2u) << name;
  }
  const CommandResult text =
      RunCommand({BinDir() + "/rpgpe", "envs", "mountain-car", "--coordinator", cluster.address()});
  ASSERT_EQ(text.exit_code, 0) << text.err;
  EXPECT_THAT(text.out, HasSubstr("goal"));
  EXPECT_THAT(text.out, HasSubstr("in (-1.2, 0.5]"));
  const CommandResult unknown =
      RunCommand({BinDir() + "/rpgpe", "envs", "pendulum", "--coordinator", cluster.address()});
  EXPECT_NE(unknown.exit_code, 0);
  EXPECT_THAT(unknown.err, HasSubstr("no environment 'pendulum' is offered by a live worker"));
}

// Counts the live workers the coordinator lists.
int LiveWorkers(v1::Coordinator::Stub* stub) {
  return static_cast<int>(::rpgpe::testing::Workers(stub).size());
}

// Two builds of one environment that differ in the last bit of every return
// (rpgpe-faulty-worker --nudge-env) never serve the same job: with both on
// offer, a job is refused at submit naming both; with the job bound to one,
// the other joins and gets no chunk, and the history is the local one.
TEST(Catalog, AJobRunsOnlyOnItsBuildAndMixedBuildsAreRefusedAtSubmit) {
  const std::string dir = MakeTempDir("rpgpe-builds");
  // Long enough (a few seconds) for the other build to join while it runs.
  const std::vector<std::string> flags = MountainCarFlags(3000, 8);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  auto stub = Connect(cluster.address());
  cluster.StartWorker(1);
  const std::vector<std::string> nudged = {"--nudge-env", "mountain-car", "--fault",
                                           "honest",      "--name",       "nudged"};
  const int other = cluster.StartWorker(1, nudged, "rpgpe-faulty-worker");
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));

  std::vector<std::string> argv = {BinDir() + "/rpgpe", "submit", "--coordinator",
                                   cluster.address()};
  argv.insert(argv.end(), flags.begin(), flags.end());
  const CommandResult refused = RunCommand(argv);
  EXPECT_EQ(refused.exit_code, 2) << refused.out << refused.err;
  EXPECT_THAT(
      refused.err,
      HasSubstr("builds of 'mountain-car' that the coordinator's rule cannot choose between"));
  EXPECT_THAT(refused.err, HasSubstr("on worker nudged"));
  EXPECT_THAT(refused.err, HasSubstr("on worker test-worker-0"));
  // Another environment, offered identically by both, is fine meanwhile.
  const std::string lq = Submit(cluster.address(), {"--env", "lq", "--iterations", "3"});
  ASSERT_FALSE(lq.empty());
  EXPECT_EQ(WaitForState(stub.get(), lq, IsFinal, 60000).state(), v1::JOB_STATE_SUCCEEDED);

  cluster.KillWorker(other, SIGKILL);
  for (int i = 0; i < 200 && LiveWorkers(stub.get()) != 1; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_EQ(LiveWorkers(stub.get()), 1);
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  cluster.StartWorker(1, nudged, "rpgpe-faulty-worker");
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  const v1::Job joined = WaitForState(
      stub.get(), id, [](const v1::Job&) { return true; }, 1000);
  ASSERT_FALSE(IsFinal(joined)) << "the job ended before the other build joined";
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  // Bound to the real build: the fingerprint `rpgpe envs --local` computes.
  const CommandResult local =
      RunCommand({BinDir() + "/rpgpe", "envs", "mountain-car", "--local", "--output", "json"});
  ASSERT_EQ(local.exit_code, 0) << local.err;
  const nlohmann::json local_offers = nlohmann::json::parse(local.out).at("items");
  ASSERT_EQ(local_offers.size(), 1u) << local.out;
  EXPECT_EQ(job.spec().environment().fingerprint(),
            local_offers[0]["environment"]["fingerprint"].get<std::string>());
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
  for (const v1::WorkerInfo& w : ::rpgpe::testing::Workers(stub.get())) {
    if (w.name() == "nudged") {
      EXPECT_EQ(w.chunks_done() + w.chunks_failed(), 0) << "the other build got chunks";
    } else {
      EXPECT_GT(w.chunks_done(), 0);
    }
  }
}

// An environment that no live worker offers: refused, unless the job may
// wait; it then waits (its status says why), also across a coordinator
// restart before any worker came, and trains once a worker offers it.
TEST(Catalog, AJobSubmittedWithWaitForEnvWaitsAcrossARestartThenMatchesLocal) {
  const std::string dir = MakeTempDir("rpgpe-waitenv");
  const std::vector<std::string> flags = MountainCarFlags(30, 9);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  std::vector<std::string> argv = {BinDir() + "/rpgpe", "submit", "--coordinator",
                                   cluster.address()};
  argv.insert(argv.end(), flags.begin(), flags.end());
  const CommandResult refused = RunCommand(argv);
  EXPECT_EQ(refused.exit_code, 2) << refused.out << refused.err;
  EXPECT_THAT(refused.err, HasSubstr("env.name: no live worker offers 'mountain-car'"));
  EXPECT_THAT(refused.err, HasSubstr("--wait-for-env"));

  std::vector<std::string> waiting_flags = flags;
  waiting_flags.push_back("--wait-for-env");
  const std::string id = Submit(cluster.address(), waiting_flags);
  ASSERT_FALSE(id.empty());
  for (int restart = 0; restart < 2; ++restart) {
    auto stub = Connect(cluster.address());
    const v1::Job waiting = WaitForState(
        stub.get(), id, [](const v1::Job& j) { return !j.reason().empty() || IsFinal(j); }, 20000);
    EXPECT_EQ(waiting.state(), v1::JOB_STATE_PENDING);
    EXPECT_THAT(waiting.reason(), HasSubstr("waiting for its environment"));
    EXPECT_FALSE(waiting.spec().has_environment());
    const CommandResult status =
        RunCommand({BinDir() + "/rpgpe", "status", id, "--coordinator", cluster.address()});
    EXPECT_THAT(status.out, HasSubstr("no live worker offers 'mountain-car'"));
    if (restart == 0) {
      cluster.KillCoordinator(SIGKILL);
      ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
    }
  }
  cluster.StartWorker(1);
  auto stub = Connect(cluster.address());
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  EXPECT_EQ(job.spec().environment().name(), "mountain-car");
  EXPECT_THAT(job.spec().environment().fingerprint(), ::testing::StartsWith("p1:"));
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
}

TEST(WorkerCrash, SigkilledWorkerMidJobLeavesHistoryIdentical) {
  const std::string dir = MakeTempDir("rpgpe-wkill");
  const std::vector<std::string> flags = MountainCarFlags(400, 5);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  auto stub = Connect(cluster.address());
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  const v1::Job mid = WaitForState(
      stub.get(), id, [](const v1::Job& j) { return j.iteration() >= 20 || IsFinal(j); }, 60000);
  ASSERT_FALSE(IsFinal(mid)) << "job finished before the worker could be killed";
  cluster.KillWorker(0, SIGKILL);
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
}

TEST(CoordinatorCrash, SigkilledCoordinatorResumesWithIdenticalHistory) {
  const std::string dir = MakeTempDir("rpgpe-ckill");
  const std::vector<std::string> short_flags = MountainCarFlags(10, 3);
  const std::vector<std::string> long_flags = MountainCarFlags(400, 4);
  const std::vector<nlohmann::json> trace = LocalTrace(long_flags, dir, "long");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  auto stub = Connect(cluster.address());

  const std::string finished_id = Submit(cluster.address(), short_flags);
  const v1::Job finished = WaitForState(stub.get(), finished_id, IsFinal, 60000);
  ASSERT_EQ(finished.state(), v1::JOB_STATE_SUCCEEDED);
  const std::vector<v1::IterationRecord> finished_history = History(stub.get(), finished_id);

  const std::string id = Submit(cluster.address(), long_flags);
  const v1::Job mid = WaitForState(
      stub.get(), id, [](const v1::Job& j) { return j.iteration() >= 20 || IsFinal(j); }, 60000);
  ASSERT_FALSE(IsFinal(mid)) << "job finished before the coordinator could be killed";
  cluster.KillCoordinator(SIGKILL);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  stub = Connect(cluster.address());
  // Workers notice the restart on their next heartbeat and register again.
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);

  // The job that had finished before the crash is intact.
  v1::GetJobRequest request;
  request.set_job_id(finished_id);
  v1::Job again;
  ASSERT_TRUE(Call(stub.get(), &v1::Coordinator::Stub::GetJob, request, &again).ok());
  EXPECT_EQ(again.state(), v1::JOB_STATE_SUCCEEDED);
  EXPECT_EQ(again.result().test_return(), finished.result().test_return());
  const std::vector<v1::IterationRecord> after = History(stub.get(), finished_id);
  ASSERT_EQ(after.size(), finished_history.size());
  for (size_t i = 0; i < after.size(); ++i) {
    EXPECT_EQ(after[i].SerializeAsString(), finished_history[i].SerializeAsString());
  }
}

// Durability by determinism: under group commit (a long interval, so that
// many published iterations are not yet in the store) the coordinator is
// SIGKILLed at random moments. Every record a client saw before a crash is
// the record the job finally has, and the history equals `rpgpe local`.
TEST(CoordinatorCrash, RandomSigkillsUnderGroupCommitNeverChangeASeenRecord) {
  const std::string dir = MakeTempDir("rpgpe-gkill");
  const std::vector<std::string> flags = MountainCarFlags(3000, 6);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  Cluster cluster(dir, {"--commit-interval-ms", "300"});
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  auto stub = Connect(cluster.address());
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  std::mt19937 random(20261217);  // the kill moments; fixed so a failure reproduces
  std::uniform_int_distribution<int> delay_ms(20, 400);
  std::map<int64_t, v1::IterationRecord> seen;  // what a client was shown
  int recomputed = 0;                           // restarts that went back
  int kills = 0;
  for (int kill = 0; kill < 5; ++kill) {
    std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms(random)));
    v1::GetJobRequest request;
    request.set_job_id(id);
    v1::Job job;
    ASSERT_TRUE(Call(stub.get(), &v1::Coordinator::Stub::GetJob, request, &job).ok());
    if (IsFinal(job)) break;
    if (job.has_latest()) seen[job.latest().iteration()] = job.latest();
    cluster.KillCoordinator(SIGKILL);
    ++kills;
    ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
    stub = Connect(cluster.address());
    v1::Job resumed;
    ASSERT_TRUE(Call(stub.get(), &v1::Coordinator::Stub::GetJob, request, &resumed).ok());
    recomputed += resumed.iteration() < job.iteration();
    ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  }
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  const std::vector<v1::IterationRecord> history = History(stub.get(), id);
  ExpectHistoryEqualsTrace(history, trace);
  ASSERT_EQ(history.size(), 3000u);
  EXPECT_FALSE(seen.empty());
  for (const auto& [iteration, record] : seen) {
    SCOPED_TRACE(iteration);
    const v1::IterationRecord& final_record = history[iteration];
    EXPECT_EQ(final_record.mean_return(), record.mean_return());
    EXPECT_EQ(Doubles(final_record.returns()), Doubles(record.returns()));
    EXPECT_EQ(final_record.lambda(), record.lambda());
    EXPECT_EQ(final_record.direction_norm(), record.direction_norm());
  }
  // Not asserted (it depends on timing): how many restarts recomputed
  // iterations that had been published but not committed.
  std::cout << "restarts that recomputed published iterations: " << recomputed << " of " << kills
            << std::endl;
}

// ---------------------------------------------------------------- paged history

// One GetHistory call.
grpc::Status HistoryPage(v1::Coordinator::Stub* stub, const v1::GetHistoryRequest& request,
                         v1::GetHistoryResponse* response) {
  return Call(stub, &v1::Coordinator::Stub::GetHistory, request, response);
}

std::vector<int64_t> Iterations(const v1::GetHistoryResponse& response) {
  std::vector<int64_t> out;
  for (const v1::IterationRecord& r : response.records()) out.push_back(r.iteration());
  return out;
}

std::vector<int64_t> Range(int64_t begin, int64_t end) {
  std::vector<int64_t> out;
  for (int64_t i = begin; i < end; ++i) out.push_back(i);
  return out;
}

// A 25-iteration job read 10 records a page: exactly 3 pages (10, 10, 5),
// the records in order and equal to the local trace; a read mask drops the
// vectors (and `rpgpe history --fields` prints just those fields); bad
// tokens, sizes and masks are INVALID_ARGUMENT naming the field.
TEST(PagedHistory, PagesFieldMaskAndBadRequests) {
  const std::string dir = MakeTempDir("rpgpe-pages");
  const std::vector<std::string> flags = {"--env",           "lq", "--samples",       "6",
                                          "--iterations",    "25", "--seed",          "5",
                                          "--test-episodes", "3",  "--test-interval", "4"};
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  ASSERT_EQ(trace.size(), 25u);
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(2);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 60000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  EXPECT_EQ(job.spec().record_vectors(), "all");  // lq's d is small: auto is all

  v1::GetHistoryRequest request;
  request.set_job_id(id);
  request.set_page_size(10);
  std::vector<v1::IterationRecord> paged;
  std::vector<std::vector<int64_t>> pages;
  while (true) {
    v1::GetHistoryResponse response;
    ASSERT_TRUE(HistoryPage(stub.get(), request, &response).ok());
    pages.push_back(Iterations(response));
    paged.insert(paged.end(), response.records().begin(), response.records().end());
    if (response.next_page_token().empty()) break;
    ASSERT_LT(pages.size(), 4u) << "more pages than records allow";
    request.set_page_token(response.next_page_token());
  }
  EXPECT_EQ(pages, (std::vector<std::vector<int64_t>>{Range(0, 10), Range(10, 20), Range(20, 25)}));
  ExpectHistoryEqualsTrace(paged, trace);
  // The default page holds the whole (small) history, without a token.
  {
    v1::GetHistoryRequest whole;
    whole.set_job_id(id);
    v1::GetHistoryResponse response;
    ASSERT_TRUE(HistoryPage(stub.get(), whole, &response).ok());
    EXPECT_EQ(Iterations(response), Range(0, 25));
    EXPECT_EQ(response.next_page_token(), "");
    for (size_t i = 0; i < paged.size(); ++i) {
      EXPECT_EQ(response.records(i).SerializeAsString(), paged[i].SerializeAsString()) << i;
    }
    // From an iteration on; past the end: an empty last page.
    whole.set_from_iteration(23);
    ASSERT_TRUE(HistoryPage(stub.get(), whole, &response).ok());
    EXPECT_EQ(Iterations(response), Range(23, 25));
    whole.set_from_iteration(25);
    ASSERT_TRUE(HistoryPage(stub.get(), whole, &response).ok());
    EXPECT_EQ(response.records_size(), 0);
    EXPECT_EQ(response.next_page_token(), "");
  }

  // A read mask: the fields asked for (and iteration), nothing else.
  {
    v1::GetHistoryRequest masked;
    masked.set_job_id(id);
    masked.mutable_read_mask()->add_paths("mean_return");
    masked.mutable_read_mask()->add_paths("test_return");
    v1::GetHistoryResponse response;
    ASSERT_TRUE(HistoryPage(stub.get(), masked, &response).ok());
    ASSERT_EQ(response.records_size(), 25);
    for (int i = 0; i < 25; ++i) {
      v1::IterationRecord expected;
      expected.set_iteration(i);
      expected.set_mean_return(paged[i].mean_return());
      if (paged[i].has_test_return()) expected.set_test_return(paged[i].test_return());
      EXPECT_EQ(response.records(i).SerializeAsString(), expected.SerializeAsString()) << i;
    }
    EXPECT_TRUE(response.records(0).has_test_return());
    EXPECT_FALSE(response.records(1).has_test_return());
  }
  CommandResult cli = RunCommand({BinDir() + "/rpgpe", "history", id, "--fields", "mean_return,eta",
                                  "--coordinator", cluster.address()});
  ASSERT_EQ(cli.exit_code, 0) << cli.err;
  const std::vector<nlohmann::json> lines = JsonLines(cli.out);
  ASSERT_EQ(lines.size(), 25u);
  for (int i = 0; i < 25; ++i) {
    EXPECT_EQ(lines[i].size(), 4u) << lines[i].dump();  // type, iteration and the two fields
    EXPECT_EQ(lines[i].at("type"), "iteration");
    EXPECT_EQ(lines[i].at("iteration").get<int64_t>(), i);
    EXPECT_EQ(lines[i].at("mean_return").get<double>(), paged[i].mean_return());
    EXPECT_EQ(lines[i].at("eta").get<std::vector<double>>(), Doubles(paged[i].eta()));
  }
  // The CLI streams every page of a paged history too.
  CommandResult all = RunCommand(
      {BinDir() + "/rpgpe", "history", id, "--output", "json", "--coordinator", cluster.address()});
  ASSERT_EQ(all.exit_code, 0) << all.err;
  EXPECT_EQ(JsonLines(all.out).size(), 25u);

  struct Bad {
    std::function<void(v1::GetHistoryRequest*)> set;
    std::string message_prefix;
  };
  const std::vector<Bad> bad = {
      {[](v1::GetHistoryRequest* r) { r->set_page_token("x"); }, "page_token: 'x' is not a token"},
      {[](v1::GetHistoryRequest* r) { r->set_page_token("-3"); }, "page_token: '-3'"},
      {[](v1::GetHistoryRequest* r) { r->set_page_token("99999999999999999999"); },
       "page_token: '99999999999999999999'"},
      {[](v1::GetHistoryRequest* r) { r->set_page_size(-1); }, "page_size: must be in [0, 10000]"},
      {[](v1::GetHistoryRequest* r) { r->set_page_size(10001); },
       "page_size: must be in [0, 10000] (0: the server default, 1000), got 10001"},
      {[](v1::GetHistoryRequest* r) { r->set_from_iteration(-1); },
       "from_iteration: must be >= 0, got -1"},
      {[](v1::GetHistoryRequest* r) { r->mutable_read_mask()->add_paths("eta.x"); },
       "read_mask: unknown IterationRecord field 'eta.x'; accepted: iteration, eta, tau, "
       "eta_next, tau_next, returns, total_steps, mean_return, lambda, baseline, v_hat, "
       "grad_j_norm, direction_norm, direction, test_return, seconds"},
  };
  for (const Bad& b : bad) {
    v1::GetHistoryRequest r;
    r.set_job_id(id);
    b.set(&r);
    v1::GetHistoryResponse response;
    grpc::Status s = HistoryPage(stub.get(), r, &response);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << b.message_prefix;
    EXPECT_EQ(s.error_message().rfind(b.message_prefix, 0), 0u) << s.error_message();
  }
  CommandResult bad_cli = RunCommand(
      {BinDir() + "/rpgpe", "history", id, "--fields", "nope", "--coordinator", cluster.address()});
  EXPECT_NE(bad_cli.exit_code, 0);
  EXPECT_THAT(bad_cli.err, HasSubstr("read_mask: unknown IterationRecord field 'nope'"));
}

// Records of a d = 16001 policy (identity features of mountain car's 2
// state dimensions, an MLP with 4000 hidden units: 2*4000 + 4000 + 4000 + 1;
// 6d doubles,
// about 768 KB a record) come at most 2 MiB a page, so every reply stays
// well under gRPC's default 4 MiB limit, and the pages make up the local
// trace.
TEST(PagedHistory, LargeRecordsArePagedByBytes) {
  const std::string dir = MakeTempDir("rpgpe-bigpages");
  const std::vector<std::string> flags = {"--env",           "mountain-car",
                                          "--policy",        "mlp",
                                          "--hidden",        "4000",
                                          "--features",      "identity",
                                          "--samples",       "2",
                                          "--horizon",       "5",
                                          "--iterations",    "7",
                                          "--seed",          "3",
                                          "--method",        "pgpe",
                                          "--test-episodes", "1"};
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  ASSERT_EQ(trace.size(), 7u);
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(2);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  EXPECT_EQ(job.spec().record_vectors(), "all");  // d = 16001 <= 16384

  v1::GetHistoryRequest request;
  request.set_job_id(id);
  std::vector<v1::IterationRecord> paged;
  int page_count = 0;
  while (true) {
    v1::GetHistoryResponse response;
    ASSERT_TRUE(HistoryPage(stub.get(), request, &response).ok());
    ++page_count;
    EXPECT_LE(response.ByteSizeLong(), (size_t{2} << 20) + 64) << "page " << page_count;
    EXPECT_GE(response.records_size(), 1);
    for (const v1::IterationRecord& r : response.records()) {
      EXPECT_EQ(r.eta_size(), 16001);
      EXPECT_EQ(r.direction_size(), 2 * 16001);
    }
    paged.insert(paged.end(), response.records().begin(), response.records().end());
    if (response.next_page_token().empty()) break;
    ASSERT_LT(page_count, 8);
    request.set_page_token(response.next_page_token());
  }
  // 768 KB records: two fit in 2 MiB, three do not.
  EXPECT_EQ(page_count, 4);
  ExpectHistoryEqualsTrace(paged, trace);

  // Records over the 2 MiB page budget (d = 4 * 11000 + 1 = 44001: 2.1 MB,
  // recorded explicitly, since auto is none above 16384) come one a page.
  const std::string big = Submit(cluster.address(), {"--env",
                                                     "mountain-car",
                                                     "--policy",
                                                     "mlp",
                                                     "--hidden",
                                                     "11000",
                                                     "--features",
                                                     "identity",
                                                     "--samples",
                                                     "2",
                                                     "--horizon",
                                                     "3",
                                                     "--iterations",
                                                     "3",
                                                     "--method",
                                                     "pgpe",
                                                     "--test-episodes",
                                                     "1",
                                                     "--record-vectors",
                                                     "all"});
  ASSERT_FALSE(big.empty());
  ASSERT_EQ(WaitForState(stub.get(), big, IsFinal, 120000).state(), v1::JOB_STATE_SUCCEEDED);
  v1::GetHistoryRequest big_request;
  big_request.set_job_id(big);
  std::vector<std::vector<int64_t>> pages;
  while (true) {
    v1::GetHistoryResponse response;
    ASSERT_TRUE(HistoryPage(stub.get(), big_request, &response).ok());
    pages.push_back(Iterations(response));
    ASSERT_EQ(response.records_size(), 1);
    EXPECT_EQ(response.records(0).eta_size(), 44001);
    EXPECT_GT(response.ByteSizeLong(), size_t{2} << 20);
    if (response.next_page_token().empty()) break;
    ASSERT_LT(pages.size(), 4u);
    big_request.set_page_token(response.next_page_token());
  }
  EXPECT_EQ(pages, (std::vector<std::vector<int64_t>>{{0}, {1}, {2}}));
}

// A record larger than the coordinator's max message size (here 1 MiB:
// d = 4 * 7500 + 1 = 30001, 1.44 MB of vectors per record, recorded
// explicitly) cannot be
// sent: RESOURCE_EXHAUSTED naming read_mask; the scalars still can.
TEST(PagedHistory, ARecordOverTheMessageLimitNamesTheReadMask) {
  const std::string dir = MakeTempDir("rpgpe-hugerecord");
  Cluster cluster(dir, {"--max-message-mb", "1"});
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  const std::string id = Submit(cluster.address(), {"--env",
                                                    "mountain-car",
                                                    "--policy",
                                                    "mlp",
                                                    "--hidden",
                                                    "7500",
                                                    "--features",
                                                    "identity",
                                                    "--samples",
                                                    "2",
                                                    "--horizon",
                                                    "3",
                                                    "--iterations",
                                                    "2",
                                                    "--method",
                                                    "pgpe",
                                                    "--test-episodes",
                                                    "1",
                                                    "--record-vectors",
                                                    "all"});
  ASSERT_FALSE(id.empty());
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  EXPECT_EQ(job.spec().record_vectors(), "all");

  v1::GetHistoryRequest request;
  request.set_job_id(id);
  v1::GetHistoryResponse response;
  grpc::Status s = HistoryPage(stub.get(), request, &response);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << s.error_message();
  EXPECT_THAT(s.error_message(), HasSubstr("iteration 0"));
  EXPECT_THAT(s.error_message(), HasSubstr("read_mask"));
  request.mutable_read_mask()->add_paths("mean_return");
  request.mutable_read_mask()->add_paths("returns");
  ASSERT_TRUE(HistoryPage(stub.get(), request, &response).ok());
  EXPECT_EQ(Iterations(response), Range(0, 2));
  EXPECT_EQ(response.records(1).returns_size(), 2);
  EXPECT_EQ(response.records(1).eta_size(), 0);
}

}  // namespace
}  // namespace rpgpe
