// rpgpe-coordinator's own flags (the shared daemon flags are in
// net/daemon.h), bound to CoordinatorOptions.
#ifndef RPGPE_SERVER_COORDINATOR_FLAGS_H_
#define RPGPE_SERVER_COORDINATOR_FLAGS_H_

#include "server/coordinator.h"

namespace CLI {
class App;
}  // namespace CLI

namespace rpgpe {

// Adds --db, the heartbeat, dispatch and job flags, bound to *options.
void AddCoordinatorFlags(CLI::App* app, CoordinatorOptions* options);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_COORDINATOR_FLAGS_H_
