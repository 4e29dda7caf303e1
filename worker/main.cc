// rpgpe-worker: a stateless rollout worker. It dials the coordinator, opens
// a worker session and evaluates the chunks it is sent; it listens on
// nothing (but --health-listen, when given). When the session ends it dials
// again.
//
//   rpgpe-worker --coordinator 127.0.0.1:50051
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstring>
#include <map>
#include <string>

#include "common/environment_fingerprint.h"
#include "common/rollout_backend.h"
#include "common/text.h"
#include "common/version.h"
#include "daemon/daemon.h"
#include "transport/transport.h"
#include "worker/plugin_catalog.h"
#include "worker/plugin_host.h"
#include "worker/plugin_output.h"
#include "worker/plugin_sandbox.h"
#include "worker/worker_flags.h"
#include "worker/worker_session.h"

namespace {

// Each of options.plugins loaded and described by a host of its own
// (worker/plugin_catalog.h), its environment registered in the global
// registry by descriptor and added to *catalog (kept sorted by name), before
// anything else reads the registry (it is then shared read-only between
// threads). Logs the hosts' containment, each refused plugin and each
// loaded one. Returns environment name -> plugin; errors as DescribePlugins.
absl::StatusOr<std::map<std::string, std::string>> AddPluginEnvironments(
    const rpgpe::WorkerOptions& options, const rpgpe::PluginHostConfig& host,
    rpgpe::PluginOutputLog* output, std::vector<rpgpe::EnvironmentInfo>* catalog) {
  if (options.plugins.empty()) return std::map<std::string, std::string>();
  absl::StatusOr<rpgpe::PluginCatalog> plugins = rpgpe::DescribePlugins(
      options.plugins,
      {.host = host, .timeout_ms = options.plugin_load_timeout_ms, .output = output},
      rpgpe::EnvironmentRegistry::Global());
  if (!plugins.ok()) return plugins.status();
  const std::string containment = rpgpe::SanitizeForLog(plugins->containment, 1024);
  if (containment.find("no PID namespace") != std::string::npos) {
    spdlog::warn("plugin hosts: {}", containment);
  } else if (!containment.empty()) {
    spdlog::info("plugin hosts: {}", containment);
  }
  for (const rpgpe::RefusedPlugin& refused : plugins->refused) {
    spdlog::error("plugin {} refused: {}; the worker serves the other environments",
                  rpgpe::SanitizeForLog(refused.path, 1024),
                  rpgpe::SanitizeForLog(refused.reason, 2048));
  }
  std::map<std::string, std::string> plugin_of_env =
      rpgpe::RegisterHostedEnvironments(plugins->accepted, &rpgpe::EnvironmentRegistry::Global());
  for (rpgpe::AcceptedPlugin& plugin : plugins->accepted) {
    spdlog::info("loaded plugin {}: environment {}", rpgpe::SanitizeForLog(plugin.path, 1024),
                 rpgpe::SanitizeForLog(plugin.info.name));
    catalog->push_back(std::move(plugin.info));
  }
  std::sort(catalog->begin(), catalog->end(),
            [](const rpgpe::EnvironmentInfo& a, const rpgpe::EnvironmentInfo& b) {
              return a.name < b.name;
            });
  return plugin_of_env;
}

}  // namespace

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
        if (absl::Status s = rpgpe::ValidateWorkerOptions(options); !s.ok()) return s;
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

  // What this worker offers, each environment with the fingerprint of its
  // probe rollouts (common/environment_fingerprint.h): the built-in ones
  // computed here, the plugins' in their hosts.
  absl::StatusOr<std::vector<rpgpe::EnvironmentInfo>> catalog = rpgpe::FingerprintedCatalog();
  if (!catalog.ok()) return rpgpe::ExitForStartupError(catalog.status());

  // Plugin code runs in plugin hosts only (worker/plugin_sandbox.h).
  rpgpe::PluginOutputLog plugin_output;
  const rpgpe::PluginHostConfig host_config{.memory_limit_mb = options.plugin_memory_limit_mb};
  absl::StatusOr<std::map<std::string, std::string>> plugin_of_env =
      AddPluginEnvironments(options, host_config, &plugin_output, &*catalog);
  if (!plugin_of_env.ok()) return rpgpe::ExitForStartupError(plugin_of_env.status());
  for (const rpgpe::EnvironmentInfo& e : *catalog) {
    spdlog::info("offers {} {} ({})", rpgpe::SanitizeForLog(e.name),
                 rpgpe::SanitizeForLog(e.version), e.fingerprint);
  }
  rpgpe::InProcessBackend in_process(threads);
  // Plugin environments run in plugin hosts, one per rollout thread.
  rpgpe::PluginSandboxBackend backend({.host = host_config,
                                       .plugin_of_env = *std::move(plugin_of_env),
                                       .hosts = threads,
                                       .output = &plugin_output},
                                      &in_process);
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
