// The rpgpe.v1.Worker service: evaluates batches of samples and keeps no
// job state between calls. Each call names the problem (environment,
// policy, T, gamma, seed), the iteration's distribution and a sample index
// range; the worker regenerates every theta and its rollout noise from
// (seed, iteration, index) and runs the rollouts on a thread pool sized to
// its cores.
#ifndef RPGPE_WORKER_WORKER_SERVICE_H_
#define RPGPE_WORKER_WORKER_SERVICE_H_

#include <atomic>
#include <cstdint>

#include "absl/status/statusor.h"
#include "common/rollout_backend.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"

namespace rpgpe {

// Converts and validates a request: InvalidArgument naming the field.
absl::StatusOr<std::vector<RolloutResult>> EvaluateBatchRequestOn(
    RolloutBackend* backend, const v1::EvaluateBatchRequest& request);

class WorkerService final : public v1::Worker::Service {
 public:
  // threads <= 0: one per hardware thread.
  explicit WorkerService(int threads) : backend_(threads) {}

  grpc::Status EvaluateBatch(grpc::ServerContext* context, const v1::EvaluateBatchRequest* request,
                             v1::EvaluateBatchResponse* response) override;

  int64_t batches_served() const { return batches_served_.load(); }

 private:
  InProcessBackend backend_;
  std::atomic<int64_t> batches_served_{0};
};

}  // namespace rpgpe

#endif  // RPGPE_WORKER_WORKER_SERVICE_H_
