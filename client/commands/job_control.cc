#include "client/commands/job_control.h"

#include <algorithm>
#include <chrono>
#include <deque>
#include <ostream>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "client/command.h"
#include "client/output/output.h"
#include "service/job.h"

namespace rpgpe {

int SubmitCommand(JobService& jobs, const JobRequest& request, const CommandIo& io) {
  absl::StatusOr<std::string> id = jobs.Submit(request);
  if (!id.ok()) return FailCall(id.status(), io.err);
  io.out << (io.format == OutputFormat::kJson ? nlohmann::json{{"id", *id}}.dump() : *id)
         << std::endl;
  return kExitOk;
}

int CancelCommand(JobService& jobs, const std::string& id, const CommandIo& io) {
  absl::StatusOr<Job> job = jobs.Cancel(id);
  if (!job.ok()) return FailCall(job.status(), io.err);
  if (io.format == OutputFormat::kJson) {
    io.out << nlohmann::json{{"id", job->id}, {"state", JobStateName(job->state)}}.dump()
           << std::endl;
  } else {
    io.out << "job " << job->id << ": " << JobStateName(job->state) << std::endl;
  }
  return kExitOk;
}

int DeleteCommand(JobService& jobs, const std::string& id, const CommandIo& io) {
  if (absl::Status s = jobs.Delete(id); !s.ok()) return FailCall(s, io.err);
  if (io.format == OutputFormat::kJson) {
    io.out << nlohmann::json{{"id", id}, {"deleted", true}}.dump() << std::endl;
  } else {
    io.out << "job " << id << " deleted" << std::endl;
  }
  return kExitOk;
}

int ResumeCommand(JobService& jobs, const std::string& id, const CommandIo& io) {
  return ReportJob(jobs.Resume(id), io, [](const Job& job, std::ostream& out) {
    out << "job " << job.id << ": " << JobStateName(job.state) << ", continues at iteration "
        << job.iteration << "/" << job.spec.iterations << std::endl;
  });
}

int ForkCommand(JobService& jobs, const std::string& id, int64_t iterations,
                const std::string& name, const CommandIo& io) {
  return ReportJob(jobs.Fork(id, iterations, name), io,
                   [](const Job& job, std::ostream& out) { out << job.id << std::endl; });
}

namespace {

// "42s", "3m07s", "2h05m".
std::string FormatDuration(double seconds) {
  if (!(seconds >= 0)) seconds = 0;
  const int64_t s = static_cast<int64_t>(seconds + 0.5);
  if (s < 60) return absl::StrFormat("%ds", s);
  if (s < 3600) return absl::StrFormat("%dm%02ds", s / 60, s % 60);
  return absl::StrFormat("%dh%02dm", s / 3600, (s / 60) % 60);
}

// The progress of `rpgpe watch`: rates from the arrival times of the
// iterations that finished while watching (replayed records, those done
// before the watch started, arrive at once and are not counted).
class WatchProgress {
 public:
  // The job as the first event carries it.
  void Start(const Job& job) {
    started_ = true;
    first_live_ = job.iteration;
    created_unix_ms_ = job.created_unix_ms;
    samples_ = job.spec.samples;
    test_episodes_ = job.spec.test_episodes;
  }
  bool started() const { return started_; }

  // Records an arrival; returns "  elapsed ...  it/s ...  rollouts/s ...  ETA ...".
  std::string Arrived(const IterationRecord& record, int64_t iterations) {
    const auto now = std::chrono::steady_clock::now();
    if (record.iteration >= first_live_) {
      const int64_t rollouts = samples_ + (record.test_return.has_value() ? test_episodes_ : 0);
      window_.push_back({now, rollouts});
      if (window_.size() > kWindow) window_.pop_front();
    }
    std::string out = absl::StrCat(
        "  elapsed ",
        FormatDuration(static_cast<double>(absl::ToUnixMillis(absl::Now()) - created_unix_ms_) /
                       1000.0));
    const double span =
        window_.size() >= 2
            ? std::chrono::duration<double>(window_.back().time - window_.front().time).count()
            : 0.0;
    if (span <= 0) return absl::StrCat(out, "  it/s -  rollouts/s -  ETA -");
    int64_t rollouts = 0;
    for (size_t i = 1; i < window_.size(); ++i) rollouts += window_[i].rollouts;
    const double per_second = static_cast<double>(window_.size() - 1) / span;
    const int64_t left = std::max<int64_t>(0, iterations - (record.iteration + 1));
    return absl::StrCat(out,
                        absl::StrFormat("  it/s %.3g  rollouts/s %.0f  ETA ", per_second,
                                        static_cast<double>(rollouts) / span),
                        FormatDuration(static_cast<double>(left) / per_second));
  }

 private:
  static constexpr size_t kWindow = 20;
  struct Arrival {
    std::chrono::steady_clock::time_point time;
    int64_t rollouts;
  };
  bool started_ = false;
  int64_t first_live_ = 0;
  int64_t created_unix_ms_ = 0;
  int64_t samples_ = 0;
  int64_t test_episodes_ = 0;
  std::deque<Arrival> window_;
};

}  // namespace

int WatchCommand(JobService& jobs, const WatchArgs& options, const CommandIo& io) {
  const std::string& id = options.id;
  const OutputFormat format = io.format;
  // The first call starts where the user asked (by default the latest
  // record); a reconnection resumes after the last record shown.
  int64_t next = options.from_iteration.value_or(0);
  std::optional<int64_t> tail;
  if (!options.from_iteration.has_value()) tail = options.tail.value_or(1);
  std::optional<JobState> state;
  std::string error;
  std::optional<int64_t> iterations;  // of the spec: whole-job events carry it
  WatchProgress progress;
  auto unavailable_since = std::chrono::steady_clock::time_point::max();
  while (true) {
    absl::Status status =
        jobs.Watch(id, next, tail, options.max_seconds, [&](const JobEvent& event) {
          unavailable_since = std::chrono::steady_clock::time_point::max();
          tail.reset();
          error = event.job.error;
          if (!event.job_is_summary) {
            iterations = event.job.spec.iterations;
            if (!progress.started()) progress.Start(event.job);
          }
          if (event.record.has_value()) {
            next = event.record->iteration + 1;
            if (format == OutputFormat::kJson) {
              io.out << RecordToJson(*event.record, /*include_timing=*/true).dump() << std::endl;
            } else {
              const int64_t total = iterations.value_or(0);
              io.out << FormatIterationText(*event.record)
                     << absl::StrFormat("  [%d/%d]", next, total)
                     << progress.Arrived(*event.record, total) << std::endl;
            }
          } else if (event.state.has_value()) {
            state = event.state;
            if (format == OutputFormat::kJson) {
              io.out << StateEventToJson(event, iterations).dump() << std::endl;
              if (*state == JobState::kSucceeded && event.job.result.has_value()) {
                // A state change carries the whole job (spec included).
                io.out << ResultToJson(*event.job.result, event.job.spec.test_episodes > 0).dump()
                       << std::endl;
              }
            } else {
              io.out << "job " << id << ": " << JobStateName(*state) << std::endl;
              if (*state == JobState::kSucceeded && event.job.result.has_value()) {
                io.out << "test return " << absl::StrFormat("%.6g", event.job.result->test_return)
                       << std::endl;
              }
            }
          }
          return true;
        });
    if (status.ok() || (state.has_value() && IsFinal(*state))) break;
    if (status.code() == absl::StatusCode::kUnavailable) {
      // The coordinator went away (restart?): resume from the next record.
      const auto now = std::chrono::steady_clock::now();
      if (unavailable_since == std::chrono::steady_clock::time_point::max()) {
        unavailable_since = now;
        io.err << "coordinator unavailable; reconnecting..." << std::endl;
      }
      if (now - unavailable_since < std::chrono::duration<double>(options.reconnect_seconds)) {
        std::this_thread::sleep_for(std::chrono::milliseconds(250));
        continue;
      }
    }
    return FailCall(status, io.err);
  }
  if (state == JobState::kFailed && !error.empty()) {
    io.err << "job " << id << " failed: " << error << std::endl;
  }
  return state == JobState::kSucceeded ? kExitOk : kExitFailure;
}

}  // namespace rpgpe
