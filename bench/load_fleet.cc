// rpgpe-loadtest's simulated worker fleet (bench/load_fleet.h).
#include "bench/load_fleet.h"

#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <chrono>
#include <utility>

#include "common/environment_fingerprint.h"
#include "common/rollout_backend.h"
#include "proto/convert.h"
#include "worker/chunk_evaluator.h"

namespace rpgpe::loadtest {

// One simulated worker: its session, its write queue, its heartbeat state.
class WorkerFleet::Session
    : public grpc::ClientBidiReactor<v1::WorkerMessage, v1::CoordinatorMessage> {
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
      if (last_answer_ > recent && last_chunk_ > recent) {  // busy: no heartbeat due
        std::lock_guard<std::mutex> fleet_lock(fleet_->mu_);
        ++fleet_->stats_.skipped;
        return;
      }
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

WorkerFleet::WorkerFleet(const std::string& coordinator, int workers, int eval_threads)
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
    auto channel = grpc::CreateCustomChannel(coordinator, grpc::InsecureChannelCredentials(), args);
    sessions_.push_back(std::make_unique<Session>(this, channel, "loadtest-" + std::to_string(w)));
  }
  for (auto& session : sessions_) session->Begin();
  pacer_ = std::thread([this] { Pace(); });
}

WorkerFleet::~WorkerFleet() { Stop(); }

void WorkerFleet::Stop() {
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

LatencySummary WorkerFleet::heartbeat_latency() const { return Summarize(heartbeat_ms_.Values()); }

LatencySummary WorkerFleet::register_latency() const { return Summarize(register_ms_.Values()); }

WorkerFleet::Stats WorkerFleet::stats() const {
  std::lock_guard<std::mutex> lock(mu_);
  return stats_;
}

void WorkerFleet::Enqueue(Session* session, v1::ChunkRequest chunk) {
  std::lock_guard<std::mutex> lock(mu_);
  tasks_.push_back({session, std::move(chunk)});
  cv_.notify_one();
}

void WorkerFleet::Evaluate() {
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
    answer.results = batch.ok() ? rpgpe::EvaluateChunk(&backend, *batch, nullptr)
                                : absl::StatusOr<std::vector<rpgpe::RolloutResult>>(batch.status());
    answer.worker_micros =
        std::chrono::duration_cast<std::chrono::microseconds>(SteadyClock::now() - started).count();
    v1::WorkerMessage out;
    *out.mutable_result() = rpgpe::ChunkResultToProto(answer);
    task.session->Write(std::move(out));
    std::lock_guard<std::mutex> lock(mu_);
    ++stats_.chunks;
  }
}

void WorkerFleet::Pace() {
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

}  // namespace rpgpe::loadtest
