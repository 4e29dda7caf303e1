#include "server/job_scheduler.h"

#include <algorithm>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"

namespace rpgpe {

JobScheduler::JobScheduler(JobSchedulerOptions options, WorkFn work)
    : options_(options), work_(std::move(work)) {}

JobScheduler::~JobScheduler() { Shutdown(); }

void JobScheduler::StartThreadsLocked() {
  if (threads_started_ || shutting_down_) return;
  threads_started_ = true;
  next_backstop_ = absl::Now() + absl::Milliseconds(std::max(1, options_.backstop_ms));
  for (int i = 0; i < std::max(1, options_.trainer_threads); ++i) {
    pool_.emplace_back([this] { TrainerLoop(); });
  }
}

bool JobScheduler::Add(std::shared_ptr<LiveJob> job, Phase phase, int64_t memory_bytes) {
  absl::MutexLock lock(&mu_);
  if (shutting_down_ || live_.count(job->id) > 0) return false;
  Slot& slot = live_[job->id];
  slot.job = job;
  slot.phase = phase;
  slot.memory_bytes = memory_bytes;
  if (phase == Phase::kUnbound) {
    EnqueueLocked(&slot);  // tries to bind at once
  } else {
    admission_queue_.push_back(std::move(job));
    AdmitLocked();
  }
  StartThreadsLocked();
  return true;
}

bool JobScheduler::Bind(const LiveJob& job, int64_t memory_bytes) {
  absl::MutexLock lock(&mu_);
  Slot* slot = FindSlotLocked(job);
  if (slot == nullptr || slot->phase != Phase::kUnbound) return false;
  slot->phase = Phase::kQueued;
  slot->memory_bytes = memory_bytes;
  admission_queue_.push_back(slot->job);
  AdmitLocked();
  return true;
}

void JobScheduler::Park(const LiveJob& job) {
  absl::MutexLock lock(&mu_);
  Slot* slot = FindSlotLocked(job);
  if (slot != nullptr && slot->phase == Phase::kRunnable) slot->phase = Phase::kParked;
}

bool JobScheduler::Retire(const LiveJob& job) {
  absl::MutexLock lock(&mu_);
  Slot* slot = FindSlotLocked(job);
  if (slot == nullptr) return false;
  if (slot->admitted) {
    --running_jobs_;
    reserved_bytes_ -= slot->memory_bytes;
  }
  const int holders = (slot->on_thread ? 1 : 0) + (slot->awaiting ? 1 : 0);
  if (holders > 0) draining_[job.id] += holders;  // they let go of it
  live_.erase(job.id);
  AdmitLocked();
  return holders > 0;
}

void JobScheduler::AwaitCompletion(const LiveJob& job) {
  absl::MutexLock lock(&mu_);
  ++awaited_;  // until its Resume, whatever becomes of the job
  if (Slot* slot = FindSlotLocked(job); slot != nullptr) {
    slot->awaiting = true;
  } else if (auto it = draining_.find(job.id); it != draining_.end()) {
    ++it->second;  // retired while its thread works on it: the evaluation holds it too
  }
}

bool JobScheduler::Awaiting(const LiveJob& job) {
  absl::MutexLock lock(&mu_);
  const Slot* slot = FindSlotLocked(job);
  if (slot != nullptr) return slot->awaiting;
  // Retired meanwhile: still awaiting while the evaluation holds it.
  auto it = draining_.find(job.id);
  return it != draining_.end() && it->second > 1;
}

void JobScheduler::Resume(const std::shared_ptr<LiveJob>& job) {
  std::unique_ptr<Trainer> trainer;
  std::unique_ptr<RolloutBackend> backend;
  std::unique_ptr<IterationInProgress> iteration;
  {
    absl::MutexLock lock(&mu_);
    --awaited_;
    Slot* slot = FindSlotLocked(*job);
    if (slot == nullptr) {
      LetGoLocked(job, &trainer, &backend, &iteration);
    } else if (slot->awaiting) {
      slot->awaiting = false;
      // A thread still on it decides where it goes (Placed); at shutdown it
      // stays where it is.
      if (!slot->on_thread && !shutting_down_ && slot->phase == Phase::kRunnable) {
        run_queue_.push_back(job);
      }
    }
  }
  // A retired job's trainer goes here, off the lock.
}

void JobScheduler::LetGoLocked(const std::shared_ptr<LiveJob>& job,
                               std::unique_ptr<Trainer>* trainer,
                               std::unique_ptr<RolloutBackend>* backend,
                               std::unique_ptr<IterationInProgress>* iteration) {
  auto it = draining_.find(job->id);
  if (it == draining_.end()) return;
  if (--it->second > 0) return;  // another holder still has it
  draining_.erase(it);
  *trainer = std::move(job->trainer);
  *backend = std::move(job->backend);
  *iteration = std::move(job->iteration);
}

bool JobScheduler::TakeUnheld(const std::shared_ptr<LiveJob>& job,
                              std::unique_ptr<Trainer>* trainer,
                              std::unique_ptr<RolloutBackend>* backend,
                              std::unique_ptr<IterationInProgress>* iteration) {
  absl::MutexLock lock(&mu_);
  const Slot* slot = FindSlotLocked(*job);
  if (slot == nullptr || slot->on_thread || slot->awaiting) return false;
  *trainer = std::move(job->trainer);
  *backend = std::move(job->backend);
  *iteration = std::move(job->iteration);
  return true;
}

std::shared_ptr<LiveJob> JobScheduler::Find(const std::string& id) {
  absl::MutexLock lock(&mu_);
  auto it = live_.find(id);
  return it == live_.end() ? nullptr : it->second.job;
}

std::vector<std::shared_ptr<LiveJob>> JobScheduler::LiveJobs() {
  absl::MutexLock lock(&mu_);
  std::vector<std::shared_ptr<LiveJob>> jobs;
  jobs.reserve(live_.size());
  for (const auto& [id, slot] : live_) jobs.push_back(slot.job);
  return jobs;
}

std::optional<std::string> JobScheduler::QueuedReason(const LiveJob& job) {
  absl::MutexLock lock(&mu_);
  const Slot* slot = FindSlotLocked(job);
  if (slot == nullptr || slot->phase != Phase::kQueued) return std::nullopt;
  if (running_jobs_ >= options_.max_running_jobs) {
    return absl::StrCat("waiting for a slot: ", running_jobs_, " jobs run already (",
                        "--max-running-jobs ", options_.max_running_jobs, ")");
  }
  return absl::StrFormat(
      "waiting for coordinator memory: needs %.1f MiB, %.1f MiB of %.1f MiB are held by running "
      "jobs (--max-total-memory)",
      slot->memory_bytes / 1048576.0, reserved_bytes_ / 1048576.0,
      options_.max_total_bytes / 1048576.0);
}

void JobScheduler::EnvironmentsChanged() {
  absl::MutexLock lock(&mu_);
  ++catalog_version_;
  RetryWaitingLocked();
}

void JobScheduler::AwaitDrained(const std::string& id) {
  absl::MutexLock lock(&mu_);
  auto drained = [this, &id]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return shutting_down_ || draining_.count(id) == 0;
  };
  mu_.Await(absl::Condition(&drained));
}

std::vector<std::shared_ptr<LiveJob>> JobScheduler::BeginShutdown() {
  absl::MutexLock lock(&mu_);
  shutting_down_ = true;
  std::vector<std::shared_ptr<LiveJob>> jobs;
  for (const auto& [id, slot] : live_) jobs.push_back(slot.job);
  return jobs;
}

void JobScheduler::Shutdown() {
  (void)BeginShutdown();
  for (std::thread& t : pool_) {
    if (t.joinable()) t.join();
  }
  pool_.clear();
  // Every evaluation that holds a job, live or retired (a cancelled job's
  // too: its completion still reaches the executor and this scheduler).
  absl::MutexLock lock(&mu_);
  auto resumed = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return awaited_ == 0; };
  mu_.Await(absl::Condition(&resumed));
}

JobScheduler::Slot* JobScheduler::FindSlotLocked(const LiveJob& job) {
  auto it = live_.find(job.id);
  // A retired job's id may be live again (resumed) as another LiveJob.
  return it == live_.end() || it->second.job.get() != &job ? nullptr : &it->second;
}

void JobScheduler::EnqueueLocked(Slot* slot) {
  if (slot->on_thread) return;  // its thread decides where it goes next
  if (slot->awaiting) return;   // its evaluation's completion brings it back
  if (slot->phase == Phase::kParked) slot->phase = Phase::kRunnable;
  if (std::find(run_queue_.begin(), run_queue_.end(), slot->job) != run_queue_.end()) return;
  run_queue_.push_back(slot->job);
}

void JobScheduler::RetryWaitingLocked() {
  for (auto& [id, slot] : live_) {
    if (slot.phase == Phase::kParked || (slot.phase == Phase::kUnbound && !slot.on_thread)) {
      EnqueueLocked(&slot);
    }
  }
}

void JobScheduler::AdmitLocked() {
  const int64_t max_total = options_.max_total_bytes;
  for (auto it = admission_queue_.begin(); it != admission_queue_.end();) {
    Slot* slot = FindSlotLocked(**it);
    if (slot == nullptr || slot->phase != Phase::kQueued) {
      it = admission_queue_.erase(it);
      continue;
    }
    const bool free_slot = running_jobs_ < options_.max_running_jobs;
    // Alone a job always fits: Submit checked it against the per-job limit.
    const bool fits =
        max_total <= 0 || running_jobs_ == 0 || reserved_bytes_ + slot->memory_bytes <= max_total;
    if (free_slot && fits) {
      ++running_jobs_;
      reserved_bytes_ += slot->memory_bytes;
      slot->admitted = true;
      slot->phase = Phase::kRunnable;
      run_queue_.push_back(slot->job);
      it = admission_queue_.erase(it);
      continue;
    }
    if (!free_slot) break;  // nobody behind it gets one either
    ++it;                   // first fit: a smaller job behind may fit the memory
  }
}

void JobScheduler::TrainerLoop() {
  while (true) {
    std::shared_ptr<LiveJob> job;
    Phase phase;
    {
      absl::MutexLock lock(&mu_);
      AwaitWorkLocked();
      if (shutting_down_) return;
      job = run_queue_.front();
      run_queue_.pop_front();
      Slot* slot = FindSlotLocked(*job);
      if (slot == nullptr || slot->on_thread || slot->awaiting) continue;  // retired, or taken
      slot->on_thread = true;
      slot->seen_catalog = catalog_version_;
      phase = slot->phase;
    }
    work_(job, phase);
    std::unique_ptr<Trainer> trainer;
    std::unique_ptr<RolloutBackend> backend;
    std::unique_ptr<IterationInProgress> iteration;
    {
      absl::MutexLock lock(&mu_);
      Placed(job, &trainer, &backend, &iteration);
    }
    // A retired job's trainer goes here, off the lock (a backend may wait
    // for its in-flight chunks).
  }
}

void JobScheduler::Placed(const std::shared_ptr<LiveJob>& job, std::unique_ptr<Trainer>* trainer,
                          std::unique_ptr<RolloutBackend>* backend,
                          std::unique_ptr<IterationInProgress>* iteration) {
  Slot* slot = FindSlotLocked(*job);
  if (slot == nullptr) {
    // Retired while this thread worked on it: its trainer goes now, unless
    // an evaluation still holds the job (then with its completion).
    LetGoLocked(job, trainer, backend, iteration);
    return;
  }
  slot->on_thread = false;
  if (shutting_down_) return;  // stays as it is; the manager drops the trainers
  if (slot->awaiting) return;  // its evaluation's completion brings it back
  if (slot->phase == Phase::kRunnable) {
    run_queue_.push_back(job);  // the back of the queue: round robin
  } else if ((slot->phase == Phase::kUnbound || slot->phase == Phase::kParked) &&
             slot->seen_catalog != catalog_version_) {
    EnqueueLocked(slot);  // the catalog changed while it found nothing: try again at once
  }
  // Otherwise kUnbound and kParked jobs wait for EnvironmentsChanged (or
  // the backstop), kQueued ones for admission.
}

void JobScheduler::AwaitWorkLocked() {
  auto ready = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return shutting_down_ || !run_queue_.empty();
  };
  const absl::Duration interval = absl::Milliseconds(std::max(1, options_.backstop_ms));
  while (!ready()) {
    // An idle thread runs the backstop when it is due (no thread of its own).
    const absl::Time now = absl::Now();
    if (now >= next_backstop_) {
      next_backstop_ = now + interval;
      RetryWaitingLocked();
      continue;
    }
    mu_.AwaitWithTimeout(absl::Condition(&ready), next_backstop_ - now);
  }
}

}  // namespace rpgpe
