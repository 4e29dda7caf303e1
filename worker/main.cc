// rpgpe-worker: a stateless rollout worker. It serves EvaluateBatch on
// --listen, registers its address with the coordinator and heartbeats; when
// the coordinator forgets it (restart, or it was dropped) it registers again.
//
//   rpgpe-worker --coordinator 127.0.0.1:50051 --listen 127.0.0.1:0
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <memory>
#include <string>
#include <thread>

#include "net/daemon.h"
#include "net/signals.h"
#include "worker/membership.h"
#include "worker/worker_flags.h"
#include "worker/worker_service.h"

int main(int argc, char** argv) {
  CLI::App app{"rpgpe-worker: stateless rollout worker for rpgpe-coordinator"};
  rpgpe::DaemonOptions daemon{.name = "worker", .listen = "127.0.0.1:0"};
  rpgpe::WorkerOptions options;
  rpgpe::AddDaemonFlags(&app, &daemon);
  rpgpe::AddWorkerFlags(&app, &options);
  if (std::optional<int> code = rpgpe::ParseDaemonFlags(app, argc, argv)) return *code;
  if (absl::Status s = rpgpe::PrepareDaemon(&daemon); !s.ok()) {
    return rpgpe::ExitForStartupError(s);
  }
  const int threads = options.threads > 0
                          ? options.threads
                          : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));

  rpgpe::WorkerService service(threads);
  absl::StatusOr<std::unique_ptr<rpgpe::DaemonServers>> servers =
      rpgpe::StartServers(daemon, {&service});
  if (!servers.ok()) {
    spdlog::critical("{}", servers.status().ToString());
    return rpgpe::kDaemonExitFailure;
  }
  const std::string advertise = options.AdvertiseAddress(daemon.listen, (*servers)->port());
  spdlog::info("{} rollout threads; advertising {} to coordinator {}", threads, advertise,
               options.coordinator);
  auto membership = std::make_unique<rpgpe::Membership>(rpgpe::MembershipOptions{
      .coordinator = options.coordinator,
      .advertise = advertise,
      .name = options.name,
      .threads = threads,
      .transport = daemon.transport,
  });

  const int signal_number = rpgpe::WaitForTerminationSignal();
  spdlog::info("signal {} received: finishing chunks in flight and stopping", signal_number);
  membership.reset();  // stops heartbeating; the coordinator drops us at its timeout
  (*servers)->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
  spdlog::info("stopped after serving {} chunks", service.chunks_served());
  return rpgpe::kDaemonExitOk;
}
