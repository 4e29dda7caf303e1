#include "server/job_manager.h"

#include <spdlog/spdlog.h>

#include <chrono>

#include "absl/strings/str_cat.h"
#include "common/trainer.h"
#include "proto/convert.h"

namespace rpgpe {

JobManager::JobManager(JobStore* store, Dispatcher* dispatcher, Clock* clock,
                       JobManagerOptions options)
    : store_(store), dispatcher_(dispatcher), clock_(clock), options_(options) {}

JobManager::~JobManager() { Shutdown(); }

void JobManager::NotifyEvent() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    ++event_version_;
  }
  events_cv_.notify_all();
}

absl::Status JobManager::Recover() {
  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  if (!jobs.ok()) return jobs.status();
  for (const StoredJob& job : *jobs) {
    if (IsFinalState(job.state)) continue;
    spdlog::info("job {} resumes from iteration {}", job.id, job.iterations_done);
    StartJob(job.id);
  }
  return absl::OkStatus();
}

absl::StatusOr<std::string> JobManager::Submit(const v1::JobSpec& proto) {
  absl::StatusOr<JobSpec> spec = JobSpecFromProto(proto);
  if (!spec.ok()) return spec.status();
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (shutting_down_) return absl::UnavailableError("coordinator is shutting down");
  }
  const v1::JobSpec resolved = JobSpecToProto(*spec, proto.name());
  absl::StatusOr<std::string> id = store_->CreateJob(resolved, clock_->NowUnixMs());
  if (!id.ok()) return id.status();
  spdlog::info("job {} submitted: {} {} N={} T={} iterations={} seed={}{}", *id,
               resolved.env().name(), resolved.method(), resolved.samples(), resolved.horizon(),
               resolved.iterations(), resolved.seed(),
               proto.name().empty() ? "" : absl::StrCat(" name=", proto.name()));
  StartJob(*id);
  NotifyEvent();
  return id;
}

void JobManager::StartJob(const std::string& id) {
  std::lock_guard<std::mutex> lock(mu_);
  if (shutting_down_ || runtimes_.count(id) > 0) return;
  // Reap the threads of jobs that ended.
  for (auto it = runtimes_.begin(); it != runtimes_.end();) {
    if (it->second->finished.load()) {
      if (it->second->thread.joinable()) it->second->thread.join();
      it = runtimes_.erase(it);
    } else {
      ++it;
    }
  }
  auto runtime = std::make_unique<Runtime>();
  runtime->id = id;
  Runtime* raw = runtime.get();
  runtimes_[id] = std::move(runtime);
  raw->thread = std::thread([this, raw] { RunJob(raw); });
}

void JobManager::RunJob(Runtime* runtime) {
  {
    std::unique_lock<std::mutex> lock(mu_);
    slots_cv_.wait(
        lock, [&] { return running_jobs_ < options_.max_running_jobs || runtime->stop.load(); });
    if (runtime->stop.load()) {
      runtime->finished = true;
      return;
    }
    ++running_jobs_;
  }
  absl::Status status = RunTraining(runtime);
  dispatcher_->ForgetJob(runtime->id);
  const int64_t now = clock_->NowUnixMs();
  if (!status.ok()) {
    if (runtime->cancelled.load()) {
      spdlog::info("job {} cancelled", runtime->id);
    } else if (runtime->stop.load()) {
      spdlog::info("job {} stopped for shutdown; it resumes on restart", runtime->id);
    } else {
      spdlog::error("job {} failed: {}", runtime->id, status.ToString());
      (void)store_->SetState(runtime->id, v1::JOB_STATE_FAILED, std::string(status.message()), now);
    }
  }
  {
    std::lock_guard<std::mutex> lock(mu_);
    --running_jobs_;
  }
  slots_cv_.notify_all();
  NotifyEvent();
  runtime->finished = true;  // last: StartJob joins finished threads under mu_
}

absl::Status JobManager::RunTraining(Runtime* runtime) {
  const std::string& id = runtime->id;
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  absl::StatusOr<JobSpec> spec = JobSpecFromProto(stored->spec);
  if (!spec.ok()) return spec.status();

  auto on_waiting = [this, id, runtime](bool waiting) {
    if (runtime->stop.load()) return;
    (void)store_->SetState(id, waiting ? v1::JOB_STATE_WAITING_FOR_WORKERS : v1::JOB_STATE_RUNNING,
                           "", clock_->NowUnixMs());
    if (waiting) spdlog::info("job {} waits for workers", id);
    NotifyEvent();
  };
  DispatcherBackend backend(dispatcher_, id, &runtime->stop, on_waiting);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(*spec, &backend);
  if (!trainer.ok()) return trainer.status();

  TrainerState state;
  if (stored->checkpoint.has_value()) {
    absl::StatusOr<TrainerState> restored = TrainerStateFromProto(*stored->checkpoint);
    if (!restored.ok()) return restored.status();
    state = *std::move(restored);
  } else {
    state = (*trainer)->InitialState();
  }
  if (absl::Status s = store_->SetState(id, v1::JOB_STATE_RUNNING, "", clock_->NowUnixMs());
      !s.ok()) {
    return s;
  }
  NotifyEvent();

  absl::StatusOr<TrainingResult> result = (*trainer)->Run(
      &state, [&](const IterationRecord& record, const TrainerState& next) -> absl::Status {
        if (absl::Status s = store_->CommitIteration(
                id, IterationRecordToProto(record), TrainerStateToProto(next), clock_->NowUnixMs());
            !s.ok()) {
          return s;
        }
        spdlog::info(
            "job {} iteration {}: mean return {:.6g}, lambda {:.1e}, |d| {:.4g} ({:.3f} s)", id,
            record.iteration, record.mean_return, record.lambda, record.direction_norm,
            record.seconds);
        NotifyEvent();
        if (runtime->stop.load()) return absl::CancelledError("job stopped");
        return absl::OkStatus();
      });
  if (!result.ok()) return result.status();

  v1::JobResult proto;
  FromVector(result->dist.eta, proto.mutable_eta());
  FromVector(result->dist.tau, proto.mutable_tau());
  proto.set_test_return(result->test_return);
  proto.set_iterations(result->iterations);
  if (absl::Status s = store_->Finish(id, proto, clock_->NowUnixMs()); !s.ok()) return s;
  spdlog::info("job {} succeeded: test return {:.6g} after {} iterations", id, result->test_return,
               result->iterations);
  return absl::OkStatus();
}

v1::Job JobManager::ToJobProto(const StoredJob& stored) const {
  v1::Job job;
  job.set_id(stored.id);
  *job.mutable_spec() = stored.spec;
  job.set_state(stored.state);
  job.set_iteration(stored.iterations_done);
  if (stored.checkpoint.has_value()) {
    *job.mutable_eta() = stored.checkpoint->eta();
    *job.mutable_tau() = stored.checkpoint->tau();
    job.set_lambda(stored.checkpoint->lambda());
  } else {
    job.set_lambda(stored.spec.lambda().lambda0());
  }
  if (stored.latest.has_value()) {
    // The record's d-sized vectors repeat eta/tau above (or are in
    // GetHistory); leaving them out keeps status and watch messages O(N)
    // instead of O(d), which matters for d ~ 1e6 policies.
    *job.mutable_latest() = *stored.latest;
    job.mutable_latest()->clear_eta();
    job.mutable_latest()->clear_tau();
    job.mutable_latest()->clear_eta_next();
    job.mutable_latest()->clear_tau_next();
    job.mutable_latest()->clear_direction();
  }
  job.set_error(stored.error);
  if (stored.result.has_value()) *job.mutable_result() = *stored.result;
  job.set_created_unix_ms(stored.created_unix_ms);
  job.set_updated_unix_ms(stored.updated_unix_ms);
  return job;
}

absl::StatusOr<v1::Job> JobManager::GetJob(const std::string& id) {
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  return ToJobProto(*stored);
}

absl::StatusOr<std::vector<v1::JobSummary>> JobManager::ListJobs() {
  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  if (!jobs.ok()) return jobs.status();
  std::vector<v1::JobSummary> out;
  out.reserve(jobs->size());
  for (const StoredJob& job : *jobs) {
    v1::JobSummary s;
    s.set_id(job.id);
    s.set_name(job.spec.name());
    s.set_state(job.state);
    s.set_iteration(job.iterations_done);
    s.set_iterations(job.spec.iterations());
    s.set_env(job.spec.env().name());
    s.set_method(job.spec.method());
    if (job.latest.has_value()) s.set_mean_return(job.latest->mean_return());
    s.set_error(job.error);
    out.push_back(std::move(s));
  }
  return out;
}

absl::StatusOr<v1::Job> JobManager::Cancel(const std::string& id) {
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  if (IsFinalState(stored->state)) {
    return absl::FailedPreconditionError(absl::StrCat("job ", id, " is already ",
                                                      v1::JobState_Name(stored->state),
                                                      "; only unfinished jobs can be cancelled"));
  }
  if (absl::Status s = store_->SetState(id, v1::JOB_STATE_CANCELLED, "", clock_->NowUnixMs());
      !s.ok()) {
    return s;
  }
  {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = runtimes_.find(id);
    if (it != runtimes_.end()) {
      it->second->cancelled = true;
      it->second->stop = true;
    }
  }
  slots_cv_.notify_all();
  NotifyEvent();
  return GetJob(id);
}

absl::StatusOr<std::vector<v1::IterationRecord>> JobManager::History(const std::string& id) {
  return store_->History(id);
}

absl::StatusOr<v1::JobResult> JobManager::Result(const std::string& id) {
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  if (stored->state != v1::JOB_STATE_SUCCEEDED || !stored->result.has_value()) {
    return absl::FailedPreconditionError(
        absl::StrCat("job ", id, " has no result: it is ", v1::JobState_Name(stored->state),
                     stored->error.empty() ? "" : absl::StrCat(" (", stored->error, ")")));
  }
  return *stored->result;
}

absl::Status JobManager::Watch(const std::string& id, int64_t from_iteration,
                               const std::function<bool(const v1::WatchJobEvent&)>& emit,
                               const std::function<bool()>& stop) {
  int64_t next = std::max<int64_t>(0, from_iteration);
  v1::JobState last_state = v1::JOB_STATE_UNSPECIFIED;
  while (true) {
    int64_t version;
    {
      std::lock_guard<std::mutex> lock(mu_);
      version = event_version_;
    }
    absl::StatusOr<StoredJob> stored = store_->GetJob(id);
    if (!stored.ok()) return stored.status();
    if (stored->iterations_done > next) {
      absl::StatusOr<std::vector<v1::IterationRecord>> history = store_->History(id);
      if (!history.ok()) return history.status();
      v1::Job snapshot = ToJobProto(*stored);
      snapshot.clear_latest();
      for (const v1::IterationRecord& record : *history) {
        if (record.iteration() < next) continue;
        v1::WatchJobEvent event;
        *event.mutable_record() = record;
        *event.mutable_job() = snapshot;
        if (!emit(event)) return absl::CancelledError("watcher went away");
        next = record.iteration() + 1;
      }
    }
    if (stored->state != last_state) {
      last_state = stored->state;
      v1::WatchJobEvent event;
      event.set_state(stored->state);
      *event.mutable_job() = ToJobProto(*stored);
      event.mutable_job()->clear_latest();
      if (!emit(event)) return absl::CancelledError("watcher went away");
    }
    if (IsFinalState(stored->state) && next >= stored->iterations_done) return absl::OkStatus();
    if (stop && stop()) return absl::CancelledError("watch stopped");
    std::unique_lock<std::mutex> lock(mu_);
    events_cv_.wait_for(lock, std::chrono::milliseconds(250),
                        [&] { return event_version_ != version || shutting_down_; });
    if (shutting_down_) return absl::UnavailableError("coordinator is shutting down");
  }
}

void JobManager::Shutdown() {
  std::map<std::string, std::unique_ptr<Runtime>> runtimes;
  {
    std::lock_guard<std::mutex> lock(mu_);
    shutting_down_ = true;
    for (auto& [id, runtime] : runtimes_) runtime->stop = true;
    runtimes.swap(runtimes_);
  }
  slots_cv_.notify_all();
  events_cv_.notify_all();
  for (auto& [id, runtime] : runtimes) {
    if (runtime->thread.joinable()) runtime->thread.join();
  }
}

}  // namespace rpgpe
