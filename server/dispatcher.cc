#include "server/dispatcher.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "server/batch_evaluation.h"

namespace rpgpe {

// ------------------------------------------------------------ Dispatcher

Dispatcher::Dispatcher(WorkerRegistry* registry, WorkerClient* client, Clock* clock,
                       DispatcherOptions options)
    : registry_(registry), client_(client), clock_(clock), options_(options) {}

Dispatcher::~Dispatcher() = default;

absl::StatusOr<std::vector<RolloutResult>> Dispatcher::Evaluate(
    const RolloutBatch& batch, const std::string& job_id, const std::atomic<bool>* cancelled,
    const std::function<void(bool waiting)>& on_waiting) {
  if (batch.end < batch.begin) return absl::InvalidArgumentError("batch: end must be >= begin");
  if (batch.end == batch.begin) return std::vector<RolloutResult>();
  BatchEvaluation evaluation(this, batch, job_id);
  return evaluation.Run(cancelled, on_waiting);
}

void Dispatcher::NotifyChange() {
  absl::MutexLock lock(&mu_);
  for (BatchEvaluation* evaluation : evaluations_) evaluation->Wake();
}

void Dispatcher::AddEvaluation(BatchEvaluation* evaluation) {
  absl::MutexLock lock(&mu_);
  evaluations_.insert(evaluation);
}

void Dispatcher::RemoveEvaluation(BatchEvaluation* evaluation) {
  absl::MutexLock lock(&mu_);
  evaluations_.erase(evaluation);
}

DispatchStats Dispatcher::stats() const {
  absl::MutexLock lock(&mu_);
  return stats_;
}

void Dispatcher::CountAttempt(bool retry, bool hedge) {
  absl::MutexLock lock(&mu_);
  ++stats_.attempts;
  if (retry) ++stats_.retries;
  if (hedge) ++stats_.hedges;
}

std::optional<WorkerEntry> Dispatcher::ReserveSlot(const std::string& avoid) {
  std::vector<WorkerEntry> workers = registry_->List();
  absl::MutexLock lock(&mu_);
  const WorkerEntry* best = nullptr;
  int best_load = std::numeric_limits<int>::max();
  for (const WorkerEntry& w : workers) {
    if (w.id == avoid) continue;
    auto it = in_flight_.find(w.id);  // find: idle workers stay out of the map
    const int load = it == in_flight_.end() ? 0 : it->second;
    if (load >= options_.max_in_flight_per_worker) continue;
    if (load < best_load) {
      best = &w;
      best_load = load;
      if (load == 0) break;  // nothing beats an idle worker
    }
  }
  if (best == nullptr) return std::nullopt;
  ++in_flight_[best->id];
  return *best;
}

void Dispatcher::ReleaseSlot(const std::string& worker_id) {
  absl::MutexLock lock(&mu_);
  auto it = in_flight_.find(worker_id);
  if (it == in_flight_.end()) return;
  if (--it->second <= 0) in_flight_.erase(it);
}

int64_t Dispatcher::ChunkCount(const std::string& job_id, int64_t total, int64_t workers) {
  // Enough chunks to balance the load (chunks_per_worker per worker), but
  // when the job's rollouts are cheap, only as many as keep each chunk at
  // least min_chunk_ms of work, so the per-attempt overhead stays small;
  // never fewer than one per worker (nor more than one per sample).
  const int64_t balance = std::max<int64_t>(1, workers * options_.chunks_per_worker);
  int64_t count = balance;
  if (options_.min_chunk_ms > 0) {
    absl::MutexLock lock(&mu_);
    auto it = rollout_cost_ms_.find(job_id);
    if (it != rollout_cost_ms_.end()) {
      const double work_ms = it->second * static_cast<double>(total);
      const auto by_overhead = static_cast<int64_t>(work_ms / options_.min_chunk_ms);
      count = std::clamp<int64_t>(by_overhead, std::min(workers, balance), balance);
    }
  }
  return std::clamp<int64_t>(count, 1, total);
}

void Dispatcher::RecordChunkCost(const std::string& job_id, int64_t took_ms, int64_t samples) {
  if (samples <= 0) return;
  // Wall time per rollout of an attempt (round trip included), smoothed.
  const double cost = static_cast<double>(std::max<int64_t>(took_ms, 0)) / samples;
  absl::MutexLock lock(&mu_);
  auto [it, inserted] = rollout_cost_ms_.try_emplace(job_id, cost);
  if (!inserted) it->second = 0.7 * it->second + 0.3 * cost;
}

void Dispatcher::ForgetJob(const std::string& job_id) {
  absl::MutexLock lock(&mu_);
  rollout_cost_ms_.erase(job_id);
}

RolloutBackendFactory NewDispatcherBackendFactory(Dispatcher* dispatcher) {
  return [dispatcher](const JobRunContext& context) -> std::unique_ptr<RolloutBackend> {
    return std::make_unique<DispatcherBackend>(dispatcher, context);
  };
}

// ------------------------------------------------------------ BatchEvaluation

namespace {

// Checks a worker's answer for a chunk: one finite result per index.
absl::Status CheckResults(const std::vector<RolloutResult>& results,
                          const BatchEvaluation::Chunk& chunk) {
  const int64_t expected = chunk.end - chunk.begin;
  if (static_cast<int64_t>(results.size()) != expected) {
    return absl::DataLossError(
        absl::StrCat("returned ", results.size(), " results for ", expected, " samples"));
  }
  for (size_t i = 0; i < results.size(); ++i) {
    if (!std::isfinite(results[i].ret) || results[i].steps < 0) {
      return absl::DataLossError(absl::StrCat("returned a non-finite return (", results[i].ret,
                                              ") for sample ", chunk.begin + i));
    }
  }
  return absl::OkStatus();
}

}  // namespace

BatchEvaluation::BatchEvaluation(Dispatcher* dispatcher, const RolloutBatch& batch,
                                 std::string job_id)
    : dispatcher_(dispatcher),
      batch_(batch),
      job_id_(std::move(job_id)),
      results_(batch.end - batch.begin) {
  dispatcher_->AddEvaluation(this);
}

BatchEvaluation::~BatchEvaluation() { dispatcher_->RemoveEvaluation(this); }

void BatchEvaluation::Wake() {
  absl::MutexLock lock(&mailbox_->mu);
  mailbox_->woken = true;
}

void BatchEvaluation::WaitForEvent() {
  Mailbox& box = *mailbox_;
  absl::MutexLock lock(&box.mu);
  auto ready = [&box]()
                   ABSL_EXCLUSIVE_LOCKS_REQUIRED(box.mu) { return !box.done.empty() || box.woken; };
  box.mu.AwaitWithTimeout(absl::Condition(&ready),
                          absl::Milliseconds(dispatcher_->options_.poll_ms));
}

void BatchEvaluation::StartAttempt(int chunk_index, const WorkerEntry& worker, bool hedge) {
  Chunk& chunk = chunks_[chunk_index];
  const int attempt_index = static_cast<int>(attempts_.size());
  attempts_.emplace_back();
  Attempt& attempt = attempts_.back();
  attempt.chunk = chunk_index;
  attempt.worker_id = worker.id;
  attempt.worker_name = worker.address.empty() ? worker.name : worker.address;
  attempt.started_ms = dispatcher_->clock_->MonotonicMs();
  if (chunk.running == 0) chunk.started_ms = attempt.started_ms;
  ++chunk.running;
  ++running_;
  dispatcher_->CountAttempt(/*retry=*/chunk.failures > 0 && !hedge, hedge);
  RolloutBatch sub = batch_;
  sub.begin = chunk.begin;
  sub.end = chunk.end;
  std::shared_ptr<Mailbox> box = mailbox_;
  std::unique_ptr<PendingChunk> call = dispatcher_->client_->Send(
      worker, job_id_, sub, dispatcher_->options_.attempt_timeout_ms,
      [box, attempt_index](absl::StatusOr<std::vector<RolloutResult>> results) {
        absl::MutexLock lock(&box->mu);
        box->done.push_back({attempt_index, std::move(results)});
      });
  attempts_[attempt_index].call = std::move(call);
}

void BatchEvaluation::CancelAttempt(Attempt& attempt) {
  if (attempt.finished || attempt.abandoned) return;
  attempt.abandoned = true;
  if (attempt.call) attempt.call->Cancel();
}

void BatchEvaluation::CancelAll() {
  for (Attempt& attempt : attempts_) CancelAttempt(attempt);
}

void BatchEvaluation::Fail(absl::Status status) {
  if (failure_.ok()) failure_ = std::move(status);
  CancelAll();
}

int BatchEvaluation::DrainCompletions() {
  std::deque<Completion> done;
  {
    absl::MutexLock lock(&mailbox_->mu);
    done.swap(mailbox_->done);
    mailbox_->woken = false;
  }
  for (Completion& completion : done) Apply(completion);
  return static_cast<int>(done.size());
}

void BatchEvaluation::Apply(Completion& completion) {
  Attempt& attempt = attempts_[completion.attempt];
  attempt.finished = true;
  attempt.call.reset();
  dispatcher_->ReleaseSlot(attempt.worker_id);
  --running_;
  Chunk& chunk = chunks_[attempt.chunk];
  --chunk.running;
  if (chunk.done || !failure_.ok()) return;  // a hedge that lost, or we are failing
  absl::Status status = completion.results.ok() ? CheckResults(*completion.results, chunk)
                                                : completion.results.status();
  if (status.ok()) {
    std::copy(completion.results->begin(), completion.results->end(),
              results_.begin() + (chunk.begin - batch_.begin));
    chunk.done = true;
    ++chunks_done_;
    const int64_t took_ms = dispatcher_->clock_->MonotonicMs() - attempt.started_ms;
    durations_ms_.push_back(took_ms);
    dispatcher_->RecordChunkCost(job_id_, took_ms, chunk.end - chunk.begin);
    dispatcher_->registry_->RecordChunk(attempt.worker_id, true, chunk.end - chunk.begin);
    for (Attempt& other : attempts_) {
      if (other.chunk == attempt.chunk) CancelAttempt(other);
    }
    return;
  }
  if (status.code() == absl::StatusCode::kFailedPrecondition) {
    // The environment itself failed (e.g. a non-finite reward): the same on
    // every worker, so the batch fails.
    Fail(status);
    return;
  }
  if (attempt.abandoned) return;  // we cancelled it; SendChunks sends the chunk again
  OnAttemptFailed(attempt, status);
}

void BatchEvaluation::OnAttemptFailed(Attempt& attempt, const absl::Status& status) {
  Chunk& chunk = chunks_[attempt.chunk];
  dispatcher_->registry_->RecordChunk(attempt.worker_id, false, 0);
  ++chunk.failures;
  chunk.last_error = absl::StrCat(attempt.worker_name, ": ", status.ToString());
  spdlog::warn("job {}: samples [{}, {}) of iteration {} failed on worker {} ({}); retrying",
               job_id_, chunk.begin, chunk.end, batch_.iteration, attempt.worker_id,
               status.ToString());
  dispatcher_->registry_->Remove(attempt.worker_id,
                                 absl::StrCat("attempt failed: ", status.ToString()));
  if (chunk.failures >= dispatcher_->options_.max_attempts) {
    Fail(absl::UnavailableError(
        absl::StrCat("samples [", chunk.begin, ", ", chunk.end, ") of iteration ", batch_.iteration,
                     " failed on ", chunk.failures, " attempts; last error: ", chunk.last_error)));
  }
}

void BatchEvaluation::AbandonGoneWorkers() {
  const int64_t generation = dispatcher_->registry_->generation();
  if (generation == seen_generation_) return;
  seen_generation_ = generation;
  for (Attempt& attempt : attempts_) {
    if (!attempt.finished && !attempt.abandoned &&
        !dispatcher_->registry_->Contains(attempt.worker_id)) {
      CancelAttempt(attempt);
    }
  }
}

bool BatchEvaluation::Split() {
  if (!chunks_.empty()) return true;
  const int64_t workers = static_cast<int64_t>(dispatcher_->registry_->List().size());
  if (workers == 0) return false;
  const int64_t total = batch_.end - batch_.begin;
  const int64_t count = dispatcher_->ChunkCount(job_id_, total, workers);
  const int64_t size = (total + count - 1) / count;
  for (int64_t b = batch_.begin; b < batch_.end; b += size) {
    Chunk chunk;
    chunk.begin = b;
    chunk.end = std::min(batch_.end, b + size);
    chunks_.push_back(chunk);
  }
  return true;
}

bool BatchEvaluation::SendChunks() {
  for (int i = 0; i < static_cast<int>(chunks_.size()); ++i) {
    if (chunks_[i].done) continue;
    const bool live = std::any_of(attempts_.begin(), attempts_.end(), [i](const Attempt& a) {
      return a.chunk == i && !a.finished && !a.abandoned;
    });
    if (live) continue;
    std::optional<WorkerEntry> worker = dispatcher_->ReserveSlot("");
    if (!worker.has_value()) return false;
    StartAttempt(i, *worker, /*hedge=*/false);
  }
  return true;
}

int BatchEvaluation::HedgeStragglers() {
  const DispatcherOptions& options = dispatcher_->options_;
  if (!options.hedge || durations_ms_.empty()) return 0;
  std::vector<int64_t> sorted = durations_ms_;
  std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
  const double median = static_cast<double>(sorted[sorted.size() / 2]);
  const int64_t threshold =
      std::max<int64_t>(options.min_hedge_ms, static_cast<int64_t>(options.hedge_factor * median));
  const int64_t now = dispatcher_->clock_->MonotonicMs();
  int hedged = 0;
  for (int i = 0; i < static_cast<int>(chunks_.size()); ++i) {
    Chunk& chunk = chunks_[i];
    if (chunk.done || chunk.hedged || chunk.running != 1) continue;
    if (now - chunk.started_ms < threshold) continue;
    std::string busy;
    for (const Attempt& a : attempts_) {
      if (a.chunk == i && !a.finished && !a.abandoned) busy = a.worker_id;
    }
    std::optional<WorkerEntry> worker = dispatcher_->ReserveSlot(busy);
    if (!worker.has_value()) break;
    chunk.hedged = true;
    spdlog::info("job {}: hedging samples [{}, {}) of iteration {} on worker {}", job_id_,
                 chunk.begin, chunk.end, batch_.iteration, worker->id);
    StartAttempt(i, *worker, /*hedge=*/true);
    ++hedged;
  }
  return hedged;
}

absl::StatusOr<std::vector<RolloutResult>> BatchEvaluation::Run(
    const std::atomic<bool>* cancelled, const std::function<void(bool)>& on_waiting) {
  bool waiting = false;
  auto set_waiting = [&](bool w) {
    if (w == waiting) return;
    waiting = w;
    if (on_waiting) on_waiting(w);
  };
  while (true) {
    DrainCompletions();
    if (failure_.ok() && cancelled != nullptr && cancelled->load()) {
      Fail(absl::CancelledError("job cancelled"));
    }
    if (!failure_.ok() || complete()) {
      CancelAll();
      if (running_ == 0) break;
    } else {
      AbandonGoneWorkers();
      if (Split() && SendChunks()) HedgeStragglers();
      set_waiting(running_ == 0 && dispatcher_->registry_->List().empty());
    }
    WaitForEvent();
  }
  set_waiting(false);
  if (!failure_.ok()) return failure_;
  return std::move(results_);
}

}  // namespace rpgpe
