// Group commits of the iterations live jobs published: the job manager's
// path to durability.
//
// An iteration is a pure function of the job's spec and the state before
// it (trainer.h), so a job publishes an iteration (to watchers and status)
// as soon as it is computed, and the committer commits published
// iterations to the JobStore in groups: every `commit_interval_ms` one
// transaction takes every live job's published, uncommitted iterations and
// the state after the last. After a crash a job resumes from its last
// committed iteration and recomputes the rest, bit for bit. With
// commit_interval_ms == 0 (strict) there is no committer thread: the
// executor commits each iteration (CommitNow) before publishing it.
//
// What a failed commit does, by the store's contract (job_store.h):
//   * UNAVAILABLE (transient): nothing is lost; the iterations stay
//     published and uncommitted and the next round tries again (rounds
//     back off from 50 ms to 2 s while the store stays unavailable); a job
//     that reaches its limit of uncommitted iterations waits.
//   * fenced (IsStoreFenced: another coordinator owns the store): no
//     further write is made by this committer; `on_fenced` is called once
//     so that the manager steps down.
//   * anything else (DATA_LOSS, a refused batch): the store refuses that
//     job's iterations; when a group of several jobs fails, each job's
//     batch is committed alone so that the others go on, and
//     `on_refused(job, status)` is called for each job whose batch still
//     fails (the manager fails it with the store's reason).
//
// Thread safety: all methods may be called concurrently. Lock order: the
// round lock, then a job's `mu`, then the committer's own state lock.
#ifndef RPGPE_SERVER_JOB_COMMITTER_H_
#define RPGPE_SERVER_JOB_COMMITTER_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "daemon/metrics.h"
#include "server/clock.h"
#include "server/job_store.h"
#include "server/live_job.h"

namespace rpgpe {

struct JobCommitterOptions {
  // Published iterations reach the store within about this long. 0: strict
  // (no committer thread; CommitNow before publishing).
  int commit_interval_ms = 20;
};

// Runs `write` until the store answers something other than UNAVAILABLE (a
// transient failure: the caller waits, job_store.h) or `keep_trying()` is
// false, sleeping 50 ms, 100 ms, ... up to 2 s between tries and logging
// each retry for job `job_id`. Returns the store's last answer.
absl::Status RetryWhileUnavailable(const std::string& job_id,
                                   const std::function<absl::Status()>& write,
                                   const std::function<bool()>& keep_trying);

class JobCommitter {
 public:
  using LiveJobsFn = std::function<std::vector<std::shared_ptr<LiveJob>>()>;
  using RefusedFn = std::function<void(const std::shared_ptr<LiveJob>& job, const absl::Status&)>;
  using FencedFn = std::function<void(const absl::Status&)>;

  // `store` and `clock` must outlive the committer. `live_jobs` lists the
  // jobs to commit; `on_refused` and `on_fenced` are called with no lock
  // of the committer held (see above).
  JobCommitter(JobStore* store, Clock* clock, JobCommitterOptions options, LiveJobsFn live_jobs,
               RefusedFn on_refused, FencedFn on_fenced);
  ~JobCommitter();  // Stop()

  bool strict() const { return options_.commit_interval_ms == 0; }

  // Starts the committer thread (not in strict mode). Idempotent.
  void Start();
  // Asks for a round now (a job waits for the store: backpressure).
  void RequestRound();
  // Commits every published iteration now and returns when it is
  // committed. Returns the store's answer for `job`'s iterations (OK when
  // it had none to commit), or with `job` null the round's first error;
  // fenced in every case once fenced. OK at once in strict mode.
  absl::Status Flush(const LiveJob* job = nullptr);
  // One round: every live job's uncommitted published iterations, in one
  // transaction (see above for failures). Returns what Flush does.
  absl::Status CommitRound(const LiveJob* job = nullptr);
  // Strict mode: commits `record` of `job` and the state after it,
  // retrying while the store is UNAVAILABLE until `job.interrupt` is set;
  // fenced calls on_fenced. Returns the store's last answer.
  absl::Status CommitNow(const LiveJob& job, const IterationRecord& record,
                         const TrainerState& next);
  // Stops the thread (no final round: the caller commits what it wants).
  // Idempotent.
  void Stop();

  // True once a write was refused as fenced.
  bool fenced() const;
  // Wall time of every commit to the store (a group commit, or one
  // iteration in strict mode), in seconds; 0.1 ms to 3.3 s.
  const metrics::Histogram& commit_seconds() const { return commit_seconds_; }

 private:
  // One job's part of a round.
  struct Pending {
    std::shared_ptr<LiveJob> job;
    IterationBatch batch;
    int64_t upto = 0;  // published when the batch was taken
  };

  void Loop();
  // Strict mode's thread: CheckFile every 500 ms until Stop.
  void WatchFile();
  std::vector<Pending> TakePending();
  // Writes the batches: as one group, then one by one when several fail.
  // Returns each job's answer, parallel to `pending`.
  std::vector<absl::Status> Write(const std::vector<Pending>& pending);
  // Records what the store said for each job (committed, kept, refused).
  // Returns the answer for `job` (null: the first error).
  absl::Status Apply(std::vector<Pending>& pending, const std::vector<absl::Status>& answers,
                     const LiveJob* job);
  // A fenced answer: remembered, on_fenced called once.
  void Fenced(const absl::Status& status);

  JobStore* const store_;
  absl::Time last_file_check_ = absl::InfinitePast();  // the loop thread's own
  Clock* const clock_;
  const JobCommitterOptions options_;
  const LiveJobsFn live_jobs_;
  const RefusedFn on_refused_;
  const FencedFn on_fenced_;
  metrics::Histogram commit_seconds_{metrics::Histogram::ExponentialBounds(0.0001, 2, 16)};

  absl::Mutex round_mu_;  // one round at a time (the thread, Flush, shutdown)
  mutable absl::Mutex mu_;
  bool round_requested_ ABSL_GUARDED_BY(mu_) = false;
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  bool fenced_ ABSL_GUARDED_BY(mu_) = false;
  // While the store is unavailable, the thread's next round waits this long.
  absl::Duration backoff_ ABSL_GUARDED_BY(mu_) = absl::ZeroDuration();
  bool started_ ABSL_GUARDED_BY(mu_) = false;
  std::thread thread_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_COMMITTER_H_
