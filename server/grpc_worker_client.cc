#include "server/grpc_worker_client.h"

#include <chrono>

#include "proto/convert.h"
#include "proto/grpc_status.h"

namespace rpgpe {
namespace {

struct CallState {
  grpc::ClientContext context;
  v1::EvaluateBatchRequest request;
  v1::EvaluateBatchResponse response;
};

class GrpcPendingChunk : public PendingChunk {
 public:
  explicit GrpcPendingChunk(std::shared_ptr<CallState> state) : state_(std::move(state)) {}
  void Cancel() override { state_->context.TryCancel(); }

 private:
  std::shared_ptr<CallState> state_;
};

}  // namespace

GrpcWorkerClient::GrpcWorkerClient(TransportOptions transport) : transport_(std::move(transport)) {}

v1::Worker::Stub* GrpcWorkerClient::StubFor(const std::string& address) {
  absl::MutexLock lock(&mu_);
  auto it = stubs_.find(address);
  if (it != stubs_.end()) return it->second.get();
  grpc::ChannelArguments args;
  // Fail fast on a dead worker instead of waiting for the deadline.
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 100);
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 1000);
  args.SetInt(GRPC_ARG_KEEPALIVE_TIME_MS, 2000);
  args.SetInt(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 2000);
  args.SetInt(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  auto stub = v1::Worker::NewStub(ChannelFor(address, transport_, args));
  v1::Worker::Stub* raw = stub.get();
  stubs_[address] = std::move(stub);
  return raw;
}

std::unique_ptr<PendingChunk> GrpcWorkerClient::Send(const WorkerEntry& worker,
                                                     const std::string& job_id,
                                                     const RolloutBatch& chunk, int64_t timeout_ms,
                                                     ChunkDone done) {
  auto state = std::make_shared<CallState>();
  state->request = EvaluateBatchRequestToProto(chunk, job_id);
  state->context.set_deadline(std::chrono::system_clock::now() +
                              std::chrono::milliseconds(timeout_ms));
  state->context.set_wait_for_ready(false);
  StubFor(worker.address)
      ->async()
      ->EvaluateBatch(&state->context, &state->request, &state->response,
                      [state, done = std::move(done)](grpc::Status status) {
                        if (!status.ok()) {
                          done(FromGrpcStatus(status));
                          return;
                        }
                        done(RolloutResultsFromProto(state->response));
                      });
  return std::make_unique<GrpcPendingChunk>(state);
}

}  // namespace rpgpe
