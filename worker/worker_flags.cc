#include "worker/worker_flags.h"

#include <CLI/CLI.hpp>

#include "net/coordinator_address.h"
#include "net/daemon.h"

namespace rpgpe {

std::string WorkerOptions::AdvertiseAddress(const std::string& listen, int bound_port) const {
  if (!advertise.empty()) return advertise;
  std::string host = HostOf(listen);
  if (host == "0.0.0.0" || host == "[::]" || host.empty()) host = "127.0.0.1";
  return host + ":" + std::to_string(bound_port);
}

void AddWorkerFlags(CLI::App* app, WorkerOptions* o) {
  o->coordinator = DefaultCoordinatorAddress();
  o->name = Hostname();
  app->add_option("--coordinator", o->coordinator,
                  "coordinator HOST:PORT (default $RPGPE_COORDINATOR or 127.0.0.1:50051)")
      ->capture_default_str();
  app->add_option(
      "--advertise", o->advertise,
      "HOST:PORT the coordinator should call (default: the listen host and bound port)");
  app->add_option("--threads", o->threads, "rollout threads (0: one per core)")
      ->capture_default_str()
      ->check(CLI::Range(0, 4096));
  app->add_option("--name", o->name, "name shown by `rpgpe workers`")->capture_default_str();
}

}  // namespace rpgpe
