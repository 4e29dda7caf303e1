// End-to-end test over a real (virtual) network: the coordinator and three
// workers each run in a network namespace of their own, joined by veth pairs
// to a bridge in the coordinator's namespace. Mid-job one worker's link is cut
// and later another worker is SIGKILLed; the coordinator must notice both
// within its heartbeat timeout and the job must still finish with a history
// identical, bit for bit, to the fault-free `rpgpe local --trace`.
//
// Needs root and `ip netns` (skipped otherwise). Every address lives inside
// namespaces this test creates and deletes; the host's interfaces and routes
// are never touched: the test process stays in the host namespace and reaches
// the coordinator only through `ip netns exec <coordinator-ns> rpgpe ...` (and
// one forked child that joins the coordinator's namespace to read the full
// iteration records over gRPC).
//
//   rpgpe-<pid>-c   br0 10.231.S.1/24, coordinator on 10.231.S.1:50051
//     |- w1 (veth) --- eth0 10.231.S.11/24 in rpgpe-<pid>-w1, worker netns-w1
//     |- w2 (veth) --- eth0 10.231.S.12/24 in rpgpe-<pid>-w2, worker netns-w2
//     `- w3 (veth) --- eth0 10.231.S.13/24 in rpgpe-<pid>-w3, worker netns-w3
// Workers dial the coordinator (their sessions come from 10.231.S.1K:ephemeral)
// and are told apart by name.
#include <fcntl.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <sched.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <fstream>
#include <functional>
#include <iostream>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/history.h"
#include "tests/support/process.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::ChildProcess;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::Doubles;
using ::rpgpe::testing::ExpectHistoryEqualsTrace;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::MillisecondsSince;
using ::rpgpe::testing::MountainCarFlags;
using ::rpgpe::testing::RunCommand;
using ::rpgpe::testing::WaitForPortFile;
using Clock = std::chrono::steady_clock;

constexpr int kWorkers = 3;
constexpr int kCoordinatorPort = 50051;  // namespaces do not share ports
constexpr int kHeartbeatIntervalMs = 200;
constexpr int kHeartbeatTimeoutMs = 1500;
// An attempt's deadline: this slack plus the jobs' rollout budget (500 ms,
// PacedFlags) per round of rollouts: about 3 s, as the coordinator's
// --batch-timeout-ms 3000 was before deadlines derived from the budget.
constexpr int kDeadlineSlackMs = 1000;
// How long a fault may take to show in `rpgpe workers` before the test calls
// it undetected. This is a liveness bound, not a latency claim: detection
// itself takes about the heartbeat timeout plus the expiry sweep (every
// timeout / 5), and this test's polling (an `ip netns exec rpgpe workers` per
// probe) adds seconds under a sanitizer on a loaded machine. The measured
// figure is printed; what is asserted is the cause (the coordinator's "left"
// line) and, for the cut link, that it was not dropped before the timeout.
constexpr int kDetectionDeadlineMs = kHeartbeatTimeoutMs + 10000;
// The fault test's job is paced by wall time, not by how fast the coordinator
// is: "synthetic" busy-waits step_us per step, so an iteration (10 samples x
// T = 10 steps x 300 us = 30 ms of rollouts) cannot take less than 10 ms on
// three workers, 15 ms on two, 30 ms on one. Both faults (each seen in
// 1.7-3.7 s so far, regular and ASan builds) then happen with hundreds of
// iterations to spare, however fast the build.
constexpr int kIterations = 400;
std::vector<std::string> PacedFlags(int iterations, int seed) {
  return {
      "--env",     "synthetic",           "--env-param", "step_us=300",  "--method",
      "r-pgpe-ob", "--samples",           "10",          "--iterations", std::to_string(iterations),
      "--seed",    std::to_string(seed),  "--lambda0",   "1e-6",         "--test-episodes",
      "1",         "--rollout-budget-ms", "500"};
}

std::string FindIp() {
  for (const char* path : {"/usr/sbin/ip", "/sbin/ip", "/usr/bin/ip", "/bin/ip"}) {
    if (access(path, X_OK) == 0) return path;
  }
  return "";
}

std::string Join(const std::vector<std::string>& argv) {
  std::string out;
  for (const std::string& a : argv) out += (out.empty() ? "" : " ") + a;
  return out;
}

using ::rpgpe::testing::JsonLines;

using ::rpgpe::testing::ReadFile;

// The CLI's JSON (docs/cli-output.md): every key present, integers as
// numbers, states lower-case.
int64_t JsonInt64(const nlohmann::json& j, const std::string& key) {
  return j.at(key).get<int64_t>();
}

std::string JsonState(const nlohmann::json& job) { return job.at("state").get<std::string>(); }

bool IsFinalState(const std::string& state) {
  return state == "succeeded" || state == "failed" || state == "cancelled";
}

class NetnsTest : public ::testing::Test {
 protected:
  // One namespace (and veth pair) per worker.
  virtual int WorkerNamespaces() const { return kWorkers; }

  void SetUp() override {
    if (geteuid() != 0) {
      GTEST_SKIP() << "needs root and ip netns: running as uid " << geteuid();
    }
    ip_ = FindIp();
    if (ip_.empty()) GTEST_SKIP() << "needs root and ip netns: no `ip` binary (iproute2) found";
    const std::string prefix = "rpgpe-" + std::to_string(getpid());
    coordinator_ns_ = prefix + "-c";
    for (int k = 1; k <= WorkerNamespaces(); ++k) {
      worker_ns_.push_back(prefix + "-w" + std::to_string(k));
    }
    // Leftovers of an earlier run that had our pid and died before its TearDown.
    RunCommand({ip_, "netns", "del", coordinator_ns_});
    for (const std::string& ns : worker_ns_) RunCommand({ip_, "netns", "del", ns});

    // 10.231.S.0/24 with S from the pid; every address stays inside our namespaces.
    subnet_ = "10.231." + std::to_string(1 + getpid() % 254) + ".";
    coordinator_address_ = subnet_ + "1:" + std::to_string(kCoordinatorPort);
    for (int k = 1; k <= WorkerNamespaces(); ++k) {
      worker_name_.push_back("netns-w" + std::to_string(k));
    }

    const CommandResult add = RunCommand({ip_, "netns", "add", coordinator_ns_});
    if (add.exit_code != 0) {
      GTEST_SKIP() << "needs root and ip netns: `ip netns add " << coordinator_ns_
                   << "` failed: " << add.err;
    }
    namespaces_.push_back(coordinator_ns_);
    const CommandResult exec = RunCommand({ip_, "netns", "exec", coordinator_ns_, "true"});
    if (exec.exit_code != 0) {
      GTEST_SKIP() << "needs root and ip netns: `ip netns exec " << coordinator_ns_
                   << " true` failed: " << exec.err;
    }
    const std::string& c = coordinator_ns_;
    ASSERT_TRUE(Ip({"-n", c, "link", "set", "lo", "up"}));
    ASSERT_TRUE(Ip({"-n", c, "link", "add", "br0", "type", "bridge"}));
    ASSERT_TRUE(Ip({"-n", c, "addr", "add", subnet_ + "1/24", "dev", "br0"}));
    ASSERT_TRUE(Ip({"-n", c, "link", "set", "br0", "up"}));
    for (int k = 1; k <= WorkerNamespaces(); ++k) {
      const std::string& w = worker_ns_[k - 1];
      const std::string port = "w" + std::to_string(k);  // the veth end on the bridge
      ASSERT_TRUE(Ip({"netns", "add", w}));
      namespaces_.push_back(w);
      ASSERT_TRUE(Ip({"-n", w, "link", "set", "lo", "up"}));
      // Created inside the coordinator's namespace, peer moved straight into
      // the worker's: neither end ever exists in the host namespace.
      ASSERT_TRUE(
          Ip({"-n", c, "link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", w}));
      ASSERT_TRUE(Ip({"-n", c, "link", "set", port, "master", "br0"}));
      ASSERT_TRUE(Ip({"-n", c, "link", "set", port, "up"}));
      ASSERT_TRUE(
          Ip({"-n", w, "addr", "add", subnet_ + std::to_string(10 + k) + "/24", "dev", "eth0"}));
      ASSERT_TRUE(Ip({"-n", w, "link", "set", "eth0", "up"}));
    }
    dir_ = MakeTempDir("rpgpe-netns");
    ASSERT_FALSE(dir_.empty());
  }

  void TearDown() override {
    for (auto& w : workers_) w.reset();  // SIGKILL and reap
    coordinator_.reset();
    for (const std::string& ns : namespaces_) {
      const CommandResult del = RunCommand({ip_, "netns", "del", ns});
      EXPECT_EQ(del.exit_code, 0) << "ip netns del " << ns << ": " << del.err;
    }
    namespaces_.clear();
  }

  // Runs `ip ARGS...`; a failure is reported with the command and its stderr.
  bool Ip(const std::vector<std::string>& args) {
    std::vector<std::string> argv = {ip_};
    argv.insert(argv.end(), args.begin(), args.end());
    const CommandResult r = RunCommand(argv);
    if (r.exit_code != 0) ADD_FAILURE() << Join(argv) << " exited " << r.exit_code << ": " << r.err;
    return r.exit_code == 0;
  }

  std::vector<std::string> InNamespace(const std::string& ns, const std::string& binary) const {
    return {ip_, "netns", "exec", ns, BinDir() + "/" + binary};
  }

  // `rpgpe ARGS... --coordinator ADDRESS`, run inside the coordinator's namespace.
  CommandResult Cli(const std::vector<std::string>& args) const {
    std::vector<std::string> argv = InNamespace(coordinator_ns_, "rpgpe");
    argv.insert(argv.end(), args.begin(), args.end());
    argv.insert(argv.end(), {"--coordinator", coordinator_address_, "--timeout", "5"});
    return RunCommand(argv);
  }

  // The names of the workers `rpgpe workers` lists; nullopt when the call failed.
  std::optional<std::set<std::string>> WorkerNames() const {
    const CommandResult r = Cli({"workers", "--output", "json"});
    if (r.exit_code != 0) return std::nullopt;
    std::set<std::string> names;
    const nlohmann::json workers = nlohmann::json::parse(r.out);
    for (const nlohmann::json& w : workers.at("items")) {
      names.insert(w.at("name").get<std::string>());
    }
    return names;
  }

  // Polls `rpgpe workers` until `done` holds; returns the milliseconds that
  // took, or -1 after timeout_ms.
  int64_t WaitForWorkers(const std::function<bool(const std::set<std::string>&)>& done,
                         int timeout_ms, std::set<std::string>* last = nullptr) const {
    const Clock::time_point start = Clock::now();
    while (MillisecondsSince(start) < timeout_ms) {
      if (std::optional<std::set<std::string>> names = WorkerNames()) {
        if (last != nullptr) *last = *names;
        if (done(*names)) return MillisecondsSince(start);
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return -1;
  }

  // `rpgpe status ID --output json`, polled until `done` holds.
  nlohmann::json WaitForJob(const std::string& id,
                            const std::function<bool(const nlohmann::json&)>& done,
                            int timeout_ms) const {
    const Clock::time_point start = Clock::now();
    nlohmann::json job;
    while (MillisecondsSince(start) < timeout_ms) {
      const CommandResult r = Cli({"status", id, "--output", "json"});
      if (r.exit_code == 0) {
        job = nlohmann::json::parse(r.out);
        if (done(job)) return job;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    ADD_FAILURE() << "timed out waiting for job " << id << "; last status " << job.dump();
    return job;
  }

  // GetHistory over gRPC from a forked child that joins the coordinator's
  // network namespace (the CLI's `history` leaves out returns and direction).
  // This process never starts gRPC itself, so the fork is safe.
  std::vector<v1::IterationRecord> History(const std::string& id) const {
    const std::string out = dir_ + "/history.pb";
    const std::string netns_path = "/var/run/netns/" + coordinator_ns_;
    std::cout.flush();
    const pid_t pid = fork();
    if (pid == 0) {
      const int fd = open(netns_path.c_str(), O_RDONLY | O_CLOEXEC);
      if (fd < 0 || setns(fd, CLONE_NEWNET) != 0) _exit(3);
      close(fd);
      auto stub = v1::Coordinator::NewStub(
          grpc::CreateChannel(coordinator_address_, grpc::InsecureChannelCredentials()));
      // Page by page, into one response.
      v1::GetHistoryRequest request;
      request.set_job_id(id);
      v1::GetHistoryResponse all;
      while (true) {
        grpc::ClientContext context;
        context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
        context.set_wait_for_ready(true);
        v1::GetHistoryResponse response;
        if (!stub->GetHistory(&context, request, &response).ok()) _exit(4);
        for (const v1::IterationRecord& r : response.records()) *all.add_records() = r;
        if (response.next_page_token().empty()) break;
        request.set_page_token(response.next_page_token());
      }
      std::ofstream file(out, std::ios::binary | std::ios::trunc);
      file << all.SerializeAsString();
      file.close();
      _exit(file ? 0 : 5);
    }
    int status = 0;
    while (pid > 0 && waitpid(pid, &status, 0) < 0 && errno == EINTR) {
    }
    EXPECT_TRUE(pid > 0 && WIFEXITED(status) && WEXITSTATUS(status) == 0)
        << "GetHistory from inside " << coordinator_ns_ << " failed (child status " << status
        << ")";
    v1::GetHistoryResponse response;
    EXPECT_TRUE(response.ParseFromString(ReadFile(out)));
    return {response.records().begin(), response.records().end()};
  }

  // Waits (briefly: the line is written as the worker is dropped) for the
  // coordinator's log line saying the worker named `name` left; "" if none.
  std::string CoordinatorLogLeftLine(const std::string& name) const {
    const Clock::time_point start = Clock::now();
    while (MillisecondsSince(start) < 2000) {
      std::istringstream log(ReadFile(dir_ + "/coordinator.log"));
      std::string line;
      while (std::getline(log, line)) {
        if (line.find("(" + name + ") left") != std::string::npos) return line;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return "";
  }

  std::string ip_;
  std::string coordinator_ns_;
  std::vector<std::string> worker_ns_;
  std::vector<std::string> namespaces_;  // created; deleted in TearDown
  std::string subnet_;
  std::string coordinator_address_;
  std::vector<std::string> worker_name_;
  std::string dir_;
  std::unique_ptr<ChildProcess> coordinator_;
  std::vector<std::unique_ptr<ChildProcess>> workers_;
};

TEST_F(NetnsTest, CutLinkAndKilledWorkerAreDroppedAndHistoryEqualsLocalTrace) {
  const Clock::time_point test_start = Clock::now();
  const std::vector<std::string> flags = PacedFlags(kIterations, 9);

  // The fault-free reference (`rpgpe local`, the in-process trainer) runs
  // alongside the cluster; started first, it inherits no later command's pipe.
  const std::string trace_path = dir_ + "/local.trace";
  const std::string local_out = dir_ + "/local.out";
  std::unique_ptr<ChildProcess> local = ChildProcess::Start(
      [&] {
        std::vector<std::string> argv = {BinDir() + "/rpgpe", "local"};
        argv.insert(argv.end(), flags.begin(), flags.end());
        argv.insert(argv.end(), {"--trace", trace_path, "--output", "json"});
        return argv;
      }(),
      local_out);
  ASSERT_NE(local, nullptr);

  // Coordinator on its namespace address (not loopback), so --insecure.
  std::vector<std::string> coordinator_argv = InNamespace(coordinator_ns_, "rpgpe-coordinator");
  coordinator_argv.insert(coordinator_argv.end(),
                          {"--listen", coordinator_address_, "--db", dir_ + "/jobs.db",
                           "--port-file", dir_ + "/coordinator.port", "--insecure",
                           "--heartbeat-interval-ms", std::to_string(kHeartbeatIntervalMs),
                           "--heartbeat-timeout-ms", std::to_string(kHeartbeatTimeoutMs),
                           "--deadline-slack-ms", std::to_string(kDeadlineSlackMs)});
  coordinator_ = ChildProcess::Start(coordinator_argv, dir_ + "/coordinator.log");
  ASSERT_NE(coordinator_, nullptr);
  ASSERT_EQ(WaitForPortFile(dir_ + "/coordinator.port", 20000), kCoordinatorPort)
      << ReadFile(dir_ + "/coordinator.log");

  for (int k = 1; k <= kWorkers; ++k) {
    std::vector<std::string> argv = InNamespace(worker_ns_[k - 1], "rpgpe-worker");
    argv.insert(argv.end(), {"--coordinator", coordinator_address_, "--insecure", "--threads", "1",
                             "--name", worker_name_[k - 1]});
    workers_.push_back(ChildProcess::Start(argv, dir_ + "/worker-" + std::to_string(k) + ".log"));
    ASSERT_NE(workers_.back(), nullptr);
  }
  const std::set<std::string> all(worker_name_.begin(), worker_name_.end());
  std::set<std::string> listed;
  ASSERT_GE(
      WaitForWorkers([&](const std::set<std::string>& a) { return a == all; }, 20000, &listed), 0)
      << "the coordinator lists " << listed.size() << " of " << kWorkers << " workers";

  const CommandResult submit = Cli([&] {
    std::vector<std::string> args = {"submit", "--output", "json"};
    args.insert(args.end(), flags.begin(), flags.end());
    return args;
  }());
  ASSERT_EQ(submit.exit_code, 0) << submit.err;
  const std::string id = nlohmann::json::parse(submit.out).at("id").get<std::string>();

  auto reached = [](int64_t iteration) {
    return [iteration](const nlohmann::json& job) {
      return JsonInt64(job, "iteration") >= iteration || IsFinalState(JsonState(job));
    };
  };

  // Fault 1: cut worker 1's link (its end of the veth pair goes down; the
  // coordinator's packets to it vanish on the bridge, no reset, no error).
  const nlohmann::json before_cut = WaitForJob(id, reached(30), 30000);
  ASSERT_FALSE(IsFinalState(JsonState(before_cut))) << "job finished before the link was cut";
  const int64_t cut_iteration = JsonInt64(before_cut, "iteration");
  ASSERT_TRUE(Ip({"-n", worker_ns_[0], "link", "set", "eth0", "down"}));
  const Clock::time_point cut_at = Clock::now();
  const int64_t cut_detected_ms =
      WaitForWorkers([&](const std::set<std::string>& a) { return a.count(worker_name_[0]) == 0; },
                     kDetectionDeadlineMs, &listed);
  const int64_t cut_ms = cut_detected_ms < 0 ? -1 : MillisecondsSince(cut_at);
  std::cout << "[ netns    ] link of worker 1 (" << worker_name_[0] << ") cut at iteration "
            << cut_iteration << "; gone from `rpgpe workers` after " << cut_ms
            << " ms (heartbeat timeout " << kHeartbeatTimeoutMs << " ms)" << std::endl;
  ASSERT_GE(cut_ms, 0) << "worker 1 still listed " << kDetectionDeadlineMs
                       << " ms after its link was cut";
  // A cut link sends no reset: only the heartbeat timeout can drop the worker,
  // and its last heartbeat left at most one interval before the cut.
  EXPECT_GE(cut_ms, kHeartbeatTimeoutMs - kHeartbeatIntervalMs);
  EXPECT_EQ(listed.count(worker_name_[1]) + listed.count(worker_name_[2]), 2u)
      << "healthy workers were dropped with the cut one";
  const std::string left_0 = CoordinatorLogLeftLine(worker_name_[0]);
  EXPECT_NE(left_0, "") << "coordinator log does not say " << worker_name_[0] << " left";
  EXPECT_NE(left_0.find("no message for more than " + std::to_string(kHeartbeatTimeoutMs) + " ms"),
            std::string::npos)
      << "worker 1 was dropped for another reason than its heartbeat timeout: " << left_0;
  std::cout << "[ netns    ] " << left_0 << std::endl;

  // The job keeps going on the other two; then fault 2: SIGKILL worker 2.
  const nlohmann::json before_kill = WaitForJob(id, reached(cut_iteration + 30), 30000);
  ASSERT_FALSE(IsFinalState(JsonState(before_kill))) << "job finished before the worker was killed";
  const int64_t kill_iteration = JsonInt64(before_kill, "iteration");
  workers_[1]->Signal(SIGKILL);
  workers_[1]->Wait();
  const Clock::time_point kill_at = Clock::now();
  const int64_t kill_detected_ms =
      WaitForWorkers([&](const std::set<std::string>& a) { return a.count(worker_name_[1]) == 0; },
                     kDetectionDeadlineMs, &listed);
  const int64_t kill_ms = kill_detected_ms < 0 ? -1 : MillisecondsSince(kill_at);
  std::cout << "[ netns    ] worker 2 (" << worker_name_[1] << ") SIGKILLed at iteration "
            << kill_iteration << "; gone from `rpgpe workers` after " << kill_ms
            << " ms (heartbeat timeout " << kHeartbeatTimeoutMs << " ms)" << std::endl;
  ASSERT_GE(kill_ms, 0) << "worker 2 still listed " << kDetectionDeadlineMs
                        << " ms after it was killed";
  EXPECT_EQ(listed, std::set<std::string>{worker_name_[2]});
  const std::string left_1 = CoordinatorLogLeftLine(worker_name_[1]);
  EXPECT_NE(left_1, "") << "coordinator log does not say " << worker_name_[1] << " left";
  std::cout << "[ netns    ] " << left_1 << std::endl;

  // The job finishes on the one worker left.
  const nlohmann::json final_job = WaitForJob(
      id, [](const nlohmann::json& j) { return IsFinalState(JsonState(j)); }, 60000);
  ASSERT_EQ(JsonState(final_job), "succeeded") << final_job.dump();
  EXPECT_LT(kill_iteration, JsonInt64(final_job, "iteration"));
  const std::optional<std::set<std::string>> remaining = WorkerNames();
  ASSERT_TRUE(remaining.has_value());
  EXPECT_EQ(*remaining, std::set<std::string>{worker_name_[2]})
      << "the cut worker must stay gone while its link is down";
  EXPECT_FALSE(workers_[0]->Exited()) << "worker 1 died; only its link was meant to fail";

  ASSERT_EQ(local->Wait(), 0) << ReadFile(local_out);
  const std::vector<nlohmann::json> trace = JsonLines(ReadFile(trace_path));
  ASSERT_EQ(trace.size(), static_cast<size_t>(kIterations));

  // Every record, returns and search direction included, is bit-identical.
  ExpectHistoryEqualsTrace(History(id), trace);

  // Through the CLI too: `rpgpe history` and `rpgpe result` print what
  // `rpgpe local` printed (timing aside).
  const CommandResult history = Cli({"history", id, "--output", "json"});
  ASSERT_EQ(history.exit_code, 0) << history.err;
  std::vector<nlohmann::json> remote_lines = JsonLines(history.out);
  std::vector<nlohmann::json> local_lines = JsonLines(ReadFile(local_out));
  ASSERT_FALSE(local_lines.empty());
  const nlohmann::json local_result = local_lines.back();  // the final summary line
  local_lines.pop_back();
  ASSERT_EQ(remote_lines.size(), static_cast<size_t>(kIterations));
  ASSERT_EQ(remote_lines.size(), local_lines.size());
  for (size_t i = 0; i < local_lines.size(); ++i) {
    remote_lines[i].erase("seconds");
    local_lines[i].erase("seconds");
    EXPECT_EQ(remote_lines[i], local_lines[i]) << "line " << i;
  }
  const CommandResult result = Cli({"result", id, "--output", "json"});
  ASSERT_EQ(result.exit_code, 0) << result.err;
  const nlohmann::json remote_result = nlohmann::json::parse(result.out);
  EXPECT_EQ(remote_result.at("test_return"), local_result.at("test_return"));
  EXPECT_EQ(remote_result.at("eta"), local_result.at("eta"));
  EXPECT_EQ(remote_result.at("tau"), local_result.at("tau"));

  std::cout << "[ netns    ] job " << id << ": " << kIterations << " iterations, test took "
            << MillisecondsSince(test_start) << " ms" << std::endl;
}

// ------------------------------------------------------------------ chaos

// About a minute of faults while ten jobs run: the coordinator and honest
// workers SIGKILLed and restarted, workers' links cut and restored, workers
// frozen (SIGSTOP) past their deadlines, and one rpgpe-faulty-worker that
// spoils half of its chunks in every way it knows (errors, answers bound to
// another request, plausible wrong values, results out of order, absurd
// values, stalls) under --verify-fraction 1, beside a bad population (issue
// 27): a worker announcing mountain car with its real fingerprint and a
// poisoned descriptor (horizon 2, discount 0.5), and a liar answering halved
// returns that renames itself every 2.5 s (a new identity, on probation, each
// time; its lies unlike any of the mixed worker's, which would be collusion).
// At the end every job has succeeded with the history of its `rpgpe local`
// run, bit for bit. At most one honest worker is down at a time, so
// verification always has a third worker to decide a mismatch.
class NetnsChaos : public NetnsTest {
 protected:
  static constexpr int kHonest = 4;    // namespaces w1..w4
  static constexpr int kMixed = 4;     // w5: every fault, half of its chunks
  static constexpr int kPoisoner = 5;  // w6
  static constexpr int kRenamer = 6;   // w7
  int WorkerNamespaces() const override { return kHonest + 3; }

  void StartCoordinator() {
    std::vector<std::string> argv = InNamespace(coordinator_ns_, "rpgpe-coordinator");
    argv.insert(argv.end(),
                {"--listen", coordinator_address_, "--db", dir_ + "/jobs.db", "--port-file",
                 dir_ + "/coordinator.port", "--insecure", "--heartbeat-interval-ms", "200",
                 "--heartbeat-timeout-ms", "1500", "--deadline-slack-ms", "1000",
                 "--verify-fraction", "1", "--quarantine-after", "2", "--quarantine-ms", "3000"});
    std::remove((dir_ + "/coordinator.port").c_str());
    coordinator_ = ChildProcess::Start(argv, dir_ + "/coordinator.log");
    ASSERT_NE(coordinator_, nullptr);
    ASSERT_EQ(WaitForPortFile(dir_ + "/coordinator.port", 20000), kCoordinatorPort)
        << ReadFile(dir_ + "/coordinator.log");
  }

  void StartWorker(int k) {  // 0-based; k >= kHonest: the bad population
    std::vector<std::string> argv =
        InNamespace(worker_ns_[k], k < kHonest ? "rpgpe-worker" : "rpgpe-faulty-worker");
    argv.insert(argv.end(), {"--coordinator", coordinator_address_, "--name", worker_name_[k]});
    if (k < kHonest) {
      argv.insert(argv.end(), {"--insecure", "--threads", "1"});
    } else if (k == kMixed) {
      argv.insert(argv.end(), {"--fault", "mixed", "--fault-probability", "0.5", "--fault-log",
                               dir_ + "/faults.log"});
    } else if (k == kPoisoner) {
      argv.insert(argv.end(), {"--fault", "honest", "--poison-env", "mountain-car"});
    } else {
      argv.insert(argv.end(), {"--fault", "halved", "--rename-every-ms", "2500", "--fault-log",
                               dir_ + "/renamer-faults.log"});
    }
    workers_[k] = ChildProcess::Start(argv, dir_ + "/" + worker_name_[k] + ".log");
    ASSERT_NE(workers_[k], nullptr);
  }
};

TEST_F(NetnsChaos, TenJobsThroughAMinuteOfFaultsEndWithTheirLocalHistories) {
  constexpr int kJobs = 10;
  constexpr int kChaosMs = 60000;
  const Clock::time_point test_start = Clock::now();
  std::vector<std::vector<std::string>> flags;
  std::vector<std::vector<nlohmann::json>> traces;
  for (int j = 0; j < kJobs; ++j) {
    // Long enough for many faults: with every chunk verified about 900
    // iterations a second go through this cluster while no fault restarts the
    // coordinator (the ten jobs in about 33 s; a restart costs seconds), fewer
    // in a sanitized build.
    flags.push_back(MountainCarFlags((2800 + 50 * j) / testing::kBuildSlowdown, 500 + j));
    // Deadlines of about 2 s (the slack plus 250 ms per round of rollouts).
    flags.back().insert(flags.back().end(), {"--rollout-budget-ms", "250"});
    traces.push_back(testing::LocalTrace(flags.back(), dir_, "job" + std::to_string(j)));
  }

  workers_.resize(WorkerNamespaces());
  StartCoordinator();
  for (int k = 0; k < WorkerNamespaces(); ++k) StartWorker(k);
  const size_t workers = WorkerNamespaces();
  ASSERT_GE(WaitForWorkers(
                [workers](const std::set<std::string>& a) { return a.size() >= workers; }, 20000),
            0);
  std::vector<std::string> ids;
  for (int j = 0; j < kJobs; ++j) {
    std::vector<std::string> args = {"submit", "--output", "json"};
    args.insert(args.end(), flags[j].begin(), flags[j].end());
    const CommandResult submit = Cli(args);
    ASSERT_EQ(submit.exit_code, 0) << submit.err;
    ids.push_back(nlohmann::json::parse(submit.out).at("id").get<std::string>());
  }

  std::mt19937_64 rng(20261215);
  auto below = [&](int n) { return std::uniform_int_distribution<int>(0, n - 1)(rng); };
  // The first four faults are the four kinds in a seeded random order, then
  // the kinds are drawn at random: the first faults are of different kinds
  // however soon the jobs end (sooner as the cluster gets faster, and sooner
  // still while the faults spare the coordinator).
  std::vector<int> kinds = {0, 1, 2, 3};
  std::shuffle(kinds.begin(), kinds.end(), rng);
  int injections = 0;  // faults injected so far
  std::map<std::string, int> injected;
  const Clock::time_point chaos_start = Clock::now();
  auto all_final = [&] {
    const CommandResult list = Cli({"list", "--output", "json"});
    if (list.exit_code != 0) return false;
    int final_jobs = 0;
    const nlohmann::json jobs = nlohmann::json::parse(list.out);
    for (const nlohmann::json& j : jobs.at("items")) {
      final_jobs += IsFinalState(JsonState(j));
    }
    return final_jobs == kJobs;
  };
  while (MillisecondsSince(chaos_start) < kChaosMs && !all_final()) {
    std::this_thread::sleep_for(std::chrono::milliseconds(800 + below(1700)));
    const int victim = below(kHonest);
    const int kind = injections < 4 ? kinds[injections] : below(4);
    ++injections;
    switch (kind) {
      case 0:  // the coordinator dies and comes back on the same store
        coordinator_->Signal(SIGKILL);
        coordinator_->Wait();
        std::this_thread::sleep_for(std::chrono::milliseconds(300 + below(700)));
        StartCoordinator();
        ++injected["coordinator SIGKILL + restart"];
        break;
      case 1:  // an honest worker dies and comes back
        workers_[victim]->Signal(SIGKILL);
        workers_[victim]->Wait();
        std::this_thread::sleep_for(std::chrono::milliseconds(500 + below(1500)));
        StartWorker(victim);
        ++injected["worker SIGKILL + restart"];
        break;
      case 2:  // an honest worker's link goes down for a while
        ASSERT_TRUE(Ip({"-n", worker_ns_[victim], "link", "set", "eth0", "down"}));
        std::this_thread::sleep_for(std::chrono::milliseconds(2000 + below(2000)));
        ASSERT_TRUE(Ip({"-n", worker_ns_[victim], "link", "set", "eth0", "up"}));
        ++injected["link cut + restored"];
        break;
      case 3:  // an honest worker freezes past its chunk deadline
        workers_[victim]->Signal(SIGSTOP);
        std::this_thread::sleep_for(std::chrono::milliseconds(2500 + below(1500)));
        workers_[victim]->Signal(SIGCONT);
        ++injected["worker SIGSTOP (stall) + SIGCONT"];
        break;
    }
  }
  // Faults end; every job must finish, and finish right.
  for (int j = 0; j < kJobs; ++j) {
    const nlohmann::json job = WaitForJob(
        ids[j], [](const nlohmann::json& x) { return IsFinalState(JsonState(x)); }, 180000);
    ASSERT_EQ(JsonState(job), "succeeded") << "job " << j << ": " << job.dump();
    ExpectHistoryEqualsTrace(History(ids[j]), traces[j]);
  }

  std::map<std::string, int> by_kind;
  std::istringstream faults(ReadFile(dir_ + "/faults.log"));
  for (std::string line; std::getline(faults, line);) {
    std::istringstream words(line);
    std::string tag, kind;
    if (words >> tag >> kind && tag == "FAULT") ++by_kind[kind];
  }
  std::cout << "[ chaos    ] " << kJobs << " jobs, all bit-identical to `rpgpe local`, after "
            << MillisecondsSince(test_start) << " ms; faults injected:" << std::endl;
  for (const auto& [what, n] : injected)
    std::cout << "[ chaos    ]   " << n << " x " << what << std::endl;
  for (const auto& [kind, n] : by_kind) {
    std::cout << "[ chaos    ]   " << n << " x faulty worker: " << kind << std::endl;
  }
  for (const char* kind : {"error", "wrong-binding", "wrong-values", "stall"}) {
    EXPECT_GT(by_kind[kind], 0) << "the faulty worker never injected " << kind;
  }
  // The renamer got chunks and lied (the histories above show every lie was
  // caught, and that the poisoner's build served no job).
  int renamer_lies = 0;
  std::istringstream renamer(ReadFile(dir_ + "/renamer-faults.log"));
  for (std::string line; std::getline(renamer, line);) renamer_lies += line.rfind("FAULT ", 0) == 0;
  std::cout << "[ chaos    ]   " << renamer_lies << " x renaming liar: halved" << std::endl;
  EXPECT_GT(renamer_lies, 0) << "the renaming liar never got a chunk";
  EXPECT_GT(injected.size(), 2u) << "too few kinds of faults to call it chaos";
}
}  // namespace
}  // namespace rpgpe
