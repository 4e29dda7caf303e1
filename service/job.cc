#include "service/job.h"

#include <utility>

#include "common/names.h"

namespace rpgpe {
namespace {

constexpr std::pair<JobState, const char*> kJobStateNames[] = {
    {JobState::kPending, "pending"}, {JobState::kWaitingForWorkers, "waiting_for_workers"},
    {JobState::kRunning, "running"}, {JobState::kSucceeded, "succeeded"},
    {JobState::kFailed, "failed"},   {JobState::kCancelled, "cancelled"}};
constexpr NameTable<JobState> kJobStates{"state", kJobStateNames};

}  // namespace

std::string JobStateName(JobState v) { return kJobStates.Name(v); }
absl::StatusOr<JobState> ParseJobState(absl::string_view n) { return kJobStates.Parse(n); }

}  // namespace rpgpe
