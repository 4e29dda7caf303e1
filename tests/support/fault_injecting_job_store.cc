// The fault-injecting job store (fault_injecting_job_store.h).
#include "tests/support/fault_injecting_job_store.h"

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace rpgpe {

std::string_view StoreOpName(StoreOp op) {
  switch (op) {
    case StoreOp::kCreateJob:
      return "CreateJob";
    case StoreOp::kCreateFork:
      return "CreateFork";
    case StoreOp::kDeleteJob:
      return "DeleteJob";
    case StoreOp::kReopen:
      return "Reopen";
    case StoreOp::kBindSpec:
      return "BindSpec";
    case StoreOp::kCommitIteration:
      return "CommitIteration";
    case StoreOp::kCommitIterations:
      return "CommitIterations";
    case StoreOp::kSetState:
      return "SetState";
    case StoreOp::kFinish:
      return "Finish";
    case StoreOp::kGetJob:
      return "GetJob";
    case StoreOp::kListJobs:
      return "ListJobs";
    case StoreOp::kHistory:
      return "History";
    case StoreOp::kHistoryRange:
      return "HistoryRange";
    case StoreOp::kFirstIteration:
      return "FirstIteration";
    case StoreOp::kUnfinishedJobIds:
      return "UnfinishedJobIds";
  }
  return "?";
}

bool IsStoreWrite(StoreOp op) { return static_cast<int>(op) <= static_cast<int>(StoreOp::kFinish); }

FaultInjectingJobStore::FaultInjectingJobStore(JobStore* target, SleepFunction sleep)
    : ForwardingJobStore(target),
      sleep_(sleep != nullptr ? std::move(sleep) : SleepFunction(absl::SleepFor)) {}

void FaultInjectingJobStore::FailNthWrite(int n, absl::Status status, std::optional<StoreOp> op) {
  absl::MutexLock lock(&mu_);
  nth_write_faults_.push_back({n, std::move(status), op});
}

void FaultInjectingJobStore::FailCommits(absl::Status status, int count) {
  absl::MutexLock lock(&mu_);
  commit_fault_ = std::move(status);
  commit_fault_count_ = count;
}

void FaultInjectingJobStore::FailCommitsOfJob(const std::string& job_id, absl::Status status) {
  absl::MutexLock lock(&mu_);
  job_commit_faults_[job_id] = std::move(status);
}

void FaultInjectingJobStore::SlowReads(absl::Duration delay) {
  absl::MutexLock lock(&mu_);
  read_delay_ = delay;
}

void FaultInjectingJobStore::ClearFaults() {
  absl::MutexLock lock(&mu_);
  nth_write_faults_.clear();
  job_commit_faults_.clear();
  commit_fault_ = absl::OkStatus();
  commit_fault_count_ = 0;
  read_delay_ = absl::ZeroDuration();
}

int64_t FaultInjectingJobStore::calls(StoreOp op) const {
  absl::MutexLock lock(&mu_);
  return calls_[static_cast<int>(op)];
}

int64_t FaultInjectingJobStore::failures(StoreOp op) const {
  absl::MutexLock lock(&mu_);
  return failures_[static_cast<int>(op)];
}

absl::Status FaultInjectingJobStore::BeforeWrite(StoreOp op,
                                                 const std::vector<std::string>& job_ids) {
  absl::MutexLock lock(&mu_);
  ++calls_[static_cast<int>(op)];
  absl::Status fault = absl::OkStatus();
  for (auto it = nth_write_faults_.begin(); it != nth_write_faults_.end();) {
    if (it->op.has_value() && *it->op != op) {
      ++it;
      continue;
    }
    if (--it->remaining > 0) {
      ++it;
      continue;
    }
    if (fault.ok()) fault = it->status;
    it = nth_write_faults_.erase(it);
  }
  const bool commit = op == StoreOp::kCommitIteration || op == StoreOp::kCommitIterations;
  if (fault.ok() && commit) {
    for (const std::string& id : job_ids) {
      auto it = job_commit_faults_.find(id);
      if (it == job_commit_faults_.end()) continue;
      fault = it->second;
      break;
    }
  }
  if (fault.ok() && commit && !commit_fault_.ok() && commit_fault_count_ != 0) {
    fault = commit_fault_;
    if (commit_fault_count_ > 0 && --commit_fault_count_ == 0) commit_fault_ = absl::OkStatus();
  }
  if (!fault.ok()) ++failures_[static_cast<int>(op)];
  return fault;
}

void FaultInjectingJobStore::BeforeRead(StoreOp op) {
  absl::Duration delay;
  {
    absl::MutexLock lock(&mu_);
    ++calls_[static_cast<int>(op)];
    delay = read_delay_;
  }
  if (delay > absl::ZeroDuration()) sleep_(delay);
}

// ---------------------------------------------------------------- writes

absl::StatusOr<std::string> FaultInjectingJobStore::CreateJob(const JobSpec& spec,
                                                              const std::string& name,
                                                              int64_t now_unix_ms) {
  if (absl::Status s = BeforeWrite(StoreOp::kCreateJob); !s.ok()) return s;
  return ForwardingJobStore::CreateJob(spec, name, now_unix_ms);
}

absl::StatusOr<std::string> FaultInjectingJobStore::CreateFork(const JobSpec& spec,
                                                               const std::string& name,
                                                               const std::string& parent_id,
                                                               const TrainerState& start,
                                                               int64_t now_unix_ms) {
  if (absl::Status s = BeforeWrite(StoreOp::kCreateFork); !s.ok()) return s;
  return ForwardingJobStore::CreateFork(spec, name, parent_id, start, now_unix_ms);
}

absl::Status FaultInjectingJobStore::DeleteJob(const std::string& id) {
  if (absl::Status s = BeforeWrite(StoreOp::kDeleteJob); !s.ok()) return s;
  return ForwardingJobStore::DeleteJob(id);
}

absl::Status FaultInjectingJobStore::Reopen(const std::string& id, int64_t now_unix_ms) {
  if (absl::Status s = BeforeWrite(StoreOp::kReopen); !s.ok()) return s;
  return ForwardingJobStore::Reopen(id, now_unix_ms);
}

absl::Status FaultInjectingJobStore::BindSpec(const std::string& id, const JobSpec& spec,
                                              const std::string& name, int64_t now_unix_ms) {
  if (absl::Status s = BeforeWrite(StoreOp::kBindSpec); !s.ok()) return s;
  return ForwardingJobStore::BindSpec(id, spec, name, now_unix_ms);
}

absl::Status FaultInjectingJobStore::CommitIteration(const std::string& id,
                                                     const IterationRecord& record,
                                                     const TrainerState& next,
                                                     int64_t now_unix_ms) {
  if (absl::Status s = BeforeWrite(StoreOp::kCommitIteration, {id}); !s.ok()) return s;
  return ForwardingJobStore::CommitIteration(id, record, next, now_unix_ms);
}

absl::Status FaultInjectingJobStore::CommitIterations(const std::vector<IterationBatch>& batches,
                                                      int64_t now_unix_ms) {
  std::vector<std::string> ids;
  ids.reserve(batches.size());
  for (const IterationBatch& batch : batches) ids.push_back(batch.job_id);
  if (absl::Status s = BeforeWrite(StoreOp::kCommitIterations, ids); !s.ok()) return s;
  return ForwardingJobStore::CommitIterations(batches, now_unix_ms);
}

absl::Status FaultInjectingJobStore::SetState(const std::string& id, JobState state,
                                              const std::string& error, int64_t now_unix_ms) {
  if (absl::Status s = BeforeWrite(StoreOp::kSetState); !s.ok()) return s;
  return ForwardingJobStore::SetState(id, state, error, now_unix_ms);
}

absl::Status FaultInjectingJobStore::Finish(const std::string& id, const TrainingResult& result,
                                            int64_t now_unix_ms) {
  if (absl::Status s = BeforeWrite(StoreOp::kFinish); !s.ok()) return s;
  return ForwardingJobStore::Finish(id, result, now_unix_ms);
}

// ---------------------------------------------------------------- reads

absl::StatusOr<StoredJob> FaultInjectingJobStore::GetJob(const std::string& id) {
  BeforeRead(StoreOp::kGetJob);
  return ForwardingJobStore::GetJob(id);
}

absl::StatusOr<std::vector<StoredJob>> FaultInjectingJobStore::ListJobs() {
  BeforeRead(StoreOp::kListJobs);
  return ForwardingJobStore::ListJobs();
}

absl::StatusOr<std::vector<JobSummary>> FaultInjectingJobStore::ListJobSummaries() {
  BeforeRead(StoreOp::kListJobs);
  return ForwardingJobStore::ListJobSummaries();
}

absl::StatusOr<std::vector<IterationRecord>> FaultInjectingJobStore::History(
    const std::string& id) {
  BeforeRead(StoreOp::kHistory);
  return ForwardingJobStore::History(id);
}

absl::StatusOr<std::vector<IterationRecord>> FaultInjectingJobStore::HistoryRange(
    const std::string& id, int64_t from, int64_t to, RecordFields fields) {
  BeforeRead(StoreOp::kHistoryRange);
  return ForwardingJobStore::HistoryRange(id, from, to, fields);
}

absl::StatusOr<int64_t> FaultInjectingJobStore::FirstIteration(const std::string& id) {
  BeforeRead(StoreOp::kFirstIteration);
  return ForwardingJobStore::FirstIteration(id);
}

absl::StatusOr<std::vector<std::string>> FaultInjectingJobStore::UnfinishedJobIds() {
  BeforeRead(StoreOp::kUnfinishedJobIds);
  return ForwardingJobStore::UnfinishedJobIds();
}

}  // namespace rpgpe
