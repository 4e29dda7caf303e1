// rpgpe-coordinator: owns the jobs, their search distributions and lambda;
// dispatches rollout chunks to registered workers; keeps every completed
// iteration in a SQLite job store.
//
//   rpgpe-coordinator --listen 127.0.0.1:50051 --db rpgpe.db
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <chrono>

#include "net/daemon.h"
#include "net/signals.h"
#include "server/coordinator.h"
#include "server/coordinator_flags.h"

int main(int argc, char** argv) {
  CLI::App app{"rpgpe-coordinator: runs variance-regularized PGPE jobs on rollout workers"};
  rpgpe::DaemonOptions daemon{.name = "coordinator", .listen = "127.0.0.1:50051"};
  rpgpe::CoordinatorOptions options;
  rpgpe::AddDaemonFlags(&app, &daemon);
  rpgpe::AddCoordinatorFlags(&app, &options);
  if (std::optional<int> code = rpgpe::ParseDaemonFlags(app, argc, argv)) return *code;
  if (absl::Status s = options.Validate(); !s.ok()) return rpgpe::ExitForStartupError(s);
  if (absl::Status s = rpgpe::PrepareDaemon(&daemon); !s.ok()) {
    return rpgpe::ExitForStartupError(s);
  }

  absl::StatusOr<std::unique_ptr<rpgpe::Coordinator>> coordinator =
      rpgpe::Coordinator::Create(options, daemon.transport);
  if (!coordinator.ok()) {
    spdlog::critical("cannot start: {}", coordinator.status().ToString());
    return rpgpe::kDaemonExitFailure;
  }
  absl::StatusOr<std::unique_ptr<rpgpe::DaemonServers>> servers =
      rpgpe::StartServers(daemon, (*coordinator)->services());
  if (!servers.ok()) {
    spdlog::critical("{}", servers.status().ToString());
    return rpgpe::kDaemonExitFailure;
  }
  spdlog::info("job store {}", options.db);
  if (absl::Status s = (*coordinator)->Start(); !s.ok()) {
    spdlog::critical("cannot recover jobs: {}", s.ToString());
    return rpgpe::kDaemonExitFailure;
  }

  const int signal_number = rpgpe::WaitForTerminationSignal();
  spdlog::info("signal {} received: shutting down (running jobs resume on restart)", signal_number);
  (*coordinator)->Shutdown();
  (*servers)->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
  spdlog::info("stopped");
  return rpgpe::kDaemonExitOk;
}
