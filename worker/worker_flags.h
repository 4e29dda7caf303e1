// rpgpe-worker's own flags (the shared daemon flags are in daemon/daemon.h).
#ifndef RPGPE_WORKER_WORKER_FLAGS_H_
#define RPGPE_WORKER_WORKER_FLAGS_H_

#include <string>
#include <vector>

namespace CLI {
class App;
}  // namespace CLI

namespace rpgpe {

struct WorkerOptions {
  std::string coordinator;  // HOST:PORT; default $RPGPE_COORDINATOR or 127.0.0.1:50051
  std::string name;         // shown by `rpgpe workers` (default: host name and pid)
  int threads = 0;          // rollout threads; 0: the CPUs this process may use
  // Environment plugins to load (--plugin, repeatable); their chunks run in
  // sandboxed plugin hosts (worker/plugin_sandbox.h).
  std::vector<std::string> plugins;

  // `threads`, or the CPUs this process may use (its affinity and its
  // container's CPU limit: daemon/machine.h).
  int ResolvedThreads() const;
};

// Adds --coordinator, --threads, --name, --plugin, bound to *options (their defaults
// filled in).
void AddWorkerFlags(CLI::App* app, WorkerOptions* options);

}  // namespace rpgpe

#endif  // RPGPE_WORKER_WORKER_FLAGS_H_
