// The coordinator commands of `rpgpe`: submit, status, watch, list, cancel,
// result, history, workers. Each talks to --coordinator HOST:PORT (default
// $RPGPE_COORDINATOR, else 127.0.0.1:50051) with a deadline on every call,
// and prints text or (--output json) JSON for scripting.
//
// Errors from the server are printed as "error: CODE_NAME: message"; an
// unreachable coordinator gives one line naming the address, within the
// deadline. Exit codes as in command.h; `watch` exits 0 only when the job
// succeeded.
//
// This file holds the flags, their help and the registration; each
// command's body is a function over a JobService (client/job_queries.h:
// status, result, history, list, workers, envs; client/job_control.h:
// submit, cancel, watch), unit-tested on a fake (tests/cli_commands_test.cc).
#ifndef RPGPE_CLIENT_REMOTE_COMMANDS_H_
#define RPGPE_CLIENT_REMOTE_COMMANDS_H_

#include <CLI/CLI.hpp>

namespace rpgpe {

void RegisterRemoteCommands(CLI::App& app);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_REMOTE_COMMANDS_H_
