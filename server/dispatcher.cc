#include "server/dispatcher.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <limits>

#include "absl/strings/str_cat.h"

namespace rpgpe {

// Completions of one Evaluate's calls, pushed by the calls' callbacks.
struct Dispatcher::Mailbox {
  struct Completion {
    int attempt = 0;
    absl::StatusOr<std::vector<RolloutResult>> results;
  };
  std::mutex mu;
  std::condition_variable cv;
  std::deque<Completion> done;  // GUARDED_BY(mu)
  bool changed = false;         // GUARDED_BY(mu): registry changed
};

Dispatcher::Dispatcher(WorkerRegistry* registry, WorkerClient* client, Clock* clock,
                       DispatcherOptions options)
    : registry_(registry), client_(client), clock_(clock), options_(options) {}

Dispatcher::~Dispatcher() = default;

void Dispatcher::NotifyChange() {
  std::lock_guard<std::mutex> lock(mu_);
  for (Mailbox* box : mailboxes_) {
    std::lock_guard<std::mutex> box_lock(box->mu);
    box->changed = true;
    box->cv.notify_all();
  }
}

DispatchStats Dispatcher::stats() const {
  std::lock_guard<std::mutex> lock(mu_);
  return stats_;
}

WorkerEntry Dispatcher::ReserveSlot(const std::string& avoid) {
  std::vector<WorkerEntry> workers = registry_->List();
  std::lock_guard<std::mutex> lock(mu_);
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
      if (load == 0) break;  // nothing beats an idle worker (the first one, as before)
    }
  }
  if (best == nullptr) return WorkerEntry{};
  ++in_flight_[best->id];
  return *best;
}

int64_t Dispatcher::ChunkCount(const std::string& job_id, int64_t total, int64_t workers) {
  // Enough chunks to balance the load (chunks_per_worker per worker), but
  // when the job's rollouts are cheap, only as many as keep each chunk at
  // least min_chunk_ms of work, so the per-RPC overhead stays small; never
  // fewer than one per worker (nor more than one per sample).
  const int64_t balance = std::max<int64_t>(1, workers * options_.chunks_per_worker);
  int64_t count = balance;
  if (options_.min_chunk_ms > 0) {
    std::lock_guard<std::mutex> lock(mu_);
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
  // Wall time per rollout of a chunk (RPC included), smoothed over chunks.
  const double cost = static_cast<double>(std::max<int64_t>(took_ms, 0)) / samples;
  std::lock_guard<std::mutex> lock(mu_);
  auto [it, inserted] = rollout_cost_ms_.try_emplace(job_id, cost);
  if (!inserted) it->second = 0.7 * it->second + 0.3 * cost;
}

void Dispatcher::ForgetJob(const std::string& job_id) {
  std::lock_guard<std::mutex> lock(mu_);
  rollout_cost_ms_.erase(job_id);
}

void Dispatcher::ReleaseSlot(const std::string& worker_id) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = in_flight_.find(worker_id);
  if (it == in_flight_.end()) return;
  if (--it->second <= 0) in_flight_.erase(it);
}

namespace {

struct Chunk {
  int64_t begin = 0, end = 0;
  int failures = 0;
  int running = 0;  // attempts in flight
  bool done = false;
  bool hedged = false;
  int64_t started_ms = 0;  // of the first running attempt
  std::string last_error;
};

struct Attempt {
  int chunk = 0;
  std::string worker_id;
  std::string worker_address;
  int64_t started_ms = 0;
  std::unique_ptr<PendingCall> call;
  bool finished = false;
  bool abandoned = false;  // cancelled by us: its failure is not the worker's fault
};

// Checks a worker's answer for a chunk: one finite result per index.
absl::Status CheckResults(const std::vector<RolloutResult>& results, const Chunk& chunk) {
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

absl::StatusOr<std::vector<RolloutResult>> Dispatcher::Evaluate(
    const RolloutBatch& batch, const std::string& job_id, const std::atomic<bool>* cancelled,
    const std::function<void(bool waiting)>& on_waiting) {
  const int64_t total = batch.end - batch.begin;
  if (total < 0) return absl::InvalidArgumentError("batch: end must be >= begin");
  std::vector<RolloutResult> results(total);
  if (total == 0) return results;

  auto box = std::make_shared<Mailbox>();
  {
    std::lock_guard<std::mutex> lock(mu_);
    mailboxes_.insert(box.get());
  }

  std::vector<Chunk> chunks;
  std::vector<Attempt> attempts;
  std::vector<int64_t> durations_ms;
  int64_t chunks_done = 0;
  int running = 0;
  bool waiting = false;
  absl::Status failure;

  auto set_waiting = [&](bool w) {
    if (w != waiting) {
      waiting = w;
      if (on_waiting) on_waiting(w);
    }
  };

  auto start_attempt = [&](int chunk_index, const WorkerEntry& worker, bool hedge) {
    Chunk& chunk = chunks[chunk_index];
    const int attempt_index = static_cast<int>(attempts.size());
    attempts.emplace_back();
    Attempt& attempt = attempts.back();
    attempt.chunk = chunk_index;
    attempt.worker_id = worker.id;
    attempt.worker_address = worker.address;
    attempt.started_ms = clock_->MonotonicMs();
    if (chunk.running == 0) chunk.started_ms = attempt.started_ms;
    ++chunk.running;
    ++running;
    RolloutBatch sub = batch;
    sub.begin = chunk.begin;
    sub.end = chunk.end;
    {
      std::lock_guard<std::mutex> lock(mu_);
      ++stats_.batches_sent;
      if (hedge) ++stats_.batches_hedged;
    }
    std::weak_ptr<Mailbox> weak_box = box;
    attempts[attempt_index].call =
        client_->StartEvaluate(worker.address, job_id, sub, options_.batch_timeout_ms,
                               [box, attempt_index](absl::StatusOr<std::vector<RolloutResult>> r) {
                                 std::lock_guard<std::mutex> lock(box->mu);
                                 box->done.push_back({attempt_index, std::move(r)});
                                 box->cv.notify_all();
                               });
  };

  auto cancel_chunk_attempts = [&](int chunk_index) {
    for (Attempt& a : attempts) {
      if (a.chunk == chunk_index && !a.finished && !a.abandoned) {
        a.abandoned = true;
        if (a.call) a.call->Cancel();
      }
    }
  };

  auto cancel_all = [&]() {
    for (Attempt& a : attempts) {
      if (!a.finished && !a.abandoned) {
        a.abandoned = true;
        if (a.call) a.call->Cancel();
      }
    }
  };

  int64_t seen_generation = -1;
  while (true) {
    // 1. Completions.
    std::deque<Mailbox::Completion> done;
    {
      std::lock_guard<std::mutex> lock(box->mu);
      done.swap(box->done);
      box->changed = false;
    }
    for (Mailbox::Completion& c : done) {
      Attempt& attempt = attempts[c.attempt];
      attempt.finished = true;
      attempt.call.reset();
      ReleaseSlot(attempt.worker_id);
      --running;
      Chunk& chunk = chunks[attempt.chunk];
      --chunk.running;
      if (chunk.done || !failure.ok()) continue;  // a hedge that lost, or we are failing
      absl::Status status = c.results.ok() ? CheckResults(*c.results, chunk) : c.results.status();
      if (status.ok()) {
        std::copy(c.results->begin(), c.results->end(),
                  results.begin() + (chunk.begin - batch.begin));
        chunk.done = true;
        ++chunks_done;
        const int64_t took_ms = clock_->MonotonicMs() - attempt.started_ms;
        durations_ms.push_back(took_ms);
        RecordChunkCost(job_id, took_ms, chunk.end - chunk.begin);
        registry_->RecordBatch(attempt.worker_id, true, chunk.end - chunk.begin);
        cancel_chunk_attempts(attempt.chunk);
        continue;
      }
      if (status.code() == absl::StatusCode::kFailedPrecondition) {
        // The environment itself failed (e.g. a non-finite reward): the same
        // on every worker, so the job fails.
        failure = status;
        cancel_all();
        continue;
      }
      if (attempt.abandoned) continue;  // we cancelled it; it is requeued below
      registry_->RecordBatch(attempt.worker_id, false, 0);
      ++chunk.failures;
      chunk.last_error = absl::StrCat(attempt.worker_address, ": ", status.ToString());
      {
        std::lock_guard<std::mutex> lock(mu_);
        ++stats_.batches_retried;
      }
      spdlog::warn("job {}: samples [{}, {}) of iteration {} failed on worker {} ({}); retrying",
                   job_id, chunk.begin, chunk.end, batch.iteration, attempt.worker_id,
                   status.ToString());
      registry_->Remove(attempt.worker_id, absl::StrCat("batch call failed: ", status.ToString()));
      if (chunk.failures >= options_.max_attempts) {
        failure = absl::UnavailableError(absl::StrCat(
            "samples [", chunk.begin, ", ", chunk.end, ") of iteration ", batch.iteration,
            " failed on ", chunk.failures, " attempts; last error: ", chunk.last_error));
        cancel_all();
      }
    }

    // 2. Finished?
    if (!failure.ok() || (cancelled != nullptr && cancelled->load())) {
      if (failure.ok()) failure = absl::CancelledError("job cancelled");
      cancel_all();
      if (running == 0) break;
    } else if (!chunks.empty() && chunks_done == static_cast<int64_t>(chunks.size())) {
      cancel_all();
      if (running == 0) break;
    } else {
      // 3. Calls on workers that left the registry are abandoned.
      const int64_t generation = registry_->generation();
      if (generation != seen_generation) {
        seen_generation = generation;
        for (Attempt& a : attempts) {
          if (!a.finished && !a.abandoned && !registry_->Contains(a.worker_id)) {
            a.abandoned = true;
            if (a.call) a.call->Cancel();
          }
        }
      }

      // 4. Split once workers are known.
      if (chunks.empty()) {
        const int64_t workers = static_cast<int64_t>(registry_->List().size());
        if (workers > 0) {
          const int64_t count = ChunkCount(job_id, total, workers);
          const int64_t size = (total + count - 1) / count;
          for (int64_t b = batch.begin; b < batch.end; b += size) {
            Chunk chunk;
            chunk.begin = b;
            chunk.end = std::min(batch.end, b + size);
            chunks.push_back(chunk);
          }
        }
      }

      // 5. Send chunks that have no live attempt.
      bool starved = false;
      for (int i = 0; i < static_cast<int>(chunks.size()); ++i) {
        Chunk& chunk = chunks[i];
        if (chunk.done) continue;
        bool live = false;
        for (const Attempt& a : attempts) {
          if (a.chunk == i && !a.finished && !a.abandoned) live = true;
        }
        if (live) continue;
        WorkerEntry worker = ReserveSlot("");
        if (worker.id.empty()) {
          starved = true;
          break;
        }
        start_attempt(i, worker, false);
      }

      // 6. Hedge stragglers when everything else is sent.
      if (options_.hedge && !starved && !durations_ms.empty()) {
        std::vector<int64_t> sorted = durations_ms;
        std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
        const double median = static_cast<double>(sorted[sorted.size() / 2]);
        const int64_t threshold = std::max<int64_t>(
            options_.min_hedge_ms, static_cast<int64_t>(options_.hedge_factor * median));
        const int64_t now = clock_->MonotonicMs();
        for (int i = 0; i < static_cast<int>(chunks.size()); ++i) {
          Chunk& chunk = chunks[i];
          if (chunk.done || chunk.hedged || chunk.running != 1) continue;
          if (now - chunk.started_ms < threshold) continue;
          std::string busy;
          for (const Attempt& a : attempts) {
            if (a.chunk == i && !a.finished && !a.abandoned) busy = a.worker_id;
          }
          WorkerEntry worker = ReserveSlot(busy);
          if (worker.id.empty()) break;
          chunk.hedged = true;
          spdlog::info("job {}: hedging samples [{}, {}) of iteration {} on worker {}", job_id,
                       chunk.begin, chunk.end, batch.iteration, worker.id);
          start_attempt(i, worker, true);
        }
      }
      set_waiting(running == 0 && registry_->List().empty());
    }

    // 7. Wait for something to happen.
    std::unique_lock<std::mutex> lock(box->mu);
    box->cv.wait_for(lock, std::chrono::milliseconds(options_.poll_ms),
                     [&] { return !box->done.empty() || box->changed; });
  }

  set_waiting(false);
  {
    std::lock_guard<std::mutex> lock(mu_);
    mailboxes_.erase(box.get());
  }
  if (!failure.ok()) return failure;
  return results;
}

}  // namespace rpgpe
