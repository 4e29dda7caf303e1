// The dispatcher: evaluates one iteration's samples on the registered
// workers.
//
// An Evaluate call splits the sample range [begin, end) into contiguous
// chunks sized to the workers available, sends each chunk to a worker with a
// deadline, and re-sends a chunk whose worker fails, times out, returns
// malformed results, or leaves the registry, to another worker. A chunk
// still running long after its siblings finished may be hedged (sent to a
// second worker; the first answer wins, the other is cancelled). Results are
// placed by sample index, so each sample is counted exactly once and the
// outcome does not depend on which worker ran what: workers regenerate every
// theta from (seed, iteration, index).
//
// With no worker registered, Evaluate waits (and says so through
// on_waiting) until one registers or the caller cancels.
//
// Thread safety: Evaluate may be called concurrently by many jobs; worker
// slots (in-flight calls per worker) are shared among them.
#ifndef RPGPE_SERVER_DISPATCHER_H_
#define RPGPE_SERVER_DISPATCHER_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/rollout.h"
#include "common/rollout_backend.h"
#include "server/clock.h"
#include "server/worker_client.h"
#include "server/worker_registry.h"

namespace rpgpe {

struct DispatcherOptions {
  int64_t batch_timeout_ms = 120'000;  // deadline of one batch call
  int max_in_flight_per_worker = 2;    // concurrent batches on one worker
  int chunks_per_worker = 2;           // chunks per iteration per worker, at most
  // Adaptive batching: once a job's rollout cost is known (a running average
  // of chunk wall time per sample), an iteration is split into fewer chunks
  // when that keeps each one at least this long, but never fewer than one per
  // worker. 0: always chunks_per_worker per worker.
  int64_t min_chunk_ms = 20;
  int max_attempts = 10;  // failed attempts of one chunk before giving up
  bool hedge = true;
  double hedge_factor = 4.0;   // hedge when running > factor x median chunk time
  int64_t min_hedge_ms = 500;  // ... and longer than this
  int64_t poll_ms = 50;        // how often cancellation and hedging are checked
};

struct DispatchStats {
  int64_t batches_sent = 0;
  int64_t batches_retried = 0;
  int64_t batches_hedged = 0;
};

class Dispatcher {
 public:
  // registry, client and clock must outlive the dispatcher.
  Dispatcher(WorkerRegistry* registry, WorkerClient* client, Clock* clock,
             DispatcherOptions options);
  ~Dispatcher();

  // Evaluates batch.begin..batch.end. Blocks until every sample has a
  // result, the caller cancels (*cancelled true: Cancelled), the
  // environment fails deterministically (FailedPrecondition from a worker:
  // returned as is), or a chunk failed max_attempts times (Unavailable).
  // Returns only after every call it started has finished.
  absl::StatusOr<std::vector<RolloutResult>> Evaluate(
      const RolloutBatch& batch, const std::string& job_id, const std::atomic<bool>* cancelled,
      const std::function<void(bool waiting)>& on_waiting);

  // Drops what was learnt about a job's rollout cost (its job finished).
  void ForgetJob(const std::string& job_id);

  // Chunks for `total` samples of job_id on `workers` workers (see
  // DispatcherOptions::min_chunk_ms). Public for tests.
  int64_t ChunkCount(const std::string& job_id, int64_t total, int64_t workers);

  // Wakes every Evaluate (registered as the registry's change listener).
  void NotifyChange();

  DispatchStats stats() const;

 private:
  struct Mailbox;

  // Reserves a slot on the least-loaded registered worker other than
  // `avoid`; empty id when none is free.
  void RecordChunkCost(const std::string& job_id, int64_t took_ms, int64_t samples);
  WorkerEntry ReserveSlot(const std::string& avoid);
  void ReleaseSlot(const std::string& worker_id);

  WorkerRegistry* const registry_;
  WorkerClient* const client_;
  Clock* const clock_;
  const DispatcherOptions options_;

  mutable std::mutex mu_;
  std::map<std::string, int> in_flight_;           // GUARDED_BY(mu_) worker id -> calls
  std::set<Mailbox*> mailboxes_;                   // GUARDED_BY(mu_)
  DispatchStats stats_;                            // GUARDED_BY(mu_)
  std::map<std::string, double> rollout_cost_ms_;  // GUARDED_BY(mu_) job id -> ms per sample
};

// A RolloutBackend that sends a job's batches through the dispatcher.
class DispatcherBackend : public RolloutBackend {
 public:
  DispatcherBackend(Dispatcher* dispatcher, std::string job_id, const std::atomic<bool>* cancelled,
                    std::function<void(bool waiting)> on_waiting)
      : dispatcher_(dispatcher),
        job_id_(std::move(job_id)),
        cancelled_(cancelled),
        on_waiting_(std::move(on_waiting)) {}

  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) override {
    return dispatcher_->Evaluate(batch, job_id_, cancelled_, on_waiting_);
  }

 private:
  Dispatcher* const dispatcher_;
  const std::string job_id_;
  const std::atomic<bool>* const cancelled_;
  const std::function<void(bool)> on_waiting_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_DISPATCHER_H_
