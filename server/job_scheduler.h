// Which live job runs when, and on which thread: the job manager's trainer
// pool and admission.
//
// A fixed pool of `trainer_threads` threads runs the work of every live
// job. Admitted jobs wait in one FIFO run queue; a thread takes the job at
// its head, runs ONE unit of its work (the WorkFn: bind, start, or one
// iteration) and puts the job back at the tail. So with J runnable jobs
// every job runs one iteration per round of J iterations, whatever its
// length: a long job never starves a short one (fairness is by iterations,
// not by time).
//
// A job's phase:
//   kUnbound   waits for its environment: it is in the run queue only to
//              try binding (at once, and whenever the catalog changes);
//   kQueued    bound; waits for a slot (max_running_jobs) or for memory
//              (max_total_bytes), first fit in creation order;
//   kRunnable  admitted (holds a slot and its memory); in the run queue or
//              on a pool thread;
//   kParked    admitted, but no worker can take its chunks: no thread until
//              the catalog changes (and every second, as a backstop);
//   kDone      retired (final): no longer live here.
// A kRunnable job may also be *awaiting a batch*: its unit of work started
// an asynchronous evaluation (RolloutBackend::EvaluateAsync) and gave its
// thread back (AwaitCompletion); it is in no queue and on no thread until
// the evaluation's completion puts it back at the run queue's tail
// (Resume). So a pool thread runs only a job's own CPU work (its
// estimate and step), never a wait for its workers, and any number of jobs
// may have batches in flight whatever trainer_threads is.
// A job holds a pool thread only while one unit of its work is in flight,
// and is on at most one thread at a time; while it is, that thread owns
// the job's backend, trainer and run state (live_job.h); while it awaits a
// batch, the evaluation in flight does.
//
// Thread safety: all methods may be called concurrently. Lock order: the
// scheduler's lock is taken after a job's `mu` (QueuedReason is called
// with it held) and never calls out with its lock held, except WorkFn,
// which runs with no lock.
#ifndef RPGPE_SERVER_JOB_SCHEDULER_H_
#define RPGPE_SERVER_JOB_SCHEDULER_H_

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
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "server/live_job.h"

namespace rpgpe {

struct JobSchedulerOptions {
  int trainer_threads = 32;    // >= 1
  int max_running_jobs = 256;  // jobs admitted at once
  // Memory all admitted jobs may reserve together; <= 0: no limit. A job
  // alone is always admitted (its own size was checked at submission).
  int64_t max_total_bytes = 0;
  // How often parked and unbound jobs are retried without a catalog
  // change (a backstop for changes nobody reported), by an idle pool
  // thread.
  int backstop_ms = 1000;
};

class JobScheduler {
 public:
  enum class Phase { kUnbound, kQueued, kRunnable, kParked, kDone };

  // One unit of work on `job`, on a pool thread, with no scheduler lock
  // held; `phase` is its phase when the thread took it (kUnbound or
  // kRunnable). The work ends it in one of: still kRunnable (back to the
  // queue's tail), Park(), Retire(), or for kUnbound: Bind() or nothing
  // (it waits for the catalog).
  using WorkFn = std::function<void(const std::shared_ptr<LiveJob>& job, Phase phase)>;

  JobScheduler(JobSchedulerOptions options, WorkFn work);
  ~JobScheduler();  // Shutdown()

  // Makes `job` live in `phase` (kUnbound: tries to bind at once; kQueued:
  // waits for admission, with `memory_bytes` to reserve) and starts the
  // threads on first use. False (nothing changes) once shutting down, or
  // when a job with its id is live already.
  bool Add(std::shared_ptr<LiveJob> job, Phase phase, int64_t memory_bytes);
  // kUnbound -> kQueued with `memory_bytes`, admitted when it fits. False
  // when the job is no longer unbound (retired meanwhile).
  bool Bind(const LiveJob& job, int64_t memory_bytes);
  // kRunnable -> kParked (from the thread working on it).
  void Park(const LiveJob& job);
  // From the thread working on `job`: it is about to start an
  // asynchronous evaluation and will give the job up when its unit of work
  // returns, unless the completion came first (Awaiting). Until Resume
  // nobody else runs it.
  void AwaitCompletion(const LiveJob& job);
  // From the thread working on `job`, after AwaitCompletion: true while the
  // completion has not come (the thread must then return without touching
  // the job's run state); false once Resume ran (the job is the thread's
  // again: it may go on at once).
  bool Awaiting(const LiveJob& job);
  // The evaluation `job` awaited completed (any thread): the job goes back
  // to the run queue's tail, or to the thread still working on it. For a
  // job retired meanwhile, the last of them to let go drops its trainer
  // and backend.
  void Resume(const std::shared_ptr<LiveJob>& job);
  // kDone: releases its slot and memory (admitting whoever fits now) and
  // forgets it. Returns true when a pool thread is still working on it or
  // it awaits a batch: the last of those to let go then drops its trainer
  // and backend; false when the caller may (nobody else will touch them).
  bool Retire(const LiveJob& job);

  // When `job` is live and nobody holds it (no thread, no evaluation: after
  // Shutdown, every live job), moves its trainer, backend and iteration into
  // the out-params under the scheduler's lock, for the caller to drop off
  // it; true when it did. A Retire racing it then finds them gone, never
  // half taken.
  bool TakeUnheld(const std::shared_ptr<LiveJob>& job, std::unique_ptr<Trainer>* trainer,
                  std::unique_ptr<RolloutBackend>* backend,
                  std::unique_ptr<IterationInProgress>* iteration);

  // The live job with `id`, or null.
  std::shared_ptr<LiveJob> Find(const std::string& id);
  // Every live job, in id order.
  std::vector<std::shared_ptr<LiveJob>> LiveJobs();
  // Why a kQueued job waits ("waiting for a slot: ...", "waiting for
  // coordinator memory: ..."); nullopt in every other phase.
  std::optional<std::string> QueuedReason(const LiveJob& job);

  // The catalog changed: parked and unbound jobs try again.
  void EnvironmentsChanged();
  // Returns when no pool thread works on a retired job `id` any more and
  // no evaluation holds it (a cancelled job's abandoned iteration or
  // batch), or the scheduler shuts down.
  void AwaitDrained(const std::string& id);

  // Stops taking work: Add refuses, threads stop at their unit's end.
  // Returns the jobs live at that moment (they stay live). Idempotent.
  std::vector<std::shared_ptr<LiveJob>> BeginShutdown();
  // BeginShutdown, then joins the threads and waits for every evaluation
  // that holds a job, live or retired, to be resumed (interrupted jobs'
  // evaluations end within the dispatcher's poll). Idempotent.
  void Shutdown();

 private:
  struct Slot {
    std::shared_ptr<LiveJob> job;
    Phase phase = Phase::kUnbound;
    bool on_thread = false;    // a pool thread works on it
    bool awaiting = false;     // an asynchronous evaluation holds it (AwaitCompletion)
    bool admitted = false;     // holds a slot and memory_bytes
    int64_t memory_bytes = 0;  // to reserve when admitted
    int64_t seen_catalog = 0;  // catalog_version_ when its work began
  };

  void TrainerLoop();
  // Waits for work in the run queue (or shutdown); runs the backstop
  // (RetryWaitingLocked every backstop_ms) while it waits.
  void AwaitWorkLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // After a unit of work: where the job goes next. Returns the trainer
  // and backend of a job retired meanwhile, for the caller to drop off
  // the lock.
  void Placed(const std::shared_ptr<LiveJob>& job, std::unique_ptr<Trainer>* trainer,
              std::unique_ptr<RolloutBackend>* backend,
              std::unique_ptr<IterationInProgress>* iteration) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // A holder of retired `job` lets go; the last one takes its trainer and
  // backend (and the iteration it was on) for the caller to drop off the
  // lock.
  void LetGoLocked(const std::shared_ptr<LiveJob>& job, std::unique_ptr<Trainer>* trainer,
                   std::unique_ptr<RolloutBackend>* backend,
                   std::unique_ptr<IterationInProgress>* iteration)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  Slot* FindSlotLocked(const LiveJob& job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Puts a job that is not on a thread into the run queue (kParked becomes
  // kRunnable), once.
  void EnqueueLocked(Slot* slot) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Admits queued jobs in creation order while slots and memory allow.
  void AdmitLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Parked and unbound jobs not on a thread back into the run queue.
  void RetryWaitingLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void StartThreadsLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const JobSchedulerOptions options_;
  const WorkFn work_;

  absl::Mutex mu_;  // after a job's mu (see above)
  std::map<std::string, Slot> live_ ABSL_GUARDED_BY(mu_);
  std::deque<std::shared_ptr<LiveJob>> run_queue_ ABSL_GUARDED_BY(mu_);
  std::deque<std::shared_ptr<LiveJob>> admission_queue_ ABSL_GUARDED_BY(mu_);  // kQueued, FIFO
  int running_jobs_ ABSL_GUARDED_BY(mu_) = 0;                                  // admitted
  int64_t reserved_bytes_ ABSL_GUARDED_BY(mu_) = 0;  // of the admitted jobs
  int64_t catalog_version_ ABSL_GUARDED_BY(mu_) = 0;
  // Ids of retired jobs a pool thread still works on or an evaluation
  // still holds (Retire while on_thread or awaiting): how many of them;
  // erased when the last lets go.
  std::map<std::string, int> draining_ ABSL_GUARDED_BY(mu_);
  // Evaluations in flight that hold a job (AwaitCompletion, not yet
  // Resume), whether it is still live or was retired meanwhile.
  int awaited_ ABSL_GUARDED_BY(mu_) = 0;
  bool shutting_down_ ABSL_GUARDED_BY(mu_) = false;
  bool threads_started_ ABSL_GUARDED_BY(mu_) = false;
  absl::Time next_backstop_ ABSL_GUARDED_BY(mu_);
  std::vector<std::thread> pool_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_SCHEDULER_H_
