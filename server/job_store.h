// Durable job store: job specs, states, and every completed iteration.
//
// The coordinator commits each iteration (its record and the trainer state
// to continue from) in one transaction, so after a crash a running job
// resumes from its last committed iteration. SqliteJobStore keeps everything
// in one SQLite database in WAL mode with synchronous=FULL: what a call
// reported committed survives SIGKILL and power loss.
//
// Thread safety: all methods may be called concurrently.
#ifndef RPGPE_SERVER_JOB_STORE_H_
#define RPGPE_SERVER_JOB_STORE_H_

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/job.h"
#include "common/job_spec.h"
#include "common/trainer.h"

namespace rpgpe {

struct StoredJob {
  std::string id;
  std::string name;  // the submitter's label
  JobSpec spec;      // resolved: every field explicit
  JobState state = JobState::kPending;
  std::string error;
  int64_t iterations_done = 0;             // committed iterations 0..iterations_done-1
  std::optional<TrainerState> checkpoint;  // state after the last committed one
  std::optional<IterationRecord> latest;   // the last committed record
  std::optional<TrainingResult> result;    // set when SUCCEEDED
  int64_t created_unix_ms = 0;
  int64_t updated_unix_ms = 0;
};

class JobStore {
 public:
  virtual ~JobStore() = default;

  // Stores a new job in state PENDING and returns its id ("j-1", "j-2", ...;
  // never reused, also across restarts).
  virtual absl::StatusOr<std::string> CreateJob(const JobSpec& spec, const std::string& name,
                                                int64_t now_unix_ms) = 0;

  // Replaces the spec of a job that was stored unbound (JobSpec::environment
  // empty: it waited for its environment) with the bound one. `name` is the
  // job's label, kept. FailedPrecondition when the job is final or has
  // committed iterations; NotFound for an unknown id.
  virtual absl::Status BindSpec(const std::string& id, const JobSpec& spec, const std::string& name,
                                int64_t now_unix_ms) = 0;
  // Commits iteration record.iteration and the state to continue from, in
  // one transaction. FailedPrecondition unless record.iteration equals the
  // job's iterations_done (no gaps, no duplicates) and the job is not final;
  // InvalidArgument unless next.iteration == record.iteration + 1.
  // NotFound for an unknown id.
  virtual absl::Status CommitIteration(const std::string& id, const IterationRecord& record,
                                       const TrainerState& next, int64_t now_unix_ms) = 0;

  // Sets the state (and error text, for FAILED). FailedPrecondition when the
  // job is already in a final state (SUCCEEDED, FAILED, CANCELLED).
  // InvalidArgument for SUCCEEDED (use Finish).
  virtual absl::Status SetState(const std::string& id, JobState state, const std::string& error,
                                int64_t now_unix_ms) = 0;

  // SUCCEEDED with its result, in one transaction.
  virtual absl::Status Finish(const std::string& id, const TrainingResult& result,
                              int64_t now_unix_ms) = 0;

  // NotFound for an unknown id.
  virtual absl::StatusOr<StoredJob> GetJob(const std::string& id) = 0;
  // Every job, in creation order, without history.
  virtual absl::StatusOr<std::vector<StoredJob>> ListJobs() = 0;
  // The committed records of a job in iteration order. NotFound for an unknown id.
  virtual absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id) = 0;
  // The committed records with iteration in [from, to), in order (fewer
  // when fewer are committed). NotFound for an unknown id.
  virtual absl::StatusOr<std::vector<IterationRecord>> HistoryRange(const std::string& id,
                                                                    int64_t from, int64_t to) = 0;
  // The ids of every job not in a final state, in creation order, read
  // without decoding anything else (so one damaged job cannot hide the
  // others from recovery).
  virtual absl::StatusOr<std::vector<std::string>> UnfinishedJobIds() = 0;
};

// Opens (creating if needed) the database at `path` (":memory:" for a
// private in-memory store, as tests use). Unavailable when the file cannot
// be opened; FailedPrecondition when it can only be read; DataLoss when it
// is not an rpgpe database. One coordinator per file: see store_lock.h.
absl::StatusOr<std::unique_ptr<JobStore>> OpenSqliteJobStore(const std::string& path);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_STORE_H_
