// rpgpe-worker: a stateless rollout worker. It serves EvaluateBatch on
// --listen, registers its address with the coordinator and heartbeats; when
// the coordinator forgets it (restart, or it was dropped) it registers again.
//
//   rpgpe-worker --coordinator 127.0.0.1:50051 --listen 127.0.0.1:0
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <memory>
#include <thread>

#include "net/daemon.h"
#include "worker/membership.h"
#include "worker/worker_flags.h"
#include "worker/worker_service.h"

int main(int argc, char** argv) {
  CLI::App app{"rpgpe-worker: stateless rollout worker for rpgpe-coordinator"};
  rpgpe::WorkerOptions options;
  rpgpe::AddWorkerFlags(&app, &options);
  rpgpe::DaemonOptions daemon{.name = "worker", .listen = "127.0.0.1:0"};
  rpgpe::AddDaemonFlags(&app, &daemon);
  if (std::optional<int> code = rpgpe::InitDaemon(app, argc, argv, &daemon)) return *code;
  const int threads = options.threads > 0
                          ? options.threads
                          : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));

  rpgpe::WorkerService service(threads);
  absl::StatusOr<std::unique_ptr<rpgpe::DaemonServers>> servers =
      rpgpe::StartServers(daemon, {&service});
  if (!servers.ok()) return rpgpe::ExitForStartupError(servers.status());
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
  // On a signal: stop heartbeating (the coordinator drops us at its
  // timeout), then give chunks in flight 5 s to finish.
  return rpgpe::ServeUntilSignal(
      **servers, [&] { membership.reset(); }, std::chrono::seconds(5));
}
