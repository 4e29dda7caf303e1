// rpgpe-worker: a stateless rollout worker. It dials the coordinator, opens
// a worker session and evaluates the chunks it is sent; it listens on
// nothing (but --health-listen, when given). When the session ends it dials
// again.
//
//   rpgpe-worker --coordinator 127.0.0.1:50051
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstring>
#include <map>
#include <string>

#include "common/env_plugin_loader.h"
#include "common/environment_fingerprint.h"
#include "common/rollout_backend.h"
#include "common/version.h"
#include "daemon/daemon.h"
#include "transport/transport.h"
#include "worker/plugin_sandbox.h"
#include "worker/worker_flags.h"
#include "worker/worker_session.h"

int main(int argc, char** argv) {
  // A plugin host (worker/plugin_sandbox.h): this binary re-executed by a
  // worker to run plugin environments in a child process.
  if (argc >= 2 && std::strcmp(argv[1], "--plugin-host") == 0) {
    return rpgpe::PluginHostMain(argc, argv);
  }
  CLI::App app{"rpgpe-worker: stateless rollout worker for rpgpe-coordinator"};
  rpgpe::WorkerOptions options;
  rpgpe::AddWorkerFlags(&app, &options);
  rpgpe::DaemonOptions daemon;
  daemon.name = "worker";
  daemon.has_listen_flag = false;
  rpgpe::AddDaemonFlags(&app, &daemon);
  if (std::optional<int> code = rpgpe::InitDaemon(app, argc, argv, &daemon, [&] {
        return rpgpe::ValidateHostPort("--coordinator", options.coordinator);
      })) {
    return *code;
  }
  if (absl::Status s =
          rpgpe::CheckDialAddress("--coordinator", options.coordinator, daemon.transport);
      !s.ok()) {
    return rpgpe::ExitForStartupError(s);
  }
  const int threads = options.ResolvedThreads();

  // Plugins are loaded before anything reads the registry (it is then
  // shared read-only between threads).
  std::map<std::string, std::string> plugin_of_env;
  if (absl::Status s = rpgpe::LoadEnvironmentPlugins(
          options.plugins, &rpgpe::EnvironmentRegistry::Global(), &plugin_of_env);
      !s.ok()) {
    return rpgpe::ExitForStartupError(s);
  }
  for (const auto& [env, path] : plugin_of_env) {
    spdlog::info("loaded plugin {}: environment {}", path, env);
  }

  // What this worker offers, each environment with the fingerprint of its
  // probe rollouts (common/environment_fingerprint.h).
  absl::StatusOr<std::vector<rpgpe::EnvironmentInfo>> catalog = rpgpe::FingerprintedCatalog();
  if (!catalog.ok()) return rpgpe::ExitForStartupError(catalog.status());
  for (const rpgpe::EnvironmentInfo& e : *catalog) {
    spdlog::info("offers {} {} ({})", e.name, e.version, e.fingerprint);
  }
  rpgpe::InProcessBackend in_process(threads);
  // Plugin environments run in plugin hosts, one per rollout thread.
  rpgpe::PluginSandboxBackend backend(
      {.plugins = options.plugins, .plugin_of_env = plugin_of_env, .hosts = threads}, &in_process);
  rpgpe::WorkerSession session(
      {.coordinator = options.coordinator,
       .hello = {options.name, threads, rpgpe::VersionString(), *std::move(catalog)},
       .transport = daemon.transport},
      &backend);
  rpgpe::metrics::Registry metrics;
  session.RegisterMetrics(&metrics);
  absl::StatusOr<std::unique_ptr<rpgpe::DaemonServers>> servers =
      rpgpe::StartServers(daemon, {}, &metrics);
  if (!servers.ok()) return rpgpe::ExitForStartupError(servers.status());
  spdlog::info("{} with {} rollout threads, dialling coordinator {}", options.name, threads,
               options.coordinator);
  session.Start();
  // On a signal: answer the chunks in flight (5 s at most), then leave.
  return rpgpe::ServeUntilSignal(
      **servers, [&] { session.Stop(std::chrono::seconds(5)); }, std::chrono::seconds(1));
}
