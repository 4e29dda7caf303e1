// The coordinator's jobs: submission, cancellation, resumption, forks,
// status and history, over the parts that run them.
//
// JobManager is the jobs' lifecycle and the one entry point of the
// coordinator's service; the work is done by parts with their own state,
// lock and tests, around a shared LiveJob value (live_job.h), wired here:
//   * JobScheduler (job_scheduler.h): the shared pool of trainer threads,
//     the FIFO run queue (one iteration per job per round: fairness by
//     iterations), admission by slots and memory, parking;
//   * JobExecutor (job_executor.h): what a pool thread does with a job:
//     bind, start, one iteration, finish, fail;
//   * JobCommitter (job_committer.h): group commits of published
//     iterations, and what a failed commit does (the store's contract,
//     job_store.h);
//   * WatchHub (watch_hub.h): watch cursors and the thread that wakes them.
//
// Durability by determinism. An iteration is a pure function of the job's
// spec and the state before it (trainer.h), so an iteration is published
// (to watchers and status) as soon as it is computed and committed in
// groups every `commit_interval_ms`. The promise:
//   * a record a client has seen is never changed: after a crash, the job
//     resumes from its last committed iteration and recomputes the rest,
//     bit for bit (the record's `seconds`, wall time, is not part of it);
//   * state changes a user asked for (cancel) and final states (succeeded,
//     failed) are committed, with every iteration before them, before they
//     are reported;
//   * with commit_interval_ms == 0 (strict), an iteration is committed
//     before it is published.
// A job publishes at most max_uncommitted_iterations, or about 16 MiB of
// records, ahead of the store. A store that says this coordinator no
// longer owns it (fenced) makes the manager step down: it stops every job
// where it is, writes nothing more, and refuses new work (Unavailable).
//
// Reads. GetJob, ListJobs and Watch are served from the live jobs; the
// store is read only for jobs that are not live (finished before this
// process, or since), through its read connection.
//
// Example (as in tests/job_manager_test.cc):
//   auto store = OpenSqliteJobStore(":memory:");
//   JobManager jobs(store->get(), [](const JobRunContext&) {
//     return std::make_unique<InProcessBackend>(1);
//   }, &clock);
//   absl::StatusOr<std::string> id = jobs.Submit(request);
//   jobs.Watch(*id, 0, [](const JobEvent& e) { ...; return true; }, nullptr);
//
// Thread safety: all public methods may be called concurrently. Lock
// order: lifecycle_mu_, then a job's mu, then the parts' own locks.
#ifndef RPGPE_SERVER_JOB_MANAGER_H_
#define RPGPE_SERVER_JOB_MANAGER_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "common/job_spec.h"
#include "common/thread_pool.h"
#include "common/trainer.h"
#include "daemon/metrics.h"
#include "server/clock.h"
#include "server/environment_catalog.h"
#include "server/job_backend.h"
#include "server/job_committer.h"
#include "server/job_executor.h"
#include "server/job_limits.h"
#include "server/job_scheduler.h"
#include "server/job_store.h"
#include "server/live_job.h"
#include "server/store_health.h"
#include "server/watch_hub.h"
#include "service/job.h"

namespace rpgpe {

struct JobManagerOptions {
  int max_running_jobs = 256;  // jobs admitted at once; others stay PENDING
  // Memory and message limits every job must fit (job_limits.h); no limits
  // by default (the coordinator sets them from the machine).
  JobLimits limits;
  // Where a job's environment descriptor comes from: the coordinator's is
  // the catalog of its live workers; unset, EnvironmentRegistry::Global()
  // (LocalEnvironmentLookup), as tests without workers use.
  EnvironmentLookup environments;
  // Threads that run iterations, shared by every admitted job.
  int trainer_threads = 32;
  // Threads that run the estimator's column chunks, shared by every job's
  // iterations (a trainer thread waits while they work, so the coordinator
  // never computes on more threads than this). <= 0: 1.
  int estimator_threads = 1;
  // Group commit: published iterations reach the store within about this
  // long. 0: strict, every iteration is committed before it is published.
  int commit_interval_ms = 20;
  // A job waits for the store when this many of its published iterations
  // are not yet committed.
  int max_uncommitted_iterations = 1000;
  // Where iterations' time goes (JobExecutorOptions::phases); null: nowhere.
  IterationPhases* phases = nullptr;
};

class JobManager {
 public:
  using WatchStart = ::rpgpe::WatchStart;
  using WatchCursor = ::rpgpe::WatchCursor;

  // `store` and `clock` must outlive the manager; `backends` is called once
  // per run of a job.
  JobManager(JobStore* store, RolloutBackendFactory backends, Clock* clock,
             JobManagerOptions options = {});
  ~JobManager();  // Shutdown()

  // Loads every job not in a final state and schedules it. A job that
  // cannot be resumed (its stored spec does not decode, or it no longer
  // fits this coordinator's limits) is marked FAILED with the reason; only
  // a store that cannot be read at all fails Recover.
  absl::Status Recover();

  // Resolves the request against the descriptor of its environment that
  // the lookup finds (ResolveJobSpec: InvalidArgument naming the field),
  // checks it against the limits (InvalidArgument naming samples or d and
  // the limit), stores the resolved spec and schedules the job. Returns its
  // id. An environment that is not offered is InvalidArgument naming
  // env.name, unless the request has wait_for_env: the job is then stored
  // unbound and waits, PENDING with the reason in its status, until the
  // environment is offered (and is then resolved, or FAILED with the
  // resolution's error). Several builds of the environment on offer:
  // InvalidArgument naming env.name and listing them.
  absl::StatusOr<std::string> Submit(const JobRequest& request);

  // Wakes the jobs that wait for their environment or for workers (the
  // catalog changed).
  void NotifyEnvironmentsChanged();

  // NotFound for an unknown id.
  absl::StatusOr<Job> GetJob(const std::string& id);
  absl::StatusOr<std::vector<JobSummary>> ListJobs();
  // FailedPrecondition for a job already in a final state.
  absl::StatusOr<Job> Cancel(const std::string& id);
  // Removes a finished job (succeeded, failed, cancelled) from the store:
  // spec, history and checkpoint, atomically; afterwards it is NotFound.
  // FailedPrecondition ("cancel it first") for an unfinished job.
  absl::Status Delete(const std::string& id);
  // Schedules a cancelled job again: it continues from its last committed
  // iteration (what the cancel committed), so its history ends as an
  // uninterrupted run's would, bit for bit. FailedPrecondition for any
  // other state, or when it no longer fits this coordinator's limits (it
  // then stays cancelled).
  absl::StatusOr<Job> Resume(const std::string& id);
  // A new job continuing finished job `id`'s last state (its checkpoint:
  // distribution, lambda, previous mean return, optimizer state) for
  // `iterations` more iterations. Its spec is the parent's with
  // iterations = P + `iterations` (P: the parent's iterations done) and
  // `name` ("" keeps the parent's), and its iterations are numbered P, P+1,
  // ... on the parent's random streams: the fork's history equals
  // iterations [P, P + iterations) of one uninterrupted run of its spec.
  // InvalidArgument for iterations < 1 or past the iterations limit;
  // FailedPrecondition for an unfinished parent or one with no iteration.
  absl::StatusOr<Job> Fork(const std::string& id, int64_t iterations, const std::string& name);
  // Every committed and published record, in order.
  absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id);
  // At most `max_records` records of job `id` from iteration `from` on, in
  // order, with `fields`: the committed ones from the store (its read
  // connection), then the published ones not yet committed from memory.
  // NotFound for an unknown id.
  absl::StatusOr<std::vector<IterationRecord>> HistoryPage(const std::string& id, int64_t from,
                                                           int64_t max_records,
                                                           RecordFields fields);
  // FailedPrecondition unless the job succeeded.
  absl::StatusOr<TrainingResult> Result(const std::string& id);

  // A cursor over job `id` from `start`; `wake` is called (from a manager
  // or trainer thread, with no lock of the manager held) whenever a new
  // event may be ready. `wake` must be cheap and must not destroy the
  // cursor. NotFound for an unknown id.
  absl::StatusOr<std::unique_ptr<WatchCursor>> OpenWatch(const std::string& id, WatchStart start,
                                                         std::function<void()> wake);

  // Blocking form of OpenWatch: emits every event until the job is final
  // (OK), `emit` returns false or `stop()` is true (Cancelled; checked at
  // least every 250 ms), or the manager shuts down (Unavailable).
  absl::Status Watch(const std::string& id, int64_t from_iteration,
                     const std::function<bool(const JobEvent&)>& emit,
                     const std::function<bool()>& stop);

  // Commits every published iteration now and returns when it is
  // committed (or the store failed: the error).
  absl::Status Flush();

  // Stops every job at its next iteration boundary (an in-flight dispatch
  // is abandoned: the iteration is recomputed on resume), commits what was
  // published and joins the threads. Jobs keep their non-final state so
  // that the next Recover() resumes them. Idempotent.
  void Shutdown();

  // For /metrics: iterations published (every job's, since this manager
  // started; recomputed ones after a restart count again), and the wall
  // time of every commit to the store (a group commit of every job's
  // iterations, or one iteration under --commit-interval-ms 0), in seconds.
  const metrics::Counter& iterations_published() const { return iterations_published_; }
  const metrics::Histogram& commit_seconds() const { return committer_.commit_seconds(); }

  // What the store's writes say about it (store_health.h): every write of
  // the manager's parts goes through it. While it is degraded, the status
  // of every job that is not final carries StoreHealth::PauseReason.
  StoreHealth& store_health() { return store_health_; }

 private:
  // Starts the committer and the notifier with the first live job.
  void StartThreads();
  // Unavailable once shutting down or stepped down; OK otherwise.
  absl::Status Accepting();
  // The store fenced this coordinator off (JobCommitter's on_fenced): every
  // job stops where it is and nothing more is written.
  void StepDown(const absl::Status& why);
  // Marks every live job stopping and wakes its watchers (Shutdown and
  // StepDown). Returns the jobs.
  std::vector<std::shared_ptr<LiveJob>> StopJobs();
  // Makes `job` live in `phase` and starts the threads; false when
  // shutting down (it stays stored: the next Recover() runs it).
  bool Schedule(std::shared_ptr<LiveJob> job, JobScheduler::Phase phase, int64_t memory_bytes);
  // A live job's status, and why it is where it is (queued, parked, the
  // store paused: Job::reason). Caller holds job.mu.
  Job View(const LiveJob& job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(job.mu);
  std::string Reason(const LiveJob& job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(job.mu);
  // Recover() for one stored unfinished job: the live job to schedule, or
  // null when it cannot be resumed (then marked FAILED).
  std::shared_ptr<LiveJob> Recoverable(const std::string& id, JobScheduler::Phase* phase,
                                       int64_t* memory_bytes);
  // Commits a cancelled live job's published iterations, waiting while the
  // store is unavailable; iterations the store refuses are dropped (the
  // job is cancelled at its last committed one). The store's error when
  // fenced, or unavailable past shutdown.
  absl::Status FlushForCancel(LiveJob* job);
  // Cancel of a job that is not live (this coordinator is shutting down).
  absl::StatusOr<Job> CancelStored(const std::string& id);
  // FailedPrecondition naming the state when a live job `id` exists
  // ("only ... can be <verb>"), OK otherwise.
  absl::Status RequireNotLive(const std::string& id, const std::string& only);

  StoreHealth store_health_;
  MonitoredJobStore monitored_store_;  // the store, every write observed by store_health_
  JobStore* const store_;              // &monitored_store_
  Clock* const clock_;
  const JobManagerOptions options_;
  // Runs every job's estimator chunks (options_.estimator_threads threads).
  const std::unique_ptr<ThreadPool> estimator_pool_;
  metrics::Counter iterations_published_;

  // Serializes the store-state changes of jobs that are not live (Cancel of
  // a stored job, Delete, Resume, Fork), so that e.g. a resume and a cancel
  // of the same stored job cannot interleave.
  absl::Mutex lifecycle_mu_;
  absl::Mutex mu_;
  bool shutting_down_ ABSL_GUARDED_BY(mu_) = false;
  bool threads_started_ ABSL_GUARDED_BY(mu_) = false;
  absl::Status fenced_ ABSL_GUARDED_BY(mu_);  // why it stepped down; OK while it did not

  WatchHub hub_;
  JobCommitter committer_;
  JobScheduler scheduler_;
  JobExecutor executor_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_MANAGER_H_
