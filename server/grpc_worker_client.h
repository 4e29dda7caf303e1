// GrpcWorkerClient: the WorkerClient that calls rpgpe.v1.Worker/EvaluateBatch
// on the worker's registered address, one channel per address.
#ifndef RPGPE_SERVER_GRPC_WORKER_CLIENT_H_
#define RPGPE_SERVER_GRPC_WORKER_CLIENT_H_

#include <grpcpp/grpcpp.h>

#include <memory>
#include <string>
#include <unordered_map>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "net/transport.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "server/worker_client.h"

namespace rpgpe {

class GrpcWorkerClient : public WorkerClient {
 public:
  // `transport` (resolved): TLS, token and message size of the calls.
  explicit GrpcWorkerClient(TransportOptions transport = {});
  std::unique_ptr<PendingChunk> Send(const WorkerEntry& worker, const std::string& job_id,
                                     const RolloutBatch& chunk, int64_t timeout_ms,
                                     ChunkDone done) override;

 private:
  v1::Worker::Stub* StubFor(const std::string& address);

  const TransportOptions transport_;
  absl::Mutex mu_;
  std::unordered_map<std::string, std::unique_ptr<v1::Worker::Stub>> stubs_ ABSL_GUARDED_BY(mu_);
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_GRPC_WORKER_CLIENT_H_
