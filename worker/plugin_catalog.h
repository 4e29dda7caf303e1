// What each --plugin offers, learnt without running plugin code in the
// worker (worker/plugin_sandbox.h).
//
// For each plugin, a short-lived describing host (worker/plugin_host.h)
// loads it, calls describe(), runs the fingerprint's probe rollouts
// (common/environment_fingerprint.h) and sends the descriptor and the
// fingerprint back; all plugins at once, each in its own host. A plugin
// whose host crashes (its constructor, describe() or a probe rollout),
// hangs past the timeout, meets its memory limit, or answers what the
// worker cannot use is *refused*, with the reason; the worker then serves
// the other plugins and the built-in environments. The loader's own
// diagnoses (LoadEnvironmentPlugin's NotFound, InvalidArgument,
// AlreadyExists: no such file, not a plugin, a wrong ABI version, an invalid
// descriptor, a built-in's name) and a name two plugins claim stay errors of
// the whole start-up, with the loader's messages: a configuration to fix.
//
// Example:
//   absl::StatusOr<PluginCatalog> catalog = DescribePlugins(
//       paths, {.timeout_ms = 10000, .output = &output}, EnvironmentRegistry::Global());
//   if (!catalog.ok()) return ExitForStartupError(catalog.status());
//   for (const RefusedPlugin& r : catalog->refused) spdlog::error(...);
//   std::map<std::string, std::string> plugin_of_env =
//       RegisterHostedEnvironments(catalog->accepted, &EnvironmentRegistry::Global());
//
// Thread safety: DescribePlugins from one thread (it starts one per plugin).
#ifndef RPGPE_WORKER_PLUGIN_CATALOG_H_
#define RPGPE_WORKER_PLUGIN_CATALOG_H_

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/environment.h"
#include "worker/plugin_launcher.h"
#include "worker/plugin_output.h"

namespace rpgpe {

struct PluginCatalogOptions {
  PluginHostConfig host;
  // Per plugin, from the start of its host to its fingerprint
  // (--plugin-load-timeout-ms).
  int64_t timeout_ms = 10000;
  PluginOutputLog* output = nullptr;  // the hosts' stdout and stderr; required
};

struct AcceptedPlugin {
  std::string path;
  EnvironmentInfo info;  // with its fingerprint
};

struct RefusedPlugin {
  std::string path;
  // What happened, e.g. "its host was killed by signal 11 (SIGSEGV) while
  // loading it (its constructors or describe())".
  std::string reason;
};

struct PluginCatalog {
  std::vector<AcceptedPlugin> accepted;  // in the order of `paths`
  std::vector<RefusedPlugin> refused;
  // How hosts are contained and their memory limited, as the first host
  // that started said ("" when none did).
  std::string containment;
};

// Describes `paths` (see above); `registry` holds the names already taken
// (the built-in environments). Errors, the first in the order of `paths`:
// LoadEnvironmentPlugin's (its code and message, from the host);
// AlreadyExists naming the path for an environment name that `registry` or
// an earlier plugin has; Internal when a host cannot be started.
absl::StatusOr<PluginCatalog> DescribePlugins(const std::vector<std::string>& paths,
                                              const PluginCatalogOptions& options,
                                              const EnvironmentRegistry& registry);

// Registers each accepted plugin's environment in `registry` with its
// descriptor and a factory that refuses to create it in this process
// (FailedPrecondition: its rollouts run in plugin hosts). Returns
// environment name -> plugin path, PluginSandboxOptions::plugin_of_env.
// REQUIRES: before `registry` is shared between threads.
std::map<std::string, std::string> RegisterHostedEnvironments(
    const std::vector<AcceptedPlugin>& accepted, EnvironmentRegistry* registry);

}  // namespace rpgpe

#endif  // RPGPE_WORKER_PLUGIN_CATALOG_H_
