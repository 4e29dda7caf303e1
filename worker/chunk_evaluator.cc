#include "worker/chunk_evaluator.h"

#include "absl/strings/str_cat.h"
#include "common/job_spec.h"
#include "common/policy.h"

namespace rpgpe {

absl::StatusOr<std::vector<RolloutResult>> EvaluateChunk(RolloutBackend* backend,
                                                         const OwnedRolloutBatch& chunk,
                                                         const std::atomic<bool>* cancel) {
  if (chunk.dist.dim() > kMaxParameters) {
    return absl::InvalidArgumentError(
        absl::StrCat("eta: at most ", kMaxParameters, " entries, got ", chunk.dist.dim()));
  }
  if (absl::Status s = ValidateDistribution(chunk.dist); !s.ok()) return s;
  absl::StatusOr<int> dim = ParameterDimension(chunk.problem);
  if (!dim.ok()) return dim.status();
  if (*dim != chunk.dist.dim()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "eta: must have d = ", *dim, " entries (the policy's parameters), got ", chunk.dist.dim()));
  }
  if (chunk.iteration < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("iteration: must be >= 0, got ", chunk.iteration));
  }
  if (chunk.begin < 0 || chunk.end < chunk.begin || chunk.end - chunk.begin > kMaxSamples) {
    return absl::InvalidArgumentError(
        absl::StrCat("begin, end: need 0 <= begin <= end and at most ", kMaxSamples,
                     " samples, got [", chunk.begin, ", ", chunk.end, ")"));
  }
  RolloutBatch batch = chunk.view();
  batch.cancel = cancel;
  return backend->Evaluate(batch);
}

}  // namespace rpgpe
