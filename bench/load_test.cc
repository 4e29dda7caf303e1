// rpgpe-loadtest: does the coordinator stay responsive with many workers and
// many jobs?
//
// Starts the real rpgpe-coordinator as a child process (loopback, ephemeral
// port, a fresh job store in a temporary directory) and, in this process,
// simulates --workers rollout workers, each dialling the coordinator with a
// worker session of its own and heartbeated from one pacer thread at the
// interval the coordinator asks for. It then submits --jobs concurrent
// jobs on the trivial `lq` environment and, while they run, issues GetJob
// (random job) and ListJobs calls at --status-rate per second, each with a
// deadline, and samples the coordinator's memory every 100 ms. Each status
// call and submit asks for the coordinator's timing trailer
// (server/rpc_timing.h), so that its latency splits into the way to the
// handler, the handler and the way back (`latency_breakdown`).
//
//   rpgpe-loadtest                          # 1000 workers, 100 jobs
//   rpgpe-loadtest --workers 50 --jobs 10 --output json
//
// Exit code 0 when every job succeeded, every status call answered OK
// within its deadline and the coordinator shut down cleanly; 1 otherwise;
// 2 for bad flags.
//
// The pieces, a file each:
//   bench/load_fleet.h          the simulated workers (WorkerFleet)
//   bench/load_prober.h         the status calls measured meanwhile (StatusProber)
//   bench/load_latency.h        percentiles and the timing trailer's breakdown
//   bench/load_process_stats.h  the coordinator's memory and CPU, the fd limit
//   bench/load_test.cc          (this file) the flags, the run and its report
#include <grpcpp/grpcpp.h>
#include <sys/stat.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bench/load_fleet.h"
#include "bench/load_latency.h"
#include "bench/load_prober.h"
#include "bench/load_process_stats.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "service/job.h"
#include "tests/support/process.h"

namespace {

using rpgpe::loadtest::AskForTiming;
using rpgpe::loadtest::BreakdownJson;
using rpgpe::loadtest::CallParts;
using rpgpe::loadtest::DeadlineIn;
using rpgpe::loadtest::FdLimit;
using rpgpe::loadtest::LatencySummary;
using rpgpe::loadtest::MemorySampler;
using rpgpe::loadtest::MsBetween;
using rpgpe::loadtest::OwnCpuSeconds;
using rpgpe::loadtest::PartsOf;
using rpgpe::loadtest::ProcessCpuSeconds;
using rpgpe::loadtest::ProcSample;
using rpgpe::loadtest::RaiseFdLimit;
using rpgpe::loadtest::ReadProcStatus;
using rpgpe::loadtest::SecondsSince;
using rpgpe::loadtest::StatusProber;
using rpgpe::loadtest::SteadyClock;
using rpgpe::loadtest::Summarize;
using rpgpe::loadtest::ToJson;
using rpgpe::loadtest::WorkerFleet;

using rpgpe::testing::ChildProcess;
namespace v1 = rpgpe::v1;

constexpr int kExitOk = 0;
constexpr int kExitFailed = 1;
constexpr int kExitUsage = 2;

struct Flags {
  int workers = 1000;
  int jobs = 100;
  int samples = 20;
  int iterations = 30;
  int test_episodes = 10;
  double status_rate = 50;
  int64_t status_deadline_ms = 2000;
  double max_seconds = 600;
  std::string output = "text";
  bool keep = false;
  std::string coordinator_bin;
  int64_t heartbeat_interval_ms = 1000;
  int worker_threads = 0;
  double idle_seconds = 0;  // an idle spell measured after registration (0: none)
  std::string coordinator_log_level = "info";
};

int64_t NowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

double MiB(int64_t kib) { return static_cast<double>(kib) / 1024.0; }

// The directory this executable is in (from /proc/self/exe).
std::string OwnDirectory() {
  std::error_code error;
  const std::filesystem::path exe = std::filesystem::read_symlink("/proc/self/exe", error);
  if (error) return ".";
  return exe.parent_path().string();
}

// ------------------------------------------------------------------ helpers

std::string MakeTempDir() {
  const char* base = std::getenv("TMPDIR");
  std::string pattern =
      std::string(base != nullptr && *base != '\0' ? base : "/tmp") + "/rpgpe-loadtest-XXXXXX";
  std::vector<char> buffer(pattern.begin(), pattern.end());
  buffer.push_back('\0');
  return mkdtemp(buffer.data()) != nullptr ? std::string(buffer.data()) : std::string();
}

std::string TailOfFile(const std::string& path, size_t lines) {
  std::ifstream in(path);
  std::deque<std::string> tail;
  std::string line;
  while (std::getline(in, line)) {
    tail.push_back(line);
    if (tail.size() > lines) tail.pop_front();
  }
  std::string out;
  for (const std::string& l : tail) out += "  | " + l + "\n";
  return out;
}

int WaitForPortFile(const std::string& path, ChildProcess* child, double timeout_s) {
  const SteadyClock::time_point start = SteadyClock::now();
  while (SecondsSince(start) < timeout_s) {
    std::ifstream in(path);
    int port = 0;
    if (in >> port && port > 0) return port;
    if (child->Exited()) return -1;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return -1;
}

// Waits for the child to exit; SIGKILL after timeout_s. Returns its exit code.
int StopChild(ChildProcess* child, double timeout_s, bool* killed) {
  child->Signal(SIGTERM);
  const SteadyClock::time_point start = SteadyClock::now();
  while (!child->Exited()) {
    if (SecondsSince(start) > timeout_s) {
      child->Signal(SIGKILL);
      *killed = true;
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return child->Wait();
}

std::string StateName(v1::JobState state) {
  absl::StatusOr<rpgpe::JobState> s = rpgpe::JobStateFromProto(state);
  return s.ok() ? rpgpe::JobStateName(*s) : "unspecified";
}

bool IsFinal(v1::JobState state) {
  absl::StatusOr<rpgpe::JobState> s = rpgpe::JobStateFromProto(state);
  return s.ok() && rpgpe::IsFinal(*s);
}

// Active workers as the coordinator lists them; -1 when ListWorkers fails
// (5 s deadline).
int CountWorkers(v1::Coordinator::Stub* stub) {
  grpc::ClientContext context;
  context.set_deadline(DeadlineIn(5000));
  v1::ListWorkersResponse response;
  if (!stub->ListWorkers(&context, v1::ListWorkersRequest(), &response).ok()) return -1;
  return response.workers_size();
}

// ------------------------------------------------------------------ the run

// The coordinator child StartCoordinator started, serving on `address`.
struct CoordinatorChild {
  std::unique_ptr<ChildProcess> process;
  std::string address;  // 127.0.0.1:PORT
};

// The coordinator after registration, before any job.
struct Baseline {
  ProcSample proc;
  int workers_listed = 0;  // CountWorkers then
  // The idle spell (--idle-seconds; all 0 without one).
  double idle_wall = 0;
  double idle_cpu = 0;  // the coordinator's CPU seconds in it
  int64_t idle_heartbeats = 0;
};

// The submits of SubmitJobs.
struct Submission {
  std::vector<std::string> job_ids;  // the jobs accepted, in submit order
  std::vector<double> latency_ms;    // every submit, failed or not
  std::vector<CallParts> parts;      // the OK submits with a timing trailer
  double seconds = 0;                // from the window's start to the last answer
};

// The measured window: from the first submit until the status calls stop.
struct JobsWindow {
  bool all_final = false;  // every submitted job ended within --max-seconds
  double seconds = 0;
  double coordinator_cpu = 0;  // CPU seconds in the window
  double own_cpu = 0;          // this process's
  int workers_at_end = 0;      // CountWorkers at its end
};

// How the jobs ended, read after the window.
struct Outcome {
  int succeeded = 0;
  int failed = 0;
  int unfinished = 0;
  std::string first_error;  // of the first failed job in ListJobs' order
  double wall_seconds = 0;  // first submit to the last job's last update
  LatencySummary job_time;  // each job's created -> last update, seconds
};

// The coordinator's shutdown.
struct Shutdown {
  ProcSample before_stop;
  int exit_code = 0;
  bool killed = false;  // SIGKILLed after 30 s
  double seconds = 0;   // SIGTERM to exit
};

// Everything the report is built from, read once the run is over.
struct Measurements {
  FdLimit fd_limit;
  int worker_threads = 0;
  double registration_seconds = 0;
  Baseline baseline;
  Submission submission;
  JobsWindow window;
  Outcome outcome;
  Shutdown shutdown;
  StatusProber::Result status;
  WorkerFleet::Stats fleet;
  int64_t heartbeat_interval_ms = 0;
  LatencySummary heartbeat_latency;
  LatencySummary register_latency;
  int64_t peak_rss_kib = 0;  // MemorySampler's
  int64_t hwm_kib = 0;
  int64_t peak_threads = 0;
  int64_t memory_samples = 0;
};

class LoadTest {
 public:
  explicit LoadTest(Flags flags) : flags_(std::move(flags)) {}
  int Run();

 private:
  void Log(const std::string& message) const {
    std::fprintf(stderr, "loadtest %7.2fs: %s\n", SecondsSince(start_), message.c_str());
  }
  int Fail(const std::string& message) {
    Log("error: " + message);
    return kExitFailed;
  }
  bool TimedOut() const { return SecondsSince(start_) > flags_.max_seconds; }

  // The run, phase by phase; returns the exit code. Sets dir_ once it
  // exists (Run removes or keeps it).
  int Main();

  // Raises the fd limit and returns it; nullopt, with the reason on
  // stderr, when it is too low for --workers.
  std::optional<FdLimit> CheckFdLimit() const;
  // Starts --coordinator-bin on a fresh store in dir_ (REQUIRES: dir_ set)
  // and waits up to 30 s for it to serve. Error: it did not start, or
  // exited first (the message holds its log's tail).
  absl::StatusOr<CoordinatorChild> StartCoordinator() const;
  // --worker-threads, or one per hardware thread for 0.
  int EvaluatorThreads() const;
  // Waits until the fleet counts every worker registered and the
  // coordinator lists them all; returns the seconds since `start` then.
  // Error: not within 60 s (or --max-seconds), with the first error seen.
  absl::StatusOr<double> AwaitRegistration(const WorkerFleet& fleet, v1::Coordinator::Stub* stub,
                                           SteadyClock::time_point start) const;
  // Waits a full heartbeat round (at least 1 s), samples the coordinator,
  // then measures the idle spell of --idle-seconds.
  Baseline MeasureBaseline(pid_t coordinator_pid, const WorkerFleet& fleet,
                           v1::Coordinator::Stub* stub) const;
  // Submits --jobs jobs one after the other (10 s deadline each; stops
  // early at --max-seconds) and hands each accepted one to `prober`.
  Submission SubmitJobs(v1::Coordinator::Stub* stub, StatusProber* prober,
                        SteadyClock::time_point window_start) const;
  // Polls ListJobs over `stub` every 200 ms (5 s deadline; a connection
  // apart from the prober's, and these calls are not measured) until every
  // job in `job_ids` is final, logging progress every 5 s. Returns whether
  // they all are; false at --max-seconds.
  bool WaitForJobs(v1::Coordinator::Stub* stub, const std::vector<std::string>& job_ids,
                   const StatusProber& prober, const MemorySampler& memory,
                   const WorkerFleet& fleet) const;
  // The jobs' states from one ListJobs and, when all are final, their
  // times from a GetJob each (10 s deadlines). A job GetJob cannot read is
  // left out of the times; when ListJobs fails, every job is unfinished.
  Outcome ReadOutcome(v1::Coordinator::Stub* stub, const std::vector<std::string>& job_ids,
                      bool all_final, int64_t window_start_unix_ms, double window_seconds) const;
  // Stops the memory sampler and the fleet's sessions, then the coordinator
  // (SIGTERM; SIGKILL after 30 s).
  Shutdown ShutDown(pid_t coordinator_pid, MemorySampler* memory, WorkerFleet* fleet,
                    ChildProcess* coordinator) const;

  // The report: what went wrong (empty: the run passed) and the summary
  // built from it. Pure: no calls, no output.
  std::vector<std::string> Failures(const Measurements& m) const;
  nlohmann::json Summary(const Measurements& m) const;
  nlohmann::json ConfigJson(const Measurements& m) const;
  nlohmann::json CoordinatorJson(const Measurements& m) const;
  nlohmann::json IdleJson(const Baseline& baseline) const;
  void PrintSummary(const nlohmann::json& summary) const;

  const Flags flags_;
  const SteadyClock::time_point start_ = SteadyClock::now();
  std::string dir_;
};

int LoadTest::Run() {
  const int code = Main();
  if (!dir_.empty()) {
    if (flags_.keep || code != kExitOk) {
      Log("kept " + dir_ + (flags_.keep ? "" : " (the run failed)"));
    } else {
      std::error_code error;
      std::filesystem::remove_all(dir_, error);
    }
  }
  return code;
}

int LoadTest::Main() {
  Measurements m;
  const std::optional<FdLimit> fd_limit = CheckFdLimit();
  if (!fd_limit) return kExitUsage;
  m.fd_limit = *fd_limit;
  dir_ = MakeTempDir();
  if (dir_.empty())
    return Fail(std::string("cannot create a temporary directory: ") + std::strerror(errno));

  // 1. The coordinator.
  absl::StatusOr<CoordinatorChild> coordinator = StartCoordinator();
  if (!coordinator.ok()) return Fail(std::string(coordinator.status().message()));
  const pid_t coordinator_pid = coordinator->process->pid();
  MemorySampler memory(coordinator_pid, std::chrono::milliseconds(100));

  // 2. W simulated workers, each dialling the coordinator with a session.
  m.worker_threads = EvaluatorThreads();
  auto stub = v1::Coordinator::NewStub(
      grpc::CreateChannel(coordinator->address, grpc::InsecureChannelCredentials()));
  const SteadyClock::time_point register_start = SteadyClock::now();
  WorkerFleet fleet(coordinator->address, flags_.workers, m.worker_threads);
  absl::StatusOr<double> registration_seconds =
      AwaitRegistration(fleet, stub.get(), register_start);
  if (!registration_seconds.ok()) return Fail(std::string(registration_seconds.status().message()));
  m.registration_seconds = *registration_seconds;

  // 3. The baseline, before any job.
  m.baseline = MeasureBaseline(coordinator_pid, fleet, stub.get());

  // 4. Jobs, with the status prober running throughout.
  const double coordinator_cpu_before = ProcessCpuSeconds(coordinator_pid);
  const double own_cpu_before = OwnCpuSeconds();
  StatusProber prober(coordinator->address, flags_.status_rate, flags_.status_deadline_ms);
  const SteadyClock::time_point jobs_start = SteadyClock::now();
  const int64_t jobs_start_unix_ms = NowUnixMs();
  m.submission = SubmitJobs(stub.get(), &prober, jobs_start);
  m.window.all_final = WaitForJobs(stub.get(), m.submission.job_ids, prober, memory, fleet);
  m.window.seconds = SecondsSince(jobs_start);
  prober.Stop();
  m.window.coordinator_cpu = ProcessCpuSeconds(coordinator_pid) - coordinator_cpu_before;
  m.window.own_cpu = OwnCpuSeconds() - own_cpu_before;
  m.window.workers_at_end = CountWorkers(stub.get());

  // 5. Per-job outcome, after the measured window.
  m.outcome = ReadOutcome(stub.get(), m.submission.job_ids, m.window.all_final, jobs_start_unix_ms,
                          m.window.seconds);

  // 6. Shut down: the workers' sessions, then the coordinator (SIGTERM).
  m.shutdown = ShutDown(coordinator_pid, &memory, &fleet, coordinator->process.get());

  // 7. Summary.
  m.status = prober.result();
  m.fleet = fleet.stats();
  m.heartbeat_interval_ms = fleet.interval_ms();
  m.heartbeat_latency = fleet.heartbeat_latency();
  m.register_latency = fleet.register_latency();
  m.peak_rss_kib = memory.peak_rss_kib();
  m.hwm_kib = memory.hwm_kib();
  m.peak_threads = memory.peak_threads();
  m.memory_samples = memory.samples();
  const nlohmann::json summary = Summary(m);
  PrintSummary(summary);
  return summary["ok"].get<bool>() ? kExitOk : kExitFailed;
}

std::optional<FdLimit> LoadTest::CheckFdLimit() const {
  const FdLimit fd_limit = RaiseFdLimit();
  // Each worker is one TCP connection: in this process its session's
  // channel (a connection of its own), in the coordinator, which inherits
  // this limit, the accepted end; each adds a few of gRPC's own (at 200
  // workers 210 fds here, 217 there). Twice the workers plus 256 covers
  // either with room to spare.
  const int64_t fds_needed = 2 * static_cast<int64_t>(flags_.workers) + 256;
  Log("fd limit " + std::to_string(fd_limit.soft) + " (hard " + std::to_string(fd_limit.hard) +
      "), about " + std::to_string(fds_needed) + " needed");
  if (fd_limit.soft >= 0 && fd_limit.soft < fds_needed) {
    std::fprintf(stderr,
                 "--workers: %d workers need about %lld file descriptors, but the limit is %lld "
                 "(raise the hard limit: ulimit -Hn)\n",
                 flags_.workers, static_cast<long long>(fds_needed),
                 static_cast<long long>(fd_limit.soft));
    return std::nullopt;
  }
  return fd_limit;
}

absl::StatusOr<CoordinatorChild> LoadTest::StartCoordinator() const {
  const std::string log_path = dir_ + "/coordinator.log";
  const std::string port_file = dir_ + "/coordinator.port";
  const std::vector<std::string> argv = {
      flags_.coordinator_bin,
      "--listen",
      "127.0.0.1:0",
      "--db",
      dir_ + "/jobs.db",
      "--port-file",
      port_file,
      "--max-running-jobs",
      std::to_string(flags_.jobs),
      "--heartbeat-interval-ms",
      std::to_string(flags_.heartbeat_interval_ms),
      "--heartbeat-timeout-ms",
      std::to_string(std::max<int64_t>(5000, 5 * flags_.heartbeat_interval_ms)),
      "--log-level",
      flags_.coordinator_log_level};
  CoordinatorChild child;
  child.process = ChildProcess::Start(argv, log_path);
  if (!child.process) return absl::UnavailableError("cannot start " + flags_.coordinator_bin);
  const int port = WaitForPortFile(port_file, child.process.get(), 30);
  if (port <= 0) {
    return absl::UnavailableError("the coordinator did not start serving; its log:\n" +
                                  TailOfFile(log_path, 20));
  }
  child.address = "127.0.0.1:" + std::to_string(port);
  Log("coordinator pid " + std::to_string(child.process->pid()) + " on " + child.address +
      " (log " + log_path + ")");
  return child;
}

int LoadTest::EvaluatorThreads() const {
  if (flags_.worker_threads > 0) return flags_.worker_threads;
  return static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}

absl::StatusOr<double> LoadTest::AwaitRegistration(const WorkerFleet& fleet,
                                                   v1::Coordinator::Stub* stub,
                                                   SteadyClock::time_point start) const {
  int listed = 0;
  while (true) {
    if (fleet.registered() == flags_.workers) {
      listed = CountWorkers(stub);
      if (listed == flags_.workers) break;
    }
    if (TimedOut() || SecondsSince(start) > 60) {
      return absl::DeadlineExceededError(
          "only " + std::to_string(fleet.registered()) + " of " + std::to_string(flags_.workers) +
          " workers registered (coordinator lists " + std::to_string(listed) +
          "); first error: " + fleet.stats().first_error);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  const double seconds = SecondsSince(start);
  Log(std::to_string(listed) + " workers registered in " + std::to_string(seconds) +
      " s; heartbeat every " + std::to_string(fleet.interval_ms()) + " ms from " +
      "one pacer thread; " + std::to_string(EvaluatorThreads()) + " evaluator threads");
  return seconds;
}

Baseline LoadTest::MeasureBaseline(pid_t coordinator_pid, const WorkerFleet& fleet,
                                   v1::Coordinator::Stub* stub) const {
  Baseline baseline;
  // A full heartbeat round after registration, before any job.
  std::this_thread::sleep_for(
      std::chrono::milliseconds(std::max<int64_t>(1000, fleet.interval_ms())));
  baseline.proc = ReadProcStatus(coordinator_pid);
  baseline.workers_listed = CountWorkers(stub);
  // The idle cost of the sessions: the coordinator's CPU while every worker
  // only heartbeats.
  if (flags_.idle_seconds > 0) {
    const double cpu0 = ProcessCpuSeconds(coordinator_pid);
    const int64_t beats0 = fleet.stats().heartbeats;
    const SteadyClock::time_point idle_start = SteadyClock::now();
    std::this_thread::sleep_for(std::chrono::duration<double>(flags_.idle_seconds));
    baseline.idle_wall = SecondsSince(idle_start);
    baseline.idle_cpu = ProcessCpuSeconds(coordinator_pid) - cpu0;
    baseline.idle_heartbeats = fleet.stats().heartbeats - beats0;
    Log("idle: coordinator CPU " + std::to_string(baseline.idle_cpu) + " s in " +
        std::to_string(baseline.idle_wall) + " s for " + std::to_string(baseline.idle_heartbeats) +
        " heartbeats");
  }
  Log("baseline: coordinator RSS " + std::to_string(MiB(baseline.proc.rss_kib)) + " MiB, " +
      std::to_string(baseline.proc.threads) + " threads, " +
      std::to_string(baseline.workers_listed) + " workers listed");
  return baseline;
}

Submission LoadTest::SubmitJobs(v1::Coordinator::Stub* stub, StatusProber* prober,
                                SteadyClock::time_point window_start) const {
  Submission submission;
  int64_t errors = 0;
  std::string first_error;
  for (int i = 0; i < flags_.jobs && !TimedOut(); ++i) {
    v1::SubmitJobRequest request;
    v1::JobSpec* spec = request.mutable_spec();
    spec->set_name("loadtest-" + std::to_string(i));
    spec->mutable_env()->set_name("lq");
    spec->set_samples(flags_.samples);
    spec->set_iterations(flags_.iterations);
    spec->set_test_episodes(flags_.test_episodes);
    spec->set_seed(static_cast<uint64_t>(i) + 1);
    grpc::ClientContext context;
    context.set_deadline(DeadlineIn(10000));
    AskForTiming(&context);
    v1::SubmitJobResponse response;
    const SteadyClock::time_point t = SteadyClock::now();
    const grpc::Status status = stub->SubmitJob(&context, request, &response);
    const SteadyClock::time_point received = SteadyClock::now();
    submission.latency_ms.push_back(MsBetween(t, received));
    if (!status.ok()) {
      ++errors;
      if (first_error.empty()) {
        first_error = std::to_string(status.error_code()) + " " + status.error_message();
      }
      continue;
    }
    if (std::optional<CallParts> parts = PartsOf(context, t, received)) {
      submission.parts.push_back(*parts);
    }
    submission.job_ids.push_back(response.job_id());
    prober->AddJob(response.job_id());
  }
  submission.seconds = SecondsSince(window_start);
  Log("submitted " + std::to_string(submission.job_ids.size()) + " jobs in " +
      std::to_string(submission.seconds) + " s" +
      (errors > 0 ? " (" + std::to_string(errors) + " failed: " + first_error + ")" : ""));
  return submission;
}

bool LoadTest::WaitForJobs(v1::Coordinator::Stub* stub, const std::vector<std::string>& job_ids,
                           const StatusProber& prober, const MemorySampler& memory,
                           const WorkerFleet& fleet) const {
  SteadyClock::time_point last_progress = SteadyClock::now();
  while (!job_ids.empty()) {
    grpc::ClientContext context;
    context.set_deadline(DeadlineIn(5000));
    v1::ListJobsResponse response;
    if (stub->ListJobs(&context, v1::ListJobsRequest(), &response).ok()) {
      int final_count = 0, running = 0;
      int64_t iterations = 0;
      for (const v1::JobSummary& job : response.jobs()) {
        if (IsFinal(job.state())) ++final_count;
        if (job.state() == v1::JOB_STATE_RUNNING) ++running;
        iterations += job.iteration();
      }
      if (final_count == response.jobs_size() &&
          response.jobs_size() == static_cast<int>(job_ids.size())) {
        return true;
      }
      if (SecondsSince(last_progress) >= 5) {
        last_progress = SteadyClock::now();
        const auto [calls, misses] = prober.calls_and_misses();
        Log(std::to_string(final_count) + "/" + std::to_string(job_ids.size()) + " jobs final, " +
            std::to_string(running) + " running, " + std::to_string(iterations) +
            " iterations done; " + std::to_string(calls) + " status calls, " +
            std::to_string(misses) + " missed; coordinator peak RSS " +
            std::to_string(MiB(memory.peak_rss_kib())) + " MiB; " +
            std::to_string(fleet.registered()) + " workers registered");
      }
    }
    if (TimedOut()) {
      Log("--max-seconds " + std::to_string(flags_.max_seconds) +
          " reached before every job ended");
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
  return false;
}

Outcome LoadTest::ReadOutcome(v1::Coordinator::Stub* stub, const std::vector<std::string>& job_ids,
                              bool all_final, int64_t window_start_unix_ms,
                              double window_seconds) const {
  Log("status calls stopped; reading the outcome of every job");
  Outcome outcome;
  outcome.unfinished = static_cast<int>(job_ids.size());
  {
    grpc::ClientContext context;
    context.set_deadline(DeadlineIn(10000));
    v1::ListJobsResponse response;
    const grpc::Status listed_jobs = stub->ListJobs(&context, v1::ListJobsRequest(), &response);
    if (listed_jobs.ok()) {
      outcome.unfinished = 0;
      for (const v1::JobSummary& job : response.jobs()) {
        if (job.state() == v1::JOB_STATE_SUCCEEDED) {
          ++outcome.succeeded;
        } else if (IsFinal(job.state())) {
          ++outcome.failed;
          if (outcome.first_error.empty()) {
            outcome.first_error = job.id() + " " + StateName(job.state()) + ": " + job.error();
          }
        } else {
          ++outcome.unfinished;
        }
      }
    } else {
      Log("cannot list the jobs: " + listed_jobs.error_message());
    }
  }
  int64_t last_update_unix_ms = window_start_unix_ms;
  std::vector<double> job_seconds;
  for (size_t i = 0; all_final && i < job_ids.size(); ++i) {
    grpc::ClientContext context;
    context.set_deadline(DeadlineIn(10000));
    v1::GetJobRequest request;
    request.set_job_id(job_ids[i]);
    v1::Job job;
    if (!stub->GetJob(&context, request, &job).ok()) continue;
    last_update_unix_ms = std::max(last_update_unix_ms, job.updated_unix_ms());
    job_seconds.push_back(static_cast<double>(job.updated_unix_ms() - job.created_unix_ms()) /
                          1000.0);
  }
  outcome.wall_seconds =
      all_final ? static_cast<double>(last_update_unix_ms - window_start_unix_ms) / 1000.0
                : window_seconds;
  outcome.job_time = Summarize(job_seconds);
  return outcome;
}

Shutdown LoadTest::ShutDown(pid_t coordinator_pid, MemorySampler* memory, WorkerFleet* fleet,
                            ChildProcess* coordinator) const {
  Shutdown shutdown;
  shutdown.before_stop = ReadProcStatus(coordinator_pid);
  memory->Stop();
  Log("stopping heartbeats");
  fleet->Stop();  // first, so that the heartbeat counts hold no shutdown noise
  Log("stopping the coordinator (SIGTERM)");
  const SteadyClock::time_point stop_start = SteadyClock::now();
  shutdown.exit_code = StopChild(coordinator, 30, &shutdown.killed);
  shutdown.seconds = SecondsSince(stop_start);
  Log("coordinator exited with " + std::to_string(shutdown.exit_code));
  return shutdown;
}

std::vector<std::string> LoadTest::Failures(const Measurements& m) const {
  std::vector<std::string> failures;
  if (m.outcome.succeeded != flags_.jobs) {
    failures.push_back(std::to_string(flags_.jobs - m.outcome.succeeded) + " of " +
                       std::to_string(flags_.jobs) + " jobs did not succeed" +
                       (m.outcome.first_error.empty() ? "" : " (" + m.outcome.first_error + ")"));
  }
  if (m.status.deadline_misses > 0) {
    failures.push_back(std::to_string(m.status.deadline_misses) + " status calls missed their " +
                       std::to_string(flags_.status_deadline_ms) + " ms deadline");
  }
  if (m.status.errors > 0) {
    failures.push_back(std::to_string(m.status.errors) + " status calls failed (" +
                       m.status.first_error + ")");
  }
  if (m.shutdown.exit_code != 0) {
    failures.push_back("the coordinator exited with " + std::to_string(m.shutdown.exit_code) +
                       (m.shutdown.killed ? " (SIGKILLed after 30 s)" : ""));
  }
  return failures;
}

nlohmann::json LoadTest::Summary(const Measurements& m) const {
  const std::vector<std::string> failures = Failures(m);
  const StatusProber::Result& status = m.status;
  const WorkerFleet::Stats& hb = m.fleet;
  const LatencySummary& job_time = m.outcome.job_time;
  return {
      {"ok", failures.empty()},
      {"failures", failures},
      {"config", ConfigJson(m)},
      {"fd_limit", m.fd_limit.soft},
      {"fd_limit_hard", m.fd_limit.hard},
      {"workers_registered", m.baseline.workers_listed},
      {"workers_at_end", m.window.workers_at_end},
      {"registration_seconds", m.registration_seconds},
      {"jobs",
       {{"submitted", m.submission.job_ids.size()},
        {"succeeded", m.outcome.succeeded},
        {"failed", m.outcome.failed},
        {"unfinished", m.outcome.unfinished},
        {"submit_seconds", m.submission.seconds},
        {"submit_latency", ToJson(Summarize(m.submission.latency_ms))},
        {"job_seconds", {{"p50", job_time.p50}, {"p90", job_time.p90}, {"max", job_time.max}}}}},
      {"wall_seconds", m.outcome.wall_seconds},
      {"status_calls",
       {{"calls", status.calls},
        {"achieved_rate_per_s", status.seconds > 0 ? status.calls / status.seconds : 0.0},
        {"deadline_misses", status.deadline_misses},
        {"max_in_flight", status.max_in_flight},
        {"errors", status.errors},
        {"latency", ToJson(status.all)},
        {"get_job", ToJson(status.get_job)},
        {"list_jobs", ToJson(status.list_jobs)}}},
      {"latency_breakdown",
       {{"get_job", BreakdownJson(status.get_job_parts)},
        {"list_jobs", BreakdownJson(status.list_jobs_parts)},
        {"submit", BreakdownJson(m.submission.parts)}}},
      {"heartbeats",
       {{"sent", hb.heartbeats},
        {"failed", hb.heartbeat_failures},
        {"reregistrations", hb.reregistrations},
        {"skipped_in_flight", hb.skipped},
        {"registrations", hb.registrations},
        {"registration_failures", hb.registration_failures},
        {"first_error", hb.first_error},
        {"latency", ToJson(m.heartbeat_latency)},
        {"register_latency", ToJson(m.register_latency)}}},
      {"chunks_served", hb.chunks},
      {"coordinator", CoordinatorJson(m)},
      {"loadtest_cpu_seconds", m.window.own_cpu},
      {"idle", IdleJson(m.baseline)},
      {"dir", flags_.keep || !failures.empty() ? dir_ : ""},
  };
}

nlohmann::json LoadTest::ConfigJson(const Measurements& m) const {
  return {{"workers", flags_.workers},
          {"jobs", flags_.jobs},
          {"env", "lq"},
          {"samples", flags_.samples},
          {"iterations", flags_.iterations},
          {"test_episodes", flags_.test_episodes},
          {"status_rate_per_s", flags_.status_rate},
          {"status_deadline_ms", flags_.status_deadline_ms},
          {"heartbeat_interval_ms", m.heartbeat_interval_ms},
          {"worker_rollout_threads", m.worker_threads},
          {"hardware_threads", std::thread::hardware_concurrency()},
          {"max_seconds", flags_.max_seconds}};
}

nlohmann::json LoadTest::CoordinatorJson(const Measurements& m) const {
  const double peak_rss_kib =
      static_cast<double>(std::max<int64_t>(m.peak_rss_kib, m.shutdown.before_stop.rss_kib));
  const double cpu = m.window.coordinator_cpu;
  return {{"rss_baseline_mib", MiB(m.baseline.proc.rss_kib)},
          {"rss_peak_mib", peak_rss_kib / 1024.0},
          {"vm_hwm_mib", MiB(std::max(m.hwm_kib, m.shutdown.before_stop.hwm_kib))},
          {"threads_baseline", m.baseline.proc.threads},
          {"threads_peak", m.peak_threads},
          {"memory_samples", m.memory_samples},
          {"cpu_seconds", cpu},
          {"cpu_utilisation", m.window.seconds > 0 ? cpu / m.window.seconds : 0.0},
          {"exit_code", m.shutdown.exit_code},
          {"stop_seconds", m.shutdown.seconds}};
}

nlohmann::json LoadTest::IdleJson(const Baseline& b) const {
  return {
      {"seconds", b.idle_wall},
      {"coordinator_cpu_seconds", b.idle_cpu},
      {"heartbeats", b.idle_heartbeats},
      {"cpu_us_per_session_second",
       b.idle_wall > 0 ? b.idle_cpu * 1e6 / (b.idle_wall * flags_.workers) : 0.0},
      {"cpu_us_per_heartbeat", b.idle_heartbeats > 0 ? b.idle_cpu * 1e6 / b.idle_heartbeats : 0.0}};
}

void LoadTest::PrintSummary(const nlohmann::json& s) const {
  if (flags_.output == "json") {
    std::cout << s.dump(2) << std::endl;
    return;
  }
  const nlohmann::json& st = s["status_calls"];
  const nlohmann::json& lat = st["latency"];
  const nlohmann::json& c = s["coordinator"];
  const nlohmann::json& hb = s["heartbeats"];
  const nlohmann::json& jobs = s["jobs"];
  auto f = [](const nlohmann::json& v, int precision = 1) {
    char buffer[64];
    std::snprintf(buffer, sizeof(buffer), "%.*f", precision, v.get<double>());
    return std::string(buffer);
  };
  std::ostringstream out;
  out << "rpgpe-loadtest: " << (s["ok"].get<bool>() ? "PASS" : "FAIL") << "\n";
  out << "  workers registered   " << s["workers_registered"] << " of " << s["config"]["workers"]
      << " (in " << f(s["registration_seconds"], 2) << " s; " << s["workers_at_end"]
      << " at the end)\n";
  out << "  jobs                 " << s["config"]["jobs"] << " (lq, N=" << s["config"]["samples"]
      << ", " << s["config"]["iterations"] << " iterations, " << s["config"]["test_episodes"]
      << " test episodes), " << jobs["submitted"] << " submitted, " << jobs["succeeded"]
      << " succeeded, " << jobs["failed"] << " failed, " << jobs["unfinished"] << " unfinished\n";
  out << "  wall time            " << f(s["wall_seconds"], 2) << " s (job time p50 "
      << f(jobs["job_seconds"]["p50"], 2) << " s, max " << f(jobs["job_seconds"]["max"], 2)
      << " s; submitting took " << f(jobs["submit_seconds"], 2) << " s)\n";
  out << "  status calls         " << st["calls"] << " (" << f(st["achieved_rate_per_s"])
      << "/s), latency p50 " << f(lat["p50_ms"], 2) << " ms, p90 " << f(lat["p90_ms"], 2)
      << " ms, p99 " << f(lat["p99_ms"], 2) << " ms, max " << f(lat["max_ms"], 2) << " ms\n";
  out << "    GetJob             p50 " << f(st["get_job"]["p50_ms"], 2) << " ms, p99 "
      << f(st["get_job"]["p99_ms"], 2) << " ms, max " << f(st["get_job"]["max_ms"], 2) << " ms\n";
  out << "    ListJobs           p50 " << f(st["list_jobs"]["p50_ms"], 2) << " ms, p99 "
      << f(st["list_jobs"]["p99_ms"], 2) << " ms, max " << f(st["list_jobs"]["max_ms"], 2)
      << " ms\n";
  for (const char* method : {"get_job", "list_jobs", "submit"}) {
    const nlohmann::json& b = s["latency_breakdown"][method];
    const nlohmann::json& tail = b["tail_at_or_above_p99"];
    out << "    " << method << " parts (ms)  to handler p50 " << f(b["to_handler"]["p50_ms"], 2)
        << " p99 " << f(b["to_handler"]["p99_ms"], 2) << "; handler p50 "
        << f(b["handler"]["p50_ms"], 2) << " p99 " << f(b["handler"]["p99_ms"], 2) << "; back p50 "
        << f(b["from_handler"]["p50_ms"], 2) << " p99 " << f(b["from_handler"]["p99_ms"], 2)
        << "; slowest 1% (mean): to " << f(tail["to_handler_ms"], 2) << ", handler "
        << f(tail["handler_ms"], 2) << ", back " << f(tail["from_handler_ms"], 2) << "\n";
  }
  out << "  deadline misses      " << st["deadline_misses"] << " (deadline "
      << s["config"]["status_deadline_ms"] << " ms; other errors " << st["errors"] << ")\n";
  out << "  heartbeats           " << hb["sent"] << " (p99 " << f(hb["latency"]["p99_ms"], 2)
      << " ms, max " << f(hb["latency"]["max_ms"], 2) << " ms; " << hb["failed"] << " failed, "
      << hb["reregistrations"] << " re-registrations, " << hb["skipped_in_flight"]
      << " skipped while in flight)\n";
  out << "  coordinator RSS      peak " << f(c["rss_peak_mib"]) << " MiB (VmHWM "
      << f(c["vm_hwm_mib"]) << " MiB), baseline " << f(c["rss_baseline_mib"])
      << " MiB after registration\n";
  out << "  coordinator          threads " << c["threads_baseline"] << " -> peak "
      << c["threads_peak"] << ", CPU " << f(c["cpu_seconds"], 2) << " s ("
      << f(c["cpu_utilisation"], 2) << " cores), exit " << c["exit_code"] << " after "
      << f(c["stop_seconds"], 2) << " s\n";
  out << "  load generator CPU   " << f(s["loadtest_cpu_seconds"], 2) << " s, "
      << s["chunks_served"] << " chunks served\n";
  out << "  fd limit             " << s["fd_limit"] << " (hard " << s["fd_limit_hard"] << ")\n";
  for (const auto& failure : s["failures"])
    out << "  failure: " << failure.get<std::string>() << "\n";
  if (!s["dir"].get<std::string>().empty())
    out << "  files                " << s["dir"].get<std::string>() << "\n";
  std::cout << out.str() << std::flush;
}

}  // namespace

int main(int argc, char** argv) {
  Flags flags;
  flags.coordinator_bin = OwnDirectory() + "/rpgpe-coordinator";
  CLI::App app{
      "rpgpe-loadtest: starts rpgpe-coordinator, simulates many workers in this process, runs "
      "many small jobs and measures how fast status calls are answered meanwhile"};
  app.add_option("--workers", flags.workers,
                 "simulated workers (each dials the coordinator with a session over a connection "
                 "of its own)")
      ->capture_default_str()
      ->check(CLI::Range(1, 30000));
  app.add_option("--jobs", flags.jobs, "concurrent jobs")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  app.add_option("--samples", flags.samples, "N of each job")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  app.add_option("--iterations", flags.iterations, "iterations of each job")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  app.add_option("--test-episodes", flags.test_episodes, "test episodes of each job")
      ->capture_default_str()
      ->check(CLI::Range(0, 100000));
  app.add_option("--status-rate", flags.status_rate,
                 "GetJob/ListJobs calls per second while the jobs run")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 10000.0));
  app.add_option("--status-deadline-ms", flags.status_deadline_ms, "deadline of each status call")
      ->capture_default_str()
      ->check(CLI::Range(int64_t{10}, int64_t{600'000}));
  app.add_option("--max-seconds", flags.max_seconds,
                 "give up (and fail) when the jobs have not all ended this long after start")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 86400.0));
  app.add_option("--output", flags.output, "summary format")
      ->capture_default_str()
      ->check(CLI::IsMember({"text", "json"}));
  app.add_flag("--keep", flags.keep, "keep the temporary directory (job store, coordinator log)");
  app.add_option("--coordinator-bin", flags.coordinator_bin, "the rpgpe-coordinator to start")
      ->capture_default_str()
      ->check(CLI::ExistingFile);
  app.add_option("--heartbeat-interval-ms", flags.heartbeat_interval_ms,
                 "the coordinator's --heartbeat-interval-ms")
      ->capture_default_str()
      ->check(CLI::Range(int64_t{10}, int64_t{600'000}));
  app.add_option("--idle-seconds", flags.idle_seconds,
                 "after registration, measure the coordinator's CPU this long while the workers "
                 "only heartbeat (the sessions' idle cost; 0: skip)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 3600.0));
  app.add_option("--worker-threads", flags.worker_threads,
                 "rollout threads of the simulated workers' shared service (0: one per core)")
      ->capture_default_str()
      ->check(CLI::Range(0, 4096));
  app.add_option("--coordinator-log-level", flags.coordinator_log_level,
                 "the coordinator's --log-level")
      ->capture_default_str()
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error"}));
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);  // prints help or the error naming the flag
    return code == 0 ? kExitOk : kExitUsage;
  }
  // Our own writes to a coordinator that died must not kill us.
  std::signal(SIGPIPE, SIG_IGN);
  return LoadTest(std::move(flags)).Run();
}
