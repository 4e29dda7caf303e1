#include "experiments/job_runner.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <map>
#include <thread>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "common/rollout_backend.h"
#include "service/job.h"

namespace rpgpe {
namespace {

JobOutcome RunInProcess(const JobSpec& spec) {
  JobOutcome outcome;
  InProcessBackend backend(1);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(spec, &backend);
  if (!trainer.ok()) {
    outcome.status = trainer.status();
    return outcome;
  }
  TrainerState state = (*trainer)->InitialState();
  absl::StatusOr<TrainingResult> result =
      (*trainer)->Run(&state, [&](const IterationRecord& record, const TrainerState&) {
        outcome.records.push_back(record);
        return absl::OkStatus();
      });
  if (!result.ok()) {
    outcome.status = result.status();
  } else {
    outcome.result = *result;
  }
  return outcome;
}

class LocalJobRunner : public JobRunner {
 public:
  explicit LocalJobRunner(int parallel_jobs)
      : parallel_jobs_(parallel_jobs > 0
                           ? parallel_jobs
                           : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()))) {}

  absl::StatusOr<std::vector<JobOutcome>> RunAll(const std::vector<JobSpec>& specs,
                                                 const std::string& /*label*/,
                                                 const ProgressCallback& progress) override {
    std::vector<JobOutcome> outcomes(specs.size());
    std::atomic<size_t> next{0};
    absl::Mutex mu;
    int done = 0;
    auto work = [&] {
      for (size_t i = next++; i < specs.size(); i = next++) {
        outcomes[i] = RunInProcess(specs[i]);
        absl::MutexLock lock(&mu);
        ++done;
        if (progress) progress(done, static_cast<int>(specs.size()));
      }
    };
    std::vector<std::thread> threads;
    const int n = std::min<int>(parallel_jobs_, static_cast<int>(specs.size()));
    for (int t = 0; t < n; ++t) threads.emplace_back(work);
    for (std::thread& t : threads) t.join();
    return outcomes;
  }

  std::string Describe() const override {
    return absl::StrCat("in-process (", parallel_jobs_, " jobs at a time)");
  }

 private:
  const int parallel_jobs_;
};

class CoordinatorJobRunner : public JobRunner {
 public:
  CoordinatorJobRunner(std::unique_ptr<JobService> jobs, std::string where, int max_in_flight)
      : client_(std::move(jobs)),
        where_(std::move(where)),
        max_in_flight_(std::max(1, max_in_flight)) {}

  absl::StatusOr<std::vector<JobOutcome>> RunAll(const std::vector<JobSpec>& specs,
                                                 const std::string& label,
                                                 const ProgressCallback& progress) override {
    std::vector<JobOutcome> outcomes(specs.size());
    std::map<std::string, size_t> in_flight;  // job id -> spec index
    size_t next = 0;
    int done = 0;
    while (done < static_cast<int>(specs.size())) {
      while (next < specs.size() && static_cast<int>(in_flight.size()) < max_in_flight_) {
        absl::StatusOr<std::string> id =
            client_->Submit(RequestFor(specs[next], absl::StrCat(label, "-", next)));
        if (!id.ok()) return id.status();
        in_flight[*id] = next++;
      }
      bool any_finished = false;
      for (auto it = in_flight.begin(); it != in_flight.end();) {
        absl::StatusOr<Job> job = client_->GetJob(it->first);
        if (!job.ok()) return job.status();
        if (!IsFinal(job->state)) {
          ++it;
          continue;
        }
        absl::StatusOr<JobOutcome> outcome = Collect(*job);
        if (!outcome.ok()) return outcome.status();
        outcomes[it->second] = std::move(*outcome);
        it = in_flight.erase(it);
        ++done;
        any_finished = true;
        if (progress) progress(done, static_cast<int>(specs.size()));
      }
      if (!any_finished && done < static_cast<int>(specs.size())) {
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
      }
    }
    return outcomes;
  }

  std::string Describe() const override { return absl::StrCat("coordinator ", where_); }

 private:
  absl::StatusOr<JobOutcome> Collect(const Job& job) {
    JobOutcome outcome;
    if (job.state != JobState::kSucceeded || !job.result.has_value()) {
      outcome.status = absl::AbortedError(
          absl::StrCat("job ", job.id, " ", JobStateName(job.state), ": ", job.error));
      return outcome;
    }
    absl::StatusOr<std::vector<IterationRecord>> history = client_->History(job.id);
    if (!history.ok()) return history.status();
    outcome.records = *std::move(history);
    outcome.result = *job.result;
    return outcome;
  }

  std::unique_ptr<JobService> client_;
  const std::string where_;
  const int max_in_flight_;
};

}  // namespace

std::unique_ptr<JobRunner> NewLocalJobRunner(int parallel_jobs) {
  return std::make_unique<LocalJobRunner>(parallel_jobs);
}

std::unique_ptr<JobRunner> NewCoordinatorJobRunner(std::unique_ptr<JobService> jobs,
                                                   std::string where, int max_in_flight) {
  return std::make_unique<CoordinatorJobRunner>(std::move(jobs), std::move(where), max_in_flight);
}

}  // namespace rpgpe
