// rpgpe-worker's own flags (the shared daemon flags are in daemon/daemon.h).
#ifndef RPGPE_WORKER_WORKER_FLAGS_H_
#define RPGPE_WORKER_WORKER_FLAGS_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"

namespace CLI {
class App;
}  // namespace CLI

namespace rpgpe {

struct WorkerOptions {
  std::string coordinator;  // HOST:PORT; default $RPGPE_COORDINATOR or 127.0.0.1:50051
  std::string name;         // shown by `rpgpe workers` (default: host name and pid)
  int threads = 0;          // rollout threads; 0: the CPUs this process may use
  // Environment plugins to load (--plugin, repeatable); their code runs only
  // in sandboxed plugin hosts (worker/plugin_sandbox.h).
  std::vector<std::string> plugins;
  // How long a plugin's host may take to load, describe and fingerprint it
  // before the plugin is refused; in [100, 600000].
  int64_t plugin_load_timeout_ms = 10000;
  // Each plugin host's memory limit; 0 (none) or in [64, 1048576].
  int64_t plugin_memory_limit_mb = 4096;

  // `threads`, or the CPUs this process may use (its affinity and its
  // container's CPU limit: daemon/machine.h).
  int ResolvedThreads() const;
};

// Adds --coordinator, --threads, --name, --plugin, --plugin-load-timeout-ms,
// --plugin-memory-limit-mb, bound to *options (their defaults filled in).
void AddWorkerFlags(CLI::App* app, WorkerOptions* options);

// The checks of the values CLI11 does not check itself: InvalidArgument
// naming the flag and the accepted range.
absl::Status ValidateWorkerOptions(const WorkerOptions& options);

}  // namespace rpgpe

#endif  // RPGPE_WORKER_WORKER_FLAGS_H_
