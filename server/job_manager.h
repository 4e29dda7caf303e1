// The coordinator's jobs: submission, one trainer thread per running job,
// durable progress, cancellation, and change notification for watchers.
//
// Each job's trainer is the core's Trainer with a backend from the
// RolloutBackendFactory (the dispatcher's, in the coordinator), so its
// records are bit-identical to `rpgpe local` for the same spec and seed.
// After every iteration the record and the trainer state to continue from
// are committed to the JobStore in one transaction; Recover() restarts
// every unfinished job from its last committed iteration.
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
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "common/job.h"
#include "common/job_spec.h"
#include "common/trainer.h"
#include "server/clock.h"
#include "server/environment_catalog.h"
#include "server/job_backend.h"
#include "server/job_limits.h"
#include "server/job_store.h"

namespace rpgpe {

struct JobManagerOptions {
  int max_running_jobs = 256;  // jobs training at once; others stay PENDING
  // Memory and message limits every job must fit (job_limits.h); no limits
  // by default (the coordinator sets them from the machine).
  JobLimits limits;
  // Where a job's environment descriptor comes from: the coordinator's is
  // the catalog of its live workers; unset, EnvironmentRegistry::Global()
  // (LocalEnvironmentLookup), as tests without workers use.
  EnvironmentLookup environments;
};

class JobManager {
 public:
  // `store` and `clock` must outlive the manager; `backends` is called once
  // per run of a job.
  JobManager(JobStore* store, RolloutBackendFactory backends, Clock* clock,
             JobManagerOptions options = {});
  ~JobManager();  // Shutdown()

  // Starts a trainer thread for every job not in a final state. A job that
  // cannot be resumed (its stored spec does not decode, or it no longer
  // fits this coordinator's limits) is marked FAILED with the reason; only
  // a store that cannot be read at all fails Recover.
  absl::Status Recover();

  // Resolves the request against the descriptor of its environment that
  // the lookup finds (ResolveJobSpec: InvalidArgument naming the field),
  // checks it against the limits (InvalidArgument naming samples or d and
  // the limit), stores the resolved spec and starts the job. Returns its id.
  // An environment that is not offered is InvalidArgument naming env.name,
  // unless the request has wait_for_env: the job is then stored unbound and
  // waits, PENDING with the reason in its status, until the environment is
  // offered (and is then resolved, or FAILED with the resolution's error).
  // Several builds of the environment on offer: InvalidArgument naming
  // env.name and listing them.
  absl::StatusOr<std::string> Submit(const JobRequest& request);

  // Wakes the jobs that wait for their environment (the catalog changed).
  void NotifyEnvironmentsChanged();

  // NotFound for an unknown id.
  absl::StatusOr<Job> GetJob(const std::string& id);
  absl::StatusOr<std::vector<JobSummary>> ListJobs();
  // FailedPrecondition for a job already in a final state.
  absl::StatusOr<Job> Cancel(const std::string& id);
  absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id);
  // FailedPrecondition unless the job succeeded.
  absl::StatusOr<TrainingResult> Result(const std::string& id);

  // Emits every record from `from_iteration` on and every state change,
  // until the job is final (OK), `emit` returns false or `stop()` is true
  // (Cancelled), or the manager shuts down (Unavailable). NotFound for an
  // unknown id.
  absl::Status Watch(const std::string& id, int64_t from_iteration,
                     const std::function<bool(const JobEvent&)>& emit,
                     const std::function<bool()>& stop);

  // Stops every trainer at its next iteration boundary (or in-flight
  // dispatch) and joins them. Jobs keep their non-final state so that the
  // next Recover() resumes them. Idempotent.
  void Shutdown();

 private:
  struct Runtime {
    std::string id;
    std::atomic<bool> stop{false};
    std::atomic<bool> cancelled{false};
    std::atomic<bool> finished{false};
    int64_t memory_bytes = 0;  // reserved while running (EstimateJobMemory)
    std::string reason;        // why it waits, when it does (GUARDED_BY the manager's mu_)
    std::thread thread;
  };

  void StartJob(const std::string& id, int64_t memory_bytes);
  void RunJob(Runtime* runtime);
  absl::Status RunTraining(Runtime* runtime);
  void NotifyEvent();
  Job ToJob(const StoredJob& stored);
  // The job's memory estimate under the limits, or why it does not fit.
  absl::StatusOr<int64_t> Admit(const JobSpec& spec) const;
  // Waits until the environment of the stored job `stored` (unbound) is
  // offered, binds its spec, checks the limits and stores it. OK with
  // runtime->memory_bytes set; Cancelled when the job stops first; the
  // binding's or the limits' error otherwise (the job then fails).
  absl::Status BindWhenOffered(Runtime* runtime, StoredJob stored);

  JobStore* const store_;
  const RolloutBackendFactory backends_;
  Clock* const clock_;
  const JobManagerOptions options_;

  absl::Mutex mu_;
  int64_t event_version_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t catalog_version_ ABSL_GUARDED_BY(mu_) = 0;  // NotifyEnvironmentsChanged calls
  std::map<std::string, std::unique_ptr<Runtime>> runtimes_ ABSL_GUARDED_BY(mu_);
  bool shutting_down_ ABSL_GUARDED_BY(mu_) = false;
  int running_jobs_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t reserved_bytes_ ABSL_GUARDED_BY(mu_) = 0;  // of the running jobs

 public:
  // At most `max_records` committed records of job `id` from iteration
  // `from` on, in order, with `fields` (the store's HistoryRange, read
  // through its read-only connection). NotFound for an unknown id.
  absl::StatusOr<std::vector<IterationRecord>> HistoryPage(const std::string& id, int64_t from,
                                                           int64_t max_records,
                                                           RecordFields fields);
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_MANAGER_H_
