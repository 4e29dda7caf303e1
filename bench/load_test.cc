// rpgpe-loadtest: does the coordinator stay responsive with many workers and
// many jobs?
//
// Starts the real rpgpe-coordinator as a child process (loopback, ephemeral
// port, a fresh job store in a temporary directory) and, in this process,
// simulates --workers rollout workers: ONE grpc::Server hosting the real
// rpgpe::WorkerService, listening on W distinct loopback ports, each port
// registered with the coordinator as its own worker and heartbeated (from a
// few pacer threads with asynchronous calls, NOT_FOUND -> register again) at
// the interval the coordinator asks for. It then submits --jobs concurrent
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
#include <grpcpp/grpcpp.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <climits>
#include <cmath>
#include <condition_variable>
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
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "common/environment_fingerprint.h"
#include "common/rollout_backend.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "server/rpc_timing.h"
#include "service/job.h"
#include "tests/support/process.h"
#include "worker/chunk_evaluator.h"

namespace {

using SteadyClock = std::chrono::steady_clock;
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
  int heartbeat_threads = 2;
  int worker_threads = 0;
  double idle_seconds = 0;  // an idle spell measured after registration (0: none)
  std::string coordinator_log_level = "info";
};

double SecondsSince(SteadyClock::time_point start) {
  return std::chrono::duration<double>(SteadyClock::now() - start).count();
}

double MsBetween(SteadyClock::time_point a, SteadyClock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

int64_t NowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

std::chrono::system_clock::time_point DeadlineIn(int64_t ms) {
  return std::chrono::system_clock::now() + std::chrono::milliseconds(ms);
}

double MiB(int64_t kib) { return static_cast<double>(kib) / 1024.0; }

// The directory this executable is in (from /proc/self/exe).
std::string OwnDirectory() {
  std::error_code error;
  const std::filesystem::path exe = std::filesystem::read_symlink("/proc/self/exe", error);
  if (error) return ".";
  return exe.parent_path().string();
}

// ------------------------------------------------------------------ latencies

struct LatencySummary {
  int64_t count = 0;
  double p50 = 0, p90 = 0, p99 = 0, max = 0;
};

// Nearest-rank percentiles.
LatencySummary Summarize(std::vector<double> values) {
  LatencySummary out;
  out.count = static_cast<int64_t>(values.size());
  if (values.empty()) return out;
  std::sort(values.begin(), values.end());
  auto rank = [&](double p) {
    const auto n = static_cast<double>(values.size());
    size_t index = static_cast<size_t>(std::ceil(p * n));
    index = std::clamp<size_t>(index, 1, values.size());
    return values[index - 1];
  };
  out.p50 = rank(0.50);
  out.p90 = rank(0.90);
  out.p99 = rank(0.99);
  out.max = values.back();
  return out;
}

nlohmann::json ToJson(const LatencySummary& s) {
  return {{"count", s.count},
          {"p50_ms", s.p50},
          {"p90_ms", s.p90},
          {"p99_ms", s.p99},
          {"max_ms", s.max}};
}

// ------------------------------------------------------------- breakdown

// One call's latency split by the coordinator's timing trailer
// (server/rpc_timing.h; one steady clock for both processes of this
// machine): the way to the handler (this process's send, the kernel, the
// coordinator's reading and queueing of the request), the handler, and the
// way back (serializing the reply, both sides' I/O, this process's
// completion). In ms.
struct CallParts {
  double total = 0, to_handler = 0, handler = 0, from_handler = 0;
};

// Asks the coordinator for its timing trailer (before the call starts).
void AskForTiming(grpc::ClientContext* context) {
  context->AddMetadata(rpgpe::kRpcTimingRequestKey, "1");
}

// The parts of a finished call; nullopt when the answer had no trailer (an
// older coordinator, or a call that failed before its handler ran).
std::optional<CallParts> PartsOf(const grpc::ClientContext& context, SteadyClock::time_point sent,
                                 SteadyClock::time_point received) {
  const auto& trailers = context.GetServerTrailingMetadata();
  const auto it = trailers.find(rpgpe::kRpcTimingTrailerKey);
  if (it == trailers.end()) return std::nullopt;
  const std::string value(it->second.data(), it->second.size());
  const size_t comma = value.find(',');
  if (comma == std::string::npos || comma == 0 || comma + 1 == value.size()) return std::nullopt;
  // Two integers and nothing else; anything malformed is no breakdown.
  char* rest = nullptr;
  errno = 0;
  const long long start_ns = std::strtoll(value.c_str(), &rest, 10);
  if (errno != 0 || rest != value.c_str() + comma) return std::nullopt;
  const long long end_ns = std::strtoll(value.c_str() + comma + 1, &rest, 10);
  if (errno != 0 || rest != value.c_str() + value.size() || end_ns < start_ns) return std::nullopt;
  auto ns = [](SteadyClock::time_point t) -> int64_t {
    return std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count();
  };
  // Differences in integer nanoseconds first (the clock's values are too
  // large for a double's 53 bits to keep every nanosecond), then in ms.
  auto ms = [](int64_t nanos) { return static_cast<double>(nanos) / 1e6; };
  CallParts parts;
  parts.total = ms(ns(received) - ns(sent));
  parts.to_handler = ms(static_cast<int64_t>(start_ns) - ns(sent));
  parts.handler = ms(static_cast<int64_t>(end_ns - start_ns));
  parts.from_handler = ms(ns(received) - static_cast<int64_t>(end_ns));
  return parts;
}

// Percentiles of each part, and where the slow tail's time goes: the mean
// of each part over the calls whose total is at least the p99 of totals
// (the p99 of a sum is not the sum of the parts' p99s).
nlohmann::json BreakdownJson(const std::vector<CallParts>& calls) {
  std::vector<double> total, to_handler, handler, from_handler;
  for (const CallParts& c : calls) {
    total.push_back(c.total);
    to_handler.push_back(c.to_handler);
    handler.push_back(c.handler);
    from_handler.push_back(c.from_handler);
  }
  const LatencySummary totals = Summarize(total);
  double tail_n = 0, tail_total = 0, tail_to = 0, tail_handler = 0, tail_from = 0;
  for (const CallParts& c : calls) {
    if (c.total < totals.p99) continue;
    ++tail_n;
    tail_total += c.total;
    tail_to += c.to_handler;
    tail_handler += c.handler;
    tail_from += c.from_handler;
  }
  auto mean = [tail_n](double sum) { return tail_n > 0 ? sum / tail_n : 0.0; };
  return {{"calls", calls.size()},
          {"total", ToJson(totals)},
          {"to_handler", ToJson(Summarize(to_handler))},
          {"handler", ToJson(Summarize(handler))},
          {"from_handler", ToJson(Summarize(from_handler))},
          {"tail_at_or_above_p99",
           {{"calls", tail_n},
            {"total_ms", mean(tail_total)},
            {"to_handler_ms", mean(tail_to)},
            {"handler_ms", mean(tail_handler)},
            {"from_handler_ms", mean(tail_from)}}}};
}

class LatencyLog {
 public:
  void Add(double ms) {
    std::lock_guard<std::mutex> lock(mu_);
    values_.push_back(ms);
  }
  std::vector<double> Values() const {
    std::lock_guard<std::mutex> lock(mu_);
    return values_;
  }

 private:
  mutable std::mutex mu_;
  std::vector<double> values_;
};

// ------------------------------------------------------------------ /proc

struct ProcSample {
  bool ok = false;
  int64_t rss_kib = 0;
  int64_t hwm_kib = 0;
  int64_t threads = 0;
};

ProcSample ReadProcStatus(pid_t pid) {
  ProcSample sample;
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line)) {
    auto value = [&line](const char* key) -> std::optional<int64_t> {
      const size_t n = std::strlen(key);
      if (line.compare(0, n, key) != 0) return std::nullopt;
      return std::strtoll(line.c_str() + n, nullptr, 10);
    };
    if (auto v = value("VmRSS:")) {
      sample.rss_kib = *v;
      sample.ok = true;
    } else if (auto h = value("VmHWM:")) {
      sample.hwm_kib = *h;
    } else if (auto t = value("Threads:")) {
      sample.threads = *t;
    }
  }
  return sample;
}

// User + system CPU seconds of a process (from /proc/<pid>/stat); -1 if unreadable.
double ProcessCpuSeconds(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const size_t paren = text.rfind(')');
  if (paren == std::string::npos) return -1;
  std::istringstream fields(text.substr(paren + 2));
  std::string field;
  // Fields after the command: state(3) ... utime(14) stime(15).
  long long utime = 0, stime = 0;
  for (int index = 3; index <= 15 && fields >> field; ++index) {
    if (index == 14) utime = std::atoll(field.c_str());
    if (index == 15) stime = std::atoll(field.c_str());
  }
  return static_cast<double>(utime + stime) / static_cast<double>(sysconf(_SC_CLK_TCK));
}

double OwnCpuSeconds() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  auto seconds = [](const timeval& t) {
    return static_cast<double>(t.tv_sec) + static_cast<double>(t.tv_usec) / 1e6;
  };
  return seconds(usage.ru_utime) + seconds(usage.ru_stime);
}

// Samples a process's memory and thread count every period until stopped.
class MemorySampler {
 public:
  MemorySampler(pid_t pid, std::chrono::milliseconds period) : pid_(pid), period_(period) {
    thread_ = std::thread([this] { Run(); });
  }
  ~MemorySampler() { Stop(); }

  void Stop() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stopping_ = true;
    }
    cv_.notify_all();
    if (thread_.joinable()) thread_.join();
  }

  int64_t peak_rss_kib() const { return peak_rss_kib_.load(); }
  int64_t hwm_kib() const { return hwm_kib_.load(); }
  int64_t peak_threads() const { return peak_threads_.load(); }
  int64_t samples() const { return samples_.load(); }

 private:
  void Run() {
    std::unique_lock<std::mutex> lock(mu_);
    while (!stopping_) {
      lock.unlock();
      const ProcSample s = ReadProcStatus(pid_);
      if (s.ok) {
        ++samples_;
        peak_rss_kib_ = std::max(peak_rss_kib_.load(), s.rss_kib);
        hwm_kib_ = std::max(hwm_kib_.load(), s.hwm_kib);
        peak_threads_ = std::max(peak_threads_.load(), s.threads);
      }
      lock.lock();
      cv_.wait_for(lock, period_, [this] { return stopping_; });
    }
  }

  const pid_t pid_;
  const std::chrono::milliseconds period_;
  std::mutex mu_;
  std::condition_variable cv_;
  bool stopping_ = false;  // guarded by mu_
  std::atomic<int64_t> peak_rss_kib_{0};
  std::atomic<int64_t> hwm_kib_{0};
  std::atomic<int64_t> peak_threads_{0};
  std::atomic<int64_t> samples_{0};
  std::thread thread_;
};

// ------------------------------------------------------------------ simulated workers

// W simulated workers, each with a worker session of its own (its own
// connection; gRPC's callback client API, so no thread is held per
// worker), as W rpgpe-worker processes would have. The chunks they are
// sent are evaluated for real (ChunkEvaluator over an in-process backend)
// on one shared pool of evaluator threads, and answered on the session that
// got them. A pacer thread heartbeats every session at the interval the
// coordinator asks for, spread evenly, and times each acknowledgement; as
// rpgpe-worker does, a session that carried traffic both ways within the
// interval (an answer sent, a chunk received) skips its heartbeat.
class WorkerFleet {
 public:
  struct Stats {
    int64_t registrations = 0;          // sessions welcomed
    int64_t registration_failures = 0;  // sessions that ended before their welcome
    int64_t reregistrations = 0;        // sessions that ended after it (none expected)
    int64_t heartbeats = 0;
    int64_t heartbeat_failures = 0;  // heartbeats never acknowledged
    int64_t skipped = 0;             // always 0 (kept for the report's shape)
    int64_t chunks = 0;              // chunks answered
    std::string first_error;
  };

  WorkerFleet(const std::string& coordinator, int workers, int eval_threads)
      : eval_threads_(std::max(1, eval_threads)) {
    // Every simulated worker offers lq as a real one does (the coordinator
    // resolves and dispatches jobs against what workers announce).
    absl::StatusOr<std::string> fingerprint = rpgpe::EnvironmentFingerprint("lq");
    rpgpe::EnvironmentInfo lq = *rpgpe::EnvironmentRegistry::Global().Info("lq");
    lq.fingerprint = fingerprint.ok() ? *fingerprint : "";
    lq_descriptor_ = rpgpe::EnvironmentInfoToProto(lq);
    for (int t = 0; t < eval_threads_; ++t) {
      evaluators_.emplace_back([this] { Evaluate(); });
    }
    sessions_.reserve(static_cast<size_t>(workers));
    for (int w = 0; w < workers; ++w) {
      grpc::ChannelArguments args;
      args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);  // a connection of its own
      args.SetInt("rpgpe.loadtest.worker", w);
      auto channel =
          grpc::CreateCustomChannel(coordinator, grpc::InsecureChannelCredentials(), args);
      sessions_.push_back(
          std::make_unique<Session>(this, channel, "loadtest-" + std::to_string(w)));
    }
    for (auto& session : sessions_) session->Begin();
    pacer_ = std::thread([this] { Pace(); });
  }

  ~WorkerFleet() { Stop(); }

  // Stops heartbeating, ends every session and waits for them to close.
  void Stop() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (stopping_) return;
      stopping_ = true;
    }
    cv_.notify_all();
    if (pacer_.joinable()) pacer_.join();
    for (auto& session : sessions_) session->Cancel();
    for (auto& session : sessions_) session->WaitDone();
    for (std::thread& t : evaluators_) t.join();
  }

  int registered() const { return registered_.load(); }
  int64_t interval_ms() const { return interval_ms_.load(); }
  LatencySummary heartbeat_latency() const { return Summarize(heartbeat_ms_.Values()); }
  LatencySummary register_latency() const { return Summarize(register_ms_.Values()); }
  Stats stats() const {
    std::lock_guard<std::mutex> lock(mu_);
    return stats_;
  }

 private:
  class Session : public grpc::ClientBidiReactor<v1::WorkerMessage, v1::CoordinatorMessage> {
   public:
    Session(WorkerFleet* fleet, std::shared_ptr<grpc::Channel> channel, std::string name)
        : fleet_(fleet), stub_(v1::WorkerHub::NewStub(channel)), name_(std::move(name)) {}

    void Begin() {
      stub_->async()->Session(&context_, this);
      v1::WorkerMessage hello;
      hello.mutable_hello()->set_name(name_);
      hello.mutable_hello()->set_threads(1);
      hello.mutable_hello()->set_version("loadtest");
      *hello.mutable_hello()->add_environments() = fleet_->lq_descriptor_;
      hello_sent_ = SteadyClock::now();
      Write(std::move(hello));
      StartRead(&in_);
      StartCall();
    }

    void Write(v1::WorkerMessage message) {
      std::lock_guard<std::mutex> lock(mu_);
      if (done_) return;
      if (message.has_result()) last_answer_ = SteadyClock::now();
      queue_.push_back(std::move(message));
      if (!writing_) {
        writing_ = true;
        current_ = std::move(queue_.front());
        queue_.pop_front();
        StartWrite(&current_);
      }
    }

    void Heartbeat() {
      {
        std::lock_guard<std::mutex> lock(mu_);
        if (!welcomed_ || done_) return;
        const SteadyClock::time_point recent =
            SteadyClock::now() - std::chrono::milliseconds(fleet_->interval_ms());
        if (last_answer_ > recent && last_chunk_ > recent) return;  // busy: no heartbeat due
        if (heartbeat_pending_) {
          std::lock_guard<std::mutex> fleet_lock(fleet_->mu_);
          ++fleet_->stats_.heartbeat_failures;
        }
        heartbeat_pending_ = true;
        heartbeat_sent_ = SteadyClock::now();
      }
      {
        std::lock_guard<std::mutex> fleet_lock(fleet_->mu_);
        ++fleet_->stats_.heartbeats;
      }
      v1::WorkerMessage beat;
      beat.mutable_heartbeat();
      Write(std::move(beat));
    }

    void Cancel() { context_.TryCancel(); }

    void WaitDone() {
      std::unique_lock<std::mutex> lock(mu_);
      done_cv_.wait(lock, [this] { return done_; });
    }

    void OnWriteDone(bool ok) override {
      std::lock_guard<std::mutex> lock(mu_);
      if (!ok || queue_.empty()) {
        writing_ = false;
        return;
      }
      current_ = std::move(queue_.front());
      queue_.pop_front();
      StartWrite(&current_);
    }

    void OnReadDone(bool ok) override {
      if (!ok) return;  // OnDone follows
      if (in_.has_welcome()) {
        {
          std::lock_guard<std::mutex> lock(mu_);
          welcomed_ = true;
        }
        fleet_->register_ms_.Add(MsBetween(hello_sent_, SteadyClock::now()));
        fleet_->interval_ms_.store(std::max<int64_t>(10, in_.welcome().heartbeat_interval_ms()));
        fleet_->registered_.fetch_add(1);
        std::lock_guard<std::mutex> fleet_lock(fleet_->mu_);
        ++fleet_->stats_.registrations;
      } else if (in_.has_heartbeat_ack()) {
        SteadyClock::time_point sent;
        {
          std::lock_guard<std::mutex> lock(mu_);
          heartbeat_pending_ = false;
          sent = heartbeat_sent_;
        }
        fleet_->heartbeat_ms_.Add(MsBetween(sent, SteadyClock::now()));
      } else if (in_.has_chunk()) {
        {
          std::lock_guard<std::mutex> lock(mu_);
          last_chunk_ = SteadyClock::now();
        }
        fleet_->Enqueue(this, std::move(*in_.mutable_chunk()));
      }
      StartRead(&in_);
    }

    void OnDone(const grpc::Status& status) override {
      bool welcomed;
      {
        std::lock_guard<std::mutex> lock(mu_);
        done_ = true;
        welcomed = welcomed_;
      }
      {
        std::lock_guard<std::mutex> fleet_lock(fleet_->mu_);
        if (!fleet_->stopping_) {
          if (welcomed) {
            ++fleet_->stats_.reregistrations;
          } else {
            ++fleet_->stats_.registration_failures;
          }
          if (fleet_->stats_.first_error.empty()) {
            fleet_->stats_.first_error =
                "session: " + std::to_string(status.error_code()) + " " + status.error_message();
          }
        }
      }
      if (welcomed) fleet_->registered_.fetch_sub(1);
      done_cv_.notify_all();
    }

   private:
    WorkerFleet* const fleet_;
    std::unique_ptr<v1::WorkerHub::Stub> stub_;
    const std::string name_;
    grpc::ClientContext context_;
    v1::CoordinatorMessage in_;
    SteadyClock::time_point hello_sent_;
    std::mutex mu_;
    std::condition_variable done_cv_;
    std::deque<v1::WorkerMessage> queue_;  // guarded by mu_
    v1::WorkerMessage current_;            // guarded by mu_ (alive until OnWriteDone)
    bool writing_ = false;                 // guarded by mu_
    bool welcomed_ = false;                // guarded by mu_
    bool done_ = false;                    // guarded by mu_
    bool heartbeat_pending_ = false;       // guarded by mu_
    SteadyClock::time_point last_answer_;  // guarded by mu_: the last result written
    SteadyClock::time_point last_chunk_;   // guarded by mu_: the last chunk read
    SteadyClock::time_point heartbeat_sent_;
  };

  struct Task {
    Session* session;
    v1::ChunkRequest chunk;
  };

  void Enqueue(Session* session, v1::ChunkRequest chunk) {
    std::lock_guard<std::mutex> lock(mu_);
    tasks_.push_back({session, std::move(chunk)});
    cv_.notify_one();
  }

  void Evaluate() {
    rpgpe::InProcessBackend backend(1);
    while (true) {
      Task task;
      {
        std::unique_lock<std::mutex> lock(mu_);
        cv_.wait(lock, [this] { return stopping_ || !tasks_.empty(); });
        if (tasks_.empty()) return;
        task = std::move(tasks_.front());
        tasks_.pop_front();
      }
      // ChunkResult.worker_micros: the chunk's time here, from taking it off
      // the queue to its answer. rpgpe-worker counts from reading the
      // request, so its wait for a free chunk thread too; this queue is
      // shared by every simulated worker (one process simulating them all),
      // so its wait is the fleet's, not one worker's, and is left out.
      const auto started = SteadyClock::now();
      rpgpe::ChunkAnswer answer;
      answer.chunk_id = task.chunk.chunk_id();
      absl::StatusOr<rpgpe::ChunkBinding> binding =
          rpgpe::ChunkBindingFromProto(task.chunk.binding());
      if (binding.ok()) answer.binding = *binding;
      absl::StatusOr<rpgpe::OwnedRolloutBatch> batch = rpgpe::ChunkRequestFromProto(task.chunk);
      answer.results = batch.ok()
                           ? rpgpe::EvaluateChunk(&backend, *batch, nullptr)
                           : absl::StatusOr<std::vector<rpgpe::RolloutResult>>(batch.status());
      answer.worker_micros =
          std::chrono::duration_cast<std::chrono::microseconds>(SteadyClock::now() - started)
              .count();
      v1::WorkerMessage out;
      *out.mutable_result() = rpgpe::ChunkResultToProto(answer);
      task.session->Write(std::move(out));
      std::lock_guard<std::mutex> lock(mu_);
      ++stats_.chunks;
    }
  }

  // Heartbeats every session once per interval, spread evenly over it.
  void Pace() {
    SteadyClock::time_point round = SteadyClock::now();
    while (true) {
      const int64_t interval = interval_ms_.load() > 0 ? interval_ms_.load() : 1000;
      const auto period = std::chrono::microseconds(interval * 1000);
      for (size_t k = 0; k < sessions_.size(); ++k) {
        const auto due =
            round + period * static_cast<int64_t>(k) / static_cast<int64_t>(sessions_.size());
        {
          std::unique_lock<std::mutex> lock(mu_);
          if (cv_.wait_until(lock, due, [this] { return stopping_; })) return;
        }
        sessions_[k]->Heartbeat();
      }
      round += period;
      if (round + period < SteadyClock::now()) round = SteadyClock::now();
    }
  }

  const int eval_threads_;
  rpgpe::v1::EnvironmentDescriptor lq_descriptor_;  // what each simulated worker announces
  std::vector<std::unique_ptr<Session>> sessions_;
  std::vector<std::thread> evaluators_;
  std::thread pacer_;
  std::atomic<int> registered_{0};
  std::atomic<int64_t> interval_ms_{0};
  LatencyLog heartbeat_ms_;
  LatencyLog register_ms_;

  mutable std::mutex mu_;
  std::condition_variable cv_;
  bool stopping_ = false;   // guarded by mu_
  std::deque<Task> tasks_;  // guarded by mu_
  Stats stats_;             // guarded by mu_
};

// ------------------------------------------------------------------ status client

// GetJob on a random submitted job and ListJobs, alternately, at a steady
// rate from one thread, each with a deadline. Open loop: calls are started
// asynchronously on schedule, so a slow answer does not delay (and hide) the
// calls after it.
class StatusProber {
 public:
  StatusProber(const std::string& coordinator, double rate_per_s, int64_t deadline_ms)
      : deadline_ms_(deadline_ms),
        period_(std::chrono::duration_cast<SteadyClock::duration>(
            std::chrono::duration<double>(1.0 / rate_per_s))) {
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
    args.SetInt("rpgpe.loadtest.prober", 1);
    stub_ = v1::Coordinator::NewStub(
        grpc::CreateCustomChannel(coordinator, grpc::InsecureChannelCredentials(), args));
    start_ = SteadyClock::now();
    thread_ = std::thread([this] { Run(); });
  }
  ~StatusProber() { Stop(); }

  void AddJob(const std::string& id) {
    std::lock_guard<std::mutex> lock(mu_);
    job_ids_.push_back(id);
  }

  // Stops issuing calls and waits for those in flight (each has a deadline).
  void Stop() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (stopping_) return;
      stopping_ = true;
      stop_time_ = SteadyClock::now();
    }
    cv_.notify_all();
    thread_.join();
    std::unique_lock<std::mutex> lock(mu_);
    cv_.wait(lock, [this] { return in_flight_ == 0; });
  }

  struct Result {
    int64_t calls = 0;
    int64_t deadline_misses = 0;
    int64_t errors = 0;  // other non-OK answers
    int64_t max_in_flight = 0;
    std::string first_error;
    double seconds = 0;
    LatencySummary all, get_job, list_jobs;
    std::vector<CallParts> get_job_parts, list_jobs_parts;
  };
  Result result() const {
    std::lock_guard<std::mutex> lock(mu_);
    Result r;
    r.calls = calls_;
    r.deadline_misses = misses_;
    r.errors = errors_;
    r.max_in_flight = max_in_flight_;
    r.first_error = first_error_;
    r.seconds = MsBetween(start_, stopping_ ? stop_time_ : SteadyClock::now()) / 1000.0;
    std::vector<double> all = get_job_ms_;
    all.insert(all.end(), list_jobs_ms_.begin(), list_jobs_ms_.end());
    r.all = Summarize(all);
    r.get_job = Summarize(get_job_ms_);
    r.list_jobs = Summarize(list_jobs_ms_);
    r.get_job_parts = get_job_parts_;
    r.list_jobs_parts = list_jobs_parts_;
    return r;
  }
  // Snapshot for progress lines: answered calls, deadline misses.
  std::pair<int64_t, int64_t> calls_and_misses() const {
    std::lock_guard<std::mutex> lock(mu_);
    return {calls_, misses_};
  }

 private:
  struct Call {
    grpc::ClientContext context;
    std::string job_id;  // empty: ListJobs
    v1::GetJobRequest get_request;
    v1::Job job;
    v1::ListJobsResponse list;
    SteadyClock::time_point start;
  };

  void Run() {
    std::mt19937_64 random(12345);
    SteadyClock::time_point next = SteadyClock::now();
    int64_t n = 0;
    while (true) {
      auto* call = new Call;
      {
        std::unique_lock<std::mutex> lock(mu_);
        if (cv_.wait_until(lock, next, [this] { return stopping_; })) {
          delete call;
          return;
        }
        if (n % 2 == 0 && !job_ids_.empty()) {
          call->job_id =
              job_ids_[std::uniform_int_distribution<size_t>(0, job_ids_.size() - 1)(random)];
        }
        max_in_flight_ = std::max<int64_t>(max_in_flight_, ++in_flight_);
      }
      ++n;
      call->context.set_deadline(DeadlineIn(deadline_ms_));
      AskForTiming(&call->context);
      call->start = SteadyClock::now();
      auto done = [this, call](grpc::Status status) { Finish(call, status); };
      if (!call->job_id.empty()) {
        call->get_request.set_job_id(call->job_id);
        stub_->async()->GetJob(&call->context, &call->get_request, &call->job, done);
      } else {
        stub_->async()->ListJobs(&call->context, &list_request_, &call->list, done);
      }
      next += period_;
      // Only if this thread itself was held up: do not burst to catch up.
      if (next < SteadyClock::now() - std::chrono::seconds(1)) next = SteadyClock::now();
    }
  }

  void Finish(Call* call, const grpc::Status& status) {
    const SteadyClock::time_point received = SteadyClock::now();
    const double ms = MsBetween(call->start, received);
    const std::optional<CallParts> parts =
        status.ok() ? PartsOf(call->context, call->start, received) : std::nullopt;
    std::lock_guard<std::mutex> lock(mu_);
    ++calls_;
    (call->job_id.empty() ? list_jobs_ms_ : get_job_ms_).push_back(ms);
    if (parts.has_value())
      (call->job_id.empty() ? list_jobs_parts_ : get_job_parts_).push_back(*parts);
    if (status.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED) {
      ++misses_;
    } else if (!status.ok()) {
      ++errors_;
    }
    if (!status.ok() && first_error_.empty()) {
      first_error_ = (call->job_id.empty() ? std::string("ListJobs") : "GetJob " + call->job_id) +
                     ": " + std::to_string(status.error_code()) + " " + status.error_message();
    }
    delete call;
    if (--in_flight_ == 0) cv_.notify_all();
  }

  const int64_t deadline_ms_;
  const SteadyClock::duration period_;
  const v1::ListJobsRequest list_request_;
  std::unique_ptr<v1::Coordinator::Stub> stub_;
  SteadyClock::time_point start_;

  mutable std::mutex mu_;
  std::condition_variable cv_;
  bool stopping_ = false;              // guarded by mu_
  SteadyClock::time_point stop_time_;  // guarded by mu_
  std::vector<std::string> job_ids_;   // guarded by mu_
  int64_t in_flight_ = 0, max_in_flight_ = 0;
  int64_t calls_ = 0, misses_ = 0, errors_ = 0;
  std::string first_error_;
  std::vector<double> get_job_ms_, list_jobs_ms_;
  std::vector<CallParts> get_job_parts_, list_jobs_parts_;  // answered with a trailer
  std::thread thread_;
};

// ------------------------------------------------------------------ helpers

struct FdLimit {
  int64_t soft = 0;
  int64_t hard = 0;
};

// Raises RLIMIT_NOFILE's soft limit to the hard limit (children inherit it).
FdLimit RaiseFdLimit() {
  rlimit limit{};
  getrlimit(RLIMIT_NOFILE, &limit);
  rlim_t target = limit.rlim_max;
  if (target == RLIM_INFINITY) {
    // The kernel refuses an infinite NOFILE limit; fs.nr_open is the ceiling.
    int64_t nr_open = 1 << 20;
    std::ifstream("/proc/sys/fs/nr_open") >> nr_open;
    target = static_cast<rlim_t>(nr_open);
  }
  if (limit.rlim_cur < target) {
    rlimit raised = limit;
    raised.rlim_cur = target;
    if (setrlimit(RLIMIT_NOFILE, &raised) != 0) {
      std::fprintf(stderr, "loadtest: cannot raise the fd limit to %llu: %s\n",
                   static_cast<unsigned long long>(target), std::strerror(errno));
    }
  }
  getrlimit(RLIMIT_NOFILE, &limit);
  auto value = [](rlim_t v) { return v == RLIM_INFINITY ? int64_t{-1} : static_cast<int64_t>(v); };
  return {value(limit.rlim_cur), value(limit.rlim_max)};
}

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

// ------------------------------------------------------------------ the run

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
  int Main();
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
  const FdLimit fd_limit = RaiseFdLimit();
  // This process: one listening and one accepted socket per worker, plus
  // gRPC's own; the coordinator: one connection per worker.
  const int64_t fds_needed = 2 * static_cast<int64_t>(flags_.workers) + 256;
  Log("fd limit " + std::to_string(fd_limit.soft) + " (hard " + std::to_string(fd_limit.hard) +
      "), about " + std::to_string(fds_needed) + " needed");
  if (fd_limit.soft >= 0 && fd_limit.soft < fds_needed) {
    std::fprintf(stderr,
                 "--workers: %d workers need about %lld file descriptors, but the limit is %lld "
                 "(raise the hard limit: ulimit -Hn)\n",
                 flags_.workers, static_cast<long long>(fds_needed),
                 static_cast<long long>(fd_limit.soft));
    return kExitUsage;
  }

  dir_ = MakeTempDir();
  if (dir_.empty())
    return Fail(std::string("cannot create a temporary directory: ") + std::strerror(errno));
  const std::string log_path = dir_ + "/coordinator.log";
  const std::string port_file = dir_ + "/coordinator.port";

  // 1. The coordinator.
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
  std::unique_ptr<ChildProcess> coordinator = ChildProcess::Start(argv, log_path);
  if (!coordinator) return Fail("cannot start " + flags_.coordinator_bin);
  const pid_t coordinator_pid = coordinator->pid();
  const int port = WaitForPortFile(port_file, coordinator.get(), 30);
  if (port <= 0) {
    return Fail("the coordinator did not start serving; its log:\n" + TailOfFile(log_path, 20));
  }
  const std::string address = "127.0.0.1:" + std::to_string(port);
  Log("coordinator pid " + std::to_string(coordinator_pid) + " on " + address + " (log " +
      log_path + ")");
  MemorySampler memory(coordinator_pid, std::chrono::milliseconds(100));

  // 2. W simulated workers, each dialling the coordinator with a session.
  int worker_threads = flags_.worker_threads;
  if (worker_threads <= 0)
    worker_threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  auto stub =
      v1::Coordinator::NewStub(grpc::CreateChannel(address, grpc::InsecureChannelCredentials()));
  auto list_workers = [&stub]() -> int {
    grpc::ClientContext context;
    context.set_deadline(DeadlineIn(5000));
    v1::ListWorkersResponse response;
    if (!stub->ListWorkers(&context, v1::ListWorkersRequest(), &response).ok()) return -1;
    return response.workers_size();
  };
  const SteadyClock::time_point register_start = SteadyClock::now();
  WorkerFleet fleet(address, flags_.workers, worker_threads);
  int listed = 0;
  while (true) {
    if (fleet.registered() == flags_.workers) {
      listed = list_workers();
      if (listed == flags_.workers) break;
    }
    if (TimedOut() || SecondsSince(register_start) > 60) {
      return Fail("only " + std::to_string(fleet.registered()) + " of " +
                  std::to_string(flags_.workers) + " workers registered (coordinator lists " +
                  std::to_string(listed) + "); first error: " + fleet.stats().first_error);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  const double registration_seconds = SecondsSince(register_start);
  Log(std::to_string(listed) + " workers registered in " + std::to_string(registration_seconds) +
      " s; heartbeat every " + std::to_string(fleet.interval_ms()) + " ms from " +
      "one pacer thread; " + std::to_string(worker_threads) + " evaluator threads");

  // Baseline: a full heartbeat round after registration, before any job.
  std::this_thread::sleep_for(
      std::chrono::milliseconds(std::max<int64_t>(1000, fleet.interval_ms())));
  const ProcSample baseline = ReadProcStatus(coordinator_pid);
  const int workers_at_baseline = list_workers();
  // The idle cost of the sessions: the coordinator's CPU while every worker
  // only heartbeats.
  double idle_cpu = 0, idle_wall = 0;
  int64_t idle_heartbeats = 0;
  if (flags_.idle_seconds > 0) {
    const double cpu0 = ProcessCpuSeconds(coordinator_pid);
    const int64_t beats0 = fleet.stats().heartbeats;
    const SteadyClock::time_point idle_start = SteadyClock::now();
    std::this_thread::sleep_for(std::chrono::duration<double>(flags_.idle_seconds));
    idle_wall = SecondsSince(idle_start);
    idle_cpu = ProcessCpuSeconds(coordinator_pid) - cpu0;
    idle_heartbeats = fleet.stats().heartbeats - beats0;
    Log("idle: coordinator CPU " + std::to_string(idle_cpu) + " s in " + std::to_string(idle_wall) +
        " s for " + std::to_string(idle_heartbeats) + " heartbeats");
  }
  Log("baseline: coordinator RSS " + std::to_string(MiB(baseline.rss_kib)) + " MiB, " +
      std::to_string(baseline.threads) + " threads, " + std::to_string(workers_at_baseline) +
      " workers listed");

  // 4. Jobs, with the status prober running throughout.
  const double coordinator_cpu_before = ProcessCpuSeconds(coordinator_pid);
  const double own_cpu_before = OwnCpuSeconds();
  StatusProber prober(address, flags_.status_rate, flags_.status_deadline_ms);
  const SteadyClock::time_point jobs_start = SteadyClock::now();
  const int64_t jobs_start_unix_ms = NowUnixMs();
  std::vector<std::string> job_ids;
  std::vector<double> submit_ms;
  std::vector<CallParts> submit_parts;
  int64_t submit_errors = 0;
  std::string first_submit_error;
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
    submit_ms.push_back(MsBetween(t, received));
    if (status.ok()) {
      if (std::optional<CallParts> parts = PartsOf(context, t, received)) {
        submit_parts.push_back(*parts);
      }
    }
    if (!status.ok()) {
      ++submit_errors;
      if (first_submit_error.empty()) {
        first_submit_error = std::to_string(status.error_code()) + " " + status.error_message();
      }
      continue;
    }
    job_ids.push_back(response.job_id());
    prober.AddJob(response.job_id());
  }
  const double submit_seconds = SecondsSince(jobs_start);
  Log("submitted " + std::to_string(job_ids.size()) + " jobs in " + std::to_string(submit_seconds) +
      " s" +
      (submit_errors > 0
           ? " (" + std::to_string(submit_errors) + " failed: " + first_submit_error + ")"
           : ""));

  // Wait until every job is final (or the time is up), watching through a
  // connection of its own (these polls are not part of the measured calls).
  bool all_final = false;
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
        all_final = true;
        break;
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
  const double jobs_phase_seconds = SecondsSince(jobs_start);
  prober.Stop();
  const double coordinator_cpu = ProcessCpuSeconds(coordinator_pid) - coordinator_cpu_before;
  const double own_cpu = OwnCpuSeconds() - own_cpu_before;
  const int workers_at_end = list_workers();

  // 5. Per-job outcome (one ListJobs) and, when all ended, timing (GetJob
  // each); after the measured window.
  Log("status calls stopped; reading the outcome of every job");
  int succeeded = 0, failed = 0;
  int unfinished = static_cast<int>(job_ids.size());
  std::string first_job_error;
  {
    grpc::ClientContext context;
    context.set_deadline(DeadlineIn(10000));
    v1::ListJobsResponse response;
    const grpc::Status listed_jobs = stub->ListJobs(&context, v1::ListJobsRequest(), &response);
    if (listed_jobs.ok()) {
      unfinished = 0;
      for (const v1::JobSummary& job : response.jobs()) {
        if (job.state() == v1::JOB_STATE_SUCCEEDED) {
          ++succeeded;
        } else if (IsFinal(job.state())) {
          ++failed;
          if (first_job_error.empty()) {
            first_job_error = job.id() + " " + StateName(job.state()) + ": " + job.error();
          }
        } else {
          ++unfinished;
        }
      }
    } else {
      Log("cannot list the jobs: " + listed_jobs.error_message());
    }
  }
  int64_t last_update_unix_ms = jobs_start_unix_ms;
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
  const double wall_seconds =
      all_final ? static_cast<double>(last_update_unix_ms - jobs_start_unix_ms) / 1000.0
                : jobs_phase_seconds;
  const LatencySummary job_time = Summarize(job_seconds);

  // 6. Shut down: the workers' sessions, then the coordinator (SIGTERM).
  const ProcSample before_stop = ReadProcStatus(coordinator_pid);
  memory.Stop();
  Log("stopping heartbeats");
  fleet.Stop();  // first, so that the heartbeat counts hold no shutdown noise
  Log("stopping the coordinator (SIGTERM)");
  bool killed = false;
  const SteadyClock::time_point stop_start = SteadyClock::now();
  const int coordinator_exit = StopChild(coordinator.get(), 30, &killed);
  const double coordinator_stop_seconds = SecondsSince(stop_start);
  Log("coordinator exited with " + std::to_string(coordinator_exit));

  // 7. Summary.
  const StatusProber::Result status = prober.result();
  const WorkerFleet::Stats hb = fleet.stats();
  std::vector<std::string> failures;
  if (succeeded != flags_.jobs) {
    failures.push_back(std::to_string(flags_.jobs - succeeded) + " of " +
                       std::to_string(flags_.jobs) + " jobs did not succeed" +
                       (first_job_error.empty() ? "" : " (" + first_job_error + ")"));
  }
  if (status.deadline_misses > 0) {
    failures.push_back(std::to_string(status.deadline_misses) + " status calls missed their " +
                       std::to_string(flags_.status_deadline_ms) + " ms deadline");
  }
  if (status.errors > 0) {
    failures.push_back(std::to_string(status.errors) + " status calls failed (" +
                       status.first_error + ")");
  }
  if (coordinator_exit != 0) {
    failures.push_back("the coordinator exited with " + std::to_string(coordinator_exit) +
                       (killed ? " (SIGKILLed after 30 s)" : ""));
  }

  const double peak_rss_kib =
      static_cast<double>(std::max<int64_t>(memory.peak_rss_kib(), before_stop.rss_kib));
  nlohmann::json summary = {
      {"ok", failures.empty()},
      {"failures", failures},
      {"config",
       {{"workers", flags_.workers},
        {"jobs", flags_.jobs},
        {"env", "lq"},
        {"samples", flags_.samples},
        {"iterations", flags_.iterations},
        {"test_episodes", flags_.test_episodes},
        {"status_rate_per_s", flags_.status_rate},
        {"status_deadline_ms", flags_.status_deadline_ms},
        {"heartbeat_interval_ms", fleet.interval_ms()},
        {"heartbeat_threads", 1},
        {"worker_rollout_threads", worker_threads},
        {"hardware_threads", std::thread::hardware_concurrency()},
        {"max_seconds", flags_.max_seconds}}},
      {"fd_limit", fd_limit.soft},
      {"fd_limit_hard", fd_limit.hard},
      {"workers_registered", workers_at_baseline},
      {"workers_at_end", workers_at_end},
      {"registration_seconds", registration_seconds},
      {"jobs",
       {{"submitted", job_ids.size()},
        {"succeeded", succeeded},
        {"failed", failed},
        {"unfinished", unfinished},
        {"submit_seconds", submit_seconds},
        {"submit_latency", ToJson(Summarize(submit_ms))},
        {"job_seconds", {{"p50", job_time.p50}, {"p90", job_time.p90}, {"max", job_time.max}}}}},
      {"wall_seconds", wall_seconds},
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
        {"submit", BreakdownJson(submit_parts)}}},
      {"heartbeats",
       {{"sent", hb.heartbeats},
        {"failed", hb.heartbeat_failures},
        {"reregistrations", hb.reregistrations},
        {"skipped_in_flight", hb.skipped},
        {"registrations", hb.registrations},
        {"registration_failures", hb.registration_failures},
        {"first_error", hb.first_error},
        {"latency", ToJson(fleet.heartbeat_latency())},
        {"register_latency", ToJson(fleet.register_latency())}}},
      {"chunks_served", hb.chunks},
      {"coordinator",
       {{"rss_baseline_mib", MiB(baseline.rss_kib)},
        {"rss_peak_mib", peak_rss_kib / 1024.0},
        {"vm_hwm_mib", MiB(std::max(memory.hwm_kib(), before_stop.hwm_kib))},
        {"threads_baseline", baseline.threads},
        {"threads_peak", memory.peak_threads()},
        {"memory_samples", memory.samples()},
        {"cpu_seconds", coordinator_cpu},
        {"cpu_utilisation", jobs_phase_seconds > 0 ? coordinator_cpu / jobs_phase_seconds : 0.0},
        {"exit_code", coordinator_exit},
        {"stop_seconds", coordinator_stop_seconds}}},
      {"loadtest_cpu_seconds", own_cpu},
      {"idle",
       {{"seconds", idle_wall},
        {"coordinator_cpu_seconds", idle_cpu},
        {"heartbeats", idle_heartbeats},
        {"cpu_us_per_session_second",
         idle_wall > 0 ? idle_cpu * 1e6 / (idle_wall * flags_.workers) : 0.0},
        {"cpu_us_per_heartbeat", idle_heartbeats > 0 ? idle_cpu * 1e6 / idle_heartbeats : 0.0}}},
      {"dir", flags_.keep || !failures.empty() ? dir_ : ""},
  };
  PrintSummary(summary);
  return failures.empty() ? kExitOk : kExitFailed;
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
  app.add_option("--workers", flags.workers, "simulated workers (one loopback port each)")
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
  app.add_option("--heartbeat-threads", flags.heartbeat_threads,
                 "threads pacing the simulated workers' heartbeats")
      ->capture_default_str()
      ->check(CLI::Range(1, 64));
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
