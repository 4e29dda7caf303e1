// rpgpe-worker's own flags (the shared daemon flags are in net/daemon.h).
#ifndef RPGPE_WORKER_WORKER_FLAGS_H_
#define RPGPE_WORKER_WORKER_FLAGS_H_

#include <string>

namespace CLI {
class App;
}  // namespace CLI

namespace rpgpe {

struct WorkerOptions {
  std::string coordinator;  // HOST:PORT; default $RPGPE_COORDINATOR or 127.0.0.1:50051
  std::string advertise;    // the address the coordinator calls (default: listen host + port)
  std::string name;         // shown by `rpgpe workers` (default: host name)
  int threads = 0;          // rollout threads; 0: one per core

  // `advertise`, or the listen host with the bound port (loopback for a
  // wildcard host).
  std::string AdvertiseAddress(const std::string& listen, int bound_port) const;
};

// Adds --coordinator, --advertise, --threads, --name, bound to *options
// (their defaults filled in).
void AddWorkerFlags(CLI::App* app, WorkerOptions* options);

}  // namespace rpgpe

#endif  // RPGPE_WORKER_WORKER_FLAGS_H_
