// What a pool thread does with a live job: the job manager's training path.
//
// The scheduler hands a job to Work() on one of its threads. Work binds an
// unbound job to its environment, starts a job's backend and trainer (a
// backend from the RolloutBackendFactory: the dispatcher's, in the
// coordinator), runs ONE iteration (as far as it goes without waiting: a
// pool thread never waits for a batch; the job awaits it with no thread,
// job_scheduler.h), or measures the final test return (likewise) and
// finishes the job. Records are
// bit-identical to `rpgpe local` for the same spec and seed (the core's Trainer).
//
// Publishing. An iteration is published (status, watchers) as soon as it
// is computed and committed by the JobCommitter later; with strict commits
// it is committed first. A job publishes at most max_uncommitted_iterations
// (or about 16 MiB of records) ahead of the store, then waits.
//
// Endings. A job whose chunks find no worker is parked (WAITING_FOR_WORKERS,
// no thread) until the catalog changes. A job fails (FAILED with the
// reason, after committing what it published: a record a client has seen
// is never taken back) on a training error, a store that refuses its
// iterations, or memory running out. Final states are committed before
// they are shown.
//
// Thread safety: Work() runs on the thread the scheduler gave the job;
// the other methods may be called from any thread.
#ifndef RPGPE_SERVER_JOB_EXECUTOR_H_
#define RPGPE_SERVER_JOB_EXECUTOR_H_

#include <memory>
#include <string>

#include "absl/status/status.h"
#include "common/thread_pool.h"
#include "daemon/metrics.h"
#include "server/clock.h"
#include "server/environment_catalog.h"
#include "server/iteration_phases.h"
#include "server/job_backend.h"
#include "server/job_committer.h"
#include "server/job_limits.h"
#include "server/job_scheduler.h"
#include "server/job_store.h"
#include "server/live_job.h"
#include "server/watch_hub.h"

namespace rpgpe {

struct JobExecutorOptions {
  EnvironmentLookup environments;  // where an unbound job finds its descriptor
  JobLimits limits;                // what a job must fit when it binds
  int max_uncommitted_iterations = 1000;
  // Where iterations' time goes (iteration_phases.h: prepare, test, estimate,
  // step, publish, schedule; the dispatcher observes the batch's phases);
  // null: nowhere. Must outlive the executor.
  IterationPhases* phases = nullptr;
};

class JobExecutor {
 public:
  // Every pointer must outlive the executor; `iterations_published` counts
  // every published iteration.
  JobExecutor(JobStore* store, Clock* clock, JobExecutorOptions options,
              RolloutBackendFactory backends, ThreadPool* estimator_pool, JobScheduler* scheduler,
              JobCommitter* committer, WatchHub* hub, metrics::Counter* iterations_published);

  // One unit of work (JobScheduler::WorkFn).
  void Work(const std::shared_ptr<LiveJob>& job, JobScheduler::Phase phase);

  // The store refused `job`'s iterations (JobCommitter's on_refused): it
  // cannot go on; its uncommitted records are dropped (a restart would
  // recompute them) and it fails with the store's reason.
  void CommitRefused(const std::shared_ptr<LiveJob>& job, const absl::Status& why);

  // Sets the state in the store, then in memory, and wakes the watchers.
  absl::Status SetState(const std::shared_ptr<LiveJob>& job, JobState state,
                        const std::string& error);

  // Sets a final state in memory, retires the job (dropping its trainer
  // unless a pool thread holds it) and wakes its watchers. The caller
  // committed the state first.
  void Retire(const std::shared_ptr<LiveJob>& job, JobState state, const std::string& error);

  // Bumps the job's state_version (its watchers get a state event).
  static void Changed(LiveJob* job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(job->mu) { ++job->state_version; }

 private:
  void TryBind(const std::shared_ptr<LiveJob>& job);
  // Sets up backend and trainer; an error fails the job.
  absl::Status StartTraining(const std::shared_ptr<LiveJob>& job);
  // Runs the job's iteration on as far as it goes without waiting: begins
  // it (or advances it by the outcome its evaluation delivered), sends each
  // evaluation it needs, and returns while one is in flight; finishes and
  // publishes it once none is left.
  void RunOneIteration(const std::shared_ptr<LiveJob>& job);
  // Sends each evaluation the job's iteration (or final test) still needs,
  // advancing it by those that complete at once. True when one is in
  // flight: this thread has then given the job up until its completion
  // (the caller returns at once); false when the iteration needs nothing
  // more and can be finished here.
  bool SendEvaluations(const std::shared_ptr<LiveJob>& job);
  // Starts the evaluation the job's iteration needs (AwaitCompletion, then
  // the backend's EvaluateAsync or RecheckAsync). True while it is in
  // flight: the caller then returns without touching the job's run state,
  // which the completion hands back through the scheduler (Resume). False
  // when it completed at once (job->delivered is set).
  bool StartEvaluation(const std::shared_ptr<LiveJob>& job);
  // Hands the delivered outcome to the trainer (its estimate and step run
  // here once their batches are in); false when none was delivered.
  bool AdvanceDelivered(const std::shared_ptr<LiveJob>& job);
  // Publishes `record` (committing it first in strict mode); waits while
  // the job is too far ahead of the store. False when it was not published
  // (cancelled, shutting down, or the strict commit failed the job).
  bool Publish(const std::shared_ptr<LiveJob>& job, IterationRecord record);
  // True when `status` (of an iteration or the final test) is the
  // dispatcher giving up for want of workers: the job is then parked.
  bool MaybePark(const std::shared_ptr<LiveJob>& job, const absl::Status& status);
  // Finishes a job whose last iteration was published: its final test
  // (staged as an iteration: the thread returns while it is in flight, and
  // the completion brings the job back here), then the result.
  void FinishJob(const std::shared_ptr<LiveJob>& job);
  // Marks the job FAILED (after committing what it published) and retires it.
  void FailJob(const std::shared_ptr<LiveJob>& job, const std::string& error);

  JobStore* const store_;
  Clock* const clock_;
  const JobExecutorOptions options_;
  const RolloutBackendFactory backends_;
  ThreadPool* const estimator_pool_;
  JobScheduler* const scheduler_;
  JobCommitter* const committer_;
  WatchHub* const hub_;
  metrics::Counter* const iterations_published_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_EXECUTOR_H_
