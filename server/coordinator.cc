#include "server/coordinator.h"

#include <spdlog/spdlog.h>

#include "absl/strings/str_cat.h"
#include "server/clock.h"
#include "server/coordinator_service.h"
#include "server/environment_catalog.h"
#include "server/job_store.h"
#include "server/store_lock.h"
#include "server/worker_client.h"
#include "server/worker_hub.h"

namespace rpgpe {

absl::Status CoordinatorOptions::Validate() const {
  if (heartbeat_timeout_ms <= heartbeat_interval_ms) {
    return absl::InvalidArgumentError(absl::StrCat(
        "--heartbeat-timeout-ms (", heartbeat_timeout_ms,
        ") must be greater than --heartbeat-interval-ms (", heartbeat_interval_ms, ")"));
  }
  if (dispatch.verify_fraction < 0.0 || dispatch.verify_fraction > 1.0) {
    return absl::InvalidArgumentError(
        absl::StrCat("--verify-fraction: must be in [0, 1], got ", dispatch.verify_fraction));
  }
  const JobLimits& l = jobs.limits;
  if (l.max_job_bytes > 0 && l.max_total_bytes > 0 && l.max_job_bytes > l.max_total_bytes) {
    return absl::InvalidArgumentError(
        "--max-job-memory: must not exceed --max-total-memory (one job would never run)");
  }
  return absl::OkStatus();
}

// Declared in dependency order: each part is destroyed before what it uses.
struct Coordinator::Parts {
  std::unique_ptr<StoreLock> lock;
  std::unique_ptr<JobStore> store;
  std::unique_ptr<WorkerRegistry> registry;
  std::unique_ptr<ChannelWorkerClient> worker_client;
  std::unique_ptr<Dispatcher> dispatcher;
  // Before the hub: the registry's change listener calls into the jobs,
  // and the hub's sessions change the registry until the hub is gone.
  std::unique_ptr<JobManager> jobs;
  std::unique_ptr<WorkerHub> hub;
  std::unique_ptr<CoordinatorService> service;
  bool shut_down = false;
};

absl::StatusOr<std::unique_ptr<Coordinator>> Coordinator::Create(
    const CoordinatorOptions& options) {
  if (absl::Status s = options.Validate(); !s.ok()) return s;
  auto parts = std::make_unique<Parts>();
  absl::StatusOr<std::unique_ptr<StoreLock>> lock = StoreLock::Acquire(options.db);
  if (!lock.ok()) return lock.status();
  parts->lock = *std::move(lock);
  absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(options.db);
  if (!store.ok()) return store.status();
  parts->store = *std::move(store);
  spdlog::info("job store {}: new job ids j-{}-N", options.db, parts->store->id_prefix());
  Clock* clock = SystemClock::Get();
  WorkerRegistryOptions registry_options;
  registry_options.heartbeat_timeout_ms = options.heartbeat_timeout_ms;
  registry_options.quarantine_after = options.quarantine_after;
  registry_options.quarantine_ms = options.quarantine_ms;
  parts->registry = std::make_unique<WorkerRegistry>(clock, registry_options,
                                                     WorkerRegistry::NewIncarnationPrefix());
  parts->worker_client = std::make_unique<ChannelWorkerClient>();
  parts->dispatcher = std::make_unique<Dispatcher>(
      parts->registry.get(), parts->worker_client.get(), clock, options.dispatch);
  Dispatcher* dispatcher = parts->dispatcher.get();
  WorkerHubOptions hub_options;
  hub_options.heartbeat_interval_ms = options.heartbeat_interval_ms;
  hub_options.heartbeat_timeout_ms = options.heartbeat_timeout_ms;
  hub_options.max_message_bytes = options.max_message_bytes;
  parts->hub = std::make_unique<WorkerHub>(parts->registry.get(), clock, hub_options);
  JobManagerOptions job_options = options.jobs;
  job_options.limits.max_message_bytes = options.max_message_bytes;
  // Jobs are resolved against what the live, trusted workers offer.
  WorkerRegistry* registry = parts->registry.get();
  job_options.environments = [registry](const std::string& name, const std::string& version) {
    return ChooseOffer(registry->Catalog(/*include_quarantined=*/false), name, version);
  };
  parts->jobs = std::make_unique<JobManager>(
      parts->store.get(), NewDispatcherBackendFactory(dispatcher), clock, job_options);
  JobManager* jobs = parts->jobs.get();
  parts->registry->SetChangeListener([dispatcher, jobs] {
    dispatcher->NotifyChange();
    jobs->NotifyEnvironmentsChanged();
  });
  parts->service = std::make_unique<CoordinatorService>(parts->jobs.get(), parts->registry.get(),
                                                        options.max_message_bytes);
  return std::unique_ptr<Coordinator>(new Coordinator(std::move(parts)));
}

Coordinator::Coordinator(std::unique_ptr<Parts> parts) : parts_(std::move(parts)) {}

Coordinator::~Coordinator() { Shutdown(); }

std::vector<grpc::Service*> Coordinator::services() {
  return {parts_->service.get(), parts_->hub.get()};
}

WorkerRegistry& Coordinator::registry() { return *parts_->registry; }
Dispatcher& Coordinator::dispatcher() { return *parts_->dispatcher; }

absl::Status Coordinator::Start() {
  parts_->registry->StartExpiry();
  return parts_->jobs->Recover();
}

void Coordinator::Shutdown() {
  if (parts_->shut_down) return;
  parts_->shut_down = true;
  parts_->service->StopWatches();
  parts_->jobs->Shutdown();
  parts_->hub->Shutdown();
  parts_->registry->StopExpiry();
}

}  // namespace rpgpe
