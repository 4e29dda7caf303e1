#include "service/job.h"

#include "common/names.h"

namespace rpgpe {
namespace {

const NameTable<JobState>& JobStates() {
  static const auto* table =
      new NameTable<JobState>{"state",
                              {{JobState::kPending, "pending"},
                               {JobState::kWaitingForWorkers, "waiting_for_workers"},
                               {JobState::kRunning, "running"},
                               {JobState::kSucceeded, "succeeded"},
                               {JobState::kFailed, "failed"},
                               {JobState::kCancelled, "cancelled"}}};
  return *table;
}

}  // namespace

std::string JobStateName(JobState v) { return JobStates().Name(v); }
absl::StatusOr<JobState> ParseJobState(absl::string_view n) { return JobStates().Parse(n); }

}  // namespace rpgpe
