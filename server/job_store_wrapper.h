// ForwardingJobStore: a JobStore that forwards every call to another
// (LevelDB's EnvWrapper). A subclass overrides only what it changes, and a
// new JobStore method needs one forward here instead of one in every
// wrapper.
//
//   // Counts the records history reads return.
//   class CountingStore : public ForwardingJobStore {
//    public:
//     using ForwardingJobStore::ForwardingJobStore;
//     absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id) override {
//       absl::StatusOr<std::vector<IterationRecord>> records = ForwardingJobStore::History(id);
//       if (records.ok()) read_ += records->size();
//       return records;
//     }
//     std::atomic<int64_t> read_{0};
//   };
//
// Thread safety: as the target's (ForwardingJobStore adds no state).
#ifndef RPGPE_SERVER_JOB_STORE_WRAPPER_H_
#define RPGPE_SERVER_JOB_STORE_WRAPPER_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/job_store.h"

namespace rpgpe {

class ForwardingJobStore : public JobStore {
 public:
  // `target` must outlive the wrapper.
  explicit ForwardingJobStore(JobStore* target) : target_(target) {}

  JobStore* target() const { return target_; }

  const std::string& id_prefix() const override { return target_->id_prefix(); }
  absl::StatusOr<std::string> CreateJob(const JobSpec& spec, const std::string& name,
                                        int64_t now_unix_ms) override {
    return target_->CreateJob(spec, name, now_unix_ms);
  }
  absl::StatusOr<std::string> CreateFork(const JobSpec& spec, const std::string& name,
                                         const std::string& parent_id, const TrainerState& start,
                                         int64_t now_unix_ms) override {
    return target_->CreateFork(spec, name, parent_id, start, now_unix_ms);
  }
  absl::Status DeleteJob(const std::string& id) override { return target_->DeleteJob(id); }
  absl::Status Reopen(const std::string& id, int64_t now_unix_ms) override {
    return target_->Reopen(id, now_unix_ms);
  }
  absl::Status BindSpec(const std::string& id, const JobSpec& spec, const std::string& name,
                        int64_t now_unix_ms) override {
    return target_->BindSpec(id, spec, name, now_unix_ms);
  }
  absl::Status CommitIteration(const std::string& id, const IterationRecord& record,
                               const TrainerState& next, int64_t now_unix_ms) override {
    return target_->CommitIteration(id, record, next, now_unix_ms);
  }
  absl::Status CommitIterations(const std::vector<IterationBatch>& batches,
                                int64_t now_unix_ms) override {
    return target_->CommitIterations(batches, now_unix_ms);
  }
  absl::Status SetState(const std::string& id, JobState state, const std::string& error,
                        int64_t now_unix_ms) override {
    return target_->SetState(id, state, error, now_unix_ms);
  }
  absl::Status Finish(const std::string& id, const TrainingResult& result,
                      int64_t now_unix_ms) override {
    return target_->Finish(id, result, now_unix_ms);
  }
  absl::StatusOr<StoredJob> GetJob(const std::string& id) override { return target_->GetJob(id); }
  absl::StatusOr<std::vector<StoredJob>> ListJobs() override { return target_->ListJobs(); }
  absl::StatusOr<std::vector<JobSummary>> ListJobSummaries() override {
    return target_->ListJobSummaries();
  }
  absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id) override {
    return target_->History(id);
  }
  absl::StatusOr<std::vector<IterationRecord>> HistoryRange(const std::string& id, int64_t from,
                                                            int64_t to,
                                                            RecordFields fields) override {
    return target_->HistoryRange(id, from, to, fields);
  }
  absl::StatusOr<int64_t> FirstIteration(const std::string& id) override {
    return target_->FirstIteration(id);
  }
  absl::StatusOr<std::vector<std::string>> UnfinishedJobIds() override {
    return target_->UnfinishedJobIds();
  }
  absl::Status CheckFile() override { return target_->CheckFile(); }

 private:
  JobStore* const target_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_STORE_WRAPPER_H_
