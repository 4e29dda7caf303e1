#include "server/batch_evaluation.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

namespace rpgpe {
namespace {

// The interval every honest return of `batch` lies in: ReturnBounds of the
// job's bound descriptor (`environment`, may be null or without a reward
// range: then unbounded) over the problem's horizon and discount.
ReturnInterval PlausibleReturns(const EnvironmentInfo* environment, const RolloutBatch& batch) {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  const RolloutProblem* problem = batch.problem;
  if (environment == nullptr || !environment->has_reward_range() || problem == nullptr ||
      problem->horizon < 1 || problem->horizon > kMaxHorizon || !(problem->discount > 0.0) ||
      problem->discount > 1.0) {
    return {.low = -kInf, .high = kInf};
  }
  return ReturnBounds(*environment, problem->horizon, problem->discount);
}

// The dimension of the states a training sample of `batch` counts (obs_norm
// running: the normalizer's, which is the environment's state_dim), or -1
// when its results carry none.
int CountedStateDim(const RolloutBatch& batch) {
  if (batch.problem == nullptr || batch.problem->obs_norm != ObsNorm::kRunning ||
      batch.kind != SampleKind::kTrain || batch.normalizer == nullptr) {
    return -1;
  }
  return batch.normalizer->dim();
}

// Checks a worker's answer for a chunk: one finite result per index, each
// return within `plausible` (a return no legal rollout can have is as
// malformed as a non-finite one: DataLoss, the worker's fault), and, when
// `obs_dim` >= 0, each sample's counted states: one per step, of obs_dim
// entries (none otherwise).
absl::Status CheckResults(const std::vector<RolloutResult>& results,
                          const BatchEvaluation::Chunk& chunk, const ReturnInterval& plausible,
                          int obs_dim) {
  const int64_t expected = chunk.end - chunk.begin;
  if (static_cast<int64_t>(results.size()) != expected) {
    return absl::DataLossError(
        absl::StrCat("returned ", results.size(), " results for ", expected, " samples"));
  }
  for (size_t i = 0; i < results.size(); ++i) {
    if (!std::isfinite(results[i].ret)) {
      return absl::DataLossError(absl::StrCat("returned a non-finite return (", results[i].ret,
                                              ") for sample ", chunk.begin + i));
    }
    if (results[i].ret < plausible.low || results[i].ret > plausible.high) {
      return absl::DataLossError(
          absl::StrCat("returned an implausible return (", results[i].ret, ") for sample ",
                       chunk.begin + i, ": the environment's reward range bounds every return to [",
                       plausible.low, ", ", plausible.high, "]"));
    }
    if (results[i].steps < 0) {
      return absl::DataLossError(absl::StrCat("returned a negative step count (", results[i].steps,
                                              ") for sample ", chunk.begin + i));
    }
    const ObservationSums& obs = results[i].obs;
    if (obs_dim < 0 && obs.count != 0) {
      return absl::DataLossError(absl::StrCat("returned counted states for sample ",
                                              chunk.begin + i, ", which counts none"));
    }
    if (obs_dim >= 0 && (obs.count != results[i].steps || obs.dim() != obs_dim)) {
      return absl::DataLossError(absl::StrCat("returned ", obs.count, " counted states of ",
                                              obs.dim(), " entries for sample ", chunk.begin + i,
                                              " (", results[i].steps, " steps: need one state of ",
                                              obs_dim, " entries per step)"));
    }
  }
  return absl::OkStatus();
}

uint64_t Mix(uint64_t h, uint64_t x) {
  h ^= x + 0x9e3779b97f4a7c15ULL + (h << 6) + (h >> 2);
  h ^= h >> 31;
  h *= 0xbf58476d1ce4e5b9ULL;
  return h ^ (h >> 29);
}

// Whether the chunk at `begin` is verified: a fixed function of the job,
// iteration, kind and range, so a rerun verifies the same chunks.
bool Selected(const std::string& job_id, const RolloutBatch& batch, int64_t begin,
              double fraction) {
  if (fraction <= 0.0) return false;
  if (fraction >= 1.0) return true;
  uint64_t h = 0x243f6a8885a308d3ULL;
  for (char c : job_id) h = Mix(h, static_cast<unsigned char>(c));
  h = Mix(h, static_cast<uint64_t>(batch.iteration));
  h = Mix(h, static_cast<uint64_t>(begin));
  h = Mix(h, static_cast<uint64_t>(batch.kind));
  return static_cast<double>(h >> 11) * 0x1.0p-53 < fraction;
}

bool SameError(const absl::Status& a, const absl::Status& b) {
  return a.code() == b.code() && a.message() == b.message();
}

}  // namespace

BatchEvaluation::BatchEvaluation(EvaluationContext context, const RolloutBatch& batch,
                                 std::string job_id, EvaluateOptions options)
    : context_(std::move(context)),
      batch_(batch),
      job_id_(std::move(job_id)),
      options_(options),
      plausible_(PlausibleReturns(options.environment, batch)),
      results_(batch.end - batch.begin) {}

BatchEvaluation::~BatchEvaluation() = default;

void BatchEvaluation::Blame(const std::string& worker_id, const std::string& reason) {
  context_.ledger->CountBlame();
  context_.slots->Blame(worker_id, job_id_, reason);
}

void BatchEvaluation::WaitForEvent() {
  Mailbox& box = *mailbox_;
  absl::MutexLock lock(&box.mu);
  auto ready = [&box]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(box.mu) { return !box.done.empty(); };
  box.mu.AwaitWithTimeout(absl::Condition(&ready), absl::Milliseconds(context_.options.poll_ms));
}

bool BatchEvaluation::HasLiveAttempt(int chunk_index) const {
  return std::any_of(attempts_.begin(), attempts_.end(), [chunk_index](const Attempt& a) {
    return a.chunk == chunk_index && !a.finished && !a.abandoned;
  });
}

void BatchEvaluation::StartAttempt(int chunk_index, const WorkerEntry& worker, bool hedge) {
  // `worker`'s slot is reserved: an attempt that cannot start (out of
  // memory) gives it back and fails the batch; one whose completion came
  // anyway (Send may answer inline, then throw) is settled once (Settle).
  int attempt_index = -1;
  try {
    attempt_index = static_cast<int>(attempts_.size());
    attempts_.emplace_back();
  } catch (const std::bad_alloc&) {
    context_.slots->Release(worker.id);
    Fail(CoordinatorFailure(
        absl::ResourceExhaustedError("out of memory while sending a chunk of the batch")));
    return;
  }
  Chunk& chunk = chunks_[chunk_index];
  Attempt& attempt = attempts_[attempt_index];
  attempt.chunk = chunk_index;
  attempt.started_ms = context_.clock->MonotonicMs();
  if (chunk.running == 0) chunk.started_ms = attempt.started_ms;
  ++chunk.running;
  ++running_;
  try {
    attempt.worker_id = worker.id;
    attempt.worker_name = worker.name.empty() ? worker.address : worker.name;
    attempt.worker_host = PeerHost(worker.address);
    context_.ledger->CountAttempt(/*retry=*/chunk.failed_attempts > 0 && !hedge, hedge,
                                  /*verification=*/chunk.verify && !chunk.answers.empty());
    RolloutBatch sub = batch_;
    sub.begin = chunk.begin;
    sub.end = chunk.end;
    std::shared_ptr<Mailbox> box = mailbox_;
    const int64_t budget_ms = batch_.problem != nullptr ? batch_.problem->rollout_budget_ms : 0;
    std::unique_ptr<PendingChunk> call = context_.client->Send(
        worker, job_id_, sub,
        AttemptDeadlineMs(context_.options, budget_ms, chunk.end - chunk.begin, worker.threads),
        [box, attempt_index](absl::StatusOr<ChunkReply> reply) {
          const auto received_at = std::chrono::steady_clock::now();
          {
            absl::MutexLock lock(&box->mu);
            box->done.push_back({attempt_index, std::move(reply), received_at});
          }
          if (box->on_mail) box->on_mail();
        });
    attempts_[attempt_index].call = std::move(call);
    attempts_[attempt_index].sent_at = std::chrono::steady_clock::now();
  } catch (const std::bad_alloc&) {
    Attempt& unsent = attempts_[attempt_index];
    if (!unsent.finished) {  // as Settle, with the id its copy may lack
      unsent.finished = true;
      unsent.call.reset();
      context_.slots->Release(worker.id);
      --running_;
      --chunk.running;
    }
    Fail(CoordinatorFailure(
        absl::ResourceExhaustedError("out of memory while sending a chunk of the batch")));
  }
}

bool BatchEvaluation::Settle(Attempt& attempt) {
  if (attempt.finished) return false;  // settled already (an attempt that never started)
  attempt.finished = true;
  attempt.call.reset();
  context_.slots->Release(attempt.worker_id);
  --running_;
  --chunks_[attempt.chunk].running;
  return true;
}

void BatchEvaluation::CancelAttempt(Attempt& attempt) {
  if (attempt.finished || attempt.abandoned) return;
  attempt.abandoned = true;
  if (attempt.call) attempt.call->Cancel();
}

void BatchEvaluation::CancelAll() {
  for (Attempt& attempt : attempts_) CancelAttempt(attempt);
}

void BatchEvaluation::Fail(absl::Status status) {
  if (failure_.ok()) failure_ = std::move(status);
  CancelAll();
}

int BatchEvaluation::DrainCompletions() {
  std::deque<Completion> done;
  {
    absl::MutexLock lock(&mailbox_->mu);
    done.swap(mailbox_->done);
  }
  // In order, each settled then applied (what an answer decides depends on
  // which attempts are still out). One that cannot be applied (out of
  // memory) puts the ones after it back, so that no attempt stays counted
  // for a completion that was dropped.
  for (size_t i = 0; i < done.size(); ++i) {
    try {
      if (Settle(attempts_[done[i].attempt])) Apply(done[i]);
    } catch (...) {
      absl::MutexLock lock(&mailbox_->mu);
      for (size_t k = done.size(); k > i + 1; --k) {
        mailbox_->done.push_front(std::move(done[k - 1]));
      }
      throw;
    }
  }
  return static_cast<int>(done.size());
}

void BatchEvaluation::Apply(Completion& completion) {
  Attempt& attempt = attempts_[completion.attempt];
  Chunk& chunk = chunks_[attempt.chunk];
  if (chunk.done || !failure_.ok()) return;  // a hedge that lost, or we are failing
  if (completion.reply.ok()) {
    absl::Status malformed =
        CheckResults(completion.reply->results, chunk, plausible_, CountedStateDim(batch_));
    if (malformed.ok()) {
      const int64_t worker_micros = completion.reply->worker_micros;
      OnAnswer(attempt, std::move(completion.reply->results), worker_micros);
      if (chunk.done) {
        last_accepted_ = LastAccepted{attempt.sent_at, completion.received_at, worker_micros};
      }
    } else {
      OnWorkerFault(attempt, malformed);
    }
  } else {
    const absl::Status& status = completion.reply.status();
    if (attempt.abandoned) return;  // we cancelled it; SendChunks sends the chunk again
    if (IsCoordinatorFailure(status)) {
      Fail(absl::Status(status.code(),
                        absl::StrCat("samples [", chunk.begin, ", ", chunk.end, ") of iteration ",
                                     batch_.iteration, ": ", status.message())));
      return;
    }
    switch (status.code()) {
      case absl::StatusCode::kUnavailable:  // the session ended: the worker left
      case absl::StatusCode::kCancelled:    // the worker gave up (it is stopping)
        CountFailedAttempt(chunk, attempt, status);
        spdlog::info("job {}: samples [{}, {}) of iteration {} lost on worker {} ({}); resending",
                     job_id_, chunk.begin, chunk.end, batch_.iteration, attempt.worker_id,
                     status.ToString());
        break;
      case absl::StatusCode::kDeadlineExceeded:
        OnMissedDeadline(attempt);
        break;
      case absl::StatusCode::kDataLoss:
        OnWorkerFault(attempt, status);
        break;
      default:
        OnReportedError(attempt, status);
        break;
    }
  }
  if (failure_.ok() && !chunk.done && chunk.failed_attempts >= context_.options.max_attempts) {
    Fail(absl::UnavailableError(absl::StrCat(
        "samples [", chunk.begin, ", ", chunk.end, ") of iteration ", batch_.iteration,
        " failed on ", chunk.failed_attempts, " attempts; last error: ", chunk.last_error)));
  }
}

void BatchEvaluation::CountFailedAttempt(Chunk& chunk, const Attempt& attempt,
                                         const absl::Status& status) {
  ++chunk.failed_attempts;
  chunk.tried.insert(attempt.worker_id);
  chunk.last_error = absl::StrCat(attempt.worker_name, ": ", status.ToString());
}

void BatchEvaluation::OnWorkerFault(Attempt& attempt, const absl::Status& status) {
  Chunk& chunk = chunks_[attempt.chunk];
  CountFailedAttempt(chunk, attempt, status);
  spdlog::warn("job {}: samples [{}, {}) of iteration {}: worker {} {}; resending elsewhere",
               job_id_, chunk.begin, chunk.end, batch_.iteration, attempt.worker_id,
               status.ToString());
  Blame(attempt.worker_id, status.ToString());
}

void BatchEvaluation::OnMissedDeadline(Attempt& attempt) {
  // The same status whichever worker missed it (its deadline depends on its
  // threads), so that a second worker missing it too "reproduces" it.
  const int64_t budget_ms = batch_.problem != nullptr ? batch_.problem->rollout_budget_ms : 0;
  OnReportedError(
      attempt,
      absl::DeadlineExceededError(absl::StrCat(
          "no answer within the attempt's deadline (the rollout budget of ", budget_ms,
          " ms per rollout, plus ", context_.options.deadline_slack_ms,
          " ms): the environment may not return from a step, and the worker did not stop it")));
}

void BatchEvaluation::OnReportedError(Attempt& attempt, const absl::Status& status) {
  Chunk& chunk = chunks_[attempt.chunk];
  CountFailedAttempt(chunk, attempt, status);
  chunk.failures.push_back({attempt.worker_id, status});
  std::vector<std::string> reproduced;
  for (const Failure& f : chunk.failures) {
    if (SameError(f.status, status) &&
        std::find(reproduced.begin(), reproduced.end(), f.worker_id) == reproduced.end()) {
      reproduced.push_back(f.worker_id);
    }
  }
  if (reproduced.size() >= 2) {
    Fail(absl::Status(status.code(),
                      absl::StrCat(status.message(), " (samples [", chunk.begin, ", ", chunk.end,
                                   ") of iteration ", batch_.iteration, "; reproduced on workers ",
                                   absl::StrJoin(reproduced, " and "), ")")));
    return;
  }
  spdlog::info("job {}: samples [{}, {}) of iteration {} failed on worker {} ({}); trying another",
               job_id_, chunk.begin, chunk.end, batch_.iteration, attempt.worker_id,
               status.ToString());
}

void BatchEvaluation::OnAnswer(Attempt& attempt, std::vector<RolloutResult> results,
                               int64_t worker_micros) {
  const int index = attempt.chunk;
  Chunk& chunk = chunks_[index];
  chunk.tried.insert(attempt.worker_id);
  const int64_t took_ms = context_.clock->MonotonicMs() - attempt.started_ms;
  durations_ms_.push_back(took_ms);
  context_.ledger->RecordAnswer(job_id_, took_ms, chunk.end - chunk.begin, worker_micros);
  chunk.answers.push_back({attempt.worker_id, std::move(results), attempt.worker_host,
                           context_.slots->OnProbation(attempt.worker_id)});
  if (!chunk.verify && chunk.answers.back().on_probation &&
      AnyEligibleOutside(*context_.slots, {attempt.worker_id}, options_.environment)) {
    // Not accepted on a probationer's word: a second worker verifies it.
    chunk.verify = true;
    chunk.probation = true;
    spdlog::debug("job {}: samples [{}, {}) of iteration {}: worker {} is on probation; verifying",
                  job_id_, chunk.begin, chunk.end, batch_.iteration, attempt.worker_id);
  }
  if (!chunk.verify) {
    BlameOutrunAttempts(attempt);
    Accept(index, chunk.answers.back(), {attempt.worker_id});
    return;
  }
  bool only_one_host = false;
  if (AcceptAgreement(index, &only_one_host)) return;
  if (only_one_host) {
    spdlog::warn(
        "job {}: samples [{}, {}) of iteration {}: only workers of one host ({}) agree, which "
        "does not verify them while a worker of another host could; asking one",
        job_id_, chunk.begin, chunk.end, batch_.iteration, chunk.one_host);
    return;
  }
  if (chunk.answers.size() >= 2) {
    context_.ledger->CountMismatch();
    spdlog::warn("job {}: workers disagree on samples [{}, {}) of iteration {}; asking another",
                 job_id_, chunk.begin, chunk.end, batch_.iteration);
  }
}

void BatchEvaluation::BlameOutrunAttempts(const Attempt& winner) {
  const Chunk& chunk = chunks_[winner.chunk];
  if (!chunk.hedged) return;
  const int64_t now = context_.clock->MonotonicMs();
  for (const Attempt& other : attempts_) {
    if (other.chunk != winner.chunk || other.finished || other.abandoned ||
        other.worker_id == winner.worker_id || other.started_ms > winner.started_ms) {
      continue;
    }
    // Started first, hedged, and still silent when the hedge answered.
    const int outruns = context_.ledger->CountOutrun(other.worker_id);
    if (outruns % std::max(1, context_.options.outruns_per_blame) != 0) continue;
    Blame(other.worker_id,
          absl::StrCat("no answer for samples [", chunk.begin, ", ", chunk.end, ") of iteration ",
                       batch_.iteration, " after ", now - other.started_ms, " ms; worker ",
                       winner.worker_id, " answered them in ", now - winner.started_ms,
                       " ms (hedged; ", outruns, " outrun in a row)"));
  }
}

void BatchEvaluation::Accept(int chunk_index, const Answer& answer, std::vector<std::string> by) {
  // Apply records the answer that completed the chunk after this; any other
  // acceptance (after a wait, on one worker's word) leaves no timing.
  last_accepted_.reset();
  ReleaseHold(chunk_index);
  Chunk& chunk = chunks_[chunk_index];
  std::copy(answer.results.begin(), answer.results.end(),
            results_.begin() + (chunk.begin - batch_.begin));
  chunk.results = answer.results;
  chunk.answered_by = std::move(by);
  chunk.done = true;
  ++chunks_done_;
  for (const std::string& worker : chunk.answered_by) {
    context_.slots->Credit(worker, chunk.end - chunk.begin);
    context_.ledger->ResetOutruns(worker);
  }
  // Workers that reported an error for a chunk another worker answered are
  // to blame for it.
  for (const Failure& f : chunk.failures) {
    if (std::find(chunk.answered_by.begin(), chunk.answered_by.end(), f.worker_id) !=
        chunk.answered_by.end()) {
      continue;
    }
    Blame(f.worker_id,
          absl::StrCat(f.status.ToString(), " on samples [", chunk.begin, ", ", chunk.end,
                       ") that worker ", chunk.answered_by.front(), " answered"));
  }
  for (Attempt& other : attempts_) {
    if (other.chunk == chunk_index) CancelAttempt(other);
  }
}

bool BatchEvaluation::ReopenSilentWorkers(Chunk& chunk) const {
  auto answered = [&](const std::string& worker_id) {
    return std::any_of(chunk.answers.begin(), chunk.answers.end(),
                       [&](const Answer& a) { return a.worker_id == worker_id; });
  };
  auto reported = [&](const std::string& worker_id) {
    return std::any_of(chunk.failures.begin(), chunk.failures.end(),
                       [&](const Failure& f) { return f.worker_id == worker_id; });
  };
  // Workers silent about the chunk may try it again: the misbehaving ones
  // are being quarantined, max_attempts bounds the rest.
  bool reopened = false;
  for (auto it = chunk.tried.begin(); it != chunk.tried.end();) {
    if (answered(*it) || reported(*it)) {
      ++it;
    } else {
      it = chunk.tried.erase(it);
      reopened = true;
    }
  }
  return reopened;
}

bool BatchEvaluation::ResolveStuck(int chunk_index) {
  Chunk& chunk = chunks_[chunk_index];
  if (context_.slots->Eligible(options_.environment)->empty()) return false;  // wait for workers
  if (ReopenSilentWorkers(chunk) &&
      AnyEligibleOutside(*context_.slots, chunk.tried, options_.environment)) {
    return true;
  }
  // Every available worker has answered the chunk or reported an error for it.
  const int64_t now = context_.clock->MonotonicMs();
  if (chunk.stuck_since_ms < 0) chunk.stuck_since_ms = now;
  if (chunk.verify && !chunk.answers.empty()) return ResolveUnverified(chunk_index, now);
  if (!chunk.failures.empty()) return ResolveReportedErrors(chunk, now);
  return true;
}

void BatchEvaluation::Hold(int chunk_index, std::string reason) {
  if (held_chunk_ == chunk_index && held_reason_ == reason) return;
  held_chunk_ = chunk_index;
  held_reason_ = std::move(reason);
  spdlog::warn("job {}: {}", job_id_, held_reason_);
  if (options_.on_held) options_.on_held(held_reason_);
}

void BatchEvaluation::ReleaseHold(int chunk_index) {
  if (held_chunk_ != chunk_index) return;
  held_chunk_ = -1;
  held_reason_.clear();
  if (options_.on_held) options_.on_held("");
}

bool BatchEvaluation::ResolveReportedErrors(Chunk& chunk, int64_t now) {
  std::set<std::string> reporters;
  for (const Failure& f : chunk.failures) reporters.insert(f.worker_id);
  // One worker's word is not enough to fail a job while the cluster may
  // be in flux (a coordinator restart, say, when the others are still
  // reconnecting): wait a while for another worker to try.
  const int64_t wait_ms = context_.options.lone_failure_wait_ms;
  if (reporters.size() < 2 && now - chunk.stuck_since_ms < wait_ms) return false;
  const Failure& first = chunk.failures.front();
  Fail(absl::Status(
      first.status.code(),
      absl::StrCat(first.status.message(), " (samples [", chunk.begin, ", ", chunk.end,
                   ") of iteration ", batch_.iteration, "; failed on every available worker",
                   reporters.size() < 2
                       ? absl::StrCat(", and no other worker came within ", wait_ms, " ms")
                       : "",
                   ")")));
  return true;
}

void BatchEvaluation::AbandonGoneWorkers() {
  const int64_t generation = context_.slots->generation();
  if (generation == seen_generation_) return;
  seen_generation_ = generation;
  for (Attempt& attempt : attempts_) {
    if (attempt.finished || attempt.abandoned) continue;
    if (!context_.slots->Usable(attempt.worker_id)) CancelAttempt(attempt);
  }
}

bool BatchEvaluation::Split() {
  if (!chunks_.empty()) return true;
  const int64_t workers =
      static_cast<int64_t>(context_.slots->Eligible(options_.environment)->size());
  if (workers == 0) return false;
  const int64_t total = batch_.end - batch_.begin;
  const int64_t count = context_.ledger->ChunkCount(job_id_, total, workers);
  const int64_t size = (total + count - 1) / count;
  const double fraction =
      options_.verify_fraction >= 0 ? options_.verify_fraction : context_.options.verify_fraction;
  for (int64_t b = batch_.begin; b < batch_.end; b += size) {
    Chunk chunk;
    chunk.begin = b;
    chunk.end = std::min(batch_.end, b + size);
    chunk.verify = Selected(job_id_, batch_, b, fraction);
    chunks_.push_back(std::move(chunk));
  }
  return true;
}

bool BatchEvaluation::SendChunks() {
  for (int i = 0; i < static_cast<int>(chunks_.size()); ++i) {
    for (int pass = 0; pass < 2 && failure_.ok(); ++pass) {
      if (chunks_[i].done || HasLiveAttempt(i)) break;
      const std::set<std::string> avoid = AvoidFor(chunks_[i]);
      std::optional<WorkerEntry> worker = context_.slots->Reserve(avoid, options_.environment);
      if (worker.has_value()) {
        StartAttempt(i, *worker, /*hedge=*/false);
        break;
      }
      if (AnyEligibleOutside(*context_.slots, avoid, options_.environment))
        return false;  // all busy: wait
      if (pass == 1 || !ResolveStuck(i)) return false;
    }
    if (!failure_.ok()) return false;
  }
  return true;
}

int BatchEvaluation::HedgeStragglers() {
  const DispatcherOptions& options = context_.options;
  if (!options.hedge) return 0;
  // The typical chunk time: the median of this batch's answers, or before
  // the first one what earlier batches of the job cost (so a worker that
  // never answers holds the first chunks of a batch no longer than later ones).
  double median = 0.0;
  if (!durations_ms_.empty()) {
    std::vector<int64_t> sorted = durations_ms_;
    std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
    median = static_cast<double>(sorted[sorted.size() / 2]);
  } else if (std::optional<double> cost = context_.ledger->RolloutCostMs(job_id_)) {
    const int64_t chunks = std::max<int64_t>(1, static_cast<int64_t>(chunks_.size()));
    median = *cost * static_cast<double>((batch_.end - batch_.begin + chunks - 1) / chunks);
  } else {
    return 0;
  }
  const int64_t threshold =
      std::max<int64_t>(options.min_hedge_ms, static_cast<int64_t>(options.hedge_factor * median));
  const int64_t now = context_.clock->MonotonicMs();
  int hedged = 0;
  for (int i = 0; i < static_cast<int>(chunks_.size()); ++i) {
    Chunk& chunk = chunks_[i];
    if (chunk.done || chunk.hedged || chunk.running != 1) continue;
    if (now - chunk.started_ms < threshold) continue;
    std::set<std::string> avoid = chunk.tried;
    for (const Attempt& a : attempts_) {
      if (a.chunk == i && !a.finished && !a.abandoned) avoid.insert(a.worker_id);
    }
    std::optional<WorkerEntry> worker = context_.slots->Reserve(avoid, options_.environment);
    if (!worker.has_value()) break;
    chunk.hedged = true;
    spdlog::debug("job {}: hedging samples [{}, {}) of iteration {} on worker {}", job_id_,
                  chunk.begin, chunk.end, batch_.iteration, worker->id);
    StartAttempt(i, *worker, /*hedge=*/true);
    ++hedged;
  }
  return hedged;
}

absl::StatusOr<std::vector<RolloutResult>> BatchEvaluation::Run(
    const std::atomic<bool>* cancelled, std::function<void(bool)> on_waiting) {
  Begin(cancelled, std::move(on_waiting));
  while (!Turn()) WaitForEvent();
  return Finish();
}

void BatchEvaluation::Begin(const std::atomic<bool>* cancelled,
                            std::function<void(bool)> on_waiting, std::function<void()> on_mail) {
  started_ = std::chrono::steady_clock::now();
  cancelled_ = cancelled;
  on_waiting_ = std::move(on_waiting);
  mailbox_->on_mail = std::move(on_mail);
}

void BatchEvaluation::SetWaiting(bool waiting) {
  if (waiting == waiting_) return;
  waiting_ = waiting;
  if (on_waiting_) on_waiting_(waiting);
}

bool BatchEvaluation::Turn() {
  DrainCompletions();
  if (failure_.ok() && cancelled_ != nullptr && cancelled_->load()) {
    Fail(absl::CancelledError("job cancelled"));
  }
  if (!failure_.ok() || complete()) {
    CancelAll();
    return running_ == 0;
  }
  AbandonGoneWorkers();
  if (Split() && SendChunks()) HedgeStragglers();
  SetWaiting(running_ == 0 && failure_.ok() &&
             context_.slots->Eligible(options_.environment)->empty());
  return false;
}

absl::StatusOr<std::vector<RolloutResult>> BatchEvaluation::Finish() {
  const auto started = started_;
  SetWaiting(false);
  if (held_chunk_ >= 0) ReleaseHold(held_chunk_);  // failed or cancelled while held
  if (!failure_.ok()) return failure_;
  if (options_.provenance != nullptr) {
    options_.provenance->clear();
    for (const Chunk& chunk : chunks_) {
      options_.provenance->push_back({chunk.begin, chunk.end, chunk.answered_by});
    }
  }
  if (last_accepted_.has_value()) {
    using Seconds = std::chrono::duration<double>;
    const LastAccepted& last = *last_accepted_;
    // An answer may arrive before Send returned (its sent_at): then the
    // round trip counts as 0. The worker's own time (its word, and its
    // clock) is at most the round trip it is part of.
    const auto received_at = std::max(last.received_at, last.sent_at);
    const double round_trip = Seconds(received_at - last.sent_at).count();
    timing_.valid = true;
    timing_.dispatch = Seconds(last.sent_at - started).count();
    timing_.worker = std::min(round_trip, static_cast<double>(last.worker_micros) * 1e-6);
    timing_.wire = round_trip - timing_.worker;
    timing_.wake = Seconds(std::chrono::steady_clock::now() - received_at).count();
  }
  return std::move(results_);
}

}  // namespace rpgpe
