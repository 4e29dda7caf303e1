#include "worker/worker_service.h"

#include <spdlog/spdlog.h>

#include "absl/strings/str_cat.h"
#include "common/job_spec.h"
#include "proto/convert.h"
#include "proto/grpc_status.h"

namespace rpgpe {

absl::StatusOr<std::vector<RolloutResult>> EvaluateBatchRequestOn(
    RolloutBackend* backend, const v1::EvaluateBatchRequest& request) {
  absl::StatusOr<RolloutProblem> problem = RolloutProblemFromProto(request.problem());
  if (!problem.ok()) return problem.status();
  if (request.eta_size() > kMaxParameters) {
    return absl::InvalidArgumentError(
        absl::StrCat("eta: at most ", kMaxParameters, " entries, got ", request.eta_size()));
  }
  SearchDistribution dist{ToVector(request.eta()), ToVector(request.tau())};
  if (absl::Status s = ValidateDistribution(dist); !s.ok()) return s;
  absl::StatusOr<int> dim = ParameterDimension(*problem);
  if (!dim.ok()) return dim.status();
  if (*dim != dist.dim()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "eta: must have d = ", *dim, " entries (the policy's parameters), got ", dist.dim()));
  }
  absl::StatusOr<Sampling> sampling = ParseSampling(request.sampling());
  if (!sampling.ok()) return sampling.status();
  if (request.iteration() < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("iteration: must be >= 0, got ", request.iteration()));
  }
  if (request.begin() < 0 || request.end() < request.begin() ||
      request.end() - request.begin() > kMaxSamples) {
    return absl::InvalidArgumentError(
        absl::StrCat("begin, end: need 0 <= begin <= end and at most ", kMaxSamples,
                     " samples, got [", request.begin(), ", ", request.end(), ")"));
  }
  RolloutBatch batch;
  batch.problem = &*problem;
  batch.dist = &dist;
  batch.sampling = *sampling;
  batch.kind = request.kind() == v1::SAMPLE_KIND_TEST ? SampleKind::kTest : SampleKind::kTrain;
  batch.iteration = request.iteration();
  batch.begin = request.begin();
  batch.end = request.end();
  return backend->Evaluate(batch);
}

grpc::Status WorkerService::EvaluateBatch(grpc::ServerContext*,
                                          const v1::EvaluateBatchRequest* request,
                                          v1::EvaluateBatchResponse* response) {
  absl::StatusOr<std::vector<RolloutResult>> results = EvaluateBatchRequestOn(&backend_, *request);
  if (!results.ok()) {
    spdlog::warn("job {} iteration {} samples [{}, {}): {}", request->job_id(),
                 request->iteration(), request->begin(), request->end(),
                 results.status().ToString());
    return ToGrpcStatus(results.status());
  }
  response->mutable_results()->Reserve(static_cast<int>(results->size()));
  for (const RolloutResult& r : *results) {
    v1::SampleResult* out = response->add_results();
    out->set_ret(r.ret);
    out->set_steps(r.steps);
  }
  ++batches_served_;
  spdlog::debug("job {} iteration {}: served samples [{}, {})", request->job_id(),
                request->iteration(), request->begin(), request->end());
  return grpc::Status::OK;
}

}  // namespace rpgpe
