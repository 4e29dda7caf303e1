#include "server/job_manager.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/names.h"

namespace rpgpe {

namespace {

JobManagerOptions WithDefaults(JobManagerOptions options) {
  if (!options.environments) options.environments = LocalEnvironmentLookup();
  return options;
}

}  // namespace

JobManager::JobManager(JobStore* store, RolloutBackendFactory backends, Clock* clock,
                       JobManagerOptions options)
    : store_(store),
      backends_(std::move(backends)),
      clock_(clock),
      options_(WithDefaults(std::move(options))) {}

JobManager::~JobManager() { Shutdown(); }

void JobManager::NotifyEvent() {
  absl::MutexLock lock(&mu_);
  ++event_version_;
}

void JobManager::NotifyEnvironmentsChanged() {
  absl::MutexLock lock(&mu_);
  ++catalog_version_;
}

absl::StatusOr<int64_t> JobManager::Admit(const JobSpec& spec) const {
  absl::StatusOr<int> dim = ParameterDimension(spec);
  if (!dim.ok()) return dim.status();
  if (absl::Status s = CheckJobLimits(spec, *dim, options_.limits); !s.ok()) return s;
  return EstimateJobMemory(spec, *dim);
}

absl::Status JobManager::Recover() {
  absl::StatusOr<std::vector<std::string>> ids = store_->UnfinishedJobIds();
  if (!ids.ok()) return ids.status();
  for (const std::string& id : *ids) {
    absl::StatusOr<StoredJob> job = store_->GetJob(id);
    if (job.ok() && job->spec.environment.name.empty()) {
      // Never bound (it waits for its environment, or was stored before
      // jobs kept their descriptor): it binds once the environment is
      // offered, and is never failed for want of it.
      spdlog::info("job {} resumes waiting for environment {}", id, job->spec.problem.env.name);
      StartJob(id, 0);
      continue;
    }
    absl::StatusOr<int64_t> memory =
        job.ok() ? Admit(job->spec) : absl::StatusOr<int64_t>(job.status());
    if (!memory.ok()) {
      const std::string reason =
          absl::StrCat("cannot be resumed by this coordinator: ", memory.status().message());
      spdlog::error("job {} {}", id, reason);
      if (absl::Status s = store_->SetState(id, JobState::kFailed, reason, clock_->NowUnixMs());
          !s.ok()) {
        spdlog::error("job {}: cannot mark it failed either: {}", id, s.ToString());
      }
      continue;
    }
    spdlog::info("job {} resumes from iteration {}", id, job->iterations_done);
    StartJob(id, *memory);
  }
  NotifyEvent();
  return absl::OkStatus();
}

absl::StatusOr<std::string> JobManager::Submit(const JobRequest& request) {
  // What needs no environment first (names, sizes, ranges).
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request, nullptr);
  if (!spec.ok()) return spec.status();
  absl::StatusOr<EnvironmentInfo> env =
      options_.environments(request.env.name, request.env_version);
  absl::StatusOr<int64_t> memory = 0;  // unknown until bound
  if (env.ok()) {
    // ResolveJobSpec(request, &*env) is this resolution plus the binding.
    if (absl::Status s = BindEnvironment(*env, &*spec); !s.ok()) return s;
    memory = Admit(*spec);
    if (!memory.ok()) return memory.status();
  } else if (absl::IsNotFound(env.status())) {
    if (!request.wait_for_env) {
      return absl::InvalidArgumentError(
          absl::StrCat(env.status().message(),
                       ". Submit with wait_for_env (--wait-for-env) to queue the job until a "
                       "worker offers it"));
    }
  } else {
    // Several builds on offer (mixed workers): refused, whatever wait_for_env says.
    return absl::InvalidArgumentError(env.status().message());
  }
  {
    absl::MutexLock lock(&mu_);
    if (shutting_down_) return absl::UnavailableError("coordinator is shutting down");
  }
  absl::StatusOr<std::string> id = store_->CreateJob(*spec, request.name, clock_->NowUnixMs());
  if (!id.ok()) return id.status();
  spdlog::info("job {} submitted: {} {} N={} T={} iterations={} seed={}{}", *id,
               spec->problem.env.name, MethodName(spec->method), spec->samples,
               spec->problem.horizon, spec->iterations, spec->problem.seed,
               request.name.empty() ? "" : absl::StrCat(" name=", request.name));
  StartJob(*id, *memory);
  NotifyEvent();
  return id;
}

void JobManager::StartJob(const std::string& id, int64_t memory_bytes) {
  absl::MutexLock lock(&mu_);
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
  runtime->memory_bytes = memory_bytes;
  Runtime* raw = runtime.get();
  runtimes_[id] = std::move(runtime);
  raw->thread = std::thread([this, raw] { RunJob(raw); });
}

absl::Status JobManager::BindWhenOffered(Runtime* runtime, StoredJob stored) {
  const std::string& name = stored.spec.problem.env.name;
  const std::string& version = stored.spec.environment.version;  // the pin, if any
  std::string last_reason;
  while (true) {
    int64_t seen;
    {
      absl::MutexLock lock(&mu_);
      seen = catalog_version_;
    }
    if (runtime->stop.load()) return absl::CancelledError("job stopped");
    absl::StatusOr<EnvironmentInfo> env = options_.environments(name, version);
    if (env.ok()) {
      JobSpec spec = stored.spec;
      if (absl::Status s = BindEnvironment(*env, &spec); !s.ok()) return s;
      absl::StatusOr<int64_t> memory = Admit(spec);
      if (!memory.ok()) return memory.status();
      if (absl::Status s = store_->BindSpec(runtime->id, spec, stored.name, clock_->NowUnixMs());
          !s.ok()) {
        return s;
      }
      {
        absl::MutexLock lock(&mu_);
        runtime->memory_bytes = *memory;
        runtime->reason.clear();
        ++event_version_;
      }
      spdlog::info("job {} resolved against {}", runtime->id, DescribeBuild(*env));
      return absl::OkStatus();
    }
    const std::string reason =
        absl::StrCat("waiting for its environment: ", env.status().message());
    absl::MutexLock lock(&mu_);
    if (reason != last_reason) {
      if (last_reason.empty()) spdlog::info("job {} {}", runtime->id, reason);
      last_reason = reason;
      runtime->reason = reason;
      ++event_version_;
    }
    // Woken when the catalog changes; the timeout is a backstop.
    auto changed = [this, runtime, seen]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return catalog_version_ != seen || runtime->stop.load();
    };
    mu_.AwaitWithTimeout(absl::Condition(&changed), absl::Seconds(1));
  }
}

void JobManager::RunJob(Runtime* runtime) {
  if (absl::StatusOr<StoredJob> stored = store_->GetJob(runtime->id);
      stored.ok() && stored->spec.environment.name.empty()) {
    absl::Status bound = BindWhenOffered(runtime, *std::move(stored));
    if (!bound.ok()) {
      if (!runtime->stop.load()) {
        spdlog::error("job {} failed: {}", runtime->id, bound.ToString());
        (void)store_->SetState(runtime->id, JobState::kFailed,
                               absl::StrCat("resolving its environment: ", bound.message()),
                               clock_->NowUnixMs());
      }
      {
        absl::MutexLock lock(&mu_);
        runtime->reason.clear();
        ++event_version_;
      }
      runtime->finished = true;
      return;
    }
  }
  {
    absl::MutexLock lock(&mu_);
    const int64_t max_total = options_.limits.max_total_bytes;
    // A job runs when a slot is free and its memory fits beside the running
    // jobs' (alone it always fits: Submit checked).
    auto fits = [this, runtime, max_total]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return max_total <= 0 || running_jobs_ == 0 ||
             reserved_bytes_ + runtime->memory_bytes <= max_total;
    };
    auto admitted = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return runtime->stop.load() || (running_jobs_ < options_.max_running_jobs && fits());
    };
    while (!admitted()) {
      runtime->reason =
          running_jobs_ >= options_.max_running_jobs
              ? absl::StrCat("waiting for a slot: ", running_jobs_, " jobs run already (",
                             "--max-running-jobs ", options_.max_running_jobs, ")")
              : absl::StrFormat(
                    "waiting for coordinator memory: needs %.1f MiB, %.1f MiB of %.1f MiB are "
                    "held by running jobs (--max-total-memory)",
                    runtime->memory_bytes / 1048576.0, reserved_bytes_ / 1048576.0,
                    max_total / 1048576.0);
      mu_.Await(absl::Condition(&admitted));
    }
    runtime->reason.clear();
    if (runtime->stop.load()) {
      runtime->finished = true;
      return;
    }
    ++running_jobs_;
    reserved_bytes_ += runtime->memory_bytes;
  }
  absl::Status status;
  try {
    status = RunTraining(runtime);
  } catch (const std::bad_alloc&) {
    // The estimate was too low for this machine: fail the job, keep the
    // coordinator (and every other job) alive.
    status = absl::ResourceExhaustedError(absl::StrFormat(
        "out of memory while training (the estimate was %.1f MiB); lower samples or d, or "
        "raise the coordinator's memory",
        runtime->memory_bytes / 1048576.0));
  }
  const int64_t now = clock_->NowUnixMs();
  if (!status.ok()) {
    if (runtime->cancelled.load()) {
      spdlog::info("job {} cancelled", runtime->id);
    } else if (runtime->stop.load()) {
      spdlog::info("job {} stopped for shutdown; it resumes on restart", runtime->id);
    } else {
      spdlog::error("job {} failed: {}", runtime->id, status.ToString());
      (void)store_->SetState(runtime->id, JobState::kFailed, std::string(status.message()), now);
    }
  }
  {
    absl::MutexLock lock(&mu_);
    --running_jobs_;
    reserved_bytes_ -= runtime->memory_bytes;
    ++event_version_;
  }
  runtime->finished = true;  // last: StartJob joins finished threads under mu_
}

absl::Status JobManager::RunTraining(Runtime* runtime) {
  const std::string& id = runtime->id;
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();

  JobRunContext context;
  context.job_id = id;
  context.stop = &runtime->stop;
  context.environment = stored->spec.environment;
  context.on_waiting = [this, id, runtime, environment = stored->spec.environment](bool waiting) {
    if (runtime->stop.load()) return;
    {
      absl::MutexLock lock(&mu_);
      runtime->reason = waiting ? absl::StrCat(
                                      "waiting for workers: none is connected and available (not "
                                      "quarantined) that offers ",
                                      DescribeBuild(environment))
                                : "";
    }
    (void)store_->SetState(id, waiting ? JobState::kWaitingForWorkers : JobState::kRunning, "",
                           clock_->NowUnixMs());
    if (waiting) spdlog::info("job {} waits for workers", id);
    NotifyEvent();
  };
  std::unique_ptr<RolloutBackend> backend = backends_(context);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(stored->spec, backend.get());
  if (!trainer.ok()) return trainer.status();

  TrainerState state =
      stored->checkpoint.has_value() ? *stored->checkpoint : (*trainer)->InitialState();
  if (absl::Status s = store_->SetState(id, JobState::kRunning, "", clock_->NowUnixMs()); !s.ok()) {
    return s;
  }
  NotifyEvent();

  absl::StatusOr<TrainingResult> result = (*trainer)->Run(
      &state, [&](const IterationRecord& record, const TrainerState& next) -> absl::Status {
        if (absl::Status s = store_->CommitIteration(id, record, next, clock_->NowUnixMs());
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
  if (absl::Status s = store_->Finish(id, *result, clock_->NowUnixMs()); !s.ok()) return s;
  spdlog::info("job {} succeeded: test return {:.6g} after {} iterations", id, result->test_return,
               result->iterations);
  return absl::OkStatus();
}

Job JobManager::ToJob(const StoredJob& stored) {
  Job job;
  {
    absl::MutexLock lock(&mu_);
    auto it = runtimes_.find(stored.id);
    if (it != runtimes_.end() && !IsFinal(stored.state)) job.reason = it->second->reason;
  }
  job.id = stored.id;
  job.name = stored.name;
  job.spec = stored.spec;
  job.state = stored.state;
  job.iteration = stored.iterations_done;
  if (stored.checkpoint.has_value()) {
    job.dist = stored.checkpoint->dist;
    job.lambda = stored.checkpoint->lambda;
  } else {
    job.lambda = stored.spec.lambda.lambda0;
  }
  if (stored.latest.has_value()) {
    // The record's d-sized vectors repeat dist (or are in the history);
    // leaving them out keeps status and watch messages O(N) instead of
    // O(d), which matters for d ~ 1e6 policies.
    job.latest = *stored.latest;
    job.latest->before = SearchDistribution{};
    job.latest->after = SearchDistribution{};
    job.latest->direction = Eigen::VectorXd();
  }
  job.error = stored.error;
  job.result = stored.result;
  job.created_unix_ms = stored.created_unix_ms;
  job.updated_unix_ms = stored.updated_unix_ms;
  return job;
}

absl::StatusOr<Job> JobManager::GetJob(const std::string& id) {
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  return ToJob(*stored);
}

absl::StatusOr<std::vector<JobSummary>> JobManager::ListJobs() {
  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  if (!jobs.ok()) return jobs.status();
  std::vector<JobSummary> out;
  out.reserve(jobs->size());
  for (const StoredJob& job : *jobs) {
    JobSummary s;
    s.id = job.id;
    s.name = job.name;
    s.state = job.state;
    s.iteration = job.iterations_done;
    s.iterations = job.spec.iterations;
    s.env = job.spec.problem.env.name;
    s.method = MethodName(job.spec.method);
    if (job.latest.has_value()) s.mean_return = job.latest->mean_return;
    s.error = job.error;
    out.push_back(std::move(s));
  }
  return out;
}

absl::StatusOr<Job> JobManager::Cancel(const std::string& id) {
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  if (IsFinal(stored->state)) {
    return absl::FailedPreconditionError(absl::StrCat("job ", id, " is already ",
                                                      JobStateName(stored->state),
                                                      "; only unfinished jobs can be cancelled"));
  }
  if (absl::Status s = store_->SetState(id, JobState::kCancelled, "", clock_->NowUnixMs());
      !s.ok()) {
    return s;
  }
  {
    absl::MutexLock lock(&mu_);
    auto it = runtimes_.find(id);
    if (it != runtimes_.end()) {
      it->second->cancelled = true;
      it->second->stop = true;
    }
    ++event_version_;
  }
  return GetJob(id);
}

absl::StatusOr<std::vector<IterationRecord>> JobManager::History(const std::string& id) {
  return store_->History(id);
}

absl::StatusOr<TrainingResult> JobManager::Result(const std::string& id) {
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  if (stored->state != JobState::kSucceeded || !stored->result.has_value()) {
    return absl::FailedPreconditionError(
        absl::StrCat("job ", id, " has no result: it is ", JobStateName(stored->state),
                     stored->error.empty() ? "" : absl::StrCat(" (", stored->error, ")")));
  }
  return *stored->result;
}

absl::Status JobManager::Watch(const std::string& id, int64_t from_iteration,
                               const std::function<bool(const JobEvent&)>& emit,
                               const std::function<bool()>& stop) {
  int64_t next = std::max<int64_t>(0, from_iteration);
  std::optional<JobState> last_state;
  while (true) {
    int64_t version;
    {
      absl::MutexLock lock(&mu_);
      version = event_version_;
    }
    absl::StatusOr<StoredJob> stored = store_->GetJob(id);
    if (!stored.ok()) return stored.status();
    if (stored->iterations_done > next) {
      // Only the records this watcher has not seen: O(1) per new iteration.
      absl::StatusOr<std::vector<IterationRecord>> history =
          store_->HistoryRange(id, next, stored->iterations_done, RecordFields::kAll);
      if (!history.ok()) return history.status();
      Job snapshot = ToJob(*stored);
      snapshot.latest.reset();
      for (const IterationRecord& record : *history) {
        if (record.iteration < next) continue;
        JobEvent event;
        event.record = record;
        event.job = snapshot;
        if (!emit(event)) return absl::CancelledError("watcher went away");
        next = record.iteration + 1;
      }
    }
    if (stored->state != last_state) {
      last_state = stored->state;
      JobEvent event;
      event.state = stored->state;
      event.job = ToJob(*stored);
      event.job.latest.reset();
      if (!emit(event)) return absl::CancelledError("watcher went away");
    }
    if (IsFinal(stored->state) && next >= stored->iterations_done) return absl::OkStatus();
    if (stop && stop()) return absl::CancelledError("watch stopped");
    absl::MutexLock lock(&mu_);
    auto changed = [this, version]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return event_version_ != version || shutting_down_;
    };
    mu_.AwaitWithTimeout(absl::Condition(&changed), absl::Milliseconds(250));
    if (shutting_down_) return absl::UnavailableError("coordinator is shutting down");
  }
}

void JobManager::Shutdown() {
  std::map<std::string, std::unique_ptr<Runtime>> runtimes;
  {
    absl::MutexLock lock(&mu_);
    shutting_down_ = true;
    for (auto& [id, runtime] : runtimes_) runtime->stop = true;
    runtimes.swap(runtimes_);
    ++event_version_;
  }
  for (auto& [id, runtime] : runtimes) {
    if (runtime->thread.joinable()) runtime->thread.join();
  }
}

absl::StatusOr<std::vector<IterationRecord>> JobManager::HistoryPage(const std::string& id,
                                                                     int64_t from,
                                                                     int64_t max_records,
                                                                     RecordFields fields) {
  if (from < 0 || max_records < 0) {
    return absl::InvalidArgumentError(absl::StrCat("history page of job ", id, ": from (", from,
                                                   ") and max_records (", max_records,
                                                   ") must be >= 0"));
  }
  const int64_t to = from > INT64_MAX - max_records ? INT64_MAX : from + max_records;
  return store_->HistoryRange(id, from, to, fields);
}

}  // namespace rpgpe
