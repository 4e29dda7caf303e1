// FaultInjectingJobStore: a JobStore wrapper (server/job_store_wrapper.h)
// that makes chosen calls fail or reads slow, and counts the calls per
// operation, so that tests reach every failure path of a store's caller
// (LevelDB's fault-injecting Env). A call failed by a fault does not reach
// the wrapped store: it wrote nothing, as the contract (server/job_store.h)
// says of every failed write.
//
//   std::unique_ptr<JobStore> sqlite = *OpenSqliteJobStore(":memory:");
//   FaultInjectingJobStore store(sqlite.get());
//   store.FailCommitsOfJob(id, absl::DataLossError("disk says no"));
//   store.FailNthWrite(2, absl::UnavailableError("busy"), StoreOp::kSetState);
//   store.FailCommits(StoreFencedError("lease lost"));  // every commit from now on
//   ... run the code under test on &store ...
//   EXPECT_EQ(store.calls(StoreOp::kCommitIterations), 2);
//
// Faults apply in this order, and the first that fires decides the status:
// FailNthWrite (every pending one counts each write of its kind, in the
// order they were set), FailCommitsOfJob, FailCommits. Commits are
// CommitIteration and CommitIterations (one of several jobs included).
//
// Thread safety: all methods may be called concurrently; a fault fires for
// exactly one call (FailNthWrite) or exactly `count` calls (FailCommits).
// The sleep of a slow read runs outside the wrapper's lock.
#ifndef RPGPE_TESTS_SUPPORT_FAULT_INJECTING_JOB_STORE_H_
#define RPGPE_TESTS_SUPPORT_FAULT_INJECTING_JOB_STORE_H_

#include <array>
#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "server/job_store.h"
#include "server/job_store_wrapper.h"

namespace rpgpe {

// Every JobStore operation (id_prefix() aside, which cannot fail).
enum class StoreOp {
  kCreateJob,
  kCreateFork,
  kDeleteJob,
  kReopen,
  kBindSpec,
  kCommitIteration,
  kCommitIterations,
  kSetState,
  kFinish,
  kGetJob,
  kListJobs,
  kHistory,
  kHistoryRange,
  kFirstIteration,
  kUnfinishedJobIds,
};
inline constexpr int kStoreOpCount = static_cast<int>(StoreOp::kUnfinishedJobIds) + 1;

// The method's name ("CommitIterations").
std::string_view StoreOpName(StoreOp op);
// True for the writes (CreateJob .. Finish), false for the reads.
bool IsStoreWrite(StoreOp op);

class FaultInjectingJobStore : public ForwardingJobStore {
 public:
  // How a slow read waits: absl::SleepFor, or a test's fake that records
  // (or advances a fake clock) without waiting.
  using SleepFunction = std::function<void(absl::Duration)>;

  // `target` must outlive the wrapper. A null `sleep` is absl::SleepFor.
  explicit FaultInjectingJobStore(JobStore* target, SleepFunction sleep = nullptr);

  // The n-th write from now on (n >= 1; 1: the next one) of kind `op`, or
  // of any kind when `op` is nullopt, fails with `status` (not OK). Each
  // such fault counts the writes on its own and fires once.
  void FailNthWrite(int n, absl::Status status, std::optional<StoreOp> op = std::nullopt);
  // The next `count` commits (count < 0: every one from now on) fail with
  // `status` (not OK). Replaces an earlier FailCommits.
  void FailCommits(absl::Status status, int count = -1);
  // Every commit whose batches include `job_id` fails with `status` (not
  // OK): a group commit of several jobs as a whole, a commit of the job
  // alone too.
  void FailCommitsOfJob(const std::string& job_id, absl::Status status);
  // Every read waits `delay` (through the sleep function) before it goes to
  // the target; zero: no wait.
  void SlowReads(absl::Duration delay);
  // Removes every fault and the read delay; the counts stay.
  void ClearFaults();

  // Calls of `op` so far, failed ones included.
  int64_t calls(StoreOp op) const;
  // Calls of `op` that a fault failed.
  int64_t failures(StoreOp op) const;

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
  absl::StatusOr<StoredJob> GetJob(const std::string& id) override;
  absl::StatusOr<std::vector<StoredJob>> ListJobs() override;
  // Counted and faulted as a ListJobs (kListJobs): the same read of the
  // same rows.
  absl::StatusOr<std::vector<JobSummary>> ListJobSummaries() override;
  absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id) override;
  absl::StatusOr<std::vector<IterationRecord>> HistoryRange(const std::string& id, int64_t from,
                                                            int64_t to,
                                                            RecordFields fields) override;
  absl::StatusOr<int64_t> FirstIteration(const std::string& id) override;
  absl::StatusOr<std::vector<std::string>> UnfinishedJobIds() override;

 private:
  struct NthWriteFault {
    int remaining;  // writes of its kind until it fires (1: the next)
    absl::Status status;
    std::optional<StoreOp> op;
  };

  // Counts a write of kind `op` (a commit of the jobs `job_ids`) and
  // returns the status of the fault that fails it, or OK.
  absl::Status BeforeWrite(StoreOp op, const std::vector<std::string>& job_ids = {});
  // Counts a read and waits the read delay.
  void BeforeRead(StoreOp op);

  const SleepFunction sleep_;
  mutable absl::Mutex mu_;
  std::array<int64_t, kStoreOpCount> calls_ ABSL_GUARDED_BY(mu_) = {};
  std::array<int64_t, kStoreOpCount> failures_ ABSL_GUARDED_BY(mu_) = {};
  std::vector<NthWriteFault> nth_write_faults_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, absl::Status> job_commit_faults_ ABSL_GUARDED_BY(mu_);
  absl::Status commit_fault_ ABSL_GUARDED_BY(mu_);   // OK: none
  int commit_fault_count_ ABSL_GUARDED_BY(mu_) = 0;  // < 0: every commit
  absl::Duration read_delay_ ABSL_GUARDED_BY(mu_) = absl::ZeroDuration();
};

}  // namespace rpgpe

#endif  // RPGPE_TESTS_SUPPORT_FAULT_INJECTING_JOB_STORE_H_
