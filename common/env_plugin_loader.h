// Loading C++ (C ABI) environment plugins: common/include/rpgpe/env_plugin.h.
//
// LoadEnvironmentPlugin dlopens a plugin, checks its ABI version and its
// descriptor, and registers its environment: an EnvironmentInfo built from
// the descriptor and a factory whose Environment wraps one plugin instance.
// The library is never unloaded (descriptors and code stay valid for the
// process's lifetime).
//
// Example:
//   if (absl::Status s = LoadEnvironmentPlugin("./cartpole.so",
//                                              &EnvironmentRegistry::Global());
//       !s.ok()) { ... }
//
// Thread safety: as EnvironmentRegistry::Register (load every plugin before
// the registry is shared between threads). Environments created from a
// plugin follow the header's threading contract: one thread per instance.
#ifndef RPGPE_COMMON_ENV_PLUGIN_LOADER_H_
#define RPGPE_COMMON_ENV_PLUGIN_LOADER_H_

#include <map>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "common/environment.h"

namespace rpgpe {

// The plugin ABI this rpgpe speaks (RPGPE_ENV_PLUGIN_ABI_VERSION).
uint32_t EnvironmentPluginAbiVersion();

// Loads the plugin at `path` and registers its environment in `registry`.
// On success, *env_name (when not null) is the environment's name. Errors,
// each naming `path`:
//   NotFound          the file does not exist;
//   AlreadyExists     `registry` has an environment of that name already (a
//                     built-in one, or another plugin's);
//   InvalidArgument   dlopen fails (its message), the entry point
//                     rpgpe_env_plugin_v1 is missing or returns null, a
//                     function of the table is null, the ABI version
//                     differs (both versions named), or the descriptor is
//                     invalid (ValidateEnvironmentInfo's message).
absl::Status LoadEnvironmentPlugin(const std::string& path, EnvironmentRegistry* registry,
                                   std::string* env_name = nullptr);

// Loads each of `paths` in order (as above, stopping at the first error)
// into `registry`; *plugin_of_env (when not null) maps each loaded
// environment's name to its plugin's path.
absl::Status LoadEnvironmentPlugins(const std::vector<std::string>& paths,
                                    EnvironmentRegistry* registry,
                                    std::map<std::string, std::string>* plugin_of_env = nullptr);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ENV_PLUGIN_LOADER_H_
