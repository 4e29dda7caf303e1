// The coordinator's jobs: submission, one trainer thread per running job,
// durable progress, cancellation, and change notification for watchers.
//
// Each job's trainer is the core's Trainer with a DispatcherBackend, so its
// records are bit-identical to `rpgpe local` for the same spec and seed.
// After every iteration the record and the trainer state to continue from
// are committed to the JobStore in one transaction; Recover() restarts
// every unfinished job from its last committed iteration.
//
// Thread safety: all public methods may be called concurrently.
#ifndef RPGPE_SERVER_JOB_MANAGER_H_
#define RPGPE_SERVER_JOB_MANAGER_H_

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/statusor.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "server/clock.h"
#include "server/dispatcher.h"
#include "server/job_store.h"

namespace rpgpe {

struct JobManagerOptions {
  int max_running_jobs = 256;  // jobs training at once; others stay PENDING
};

class JobManager {
 public:
  // store, dispatcher and clock must outlive the manager.
  JobManager(JobStore* store, Dispatcher* dispatcher, Clock* clock, JobManagerOptions options = {});
  ~JobManager();  // Shutdown()

  // Starts a trainer thread for every job not in a final state.
  absl::Status Recover();

  // Validates the spec (InvalidArgument naming the field), stores it resolved
  // (every default made explicit) and starts it. Returns the job id.
  absl::StatusOr<std::string> Submit(const v1::JobSpec& spec);

  absl::StatusOr<v1::Job> GetJob(const std::string& id);
  absl::StatusOr<std::vector<v1::JobSummary>> ListJobs();
  // FailedPrecondition for a job already in a final state.
  absl::StatusOr<v1::Job> Cancel(const std::string& id);
  absl::StatusOr<std::vector<v1::IterationRecord>> History(const std::string& id);
  // FailedPrecondition unless the job succeeded.
  absl::StatusOr<v1::JobResult> Result(const std::string& id);

  // Emits every record from `from_iteration` on and every state change,
  // until the job is final (OK), `emit` returns false or `stop()` is true
  // (Cancelled). NotFound for an unknown id.
  absl::Status Watch(const std::string& id, int64_t from_iteration,
                     const std::function<bool(const v1::WatchJobEvent&)>& emit,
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
    std::thread thread;
  };

  void StartJob(const std::string& id);
  void RunJob(Runtime* runtime);
  absl::Status RunTraining(Runtime* runtime);
  void NotifyEvent();
  v1::Job ToJobProto(const StoredJob& stored) const;

  JobStore* const store_;
  Dispatcher* const dispatcher_;
  Clock* const clock_;
  const JobManagerOptions options_;

  std::mutex mu_;
  std::condition_variable events_cv_;
  int64_t event_version_ = 0;                                 // GUARDED_BY(mu_)
  std::map<std::string, std::unique_ptr<Runtime>> runtimes_;  // GUARDED_BY(mu_)
  bool shutting_down_ = false;                                // GUARDED_BY(mu_)
  std::condition_variable slots_cv_;
  int running_jobs_ = 0;  // GUARDED_BY(mu_)
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_MANAGER_H_
