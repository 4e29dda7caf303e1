// The commands of `rpgpe` on the cluster a coordinator sees:
//
//   rpgpe workers [--release IDENTITY|ID]   the live rollout workers and the
//                                           quarantined identities; --release
//                                           lifts a quarantine
//   rpgpe envs [NAME] [--local [--plugin P]] the environments the live workers
//                                           offer (or, --local, those compiled
//                                           into this rpgpe), NAME's parameters
//
// Connection flags, output and errors as in job_commands.h; the bodies are
// WorkersCommand, EnvsCommand and ShowOffers (job_queries.h).
#ifndef RPGPE_CLIENT_COMMANDS_CLUSTER_COMMANDS_H_
#define RPGPE_CLIENT_COMMANDS_CLUSTER_COMMANDS_H_

#include <CLI/CLI.hpp>

namespace rpgpe {

void RegisterClusterCommands(CLI::App& app);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COMMANDS_CLUSTER_COMMANDS_H_
