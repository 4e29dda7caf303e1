// The dispatcher's seam to rollout workers: start an asynchronous batch
// evaluation on the worker at an address. GrpcWorkerClient is the real one;
// tests use fakes that fail, stall or corrupt results on demand.
#ifndef RPGPE_SERVER_WORKER_CLIENT_H_
#define RPGPE_SERVER_WORKER_CLIENT_H_

#include <grpcpp/grpcpp.h>

#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "absl/status/statusor.h"
#include "common/rollout.h"
#include "common/rollout_backend.h"
#include "proto/transport.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"

namespace rpgpe {

// A call in flight. Cancel() asks for it to end early; the done callback
// still runs exactly once.
class PendingCall {
 public:
  virtual ~PendingCall() = default;
  virtual void Cancel() = 0;
};

using BatchDone = std::function<void(absl::StatusOr<std::vector<RolloutResult>>)>;

class WorkerClient {
 public:
  virtual ~WorkerClient() = default;
  // Starts evaluating `batch` on the worker at `address` with a deadline of
  // `timeout_ms`. `done` runs exactly once, on any thread, with the worker's
  // results (unchecked: the dispatcher validates them) or the call's error.
  // The batch's pointers are only used during this call.
  virtual std::unique_ptr<PendingCall> StartEvaluate(const std::string& address,
                                                     const std::string& job_id,
                                                     const RolloutBatch& batch, int64_t timeout_ms,
                                                     BatchDone done) = 0;
};

// Options for every channel the coordinator opens to workers.
struct ChannelSettings {
  TransportOptions transport;  // TLS, token and message size of the calls to workers
};

class GrpcWorkerClient : public WorkerClient {
 public:
  explicit GrpcWorkerClient(ChannelSettings settings = {});
  std::unique_ptr<PendingCall> StartEvaluate(const std::string& address, const std::string& job_id,
                                             const RolloutBatch& batch, int64_t timeout_ms,
                                             BatchDone done) override;

 private:
  v1::Worker::Stub* StubFor(const std::string& address);

  ChannelSettings settings_;
  std::mutex mu_;
  std::unordered_map<std::string, std::unique_ptr<v1::Worker::Stub>> stubs_;  // GUARDED_BY(mu_)
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_WORKER_CLIENT_H_
