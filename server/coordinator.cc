#include "server/coordinator.h"

#include <spdlog/spdlog.h>

#include <map>

#include "absl/strings/str_cat.h"
#include "server/clock.h"
#include "server/coordinator_service.h"
#include "server/environment_catalog.h"
#include "server/job_store.h"
#include "server/store_lock.h"
#include "server/worker_client.h"
#include "server/worker_hub.h"
#include "service/job.h"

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
  // First: the dispatcher and the jobs observe into it until they are gone.
  IterationPhases phases;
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
  // Last: its callbacks read the parts above.
  metrics::Registry metrics;
  bool shut_down = false;
};

namespace {

// The coordinator's metrics (docs/observability.md lists them).
void RegisterMetrics(metrics::Registry& r, JobManager* jobs, const Dispatcher* dispatcher,
                     const WorkerRegistry* registry) {
  r.AddCallback("rpgpe_jobs", "Jobs in the store, by state.", metrics::Type::kGauge, [jobs] {
    std::map<JobState, int64_t> count;
    for (JobState s : {JobState::kPending, JobState::kWaitingForWorkers, JobState::kRunning,
                       JobState::kSucceeded, JobState::kFailed, JobState::kCancelled}) {
      count[s] = 0;
    }
    absl::StatusOr<std::vector<JobSummary>> list = jobs->ListJobs();
    std::vector<metrics::Sample> out;
    if (!list.ok()) return out;  // no series rather than wrong zeros
    for (const JobSummary& j : *list) ++count[j.state];
    for (const auto& [state, n] : count) {
      out.push_back({{{"state", JobStateName(state)}}, static_cast<double>(n)});
    }
    return out;
  });
  r.Add("rpgpe_iterations_total", "Iterations published, every job's.",
        &jobs->iterations_published());
  r.Add("rpgpe_rollouts_total",
        "Samples of successfully evaluated batches (each once, whatever the attempts): training "
        "samples and test episodes.",
        &dispatcher->rollouts(SampleKind::kTrain), {{"kind", "train"}});
  r.Add("rpgpe_rollouts_total",
        "Samples of successfully evaluated batches (each once, whatever the attempts): training "
        "samples and test episodes.",
        &dispatcher->rollouts(SampleKind::kTest), {{"kind", "test"}});
  r.AddCallback("rpgpe_workers", "Workers with an open session, by whether they get chunks.",
                metrics::Type::kGauge, [registry] {
                  double available = 0, quarantined = 0;
                  for (const WorkerEntry& w : registry->List()) {
                    (w.quarantined ? quarantined : available) += 1;
                  }
                  return std::vector<metrics::Sample>{{{{"state", "available"}}, available},
                                                      {{{"state", "quarantined"}}, quarantined}};
                });
  r.Add("rpgpe_dispatch_seconds",
        "Round trip of an answered attempt (a chunk sent to a worker until its answer).",
        &dispatcher->attempt_seconds());
  r.AddCallback("rpgpe_job_store_condition",
                "1 for the job store's condition (writable, degraded: writes fail for a reason "
                "that may pass, such as a full disk; fenced: this coordinator stepped down), 0 "
                "for the others.",
                metrics::Type::kGauge, [jobs] {
                  const StoreCondition now = jobs->store_health().Get().condition;
                  std::vector<metrics::Sample> out;
                  for (StoreCondition c : {StoreCondition::kWritable, StoreCondition::kDegraded,
                                           StoreCondition::kFenced}) {
                    out.push_back({{{"condition", StoreConditionName(c)}}, c == now ? 1.0 : 0.0});
                  }
                  return out;
                });
  r.Add("rpgpe_store_commit_seconds",
        "Wall time of one commit to the job store (a group commit of every job's iterations).",
        &jobs->commit_seconds());
  const auto stat = [&r, dispatcher](const char* name, const char* help,
                                     int64_t DispatchStats::*field) {
    r.AddCallback(name, help, metrics::Type::kCounter, [dispatcher, field] {
      return std::vector<metrics::Sample>{{{}, static_cast<double>(dispatcher->stats().*field)}};
    });
  };
  stat("rpgpe_dispatch_attempts_total", "Attempts started (first ones, retries, hedges).",
       &DispatchStats::attempts);
  stat("rpgpe_dispatch_retries_total", "Attempts started again after one failed.",
       &DispatchStats::retries);
  stat("rpgpe_dispatch_hedges_total", "Second attempts of straggling chunks.",
       &DispatchStats::hedges);
  stat("rpgpe_dispatch_verifications_total", "Attempts started to verify another worker's answer.",
       &DispatchStats::verifications);
  stat("rpgpe_dispatch_mismatches_total", "Verifications whose answer differed bit for bit.",
       &DispatchStats::mismatches);
  stat("rpgpe_dispatch_blamed_total", "Failed attempts counted against a worker.",
       &DispatchStats::blamed);
  r.AddCallback("rpgpe_quarantines_total", "Worker identities quarantined (or renewed).",
                metrics::Type::kCounter, [registry] {
                  return std::vector<metrics::Sample>{
                      {{}, static_cast<double>(registry->quarantines_total())}};
                });
}

}  // namespace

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
  registry_options.probation_chunks = options.probation_chunks;
  parts->registry = std::make_unique<WorkerRegistry>(clock, registry_options,
                                                     WorkerRegistry::NewIncarnationPrefix());
  parts->worker_client = std::make_unique<ChannelWorkerClient>();
  parts->dispatcher = std::make_unique<Dispatcher>(
      parts->registry.get(), parts->worker_client.get(), clock, options.dispatch);
  Dispatcher* dispatcher = parts->dispatcher.get();
  dispatcher->set_iteration_phases(&parts->phases);
  WorkerHubOptions hub_options;
  hub_options.heartbeat_interval_ms = options.heartbeat_interval_ms;
  hub_options.heartbeat_timeout_ms = options.heartbeat_timeout_ms;
  hub_options.max_message_bytes = options.max_message_bytes;
  parts->hub = std::make_unique<WorkerHub>(parts->registry.get(), clock, hub_options);
  JobManagerOptions job_options = options.jobs;
  job_options.limits.max_message_bytes = options.max_message_bytes;
  job_options.phases = &parts->phases;
  // Jobs are resolved against what the live, trusted workers offer.
  WorkerRegistry* registry = parts->registry.get();
  job_options.environments = [registry](const std::string& name, const std::string& version,
                                        const std::string& fingerprint) {
    return ChooseOffer(*registry->CatalogShared(/*include_quarantined=*/false), name, version,
                       fingerprint);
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
  RegisterMetrics(parts->metrics, parts->jobs.get(), parts->dispatcher.get(),
                  parts->registry.get());
  parts->phases.Register(&parts->metrics);
  return std::unique_ptr<Coordinator>(new Coordinator(std::move(parts)));
}

Coordinator::Coordinator(std::unique_ptr<Parts> parts) : parts_(std::move(parts)) {}

Coordinator::~Coordinator() { Shutdown(); }

std::vector<grpc::Service*> Coordinator::services() {
  return {parts_->service.get(), parts_->hub.get()};
}

StoreHealth& Coordinator::store_health() { return parts_->jobs->store_health(); }
WorkerRegistry& Coordinator::registry() { return *parts_->registry; }
Dispatcher& Coordinator::dispatcher() { return *parts_->dispatcher; }
const metrics::Registry& Coordinator::metrics() const { return parts_->metrics; }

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
