// The rpgpe.v1.Worker service: evaluates chunks of samples and keeps no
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

// Validates a chunk against its problem (InvalidArgument naming the field:
// d, indices, iteration) and evaluates it on `backend`.
absl::StatusOr<std::vector<RolloutResult>> EvaluateChunk(RolloutBackend* backend,
                                                         const OwnedRolloutBatch& chunk);

class WorkerService final : public v1::Worker::Service {
 public:
  // threads <= 0: one per hardware thread.
  explicit WorkerService(int threads) : backend_(threads) {}

  grpc::Status EvaluateBatch(grpc::ServerContext* context, const v1::EvaluateBatchRequest* request,
                             v1::EvaluateBatchResponse* response) override;

  int64_t chunks_served() const { return chunks_served_.load(); }

 private:
  InProcessBackend backend_;
  std::atomic<int64_t> chunks_served_{0};
};

}  // namespace rpgpe

#endif  // RPGPE_WORKER_WORKER_SERVICE_H_
