#include "worker/worker_service.h"

#include <spdlog/spdlog.h>

#include "absl/strings/str_cat.h"
#include "common/job_spec.h"
#include "proto/convert.h"
#include "proto/grpc_status.h"

namespace rpgpe {

absl::StatusOr<std::vector<RolloutResult>> EvaluateChunk(RolloutBackend* backend,
                                                         const OwnedRolloutBatch& chunk) {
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
  return backend->Evaluate(chunk.view());
}

grpc::Status WorkerService::EvaluateBatch(grpc::ServerContext*,
                                          const v1::EvaluateBatchRequest* request,
                                          v1::EvaluateBatchResponse* response) {
  absl::StatusOr<OwnedRolloutBatch> chunk = EvaluateBatchRequestFromProto(*request);
  absl::StatusOr<std::vector<RolloutResult>> results =
      chunk.ok() ? EvaluateChunk(&backend_, *chunk) : chunk.status();
  if (!results.ok()) {
    spdlog::warn("job {} iteration {} samples [{}, {}): {}", request->job_id(),
                 request->iteration(), request->begin(), request->end(),
                 results.status().ToString());
    return ToGrpcStatus(results.status());
  }
  *response = RolloutResultsToProto(*results);
  ++chunks_served_;
  spdlog::debug("job {} iteration {}: served samples [{}, {})", request->job_id(),
                request->iteration(), request->begin(), request->end());
  return grpc::Status::OK;
}

}  // namespace rpgpe
