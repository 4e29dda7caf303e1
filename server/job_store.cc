// What every JobStore shares (job_store.h): the fenced error. The SQLite
// implementation is sqlite_job_store.cc.
#include "server/job_store.h"

#include "absl/status/status.h"
#include "absl/strings/cord.h"
#include "absl/strings/string_view.h"
#include "common/names.h"

namespace rpgpe {

JobSummary SummarizeStoredJob(const StoredJob& job) {
  JobSummary s;
  s.id = job.id;
  s.name = job.name;
  s.state = job.state;
  s.iteration = job.iterations_done;
  s.iterations = job.spec.iterations;
  s.env = job.spec.problem.env.name;
  s.method = MethodName(job.spec.method);
  s.error = job.error;
  if (job.latest.has_value()) {
    s.mean_return = job.latest->mean_return;
    s.test_return = job.latest->test_return;
  }
  if (job.result.has_value() && job.spec.test_episodes > 0) {
    s.test_return = job.result->test_return;
  }
  const std::optional<BestIterate>* best = nullptr;
  if (job.result.has_value()) {
    best = &job.result->best;
  } else if (job.checkpoint.has_value()) {
    best = &job.checkpoint->best;
  }
  if (best != nullptr && best->has_value()) {
    s.best_test_return = (*best)->test_return;
    s.best_iteration = (*best)->iteration;
  }
  return s;
}

absl::StatusOr<std::vector<JobSummary>> JobStore::ListJobSummaries() {
  absl::StatusOr<std::vector<StoredJob>> jobs = ListJobs();
  if (!jobs.ok()) return jobs.status();
  std::vector<JobSummary> out;
  out.reserve(jobs->size());
  for (const StoredJob& job : *jobs) out.push_back(SummarizeStoredJob(job));
  return out;
}

absl::Status StoreFencedError(absl::string_view message) {
  absl::Status status = absl::FailedPreconditionError(message);
  status.SetPayload(kStoreFencedPayload, absl::Cord("fenced"));
  return status;
}

bool IsStoreFenced(const absl::Status& status) {
  return status.code() == absl::StatusCode::kFailedPrecondition &&
         status.GetPayload(kStoreFencedPayload).has_value();
}

}  // namespace rpgpe
