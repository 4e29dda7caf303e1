// The coordinator's jobs: submission, a shared pool of trainer threads,
// group-committed progress, status from memory, cancellation, and push
// notification of watchers.
//
// Each job's trainer is the core's Trainer with a backend from the
// RolloutBackendFactory (the dispatcher's, in the coordinator), so its
// records are bit-identical to `rpgpe local` for the same spec and seed.
//
// Scheduling. A fixed pool of `trainer_threads` threads runs the iterations
// of every admitted job. Admitted jobs wait in one FIFO run queue; a thread
// takes the job at its head, runs ONE iteration and puts the job back at the
// tail. So with J runnable jobs every job runs one iteration per round of J
// iterations, whatever its length: a long job never starves a short one
// (fairness is by iterations, not by time). A pending job (waiting for a
// slot, for memory, or for its environment) holds no thread; a job whose
// chunks find no worker is parked (WAITING_FOR_WORKERS, no thread) until the
// catalog changes, and retried every second as a backstop. A job holds a
// pool thread only while one of its iterations is in flight.
//
// Durability by determinism. An iteration is a pure function of the job's
// spec and the state before it (trainer.h). So the manager publishes an
// iteration (to watchers and status) as soon as it is computed, and commits
// published iterations to the JobStore in groups: every `commit_interval_ms`
// one transaction takes every job's published, uncommitted iterations.
// The promise:
//   * a record a client has seen is never changed: after a crash, the job
//     resumes from its last committed iteration and recomputes the rest,
//     bit for bit (the record's `seconds`, wall time, is not part of it);
//   * state changes a user asked for (cancel) and final states (succeeded,
//     failed) are committed, with every iteration before them, before they
//     are reported;
//   * with commit_interval_ms == 0 (strict), an iteration is committed
//     before it is published.
// A job publishes at most max_uncommitted_iterations, or about 16 MiB of
// records, ahead of the store.
//
// Reads. GetJob, ListJobs and Watch are served from the manager's live
// state; the store is read only for jobs that are not live (finished
// before this process, or since), through its read connection.
//
// Watching. OpenWatch returns a cursor over a job's records and state
// changes; the manager calls the cursor's wake function when something new
// is there (O(1) per watcher per iteration; the watcher pulls with Next()).
// Recent records come from memory; older ones are paged from the store.
//
// Example (as in tests/job_manager_test.cc):
//   auto store = OpenSqliteJobStore(":memory:");
//   JobManager jobs(store->get(), [](const JobRunContext&) {
//     return std::make_unique<InProcessBackend>(1);
//   }, &clock);
//   absl::StatusOr<std::string> id = jobs.Submit(request);
//   jobs.Watch(*id, 0, [](const JobEvent& e) { ...; return true; }, nullptr);
//
// Thread safety: all public methods may be called concurrently.
#ifndef RPGPE_SERVER_JOB_MANAGER_H_
#define RPGPE_SERVER_JOB_MANAGER_H_

#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "common/job.h"
#include "common/job_spec.h"
#include "common/thread_pool.h"
#include "common/trainer.h"
#include "net/metrics.h"
#include "server/clock.h"
#include "server/environment_catalog.h"
#include "server/job_backend.h"
#include "server/job_limits.h"
#include "server/job_store.h"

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
};

class JobManager {
 private:
  struct LiveJob;

 public:
  // Where a watch starts: at `from_iteration`, or, with `tail` set, at the
  // last `tail` published iterations (max of the two).
  struct WatchStart {
    int64_t from_iteration = 0;
    std::optional<int64_t> tail;
  };

  // A watcher's cursor over one job. Next() returns the events in order:
  // the records from the start on, one at a time, then a state event when
  // the state (or the reason it waits) changed since the last one; the
  // first state event comes once the records published at opening are
  // returned. Destroying the cursor stops the wake calls. Thread safety:
  // one thread at a time per cursor.
  class WatchCursor {
   public:
    enum class Kind { kEvent, kNothingYet, kDone };
    struct Step {
      Kind kind = Kind::kNothingYet;
      JobEvent event;     // for kEvent
      bool more = false;  // for kEvent: another event is ready right after this one
    };
    ~WatchCursor();
    // kEvent with the next event; kNothingYet when none is ready (wake is
    // called when one is); kDone once the job is final and every event was
    // returned. Unavailable when the manager shuts down; the store's error
    // when an older record cannot be read.
    absl::StatusOr<Step> Next();

   private:
    friend class JobManager;
    WatchCursor() = default;
    JobManager* manager_ = nullptr;
    std::shared_ptr<LiveJob> job_;  // null for a job that is not live (stored_)
    std::string id_;
    int64_t next_ = 0;  // the next record to return
    int64_t seen_state_version_ = -1;
    bool final_sent_ = false;
    bool sent_whole_job_ = false;  // later record events carry a summary
    // For a job that is not live: its stored form.
    std::optional<StoredJob> stored_;
    std::deque<IterationRecord> buffer_;  // records read ahead from the store
  };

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
  const metrics::Histogram& commit_seconds() const { return commit_seconds_; }

 private:
  // Where a live job is in its life (GUARDED_BY mu_).
  enum class Phase {
    kUnbound,   // waits for its environment to be offered
    kQueued,    // bound; waits for a slot or memory
    kRunnable,  // admitted; in the run queue or on a pool thread
    kParked,    // admitted; no worker can take its chunks
    kDone,      // final (retired: no longer in live_)
  };

  struct LiveJob {
    // Immutable after creation, except spec (bound once, before kQueued).
    std::string id;
    std::string name;
    int64_t created_unix_ms = 0;
    int64_t first_iteration = 0;  // a fork's first iteration (StoredJob)
    std::string forked_from;

    // GUARDED_BY the manager's mu_.
    JobSpec spec;
    JobState state = JobState::kPending;
    std::string error;
    std::string reason;  // why it waits (unbound or parked; kQueued: QueuedReasonLocked)
    int64_t updated_unix_ms = 0;
    Phase phase = Phase::kUnbound;
    bool on_thread = false;                  // a pool thread works on it
    bool admitted = false;                   // holds a slot and memory_bytes
    int64_t memory_bytes = 0;                // EstimateJobMemory, once bound
    int64_t published = 0;                   // iterations 0..published-1 published
    int64_t committed = 0;                   // iterations 0..committed-1 in the store
    std::optional<TrainerState> checkpoint;  // the state after the last published one
    // Records [ring_first, published), as published (shared, never
    // changed); holds at least every uncommitted record.
    std::deque<std::shared_ptr<const IterationRecord>> ring;
    int64_t ring_first = 0;
    int64_t ring_bytes = 0;  // RecordBytes of the ring's records
    std::optional<TrainingResult> result;
    int64_t state_version = 0;  // bumped on every state or reason change
    std::vector<WatchCursor*> watchers;
    std::vector<std::function<void()>*> wakes;  // parallel to watchers

    // Set by Cancel/Shutdown/park; the backend polls it (JobRunContext::stop).
    std::atomic<bool> interrupt{false};
    bool cancel_requested = false;  // GUARDED_BY mu_
    bool park_requested = false;    // GUARDED_BY mu_: no workers; park after this try
    // Owned by the pool thread that works on the job (on_thread), or idle.
    std::unique_ptr<RolloutBackend> backend;
    std::unique_ptr<Trainer> trainer;
    TrainerState run_state;
    bool started = false;      // backend, trainer and run_state are set up
    int64_t seen_catalog = 0;  // GUARDED_BY mu_: catalog_version_ when its work began
  };

  // Pool thread body.
  void TrainerLoop();
  // Committer thread body: group commits, parked/unbound backstop.
  void CommitterLoop();
  // One unit of work on `job` (off mu_): bind, start, or one iteration.
  void Work(const std::shared_ptr<LiveJob>& job);
  void TryBind(const std::shared_ptr<LiveJob>& job);
  // Sets up backend and trainer; error fails the job.
  absl::Status StartTraining(const std::shared_ptr<LiveJob>& job);
  // Why a kQueued job waits.
  std::string QueuedReasonLocked(const LiveJob& job) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void RunOneIteration(const std::shared_ptr<LiveJob>& job);
  // True when `status` (of an iteration or the final test) is the dispatcher
  // giving up for want of workers: the job is then parked.
  bool MaybePark(const std::shared_ptr<LiveJob>& job, const absl::Status& status);
  // Finishes a job whose last iteration was published.
  void FinishJob(const std::shared_ptr<LiveJob>& job);
  // Marks the job FAILED (after committing what it published).
  void FailJob(const std::shared_ptr<LiveJob>& job, const std::string& error);
  // Releases the slot, drops the trainer, phase kDone, removes from live_.
  void RetireLocked(const std::shared_ptr<LiveJob>& job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Drops committed records from the ring's front while it holds more than
  // its budget; uncommitted records always stay. Caller holds mu_.
  static void TrimRing(LiveJob* job);
  // Appends the published records [from, min(to, published)) of `job` that
  // the ring holds (from the first one on: stops at one it no longer has).
  // Caller holds mu_.
  static void AppendPublished(const LiveJob& job, int64_t from, int64_t to, RecordFields fields,
                              std::vector<IterationRecord>* records);
  // Admits queued jobs in creation order while slots and memory allow.
  void AdmitLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void EnqueueLocked(const std::shared_ptr<LiveJob>& job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Bumps the job's state_version and collects its wakes into *wakes.
  void ChangedLocked(LiveJob* job, std::vector<std::function<void()>>* wakes)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void CollectWakesLocked(LiveJob* job, std::vector<std::function<void()>>* wakes)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Sets the state in the store and in memory; wakes the watchers.
  absl::Status SetState(const std::shared_ptr<LiveJob>& job, JobState state,
                        const std::string& error);
  // Commits one group: every live job's uncommitted published iterations.
  absl::Status CommitRound();
  absl::StatusOr<int64_t> Admit(const JobSpec& spec) const;
  std::shared_ptr<LiveJob> NewLiveJob(const StoredJob& stored);
  // A stored unfinished job made live and queued (bound: admission queue;
  // unbound: waits for its environment). Caller holds mu_.
  void ScheduleLocked(const std::shared_ptr<LiveJob>& job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Waits while a retired job `id` is still on a pool thread (a cancelled
  // job's abandoned iteration), so that Delete/Resume never race it.
  void AwaitDrainedLocked(const std::string& id) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  Job ToJobLocked(const LiveJob& job) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  static Job ToJob(const StoredJob& stored);
  std::shared_ptr<LiveJob> FindLive(const std::string& id);
  absl::StatusOr<WatchCursor::Step> NextEvent(WatchCursor* watch);
  absl::StatusOr<WatchCursor::Step> NextStoredEvent(WatchCursor* watch);
  void Unregister(WatchCursor* watch);

  JobStore* const store_;
  const RolloutBackendFactory backends_;
  Clock* const clock_;
  const JobManagerOptions options_;
  // Runs every job's estimator chunks (options_.estimator_threads threads).
  const std::unique_ptr<ThreadPool> estimator_pool_;
  metrics::Counter iterations_published_;
  // 0.1 ms to 3.3 s.
  metrics::Histogram commit_seconds_{metrics::Histogram::ExponentialBounds(0.0001, 2, 16)};

  absl::Mutex mu_;
  std::map<std::string, std::shared_ptr<LiveJob>> live_ ABSL_GUARDED_BY(mu_);
  std::deque<std::shared_ptr<LiveJob>> run_queue_ ABSL_GUARDED_BY(mu_);
  std::deque<std::shared_ptr<LiveJob>> admission_queue_ ABSL_GUARDED_BY(mu_);  // kQueued, FIFO
  bool shutting_down_ ABSL_GUARDED_BY(mu_) = false;
  int running_jobs_ ABSL_GUARDED_BY(mu_) = 0;        // admitted
  int64_t reserved_bytes_ ABSL_GUARDED_BY(mu_) = 0;  // of the admitted jobs
  int64_t catalog_version_ ABSL_GUARDED_BY(mu_) = 0;
  bool flush_requested_ ABSL_GUARDED_BY(mu_) = false;
  // Ids of retired jobs a pool thread still works on (RetireLocked while
  // on_thread); erased when the thread lets go.
  std::map<std::string, int> draining_ ABSL_GUARDED_BY(mu_);
  // Serializes the store-state changes of jobs that are not live (Cancel of
  // a stored job, Delete, Resume, Fork), so that e.g. a resume and a cancel
  // of the same stored job cannot interleave.
  absl::Mutex lifecycle_mu_ ABSL_ACQUIRED_BEFORE(mu_);
  std::vector<std::thread> pool_;
  std::thread committer_;
  // Wakes of watchers run here, off the trainer threads (a wake may encode
  // and send an event).
  void NotifierLoop();
  void Notify(std::vector<std::function<void()>> wakes);
  std::thread notifier_;
  absl::Mutex notify_mu_;
  std::vector<std::function<void()>> notify_queue_ ABSL_GUARDED_BY(notify_mu_);
  bool notify_running_ ABSL_GUARDED_BY(notify_mu_) = false;
  bool notify_stop_ ABSL_GUARDED_BY(notify_mu_) = false;
  absl::Mutex commit_mu_;         // one commit round at a time (committer, Flush, strict mode)
  bool threads_started_ = false;  // GUARDED_BY mu_
  void StartThreadsLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_MANAGER_H_
