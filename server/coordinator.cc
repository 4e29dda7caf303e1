#include "server/coordinator.h"

#include "absl/strings/str_cat.h"
#include "server/clock.h"
#include "server/coordinator_service.h"
#include "server/grpc_worker_client.h"
#include "server/job_store.h"
#include "server/worker_registry.h"

namespace rpgpe {

absl::Status CoordinatorOptions::Validate() const {
  if (heartbeat_timeout_ms <= heartbeat_interval_ms) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--heartbeat-timeout-ms (", heartbeat_timeout_ms,
        ") must be greater than --heartbeat-interval-ms (", heartbeat_interval_ms, ")"));
  }
  return absl::OkStatus();
}

// Declared in dependency order: each part is destroyed before what it uses.
struct Coordinator::Parts {
  std::unique_ptr<JobStore> store;
  std::unique_ptr<WorkerRegistry> registry;
  std::unique_ptr<GrpcWorkerClient> worker_client;
  std::unique_ptr<Dispatcher> dispatcher;
  std::unique_ptr<JobManager> jobs;
  std::unique_ptr<CoordinatorService> service;
  bool shut_down = false;
};

absl::StatusOr<std::unique_ptr<Coordinator>> Coordinator::Create(
    const CoordinatorOptions& options, const TransportOptions& transport) {
  if (absl::Status s = options.Validate(); !s.ok()) return s;
  auto parts = std::make_unique<Parts>();
  absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(options.db);
  if (!store.ok()) return store.status();
  parts->store = *std::move(store);
  Clock* clock = SystemClock::Get();
  parts->registry = std::make_unique<WorkerRegistry>(clock, options.heartbeat_timeout_ms,
                                                     WorkerRegistry::NewIncarnationPrefix());
  parts->worker_client = std::make_unique<GrpcWorkerClient>(transport);
  parts->dispatcher = std::make_unique<Dispatcher>(
      parts->registry.get(), parts->worker_client.get(), clock, options.dispatch);
  Dispatcher* dispatcher = parts->dispatcher.get();
  parts->registry->SetChangeListener([dispatcher] { dispatcher->NotifyChange(); });
  parts->jobs = std::make_unique<JobManager>(
      parts->store.get(), NewDispatcherBackendFactory(dispatcher), clock, options.jobs);
  parts->service = std::make_unique<CoordinatorService>(parts->jobs.get(), parts->registry.get(),
                                                        options.heartbeat_interval_ms);
  return std::unique_ptr<Coordinator>(new Coordinator(std::move(parts)));
}

Coordinator::Coordinator(std::unique_ptr<Parts> parts) : parts_(std::move(parts)) {}

Coordinator::~Coordinator() { Shutdown(); }

std::vector<grpc::Service*> Coordinator::services() { return {parts_->service.get()}; }

absl::Status Coordinator::Start() {
  parts_->registry->StartExpiry();
  return parts_->jobs->Recover();
}

void Coordinator::Shutdown() {
  if (parts_->shut_down) return;
  parts_->shut_down = true;
  parts_->service->StopWatches();
  parts_->jobs->Shutdown();
  parts_->registry->StopExpiry();
}

}  // namespace rpgpe
