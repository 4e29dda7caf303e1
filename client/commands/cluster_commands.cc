#include "client/commands/cluster_commands.h"

#include <iostream>
#include <string>
#include <utility>
#include <vector>

#include "client/command.h"
#include "client/commands/job_queries.h"
#include "client/output/output.h"
#include "client/remote_flags.h"
#include "common/env_plugin_loader.h"
#include "common/environment.h"
#include "common/environment_fingerprint.h"

namespace rpgpe {
namespace {

struct WorkersOptions {
  explicit WorkersOptions(CLI::App* app) : remote(app) {
    app->add_option("--release", action.release,
                    "lift the quarantine of this identity (or of this worker id's identity)")
        ->type_name("IDENTITY|ID");
    app->add_option("--quarantine", action.quarantine,
                    "quarantine this worker id's identity (or this identity): it gets no chunks "
                    "until the quarantine ends or --release")
        ->type_name("ID|IDENTITY");
    app->add_option("--evict", action.evict,
                    "quarantine this worker's identity and end its session (its chunks in flight "
                    "go elsewhere; its reconnects stay quarantined)")
        ->type_name("ID");
    app->add_option("--reason", action.reason,
                    "with --quarantine or --evict: why (shown by `rpgpe workers`)");
    app->add_option("--for-ms", action.duration_ms,
                    "with --quarantine or --evict: how long, in ms (default: the coordinator's "
                    "--quarantine-ms)")
        ->check(CLI::Range(int64_t{1}, int64_t{366LL * 86'400'000}));
  }
  RemoteFlags remote;
  WorkersAction action;
};

int RunWorkers(const WorkersOptions& options) {
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return WorkersCommand(jobs, options.action, io);
  });
}

struct EnvsOptions {
  explicit EnvsOptions(CLI::App* app) : remote(app) {
    app->add_option("name", name, "show this environment's parameters with their ranges and docs");
    app->add_flag("--local", local,
                  "the environments compiled into this rpgpe (what `rpgpe local` runs), "
                  "fingerprinted here, instead of the coordinator's catalog");
    app->add_option("--plugin", plugins,
                    "with --local: also the environment of plugin PATH.so (repeatable)")
        ->type_name("PATH")
        ->expected(1)
        ->allow_extra_args(false)
        ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
  }
  RemoteFlags remote;
  std::string name;
  bool local = false;
  std::vector<std::string> plugins;
};

// The environments compiled into this binary, fingerprinted here, as the
// offers of one local "worker".
absl::StatusOr<std::vector<EnvironmentOffer>> LocalCatalog() {
  absl::StatusOr<std::vector<EnvironmentInfo>> catalog = FingerprintedCatalog();
  if (!catalog.ok()) return catalog.status();
  std::vector<EnvironmentOffer> offers;
  for (EnvironmentInfo& info : *catalog) {
    info.digest = DescriptorDigest(info);  // what a coordinator computes of this descriptor
    offers.push_back({std::move(info), {"local"}, {"local"}, /*identities=*/{}});
  }
  return offers;
}

int RunEnvs(const EnvsOptions& options) {
  if (!options.plugins.empty() && !options.local) {
    return ReportError(absl::InvalidArgumentError(
                           "--plugin: only with --local (the coordinator's catalog lists the "
                           "plugins its workers load)"),
                       kExitUsage);
  }
  if (options.local) {
    if (absl::Status s = LoadEnvironmentPlugins(options.plugins, &EnvironmentRegistry::Global());
        !s.ok()) {
      return ReportError(s, kExitUsage);
    }
    absl::StatusOr<OutputFormat> format = ParseOutputFormat("--output", options.remote.output);
    if (!format.ok()) return ReportError(format.status(), kExitUsage);
    absl::StatusOr<std::vector<EnvironmentOffer>> offers = LocalCatalog();
    if (!offers.ok()) return FailCall(offers.status());
    return ShowOffers(*offers, options.name, /*local=*/true,
                      CommandIo{*format, std::cout, std::cerr});
  }
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return EnvsCommand(jobs, options.name, io);
  });
}

}  // namespace

void RegisterClusterCommands(CLI::App& app) {
  AddCommand(app, "workers",
             "List the connected rollout workers and quarantined identities; --release lifts a "
             "quarantine",
             &RunWorkers);
  AddCommand(app, "envs",
             "List the environments the live workers offer (name, version, fingerprint, "
             "parameters); --local for those compiled into this rpgpe",
             &RunEnvs);
}

}  // namespace rpgpe
