#include "server/job_manager.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <map>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/names.h"
#include "service/job.h"

namespace rpgpe {
namespace {

using Phase = JobScheduler::Phase;

JobManagerOptions WithDefaults(JobManagerOptions options) {
  if (!options.environments) options.environments = LocalEnvironmentLookup();
  options.trainer_threads = std::max(1, options.trainer_threads);
  options.estimator_threads = std::max(1, options.estimator_threads);
  options.max_uncommitted_iterations = std::max(1, options.max_uncommitted_iterations);
  options.commit_interval_ms = std::max(0, options.commit_interval_ms);
  return options;
}

JobSchedulerOptions SchedulerOptions(const JobManagerOptions& options) {
  JobSchedulerOptions out;
  out.trainer_threads = options.trainer_threads;
  out.max_running_jobs = options.max_running_jobs;
  out.max_total_bytes = options.limits.max_total_bytes;
  return out;
}

JobExecutorOptions ExecutorOptions(const JobManagerOptions& options) {
  JobExecutorOptions out;
  out.environments = options.environments;
  out.limits = options.limits;
  out.max_uncommitted_iterations = options.max_uncommitted_iterations;
  out.phases = options.phases;
  return out;
}

// The state a live job shows in "job ... is X" messages: a cancel that is
// being committed already counts as cancelled.
JobState ShownState(const LiveJob& job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(job.mu) {
  return job.cancel_requested ? JobState::kCancelled : job.state;
}

}  // namespace

JobManager::JobManager(JobStore* store, RolloutBackendFactory backends, Clock* clock,
                       JobManagerOptions options)
    : store_health_(clock),
      monitored_store_(store, &store_health_),
      store_(&monitored_store_),
      clock_(clock),
      options_(WithDefaults(std::move(options))),
      estimator_pool_(std::make_unique<ThreadPool>(options_.estimator_threads)),
      hub_(
          store_, [this](const std::string& id) { return scheduler_.Find(id); },
          [this](const LiveJob& job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(job.mu) { return Reason(job); }),
      committer_(
          store_, clock, JobCommitterOptions{options_.commit_interval_ms},
          [this] { return scheduler_.LiveJobs(); },
          [this](const std::shared_ptr<LiveJob>& job, const absl::Status& why) {
            executor_.CommitRefused(job, why);
          },
          [this](const absl::Status& why) { StepDown(why); }),
      scheduler_(SchedulerOptions(options_), [this](const std::shared_ptr<LiveJob>& job,
                                                    Phase phase) { executor_.Work(job, phase); }),
      executor_(store_, clock, ExecutorOptions(options_), std::move(backends),
                estimator_pool_.get(), &scheduler_, &committer_, &hub_, &iterations_published_) {}

JobManager::~JobManager() { Shutdown(); }

void JobManager::StartThreads() {
  absl::MutexLock lock(&mu_);
  if (threads_started_ || shutting_down_) return;
  threads_started_ = true;
  committer_.Start();
  hub_.Start();
}

absl::Status JobManager::Accepting() {
  absl::MutexLock lock(&mu_);
  if (!fenced_.ok()) {
    return absl::UnavailableError(
        absl::StrCat("this coordinator stepped down: its job store refuses its writes (",
                     fenced_.message(), ")"));
  }
  if (shutting_down_) return absl::UnavailableError("coordinator is shutting down");
  return absl::OkStatus();
}

bool JobManager::Schedule(std::shared_ptr<LiveJob> job, Phase phase, int64_t memory_bytes) {
  if (!Accepting().ok() || !scheduler_.Add(std::move(job), phase, memory_bytes)) return false;
  StartThreads();
  return true;
}

std::string JobManager::Reason(const LiveJob& job) {
  std::optional<std::string> queued = scheduler_.QueuedReason(job);
  std::string reason = queued.has_value() ? *std::move(queued) : job.reason;
  if (std::string paused = StoreHealth::PauseReason(store_health_.Get()); !paused.empty()) {
    reason = reason.empty() ? std::move(paused) : absl::StrCat(paused, "; ", reason);
  }
  return reason;
}

Job JobManager::View(const LiveJob& job) { return ToJob(job, Reason(job)); }

std::shared_ptr<LiveJob> JobManager::Recoverable(const std::string& id, Phase* phase,
                                                 int64_t* memory_bytes) {
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (stored.ok() && stored->spec.environment.name.empty()) {
    // Never bound (it waits for its environment, or was stored before jobs
    // kept their descriptor): it binds once the environment is offered, and
    // is never failed for want of it.
    spdlog::info("job {} resumes waiting for environment {}", id, stored->spec.problem.env.name);
    *phase = Phase::kUnbound;
    *memory_bytes = 0;
    return NewLiveJob(*stored);
  }
  absl::StatusOr<int64_t> memory = stored.ok() ? AdmissionBytes(stored->spec, options_.limits)
                                               : absl::StatusOr<int64_t>(stored.status());
  if (!memory.ok()) {
    const std::string reason =
        absl::StrCat("cannot be resumed by this coordinator: ", memory.status().message());
    spdlog::error("job {} {}", id, reason);
    if (absl::Status s = store_->SetState(id, JobState::kFailed, reason, clock_->NowUnixMs());
        !s.ok()) {
      spdlog::error("job {}: cannot mark it failed either: {}", id, s.ToString());
    }
    return nullptr;
  }
  spdlog::info("job {} resumes from iteration {}", id, stored->iterations_done);
  std::shared_ptr<LiveJob> job = NewLiveJob(*stored);
  {
    absl::MutexLock lock(&job->mu);
    job->memory_bytes = *memory;
  }
  *phase = Phase::kQueued;
  *memory_bytes = *memory;
  return job;
}

absl::Status JobManager::Recover() {
  absl::StatusOr<std::vector<std::string>> ids = store_->UnfinishedJobIds();
  if (!ids.ok()) return ids.status();
  for (const std::string& id : *ids) {
    Phase phase;
    int64_t memory = 0;
    std::shared_ptr<LiveJob> job = Recoverable(id, &phase, &memory);
    if (job != nullptr && !Schedule(job, phase, memory) && !Accepting().ok()) break;
  }
  return absl::OkStatus();
}

absl::StatusOr<std::string> JobManager::Submit(const JobRequest& request) {
  // What needs no environment first (names, sizes, ranges).
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request, nullptr);
  if (!spec.ok()) return spec.status();
  absl::StatusOr<EnvironmentInfo> env =
      options_.environments(request.env.name, request.env_version, request.env_fingerprint);
  absl::StatusOr<int64_t> memory = 0;  // unknown until bound
  bool bound = false;
  if (env.ok()) {
    // ResolveJobSpec(request, &*env) is this resolution plus the binding.
    if (absl::Status s = BindEnvironment(*env, &*spec); !s.ok()) return s;
    memory = AdmissionBytes(*spec, options_.limits);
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
  if (absl::Status s = Accepting(); !s.ok()) return s;
  const int64_t now = clock_->NowUnixMs();
  absl::StatusOr<std::string> id = store_->CreateJob(*spec, request.name, now);
  if (IsStoreFenced(id.status())) StepDown(id.status());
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
  {
    absl::MutexLock lock(&job->mu);
    job->memory_bytes = *memory;
  }
  // Shutting down: stored, and the next Recover() starts it.
  (void)Schedule(job, bound ? Phase::kQueued : Phase::kUnbound, *memory);
  return id;
}

void JobManager::NotifyEnvironmentsChanged() { scheduler_.EnvironmentsChanged(); }

absl::StatusOr<Job> JobManager::GetJob(const std::string& id) {
  if (std::shared_ptr<LiveJob> job = scheduler_.Find(id); job != nullptr) {
    // Only pointers and small fields under the job's lock: the d-sized
    // copies of the answer are made after it (LiveJobSnapshot).
    LiveJobSnapshot snapshot;
    {
      absl::MutexLock lock(&job->mu);
      snapshot = SnapshotOf(*job, Reason(*job));
    }
    return ToJob(snapshot);
  }
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  return ToJob(*stored);
}

absl::StatusOr<std::vector<JobSummary>> JobManager::ListJobs() {
  // The store's summaries (no d-sized vector decoded), each live job's
  // replaced by what it holds in memory (it may be ahead of the store).
  absl::StatusOr<std::vector<JobSummary>> jobs = store_->ListJobSummaries();
  if (!jobs.ok()) return jobs.status();
  std::map<std::string, std::shared_ptr<LiveJob>> live;
  for (std::shared_ptr<LiveJob>& job : scheduler_.LiveJobs()) live[job->id] = std::move(job);
  for (JobSummary& summary : *jobs) {
    auto it = live.find(summary.id);
    if (it == live.end()) continue;
    const LiveJob& job = *it->second;
    absl::MutexLock lock(&job.mu);
    summary = SummarizeLiveJob(job);
  }
  return jobs;
}

absl::StatusOr<Job> JobManager::CancelStored(const std::string& id) {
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
  return GetJob(id);
}

absl::StatusOr<Job> JobManager::Cancel(const std::string& id) {
  std::shared_ptr<LiveJob> job = scheduler_.Find(id);
  // Not live: cancelled in the store, unless it was resumed meanwhile (then
  // it is cancelled as a live job, below).
  std::optional<absl::MutexLock> lifecycle;
  if (job == nullptr) {
    lifecycle.emplace(&lifecycle_mu_);
    job = scheduler_.Find(id);
  }
  if (job == nullptr) return CancelStored(id);
  {
    absl::MutexLock lock(&job->mu);
    if (IsFinal(job->state) || job->cancel_requested) {
      return absl::FailedPreconditionError(absl::StrCat("job ", id, " is already ",
                                                        JobStateName(ShownState(*job)),
                                                        "; only unfinished jobs can be cancelled"));
    }
    job->cancel_requested = true;  // nothing more is published
    job->interrupt = true;
  }
  // Every iteration published before the cancel is committed with it.
  if (absl::Status s = FlushForCancel(job.get()); !s.ok()) return s;
  if (absl::Status s = store_->SetState(id, JobState::kCancelled, "", clock_->NowUnixMs());
      !s.ok()) {
    return s;
  }
  spdlog::info("job {} cancelled", id);
  // A pool thread working on it stops at once (interrupt) and drops its
  // trainer; otherwise it goes in Retire.
  executor_.Retire(job, JobState::kCancelled, "");
  absl::MutexLock lock(&job->mu);
  return View(*job);
}

absl::Status JobManager::FlushForCancel(LiveJob* job) {
  // Unavailable: the cancel waits for the store (the job is stopped).
  const absl::Status s = RetryWhileUnavailable(
      job->id, [&] { return committer_.Flush(job); }, [this] { return Accepting().ok(); });
  if (s.ok() || IsStoreFenced(s) || absl::IsUnavailable(s)) return s;
  // The store refuses this job's iterations: they cannot be kept; the job
  // is cancelled at its last committed iteration.
  int64_t committed;
  {
    absl::MutexLock lock(&job->mu);
    DropUncommitted(job);
    committed = job->committed;
  }
  spdlog::error(
      "job {}: committing its iterations before the cancel: {}; it is cancelled at "
      "iteration {}",
      job->id, s.ToString(), committed);
  return absl::OkStatus();
}

absl::Status JobManager::RequireNotLive(const std::string& id, const std::string& only) {
  scheduler_.AwaitDrained(id);
  std::shared_ptr<LiveJob> job = scheduler_.Find(id);
  if (job == nullptr) return absl::OkStatus();
  absl::MutexLock lock(&job->mu);
  return absl::FailedPreconditionError(
      absl::StrCat("job ", id, " is ", JobStateName(ShownState(*job)), "; ", only));
}

absl::Status JobManager::Delete(const std::string& id) {
  absl::MutexLock lifecycle(&lifecycle_mu_);
  if (absl::Status s = Accepting(); !s.ok()) return s;
  if (absl::Status s = RequireNotLive(
          id, "only finished jobs (succeeded, failed, cancelled) can be deleted: cancel it first");
      !s.ok()) {
    return s;
  }
  if (absl::Status s = store_->DeleteJob(id); !s.ok()) return s;
  spdlog::info("job {} deleted", id);
  return absl::OkStatus();
}

absl::StatusOr<Job> JobManager::Resume(const std::string& id) {
  absl::MutexLock lifecycle(&lifecycle_mu_);
  if (absl::Status s = Accepting(); !s.ok()) return s;
  if (absl::Status s = RequireNotLive(id, "only cancelled jobs can be resumed"); !s.ok()) {
    return s;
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
    absl::StatusOr<int64_t> admitted = AdmissionBytes(stored->spec, options_.limits);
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
  {
    absl::MutexLock lock(&job->mu);
    job->memory_bytes = memory;
  }
  // The job as scheduled, before any iteration of it runs (its thread
  // waits for the lock).
  absl::MutexLock lock(&job->mu);
  // Shutting down: PENDING in the store, and the next Recover() runs it.
  if (!Schedule(job, bound ? Phase::kQueued : Phase::kUnbound, memory)) return ToJob(*stored);
  return View(*job);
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
  if (!IsFinal(parent->state) || scheduler_.Find(id) != nullptr) {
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
  absl::StatusOr<int64_t> memory = AdmissionBytes(spec, options_.limits);
  if (!memory.ok()) return memory.status();
  const std::string fork_name = name.empty() ? parent->name : name;
  if (absl::Status s = Accepting(); !s.ok()) return s;
  const int64_t now = clock_->NowUnixMs();
  absl::StatusOr<std::string> fork_id = store_->CreateFork(spec, fork_name, id, start, now);
  if (IsStoreFenced(fork_id.status())) StepDown(fork_id.status());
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
  {
    absl::MutexLock lock(&job->mu);
    job->memory_bytes = *memory;
  }
  absl::MutexLock lock(&job->mu);  // as scheduled, before it runs
  if (!Schedule(job, Phase::kQueued, *memory)) return ToJob(stored);
  return View(*job);
}

absl::StatusOr<std::vector<IterationRecord>> JobManager::History(const std::string& id) {
  std::shared_ptr<LiveJob> job = scheduler_.Find(id);
  absl::StatusOr<std::vector<IterationRecord>> history = store_->History(id);
  if (!history.ok() || job == nullptr) return history;
  // Published records not committed yet come from memory (shared under
  // the job's lock, copied after it).
  std::vector<std::shared_ptr<const IterationRecord>> published;
  {
    absl::MutexLock lock(&job->mu);
    published = SharePublished(*job, job->first_iteration + static_cast<int64_t>(history->size()),
                               INT64_MAX);
  }
  AppendRecords(published, RecordFields::kAll, &*history);
  return history;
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
  std::shared_ptr<LiveJob> job = scheduler_.Find(id);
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
  // same records) come from memory, shared under the job's lock and copied
  // after it.
  std::vector<std::shared_ptr<const IterationRecord>> published;
  {
    absl::MutexLock lock(&job->mu);
    published = SharePublished(*job, page->empty() ? from : page->back().iteration + 1, to);
  }
  AppendRecords(published, fields, &*page);
  return page;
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

absl::StatusOr<std::unique_ptr<WatchCursor>> JobManager::OpenWatch(const std::string& id,
                                                                   WatchStart start,
                                                                   std::function<void()> wake) {
  return hub_.Open(id, start, std::move(wake));
}

absl::Status JobManager::Watch(const std::string& id, int64_t from_iteration,
                               const std::function<bool(const JobEvent&)>& emit,
                               const std::function<bool()>& stop) {
  return hub_.Watch(id, from_iteration, emit, stop);
}

absl::Status JobManager::Flush() { return committer_.Flush(); }

std::vector<std::shared_ptr<LiveJob>> JobManager::StopJobs() {
  std::vector<std::shared_ptr<LiveJob>> jobs = scheduler_.BeginShutdown();
  for (const std::shared_ptr<LiveJob>& job : jobs) {
    absl::MutexLock lock(&job->mu);
    job->stopping = true;
    job->interrupt = true;
  }
  hub_.BeginShutdown();  // every watcher learns it
  return jobs;
}

void JobManager::StepDown(const absl::Status& why) {
  {
    absl::MutexLock lock(&mu_);
    if (!fenced_.ok()) return;
    fenced_ = why;
  }
  store_health_.SetFenced(why);
  spdlog::error(
      "stepping down: the job store refuses this coordinator's writes ({}); every job stops "
      "where it is (a coordinator that owns the store continues it)",
      why.ToString());
  (void)StopJobs();
}

void JobManager::Shutdown() {
  {
    absl::MutexLock lock(&mu_);
    if (shutting_down_ && !threads_started_) return;
    shutting_down_ = true;
  }
  std::vector<std::shared_ptr<LiveJob>> jobs = StopJobs();
  scheduler_.Shutdown();
  committer_.Stop();
  // What was published is committed (a crash would recompute it instead).
  if (!committer_.strict() && !committer_.fenced()) {
    if (absl::Status s = committer_.CommitRound(); !s.ok()) {
      spdlog::error("committing at shutdown: {}", s.ToString());
    }
  }
  hub_.Stop();  // after delivering every wake
  for (const std::shared_ptr<LiveJob>& job : jobs) {
    // Taken under the scheduler's lock: a job retired meanwhile (cancelled
    // as the shutdown began) has its trainer dropped by whoever retired it.
    std::unique_ptr<Trainer> trainer;
    std::unique_ptr<RolloutBackend> backend;
    std::unique_ptr<IterationInProgress> iteration;
    (void)scheduler_.TakeUnheld(job, &trainer, &backend, &iteration);
  }
  absl::MutexLock lock(&mu_);
  threads_started_ = false;
}

}  // namespace rpgpe
