#include "server/job_manager.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/names.h"

namespace rpgpe {
namespace {

// Seconds since `start` (steady clock).
double SecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

JobManagerOptions WithDefaults(JobManagerOptions options) {
  if (!options.environments) options.environments = LocalEnvironmentLookup();
  options.trainer_threads = std::max(1, options.trainer_threads);
  options.estimator_threads = std::max(1, options.estimator_threads);
  options.max_uncommitted_iterations = std::max(1, options.max_uncommitted_iterations);
  options.commit_interval_ms = std::max(0, options.commit_interval_ms);
  return options;
}

// Committed records stay in memory (for watchers a little behind) while the
// ring holds at most this many bytes.
constexpr int64_t kRingBytes = 4 << 20;
// A job waits for the committer when its uncommitted records exceed this.
constexpr int64_t kMaxUncommittedBytes = 16 << 20;
// Records read from the store at a time by a watcher that is behind.
constexpr int64_t kWatchPage = 256;

int64_t RecordBytes(const IterationRecord& r) {
  const int64_t doubles =
      r.returns.size() + r.direction.size() + 2 * r.before.eta.size() + 2 * r.after.eta.size();
  return 256 + 8 * doubles;
}

// The record as status shows it: without the d-sized vectors (dist is in
// the job; the history has them).
IterationRecord WithoutVectors(const IterationRecord& record) {
  IterationRecord out;
  out.iteration = record.iteration;
  out.returns = record.returns;
  out.total_steps = record.total_steps;
  out.mean_return = record.mean_return;
  out.lambda = record.lambda;
  out.baseline = record.baseline;
  out.v_hat = record.v_hat;
  out.grad_j_norm = record.grad_j_norm;
  out.direction_norm = record.direction_norm;
  out.test_return = record.test_return;
  out.seconds = record.seconds;
  return out;
}

}  // namespace

JobManager::JobManager(JobStore* store, RolloutBackendFactory backends, Clock* clock,
                       JobManagerOptions options)
    : store_(store),
      backends_(std::move(backends)),
      clock_(clock),
      options_(WithDefaults(std::move(options))),
      estimator_pool_(std::make_unique<ThreadPool>(options_.estimator_threads)) {}

JobManager::~JobManager() { Shutdown(); }

void JobManager::StartThreadsLocked() {
  if (threads_started_ || shutting_down_) return;
  threads_started_ = true;
  for (int i = 0; i < options_.trainer_threads; ++i) {
    pool_.emplace_back([this] { TrainerLoop(); });
  }
  committer_ = std::thread([this] { CommitterLoop(); });
  {
    absl::MutexLock lock(&notify_mu_);
    notify_running_ = true;
  }
  notifier_ = std::thread([this] { NotifierLoop(); });
}

void JobManager::Notify(std::vector<std::function<void()>> wakes) {
  if (wakes.empty()) return;
  {
    absl::MutexLock lock(&notify_mu_);
    if (notify_running_) {
      for (std::function<void()>& wake : wakes) notify_queue_.push_back(std::move(wake));
      return;
    }
  }
  for (const std::function<void()>& wake : wakes) wake();  // no notifier (not started or gone)
}

void JobManager::NotifierLoop() {
  std::vector<std::function<void()>> batch;
  while (true) {
    {
      absl::MutexLock lock(&notify_mu_);
      auto ready = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(notify_mu_) {
        return notify_stop_ || !notify_queue_.empty();
      };
      notify_mu_.Await(absl::Condition(&ready));
      if (notify_queue_.empty()) {  // stopping, and everything was delivered
        notify_running_ = false;
        return;
      }
      batch.swap(notify_queue_);
    }
    for (const std::function<void()>& wake : batch) wake();
    batch.clear();
  }
}

absl::StatusOr<int64_t> JobManager::Admit(const JobSpec& spec) const {
  absl::StatusOr<int> dim = ParameterDimension(spec);
  if (!dim.ok()) return dim.status();
  if (absl::Status s = CheckJobLimits(spec, *dim, options_.limits); !s.ok()) return s;
  return EstimateJobMemory(spec, *dim);
}

std::shared_ptr<JobManager::LiveJob> JobManager::NewLiveJob(const StoredJob& stored) {
  auto job = std::make_shared<LiveJob>();
  job->id = stored.id;
  job->name = stored.name;
  job->created_unix_ms = stored.created_unix_ms;
  job->first_iteration = stored.first_iteration;
  job->forked_from = stored.forked_from;
  job->spec = stored.spec;
  job->state = stored.state;
  job->error = stored.error;
  job->updated_unix_ms = stored.updated_unix_ms;
  job->published = stored.iterations_done;
  job->committed = stored.iterations_done;
  job->ring_first = stored.iterations_done;
  job->checkpoint = stored.checkpoint;
  if (stored.latest.has_value()) {
    job->ring.push_back(std::make_shared<const IterationRecord>(*stored.latest));
    job->ring_first = stored.latest->iteration;
    job->ring_bytes = RecordBytes(*stored.latest);
  }
  job->result = stored.result;
  return job;
}

absl::Status JobManager::Recover() {
  absl::StatusOr<std::vector<std::string>> ids = store_->UnfinishedJobIds();
  if (!ids.ok()) return ids.status();
  std::vector<std::shared_ptr<LiveJob>> jobs;
  for (const std::string& id : *ids) {
    absl::StatusOr<StoredJob> stored = store_->GetJob(id);
    if (stored.ok() && stored->spec.environment.name.empty()) {
      // Never bound (it waits for its environment, or was stored before
      // jobs kept their descriptor): it binds once the environment is
      // offered, and is never failed for want of it.
      spdlog::info("job {} resumes waiting for environment {}", id, stored->spec.problem.env.name);
      std::shared_ptr<LiveJob> job = NewLiveJob(*stored);
      job->phase = Phase::kUnbound;
      jobs.push_back(job);
      continue;
    }
    absl::StatusOr<int64_t> memory =
        stored.ok() ? Admit(stored->spec) : absl::StatusOr<int64_t>(stored.status());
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
    spdlog::info("job {} resumes from iteration {}", id, stored->iterations_done);
    std::shared_ptr<LiveJob> job = NewLiveJob(*stored);
    job->phase = Phase::kQueued;
    job->memory_bytes = *memory;
    jobs.push_back(job);
  }
  absl::MutexLock lock(&mu_);
  if (shutting_down_) return absl::OkStatus();
  for (const std::shared_ptr<LiveJob>& job : jobs) {
    if (live_.count(job->id) > 0) continue;
    ScheduleLocked(job);
  }
  AdmitLocked();
  StartThreadsLocked();
  return absl::OkStatus();
}

void JobManager::ScheduleLocked(const std::shared_ptr<LiveJob>& job) {
  live_[job->id] = job;
  if (job->phase == Phase::kUnbound) {
    EnqueueLocked(job);  // tries to bind at once
  } else {
    admission_queue_.push_back(job);
  }
}

void JobManager::AwaitDrainedLocked(const std::string& id) {
  auto drained = [this, &id]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return shutting_down_ || draining_.count(id) == 0;
  };
  mu_.Await(absl::Condition(&drained));
}

absl::StatusOr<std::string> JobManager::Submit(const JobRequest& request) {
  // What needs no environment first (names, sizes, ranges).
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request, nullptr);
  if (!spec.ok()) return spec.status();
  absl::StatusOr<EnvironmentInfo> env =
      options_.environments(request.env.name, request.env_version);
  absl::StatusOr<int64_t> memory = 0;  // unknown until bound
  bool bound = false;
  if (env.ok()) {
    // ResolveJobSpec(request, &*env) is this resolution plus the binding.
    if (absl::Status s = BindEnvironment(*env, &*spec); !s.ok()) return s;
    memory = Admit(*spec);
    if (!memory.ok()) return memory.status();
    bound = true;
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
  const int64_t now = clock_->NowUnixMs();
  absl::StatusOr<std::string> id = store_->CreateJob(*spec, request.name, now);
  if (!id.ok()) return id.status();
  spdlog::info("job {} submitted: {} {} N={} T={} iterations={} seed={}{}", *id,
               spec->problem.env.name, MethodName(spec->method), spec->samples,
               spec->problem.horizon, spec->iterations, spec->problem.seed,
               request.name.empty() ? "" : absl::StrCat(" name=", request.name));
  StoredJob stored;
  stored.id = *id;
  stored.name = request.name;
  stored.spec = *std::move(spec);
  stored.created_unix_ms = now;
  stored.updated_unix_ms = now;
  std::shared_ptr<LiveJob> job = NewLiveJob(stored);
  job->memory_bytes = *memory;
  absl::MutexLock lock(&mu_);
  if (shutting_down_) return id;  // stored: the next Recover() starts it
  live_[*id] = job;
  if (bound) {
    job->phase = Phase::kQueued;
    admission_queue_.push_back(job);
    AdmitLocked();
  } else {
    job->phase = Phase::kUnbound;
    EnqueueLocked(job);
  }
  StartThreadsLocked();
  return id;
}

void JobManager::NotifyEnvironmentsChanged() {
  absl::MutexLock lock(&mu_);
  ++catalog_version_;
  for (auto& [id, job] : live_) {
    if (job->phase == Phase::kParked || (job->phase == Phase::kUnbound && !job->on_thread)) {
      EnqueueLocked(job);
    }
  }
}

void JobManager::EnqueueLocked(const std::shared_ptr<LiveJob>& job) {
  if (job->on_thread) return;  // its thread decides where it goes next
  if (job->phase == Phase::kParked) job->phase = Phase::kRunnable;
  if (std::find(run_queue_.begin(), run_queue_.end(), job) != run_queue_.end()) return;
  run_queue_.push_back(job);
}

void JobManager::AdmitLocked() {
  const int64_t max_total = options_.limits.max_total_bytes;
  for (auto it = admission_queue_.begin(); it != admission_queue_.end();) {
    const std::shared_ptr<LiveJob>& job = *it;
    if (job->phase != Phase::kQueued) {
      it = admission_queue_.erase(it);
      continue;
    }
    const bool slot = running_jobs_ < options_.max_running_jobs;
    // Alone a job always fits: Submit checked it against the per-job limit.
    const bool fits =
        max_total <= 0 || running_jobs_ == 0 || reserved_bytes_ + job->memory_bytes <= max_total;
    if (slot && fits) {
      ++running_jobs_;
      reserved_bytes_ += job->memory_bytes;
      job->admitted = true;
      job->phase = Phase::kRunnable;
      job->reason.clear();
      run_queue_.push_back(job);
      it = admission_queue_.erase(it);
      continue;
    }
    if (!slot) break;  // nobody behind it gets one either
    ++it;              // first fit: a smaller job behind may fit the memory
  }
}

std::string JobManager::QueuedReasonLocked(const LiveJob& job) const {
  if (running_jobs_ >= options_.max_running_jobs) {
    return absl::StrCat("waiting for a slot: ", running_jobs_, " jobs run already (",
                        "--max-running-jobs ", options_.max_running_jobs, ")");
  }
  return absl::StrFormat(
      "waiting for coordinator memory: needs %.1f MiB, %.1f MiB of %.1f MiB are held by running "
      "jobs (--max-total-memory)",
      job.memory_bytes / 1048576.0, reserved_bytes_ / 1048576.0,
      options_.limits.max_total_bytes / 1048576.0);
}

void JobManager::CollectWakesLocked(LiveJob* job, std::vector<std::function<void()>>* wakes) {
  for (std::function<void()>* wake : job->wakes) wakes->push_back(*wake);
}

void JobManager::ChangedLocked(LiveJob* job, std::vector<std::function<void()>>* wakes) {
  ++job->state_version;
  CollectWakesLocked(job, wakes);
}

void JobManager::TrainerLoop() {
  while (true) {
    std::shared_ptr<LiveJob> job;
    {
      absl::MutexLock lock(&mu_);
      auto ready = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
        return shutting_down_ || !run_queue_.empty();
      };
      mu_.Await(absl::Condition(&ready));
      if (shutting_down_) return;
      job = run_queue_.front();
      run_queue_.pop_front();
      if (job->phase == Phase::kDone || job->on_thread) continue;
      job->on_thread = true;
      job->seen_catalog = catalog_version_;
    }
    Work(job);
    std::unique_ptr<Trainer> trainer;
    std::unique_ptr<RolloutBackend> backend;
    {
      absl::MutexLock lock(&mu_);
      job->on_thread = false;
      if (auto it = draining_.find(job->id); it != draining_.end() && job->phase == Phase::kDone) {
        if (--it->second == 0) draining_.erase(it);
      }
      if (shutting_down_) {
        // Stays as it is; Shutdown drops the trainers.
      } else if (job->phase == Phase::kRunnable) {
        run_queue_.push_back(job);  // the back of the queue: round robin
      } else if ((job->phase == Phase::kUnbound || job->phase == Phase::kParked) &&
                 job->seen_catalog != catalog_version_) {
        // The catalog changed while it found nothing: try again at once.
        EnqueueLocked(job);
      } else if (job->phase == Phase::kDone) {
        // Retired (finished, failed, cancelled): its trainer goes now, off
        // the lock (a backend may wait for its in-flight chunks).
        trainer = std::move(job->trainer);
        backend = std::move(job->backend);
      }
      // kUnbound and kParked jobs wait for NotifyEnvironmentsChanged (or
      // the committer's backstop); shut-down jobs stay as they are.
    }
  }
}

void JobManager::Work(const std::shared_ptr<LiveJob>& job) {
  Phase phase;
  bool started;
  {
    absl::MutexLock lock(&mu_);
    phase = job->phase;
    started = job->started;
  }
  if (phase == Phase::kUnbound) {
    TryBind(job);
    return;
  }
  if (phase != Phase::kRunnable) return;
  if (!started) {
    absl::Status s;
    try {
      s = StartTraining(job);
    } catch (const std::bad_alloc&) {
      s = absl::ResourceExhaustedError("out of memory while starting the job");
    }
    if (!s.ok()) {
      FailJob(job, std::string(s.message()));
      return;
    }
  }
  // Every iteration published (also when it resumed after the last one
  // was committed but before it finished): measure and finish.
  if (job->run_state.iteration >= job->trainer->spec().iterations) {
    FinishJob(job);
    return;
  }
  RunOneIteration(job);
}

bool JobManager::MaybePark(const std::shared_ptr<LiveJob>& job, const absl::Status& status) {
  {
    absl::MutexLock lock(&mu_);
    if (!job->park_requested || !absl::IsCancelled(status) || job->cancel_requested ||
        shutting_down_) {
      return false;
    }
    job->park_requested = false;
    job->interrupt = false;
    job->reason = absl::StrCat(
        "waiting for workers: none is connected and available (not quarantined) that offers ",
        DescribeBuild(job->spec.environment));
    job->phase = Phase::kParked;
    if (job->state == JobState::kWaitingForWorkers) return true;
  }
  spdlog::info("job {} waits for workers", job->id);
  if (absl::Status s = SetState(job, JobState::kWaitingForWorkers, ""); !s.ok()) {
    spdlog::error("job {}: {}", job->id, s.ToString());
  }
  return true;
}

void JobManager::TryBind(const std::shared_ptr<LiveJob>& job) {
  JobSpec spec;
  {
    absl::MutexLock lock(&mu_);
    spec = job->spec;
  }
  const std::string& name = spec.problem.env.name;
  absl::StatusOr<EnvironmentInfo> env = options_.environments(name, spec.environment.version);
  std::vector<std::function<void()>> wakes;
  if (!env.ok()) {
    const std::string reason =
        absl::StrCat("waiting for its environment: ", env.status().message());
    {
      absl::MutexLock lock(&mu_);
      if (reason != job->reason) {
        if (job->reason.empty()) spdlog::info("job {} {}", job->id, reason);
        job->reason = reason;
        ChangedLocked(job.get(), &wakes);
      }
    }
    Notify(std::move(wakes));
    return;  // stays kUnbound; re-enqueued when the catalog changes
  }
  absl::Status bound = BindEnvironment(*env, &spec);
  absl::StatusOr<int64_t> memory = bound.ok() ? Admit(spec) : absl::StatusOr<int64_t>(bound);
  if (memory.ok()) {
    bound = store_->BindSpec(job->id, spec, job->name, clock_->NowUnixMs());
  } else {
    bound = memory.status();
  }
  if (!bound.ok()) {
    FailJob(job, absl::StrCat("resolving its environment: ", bound.message()));
    return;
  }
  spdlog::info("job {} resolved against {}", job->id, DescribeBuild(*env));
  {
    absl::MutexLock lock(&mu_);
    if (job->phase != Phase::kUnbound) return;  // cancelled meanwhile
    job->spec = spec;
    job->memory_bytes = *memory;
    job->reason.clear();
    job->phase = Phase::kQueued;
    ChangedLocked(job.get(), &wakes);
    admission_queue_.push_back(job);
    AdmitLocked();
  }
  Notify(std::move(wakes));
}

absl::Status JobManager::StartTraining(const std::shared_ptr<LiveJob>& job) {
  JobSpec spec;
  std::optional<TrainerState> checkpoint;
  {
    absl::MutexLock lock(&mu_);
    spec = job->spec;
    checkpoint = job->checkpoint;
  }
  JobRunContext context;
  context.job_id = job->id;
  context.stop = &job->interrupt;
  context.environment = spec.environment;
  context.on_waiting = [this, raw = job.get()](bool waiting) {
    if (!waiting) return;
    // No worker can take the job's chunks: give the thread back and park
    // the job until the catalog changes; the iteration is recomputed then.
    absl::MutexLock lock(&mu_);
    raw->park_requested = true;
    raw->interrupt = true;
  };
  job->backend = backends_(context);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(spec, job->backend.get());
  if (!trainer.ok()) return trainer.status();
  job->trainer = *std::move(trainer);
  job->trainer->set_estimator_pool(estimator_pool_.get());
  job->run_state = checkpoint.has_value() ? *checkpoint : job->trainer->InitialState();
  job->started = true;
  {
    absl::MutexLock lock(&mu_);
    if (job->state == JobState::kRunning) return absl::OkStatus();
  }
  return SetState(job, JobState::kRunning, "");
}

absl::Status JobManager::SetState(const std::shared_ptr<LiveJob>& job, JobState state,
                                  const std::string& error) {
  if (job == nullptr) return absl::OkStatus();  // retired meanwhile
  if (absl::Status s = store_->SetState(job->id, state, error, clock_->NowUnixMs()); !s.ok()) {
    return s;
  }
  std::vector<std::function<void()>> wakes;
  {
    absl::MutexLock lock(&mu_);
    job->state = state;
    job->error = error;
    job->updated_unix_ms = clock_->NowUnixMs();
    ChangedLocked(job.get(), &wakes);
  }
  Notify(std::move(wakes));
  return absl::OkStatus();
}

void JobManager::RunOneIteration(const std::shared_ptr<LiveJob>& job) {
  const std::string& id = job->id;
  absl::StatusOr<IterationRecord> record;
  try {
    record = job->trainer->RunIteration(&job->run_state);
  } catch (const std::bad_alloc&) {
    // The estimate was too low for this machine: fail the job, keep the
    // coordinator (and every other job) alive.
    int64_t memory;
    {
      absl::MutexLock lock(&mu_);
      memory = job->memory_bytes;
    }
    record = absl::ResourceExhaustedError(absl::StrFormat(
        "out of memory while training (the estimate was %.1f MiB); lower samples or d, or "
        "raise the coordinator's memory",
        memory / 1048576.0));
  }
  if (!record.ok()) {
    {
      absl::MutexLock lock(&mu_);
      if (job->cancel_requested || shutting_down_) return;  // Cancel/Shutdown finish it
    }
    if (!MaybePark(job, record.status())) FailJob(job, std::string(record.status().message()));
    return;
  }
  // What the job's record_vectors policy does not keep is gone before
  // anyone sees the record: watchers and the store get the same record.
  StripUnrecordedVectors(job->trainer->spec(), &*record);
  const bool strict = options_.commit_interval_ms == 0;
  if (strict) {
    const auto commit_start = std::chrono::steady_clock::now();
    const absl::Status s =
        store_->CommitIteration(id, *record, job->run_state, clock_->NowUnixMs());
    commit_seconds_.Observe(SecondsSince(commit_start));
    if (!s.ok()) {
      FailJob(job, std::string(s.message()));
      return;
    }
  }
  spdlog::debug("job {} iteration {}: mean return {:.6g}, lambda {:.1e}, |d| {:.4g} ({:.3f} s)", id,
                record->iteration, record->mean_return, record->lambda, record->direction_norm,
                record->seconds);
  std::vector<std::function<void()>> wakes;
  bool finished = false;
  bool resume_running = false;
  {
    absl::MutexLock lock(&mu_);
    if (!strict && (job->cancel_requested || shutting_down_)) {
      return;  // not published: recomputed on resume (never, if cancelled)
    }
    if (job->park_requested && !job->cancel_requested && !shutting_down_) {
      // Workers came back before the dispatcher gave up: go on.
      job->park_requested = false;
      job->interrupt = false;
    }
    job->ring_bytes += RecordBytes(*record);
    job->ring.push_back(std::make_shared<const IterationRecord>(*std::move(record)));
    ++job->published;
    iterations_published_.Increment();
    job->checkpoint = job->run_state;
    if (strict) job->committed = job->published;
    TrimRing(job.get());
    job->updated_unix_ms = clock_->NowUnixMs();
    resume_running = job->state == JobState::kWaitingForWorkers;
    CollectWakesLocked(job.get(), &wakes);
    finished = job->run_state.iteration >= job->spec.iterations;
    // Backpressure: the store must keep up.
    // (The ring holds the uncommitted records and at most kRingBytes of
    // committed ones.)
    auto caught_up = [this, job]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return (job->published - job->committed < options_.max_uncommitted_iterations &&
              job->ring_bytes <= kRingBytes + kMaxUncommittedBytes) ||
             shutting_down_ || job->cancel_requested;
    };
    if (!caught_up()) {
      flush_requested_ = true;
      mu_.Await(absl::Condition(&caught_up));
    }
  }
  Notify(std::move(wakes));
  if (resume_running) {
    {
      absl::MutexLock lock(&mu_);
      job->reason.clear();
    }
    (void)SetState(job, JobState::kRunning, "");
  }
  if (finished) FinishJob(job);  // on this thread, at once: its test episodes
}

void JobManager::FinishJob(const std::shared_ptr<LiveJob>& job) {
  SearchDistribution dist = job->run_state.dist;
  absl::StatusOr<double> test =
      job->trainer->TestReturn(dist, job->run_state.iteration, job->spec.test_episodes);
  {
    absl::MutexLock lock(&mu_);
    if (job->cancel_requested || shutting_down_) return;
  }
  if (!test.ok()) {
    // Parked: Work() finishes it again once workers are back.
    if (!MaybePark(job, test.status())) FailJob(job, std::string(test.status().message()));
    return;
  }
  TrainingResult result;
  result.dist = std::move(dist);
  result.iterations = job->run_state.iteration;
  result.test_return = *test;
  if (absl::Status s = Flush(); !s.ok()) {
    FailJob(job, std::string(s.message()));
    return;
  }
  if (absl::Status s = store_->Finish(job->id, result, clock_->NowUnixMs()); !s.ok()) {
    FailJob(job, std::string(s.message()));
    return;
  }
  spdlog::info("job {} succeeded: test return {:.6g} after {} iterations", job->id,
               result.test_return, result.iterations);
  std::vector<std::function<void()>> wakes;
  {
    absl::MutexLock lock(&mu_);
    job->state = JobState::kSucceeded;
    job->result = std::move(result);
    job->reason.clear();
    job->updated_unix_ms = clock_->NowUnixMs();
    ChangedLocked(job.get(), &wakes);
    RetireLocked(job);
  }
  Notify(std::move(wakes));
}

void JobManager::FailJob(const std::shared_ptr<LiveJob>& job, const std::string& error) {
  {
    absl::MutexLock lock(&mu_);
    if (job->cancel_requested || shutting_down_ || job->phase == Phase::kDone) return;
  }
  spdlog::error("job {} failed: {}", job->id, error);
  // What it published is committed first: seen records never go away.
  if (absl::Status s = Flush(); !s.ok()) {
    spdlog::error("job {}: committing before failing it: {}", job->id, s.ToString());
  }
  if (absl::Status s = store_->SetState(job->id, JobState::kFailed, error, clock_->NowUnixMs());
      !s.ok()) {
    spdlog::error("job {}: cannot mark it failed: {}", job->id, s.ToString());
  }
  std::vector<std::function<void()>> wakes;
  {
    absl::MutexLock lock(&mu_);
    job->state = JobState::kFailed;
    job->error = error;
    job->reason.clear();
    job->updated_unix_ms = clock_->NowUnixMs();
    ChangedLocked(job.get(), &wakes);
    RetireLocked(job);
  }
  Notify(std::move(wakes));
}

void JobManager::RetireLocked(const std::shared_ptr<LiveJob>& job) {
  if (job->admitted) {
    job->admitted = false;
    --running_jobs_;
    reserved_bytes_ -= job->memory_bytes;
  }
  job->phase = Phase::kDone;
  if (job->on_thread) ++draining_[job->id];  // TrainerLoop lets go of it
  live_.erase(job->id);
  AdmitLocked();
}

absl::Status JobManager::CommitRound() {
  absl::MutexLock round(&commit_mu_);
  std::vector<IterationBatch> batches;
  std::vector<std::shared_ptr<LiveJob>> jobs;
  std::vector<int64_t> upto;
  {
    absl::MutexLock lock(&mu_);
    flush_requested_ = false;
    for (auto& [id, job] : live_) {
      if (job->published == job->committed) continue;
      IterationBatch batch;
      batch.job_id = id;
      for (int64_t i = job->committed; i < job->published; ++i) {
        batch.records.push_back(*job->ring[i - job->ring_first]);
      }
      batch.next = *job->checkpoint;
      batches.push_back(std::move(batch));
      jobs.push_back(job);
      upto.push_back(job->published);
    }
  }
  absl::Status status = absl::OkStatus();
  if (!batches.empty()) {
    const int64_t now = clock_->NowUnixMs();
    const auto commit_start = std::chrono::steady_clock::now();
    status = store_->CommitIterations(batches, now);
    commit_seconds_.Observe(SecondsSince(commit_start));
    if (!status.ok() && batches.size() > 1) {
      // One job's batch may be the culprit: commit each alone, so that the
      // others go on.
      spdlog::warn("group commit of {} jobs failed ({}); committing them one by one",
                   batches.size(), status.ToString());
      status = absl::OkStatus();
      for (size_t i = 0; i < batches.size(); ++i) {
        absl::Status one = store_->CommitIterations({batches[i]}, now);
        if (one.ok()) continue;
        status = one;
        absl::MutexLock lock(&mu_);
        upto[i] = -1;
      }
    }
  }
  std::vector<std::shared_ptr<LiveJob>> failed;
  {
    absl::MutexLock lock(&mu_);
    for (size_t i = 0; i < jobs.size(); ++i) {
      LiveJob* job = jobs[i].get();
      if (status.ok() || (batches.size() > 1 && upto[i] >= 0)) {
        job->committed = upto[i];
        TrimRing(job);
      } else {
        failed.push_back(jobs[i]);
      }
    }
  }
  for (const std::shared_ptr<LiveJob>& job : failed) {
    // The store refuses this job's iterations (disk full, a damaged row):
    // it cannot go on; it fails with the store's reason.
    absl::Status why = status;
    {
      absl::MutexLock lock(&mu_);
      if (job->cancel_requested || shutting_down_ || job->phase == Phase::kDone) continue;
      job->cancel_requested = true;  // stop publishing
      job->interrupt = true;
      job->published = job->committed;  // what a restart would recompute anyway
      while (job->ring_first + static_cast<int64_t>(job->ring.size()) > job->published &&
             !job->ring.empty()) {
        job->ring_bytes -= RecordBytes(*job->ring.back());
        job->ring.pop_back();
      }
    }
    spdlog::error("job {} failed: committing its iterations: {}", job->id, why.ToString());
    (void)store_->SetState(job->id, JobState::kFailed,
                           absl::StrCat("committing its iterations: ", why.message()),
                           clock_->NowUnixMs());
    std::vector<std::function<void()>> wakes;
    {
      absl::MutexLock lock(&mu_);
      job->state = JobState::kFailed;
      job->error = absl::StrCat("committing its iterations: ", why.message());
      ChangedLocked(job.get(), &wakes);
      RetireLocked(job);  // a pool thread working on it drops it when it returns
    }
    Notify(std::move(wakes));
  }
  return status;
}

absl::Status JobManager::Flush() {
  if (options_.commit_interval_ms == 0) return absl::OkStatus();
  return CommitRound();
}

void JobManager::CommitterLoop() {
  const absl::Duration interval = absl::Milliseconds(std::max(1, options_.commit_interval_ms));
  absl::Time last_backstop = absl::Now();
  while (true) {
    {
      absl::MutexLock lock(&mu_);
      auto due = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
        return shutting_down_ || flush_requested_;
      };
      mu_.AwaitWithTimeout(absl::Condition(&due), interval);
      if (shutting_down_) return;  // Shutdown() commits the rest
    }
    if (options_.commit_interval_ms > 0) (void)CommitRound();
    if (absl::Now() - last_backstop >= absl::Seconds(1)) {
      // A backstop for catalog changes that were not notified.
      last_backstop = absl::Now();
      absl::MutexLock lock(&mu_);
      for (auto& [id, job] : live_) {
        if (job->phase == Phase::kParked || job->phase == Phase::kUnbound) EnqueueLocked(job);
      }
    }
  }
}

void JobManager::TrimRing(LiveJob* job) {
  while (job->ring.size() > 1 && job->ring_first < job->committed && job->ring_bytes > kRingBytes) {
    job->ring_bytes -= RecordBytes(*job->ring.front());
    job->ring.pop_front();
    ++job->ring_first;
  }
}

void JobManager::AppendPublished(const LiveJob& job, int64_t from, int64_t to, RecordFields fields,
                                 std::vector<IterationRecord>* records) {
  // A record before ring_first is committed: the caller's store read had it
  // (or its page ended before it).
  if (from < job.ring_first) return;
  for (int64_t i = from; i < to && i < job.published; ++i) {
    const IterationRecord& record = *job.ring[i - job.ring_first];
    records->push_back(fields == RecordFields::kScalars ? WithoutVectors(record) : record);
  }
}

std::shared_ptr<JobManager::LiveJob> JobManager::FindLive(const std::string& id) {
  absl::MutexLock lock(&mu_);
  auto it = live_.find(id);
  return it == live_.end() ? nullptr : it->second;
}

Job JobManager::ToJobLocked(const LiveJob& live) const {
  Job job;
  job.id = live.id;
  job.name = live.name;
  job.spec = live.spec;
  job.state = live.state;
  job.iteration = live.published;
  if (live.checkpoint.has_value()) {
    job.dist = live.checkpoint->dist;
    job.lambda = live.checkpoint->lambda;
  } else {
    job.lambda = live.spec.lambda.lambda0;
  }
  if (!live.ring.empty()) job.latest = WithoutVectors(*live.ring.back());
  job.error = live.error;
  if (!IsFinal(live.state)) {
    job.reason = live.phase == Phase::kQueued ? QueuedReasonLocked(live) : live.reason;
  }
  job.result = live.result;
  job.created_unix_ms = live.created_unix_ms;
  job.updated_unix_ms = live.updated_unix_ms;
  job.forked_from = live.forked_from;
  job.first_iteration = live.first_iteration;
  return job;
}

Job JobManager::ToJob(const StoredJob& stored) {
  Job job;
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
  if (stored.latest.has_value()) job.latest = WithoutVectors(*stored.latest);
  job.error = stored.error;
  job.result = stored.result;
  job.created_unix_ms = stored.created_unix_ms;
  job.updated_unix_ms = stored.updated_unix_ms;
  job.forked_from = stored.forked_from;
  job.first_iteration = stored.first_iteration;
  return job;
}

absl::StatusOr<Job> JobManager::GetJob(const std::string& id) {
  {
    absl::MutexLock lock(&mu_);
    auto it = live_.find(id);
    if (it != live_.end()) return ToJobLocked(*it->second);
  }
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  return ToJob(*stored);
}

absl::StatusOr<std::vector<JobSummary>> JobManager::ListJobs() {
  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  if (!jobs.ok()) return jobs.status();
  std::vector<JobSummary> out;
  out.reserve(jobs->size());
  absl::MutexLock lock(&mu_);
  for (const StoredJob& stored : *jobs) {
    auto it = live_.find(stored.id);
    const Job job = it != live_.end() ? ToJobLocked(*it->second) : ToJob(stored);
    JobSummary s;
    // The final test return once succeeded (when measured), else the latest
    // test iteration among the records held in memory (or the stored latest).
    if (job.result.has_value() && job.spec.test_episodes > 0) {
      s.test_return = job.result->test_return;
    } else if (it != live_.end()) {
      const auto& ring = it->second->ring;
      for (auto r = ring.rbegin(); r != ring.rend() && !s.test_return.has_value(); ++r) {
        s.test_return = (*r)->test_return;
      }
    } else if (job.latest.has_value()) {
      s.test_return = job.latest->test_return;
    }
    s.id = job.id;
    s.name = job.name;
    s.state = job.state;
    s.iteration = job.iteration;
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
  std::shared_ptr<LiveJob> job = FindLive(id);
  // Not live: cancelled in the store, unless it was resumed meanwhile (then
  // it is cancelled as a live job, below).
  std::optional<absl::MutexLock> lifecycle;
  if (job == nullptr) {
    lifecycle.emplace(&lifecycle_mu_);
    job = FindLive(id);
  }
  if (job == nullptr) {
    absl::StatusOr<StoredJob> stored = store_->GetJob(id);
    if (!stored.ok()) return stored.status();
    if (IsFinal(stored->state)) {
      return absl::FailedPreconditionError(absl::StrCat("job ", id, " is already ",
                                                        JobStateName(stored->state),
                                                        "; only unfinished jobs can be cancelled"));
    }
    // Not live (this coordinator is shutting down): cancel it in the store.
    if (absl::Status s = store_->SetState(id, JobState::kCancelled, "", clock_->NowUnixMs());
        !s.ok()) {
      return s;
    }
    return GetJob(id);
  }
  {
    absl::MutexLock lock(&mu_);
    if (IsFinal(job->state) || job->cancel_requested) {
      return absl::FailedPreconditionError(
          absl::StrCat("job ", id, " is already ",
                       JobStateName(job->cancel_requested ? JobState::kCancelled : job->state),
                       "; only unfinished jobs can be cancelled"));
    }
    job->cancel_requested = true;  // nothing more is published
    job->interrupt = true;
  }
  // Every iteration published before the cancel is committed with it.
  if (absl::Status s = Flush(); !s.ok()) return s;
  if (absl::Status s = store_->SetState(id, JobState::kCancelled, "", clock_->NowUnixMs());
      !s.ok()) {
    return s;
  }
  spdlog::info("job {} cancelled", id);
  std::vector<std::function<void()>> wakes;
  Job out;
  std::unique_ptr<Trainer> trainer;
  std::unique_ptr<RolloutBackend> backend;
  {
    absl::MutexLock lock(&mu_);
    job->state = JobState::kCancelled;
    job->reason.clear();
    job->updated_unix_ms = clock_->NowUnixMs();
    ChangedLocked(job.get(), &wakes);
    // A pool thread working on it stops at once (interrupt) and drops its
    // trainer; otherwise it goes here, off the lock.
    RetireLocked(job);
    out = ToJobLocked(*job);
    if (!job->on_thread) {
      trainer = std::move(job->trainer);
      backend = std::move(job->backend);
    }
  }
  Notify(std::move(wakes));
  return out;
}

absl::Status JobManager::Delete(const std::string& id) {
  absl::MutexLock lifecycle(&lifecycle_mu_);
  {
    absl::MutexLock lock(&mu_);
    if (shutting_down_) return absl::UnavailableError("coordinator is shutting down");
    AwaitDrainedLocked(id);
    auto it = live_.find(id);
    if (it != live_.end()) {
      return absl::FailedPreconditionError(absl::StrCat(
          "job ", id, " is ",
          JobStateName(it->second->cancel_requested ? JobState::kCancelled : it->second->state),
          "; only finished jobs (succeeded, failed, cancelled) can be deleted: cancel it first"));
    }
  }
  if (absl::Status s = store_->DeleteJob(id); !s.ok()) return s;
  spdlog::info("job {} deleted", id);
  return absl::OkStatus();
}

absl::StatusOr<Job> JobManager::Resume(const std::string& id) {
  absl::MutexLock lifecycle(&lifecycle_mu_);
  {
    absl::MutexLock lock(&mu_);
    if (shutting_down_) return absl::UnavailableError("coordinator is shutting down");
    AwaitDrainedLocked(id);
    auto it = live_.find(id);
    if (it != live_.end()) {
      return absl::FailedPreconditionError(absl::StrCat("job ", id, " is ",
                                                        JobStateName(it->second->state),
                                                        "; only cancelled jobs can be resumed"));
    }
  }
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  if (stored->state != JobState::kCancelled) {
    return absl::FailedPreconditionError(absl::StrCat(
        "job ", id, " is ", JobStateName(stored->state), "; only cancelled jobs can be resumed"));
  }
  const bool bound = !stored->spec.environment.name.empty();
  int64_t memory = 0;
  if (bound) {
    absl::StatusOr<int64_t> admitted = Admit(stored->spec);
    if (!admitted.ok()) {
      return absl::FailedPreconditionError(absl::StrCat(
          "job ", id, " cannot be resumed by this coordinator: ", admitted.status().message()));
    }
    memory = *admitted;
  }
  const int64_t now = clock_->NowUnixMs();
  if (absl::Status s = store_->Reopen(id, now); !s.ok()) return s;
  stored->state = JobState::kPending;
  stored->error.clear();
  stored->updated_unix_ms = now;
  spdlog::info("job {} resumed from iteration {}", id, stored->iterations_done);
  std::shared_ptr<LiveJob> job = NewLiveJob(*stored);
  job->phase = bound ? Phase::kQueued : Phase::kUnbound;
  job->memory_bytes = memory;
  absl::MutexLock lock(&mu_);
  if (shutting_down_) return ToJob(*stored);  // PENDING in the store: the next Recover() runs it
  ScheduleLocked(job);
  AdmitLocked();
  StartThreadsLocked();
  return ToJobLocked(*job);
}

absl::StatusOr<Job> JobManager::Fork(const std::string& id, int64_t iterations,
                                     const std::string& name) {
  if (iterations < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("iterations: the fork's number of iterations must be >= 1, got ", iterations));
  }
  absl::MutexLock lifecycle(&lifecycle_mu_);
  absl::StatusOr<StoredJob> parent = store_->GetJob(id);
  if (!parent.ok()) return parent.status();
  if (!IsFinal(parent->state) || FindLive(id) != nullptr) {
    return absl::FailedPreconditionError(
        absl::StrCat("job ", id, " is ", JobStateName(parent->state),
                     "; only finished jobs (succeeded, failed, cancelled) can be forked: wait "
                     "for it, or cancel it first"));
  }
  if (!parent->checkpoint.has_value() || parent->iterations_done == 0) {
    return absl::FailedPreconditionError(
        absl::StrCat("job ", id, " has no iteration to continue from; submit its spec again"));
  }
  const TrainerState& start = *parent->checkpoint;
  if (iterations > kMaxIterations - start.iteration) {
    return absl::InvalidArgumentError(
        absl::StrCat("iterations: the fork of ", id, " would end at iteration ", start.iteration,
                     " + ", iterations, ", past the limit of ", kMaxIterations, " iterations"));
  }
  JobSpec spec = parent->spec;
  spec.iterations = static_cast<int>(start.iteration + iterations);
  if (absl::Status s = ValidateJobSpec(spec); !s.ok()) return s;
  absl::StatusOr<int64_t> memory = Admit(spec);
  if (!memory.ok()) return memory.status();
  const std::string fork_name = name.empty() ? parent->name : name;
  {
    absl::MutexLock lock(&mu_);
    if (shutting_down_) return absl::UnavailableError("coordinator is shutting down");
  }
  const int64_t now = clock_->NowUnixMs();
  absl::StatusOr<std::string> fork_id = store_->CreateFork(spec, fork_name, id, start, now);
  if (!fork_id.ok()) return fork_id.status();
  spdlog::info("job {} forked from {} at iteration {}: {} more iterations", *fork_id, id,
               start.iteration, iterations);
  StoredJob stored;
  stored.id = *fork_id;
  stored.name = fork_name;
  stored.spec = std::move(spec);
  stored.iterations_done = start.iteration;
  stored.first_iteration = start.iteration;
  stored.forked_from = id;
  stored.checkpoint = start;
  stored.created_unix_ms = now;
  stored.updated_unix_ms = now;
  std::shared_ptr<LiveJob> job = NewLiveJob(stored);
  job->phase = Phase::kQueued;
  job->memory_bytes = *memory;
  absl::MutexLock lock(&mu_);
  if (shutting_down_) return ToJob(stored);
  ScheduleLocked(job);
  AdmitLocked();
  StartThreadsLocked();
  return ToJobLocked(*job);
}

absl::StatusOr<std::vector<IterationRecord>> JobManager::History(const std::string& id) {
  std::shared_ptr<LiveJob> job = FindLive(id);
  absl::StatusOr<std::vector<IterationRecord>> history = store_->History(id);
  if (!history.ok() || job == nullptr) return history;
  // Published records not committed yet come from memory.
  absl::MutexLock lock(&mu_);
  AppendPublished(*job, job->first_iteration + static_cast<int64_t>(history->size()), INT64_MAX,
                  RecordFields::kAll, &*history);
  return history;
}

absl::StatusOr<TrainingResult> JobManager::Result(const std::string& id) {
  absl::StatusOr<Job> job = GetJob(id);
  if (!job.ok()) return job.status();
  if (job->state != JobState::kSucceeded || !job->result.has_value()) {
    return absl::FailedPreconditionError(
        absl::StrCat("job ", id, " has no result: it is ", JobStateName(job->state),
                     job->error.empty() ? "" : absl::StrCat(" (", job->error, ")")));
  }
  return *job->result;
}

JobManager::WatchCursor::~WatchCursor() {
  if (manager_ != nullptr) manager_->Unregister(this);
}

void JobManager::Unregister(WatchCursor* watch) {
  if (watch->job_ == nullptr) return;
  absl::MutexLock lock(&mu_);
  LiveJob* job = watch->job_.get();
  for (size_t i = 0; i < job->watchers.size(); ++i) {
    if (job->watchers[i] != watch) continue;
    delete job->wakes[i];
    job->watchers.erase(job->watchers.begin() + i);
    job->wakes.erase(job->wakes.begin() + i);
    break;
  }
}

absl::StatusOr<std::unique_ptr<JobManager::WatchCursor>> JobManager::OpenWatch(
    const std::string& id, WatchStart start, std::function<void()> wake) {
  std::unique_ptr<WatchCursor> watch(new WatchCursor());
  watch->manager_ = this;
  watch->id_ = id;
  {
    absl::MutexLock lock(&mu_);
    if (shutting_down_) return absl::UnavailableError("coordinator is shutting down");
    auto it = live_.find(id);
    if (it != live_.end()) {
      LiveJob* job = it->second.get();
      watch->job_ = it->second;
      watch->manager_ = this;
      watch->next_ = std::max<int64_t>(job->first_iteration, start.from_iteration);
      if (start.tail.has_value()) {
        watch->next_ = std::max(watch->next_, job->published - std::max<int64_t>(0, *start.tail));
      }
      job->watchers.push_back(watch.get());
      job->wakes.push_back(new std::function<void()>(std::move(wake)));
      return watch;
    }
  }
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  watch->next_ = std::max<int64_t>(stored->first_iteration, start.from_iteration);
  if (start.tail.has_value()) {
    watch->next_ =
        std::max(watch->next_, stored->iterations_done - std::max<int64_t>(0, *start.tail));
  }
  watch->stored_ = *std::move(stored);
  return watch;
}

absl::StatusOr<JobManager::WatchCursor::Step> JobManager::WatchCursor::Next() {
  if (manager_ == nullptr) return absl::InternalError("watch cursor not opened");
  return job_ != nullptr ? manager_->NextEvent(this) : manager_->NextStoredEvent(this);
}

absl::StatusOr<JobManager::WatchCursor::Step> JobManager::NextStoredEvent(WatchCursor* watch) {
  WatchCursor::Step step;
  const StoredJob& stored = *watch->stored_;
  if (watch->buffer_.empty() && watch->next_ < stored.iterations_done) {
    absl::StatusOr<std::vector<IterationRecord>> records = store_->HistoryRange(
        watch->id_, watch->next_, std::min(stored.iterations_done, watch->next_ + kWatchPage),
        RecordFields::kAll);
    if (!records.ok()) return records.status();
    if (records->empty()) {
      return absl::DataLossError(
          absl::StrCat("job ", watch->id_, ": iteration ", watch->next_, " is not in the store"));
    }
    for (IterationRecord& r : *records) watch->buffer_.push_back(std::move(r));
  }
  if (!watch->buffer_.empty()) {
    step.kind = WatchCursor::Kind::kEvent;
    step.event.record = std::move(watch->buffer_.front());
    watch->buffer_.pop_front();
    watch->next_ = step.event.record->iteration + 1;
    step.event.job = ToJob(stored);
    step.event.job.latest.reset();
    step.event.job_is_summary = watch->sent_whole_job_;
    watch->sent_whole_job_ = true;
    step.more = true;  // another record, or the state
    return step;
  }
  if (!watch->final_sent_) {
    watch->final_sent_ = true;
    step.kind = WatchCursor::Kind::kEvent;
    step.event.state = stored.state;
    step.event.job = ToJob(stored);
    step.event.job.latest.reset();
    return step;
  }
  if (!IsFinal(stored.state)) {
    return absl::UnavailableError(
        absl::StrCat("job ", watch->id_,
                     " is not running on this coordinator (it is shutting "
                     "down); watch it again after the restart"));
  }
  step.kind = WatchCursor::Kind::kDone;
  return step;
}

absl::StatusOr<JobManager::WatchCursor::Step> JobManager::NextEvent(WatchCursor* watch) {
  WatchCursor::Step step;
  if (!watch->buffer_.empty()) {
    step.kind = WatchCursor::Kind::kEvent;
    step.event.record = std::move(watch->buffer_.front());
    watch->buffer_.pop_front();
    watch->next_ = step.event.record->iteration + 1;
    absl::MutexLock lock(&mu_);
    step.event.job = ToJobLocked(*watch->job_);
    step.event.job.latest.reset();
    step.event.job_is_summary = watch->sent_whole_job_;
    watch->sent_whole_job_ = true;
    step.more = watch->next_ < watch->job_->published;
    return step;
  }
  int64_t read_from = -1, read_to = -1;
  {
    absl::MutexLock lock(&mu_);
    if (shutting_down_) return absl::UnavailableError("coordinator is shutting down");
    LiveJob* job = watch->job_.get();
    if (watch->next_ < job->published) {
      if (watch->next_ >= job->ring_first) {
        step.kind = WatchCursor::Kind::kEvent;
        step.event.record = *job->ring[watch->next_ - job->ring_first];
        step.event.job = ToJobLocked(*job);
        step.event.job.latest.reset();
        step.event.job_is_summary = watch->sent_whole_job_;
        watch->sent_whole_job_ = true;
        ++watch->next_;
        step.more = watch->next_ < job->published;
        return step;
      }
      // Older than the ring: committed, so in the store.
      read_from = watch->next_;
      read_to = std::min(job->ring_first, watch->next_ + kWatchPage);
    } else if (job->state_version != watch->seen_state_version_) {
      watch->seen_state_version_ = job->state_version;
      watch->sent_whole_job_ = true;
      step.kind = WatchCursor::Kind::kEvent;
      step.event.state = job->state;
      step.event.job = ToJobLocked(*job);
      step.event.job.latest.reset();
      return step;
    } else if (job->phase == Phase::kDone) {
      if (IsFinal(job->state)) {
        step.kind = WatchCursor::Kind::kDone;
        return step;
      }
      return absl::UnavailableError("coordinator is shutting down");
    } else {
      return step;  // kNothingYet
    }
  }
  absl::StatusOr<std::vector<IterationRecord>> records =
      store_->HistoryRange(watch->id_, read_from, read_to, RecordFields::kAll);
  if (!records.ok()) return records.status();
  if (records->empty() || records->front().iteration != read_from) {
    return absl::DataLossError(absl::StrCat("job ", watch->id_, ": iteration ", read_from,
                                            " is published but not in the store"));
  }
  for (IterationRecord& r : *records) watch->buffer_.push_back(std::move(r));
  return NextEvent(watch);
}

absl::Status JobManager::Watch(const std::string& id, int64_t from_iteration,
                               const std::function<bool(const JobEvent&)>& emit,
                               const std::function<bool()>& stop) {
  // A wake counter the blocking watcher waits on.
  struct Signal {
    absl::Mutex mu;
    int64_t count ABSL_GUARDED_BY(mu) = 0;
  };
  auto signal = std::make_shared<Signal>();
  WatchStart start;
  start.from_iteration = from_iteration;
  absl::StatusOr<std::unique_ptr<WatchCursor>> watch = OpenWatch(id, start, [signal] {
    absl::MutexLock lock(&signal->mu);
    ++signal->count;
  });
  if (!watch.ok()) return watch.status();
  while (true) {
    int64_t seen;
    {
      absl::MutexLock lock(&signal->mu);
      seen = signal->count;
    }
    absl::StatusOr<WatchCursor::Step> step = (*watch)->Next();
    if (!step.ok()) return step.status();
    if (step->kind == WatchCursor::Kind::kDone) return absl::OkStatus();
    if (step->kind == WatchCursor::Kind::kEvent) {
      if (!emit(step->event)) return absl::CancelledError("watcher went away");
      continue;
    }
    if (stop && stop()) return absl::CancelledError("watch stopped");
    absl::MutexLock lock(&signal->mu);
    auto woken = [&signal, seen]()
                     ABSL_EXCLUSIVE_LOCKS_REQUIRED(signal->mu) { return signal->count != seen; };
    signal->mu.AwaitWithTimeout(absl::Condition(&woken), absl::Milliseconds(250));
  }
}

void JobManager::Shutdown() {
  std::vector<std::function<void()>> wakes;
  {
    absl::MutexLock lock(&mu_);
    if (shutting_down_ && !threads_started_) return;
    shutting_down_ = true;
    for (auto& [id, job] : live_) {
      job->interrupt = true;
      CollectWakesLocked(job.get(), &wakes);
    }
  }
  Notify(std::move(wakes));
  for (std::thread& t : pool_) {
    if (t.joinable()) t.join();
  }
  pool_.clear();
  if (committer_.joinable()) committer_.join();
  // What was published is committed (a crash would recompute it instead).
  if (options_.commit_interval_ms > 0) {
    if (absl::Status s = CommitRound(); !s.ok()) {
      spdlog::error("committing at shutdown: {}", s.ToString());
    }
  }
  {
    absl::MutexLock lock(&notify_mu_);
    notify_stop_ = true;
  }
  if (notifier_.joinable()) notifier_.join();  // after delivering every wake
  absl::MutexLock lock(&mu_);
  for (auto& [id, job] : live_) {
    job->trainer.reset();
    job->backend.reset();
  }
  threads_started_ = false;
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
  std::shared_ptr<LiveJob> job = FindLive(id);
  // A fork's history starts at its first iteration: a page from 0 starts there.
  int64_t first = 0;
  if (job != nullptr) {
    first = job->first_iteration;
  } else {
    absl::StatusOr<int64_t> stored_first = store_->FirstIteration(id);
    if (!stored_first.ok()) return stored_first.status();
    first = *stored_first;
  }
  from = std::max(from, first);
  const int64_t to = from > INT64_MAX - max_records ? INT64_MAX : from + max_records;
  absl::StatusOr<std::vector<IterationRecord>> page = store_->HistoryRange(id, from, to, fields);
  if (!page.ok() || job == nullptr) return page;
  // Published records not committed yet (or committed since the read: the
  // same records) come from memory.
  absl::MutexLock lock(&mu_);
  AppendPublished(*job, page->empty() ? from : page->back().iteration + 1, to, fields, &*page);
  return page;
}

}  // namespace rpgpe
