// Durable job store: job specs, states, every completed iteration's record
// and one checkpoint per job.
//
// The coordinator commits iterations (their records and the trainer state
// to continue from after the last) in one transaction, possibly for several
// jobs at once (CommitIterations), so after a crash a running job resumes
// from its last committed iteration. A record's d-sized vectors (before,
// after, direction) are kept only when the record carries them (the job's
// record-vector policy decides: StripUnrecordedVectors in common/job_spec.h).
// SqliteJobStore keeps everything in one SQLite database in WAL mode with
// synchronous=FULL: what a call reported committed survives SIGKILL and
// power loss.
//
// Thread safety: all methods may be called concurrently. On a file
// database the reads (GetJob, ListJobs, History, HistoryRange,
// UnfinishedJobIds) use a read-only connection of their own: they never
// wait for a write transaction or its fsync.
#ifndef RPGPE_SERVER_JOB_STORE_H_
#define RPGPE_SERVER_JOB_STORE_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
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
  // Committed iterations first_iteration..iterations_done-1 (a fork's
  // first is its parent's iterations_done; 0 otherwise).
  int64_t iterations_done = 0;
  int64_t first_iteration = 0;
  std::string forked_from;  // the parent's id, for a fork (CreateFork); "" otherwise
  // The state after the last committed iteration (for a fork without
  // iterations of its own: the parent's state it starts from).
  std::optional<TrainerState> checkpoint;
  std::optional<IterationRecord> latest;  // the last committed record
  std::optional<TrainingResult> result;   // set when SUCCEEDED
  int64_t created_unix_ms = 0;
  int64_t updated_unix_ms = 0;
};

// One job's part of a group commit: records consecutive from the job's
// iterations_done, and the state to continue from after the last
// (next.iteration == records.back().iteration + 1).
struct IterationBatch {
  std::string job_id;
  std::vector<IterationRecord> records;  // a record's before/after/direction empty = not recorded
  TrainerState next;
};

// Which fields of the records a history read returns: kAll, or kScalars
// (everything but the d-sized vectors before, after and direction, which
// are then not read from the database at all).
enum class RecordFields { kAll, kScalars };

class JobStore {
 public:
  virtual ~JobStore() = default;

  // The store's id prefix: five characters of [0-9a-z] without i, l, o, u,
  // drawn at random when the store was created (or migrated from schema
  // version 2), and kept in it.
  virtual const std::string& id_prefix() const = 0;

  // Stores a new job in state PENDING and returns its id, "j-<prefix>-<n>"
  // (n = 1, 2, ...; never reused, also across restarts and deletions; jobs
  // of a store from before prefixes keep their ids "j-<n>").
  virtual absl::StatusOr<std::string> CreateJob(const JobSpec& spec, const std::string& name,
                                                int64_t now_unix_ms) = 0;

  // Stores a new PENDING job that continues from `start` (a parent's
  // checkpoint): its iterations are numbered from start.iteration on
  // (first_iteration = iterations_done = start.iteration, checkpoint =
  // start) and it records `parent_id`. The caller checked the parent.
  // InvalidArgument unless 1 <= start.iteration <= spec.iterations.
  virtual absl::StatusOr<std::string> CreateFork(const JobSpec& spec, const std::string& name,
                                                 const std::string& parent_id,
                                                 const TrainerState& start,
                                                 int64_t now_unix_ms) = 0;

  // Removes a finished job (succeeded, failed, cancelled): its spec, history
  // and checkpoint, in one transaction. Its id is not reused. NotFound for an
  // unknown (or already deleted) id; FailedPrecondition for an unfinished job.
  virtual absl::Status DeleteJob(const std::string& id) = 0;

  // Makes a CANCELLED job PENDING again (error cleared), keeping its
  // iterations and checkpoint: it continues from there. FailedPrecondition
  // for any other state; NotFound for an unknown id.
  virtual absl::Status Reopen(const std::string& id, int64_t now_unix_ms) = 0;

  // Replaces the spec of a job that was stored unbound (JobSpec::environment
  // empty: it waited for its environment) with the bound one. `name` is the
  // job's label, kept. FailedPrecondition when the job is final or has
  // committed iterations; NotFound for an unknown id.
  virtual absl::Status BindSpec(const std::string& id, const JobSpec& spec, const std::string& name,
                                int64_t now_unix_ms) = 0;
  // Commits iteration record.iteration and the state to continue from, in
  // one transaction (a CommitIterations of one batch of one record).
  // FailedPrecondition unless record.iteration equals the job's
  // iterations_done (no gaps, no duplicates) and the job is not final;
  // InvalidArgument unless next.iteration == record.iteration + 1.
  // NotFound for an unknown id.
  virtual absl::Status CommitIteration(const std::string& id, const IterationRecord& record,
                                       const TrainerState& next, int64_t now_unix_ms) = 0;

  // Commits every batch in ONE transaction: all or nothing. Per job, the
  // same preconditions as CommitIteration (FailedPrecondition naming the job
  // for a gap/duplicate or a final job; InvalidArgument for a bad `next` or
  // a batch without records; NotFound). A job may appear in several batches;
  // they apply in list order. An empty list is OK and writes nothing.
  virtual absl::Status CommitIterations(const std::vector<IterationBatch>& batches,
                                        int64_t now_unix_ms) = 0;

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
  // Every job, in creation order, without history. The latest record
  // carries its vectors when they were recorded.
  virtual absl::StatusOr<std::vector<StoredJob>> ListJobs() = 0;
  // The committed records of a job in iteration order (from its
  // first_iteration), every field (vectors empty where they were not
  // recorded). NotFound for an unknown id.
  virtual absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id) = 0;
  // The committed records with iteration in [from, to), in order (fewer
  // when fewer are committed), with `fields`. NotFound for an unknown id.
  virtual absl::StatusOr<std::vector<IterationRecord>> HistoryRange(const std::string& id,
                                                                    int64_t from, int64_t to,
                                                                    RecordFields fields) = 0;
  // A job's first_iteration (StoredJob), read without decoding anything
  // else. NotFound for an unknown id.
  virtual absl::StatusOr<int64_t> FirstIteration(const std::string& id) = 0;
  // The ids of every job not in a final state, in creation order, read
  // without decoding anything else (so one damaged job cannot hide the
  // others from recovery).
  virtual absl::StatusOr<std::vector<std::string>> UnfinishedJobIds() = 0;
};

// A write refused because this coordinator no longer owns the store
// (another one holds its lease): FailedPrecondition marked as fenced, so
// that it is not mistaken for a refused operation. The job manager then
// stops writing and steps down.
absl::Status StoreFencedError(std::string_view message);
bool IsStoreFenced(const absl::Status& status);

struct SqliteJobStoreOptions {
  // Test seam: called inside every CommitIterations write transaction, with
  // the write lock held, just before COMMIT.
  std::function<void()> inside_write_for_testing;
};

// Opens (creating if needed) the database at `path` (":memory:" for a
// private in-memory store, as tests use; it has one connection, which reads
// share with writes). A file of schema version 1 is migrated to the current
// version in place, in one transaction. Unavailable when the file cannot be
// opened; FailedPrecondition when it can only be read or has an unknown
// schema version; DataLoss when it is not an rpgpe database. One
// coordinator per file: see store_lock.h.
absl::StatusOr<std::unique_ptr<JobStore>> OpenSqliteJobStore(const std::string& path,
                                                             SqliteJobStoreOptions options = {});

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_STORE_H_
