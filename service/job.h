// A job's life in the coordinator, in domain types: its state, what
// `rpgpe status` and `rpgpe list` show, and the events a watcher receives.
// The coordinator computes on these; the wire format (rpgpe.v1, proto/)
// converts to and from them in one place (proto/convert.h), and the CLI
// gets them back from its coordinator client.
#ifndef RPGPE_SERVICE_JOB_H_
#define RPGPE_SERVICE_JOB_H_

#include <cstdint>
#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/job_spec.h"
#include "common/search_distribution.h"
#include "common/trainer.h"

namespace rpgpe {

// Values are the wire format's (rpgpe.v1.JobState); names below.
enum class JobState {
  kPending = 1,            // accepted, not started
  kWaitingForWorkers = 2,  // no worker can take its chunks; waits
  kRunning = 3,
  kSucceeded = 4,
  kFailed = 5,
  kCancelled = 6,
};

// "pending", "waiting_for_workers", "running", "succeeded", "failed",
// "cancelled" (what status, list and the JSON output show); ParseJobState is
// InvalidArgument naming the field "state" and every accepted name.
std::string JobStateName(JobState state);
absl::StatusOr<JobState> ParseJobState(absl::string_view name);

// Succeeded, failed and cancelled jobs never change again.
inline bool IsFinal(JobState s) {
  return s == JobState::kSucceeded || s == JobState::kFailed || s == JobState::kCancelled;
}

// What the coordinator reports of one job.
struct Job {
  std::string id;    // "j-<store prefix>-<n>" (e.g. "j-k3x9q-1"); "j-<n>" from older stores
  std::string name;  // the submitter's label
  JobSpec spec;      // resolved: every default explicit
  JobState state = JobState::kPending;
  int64_t iteration = 0;  // completed iterations
  // The distribution the next iteration samples from (the initial one
  // before the first iteration; empty before the job first started) and
  // its lambda.
  SearchDistribution dist;
  double lambda = 0.0;
  // The latest record, without its d-sized vectors (before, after,
  // direction): dist above is the current distribution, the history has
  // them all. Unset before the first iteration.
  std::optional<IterationRecord> latest;
  std::string error;  // why it failed
  // Why it is not running yet (pending or waiting), e.g. "waiting for
  // coordinator memory: ..."; empty otherwise.
  std::string reason;
  std::optional<TrainingResult> result;  // set when succeeded
  // The best test so far (result->best once succeeded, else the last
  // checkpoint's), without its distribution and totals (empty); unset
  // before the first test.
  std::optional<BestIterate> best;
  // With obs_norm running: the states counted so far, the totals the next
  // iteration normalizes with (the last checkpoint's); empty otherwise.
  ObservationSums obs_totals;
  int64_t created_unix_ms = 0;
  int64_t updated_unix_ms = 0;
  // A fork (`rpgpe fork`) continues its parent's iterations: its history
  // holds iterations first_iteration.. (0 for every other job), and it
  // names its parent here ("" otherwise).
  std::string forked_from;
  int64_t first_iteration = 0;
};

// One line of `rpgpe list`.
struct JobSummary {
  std::string id;
  std::string name;
  JobState state = JobState::kPending;
  int64_t iteration = 0;   // completed
  int64_t iterations = 0;  // of the spec
  std::string env;
  std::string method;
  std::optional<double> mean_return;  // of the latest iteration; unset before the first
  // The final test return of a succeeded job (when measured), else that of
  // the latest test iteration the coordinator holds; unset when none.
  std::optional<double> test_return;
  std::string error;
  // The best test so far (Job::best): its return and iteration.
  std::optional<double> best_test_return;
  int64_t best_iteration = 0;
};

// The most records one watch event may carry
// (WatchJobRequest.max_records_per_event accepts [0, this]).
inline constexpr int kMaxRecordsPerWatchEvent = 1000;
// What the C++ client asks for (the Python SDK asks for the same): a watcher
// that falls behind catches up in events of up to this many records rather
// than a message per iteration.
inline constexpr int kWatchRecordsPerEvent = 256;

// What a watcher receives: a new iteration record, or a change of state,
// each with the job as it is after the event (without `latest`).
struct JobEvent {
  std::optional<IterationRecord> record;
  std::optional<JobState> state;
  Job job;
  // When true, `job` carries only its id, state, iteration, lambda, error,
  // reason and times (no spec, dist or result): a watch stream sends the
  // whole job with its first event and with every state change, and this
  // summary with the records in between (the spec never changes).
  bool job_is_summary = false;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVICE_JOB_H_
