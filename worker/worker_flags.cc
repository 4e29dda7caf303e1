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
}

}  // namespace rpgpe
