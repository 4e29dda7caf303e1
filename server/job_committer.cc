#include "server/job_committer.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <utility>

#include "absl/time/clock.h"

namespace rpgpe {
namespace {

constexpr absl::Duration kFirstBackoff = absl::Milliseconds(50);
constexpr absl::Duration kMaxBackoff = absl::Seconds(2);

double SecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

}  // namespace

absl::Status RetryWhileUnavailable(const std::string& job_id,
                                   const std::function<absl::Status()>& write,
                                   const std::function<bool()>& keep_trying) {
  absl::Duration backoff = kFirstBackoff;
  while (true) {
    absl::Status s = write();
    if (!absl::IsUnavailable(s) || !keep_trying()) return s;
    spdlog::warn("job {}: job store unavailable ({}); retrying in {}", job_id, s.ToString(),
                 absl::FormatDuration(backoff));
    absl::SleepFor(backoff);
    backoff = std::min(backoff * 2, kMaxBackoff);
  }
}

JobCommitter::JobCommitter(JobStore* store, Clock* clock, JobCommitterOptions options,
                           LiveJobsFn live_jobs, RefusedFn on_refused, FencedFn on_fenced)
    : store_(store),
      clock_(clock),
      options_(options),
      live_jobs_(std::move(live_jobs)),
      on_refused_(std::move(on_refused)),
      on_fenced_(std::move(on_fenced)) {}

JobCommitter::~JobCommitter() { Stop(); }

void JobCommitter::Start() {
  absl::MutexLock lock(&mu_);
  if (started_ || stop_) return;
  started_ = true;
  // Strict: every iteration is committed by its trainer; the thread only
  // watches the store's file.
  thread_ = std::thread([this] { strict() ? WatchFile() : Loop(); });
}

void JobCommitter::WatchFile() {
  while (true) {
    {
      absl::MutexLock lock(&mu_);
      mu_.AwaitWithTimeout(absl::Condition(&stop_), absl::Milliseconds(500));
      if (stop_) return;
      if (fenced_) continue;
    }
    if (absl::Status s = store_->CheckFile(); IsStoreFenced(s)) Fenced(s);
  }
}

void JobCommitter::RequestRound() {
  absl::MutexLock lock(&mu_);
  round_requested_ = true;
}

void JobCommitter::Stop() {
  {
    absl::MutexLock lock(&mu_);
    stop_ = true;
  }
  if (thread_.joinable()) thread_.join();
}

bool JobCommitter::fenced() const {
  absl::MutexLock lock(&mu_);
  return fenced_;
}

void JobCommitter::Loop() {
  const absl::Duration interval = absl::Milliseconds(std::max(1, options_.commit_interval_ms));
  while (true) {
    {
      absl::MutexLock lock(&mu_);
      // While the store is unavailable only the backoff's end (or a stop)
      // starts the next round; otherwise the interval or a request.
      const bool backing_off = backoff_ > absl::ZeroDuration();
      auto due = [this, backing_off]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
        return stop_ || (!backing_off && round_requested_);
      };
      mu_.AwaitWithTimeout(absl::Condition(&due), backing_off ? backoff_ : interval);
      if (stop_) return;  // the manager commits the rest
      if (fenced_) continue;
    }
    // The file checked on a timer too, so that a coordinator with nothing to
    // commit notices it was deleted (before it acknowledges the next submit).
    if (const absl::Time now = absl::Now(); now - last_file_check_ >= absl::Milliseconds(500)) {
      last_file_check_ = now;
      if (absl::Status s = store_->CheckFile(); IsStoreFenced(s)) {
        Fenced(s);
        continue;
      }
    }
    (void)CommitRound();
  }
}

absl::Status JobCommitter::Flush(const LiveJob* job) {
  if (strict()) return absl::OkStatus();
  return CommitRound(job);
}

std::vector<JobCommitter::Pending> JobCommitter::TakePending() {
  std::vector<Pending> pending;
  for (std::shared_ptr<LiveJob>& job : live_jobs_()) {
    absl::MutexLock lock(&job->mu);
    if (job->published == job->committed) continue;
    Pending p;
    p.batch.job_id = job->id;
    for (int64_t i = job->committed; i < job->published; ++i) {
      p.batch.records.push_back(*job->ring[i - job->ring_first]);
    }
    p.batch.next = *job->checkpoint;
    p.upto = job->published;
    p.job = std::move(job);
    pending.push_back(std::move(p));
  }
  return pending;
}

std::vector<absl::Status> JobCommitter::Write(const std::vector<Pending>& pending) {
  std::vector<IterationBatch> batches;
  batches.reserve(pending.size());
  for (const Pending& p : pending) batches.push_back(p.batch);
  const int64_t now = clock_->NowUnixMs();
  const auto start = std::chrono::steady_clock::now();
  const absl::Status group = store_->CommitIterations(batches, now);
  commit_seconds_.Observe(SecondsSince(start));
  std::vector<absl::Status> answers(pending.size(), group);
  if (group.ok() || pending.size() == 1 || IsStoreFenced(group) || absl::IsUnavailable(group)) {
    return answers;  // all fine, or nothing one batch alone would change
  }
  // One job's batch may be the culprit: commit each alone, so that the
  // others go on.
  spdlog::warn("group commit of {} jobs failed ({}); committing them one by one", pending.size(),
               group.ToString());
  for (size_t i = 0; i < pending.size(); ++i) {
    answers[i] = store_->CommitIterations({batches[i]}, now);
    if (IsStoreFenced(answers[i])) {
      std::fill(answers.begin() + i, answers.end(), answers[i]);
      break;
    }
  }
  return answers;
}

absl::Status JobCommitter::Apply(std::vector<Pending>& pending,
                                 const std::vector<absl::Status>& answers, const LiveJob* job) {
  absl::Status first = absl::OkStatus();
  absl::Status of_job = absl::OkStatus();
  bool unavailable = false;
  for (size_t i = 0; i < pending.size(); ++i) {
    const absl::Status& answer = answers[i];
    if (answer.ok()) {
      absl::MutexLock lock(&pending[i].job->mu);
      pending[i].job->committed = pending[i].upto;
      TrimRing(pending[i].job.get());
      continue;
    }
    if (first.ok()) first = answer;
    if (pending[i].job.get() == job) of_job = answer;
    if (IsStoreFenced(answer)) {
      Fenced(answer);
    } else if (absl::IsUnavailable(answer)) {
      unavailable = true;  // kept: the next round tries again
    } else {
      on_refused_(pending[i].job, answer);
    }
  }
  absl::MutexLock lock(&mu_);
  if (unavailable) {
    if (backoff_ == absl::ZeroDuration()) {
      spdlog::warn("job store unavailable ({}); its jobs wait and commits are retried",
                   first.ToString());
    }
    backoff_ = std::clamp(backoff_ * 2, kFirstBackoff, kMaxBackoff);
  } else if (backoff_ > absl::ZeroDuration() && first.ok()) {
    spdlog::info("job store available again: commits go on");
    backoff_ = absl::ZeroDuration();
  }
  if (fenced_) return StoreFencedError("this coordinator no longer owns the job store");
  return job == nullptr ? first : of_job;
}

absl::Status JobCommitter::CommitRound(const LiveJob* job) {
  absl::MutexLock round(&round_mu_);
  {
    absl::MutexLock lock(&mu_);
    round_requested_ = false;
    if (fenced_) return StoreFencedError("this coordinator no longer owns the job store");
  }
  std::vector<Pending> pending = TakePending();
  if (pending.empty()) return absl::OkStatus();
  const std::vector<absl::Status> answers = Write(pending);
  return Apply(pending, answers, job);
}

absl::Status JobCommitter::CommitNow(const LiveJob& job, const IterationRecord& record,
                                     const TrainerState& next) {
  return RetryWhileUnavailable(
      job.id,
      [&] {
        if (fenced()) return StoreFencedError("this coordinator no longer owns the job store");
        const auto start = std::chrono::steady_clock::now();
        const absl::Status s = store_->CommitIteration(job.id, record, next, clock_->NowUnixMs());
        commit_seconds_.Observe(SecondsSince(start));
        if (IsStoreFenced(s)) Fenced(s);
        return s;
      },
      [&] { return !job.interrupt; });
}

void JobCommitter::Fenced(const absl::Status& status) {
  {
    absl::MutexLock lock(&mu_);
    if (fenced_) return;
    fenced_ = true;
  }
  spdlog::error("job store refused a write as fenced ({}): this coordinator stops writing",
                status.ToString());
  on_fenced_(status);
}

}  // namespace rpgpe
