#include "common/rollout_backend.h"

#include <memory>
#include <optional>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"

namespace rpgpe {
namespace {

absl::Status ValidateBatch(const RolloutBatch& batch) {
  if (batch.problem == nullptr) return absl::InvalidArgumentError("batch.problem: must be set");
  if (batch.dist == nullptr) return absl::InvalidArgumentError("batch.dist: must be set");
  if (batch.iteration < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("batch.iteration: must be >= 0, got ", batch.iteration));
  }
  if (batch.begin < 0 || batch.end < batch.begin) {
    return absl::InvalidArgumentError(
        absl::StrCat("batch: need 0 <= begin <= end, got [", batch.begin, ", ", batch.end, ")"));
  }
  return ValidateDistribution(*batch.dist);
}

}  // namespace

absl::StatusOr<std::vector<RolloutResult>> AwaitEvaluation(
    const std::function<void(EvaluationDone)>& start) {
  struct Outcome {
    absl::Mutex mu;
    std::optional<absl::StatusOr<std::vector<RolloutResult>>> value ABSL_GUARDED_BY(mu);
  };
  auto outcome = std::make_shared<Outcome>();
  start([outcome](absl::StatusOr<std::vector<RolloutResult>> result) {
    absl::MutexLock lock(&outcome->mu);
    outcome->value = std::move(result);
  });
  absl::MutexLock lock(&outcome->mu);
  auto arrived = [&outcome]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(outcome->mu) {
    return outcome->value.has_value();
  };
  outcome->mu.Await(absl::Condition(&arrived));
  return *std::move(outcome->value);
}

InProcessBackend::InProcessBackend(int threads) : pool_(threads) {}

absl::StatusOr<std::vector<RolloutResult>> InProcessBackend::Evaluate(const RolloutBatch& batch) {
  if (absl::Status status = ValidateBatch(batch); !status.ok()) return status;
  std::vector<RolloutResult> results(batch.end - batch.begin);

  // The failure with the lowest sample index, so that the error does not
  // depend on the number of threads or on scheduling.
  struct Failure {
    absl::Mutex mu;
    int64_t index ABSL_GUARDED_BY(mu);  // batch.end: none
    absl::Status status ABSL_GUARDED_BY(mu);
  } failure;
  {
    absl::MutexLock lock(&failure.mu);
    failure.index = batch.end;
  }
  const auto record_failure = [&failure](int64_t index, absl::Status status) {
    absl::MutexLock lock(&failure.mu);
    if (index < failure.index) {
      failure.index = index;
      failure.status = std::move(status);
    }
  };

  pool_.ParallelFor(batch.begin, batch.end, [&](int64_t lo, int64_t hi) {
    absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(*batch.problem);
    if (!runner.ok()) {
      record_failure(lo, runner.status());
      return;
    }
    for (int64_t i = lo; i < hi; ++i) {
      if (batch.cancel != nullptr && batch.cancel->load(std::memory_order_relaxed)) {
        record_failure(i, absl::CancelledError("evaluation cancelled"));
        return;
      }
      absl::StatusOr<RolloutResult> result = (*runner)->EvaluateSample(
          *batch.dist, batch.sampling, batch.kind, batch.iteration, i, batch.normalizer);
      if (!result.ok()) {
        record_failure(i, result.status());
        return;  // later indices of this chunk cannot be the lowest failure
      }
      results[i - batch.begin] = *std::move(result);
    }
  });

  absl::MutexLock lock(&failure.mu);
  if (!failure.status.ok()) return failure.status;
  return results;
}

}  // namespace rpgpe
