#include "worker/worker_flags.h"

#include <unistd.h>

#include <CLI/CLI.hpp>

#include "absl/strings/str_cat.h"
#include "daemon/daemon.h"
#include "daemon/machine.h"
#include "transport/coordinator_address.h"

namespace rpgpe {

int WorkerOptions::ResolvedThreads() const {
  return threads > 0 ? threads : ReadMachineLimits().cpus();
}

void AddWorkerFlags(CLI::App* app, WorkerOptions* o) {
  o->coordinator = DefaultCoordinatorAddress();
  o->name = absl::StrCat(Hostname(), "-", getpid());
  app->add_option("--coordinator", o->coordinator,
                  "coordinator HOST:PORT to dial (default $RPGPE_COORDINATOR or 127.0.0.1:50051)")
      ->capture_default_str();
  app->add_option("--threads", o->threads,
                  "rollout threads (0: the CPUs this process may use, container limits included)")
      ->capture_default_str()
      ->check(CLI::Range(0, 4096));
  app->add_option("--name", o->name, "name shown by `rpgpe workers` (default: host name and pid)")
      ->capture_default_str();
  app->add_option("--plugin", o->plugins,
                  "environment plugin PATH.so to load (repeatable); its environments run in "
                  "sandboxed child processes")
      ->type_name("PATH")
      ->expected(1)
      ->allow_extra_args(false)
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
  app->add_option("--plugin-load-timeout-ms", o->plugin_load_timeout_ms,
                  "how long a plugin may take to load, describe itself and run its probe "
                  "rollouts (in its own host) before the worker refuses it, in [100, 600000]")
      ->capture_default_str();
  app->add_option("--plugin-memory-limit-mb", o->plugin_memory_limit_mb,
                  "memory limit of each plugin host process in MiB (0: none), in [64, 1048576]")
      ->capture_default_str();
}

absl::Status ValidateWorkerOptions(const WorkerOptions& o) {
  if (o.plugin_load_timeout_ms < 100 || o.plugin_load_timeout_ms > 600'000) {
    return absl::InvalidArgumentError(
        absl::StrCat("--plugin-load-timeout-ms: must be in [100, 600000] (milliseconds), got ",
                     o.plugin_load_timeout_ms));
  }
  if (o.plugin_memory_limit_mb != 0 &&
      (o.plugin_memory_limit_mb < 64 || o.plugin_memory_limit_mb > 1'048'576)) {
    return absl::InvalidArgumentError(
        absl::StrCat("--plugin-memory-limit-mb: must be 0 (no limit) or in [64, 1048576] (MiB), "
                     "got ",
                     o.plugin_memory_limit_mb));
  }
  return absl::OkStatus();
}

}  // namespace rpgpe
