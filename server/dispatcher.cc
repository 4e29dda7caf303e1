#include "server/dispatcher.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <limits>

#include "absl/cleanup/cleanup.h"
#include "absl/strings/str_cat.h"
#include "server/batch_evaluation.h"

namespace rpgpe {

// ------------------------------------------------------------ DispatchLedger

int64_t DispatchLedger::ChunkCount(const std::string& job_id, int64_t total,
                                   int64_t workers) const {
  // Enough chunks to balance the load (chunks_per_worker per worker), but
  // when the job's rollouts are cheap, only as many as keep each chunk at
  // least min_chunk_ms of work, so the per-attempt overhead stays small;
  // never fewer than the floor of DispatcherOptions::min_chunks (nor more
  // than one per sample). Each value is capped before its cast: a job's cost
  // per sample is finite but unbounded.
  const int64_t balance = std::max<int64_t>(1, workers * chunks_per_worker_);
  int64_t count = balance;
  if (min_chunk_ms_ > 0) {
    absl::MutexLock lock(&mu_);
    auto it = costs_.find(job_id);
    if (it != costs_.end()) {
      const double work_ms = it->second.work_ms * static_cast<double>(total);
      const auto by_overhead = static_cast<int64_t>(
          std::min(work_ms / static_cast<double>(min_chunk_ms_), static_cast<double>(balance)));
      int64_t spread = std::max(1, min_chunks_);
      if (chunk_cost_us_ > 0) {
        const double balanced = std::ceil(std::sqrt(work_ms * 1000.0 / chunk_cost_us_));
        spread = std::max(spread, static_cast<int64_t>(std::min(balanced, 1e9)));
      }
      const int64_t min_count = std::min({workers, spread, balance});
      count = std::clamp<int64_t>(by_overhead, min_count, balance);
    }
  }
  return std::clamp<int64_t>(count, 1, total);
}

void DispatchLedger::RecordAnswer(const std::string& job_id, int64_t took_ms, int64_t samples,
                                  int64_t worker_micros) {
  if (samples > 0) {
    // Per rollout of an attempt, smoothed: its round trip, and what the
    // worker spent on it (the round trip when it does not say). A worker's
    // word is capped at the round trip it is part of (took_ms is whole
    // milliseconds, so one more): a worker cannot make a job look costlier
    // than its answers took to come back.
    const int64_t round_trip_ms = std::max<int64_t>(took_ms, 0);
    const double per_sample = 1.0 / static_cast<double>(samples);
    const double round_trip = static_cast<double>(round_trip_ms) * per_sample;
    const double reported_ms = std::min(static_cast<double>(worker_micros) * 1e-3,
                                        static_cast<double>(round_trip_ms) + 1.0);
    const double work = worker_micros > 0 ? reported_ms * per_sample : round_trip;
    absl::MutexLock lock(&mu_);
    auto [it, inserted] = costs_.try_emplace(job_id, Costs{round_trip, work});
    if (!inserted) {
      it->second.round_trip_ms = 0.7 * it->second.round_trip_ms + 0.3 * round_trip;
      it->second.work_ms = 0.7 * it->second.work_ms + 0.3 * work;
    }
  }
  attempt_seconds_.Observe(static_cast<double>(took_ms) / 1000.0);
}

void DispatchLedger::ForgetJob(const std::string& job_id) {
  absl::MutexLock lock(&mu_);
  costs_.erase(job_id);
}

int DispatchLedger::CountOutrun(const std::string& worker_id) {
  absl::MutexLock lock(&mu_);
  return ++outruns_[worker_id];
}

void DispatchLedger::ResetOutruns(const std::string& worker_id) {
  absl::MutexLock lock(&mu_);
  outruns_.erase(worker_id);
}

std::optional<double> DispatchLedger::RolloutCostMs(const std::string& job_id) const {
  absl::MutexLock lock(&mu_);
  auto it = costs_.find(job_id);
  if (it == costs_.end()) return std::nullopt;
  return it->second.round_trip_ms;
}

std::optional<double> DispatchLedger::WorkCostMs(const std::string& job_id) const {
  absl::MutexLock lock(&mu_);
  auto it = costs_.find(job_id);
  if (it == costs_.end()) return std::nullopt;
  return it->second.work_ms;
}

int64_t AttemptDeadlineMs(const DispatcherOptions& options, int64_t budget_ms, int64_t samples,
                          int threads) {
  const int64_t parallel = std::max(1, threads);
  const int64_t rounds =
      (samples * std::max(1, options.max_in_flight_per_worker) + parallel - 1) / parallel;
  // Saturates rather than overflows (a budget of 7 days times 10^6 rounds).
  const int64_t limit = std::numeric_limits<int64_t>::max() / 2;
  const int64_t budgets = budget_ms > 0 && rounds > limit / budget_ms ? limit : budget_ms * rounds;
  return std::min(limit, options.deadline_slack_ms + budgets);
}

void DispatchLedger::CountAttempt(bool retry, bool hedge, bool verification) {
  absl::MutexLock lock(&mu_);
  ++stats_.attempts;
  if (retry) ++stats_.retries;
  if (hedge) ++stats_.hedges;
  if (verification) ++stats_.verifications;
}

void DispatchLedger::CountMismatch() {
  absl::MutexLock lock(&mu_);
  ++stats_.mismatches;
}

void DispatchLedger::CountBlame() {
  absl::MutexLock lock(&mu_);
  ++stats_.blamed;
}

DispatchStats DispatchLedger::stats() const {
  absl::MutexLock lock(&mu_);
  return stats_;
}

// ------------------------------------------------------------ Dispatcher

Dispatcher::Dispatcher(WorkerRegistry* registry, WorkerClient* client, Clock* clock,
                       DispatcherOptions options)
    : client_(client),
      clock_(clock),
      options_(options),
      slots_(registry, options.max_in_flight_per_worker),
      ledger_(options) {}

struct Dispatcher::InFlight {
  InFlight(EvaluationContext context, const RolloutBatch& batch, const std::string& job_id,
           const EvaluateOptions& options, EvaluationDone done)
      : evaluation(std::move(context), batch, job_id, options),
        kind(batch.kind),
        done(std::move(done)) {}

  BatchEvaluation evaluation;  // turned by one thread at a time (Drive)
  const SampleKind kind;
  EvaluationDone done;
  absl::Mutex mu;
  bool driving ABSL_GUARDED_BY(mu) = false;  // a thread turns it
  bool again ABSL_GUARDED_BY(mu) = false;    // ... and is to turn it once more
  bool over ABSL_GUARDED_BY(mu) = false;     // finished: nothing turns it again
};

Dispatcher::~Dispatcher() {
  {
    absl::MutexLock lock(&mu_);
    // The ticker keeps turning them (deadlines, cancellation) meanwhile.
    auto drained = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return in_flight_.empty() && finishing_ == 0;
    };
    mu_.Await(absl::Condition(&drained));
    stopping_ = true;
  }
  if (ticker_.joinable()) ticker_.join();
}

EvaluationContext Dispatcher::evaluation_context() {
  return EvaluationContext{&slots_, client_, clock_, &ledger_, options_};
}

absl::StatusOr<std::vector<RolloutResult>> Dispatcher::Evaluate(
    const RolloutBatch& batch, const std::string& job_id, const std::atomic<bool>* cancelled,
    const std::function<void(bool waiting)>& on_waiting, const EvaluateOptions& options) {
  return AwaitEvaluation([&](EvaluationDone done) {
    EvaluateAsync(batch, job_id, cancelled, on_waiting, options, std::move(done));
  });
}

void Dispatcher::EvaluateAsync(const RolloutBatch& batch, const std::string& job_id,
                               const std::atomic<bool>* cancelled,
                               std::function<void(bool waiting)> on_waiting,
                               const EvaluateOptions& options, EvaluationDone done) {
  if (batch.end < batch.begin) {
    done(absl::InvalidArgumentError("batch: end must be >= begin"));
    return;
  }
  if (options.provenance != nullptr) options.provenance->clear();
  if (batch.end == batch.begin) {
    done(std::vector<RolloutResult>());
    return;
  }
  std::shared_ptr<InFlight> flight;
  try {
    flight = std::make_shared<InFlight>(evaluation_context(), batch, job_id, options, done);
  } catch (const std::bad_alloc&) {
    done(absl::ResourceExhaustedError("out of memory while starting a batch's evaluation"));
    return;
  }
  // An attempt's completion turns the evaluation on the thread that
  // delivered it; one delivered after the evaluation finished finds nobody.
  flight->evaluation.Begin(cancelled, std::move(on_waiting),
                           [this, weak = std::weak_ptr<InFlight>(flight)] {
                             if (std::shared_ptr<InFlight> f = weak.lock()) Drive(f);
                           });
  {
    absl::MutexLock lock(&mu_);
    in_flight_.emplace(flight.get(), flight);
    if (!ticker_.joinable()) ticker_ = std::thread([this] { TickerLoop(); });
  }
  Drive(flight);
}

void Dispatcher::Drive(const std::shared_ptr<InFlight>& flight) {
  {
    absl::MutexLock lock(&flight->mu);
    if (flight->over) return;
    if (flight->driving) {
      flight->again = true;
      return;
    }
    flight->driving = true;
  }
  // A turn that cannot go on (out of memory: a chunk's message, a result)
  // fails the evaluation rather than the thread it runs on; the turns after
  // it cancel its attempts and finish it.
  auto turn = [&flight]() {
    try {
      return flight->evaluation.Turn();
    } catch (const std::bad_alloc&) {
      flight->evaluation.Abort(
          absl::ResourceExhaustedError("out of memory while dispatching the batch"));
      return false;
    }
  };
  while (!turn()) {
    absl::MutexLock lock(&flight->mu);
    if (!flight->again) {
      flight->driving = false;
      return;
    }
    flight->again = false;
  }
  {
    absl::MutexLock lock(&flight->mu);
    flight->over = true;
  }
  absl::StatusOr<std::vector<RolloutResult>> results;
  try {
    results = flight->evaluation.Finish();
  } catch (const std::bad_alloc&) {
    results = absl::ResourceExhaustedError("out of memory while finishing the batch");
  }
  if (results.ok()) {
    (flight->kind == SampleKind::kTest ? test_rollouts_ : train_rollouts_)
        .Increment(static_cast<double>(results->size()));
    if (const BatchEvaluation::Timing& t = flight->evaluation.timing();
        phases_ != nullptr && flight->kind == SampleKind::kTrain && t.valid) {
      phases_->Observe(IterationPhase::kDispatch, t.dispatch);
      phases_->Observe(IterationPhase::kWire, t.wire);
      phases_->Observe(IterationPhase::kWorker, t.worker);
      phases_->Observe(IterationPhase::kWake, t.wake);
    }
  }
  EvaluationDone done = std::move(flight->done);
  {
    absl::MutexLock lock(&mu_);
    in_flight_.erase(flight.get());
    ++finishing_;  // `done` may still use the dispatcher (a recheck quarantines)
  }
  // The destructor waits for it: nothing of `this` after, whatever `done` does.
  absl::Cleanup finished = [this] {
    absl::MutexLock lock(&mu_);
    --finishing_;
  };
  done(std::move(results));
}

void Dispatcher::TickerLoop() {
  while (true) {
    std::vector<std::shared_ptr<InFlight>> flights;
    {
      absl::MutexLock lock(&mu_);
      auto woken = [this]()
                       ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stopping_ || change_pending_; };
      mu_.AwaitWithTimeout(absl::Condition(&woken),
                           absl::Milliseconds(std::max<int64_t>(1, options_.poll_ms)));
      if (stopping_) return;
      change_pending_ = false;
      flights.reserve(in_flight_.size());
      for (const auto& [key, flight] : in_flight_) flights.push_back(flight);
    }
    for (const std::shared_ptr<InFlight>& flight : flights) Drive(flight);
  }
}

void Dispatcher::QuarantineWorker(const std::string& worker_id, const std::string& reason) {
  slots_.Quarantine(worker_id, reason);
}

void Dispatcher::NotifyChange() {
  absl::MutexLock lock(&mu_);
  change_pending_ = true;
}

namespace {

// The recheck of `batch` (Recheck) came back `verified`: every worker behind
// a chunk of the earlier answer `suspect` (whose provenance is `before`)
// that differs from it is quarantined.
void QuarantineDisagreeing(Dispatcher* dispatcher, const std::string& job_id,
                           const RolloutBatch& batch, const std::vector<RolloutResult>& suspect,
                           const std::vector<ChunkProvenance>& before,
                           const std::vector<RolloutResult>& verified) {
  if (verified.size() != suspect.size()) return;
  for (const ChunkProvenance& chunk : before) {
    bool same = true;
    for (int64_t i = chunk.begin; i < chunk.end && same; ++i) {
      const size_t k = static_cast<size_t>(i - batch.begin);
      same = k < suspect.size() && suspect[k].ret == verified[k].ret &&
             suspect[k].steps == verified[k].steps && suspect[k].obs.SameAs(verified[k].obs);
    }
    if (same) continue;
    for (const std::string& worker : chunk.worker_ids) {
      dispatcher->QuarantineWorker(
          worker, absl::StrCat("its answer for samples [", chunk.begin, ", ", chunk.end,
                               ") of iteration ", batch.iteration, " of job ", job_id,
                               " differed from two other workers' (it made the step non-finite)"));
    }
  }
}

}  // namespace

EvaluateOptions DispatcherBackend::OptionsFor(bool recheck) {
  EvaluateOptions options;
  options.provenance = &last_provenance_;
  options.environment = &context_.environment;
  options.on_held = context_.on_held;
  if (recheck) {
    options.verify_fraction = 1.0;
    options.accept_unverified_after_ms = dispatcher_->options().lone_failure_wait_ms;
  }
  return options;
}

absl::StatusOr<std::vector<RolloutResult>> DispatcherBackend::Evaluate(const RolloutBatch& batch) {
  return AwaitEvaluation([&](EvaluationDone done) { EvaluateAsync(batch, std::move(done)); });
}

absl::StatusOr<std::vector<RolloutResult>> DispatcherBackend::Recheck(
    const RolloutBatch& batch, const std::vector<RolloutResult>& suspect) {
  return AwaitEvaluation(
      [&](EvaluationDone done) { RecheckAsync(batch, suspect, std::move(done)); });
}

void DispatcherBackend::EvaluateAsync(const RolloutBatch& batch, EvaluationDone done) {
  EvaluateOptions options = OptionsFor(/*recheck=*/false);
  // Who answered what is kept of training batches only: a recheck (of the
  // training batch) compares with them, not with the test episodes that
  // may have run in between.
  if (batch.kind != SampleKind::kTrain) options.provenance = nullptr;
  dispatcher_->EvaluateAsync(batch, context_.job_id, context_.stop, context_.on_waiting, options,
                             std::move(done));
}

void DispatcherBackend::RecheckAsync(const RolloutBatch& batch,
                                     const std::vector<RolloutResult>& suspect,
                                     EvaluationDone done) {
  std::vector<ChunkProvenance> before = last_provenance_;
  dispatcher_->EvaluateAsync(
      batch, context_.job_id, context_.stop, context_.on_waiting, OptionsFor(/*recheck=*/true),
      [dispatcher = dispatcher_, job_id = context_.job_id, batch, &suspect,
       before = std::move(before),
       done = std::move(done)](absl::StatusOr<std::vector<RolloutResult>> verified) {
        if (verified.ok()) {
          try {  // best effort: the verified answer goes back whatever happens here
            QuarantineDisagreeing(dispatcher, job_id, batch, suspect, before, *verified);
          } catch (const std::bad_alloc&) {
          }
        }
        done(std::move(verified));
      });
}

RolloutBackendFactory NewDispatcherBackendFactory(Dispatcher* dispatcher) {
  return [dispatcher](const JobRunContext& context) -> std::unique_ptr<RolloutBackend> {
    return std::make_unique<DispatcherBackend>(dispatcher, context);
  };
}

}  // namespace rpgpe
