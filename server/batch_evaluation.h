// One Dispatcher::Evaluate call: the chunks of a batch, their attempts on
// workers, and the steps that move them to completion. Run() repeats
//   DrainCompletions   apply the attempts that finished: place answers,
//                      attribute failures, verify, fail the batch when it must
//   AbandonGoneWorkers cancel attempts whose worker left or was quarantined
//   Split              cut the batch into chunks once workers are known
//   SendChunks         start an attempt for every chunk that needs one
//   HedgeStragglers    start a second attempt of chunks far slower than
//                      the median
// and waits for the next completion or registry change in between. Each
// step is public so tests can drive one at a time.
//
// Who is to blame for a failed attempt (docs/reliability.md):
//   * the coordinator (a failure carrying kCoordinatorFailurePayload, e.g. a
//     chunk message over the size limit): the batch fails, nobody is blamed;
//   * the worker, plainly (a malformed answer: the wrong count, a
//     non-finite return, or one outside the ReturnBounds of the job's
//     reward range, common/rollout.h; a result bound to another request): one more consecutive
//     failure of its identity (quarantine after K), and the chunk goes elsewhere;
//   * unknown yet (an error the worker reports, e.g. FailedPrecondition from
//     the environment or ResourceExhausted for a rollout past the job's
//     budget; and a missed deadline, AttemptDeadlineMs, counted as a
//     DeadlineExceeded report): the chunk is tried on another worker; when
//     another worker reproduces the same code and message, or every
//     available worker has reported an error for the chunk (losing a session
//     does not count) and, when that is one worker, no other came within
//     lone_failure_wait_ms, the batch fails with that error and nobody is
//     blamed; when another worker answers it, the failing workers are
//     blamed;
//   * a straggler outrun by its hedge (the hedge answered while the first
//     attempt, started earlier, was still silent): every outruns_per_blame
//     (3) such outruns in a row, its worker is blamed, so a worker that
//     heartbeats but never answers is quarantined after 3 x K hedged chunks
//     (an answer of its accepted resets the count).
//   * a worker whose session ended (it left the registry) is not blamed: its
//     chunks are sent elsewhere.
//
// Probation: an answer from a worker on probation (worker_registry.h) is
// not accepted on its word while another worker can run the chunk: the chunk
// becomes verified (as below). Every verification and decision of a
// verified chunk goes to a worker in good standing when one is eligible;
// agreement credits both workers' probation; a disagreement is decided by
// the majority as below (standing alone outvotes nobody: a patient liar can
// earn it). With no other eligible worker the probationer's answer is
// accepted (nothing could check it).
//
// Verification: a chunk chosen for it (verify_fraction) needs two answers
// from distinct workers that agree bit for bit; it is never accepted on one
// worker's word (with one worker available it waits for a second). When two
// disagree a third worker decides and the one in the minority is
// quarantined; when no third worker comes within lone_failure_wait_ms both
// are asked again, and if they still disagree the batch is held (the
// reason goes to EvaluateOptions::on_held, e.g. the job's status) until a
// third worker comes: one worker beside one honest worker cannot fail a job.
//
// What it runs on arrives by constructor as an EvaluationContext
// (dispatcher.h): the worker slots (worker_slots.h), the worker client, the
// clock, the dispatcher's ledger and options. Dispatcher::Evaluate builds
// one per call; tests build one on a fake WorkerSlots
// (tests/batch_evaluation_test.cc).
//
//   BatchEvaluation evaluation(dispatcher.evaluation_context(), batch, "job-1");
//   absl::StatusOr<std::vector<RolloutResult>> results =
//       evaluation.Run(&cancelled, /*on_waiting=*/nullptr);
//
// Thread safety: one thread at a time drives an evaluation (Run, or Turns
// that do not overlap: the dispatcher runs them on whichever thread
// delivered a completion); the attempts' callbacks (any thread) only append
// to its mailbox.
#ifndef RPGPE_SERVER_BATCH_EVALUATION_H_
#define RPGPE_SERVER_BATCH_EVALUATION_H_

#include <atomic>
#include <chrono>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "common/rollout.h"
#include "common/rollout_backend.h"
#include "server/dispatcher.h"

namespace rpgpe {

class BatchEvaluation {
 public:
  // A worker's successful answer for a chunk.
  struct Answer {
    std::string worker_id;
    std::vector<RolloutResult> results;
    std::string host;           // the answering worker's peer host (PeerHost of its address)
    bool on_probation = false;  // its identity owed verified chunks when it answered
  };
  // An error a worker reported for a chunk (blame not yet decided).
  struct Failure {
    std::string worker_id;
    absl::Status status;
  };
  // A contiguous sub-range of the batch.
  struct Chunk {
    int64_t begin = 0, end = 0;
    bool verify = false;     // needs two agreeing answers from distinct workers
    bool probation = false;  // verified because a worker on probation answered it
    bool done = false;
    int running = 0;  // attempts in flight
    bool hedged = false;
    int64_t started_ms = 0;       // of the oldest running attempt (monotonic)
    int failed_attempts = 0;      // every failed attempt (not abandoned ones)
    int reruns = 0;               // verification rounds asked again of the same workers
    std::vector<Answer> answers;  // answers so far (since the last rerun)
    std::vector<Failure> failures;
    std::set<std::string> tried;  // workers that answered or failed it: avoided while others exist
    std::string last_error;
    std::vector<RolloutResult> results;    // the accepted answer (when done)
    std::vector<std::string> answered_by;  // the workers whose answer was accepted
    int64_t stuck_since_ms = -1;           // when every available worker had answered or failed it
    bool waiting_logged = false;           // "waits for a second worker to verify" was logged
    // The host whose workers alone agreed on it while a worker of another
    // host could verify (not a verification: AcceptAgreement); "" otherwise.
    std::string one_host;
    // Hosts whose workers' agreement an answer of another host contradicted
    // (kept across reruns): their agreement never counts on its own, not
    // even once no other host is remembered.
    std::set<std::string> contradicted_hosts;
  };
  // One send of a chunk to a worker.
  struct Attempt {
    int chunk = 0;
    std::string worker_id;
    std::string worker_name;
    std::string worker_host;  // PeerHost of the worker's address when it was sent
    int64_t started_ms = 0;
    std::unique_ptr<PendingChunk> call;
    bool finished = false;
    bool abandoned = false;  // cancelled by us: its failure is not the worker's fault
    std::chrono::steady_clock::time_point sent_at;  // once handed to the worker client
  };
  // Where a successful Run's time went (iteration_phases.h), by the chunk
  // whose acceptance completed the batch: its attempt's send after Run
  // started (dispatch), its round trip less the worker's own time (wire),
  // the worker's time (worker), and its answer's arrival until Run returned
  // (wake). They add up to Run's wall time. `valid` once Run succeeded with
  // its last chunk completed by an answer (not accepted after a wait on one
  // worker's word: ResolveUnverified).
  struct Timing {
    bool valid = false;
    double dispatch = 0.0, wire = 0.0, worker = 0.0, wake = 0.0;  // seconds
  };

  // `context`'s and `batch`'s pointees must outlive the evaluation.
  // REQUIRES: batch.end > batch.begin.
  BatchEvaluation(EvaluationContext context, const RolloutBatch& batch, std::string job_id,
                  EvaluateOptions options = {});
  ~BatchEvaluation();

  // The whole call (see Dispatcher::Evaluate) on this thread:
  //   Begin(cancelled, on_waiting); while (!Turn()) WaitForEvent(); return Finish();
  absl::StatusOr<std::vector<RolloutResult>> Run(const std::atomic<bool>* cancelled,
                                                 std::function<void(bool)> on_waiting);

  // --- driven by events (the dispatcher's asynchronous evaluations)
  // Before the first Turn: the caller's cancel flag (may be null) and whom
  // to tell that no worker is available (may be empty); `on_mail` (may be
  // empty) runs, on the attempt's thread and with no lock held, after every
  // attempt's completion is mailed: a cue to Turn again.
  void Begin(const std::atomic<bool>* cancelled, std::function<void(bool)> on_waiting,
             std::function<void()> on_mail = nullptr);
  // One pass of the steps below over what happened since the last: the
  // completions mailed, cancellation, workers gone, chunks to send, hedges.
  // True once the evaluation is over (complete, or failed or cancelled)
  // and none of its attempts is still in flight; then call Finish, once.
  // Turns must not overlap (one at a time, on any thread); between turns
  // nothing happens but mail, so a driver turns on every completion, on
  // registry changes and every poll_ms (hedging, deadlines and waits are
  // decided by the clock).
  bool Turn();
  // The outcome, once Turn returned true.
  absl::StatusOr<std::vector<RolloutResult>> Finish();
  // Fails the evaluation with `status` (what a turn that could not go on,
  // e.g. out of memory, ends it with); the next turns cancel its attempts
  // and finish once they have ended.
  void Abort(absl::Status status) { Fail(std::move(status)); }

  // --- the steps
  // Applies every finished attempt; returns how many.
  int DrainCompletions();
  // Cancels (abandons) attempts whose worker is no longer available.
  void AbandonGoneWorkers();
  // Splits the batch into chunks when there are workers and it is not
  // split yet; false while there are none.
  bool Split();
  // Starts an attempt for every chunk that needs one and has none live.
  // False when some chunk found no free worker slot.
  bool SendChunks();
  // Hedges chunks running longer than max(min_hedge_ms, hedge_factor x the
  // median chunk time) on a second worker; returns how many.
  int HedgeStragglers();
  // Cancels every live attempt (failure, cancellation or completion).
  void CancelAll();
  // Waits until an attempt finished, at most poll_ms (Run's wait; the
  // poll sees registry changes).
  void WaitForEvent();

  bool complete() const { return !chunks_.empty() && chunks_done_ == chunks_.size(); }
  const absl::Status& failure() const { return failure_; }
  int running() const { return running_; }
  const std::vector<Chunk>& chunks() const { return chunks_; }
  const std::vector<Attempt>& attempts() const { return attempts_; }
  const Timing& timing() const { return timing_; }

 private:
  struct Completion {
    int attempt = 0;
    absl::StatusOr<ChunkReply> reply;
    std::chrono::steady_clock::time_point received_at;  // when the callback ran
  };
  // The attempt that completed the batch's last chunk so far.
  struct LastAccepted {
    std::chrono::steady_clock::time_point sent_at, received_at;
    int64_t worker_micros = 0;
  };
  struct Mailbox {
    absl::Mutex mu;
    std::deque<Completion> done ABSL_GUARDED_BY(mu);
    std::function<void()> on_mail;  // set by Begin, before any attempt
  };
  void SetWaiting(bool waiting);

  void StartAttempt(int chunk_index, const WorkerEntry& worker, bool hedge);
  // The attempt ended (its completion came, or it never started): it is
  // finished, its slot released and its count taken back; false when it
  // was settled already (its completion is then ignored).
  bool Settle(Attempt& attempt);
  // What a settled attempt's completion says, applied to its chunk.
  void Apply(Completion& completion);
  // `worker_micros`: what the worker says it spent on the chunk (0: unsaid).
  void OnAnswer(Attempt& attempt, std::vector<RolloutResult> results, int64_t worker_micros);
  // The workers a new attempt of the chunk avoids: those that tried it, and
  // for a verification or a decision (a verified chunk with an answer) the
  // probationers while a worker in good standing is eligible.
  std::set<std::string> AvoidFor(const Chunk& chunk) const;
  // Accepts the chunk (a verified one) on the newest pair of distinct
  // workers whose answers agree, unless both are of one host that may not
  // verify itself (OtherHostCouldVerify: then chunk.one_host is set and
  // *only_one_host, if given, true); quarantines the answers that differ
  // from the accepted one. True when it accepted. (batch_verification.cc)
  bool AcceptAgreement(int chunk_index, bool* only_one_host);
  // Whether a worker of another host than `host` that offers the job's
  // environment, and did not report an error for `chunk`, could verify an
  // answer of `host` now or soon (WorkerSlots::OtherHostOffers); false for
  // an unknown host ("").
  bool OtherHostCouldVerify(const Chunk& chunk, const std::string& host) const;
  // Counts a failed attempt of `chunk`: its worker has tried the chunk, and
  // `status` (with the worker's name) becomes the chunk's last error.
  static void CountFailedAttempt(Chunk& chunk, const Attempt& attempt, const absl::Status& status);
  void OnWorkerFault(Attempt& attempt, const absl::Status& status);
  // The attempt got no answer within its deadline: a reported error
  // (DeadlineExceeded, the same message for every worker) for the blame
  // rules: blamed when another worker answers the chunk, the batch fails
  // when a second worker misses it too.
  void OnMissedDeadline(Attempt& attempt);
  void OnReportedError(Attempt& attempt, const absl::Status& status);
  // `winner` answered a hedged chunk: every attempt of it that started
  // before the winner and is still silent is blamed on its worker.
  void BlameOutrunAttempts(const Attempt& winner);
  void Accept(int chunk_index, const Answer& answer, std::vector<std::string> by);
  // For a chunk no eligible worker is left for: decide (fail the batch, or
  // rerun a verification), or return false when it must just wait.
  bool ResolveStuck(int chunk_index);
  // Forgets the workers that said nothing about the chunk itself (they
  // lost their session, missed a deadline or sent a malformed answer), so
  // they may try again; true when there was any.
  bool ReopenSilentWorkers(Chunk& chunk) const;
  // ResolveStuck for a verified chunk with an answer, and for a chunk that
  // workers reported errors for; `now` is when it is decided.
  bool ResolveUnverified(int chunk_index, int64_t now);
  bool ResolveReportedErrors(Chunk& chunk, int64_t now);
  // Holds the batch for chunk `chunk_index` with `reason` (options_.on_held,
  // once per reason); ReleaseHold lifts it when that chunk is accepted.
  void Hold(int chunk_index, std::string reason);
  void ReleaseHold(int chunk_index);
  // A worker's fault: the ledger counts it, the slots hold it against it.
  void Blame(const std::string& worker_id, const std::string& reason);
  bool HasLiveAttempt(int chunk_index) const;
  void Fail(absl::Status status);
  void CancelAttempt(Attempt& attempt);

  const EvaluationContext context_;
  const RolloutBatch batch_;
  const std::string job_id_;
  const EvaluateOptions options_;
  // The returns a legal rollout can have (ReturnBounds of the job's reward
  // range); an answer outside is malformed.
  const ReturnInterval plausible_;
  std::vector<RolloutResult> results_;
  std::vector<Chunk> chunks_;
  std::vector<Attempt> attempts_;
  std::vector<int64_t> durations_ms_;  // of successful attempts
  size_t chunks_done_ = 0;
  int running_ = 0;
  absl::Status failure_;
  int64_t seen_generation_ = -1;
  int held_chunk_ = -1;  // the chunk the batch is held for (-1: none)
  std::optional<LastAccepted> last_accepted_;
  Timing timing_;
  std::string held_reason_;
  // Set by Begin.
  const std::atomic<bool>* cancelled_ = nullptr;
  std::function<void(bool)> on_waiting_;
  bool waiting_ = false;
  std::chrono::steady_clock::time_point started_;
  // Shared with the attempts' callbacks, which may outlive a failed Send.
  std::shared_ptr<Mailbox> mailbox_ = std::make_shared<Mailbox>();
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_BATCH_EVALUATION_H_
