// rpgpe-coordinator's own flags (the shared daemon flags are in
// daemon/daemon.h), bound to CoordinatorOptions.
#ifndef RPGPE_SERVER_COORDINATOR_FLAGS_H_
#define RPGPE_SERVER_COORDINATOR_FLAGS_H_

#include <string>

#include "absl/status/status.h"
#include "daemon/daemon.h"
#include "server/coordinator.h"

namespace CLI {
class App;
}  // namespace CLI

namespace rpgpe {

// Adds --db, the heartbeat, quarantine, verification, dispatch, job and
// memory flags, bound to *options (the memory flags as text, see below).
void AddCoordinatorFlags(CLI::App* app, CoordinatorOptions* options);

// After parsing: takes the message limit from the daemon's flags, turns
// --max-job-memory / --max-total-memory into bytes (defaults from this
// machine's memory or the container's cgroup limit: daemon/machine.h and
// DefaultJobLimits), then validates. InvalidArgument naming the flag.
absl::Status FinishCoordinatorOptions(const DaemonOptions& daemon, CoordinatorOptions* options);

// "512M", "8G", "1.5T", "123456" (bytes), "none" (no limit, as -1) or ""
// (the default, as 0); InvalidArgument naming `flag` otherwise.
absl::StatusOr<int64_t> ParseByteSize(const std::string& flag, const std::string& text);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_COORDINATOR_FLAGS_H_
