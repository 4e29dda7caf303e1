#include "server/worker_client.h"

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

class GrpcPendingCall : public PendingCall {
 public:
  explicit GrpcPendingCall(std::shared_ptr<CallState> state) : state_(std::move(state)) {}
  void Cancel() override { state_->context.TryCancel(); }

 private:
  std::shared_ptr<CallState> state_;
};

}  // namespace

GrpcWorkerClient::GrpcWorkerClient(ChannelSettings settings) : settings_(std::move(settings)) {}

v1::Worker::Stub* GrpcWorkerClient::StubFor(const std::string& address) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = stubs_.find(address);
  if (it != stubs_.end()) return it->second.get();
  grpc::ChannelArguments args;
  // Fail fast on a dead worker instead of waiting for the deadline.
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 100);
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 1000);
  args.SetInt(GRPC_ARG_KEEPALIVE_TIME_MS, 2000);
  args.SetInt(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 2000);
  args.SetInt(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  auto channel = ChannelFor(address, settings_.transport, args);
  auto stub = v1::Worker::NewStub(channel);
  v1::Worker::Stub* raw = stub.get();
  stubs_[address] = std::move(stub);
  return raw;
}

std::unique_ptr<PendingCall> GrpcWorkerClient::StartEvaluate(const std::string& address,
                                                             const std::string& job_id,
                                                             const RolloutBatch& batch,
                                                             int64_t timeout_ms, BatchDone done) {
  auto state = std::make_shared<CallState>();
  v1::EvaluateBatchRequest& req = state->request;
  *req.mutable_problem() = RolloutProblemToProto(*batch.problem);
  FromVector(batch.dist->eta, req.mutable_eta());
  FromVector(batch.dist->tau, req.mutable_tau());
  req.set_sampling(SamplingName(batch.sampling));
  req.set_kind(batch.kind == SampleKind::kTest ? v1::SAMPLE_KIND_TEST : v1::SAMPLE_KIND_TRAIN);
  req.set_iteration(batch.iteration);
  req.set_begin(batch.begin);
  req.set_end(batch.end);
  req.set_job_id(job_id);
  state->context.set_deadline(std::chrono::system_clock::now() +
                              std::chrono::milliseconds(timeout_ms));
  state->context.set_wait_for_ready(false);

  v1::Worker::Stub* stub = StubFor(address);
  stub->async()->EvaluateBatch(&state->context, &state->request, &state->response,
                               [state, done = std::move(done)](grpc::Status status) {
                                 if (!status.ok()) {
                                   done(FromGrpcStatus(status));
                                   return;
                                 }
                                 std::vector<RolloutResult> results;
                                 results.reserve(state->response.results_size());
                                 for (const v1::SampleResult& r : state->response.results()) {
                                   results.push_back(RolloutResult{r.ret(), r.steps()});
                                 }
                                 done(std::move(results));
                               });
  return std::make_unique<GrpcPendingCall>(state);
}

}  // namespace rpgpe
