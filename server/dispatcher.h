// The dispatcher: evaluates one batch of a job's samples (an iteration's
// training samples, or its test episodes) on the registered workers.
//
// Vocabulary (docs/architecture.md): a *batch* is the sample range
// [begin, end) the trainer asks for; the dispatcher splits it into
// contiguous *chunks*, one worker each; sending a chunk to a worker is an
// *attempt*. A chunk whose attempt fails, times out, returns malformed
// results, or whose worker leaves the registry, gets a new attempt on
// another worker; a chunk still running long after its siblings finished
// may be hedged (a second attempt on another worker; the first answer
// wins, the other is cancelled). Results are placed by sample index, so
// each sample is counted exactly once and the outcome does not depend on
// which worker ran what: workers regenerate every theta from (seed,
// iteration, index).
//
// With no worker available, Evaluate waits (and says so through
// on_waiting) until one joins or the caller cancels.
//
// One Evaluate call is a BatchEvaluation (batch_evaluation.h), which also
// decides whom a failure is blamed on (the worker, the job, the
// coordinator), runs the redundant verification of --verify-fraction and
// quarantines workers (docs/reliability.md). It reaches the dispatcher only
// through an EvaluationContext: the worker slots (worker_slots.h: the
// registry's workers and attempts in flight on each), the worker client,
// the clock, and the DispatchLedger (counters, rollout costs).
//
// Thread safety: Evaluate and EvaluateAsync may be called concurrently by
// many jobs; worker slots (attempts in flight per worker) are shared among
// them. The dispatcher must outlive every evaluation it started (its
// destructor waits for them).
#ifndef RPGPE_SERVER_DISPATCHER_H_
#define RPGPE_SERVER_DISPATCHER_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "common/rollout.h"
#include "common/rollout_backend.h"
#include "daemon/metrics.h"
#include "server/clock.h"
#include "server/iteration_phases.h"
#include "server/job_backend.h"
#include "server/worker_client.h"
#include "server/worker_registry.h"
#include "server/worker_slots.h"

namespace rpgpe {

struct DispatcherOptions {
  // The deadline of an attempt is this slack plus what the job's rollout
  // budget allows its samples on the worker (AttemptDeadlineMs): a worker
  // stops every rollout at the budget, so an attempt past its deadline means
  // the worker did not answer in time.
  int64_t deadline_slack_ms = 10'000;
  int max_in_flight_per_worker = 2;  // attempts in flight on one worker, at most
  int chunks_per_worker = 2;         // chunks per batch per worker, at most
  // Adaptive batching: once a job's rollout cost is known (a running average
  // of the time per sample its workers report spending on its chunks, or of
  // the attempts' round trips where a worker reports none), a batch is split
  // into fewer chunks when that keeps each one at least this long, but never
  // fewer than the floor below. 0: always chunks_per_worker per worker.
  int64_t min_chunk_ms = 20;
  // The floor of adaptive batching: min(workers, max(min_chunks,
  // ceil(sqrt(work / chunk_cost)))) chunks, `work` the batch's (its samples
  // times the job's work per sample). min_chunks: a slow or failing worker
  // holds up at most about 1/min_chunks of a cheap batch. The square root
  // balances the coordinator's serial cost of k chunks (k x chunk_cost)
  // against the batch's time on k workers in parallel (work / k), so a
  // batch of moderate cost still spreads over a large cluster, while a
  // cheap one is not cut into one chunk per worker. chunk_cost_us: what one
  // chunk costs the coordinator whatever its size (sending, the answer,
  // the bookkeeping: about 0.1 ms on EXPERIMENTS.md's machine); 0: no
  // square-root term.
  int min_chunks = 8;
  int64_t chunk_cost_us = 100;
  int max_attempts = 10;  // failed attempts of one chunk before the batch fails
  bool hedge = true;
  double hedge_factor = 4.0;   // hedge when running > factor x median chunk time
  int64_t min_hedge_ms = 500;  // ... and longer than this
  // A worker is blamed once for every this many of its attempts in a row
  // that a hedge outran while they were still silent (no answer of its
  // accepted in between): a worker that never answers is quarantined after
  // outruns_per_blame x quarantine_after hedged chunks, a loaded but
  // answering one is not.
  int outruns_per_blame = 3;
  int64_t poll_ms = 50;  // how often cancellation and hedging are checked
  // Fraction of training chunks also evaluated on a second worker and
  // compared bit for bit (0: none, 1: all).
  double verify_fraction = 0.0;
  // An error reported by a single worker fails the batch only when no other
  // worker has come to try the chunk within this long, and two workers that
  // disagree on a verified chunk wait this long for a third to decide (one
  // worker's word is not enough while the cluster is in flux, e.g. just
  // after a restart).
  int64_t lone_failure_wait_ms = 5'000;
};

// The deadline of an attempt of `samples` samples of a job with rollout
// budget `budget_ms` (0: none) on a worker running `threads` rollouts at
// once: slack + budget x ceil(samples x max_in_flight / threads) (the
// worker may hold max_in_flight attempts at once, sharing its threads).
int64_t AttemptDeadlineMs(const DispatcherOptions& options, int64_t budget_ms, int64_t samples,
                          int threads);

// Which workers answered which samples of an evaluation.
struct ChunkProvenance {
  int64_t begin = 0, end = 0;
  std::vector<std::string> worker_ids;  // whose (agreeing) answers were accepted
};

struct EvaluateOptions {
  // Overrides DispatcherOptions::verify_fraction for this call when >= 0.
  double verify_fraction = -1.0;
  // When set, receives who answered each chunk.
  std::vector<ChunkProvenance>* provenance = nullptr;
  // A verified chunk answered by one worker, with no second one available,
  // is accepted after this long (< 0: never, it waits for a second worker).
  // The recheck of a non-finite step sets it: one worker's answer cannot
  // make that step worse, and a single-worker cluster must be able to fail.
  int64_t accept_unverified_after_ms = -1;
  // When set (and its name is not empty), chunks go only to workers whose
  // offer matches it (environment_catalog.h's OfferMatches); with no such
  // worker the evaluation waits, as with no worker at all.
  const EnvironmentInfo* environment = nullptr;
  // When set, called (on the evaluating thread) with why the evaluation is
  // held although workers are connected (two workers disagree on a verified
  // chunk and no third one is there to decide), and with "" once it goes on.
  std::function<void(const std::string& reason)> on_held;
};

struct DispatchStats {
  int64_t attempts = 0;       // attempts started (first attempts, retries and hedges)
  int64_t retries = 0;        // attempts started again after one failed on a worker
  int64_t hedges = 0;         // second attempts of straggling chunks
  int64_t verifications = 0;  // attempts started to verify another worker's answer
  int64_t mismatches = 0;     // verifications whose answer differed bit for bit
  int64_t blamed = 0;         // failures counted against a worker
};

// The dispatcher's bookkeeping, shared by its evaluations: the counters of
// DispatchStats, each job's rollout cost (a running average of attempt wall
// time per sample, which sets how many chunks a batch is cut into), and the
// histogram of attempt round trips.
//
// Thread safety: all methods may be called concurrently.
class DispatchLedger {
 public:
  explicit DispatchLedger(const DispatcherOptions& options)
      : chunks_per_worker_(options.chunks_per_worker),
        min_chunk_ms_(options.min_chunk_ms),
        min_chunks_(options.min_chunks),
        chunk_cost_us_(options.chunk_cost_us) {}

  // Chunks for `total` (>= 1) samples of job_id on `workers` workers (see
  // DispatcherOptions::min_chunk_ms and min_chunks); in [1, total]. The
  // batch is cut into chunks of ceil(total / count) samples, so the last
  // may be shorter and there may be fewer than `count` of them (20 samples
  // and a count of 8: 7 chunks of 3, 3, ..., 2).
  int64_t ChunkCount(const std::string& job_id, int64_t total, int64_t workers) const;
  // An attempt of job_id answered `samples` samples in `took_ms` (sent to
  // answered), of which the worker says it spent `worker_micros` on the
  // chunk (0: it did not say): updates the job's rollout costs and the
  // round-trip histogram.
  void RecordAnswer(const std::string& job_id, int64_t took_ms, int64_t samples,
                    int64_t worker_micros = 0);
  // Drops what was learnt about a job's rollout cost (its run ended).
  void ForgetJob(const std::string& job_id);
  // The job's rollout cost learnt so far (ms per sample, round trip
  // included: what a chunk of it takes to come back), if any.
  std::optional<double> RolloutCostMs(const std::string& job_id) const;
  // The job's work per sample learnt so far (ms: what its workers report
  // spending, or the round trip where they report nothing), if any. Unlike
  // RolloutCostMs it does not grow when the coordinator or the network is
  // slow, so a loaded coordinator does not cut cheap batches finer. A worker
  // could under-report to make a job look cheap: the floor (min_chunks)
  // bounds what that costs, and over-reporting is capped at the round trip.
  std::optional<double> WorkCostMs(const std::string& job_id) const;

  // Worker `worker_id`'s attempt was outrun by a hedge while silent: its
  // outruns in a row so far (reset by ResetOutruns when an answer of its is
  // accepted).
  int CountOutrun(const std::string& worker_id);
  void ResetOutruns(const std::string& worker_id);

  void CountAttempt(bool retry, bool hedge, bool verification);
  void CountMismatch();
  void CountBlame();

  DispatchStats stats() const;
  // Round trip (sent to answered, seconds) of every answered attempt.
  const metrics::Histogram& attempt_seconds() const { return attempt_seconds_; }

 private:
  const int chunks_per_worker_;
  const int64_t min_chunk_ms_;
  const int min_chunks_;
  const int64_t chunk_cost_us_;
  mutable absl::Mutex mu_;
  DispatchStats stats_ ABSL_GUARDED_BY(mu_);
  struct Costs {
    double round_trip_ms = 0;  // per sample, sent to answered
    double work_ms = 0;        // per sample, on the worker (or the round trip)
  };
  std::map<std::string, Costs> costs_ ABSL_GUARDED_BY(mu_);  // job id -> smoothed costs
  std::map<std::string, int> outruns_ ABSL_GUARDED_BY(mu_);  // worker id -> outruns in a row
  // 1 ms to 65 s.
  metrics::Histogram attempt_seconds_{metrics::Histogram::ExponentialBounds(0.001, 2, 17)};
};

// What one BatchEvaluation runs on, passed in by constructor; every pointee
// outlives the evaluation. A Dispatcher gives its own
// (Dispatcher::evaluation_context); tests may pass fakes.
struct EvaluationContext {
  WorkerSlots* slots = nullptr;      // the workers: eligibility, attempt slots, verdicts
  WorkerClient* client = nullptr;    // sends attempts
  Clock* clock = nullptr;            // monotonic time of attempts, hedges and waits
  DispatchLedger* ledger = nullptr;  // counters, rollout costs, chunk counts
  DispatcherOptions options;         // timeouts, hedging, verification, retries
};

class BatchEvaluation;

class Dispatcher {
 public:
  // registry, client and clock must outlive the dispatcher.
  Dispatcher(WorkerRegistry* registry, WorkerClient* client, Clock* clock,
             DispatcherOptions options);
  ~Dispatcher();

  // Evaluates batch.begin..batch.end without holding the caller's thread:
  // `done` gets the outcome once every sample has a result, the caller
  // cancelled (*cancelled true: Cancelled), the environment failed
  // deterministically (FailedPrecondition from a worker: as is), or a chunk
  // failed max_attempts times (Unavailable); only after every attempt it
  // started has finished. No thread waits meanwhile: the evaluation moves
  // on the thread that delivers each completion (gRPC's, the session
  // sweeper's), and on the dispatcher's ticker every poll_ms (hedges,
  // deadlines, waits, cancellation) and on registry changes. `done` and
  // `on_waiting` run on one of those threads (or on this one, before
  // EvaluateAsync returns), with no dispatcher lock held. `batch`'s
  // pointees, `cancelled` and the options' pointees must outlive `done`.
  void EvaluateAsync(const RolloutBatch& batch, const std::string& job_id,
                     const std::atomic<bool>* cancelled,
                     std::function<void(bool waiting)> on_waiting, const EvaluateOptions& options,
                     EvaluationDone done);
  // EvaluateAsync, waiting for the outcome on this thread.
  absl::StatusOr<std::vector<RolloutResult>> Evaluate(
      const RolloutBatch& batch, const std::string& job_id, const std::atomic<bool>* cancelled,
      const std::function<void(bool waiting)>& on_waiting, const EvaluateOptions& options = {});

  // Where training batches' time goes (dispatch, wire, worker, wake of each
  // successful one) is observed into `phases` (iteration_phases.h), which
  // must outlive the dispatcher; null (the default): nowhere. Call before
  // the first Evaluate.
  void set_iteration_phases(IterationPhases* phases) { phases_ = phases; }

  // Quarantines a worker's identity (it answered differently from others).
  void QuarantineWorker(const std::string& worker_id, const std::string& reason);

  // Drops what was learnt about a job's rollout cost (its run ended).
  void ForgetJob(const std::string& job_id) { ledger_.ForgetJob(job_id); }

  // Chunks for `total` samples of job_id on `workers` workers (see
  // DispatcherOptions::min_chunk_ms and min_chunks).
  int64_t ChunkCount(const std::string& job_id, int64_t total, int64_t workers) const {
    return ledger_.ChunkCount(job_id, total, workers);
  }

  // Moves every evaluation on (registered as the registry's change
  // listener): the ticker turns them at once, not at its next tick.
  void NotifyChange();

  DispatchStats stats() const { return ledger_.stats(); }
  const DispatcherOptions& options() const { return options_; }

  // The slots, client, clock, ledger and options every evaluation of this
  // dispatcher runs on (for tests that drive a BatchEvaluation's steps).
  EvaluationContext evaluation_context();

  // For /metrics: the round trip (sent to answered, seconds) of every
  // answered attempt, and the samples of the batches evaluated successfully,
  // by kind (each sample once, whatever the attempts it took).
  const metrics::Histogram& attempt_seconds() const { return ledger_.attempt_seconds(); }
  const metrics::Counter& rollouts(SampleKind kind) const {
    return kind == SampleKind::kTest ? test_rollouts_ : train_rollouts_;
  }

 private:
  WorkerClient* const client_;
  Clock* const clock_;
  const DispatcherOptions options_;
  RegistrySlots slots_;
  DispatchLedger ledger_;

  // An EvaluateAsync in flight (dispatcher.cc).
  struct InFlight;
  // Turns `flight` until nothing more happens now, or finishes it (its
  // `done`); a call while another thread turns it only asks that thread
  // to turn once more, so turns never overlap.
  void Drive(const std::shared_ptr<InFlight>& flight);
  // Every poll_ms, or at once on NotifyChange: every evaluation in flight
  // is turned (the clock-driven rules, cancellation, registry changes).
  void TickerLoop();

  absl::Mutex mu_;
  std::map<const InFlight*, std::shared_ptr<InFlight>> in_flight_ ABSL_GUARDED_BY(mu_);
  bool change_pending_ ABSL_GUARDED_BY(mu_) = false;
  int finishing_ ABSL_GUARDED_BY(mu_) = 0;  // evaluations whose `done` runs
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::thread ticker_;  // started with the first evaluation
  metrics::Counter train_rollouts_, test_rollouts_;
  IterationPhases* phases_ = nullptr;
};

// A RolloutBackend that sends a job's batches through the dispatcher, and
// forgets the job's rollout cost when destroyed (its run ended).
//
// Recheck evaluates a batch again with every chunk verified by two workers
// (a third deciding), and quarantines the worker behind any chunk of the
// previous answer that differs from the verified one.
class DispatcherBackend : public RolloutBackend {
 public:
  DispatcherBackend(Dispatcher* dispatcher, JobRunContext context)
      : dispatcher_(dispatcher), context_(std::move(context)) {}
  ~DispatcherBackend() override { dispatcher_->ForgetJob(context_.job_id); }

  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) override;
  absl::StatusOr<std::vector<RolloutResult>> Recheck(
      const RolloutBatch& batch, const std::vector<RolloutResult>& suspect) override;
  void EvaluateAsync(const RolloutBatch& batch, EvaluationDone done) override;
  void RecheckAsync(const RolloutBatch& batch, const std::vector<RolloutResult>& suspect,
                    EvaluationDone done) override;

 private:
  EvaluateOptions OptionsFor(bool recheck);

  Dispatcher* const dispatcher_;
  const JobRunContext context_;
  std::vector<ChunkProvenance> last_provenance_;  // of the last Evaluate
};

// The job manager's factory for DispatcherBackends. `dispatcher` must
// outlive every backend it makes.
RolloutBackendFactory NewDispatcherBackendFactory(Dispatcher* dispatcher);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_DISPATCHER_H_
