// Durable job store: job specs, states, every completed iteration's record
// and one checkpoint per job. JobStore is the interface the coordinator's
// job manager (server/job_manager.h) writes through; OpenSqliteJobStore
// opens the one implementation, SQLite (sqlite_job_store.cc; its schema:
// sqlite_schema.h). Tests wrap a store: ForwardingJobStore
// (job_store_wrapper.h) and tests/support/fault_injecting_job_store.h; the
// contract below is what tests/job_store_conformance.h checks of every
// implementation.
//
//   absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(path);
//   absl::StatusOr<std::string> id = (*store)->CreateJob(spec, "name", now);
//   absl::Status s = (*store)->CommitIterations({{*id, {record}, next}}, now);
//   if (IsStoreFenced(s)) ...  // step down
//
// The coordinator commits iterations (their records and the trainer state
// to continue from after the last) in one transaction, possibly for several
// jobs at once (CommitIterations), so after a crash a running job resumes
// from its last committed iteration. A record's d-sized vectors (before,
// after, direction) are kept only when the record carries them (the job's
// record-vector policy decides: StripUnrecordedVectors in common/job_spec.h).
//
// The contract every implementation meets:
//   * Atomic writes: each write method is all or nothing (CommitIterations
//     for all its batches together). A write that returns an error wrote
//     nothing (an implementation that cannot tell, say a connection lost
//     during its COMMIT, finds out before it returns).
//   * Durable writes: what a call reported written survives a crash of the
//     coordinator's process, SIGKILL included (SqliteJobStore, in WAL mode
//     with synchronous=FULL: also power loss).
//   * Reads see every write that returned OK before the read began (on any
//     thread), and only committed writes; one read is one consistent
//     snapshot.
//   * Ids: "j-<prefix>-<n>", unique in the store, never reused (also across
//     restarts and deletions); ListJobs and UnfinishedJobIds return jobs in
//     creation order.
//   * Domain-level operations only: jobs, their iterations and checkpoints;
//     the preconditions each method checks are checked inside its write, so
//     two coordinators' (or threads') racing writes cannot both pass them.
//
// Errors, and what the caller (the job manager) does with each. The code
// says what to do, the message says why (it names the job and, for damaged
// data, the column or field):
//   * Unavailable: a transient failure (a lock held past its timeout, I/O,
//     a full disk, a lost connection); nothing was written. The caller
//     retries the same call later; the job waits (it keeps what it has not
//     committed and does not fail). A read fails the same way, and the
//     caller's caller (an RPC) gets UNAVAILABLE.
//   * DataLoss: permanent: stored data is damaged or not this store's (a
//     blob that does not parse, a broken invariant, a foreign file). A
//     failed write or read of one job fails that job with the store's
//     reason ("committing its iterations: <message>"); the other jobs go
//     on. Internal, ResourceExhausted and any other code the contract does
//     not name are treated as DataLoss.
//   * FailedPrecondition, not fenced: the job's stored state refuses the
//     write (a gap or a duplicate iteration, a final job, deleting an
//     unfinished job, binding the spec of a started one, reopening a job
//     that is not cancelled); nothing was written and the same call fails
//     the same way again. For a commit the caller's view of the job
//     disagrees with the store's: the job fails with the store's reason.
//     For a request (delete, resume) the RPC caller gets the message.
//   * FailedPrecondition, fenced (IsStoreFenced): this coordinator no
//     longer owns the store (a store shared by several coordinators gave
//     its lease to another); nothing was written and no write of this store
//     object will succeed again. The job manager stops writing, fails no
//     job (their state is the new owner's to decide), and the coordinator
//     steps down. SqliteJobStore never returns it (one coordinator per
//     file: store_lock.h); it is for a store with a lease.
//   * NotFound: no job of that id (never stored, or deleted).
//   * InvalidArgument: the call is malformed (a batch without records, a
//     `next` that does not continue after the last record, SUCCEEDED
//     through SetState, a fork's start outside [1, iterations]); nothing
//     was written. A bug of the caller: the job fails.
// A group commit (CommitIterations of several jobs) that fails with
// anything but Unavailable or fenced is retried by the job manager one
// batch at a time, so that only the jobs whose own batch fails, fail.
//
// Thread safety: all methods may be called concurrently. SqliteJobStore on
// a file database reads (GetJob, ListJobs, History, HistoryRange,
// FirstIteration, UnfinishedJobIds) through a read-only connection of their
// own: they never wait for a write transaction or its fsync.
#ifndef RPGPE_SERVER_JOB_STORE_H_
#define RPGPE_SERVER_JOB_STORE_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/job_spec.h"
#include "common/names.h"
#include "common/trainer.h"
#include "service/job.h"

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

// The error a store returns for a write it refuses because this
// coordinator no longer owns the store (see "fenced" above):
// FailedPrecondition with `message` and a payload (kStoreFencedPayload)
// that marks it, so that it is told apart from the ordinary
// FailedPrecondition of a job's state.
absl::Status StoreFencedError(absl::string_view message);
// True for a status made by StoreFencedError (also after a copy or
// absl::Status::Update); false for every other status, OK included.
bool IsStoreFenced(const absl::Status& status);
// The type URL of the payload that marks a fenced error.
inline constexpr absl::string_view kStoreFencedPayload = "type.rpgpe.dev/store-fenced";

// A job's best so far: its result's once it has one (even when that has
// none), else its checkpoint's; null when it has neither.
inline const std::optional<BestIterate>* BestSoFar(const std::optional<TrainingResult>& result,
                                                   const TrainerState* checkpoint) {
  if (result.has_value()) return &result->best;
  if (checkpoint != nullptr) return &checkpoint->best;
  return nullptr;
}
// The same for a stored job's checkpoint and a live job's (shared).
inline const std::optional<BestIterate>* BestSoFar(const std::optional<TrainingResult>& result,
                                                   const std::optional<TrainerState>& checkpoint) {
  return BestSoFar(result, checkpoint.has_value() ? &*checkpoint : nullptr);
}
inline const std::optional<BestIterate>* BestSoFar(
    const std::optional<TrainingResult>& result,
    const std::shared_ptr<const TrainerState>& checkpoint) {
  return BestSoFar(result, checkpoint.get());
}

// What `rpgpe list` shows of a job `from` (a StoredJob or a LiveJob, whose
// fields are named alike; for a LiveJob the caller holds its mu) with
// `iteration` iterations done and `latest` its last record (null before
// the first): that record's mean, `test_return` (the latest test return it
// holds) or, once it succeeded with test episodes, the result's; the best
// so far (BestSoFar); the spec's iterations, environment and method.
template <typename J>
JobSummary SummarizeJob(const J& from, int64_t iteration, const IterationRecord* latest,
                        std::optional<double> test_return) ABSL_NO_THREAD_SAFETY_ANALYSIS {
  JobSummary s;
  s.id = from.id;
  s.name = from.name;
  s.state = from.state;
  s.iteration = iteration;
  s.iterations = from.spec.iterations;
  s.env = from.spec.problem.env.name;
  s.method = MethodName(from.spec.method);
  s.error = from.error;
  if (latest != nullptr) s.mean_return = latest->mean_return;
  s.test_return = test_return;
  if (from.result.has_value() && from.spec.test_episodes > 0) {
    s.test_return = from.result->test_return;
  }
  if (const std::optional<BestIterate>* best = BestSoFar(from.result, from.checkpoint);
      best != nullptr && best->has_value()) {
    s.best_test_return = (*best)->test_return;
    s.best_iteration = (*best)->iteration;
  }
  return s;
}

// SummarizeJob of a stored job, its latest record's test return the one it
// holds.
JobSummary SummarizeStoredJob(const StoredJob& job);

// Besides the errors each method names, any method may return Unavailable
// or DataLoss, and any write the fenced error (see the contract above).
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

  // SUCCEEDED with its result, in one transaction. FailedPrecondition when
  // the job is already in a final state; NotFound for an unknown id.
  virtual absl::Status Finish(const std::string& id, const TrainingResult& result,
                              int64_t now_unix_ms) = 0;

  // NotFound for an unknown id.
  virtual absl::StatusOr<StoredJob> GetJob(const std::string& id) = 0;
  // Every job, in creation order, without history. The latest record
  // carries its vectors when they were recorded.
  virtual absl::StatusOr<std::vector<StoredJob>> ListJobs() = 0;
  // What `rpgpe list` shows of every job, in creation order: equal to
  // SummarizeStoredJob of each of ListJobs, which this default does; a
  // store may read them without decoding the d-sized vectors of the
  // checkpoint, the result and the latest record (SqliteJobStore does), and
  // then still lists a job whose vectors GetJob would find damaged
  // (DataLoss there): a listing checks only what it reads.
  virtual absl::StatusOr<std::vector<JobSummary>> ListJobSummaries();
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

  // OK while what the store writes to is still what it opened; for a file,
  // StoreFencedError naming the path once the file was deleted or replaced
  // under the running coordinator (every later write fails the same way, so
  // nothing is acknowledged into a file nobody will read again). Cheap (a
  // stat): the committer calls it on a timer, every write checks it first.
  virtual absl::Status CheckFile() { return absl::OkStatus(); }
};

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
// schema version; DataLoss when it is not an rpgpe database, or when it
// fails SQLite's integrity check (PRAGMA quick_check, run at every open:
// the message says how to salvage it). One coordinator per file: see
// store_lock.h.
absl::StatusOr<std::unique_ptr<JobStore>> OpenSqliteJobStore(const std::string& path,
                                                             SqliteJobStoreOptions options = {});

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_STORE_H_
