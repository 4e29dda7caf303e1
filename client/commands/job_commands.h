// The commands of `rpgpe` on a coordinator's jobs, in a job's order of life:
//
//   rpgpe submit [JOB FLAGS]                  submits a job; prints its id
//   rpgpe status JOB                          its state, progress and distribution
//   rpgpe watch JOB [--from K | --tail K]     follows it to its end (exit 0 only
//                                             when it succeeded)
//   rpgpe cancel JOB                          cancels an unfinished job
//   rpgpe result JOB                          a succeeded job's eta, tau, test return
//   rpgpe history JOB [--fields F]            every iteration (text, JSON, CSV,
//                                             TensorBoard)
//   rpgpe list [--state S] [--limit N]        the coordinator's jobs
//   rpgpe delete JOB                          a finished job's spec, history and
//                                             checkpoint are removed
//   rpgpe resume JOB                          a cancelled job continues from its
//                                             last committed iteration
//   rpgpe fork JOB --iterations N [--name S]  a new job continues a finished job's
//                                             last state for N more iterations
//
// Each talks to --coordinator HOST:PORT (default $RPGPE_COORDINATOR, else
// 127.0.0.1:50051) with a deadline on every call (--timeout, TLS and token
// flags: remote_flags.h) and prints text or (--output json) JSON for
// scripting. Errors from the server are printed as "error: CODE_NAME:
// message"; an unreachable coordinator gives one line naming the address,
// within the deadline. Exit codes as in command.h.
//
// This file holds the flags, their help and the registration; each
// command's body is a function over a JobService (job_queries.h: status,
// result, history, list; job_control.h: submit, cancel, watch, delete,
// resume, fork), unit-tested on a fake (tests/cli_commands_test.cc).
#ifndef RPGPE_CLIENT_COMMANDS_JOB_COMMANDS_H_
#define RPGPE_CLIENT_COMMANDS_JOB_COMMANDS_H_

#include <CLI/CLI.hpp>

namespace rpgpe {

void RegisterJobCommands(CLI::App& app);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COMMANDS_JOB_COMMANDS_H_
