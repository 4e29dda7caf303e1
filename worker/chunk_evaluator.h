// What a worker does with one chunk: check it against its problem and run
// its rollouts. Keeps no state between chunks.
#ifndef RPGPE_WORKER_CHUNK_EVALUATOR_H_
#define RPGPE_WORKER_CHUNK_EVALUATOR_H_

#include <vector>

#include "absl/status/statusor.h"
#include "common/rollout_backend.h"

namespace rpgpe {

// Validates `chunk` (InvalidArgument naming the field: the environment's
// name and parameters, eta/tau against the policy's d, the iteration and
// the index range; d from the environment's descriptor, without creating
// the environment) and evaluates it on `backend` (whose RolloutRunner checks
// the rest of the problem), stopping before the next rollout once
// `chunk.view().cancel` (here `cancel`) becomes true (Cancelled).
absl::StatusOr<std::vector<RolloutResult>> EvaluateChunk(RolloutBackend* backend,
                                                         const OwnedRolloutBatch& chunk,
                                                         const std::atomic<bool>* cancel);

}  // namespace rpgpe

#endif  // RPGPE_WORKER_CHUNK_EVALUATOR_H_
