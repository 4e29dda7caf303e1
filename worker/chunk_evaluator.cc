#include "worker/chunk_evaluator.h"

#include "absl/strings/str_cat.h"
#include "common/environment.h"
#include "common/job_spec.h"
#include "common/policy.h"

namespace rpgpe {
namespace {

// d of the chunk's policy, from the environment's descriptor alone (its
// parameters checked against their ranges): a plugin's environment is never
// created in the worker's process. The backend's RolloutRunner::Create
// checks the rest (horizon, discount, what only the factory can refuse).
absl::StatusOr<int> DimensionOf(const RolloutProblem& problem) {
  absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(problem.env.name);
  if (!info.ok()) return info.status();
  if (absl::Status s = ResolveEnvParams(*info, problem.env.params).status(); !s.ok()) return s;
  return PolicyDimension(problem.policy, *info);
}

}  // namespace

absl::StatusOr<std::vector<RolloutResult>> EvaluateChunk(RolloutBackend* backend,
                                                         const OwnedRolloutBatch& chunk,
                                                         const std::atomic<bool>* cancel) {
  if (chunk.dist.dim() > kMaxParameters) {
    return absl::InvalidArgumentError(
        absl::StrCat("eta: at most ", kMaxParameters, " entries, got ", chunk.dist.dim()));
  }
  if (absl::Status s = ValidateDistribution(chunk.dist); !s.ok()) return s;
  absl::StatusOr<int> dim = DimensionOf(chunk.problem);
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
