// One Dispatcher::Evaluate call: the chunks of a batch, their attempts on
// workers, and the steps that move them to completion. Run() repeats
//   DrainCompletions   apply the attempts that finished (place results,
//                      count failures, fail the batch when it must)
//   AbandonGoneWorkers cancel attempts whose worker left the registry
//   Split              cut the batch into chunks once workers are known
//   SendChunks         start an attempt for every chunk that has none
//   HedgeStragglers    start a second attempt of chunks far slower than
//                      the median
// and waits for the next completion or registry change in between. Each
// step is public so tests can drive one at a time.
//
// Thread safety: one thread drives an evaluation; the attempts' callbacks
// (any thread) only append to its mailbox.
#ifndef RPGPE_SERVER_BATCH_EVALUATION_H_
#define RPGPE_SERVER_BATCH_EVALUATION_H_

#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "common/rollout_backend.h"
#include "server/dispatcher.h"

namespace rpgpe {

class BatchEvaluation {
 public:
  // A contiguous sub-range of the batch, sent to one worker at a time (two
  // while hedged).
  struct Chunk {
    int64_t begin = 0, end = 0;
    int failures = 0;  // failed attempts (not counting abandoned ones)
    int running = 0;   // attempts in flight
    bool done = false;
    bool hedged = false;
    int64_t started_ms = 0;  // of the oldest running attempt (monotonic)
    std::string last_error;
  };
  // One send of a chunk to a worker.
  struct Attempt {
    int chunk = 0;
    std::string worker_id;
    std::string worker_name;
    int64_t started_ms = 0;
    std::unique_ptr<PendingChunk> call;
    bool finished = false;
    bool abandoned = false;  // cancelled by us: its failure is not the worker's fault
  };

  // `dispatcher` and `batch`'s pointees must outlive the evaluation.
  BatchEvaluation(Dispatcher* dispatcher, const RolloutBatch& batch, std::string job_id);
  ~BatchEvaluation();

  // The whole call (see Dispatcher::Evaluate).
  absl::StatusOr<std::vector<RolloutResult>> Run(const std::atomic<bool>* cancelled,
                                                 const std::function<void(bool)>& on_waiting);

  // --- the steps
  // Applies every finished attempt; returns how many.
  int DrainCompletions();
  // Cancels (abandons) attempts whose worker is no longer registered.
  void AbandonGoneWorkers();
  // Splits the batch into chunks when there are workers and it is not
  // split yet; false while there are none.
  bool Split();
  // Starts an attempt for every chunk that is not done and has no live
  // attempt. False when some chunk found no free worker slot.
  bool SendChunks();
  // Hedges chunks running longer than max(min_hedge_ms, hedge_factor x the
  // median chunk time) on a second worker; returns how many.
  int HedgeStragglers();
  // Cancels every live attempt (failure, cancellation or completion).
  void CancelAll();
  // Wakes Run's wait (a registry change).
  void Wake();
  // Waits until an attempt finished or Wake(), at most poll_ms.
  void WaitForEvent();

  bool complete() const { return !chunks_.empty() && chunks_done_ == chunks_.size(); }
  const absl::Status& failure() const { return failure_; }
  int running() const { return running_; }
  const std::vector<Chunk>& chunks() const { return chunks_; }
  const std::vector<Attempt>& attempts() const { return attempts_; }

 private:
  struct Completion {
    int attempt = 0;
    absl::StatusOr<std::vector<RolloutResult>> results;
  };
  struct Mailbox {
    absl::Mutex mu;
    std::deque<Completion> done ABSL_GUARDED_BY(mu);
    bool woken ABSL_GUARDED_BY(mu) = false;
  };

  void StartAttempt(int chunk_index, const WorkerEntry& worker, bool hedge);
  void Apply(Completion& completion);
  void OnAttemptFailed(Attempt& attempt, const absl::Status& status);
  void Fail(absl::Status status);
  void CancelAttempt(Attempt& attempt);

  Dispatcher* const dispatcher_;
  const RolloutBatch batch_;
  const std::string job_id_;
  std::vector<RolloutResult> results_;
  std::vector<Chunk> chunks_;
  std::vector<Attempt> attempts_;
  std::vector<int64_t> durations_ms_;  // of successful attempts
  size_t chunks_done_ = 0;
  int running_ = 0;
  absl::Status failure_;
  int64_t seen_generation_ = -1;
  // Shared with the attempts' callbacks, which may outlive a failed Send.
  std::shared_ptr<Mailbox> mailbox_ = std::make_shared<Mailbox>();
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_BATCH_EVALUATION_H_
