// What every JobStore shares (job_store.h): the fenced error. The SQLite
// implementation is sqlite_job_store.cc.
#include "server/job_store.h"

#include "absl/status/status.h"
#include "absl/strings/cord.h"
#include "absl/strings/string_view.h"

namespace rpgpe {

JobSummary SummarizeStoredJob(const StoredJob& job) {
  const IterationRecord* latest = job.latest.has_value() ? &*job.latest : nullptr;
  return SummarizeJob(job, job.iterations_done, latest,
                      latest != nullptr ? latest->test_return : std::nullopt);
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
