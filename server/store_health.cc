#include "server/store_health.h"

#include <spdlog/spdlog.h>

#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/time.h"

namespace rpgpe {

const char* StoreConditionName(StoreCondition condition) {
  switch (condition) {
    case StoreCondition::kWritable:
      return "writable";
    case StoreCondition::kDegraded:
      return "degraded";
    case StoreCondition::kFenced:
      return "fenced";
  }
  return "unknown";
}

void StoreHealth::Observe(const absl::Status& write_result) {
  if (IsStoreFenced(write_result)) {
    SetFenced(write_result);
    return;
  }
  const bool ok = write_result.ok();
  if (!ok && !absl::IsUnavailable(write_result)) return;  // about the request, not the store
  {
    absl::MutexLock lock(&mu_);
    if (view_.condition == StoreCondition::kFenced) return;
    if (ok) {
      if (view_.condition == StoreCondition::kWritable) return;
      spdlog::info("job store writable again after {} s: paused jobs go on",
                   (clock_->NowUnixMs() - view_.since_unix_ms) / 1000);
      view_ = StoreHealthView{StoreCondition::kWritable, absl::OkStatus(), clock_->NowUnixMs()};
    } else {
      if (view_.condition == StoreCondition::kDegraded) {
        view_.error = write_result;  // the latest reason; since stays
        return;
      }
      spdlog::error(
          "job store cannot take writes ({}): commits and the jobs that need them pause, nothing "
          "committed is lost, and they go on when writes succeed again (health service "
          "rpgpe.v1.JobStore: NOT_SERVING meanwhile)",
          write_result.ToString());
      view_ = StoreHealthView{StoreCondition::kDegraded, write_result, clock_->NowUnixMs()};
    }
  }
  Notify();
}

void StoreHealth::SetFenced(const absl::Status& why) {
  {
    absl::MutexLock lock(&mu_);
    if (view_.condition == StoreCondition::kFenced) return;
    view_ = StoreHealthView{StoreCondition::kFenced, why, clock_->NowUnixMs()};
  }
  Notify();
}

StoreHealthView StoreHealth::Get() const {
  absl::MutexLock lock(&mu_);
  return view_;
}

void StoreHealth::SetListener(Listener listener) {
  absl::MutexLock lock(&notify_mu_);
  listener_ = std::move(listener);
  if (listener_) listener_(Get());
}

void StoreHealth::Notify() {
  absl::MutexLock lock(&notify_mu_);
  if (listener_) listener_(Get());
}

std::string StoreHealth::PauseReason(const StoreHealthView& view) {
  const std::string since = absl::FormatTime(
      "%Y-%m-%d %H:%M:%S UTC", absl::FromUnixMillis(view.since_unix_ms), absl::UTCTimeZone());
  switch (view.condition) {
    case StoreCondition::kWritable:
      return "";
    case StoreCondition::kDegraded:
      return absl::StrCat("paused since ", since, ": the job store cannot take writes (",
                          view.error.message(),
                          "); nothing committed is lost, and the job goes on when writes succeed "
                          "again");
    case StoreCondition::kFenced:
      return absl::StrCat("stopped since ", since,
                          ": this coordinator stepped down, its job store refuses its writes (",
                          view.error.message(),
                          "); a coordinator that owns the store continues the job");
  }
  return "";
}

// ------------------------------------------------------------ MonitoredJobStore

absl::StatusOr<std::string> MonitoredJobStore::CreateJob(const JobSpec& spec,
                                                         const std::string& name,
                                                         int64_t now_unix_ms) {
  absl::StatusOr<std::string> id = ForwardingJobStore::CreateJob(spec, name, now_unix_ms);
  health_->Observe(id.status());
  return id;
}

absl::StatusOr<std::string> MonitoredJobStore::CreateFork(const JobSpec& spec,
                                                          const std::string& name,
                                                          const std::string& parent_id,
                                                          const TrainerState& start,
                                                          int64_t now_unix_ms) {
  absl::StatusOr<std::string> id =
      ForwardingJobStore::CreateFork(spec, name, parent_id, start, now_unix_ms);
  health_->Observe(id.status());
  return id;
}

absl::Status MonitoredJobStore::DeleteJob(const std::string& id) {
  return Report(ForwardingJobStore::DeleteJob(id));
}

absl::Status MonitoredJobStore::Reopen(const std::string& id, int64_t now_unix_ms) {
  return Report(ForwardingJobStore::Reopen(id, now_unix_ms));
}

absl::Status MonitoredJobStore::BindSpec(const std::string& id, const JobSpec& spec,
                                         const std::string& name, int64_t now_unix_ms) {
  return Report(ForwardingJobStore::BindSpec(id, spec, name, now_unix_ms));
}

absl::Status MonitoredJobStore::CommitIteration(const std::string& id,
                                                const IterationRecord& record,
                                                const TrainerState& next, int64_t now_unix_ms) {
  return Report(ForwardingJobStore::CommitIteration(id, record, next, now_unix_ms));
}

absl::Status MonitoredJobStore::CommitIterations(const std::vector<IterationBatch>& batches,
                                                 int64_t now_unix_ms) {
  return Report(ForwardingJobStore::CommitIterations(batches, now_unix_ms));
}

absl::Status MonitoredJobStore::SetState(const std::string& id, JobState state,
                                         const std::string& error, int64_t now_unix_ms) {
  return Report(ForwardingJobStore::SetState(id, state, error, now_unix_ms));
}

absl::Status MonitoredJobStore::Finish(const std::string& id, const TrainingResult& result,
                                       int64_t now_unix_ms) {
  return Report(ForwardingJobStore::Finish(id, result, now_unix_ms));
}

absl::Status MonitoredJobStore::CheckFile() {
  absl::Status s = ForwardingJobStore::CheckFile();
  if (IsStoreFenced(s)) health_->Observe(s);
  return s;
}

}  // namespace rpgpe
