// End-to-end tests of `rpgpe delete`, `rpgpe resume` and `rpgpe fork`, and of
// job ids across coordinators: the real rpgpe-coordinator, rpgpe-worker and
// rpgpe binaries on loopback with ephemeral ports.
//
// The properties: a cancelled job that is resumed ends with the history of
// an uninterrupted `rpgpe local` run, bit for bit; a fork of a P-iteration
// job for N more iterations holds, bit for bit, iterations [P, P + N) of
// the local run of P + N iterations; a deleted job is NOT_FOUND and nothing
// else changes; two coordinators with their own stores hand out different
// ids; `rpgpe watch` rides out a graceful (SIGTERM) coordinator restart as it
// does a crash, showing every iteration once; a watcher that is behind gets
// many records per event (max_records_per_event), each once and in order.
#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <algorithm>
#include <chrono>
#include <nlohmann/json.hpp>
#include <regex>
#include <string>
#include <vector>

#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/history.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::ChildProcess;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::Connect;
using ::rpgpe::testing::ExpectHistoryEqualsTrace;
using ::rpgpe::testing::History;
using ::rpgpe::testing::IsFinal;
using ::rpgpe::testing::LocalTrace;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::MountainCarFlags;
using ::rpgpe::testing::ReadFile;
using ::rpgpe::testing::Submit;
using ::rpgpe::testing::WaitForState;
using ::testing::HasSubstr;

// The ids a store hands out: "j-" + five of [0-9a-z] without i, l, o, u +
// "-" + the job's number.
const std::regex kIdPattern("j-[0-9a-hjkmnp-tv-z]{5}-[1-9][0-9]*");

TEST(Resume, ACancelledJobResumedEndsAsTheUninterruptedLocalRun) {
  const std::string dir = MakeTempDir("rpgpe-resume");
  const std::vector<std::string> flags = MountainCarFlags(150, 4);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  ASSERT_EQ(trace.size(), 150u);
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  EXPECT_TRUE(std::regex_match(id, kIdPattern)) << id;
  const v1::Job mid = WaitForState(
      stub.get(), id, [](const v1::Job& j) { return j.iteration() >= 3 || IsFinal(j); }, 60000);
  ASSERT_FALSE(IsFinal(mid)) << "the job finished before it could be stopped";
  // Without a worker the job makes no progress: it waits, unfinished, and
  // the cancel below stops it at a well-defined iteration.
  cluster.KillWorker(0, SIGKILL);
  const v1::Job waiting = WaitForState(
      stub.get(), id,
      [](const v1::Job& j) { return j.state() == v1::JOB_STATE_WAITING_FOR_WORKERS || IsFinal(j); },
      60000);
  ASSERT_EQ(waiting.state(), v1::JOB_STATE_WAITING_FOR_WORKERS);

  // Neither delete nor resume an unfinished job.
  CommandResult del = cluster.Cli({"delete", id});
  EXPECT_EQ(del.exit_code, 1) << del.out << del.err;
  EXPECT_THAT(del.err, HasSubstr("FAILED_PRECONDITION"));
  EXPECT_THAT(del.err, HasSubstr("cancel it first"));
  CommandResult early = cluster.Cli({"resume", id});
  EXPECT_EQ(early.exit_code, 1) << early.out << early.err;
  EXPECT_THAT(early.err, HasSubstr("only cancelled jobs can be resumed"));

  CommandResult cancel = cluster.Cli({"cancel", id});
  ASSERT_EQ(cancel.exit_code, 0) << cancel.err;
  const v1::Job cancelled = WaitForState(stub.get(), id, IsFinal, 10000);
  ASSERT_EQ(cancelled.state(), v1::JOB_STATE_CANCELLED);
  ASSERT_LT(cancelled.iteration(), 150);
  // What the cancel committed is the uninterrupted run's beginning.
  {
    std::vector<nlohmann::json> head(trace.begin(), trace.begin() + cancelled.iteration());
    ExpectHistoryEqualsTrace(History(stub.get(), id), head);
  }

  // Resumed (with two workers now): it continues to the end.
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  CommandResult resume = cluster.Cli({"resume", id, "--output", "json"});
  ASSERT_EQ(resume.exit_code, 0) << resume.err;
  const nlohmann::json resumed = nlohmann::json::parse(resume.out);
  EXPECT_EQ(resumed.at("id").get<std::string>(), id);
  EXPECT_NE(resumed.value("state", std::string()), "JOB_STATE_CANCELLED");
  CommandResult watch = cluster.Cli({"watch", id});
  EXPECT_EQ(watch.exit_code, 0) << watch.out << watch.err;
  const v1::Job done = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);

  // A succeeded job is not resumed again; an unknown one is NOT_FOUND.
  CommandResult again = cluster.Cli({"resume", id});
  EXPECT_EQ(again.exit_code, 1);
  EXPECT_THAT(again.err, HasSubstr("FAILED_PRECONDITION"));
  CommandResult unknown = cluster.Cli({"resume", "j-zzzzz-99"});
  EXPECT_EQ(unknown.exit_code, 1);
  EXPECT_THAT(unknown.err, HasSubstr("NOT_FOUND"));
}

TEST(Fork, AForkIsTheLastIterationsOfTheLongerLocalRunAndDeleteLeavesIt) {
  const std::string dir = MakeTempDir("rpgpe-fork");
  // The parent runs 20 iterations; its fork 15 more: together the local run
  // of 35 iterations.
  const std::vector<nlohmann::json> trace = LocalTrace(MountainCarFlags(35, 3), dir, "ref");
  ASSERT_EQ(trace.size(), 35u);
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  auto stub = Connect(cluster.address());
  const std::string parent = Submit(cluster.address(), MountainCarFlags(20, 3));
  ASSERT_FALSE(parent.empty());
  ASSERT_EQ(WaitForState(stub.get(), parent, IsFinal, 120000).state(), v1::JOB_STATE_SUCCEEDED);

  CommandResult bad = cluster.Cli({"fork", parent, "--iterations", "0"});
  EXPECT_EQ(bad.exit_code, 2) << bad.err;  // the CLI's range check
  CommandResult unknown = cluster.Cli({"fork", "j-zzzzz-99", "--iterations", "3"});
  EXPECT_EQ(unknown.exit_code, 1);
  EXPECT_THAT(unknown.err, HasSubstr("NOT_FOUND"));

  CommandResult fork = cluster.Cli({"fork", parent, "--iterations", "15", "--name", "more"});
  ASSERT_EQ(fork.exit_code, 0) << fork.err;
  std::string fork_id = fork.out;
  while (!fork_id.empty() && fork_id.back() == '\n') fork_id.pop_back();
  EXPECT_TRUE(std::regex_match(fork_id, kIdPattern)) << fork_id;
  EXPECT_NE(fork_id, parent);
  const v1::Job done = WaitForState(stub.get(), fork_id, IsFinal, 120000);
  ASSERT_EQ(done.state(), v1::JOB_STATE_SUCCEEDED) << done.error();
  EXPECT_EQ(done.forked_from(), parent);
  EXPECT_EQ(done.first_iteration(), 20);
  EXPECT_EQ(done.spec().iterations(), 35);
  EXPECT_EQ(done.spec().name(), "more");
  ExpectHistoryEqualsTrace(History(stub.get(), fork_id),
                           std::vector<nlohmann::json>(trace.begin() + 20, trace.end()));
  CommandResult status = cluster.Cli({"status", fork_id});
  ASSERT_EQ(status.exit_code, 0) << status.err;
  EXPECT_THAT(status.out, HasSubstr("forked from " + parent + " at iteration 20"));
  EXPECT_THAT(status.out, HasSubstr("iteration 35/35"));

  // Deleting the parent: it is gone, the fork stays whole.
  CommandResult del = cluster.Cli({"delete", parent, "--output", "json"});
  ASSERT_EQ(del.exit_code, 0) << del.err;
  EXPECT_EQ(nlohmann::json::parse(del.out), (nlohmann::json{{"id", parent}, {"deleted", true}}));
  CommandResult gone = cluster.Cli({"status", parent});
  EXPECT_EQ(gone.exit_code, 1);
  EXPECT_THAT(gone.err, HasSubstr("NOT_FOUND"));
  CommandResult twice = cluster.Cli({"delete", parent});
  EXPECT_EQ(twice.exit_code, 1);
  EXPECT_THAT(twice.err, HasSubstr("NOT_FOUND"));
  CommandResult history = cluster.Cli({"history", parent});
  EXPECT_EQ(history.exit_code, 1);
  ExpectHistoryEqualsTrace(History(stub.get(), fork_id),
                           std::vector<nlohmann::json>(trace.begin() + 20, trace.end()));
  CommandResult list = cluster.Cli({"list"});
  ASSERT_EQ(list.exit_code, 0) << list.err;
  EXPECT_THAT(list.out, HasSubstr(fork_id));
  EXPECT_THAT(list.out, ::testing::Not(HasSubstr(parent + " ")));
}

TEST(Watch, RidesOutAGracefulCoordinatorRestartShowingEveryIterationOnce) {
  // Issue 28: a SIGTERM restart ended the watch with "CANCELLED" (gRPC
  // cancels calls arriving while a server shuts down); a SIGKILL restart did not.
  const std::string dir = MakeTempDir("rpgpe-watch-term");
  // Long enough to be running through both restarts (in a sanitized build too).
  const int iterations = 3000 / testing::kBuildSlowdown;
  const std::vector<std::string> flags = MountainCarFlags(iterations, 31);
  const std::vector<nlohmann::json> trace = LocalTrace(flags, dir, "ref");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  const std::string id = Submit(cluster.address(), flags);
  ASSERT_FALSE(id.empty());
  std::unique_ptr<ChildProcess> watch =
      ChildProcess::Start({BinDir() + "/rpgpe", "watch", id, "--from", "0", "--output", "json",
                           "--coordinator", cluster.address(), "--reconnect-seconds", "60"},
                          dir + "/watch.out");
  ASSERT_NE(watch, nullptr);
  auto stub = Connect(cluster.address());
  for (int restart = 0; restart < 2; ++restart) {
    // Some iterations in, then a graceful restart on the same port and store.
    const v1::Job running = WaitForState(
        stub.get(), id,
        [&](const v1::Job& j) { return IsFinal(j) || j.iteration() >= 100 * (restart + 1); },
        60000);
    ASSERT_FALSE(IsFinal(running)) << "the job ended before restart " << restart;
    cluster.KillCoordinator(SIGTERM);
    ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
    stub = Connect(cluster.address());
  }
  EXPECT_EQ(watch->Wait(), 0) << ReadFile(dir + "/watch.out");
  std::vector<int64_t> shown;
  for (const nlohmann::json& line : testing::JsonLines(ReadFile(dir + "/watch.out"))) {
    if (line.value("type", "") == "iteration") shown.push_back(line.at("iteration").get<int64_t>());
  }
  ASSERT_EQ(shown.size(), static_cast<size_t>(iterations)) << "every iteration once";
  for (size_t k = 0; k < shown.size(); ++k) ASSERT_EQ(shown[k], static_cast<int64_t>(k));
  EXPECT_THAT(ReadFile(dir + "/watch.out"), HasSubstr("reconnecting"));
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  ExpectHistoryEqualsTrace(History(stub.get(), id), trace);
}

// The records a WatchJob stream carried, in order (record, then
// more_records, of each record event), and its events.
struct WatchedStream {
  std::vector<int64_t> iterations;
  std::vector<v1::WatchJobEvent> events;
  grpc::Status status;
};
// Reads the whole stream, or stops (cancels) once `stop_after` records came.
WatchedStream WatchAll(v1::Coordinator::Stub* stub, const std::string& id, int max_records,
                       size_t stop_after = 0) {
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(120));
  v1::WatchJobRequest request;
  request.set_job_id(id);
  request.set_max_records_per_event(max_records);
  WatchedStream out;
  std::unique_ptr<grpc::ClientReader<v1::WatchJobEvent>> reader = stub->WatchJob(&context, request);
  v1::WatchJobEvent event;
  while (reader->Read(&event)) {
    if (event.has_record()) out.iterations.push_back(event.record().iteration());
    for (const v1::IterationRecord& r : event.more_records())
      out.iterations.push_back(r.iteration());
    out.events.push_back(event);
    if (stop_after > 0 && out.iterations.size() >= stop_after) {
      context.TryCancel();
      break;
    }
  }
  out.status = reader->Finish();
  return out;
}

// Issue 33: a watcher that is behind gets its records in events of up to
// max_records_per_event, each record once and in order, the first event and
// the state events as before; without the field, one record per event.
TEST(Watch, ABehindWatcherGetsManyRecordsPerEventEachOnceInOrder) {
  const std::string dir = MakeTempDir("rpgpe-watch-batch");
  const int iterations = 300;
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());

  // A running job watched from its start once it is some iterations in:
  // the ring's and the store's records are ready at once, so the stream
  // catches up in batches. The job is long enough to be running still when
  // the watch stops (the live path, not the stored one), then cancelled.
  const std::string running_id =
      Submit(cluster.address(), MountainCarFlags(200000 / testing::kBuildSlowdown, 5));
  ASSERT_FALSE(running_id.empty());
  const v1::Job some_in = WaitForState(
      stub.get(), running_id, [](const v1::Job& j) { return IsFinal(j) || j.iteration() >= 300; },
      60000);
  ASSERT_FALSE(IsFinal(some_in)) << some_in.error();
  ASSERT_GE(some_in.iteration(), 300);
  const WatchedStream live = WatchAll(stub.get(), running_id, 64, /*stop_after=*/400);
  ASSERT_GE(live.iterations.size(), 400u);
  for (size_t k = 0; k < live.iterations.size(); ++k) {
    ASSERT_EQ(live.iterations[k], static_cast<int64_t>(k)) << "each record once, in order";
  }
  // The first event alone (it carries the whole job), then records 1-256,
  // all published before the watch opened, in four full batches.
  ASSERT_GE(live.events.size(), 5u);
  EXPECT_EQ(live.events[0].more_records_size(), 0);
  EXPECT_TRUE(live.events[0].job().has_spec());
  for (size_t e = 1; e <= 4; ++e) {
    EXPECT_EQ(1 + live.events[e].more_records_size(), 64) << e;
    EXPECT_FALSE(live.events[e].job().has_spec()) << "a summary";
  }
  for (const v1::WatchJobEvent& e : live.events) {
    EXPECT_LE(1 + e.more_records_size(), 64);
    if (!e.has_record()) {
      EXPECT_EQ(e.more_records_size(), 0) << "never with a state";
    }
  }
  ASSERT_EQ(cluster.Cli({"cancel", running_id}).exit_code, 0);
  const v1::Job cancelled = WaitForState(stub.get(), running_id, IsFinal, 60000);
  EXPECT_EQ(cancelled.state(), v1::JOB_STATE_CANCELLED) << "it was running through the watch";

  // A finished job: everything is ready, so every batch is full.
  const std::string id = Submit(cluster.address(), MountainCarFlags(iterations, 6));
  ASSERT_FALSE(id.empty());
  ASSERT_EQ(WaitForState(stub.get(), id, IsFinal, 120000).state(), v1::JOB_STATE_SUCCEEDED);
  const WatchedStream batched = WatchAll(stub.get(), id, 50);
  ASSERT_TRUE(batched.status.ok()) << batched.status.error_message();
  ASSERT_EQ(batched.iterations.size(), static_cast<size_t>(iterations));
  for (int k = 0; k < iterations; ++k) ASSERT_EQ(batched.iterations[k], k);
  // The first event alone with the whole job, then 299 records in batches
  // of 50 (the last 49), then the final state with the whole job.
  ASSERT_EQ(batched.events.size(), 1u + 6u + 1u);
  EXPECT_EQ(batched.events[0].more_records_size(), 0);
  EXPECT_TRUE(batched.events[0].job().has_spec());
  for (size_t e = 1; e <= 6; ++e) {
    EXPECT_EQ(1 + batched.events[e].more_records_size(), e < 6 ? 50 : 49) << e;
    EXPECT_FALSE(batched.events[e].job().has_spec()) << "a summary";
    EXPECT_EQ(batched.events[e].job().iteration(), iterations);
  }
  EXPECT_EQ(batched.events[7].state(), v1::JOB_STATE_SUCCEEDED);
  EXPECT_EQ(batched.events[7].more_records_size(), 0);
  EXPECT_TRUE(batched.events[7].job().has_spec());

  // Without the field (and with 1): one record per event, as before.
  for (int max_records : {0, 1}) {
    const WatchedStream single = WatchAll(stub.get(), id, max_records);
    ASSERT_TRUE(single.status.ok());
    EXPECT_EQ(single.events.size(), static_cast<size_t>(iterations) + 1) << max_records;
    EXPECT_EQ(single.iterations.size(), static_cast<size_t>(iterations));
  }
  // Out of range: INVALID_ARGUMENT naming the field and its range.
  for (int max_records : {-1, 1001}) {
    const WatchedStream bad = WatchAll(stub.get(), id, max_records);
    EXPECT_EQ(bad.status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_THAT(bad.status.error_message(),
                HasSubstr("max_records_per_event: records one watch event may carry, in [0, "
                          "1000], got " +
                          std::to_string(max_records)));
    EXPECT_TRUE(bad.events.empty());
  }
  // The CLI (through the client's batches) shows every iteration once.
  CommandResult shown = cluster.Cli({"watch", id, "--from", "0", "--output", "json"});
  ASSERT_EQ(shown.exit_code, 0) << shown.err;
  std::vector<int64_t> cli_iterations;
  for (const nlohmann::json& line : testing::JsonLines(shown.out)) {
    if (line.value("type", "") == "iteration") {
      cli_iterations.push_back(line.at("iteration").get<int64_t>());
    }
  }
  ASSERT_EQ(cli_iterations.size(), static_cast<size_t>(iterations));
  for (int k = 0; k < iterations; ++k) ASSERT_EQ(cli_iterations[k], k);
}

// Two coordinators, each with its own store, never hand out the same id;
// a restarted coordinator keeps its store's prefix.
TEST(JobIds, TwoCoordinatorsWithTheirOwnStoresGiveDifferentIds) {
  std::vector<std::string> ids;
  std::vector<std::unique_ptr<Cluster>> clusters;
  for (int k = 0; k < 2; ++k) {
    clusters.push_back(std::make_unique<Cluster>(MakeTempDir("rpgpe-ids")));
    ASSERT_FALSE(clusters.back()->StartCoordinator().empty());
    // No worker: the job waits for its environment, which is enough for an id.
    std::vector<std::string> flags = MountainCarFlags(5, 1);
    flags.push_back("--wait-for-env");
    ids.push_back(Submit(clusters.back()->address(), flags));
    ASSERT_TRUE(std::regex_match(ids.back(), kIdPattern)) << ids.back();
  }
  // Both are their store's first job, with different prefixes.
  EXPECT_EQ(ids[0].substr(8), "1");
  EXPECT_EQ(ids[1].substr(8), "1");
  EXPECT_NE(ids[0], ids[1]);
  // Each id is known to its own coordinator only.
  EXPECT_EQ(clusters[0]->Cli({"status", ids[1]}).exit_code, 1);
  EXPECT_EQ(clusters[1]->Cli({"status", ids[0]}).exit_code, 1);
  EXPECT_EQ(clusters[0]->Cli({"status", ids[0]}).exit_code, 0);
  // A restart on the same store: same prefix, the next number.
  clusters[0]->KillCoordinator(SIGTERM);
  ASSERT_FALSE(clusters[0]->StartCoordinator().empty()) << clusters[0]->coordinator_log();
  std::vector<std::string> flags = MountainCarFlags(5, 1);
  flags.push_back("--wait-for-env");
  const std::string next = Submit(clusters[0]->address(), flags);
  EXPECT_EQ(next, ids[0].substr(0, 8) + "2");
}

}  // namespace
}  // namespace rpgpe
