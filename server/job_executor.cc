#include "server/job_executor.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <new>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace rpgpe {
namespace {

// Retries `write` while the store is unavailable, until the job is
// interrupted (cancelled, parked, shutting down).
absl::Status RetryForJob(const LiveJob& job, const std::function<absl::Status()>& write) {
  return RetryWhileUnavailable(job.id, write, [&job] { return !job.interrupt; });
}

// The failure of a job whose memory estimate was too low for this machine.
absl::Status OutOfMemory(LiveJob& job) {
  int64_t memory;
  {
    absl::MutexLock lock(&job.mu);
    memory = job.memory_bytes;
  }
  return absl::ResourceExhaustedError(absl::StrFormat(
      "out of memory while training (the estimate was %.1f MiB); lower samples or d, or "
      "raise the coordinator's memory",
      memory / 1048576.0));
}

}  // namespace

JobExecutor::JobExecutor(JobStore* store, Clock* clock, JobExecutorOptions options,
                         RolloutBackendFactory backends, ThreadPool* estimator_pool,
                         JobScheduler* scheduler, JobCommitter* committer, WatchHub* hub,
                         metrics::Counter* iterations_published)
    : store_(store),
      clock_(clock),
      options_(std::move(options)),
      backends_(std::move(backends)),
      estimator_pool_(estimator_pool),
      scheduler_(scheduler),
      committer_(committer),
      hub_(hub),
      iterations_published_(iterations_published) {}

void JobExecutor::Work(const std::shared_ptr<LiveJob>& job, JobScheduler::Phase phase) {
  {
    absl::MutexLock lock(&job->mu);
    if (job->cancel_requested || job->stopping || IsFinal(job->state)) return;
  }
  if (phase == JobScheduler::Phase::kUnbound) {
    TryBind(job);
    return;
  }
  if (phase != JobScheduler::Phase::kRunnable) return;
  if (!job->started) {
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
  if (job->iteration != nullptr ? job->iteration->final_test()
                                : job->run_state.iteration >= job->trainer->spec().iterations) {
    FinishJob(job);
    return;
  }
  RunOneIteration(job);
}

void JobExecutor::TryBind(const std::shared_ptr<LiveJob>& job) {
  JobSpec spec;
  {
    absl::MutexLock lock(&job->mu);
    spec = job->spec;
  }
  const std::string& name = spec.problem.env.name;
  absl::StatusOr<EnvironmentInfo> env =
      options_.environments(name, spec.environment.version, spec.environment.fingerprint);
  if (!env.ok()) {
    const std::string reason =
        absl::StrCat("waiting for its environment: ", env.status().message());
    bool changed = false;
    {
      absl::MutexLock lock(&job->mu);
      if (reason != job->reason) {
        if (job->reason.empty()) spdlog::info("job {} {}", job->id, reason);
        job->reason = reason;
        Changed(job.get());
        changed = true;
      }
    }
    if (changed) hub_->Wake(*job);
    return;  // stays kUnbound; tried again when the catalog changes
  }
  absl::Status bound = BindEnvironment(*env, &spec);
  absl::StatusOr<int64_t> memory =
      bound.ok() ? AdmissionBytes(spec, options_.limits) : absl::StatusOr<int64_t>(bound);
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
    absl::MutexLock lock(&job->mu);
    if (job->cancel_requested || IsFinal(job->state)) return;  // cancelled meanwhile
    job->spec = spec;
    job->memory_bytes = *memory;
    job->reason.clear();
    Changed(job.get());
  }
  scheduler_->Bind(*job, *memory);
  hub_->Wake(*job);
}

absl::Status JobExecutor::StartTraining(const std::shared_ptr<LiveJob>& job) {
  JobSpec spec;
  std::shared_ptr<const TrainerState> checkpoint;
  {
    absl::MutexLock lock(&job->mu);
    spec = job->spec;
    checkpoint = job->checkpoint;
  }
  JobRunContext context;
  context.job_id = job->id;
  context.stop = &job->interrupt;
  context.environment = spec.environment;
  context.on_waiting = [raw = job.get()](bool waiting) {
    if (!waiting) return;
    // No worker can take the job's chunks: give the thread back and park
    // the job until the catalog changes; the iteration is recomputed then.
    absl::MutexLock lock(&raw->mu);
    raw->park_requested = true;
    raw->interrupt = true;
  };
  context.on_held = [this, raw = job.get()](const std::string& reason) {
    // Shown by status and watch while the batch waits for a worker to
    // decide; cleared when it goes on.
    {
      absl::MutexLock lock(&raw->mu);
      if (raw->reason == reason) return;
      raw->reason = reason;
      Changed(raw);
    }
    hub_->Wake(*raw);
  };
  job->backend = backends_(context);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(spec, job->backend.get());
  if (!trainer.ok()) return trainer.status();
  job->trainer = *std::move(trainer);
  job->trainer->set_estimator_pool(estimator_pool_);
  job->run_state = checkpoint != nullptr ? *checkpoint : job->trainer->InitialState();
  job->started = true;
  {
    absl::MutexLock lock(&job->mu);
    if (job->state == JobState::kRunning) return absl::OkStatus();
  }
  return SetState(job, JobState::kRunning, "");
}

absl::Status JobExecutor::SetState(const std::shared_ptr<LiveJob>& job, JobState state,
                                   const std::string& error) {
  if (absl::Status s = store_->SetState(job->id, state, error, clock_->NowUnixMs()); !s.ok()) {
    return s;
  }
  {
    absl::MutexLock lock(&job->mu);
    job->state = state;
    job->error = error;
    job->updated_unix_ms = clock_->NowUnixMs();
    Changed(job.get());
  }
  hub_->Wake(*job);
  return absl::OkStatus();
}

void JobExecutor::RunOneIteration(const std::shared_ptr<LiveJob>& job) {
  using Seconds = std::chrono::duration<double>;
  IterationPhases* const phases = options_.phases;
  absl::StatusOr<IterationRecord> record;
  try {
    if (job->iteration == nullptr) {
      if (phases != nullptr && job->published_at.has_value()) {
        phases->Observe(IterationPhase::kSchedule,
                        Seconds(std::chrono::steady_clock::now() - *job->published_at).count());
      }
      job->published_at.reset();
      job->resume_seconds = 0.0;
      job->iteration = job->trainer->BeginIteration(job->run_state);
    } else if (!AdvanceDelivered(job)) {
      // A bug, not a state to wait in: it would be re-queued forever.
      FailJob(job, "internal error: the job was resumed without its evaluation's outcome");
      return;
    }
    if (SendEvaluations(job)) return;
    record = job->trainer->FinishIteration(job->iteration.get(), &job->run_state);
  } catch (const std::bad_alloc&) {
    // The estimate was too low for this machine: fail the job, keep the
    // coordinator (and every other job) alive.
    record = OutOfMemory(*job);
  }
  job->iteration.reset();
  if (!record.ok()) {
    {
      absl::MutexLock lock(&job->mu);
      if (job->cancel_requested || job->stopping) return;  // Cancel/Shutdown finish it
    }
    if (!MaybePark(job, record.status())) FailJob(job, std::string(record.status().message()));
    return;
  }
  // What the job's record_vectors policy does not keep is gone before
  // anyone sees the record: watchers and the store get the same record.
  StripUnrecordedVectors(job->trainer->spec(), &*record);
  if (phases != nullptr) {
    const IterationRecord::Timing& t = record->timing;
    phases->Observe(IterationPhase::kPrepare,
                    record->seconds - (t.evaluate + t.test + t.estimate + t.step));
    phases->Observe(IterationPhase::kResume, job->resume_seconds);
    phases->Observe(IterationPhase::kTest, t.test);
    phases->Observe(IterationPhase::kEstimate, t.estimate);
    phases->Observe(IterationPhase::kStep, t.step);
  }
  bool resume_running;
  {
    absl::MutexLock lock(&job->mu);
    resume_running = job->state == JobState::kWaitingForWorkers;
  }
  const auto publish_start = std::chrono::steady_clock::now();
  if (!Publish(job, *std::move(record))) return;
  job->published_at = std::chrono::steady_clock::now();
  if (phases != nullptr) {
    phases->Observe(IterationPhase::kPublish, Seconds(*job->published_at - publish_start).count());
  }
  if (resume_running) {
    {
      absl::MutexLock lock(&job->mu);
      job->reason.clear();
    }
    (void)SetState(job, JobState::kRunning, "");
  }
  // On this thread, at once: its test episodes.
  if (job->run_state.iteration >= job->trainer->spec().iterations) FinishJob(job);
}

bool JobExecutor::SendEvaluations(const std::shared_ptr<LiveJob>& job) {
  while (job->iteration->need() != IterationInProgress::Need::kNothing) {
    if (StartEvaluation(job)) return true;
    AdvanceDelivered(job);
  }
  return false;
}

bool JobExecutor::StartEvaluation(const std::shared_ptr<LiveJob>& job) {
  // Exactly once, also when the backend throws (it has then not called it).
  // Made before AwaitCompletion: from there on, Resume must come.
  auto delivered = std::make_shared<std::atomic<bool>>(false);
  EvaluationDone done = [this, job, delivered](absl::StatusOr<std::vector<RolloutResult>> outcome) {
    if (delivered->exchange(true)) return;
    job->delivered = std::move(outcome);
    job->delivered_at = std::chrono::steady_clock::now();
    scheduler_->Resume(job);  // the last touch: the job is no longer this callback's
  };
  const IterationInProgress& iteration = *job->iteration;
  // Before the evaluation starts: its completion may come at once, on this
  // thread, or on any other before this one has returned.
  scheduler_->AwaitCompletion(*job);
  try {
    if (iteration.need() == IterationInProgress::Need::kRecheck) {
      job->backend->RecheckAsync(iteration.batch(), iteration.suspect(), done);
    } else {
      job->backend->EvaluateAsync(iteration.batch(), done);
    }
  } catch (const std::bad_alloc&) {
    // The job fails with the outcome, as any failed evaluation, and the
    // scheduler gets its Resume.
    absl::Status failure(absl::StatusCode::kResourceExhausted, "");  // if even the message fails
    try {
      failure = OutOfMemory(*job);
    } catch (const std::bad_alloc&) {
    }
    done(std::move(failure));
  }
  return scheduler_->Awaiting(*job);
}

bool JobExecutor::AdvanceDelivered(const std::shared_ptr<LiveJob>& job) {
  if (!job->delivered.has_value()) return false;
  // The training batch's hand-back (the test episodes' is part of `test`).
  if (job->iteration->batch().kind != SampleKind::kTest) {
    job->resume_seconds +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - job->delivered_at).count();
  }
  absl::StatusOr<std::vector<RolloutResult>> outcome = *std::move(job->delivered);
  job->delivered.reset();
  job->trainer->Advance(job->iteration.get(), std::move(outcome));
  return true;
}

bool JobExecutor::Publish(const std::shared_ptr<LiveJob>& job, IterationRecord record) {
  const bool strict = committer_->strict();
  if (strict) {
    const absl::Status s = committer_->CommitNow(*job, record, job->run_state);
    if (!s.ok()) {
      // Fenced: the manager steps down and the job stays as the store has it.
      if (!IsStoreFenced(s)) FailJob(job, absl::StrCat("committing its iterations: ", s.message()));
      return false;
    }
  }
  spdlog::debug("job {} iteration {}: mean return {:.6g}, lambda {:.1e}, |d| {:.4g} ({:.3f} s)",
                job->id, record.iteration, record.mean_return, record.lambda, record.direction_norm,
                record.seconds);
  // The state to continue from, copied here rather than under the job's
  // lock (O(d)); readers share it.
  auto checkpoint = std::make_shared<const TrainerState>(job->run_state);
  {
    absl::MutexLock lock(&job->mu);
    if (!strict && (job->cancel_requested || job->stopping)) {
      return false;  // not published: recomputed on resume (never, if cancelled)
    }
    if (job->park_requested && !job->cancel_requested && !job->stopping) {
      // Workers came back before the dispatcher gave up: go on.
      job->park_requested = false;
      job->interrupt = false;
    }
    PublishRecord(job.get(), std::move(record), std::move(checkpoint));
    iterations_published_->Increment();
    if (strict) job->committed = job->published;
    TrimRing(job.get());
    job->updated_unix_ms = clock_->NowUnixMs();
    // Backpressure: the store must keep up. (The ring holds the
    // uncommitted records and at most kRingBytes of committed ones.)
    auto caught_up = [this, &job]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(job->mu) {
      return (job->published - job->committed < options_.max_uncommitted_iterations &&
              job->ring_bytes <= kRingBytes + kMaxUncommittedBytes) ||
             job->stopping || job->cancel_requested;
    };
    if (!caught_up()) {
      committer_->RequestRound();
      job->mu.Await(absl::Condition(&caught_up));
    }
  }
  hub_->Wake(*job);
  return true;
}

bool JobExecutor::MaybePark(const std::shared_ptr<LiveJob>& job, const absl::Status& status) {
  {
    absl::MutexLock lock(&job->mu);
    if (!job->park_requested || !absl::IsCancelled(status) || job->cancel_requested ||
        job->stopping) {
      return false;
    }
    job->park_requested = false;
    job->interrupt = false;
    job->reason = absl::StrCat(
        "waiting for workers: none is connected and available (not quarantined) that offers ",
        DescribeBuild(job->spec.environment));
    if (job->state == JobState::kWaitingForWorkers) {
      scheduler_->Park(*job);
      return true;
    }
  }
  scheduler_->Park(*job);
  spdlog::info("job {} waits for workers", job->id);
  if (absl::Status s = SetState(job, JobState::kWaitingForWorkers, ""); !s.ok()) {
    spdlog::error("job {}: {}", job->id, s.ToString());
  }
  return true;
}

void JobExecutor::FinishJob(const std::shared_ptr<LiveJob>& job) {
  // The final test, as an iteration's evaluations: no thread waits for it.
  if (job->iteration == nullptr) {
    job->iteration = job->trainer->BeginFinalTest(job->run_state);
  } else if (!AdvanceDelivered(job)) {
    FailJob(job, "internal error: the job was resumed without its final test's outcome");
    return;
  }
  if (SendEvaluations(job)) return;
  absl::StatusOr<TrainingResult> final_result =
      job->trainer->FinishFinalTest(job->iteration.get(), job->run_state);
  job->iteration.reset();
  {
    absl::MutexLock lock(&job->mu);
    if (job->cancel_requested || job->stopping) return;
  }
  if (!final_result.ok()) {
    // Parked: Work() finishes it again once workers are back.
    if (!MaybePark(job, final_result.status())) {
      FailJob(job, std::string(final_result.status().message()));
    }
    return;
  }
  TrainingResult result = *std::move(final_result);
  absl::Status s = RetryForJob(*job, [&] { return committer_->Flush(job.get()); });
  if (s.ok()) {
    s = RetryForJob(*job, [&] { return store_->Finish(job->id, result, clock_->NowUnixMs()); });
  }
  if (!s.ok()) {
    FailJob(job, std::string(s.message()));
    return;
  }
  spdlog::info("job {} succeeded: test return {:.6g} after {} iterations", job->id,
               result.test_return, result.iterations);
  {
    absl::MutexLock lock(&job->mu);
    job->result = std::move(result);
  }
  Retire(job, JobState::kSucceeded, "");
}

void JobExecutor::FailJob(const std::shared_ptr<LiveJob>& job, const std::string& error) {
  {
    absl::MutexLock lock(&job->mu);
    if (job->cancel_requested || job->stopping || IsFinal(job->state)) return;
  }
  spdlog::error("job {} failed: {}", job->id, error);
  // What it published is committed first: seen records never go away.
  if (absl::Status s = committer_->Flush(job.get()); !s.ok()) {
    spdlog::error("job {}: committing before failing it: {}", job->id, s.ToString());
  }
  if (absl::Status s = store_->SetState(job->id, JobState::kFailed, error, clock_->NowUnixMs());
      !s.ok()) {
    spdlog::error("job {}: cannot mark it failed: {}", job->id, s.ToString());
  }
  Retire(job, JobState::kFailed, error);
}

void JobExecutor::CommitRefused(const std::shared_ptr<LiveJob>& job, const absl::Status& why) {
  {
    absl::MutexLock lock(&job->mu);
    if (job->cancel_requested || job->stopping || IsFinal(job->state)) return;
    job->cancel_requested = true;  // stop publishing
    job->interrupt = true;
    DropUncommitted(job.get());  // what a restart would recompute anyway
  }
  const std::string error = absl::StrCat("committing its iterations: ", why.message());
  spdlog::error("job {} failed: {}", job->id, error);
  (void)store_->SetState(job->id, JobState::kFailed, error, clock_->NowUnixMs());
  Retire(job, JobState::kFailed, error);
}

void JobExecutor::Retire(const std::shared_ptr<LiveJob>& job, JobState state,
                         const std::string& error) {
  {
    absl::MutexLock lock(&job->mu);
    job->state = state;
    job->error = error;
    job->reason.clear();
    job->updated_unix_ms = clock_->NowUnixMs();
    Changed(job.get());
  }
  std::unique_ptr<Trainer> trainer;
  std::unique_ptr<RolloutBackend> backend;
  if (!scheduler_->Retire(*job)) {
    // No pool thread holds it: its trainer goes here (else that thread's).
    trainer = std::move(job->trainer);
    backend = std::move(job->backend);
  }
  hub_->Wake(*job);
}

}  // namespace rpgpe
