// What the job store's writes say about it: writable, degraded (writes fail
// for a reason that may pass: a full disk, an I/O error, a lock held too
// long) or fenced (this coordinator no longer owns the file: deleted,
// replaced, taken over). For the health service, /metrics and the reason
// in a job's status.
//
// MonitoredJobStore forwards every call to its target and reports the
// result of every write (and CheckFile's when it says fenced: a stat that
// succeeds says nothing about writes) to a StoreHealth:
//   * Unavailable                 -> degraded (the error kept, with since when);
//   * StoreFencedError            -> fenced (sticky: a fenced store never
//                                    becomes writable again in this process);
//   * OK                          -> writable again, unless fenced;
//   * any other error (a bad id, a refused batch) says nothing about the
//     store and changes nothing.
// Nothing is retried here: the committer and the executor retry
// unavailable writes (job_committer.h); the first one that succeeds makes
// the store writable again, and a degraded store stays degraded until some
// write succeeds.
//
// Example:
//   StoreHealth health(clock);
//   MonitoredJobStore store(sqlite_store.get(), &health);
//   health.SetListener([](const StoreHealthView& v) { ... set health status ... });
//
// Thread safety: every method may be called concurrently. The listener is
// called on the thread whose write changed the condition, never
// concurrently with itself and always with the latest view (a change that
// races another is reported once, as the later one left it), with no lock
// of the caller's held by StoreHealth.
#ifndef RPGPE_SERVER_STORE_HEALTH_H_
#define RPGPE_SERVER_STORE_HEALTH_H_

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "server/clock.h"
#include "server/job_store.h"
#include "server/job_store_wrapper.h"

namespace rpgpe {

enum class StoreCondition { kWritable, kDegraded, kFenced };

// "writable", "degraded" or "fenced".
const char* StoreConditionName(StoreCondition condition);

struct StoreHealthView {
  StoreCondition condition = StoreCondition::kWritable;
  absl::Status error;         // what made it degraded or fenced; OK while writable
  int64_t since_unix_ms = 0;  // when it became so (0 while writable from the start)
};

class StoreHealth {
 public:
  using Listener = std::function<void(const StoreHealthView&)>;

  // `clock` must outlive this.
  explicit StoreHealth(Clock* clock) : clock_(clock) {}

  // A write's result (see the file comment).
  void Observe(const absl::Status& write_result);
  // This coordinator stepped down for `why` (sticky).
  void SetFenced(const absl::Status& why);

  StoreHealthView Get() const;
  // Replaces the listener; it is called at once with the current view, then
  // on every change of condition.
  void SetListener(Listener listener);

  // The reason shown in the status of a job that is not final while the
  // store is degraded or fenced; "" while it is writable.
  static std::string PauseReason(const StoreHealthView& view);

 private:
  void Notify();

  Clock* const clock_;
  mutable absl::Mutex mu_;
  StoreHealthView view_ ABSL_GUARDED_BY(mu_);
  // Serializes listener calls (each reads the view afresh).
  absl::Mutex notify_mu_ ABSL_ACQUIRED_BEFORE(mu_);
  Listener listener_ ABSL_GUARDED_BY(notify_mu_);
};

class MonitoredJobStore : public ForwardingJobStore {
 public:
  // `target` and `health` must outlive this.
  MonitoredJobStore(JobStore* target, StoreHealth* health)
      : ForwardingJobStore(target), health_(health) {}

  absl::StatusOr<std::string> CreateJob(const JobSpec& spec, const std::string& name,
                                        int64_t now_unix_ms) override;
  absl::StatusOr<std::string> CreateFork(const JobSpec& spec, const std::string& name,
                                         const std::string& parent_id, const TrainerState& start,
                                         int64_t now_unix_ms) override;
  absl::Status DeleteJob(const std::string& id) override;
  absl::Status Reopen(const std::string& id, int64_t now_unix_ms) override;
  absl::Status BindSpec(const std::string& id, const JobSpec& spec, const std::string& name,
                        int64_t now_unix_ms) override;
  absl::Status CommitIteration(const std::string& id, const IterationRecord& record,
                               const TrainerState& next, int64_t now_unix_ms) override;
  absl::Status CommitIterations(const std::vector<IterationBatch>& batches,
                                int64_t now_unix_ms) override;
  absl::Status SetState(const std::string& id, JobState state, const std::string& error,
                        int64_t now_unix_ms) override;
  absl::Status Finish(const std::string& id, const TrainingResult& result,
                      int64_t now_unix_ms) override;
  absl::Status CheckFile() override;

 private:
  absl::Status Report(absl::Status s) {
    health_->Observe(s);
    return s;
  }

  StoreHealth* const health_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_STORE_HEALTH_H_
