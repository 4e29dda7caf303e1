// JobService: what the CLI asks of a coordinator, over domain types
// (service/job.h, service/worker_info.h, common/trainer.h): submit, status,
// list, cancel, delete, resume, fork, result, history pages, watch, and the
// workers and environments. The coordinator commands (client/commands/job_queries.h,
// client/commands/job_control.h) are written against this interface; the one real
// implementation is CoordinatorClient (client/coordinator_client.h, over
// gRPC), and the commands' unit tests (tests/cli_commands_test.cc) run them
// on an in-process fake, with no process started.
//
// Errors (every implementation):
//   * the coordinator's answer keeps its code, the message being
//     "CODE: message" (e.g. "NOT_FOUND: job 'j-404' not found");
//     InvalidArgument means the user's input was wrong (the commands exit
//     2), anything else a failure (exit 1);
//   * a coordinator that cannot be reached is Unavailable with a message
//     naming its address; the caller may retry (`rpgpe watch` does).
//
// Example:
//   absl::StatusOr<std::unique_ptr<CoordinatorClient>> client = CoordinatorClient::Connect(flags);
//   JobService& jobs = **client;
//   absl::StatusOr<std::string> id = jobs.Submit(request);
//   absl::StatusOr<Job> job = jobs.GetJob(*id);
//
// Thread safety: implementations may be used by several threads at once.
#ifndef RPGPE_SERVICE_JOB_SERVICE_H_
#define RPGPE_SERVICE_JOB_SERVICE_H_

#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/job_spec.h"
#include "common/trainer.h"
#include "service/job.h"
#include "service/worker_info.h"

namespace rpgpe {

class JobService {
 public:
  virtual ~JobService() = default;

  // The new job's id; InvalidArgument naming the field for a bad request.
  virtual absl::StatusOr<std::string> Submit(const JobRequest& request) = 0;
  // NotFound for an unknown id (here and below).
  virtual absl::StatusOr<Job> GetJob(const std::string& id) = 0;
  // Every job, oldest first.
  virtual absl::StatusOr<std::vector<JobSummary>> ListJobs() = 0;
  // The job after the cancel; FailedPrecondition for a finished job.
  virtual absl::StatusOr<Job> Cancel(const std::string& id) = 0;
  // A finished job removed (FailedPrecondition for an unfinished one).
  virtual absl::Status Delete(const std::string& id) = 0;
  // A cancelled job continued (the job; FailedPrecondition otherwise).
  virtual absl::StatusOr<Job> Resume(const std::string& id) = 0;
  // A finished job's state continued as a new job for `iterations` more
  // iterations (the new job; `name` "" keeps the parent's).
  virtual absl::StatusOr<Job> Fork(const std::string& id, int64_t iterations,
                                   const std::string& name) = 0;
  // FailedPrecondition until the job has succeeded.
  virtual absl::StatusOr<TrainingResult> Result(const std::string& id) = 0;

  // Reads the committed history page by page and calls `on_record` with
  // each record in order as its page arrives; false from `on_record` stops
  // (Cancelled). `fields`: IterationRecord field names (rpgpe.proto) to
  // read (empty: every field; fields left out are at their defaults).
  virtual absl::Status StreamHistory(
      const std::string& id, const std::vector<std::string>& fields,
      const std::function<bool(const IterationRecord&)>& on_record) = 0;
  // The whole committed history (StreamHistory with every field).
  absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id);
  // The committed record of `iteration`, every field; NotFound when the
  // history holds none (not run or not committed yet; before a fork's first
  // iteration). This default reads the history up to it; a service that can
  // read one record overrides it.
  virtual absl::StatusOr<IterationRecord> Record(const std::string& id, int64_t iteration);

  // Streams the job's events from iteration `from_iteration` on (with
  // `tail`, from the later of that and the last `tail` records), calling
  // `on_event` for each (false stops the stream: Cancelled). OK when the
  // stream ended because the job reached a final state; gives up after
  // `max_seconds`. Unavailable at once when the coordinator is away.
  virtual absl::Status Watch(const std::string& id, int64_t from_iteration,
                             std::optional<int64_t> tail, double max_seconds,
                             const std::function<bool(const JobEvent&)>& on_event) = 0;

  // The live workers and, when `quarantined` is given, the quarantined
  // identities (some may have no live worker).
  virtual absl::StatusOr<std::vector<WorkerInfo>> Workers(
      std::vector<QuarantineInfo>* quarantined) = 0;
  // Lifts the quarantine of an identity or of a worker id's identity; the
  // identities released (NotFound when none was quarantined).
  virtual absl::StatusOr<std::vector<std::string>> ReleaseWorker(
      const std::string& identity_or_id) = 0;
  // Quarantines the identity of `worker` (a live worker's id, or an
  // identity) for `duration_ms` (0: the coordinator's quarantine time); with
  // `evict` also ends the worker's session. The identity quarantined.
  virtual absl::StatusOr<std::string> QuarantineWorker(const std::string& worker,
                                                       const std::string& reason,
                                                       int64_t duration_ms, bool evict) = 0;
  // The catalog of what the live workers offer.
  virtual absl::StatusOr<std::vector<EnvironmentOffer>> Environments() = 0;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVICE_JOB_SERVICE_H_
