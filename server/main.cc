// rpgpe-coordinator: owns the jobs, their search distributions and lambda;
// dispatches rollout chunks to registered workers; keeps every completed
// iteration in a SQLite job store.
//
//   rpgpe-coordinator --listen 127.0.0.1:50051 --db rpgpe.db
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <chrono>

#include "daemon/daemon.h"
#include "server/coordinator.h"
#include "server/coordinator_flags.h"

int main(int argc, char** argv) {
  CLI::App app{"rpgpe-coordinator: runs variance-regularized PGPE jobs on rollout workers"};
  rpgpe::DaemonOptions daemon;
  daemon.name = "coordinator";
  daemon.listen = "127.0.0.1:50051";
  rpgpe::CoordinatorOptions options;
  rpgpe::AddDaemonFlags(&app, &daemon);
  rpgpe::AddCoordinatorFlags(&app, &options);
  if (std::optional<int> code = rpgpe::InitDaemon(app, argc, argv, &daemon, [&] {
        return rpgpe::FinishCoordinatorOptions(daemon, &options);
      })) {
    return *code;
  }

  absl::StatusOr<std::unique_ptr<rpgpe::Coordinator>> coordinator =
      rpgpe::Coordinator::Create(options);
  if (!coordinator.ok()) return rpgpe::ExitForStartupError(coordinator.status());
  absl::StatusOr<std::unique_ptr<rpgpe::DaemonServers>> servers =
      rpgpe::StartServers(daemon, (*coordinator)->services(), &(*coordinator)->metrics());
  if (!servers.ok()) return rpgpe::ExitForStartupError(servers.status());
  // Health (server/coordinator.h): a coordinator that stepped down is not
  // serving; one whose store cannot take writes serves reads, and says so
  // under rpgpe.v1.JobStore.
  rpgpe::DaemonServers* daemon_servers = servers->get();
  (*coordinator)->store_health().SetListener([daemon_servers](const rpgpe::StoreHealthView& v) {
    const bool fenced = v.condition == rpgpe::StoreCondition::kFenced;
    daemon_servers->SetServingStatus("", !fenced);
    daemon_servers->SetServingStatus("rpgpe.v1.Coordinator", !fenced);
    daemon_servers->SetServingStatus("rpgpe.v1.JobStore",
                                     v.condition == rpgpe::StoreCondition::kWritable);
  });
  spdlog::info("job store {}; memory for jobs: {} MiB in all, {} MiB per job", options.db,
               options.jobs.limits.max_total_bytes >> 20, options.jobs.limits.max_job_bytes >> 20);
  // Resumes every unfinished job (they keep their state across restarts).
  if (absl::Status s = (*coordinator)->Start(); !s.ok()) return rpgpe::ExitForStartupError(s);
  const int code = rpgpe::ServeUntilSignal(
      **servers, [&] { (*coordinator)->Shutdown(); }, std::chrono::seconds(2));
  (*coordinator)->store_health().SetListener(nullptr);  // before the servers go
  return code;
}
