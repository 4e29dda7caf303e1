#include "worker/membership.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <utility>

namespace rpgpe {

Membership::Membership(MembershipOptions options) : options_(std::move(options)) {
  RebuildChannel();
  thread_ = std::thread([this] { Run(); });
}

Membership::~Membership() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
  }
  thread_.join();
}

void Membership::RebuildChannel() {
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 100);
  args.SetInt(GRPC_ARG_MIN_RECONNECT_BACKOFF_MS, 100);
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 1000);
  stub_ = v1::Coordinator::NewStub(ChannelFor(options_.coordinator, options_.transport, args));
}

void Membership::Run() {
  std::string worker_id;
  int64_t interval_ms = options_.retry_interval_ms;
  int failures = 0;
  mu_.Lock();
  while (!stopping_) {
    mu_.Unlock();
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::milliseconds(options_.call_timeout_ms));
    grpc::Status status;
    if (worker_id.empty()) {
      v1::RegisterWorkerRequest request;
      request.set_address(options_.advertise);
      request.set_threads(options_.threads);
      request.set_name(options_.name);
      v1::RegisterWorkerResponse response;
      status = stub_->RegisterWorker(&context, request, &response);
      if (status.ok()) {
        worker_id = response.worker_id();
        interval_ms = std::max<int64_t>(10, response.heartbeat_interval_ms());
        spdlog::info("registered with {} as {} (heartbeat every {} ms)", options_.coordinator,
                     worker_id, interval_ms);
      }
    } else {
      v1::HeartbeatRequest request;
      request.set_worker_id(worker_id);
      request.set_address(options_.advertise);
      v1::HeartbeatResponse response;
      status = stub_->Heartbeat(&context, request, &response);
      if (status.error_code() == grpc::StatusCode::NOT_FOUND) {
        spdlog::warn("coordinator forgot {} ({}); registering again", worker_id,
                     status.error_message());
        worker_id.clear();
        failures = 0;
        mu_.Lock();
        continue;
      }
    }
    if (status.ok()) {
      if (failures > 0) spdlog::info("coordinator {} reachable again", options_.coordinator);
      failures = 0;
    } else {
      if (failures % 10 == 0) {
        spdlog::warn("coordinator {} unreachable ({} failed calls): {}: {}", options_.coordinator,
                     failures + 1, static_cast<int>(status.error_code()), status.error_message());
      }
      ++failures;
      if (failures % kRebuildAfterFailures == 0) RebuildChannel();
    }
    mu_.Lock();
    const int64_t wait_ms = worker_id.empty() ? options_.retry_interval_ms : interval_ms;
    mu_.AwaitWithTimeout(absl::Condition(&stopping_), absl::Milliseconds(wait_ms));
  }
  mu_.Unlock();
}

}  // namespace rpgpe
