// A job the coordinator is running (or about to run): the value the job
// manager's parts share.
//
// JobManager (the lifecycle: submit, cancel, resume, fork), JobScheduler
// (the trainer pool and admission), JobExecutor (binding, training, one
// iteration, finishing), JobCommitter (group commits) and WatchHub
// (watchers) each hold a std::shared_ptr<LiveJob> for every job they work
// on. Its fields are of three kinds:
//   * fixed at creation (id, name, times, a fork's first iteration);
//   * guarded by the job's own `mu` (what status and watchers show, and
//     the records published and not yet committed);
//   * owned by the one thread the scheduler hands the job to (the backend,
//     the trainer and the state it trains from): nobody else touches them
//     while the scheduler says the job is on a thread.
// The scheduler's own per-job facts (phase, slot, memory reserved) live in
// the scheduler, not here.
//
// Lock order: a job's `mu` is taken after JobCommitter's round lock and
// before the scheduler's and the watch hub's locks (job_scheduler.h,
// watch_hub.h); no code holds two jobs' `mu` at once.
#ifndef RPGPE_SERVER_LIVE_JOB_H_
#define RPGPE_SERVER_LIVE_JOB_H_

#include <atomic>
#include <chrono>
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "common/job_spec.h"
#include "common/rollout_backend.h"
#include "common/trainer.h"
#include "server/job_store.h"
#include "service/job.h"

namespace rpgpe {

// Committed records stay in memory (for watchers a little behind) while a
// job's ring holds at most this many bytes.
inline constexpr int64_t kRingBytes = 4 << 20;
// A job waits for the committer when its uncommitted records exceed this.
inline constexpr int64_t kMaxUncommittedBytes = 16 << 20;

struct LiveJob {
  // Fixed at creation.
  std::string id;
  std::string name;
  int64_t created_unix_ms = 0;
  int64_t first_iteration = 0;  // a fork's first iteration (StoredJob)
  std::string forked_from;

  mutable absl::Mutex mu;
  JobSpec spec ABSL_GUARDED_BY(mu);  // bound once, for a job stored unbound
  JobState state ABSL_GUARDED_BY(mu) = JobState::kPending;
  std::string error ABSL_GUARDED_BY(mu);
  // Why it waits while unbound or parked (and until its next iteration
  // after it was parked); a queued job's reason comes from the scheduler.
  std::string reason ABSL_GUARDED_BY(mu);
  int64_t updated_unix_ms ABSL_GUARDED_BY(mu) = 0;
  int64_t memory_bytes ABSL_GUARDED_BY(mu) = 0;  // EstimateJobMemory, once bound
  int64_t published ABSL_GUARDED_BY(mu) = 0;     // iterations ..published-1 published
  int64_t committed ABSL_GUARDED_BY(mu) = 0;     // iterations ..committed-1 in the store
  // The state after the last published iteration (null before the first),
  // never changed once published: a reader copies the pointer under `mu`
  // and reads the state after (LiveJobSnapshot).
  std::shared_ptr<const TrainerState> checkpoint ABSL_GUARDED_BY(mu);
  // Records [ring_first, published), as published (shared, never changed);
  // holds at least every uncommitted record.
  std::deque<std::shared_ptr<const IterationRecord>> ring ABSL_GUARDED_BY(mu);
  int64_t ring_first ABSL_GUARDED_BY(mu) = 0;
  int64_t ring_bytes ABSL_GUARDED_BY(mu) = 0;  // RecordBytes of the ring's records
  std::optional<TrainingResult> result ABSL_GUARDED_BY(mu);
  int64_t state_version ABSL_GUARDED_BY(mu) = 0;      // bumped on every state or reason change
  bool cancel_requested ABSL_GUARDED_BY(mu) = false;  // nothing more is published
  bool park_requested ABSL_GUARDED_BY(mu) = false;    // no workers: park after this try
  bool stopping ABSL_GUARDED_BY(mu) = false;          // the manager shuts down

  // Set by cancel, shutdown and park; the backend polls it
  // (JobRunContext::stop).
  std::atomic<bool> interrupt{false};

  // Owned by the thread the scheduler handed the job to, and while it
  // awaits a batch by the evaluation in flight (job_scheduler.h).
  std::unique_ptr<RolloutBackend> backend;
  std::unique_ptr<Trainer> trainer;
  TrainerState run_state;
  bool started = false;  // backend, trainer and run_state are set up
  // The iteration on its way (from run_state), between its evaluations.
  std::unique_ptr<IterationInProgress> iteration;
  // The outcome of the evaluation it awaited, once delivered, and when.
  std::optional<absl::StatusOr<std::vector<RolloutResult>>> delivered;
  std::chrono::steady_clock::time_point delivered_at;
  double resume_seconds = 0.0;  // the iteration's so far (the resume phase)
  // When its last iteration was published (the schedule phase,
  // iteration_phases.h); unset before the first of this run.
  std::optional<std::chrono::steady_clock::time_point> published_at;
};

// The live form of a stored job (unfinished, or just created): published =
// committed = its iterations done, its latest record in the ring.
std::shared_ptr<LiveJob> NewLiveJob(const StoredJob& stored);

// What ToJob reads of a live job, taken under its lock without copying
// anything d-sized (the state and the latest record are shared and never
// change once published; a job's spec holds d-sized vectors only when
// given initial ones, and a result only once it finished), so that the Job
// is assembled (O(d)) after the lock is released: a status call never holds
// a job's lock for longer than a few pointer and string copies. Its fields
// are named as LiveJob's and StoredJob's.
struct LiveJobSnapshot {
  std::string id, name;
  JobSpec spec;
  JobState state = JobState::kPending;
  int64_t published = 0;
  std::shared_ptr<const TrainerState> checkpoint;
  std::shared_ptr<const IterationRecord> latest;
  std::string error, reason;
  std::optional<TrainingResult> result;
  int64_t created_unix_ms = 0, updated_unix_ms = 0;
  std::string forked_from;
  int64_t first_iteration = 0;
};
LiveJobSnapshot SnapshotOf(const LiveJob& live, std::string reason)
    ABSL_EXCLUSIVE_LOCKS_REQUIRED(live.mu);

// The job as status shows it (the latest record without its d-sized
// vectors; `reason` as given). The one conversion of every form.
Job ToJob(const StoredJob& stored);
Job ToJob(const LiveJobSnapshot& snapshot);
Job ToJob(const LiveJob& live, std::string reason) ABSL_EXCLUSIVE_LOCKS_REQUIRED(live.mu);
// Only what a watch event's summary carries (JobEvent::job_is_summary): id,
// state, iteration, lambda, error, reason and times, each as ToJob has it;
// no spec, distribution, latest record or result, so a watcher's record
// costs O(1) under the job's lock whatever d and N.
Job ToJobSummary(const StoredJob& stored);
Job ToJobSummary(const LiveJob& live, std::string reason) ABSL_EXCLUSIVE_LOCKS_REQUIRED(live.mu);

// What `rpgpe list` shows of a live job: SummarizeJob (job_store.h) of what
// it holds, its test return the latest among the records in its ring;
// O(ring) under the job's lock, no d-sized copy.
JobSummary SummarizeLiveJob(const LiveJob& live) ABSL_EXCLUSIVE_LOCKS_REQUIRED(live.mu);

// The bytes a record holds in memory (an estimate: its doubles plus a
// constant).
int64_t RecordBytes(const IterationRecord& record);
// The record without before, after and direction (RecordFields::kScalars);
// the normalizer (obs_mean, obs_std) stays.
IterationRecord WithoutVectors(const IterationRecord& record);

// Appends a published record to the ring (checkpoint: the state after it,
// made off the lock by the caller: the copy is O(d)).
void PublishRecord(LiveJob* job, IterationRecord record,
                   std::shared_ptr<const TrainerState> checkpoint)
    ABSL_EXCLUSIVE_LOCKS_REQUIRED(job->mu);
// The same, copying `checkpoint` (tests).
void PublishRecord(LiveJob* job, IterationRecord record, const TrainerState& checkpoint)
    ABSL_EXCLUSIVE_LOCKS_REQUIRED(job->mu);
// Drops committed records from the ring's front while it holds more than
// kRingBytes; uncommitted records always stay.
void TrimRing(LiveJob* job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(job->mu);
// Forgets the published records that are not committed (published =
// committed): what a restart would recompute.
void DropUncommitted(LiveJob* job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(job->mu);
// The published records [from, min(to, published)) that the ring holds,
// shared (never changed once published: a reader copies them after
// releasing the lock, O(1) per record under it), stopping at the first one
// it no longer has: none when from < ring_first (those are committed; the
// caller reads them from the store).
std::vector<std::shared_ptr<const IterationRecord>> SharePublished(const LiveJob& job, int64_t from,
                                                                   int64_t to)
    ABSL_EXCLUSIVE_LOCKS_REQUIRED(job.mu);
// Appends copies of `shared` with `fields` (no lock: SharePublished's
// records are immutable).
void AppendRecords(const std::vector<std::shared_ptr<const IterationRecord>>& shared,
                   RecordFields fields, std::vector<IterationRecord>* records);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_LIVE_JOB_H_
