// The job-management commands of `rpgpe`: delete, resume, fork.
//
//   rpgpe delete JOB                          a finished job's spec, history and
//                                             checkpoint are removed
//   rpgpe resume JOB                          a cancelled job continues from its
//                                             last committed iteration
//   rpgpe fork JOB --iterations N [--name S]  a new job continues a finished job's
//                                             last state for N more iterations
//
// Each talks to the coordinator like the commands of remote_commands.h
// (--coordinator, --timeout, TLS and token flags, --output text|json).
// Text output: delete prints "job ID deleted"; resume "job ID: STATE,
// continues at iteration K"; fork prints the new job's id alone (as
// `submit` does). JSON output: one object, {"id": ID} for delete, the job
// (rpgpe.v1.Job) for resume and fork. Errors as "error: CODE: message";
// exit codes as in command.h. The bodies are DeleteCommand, ResumeCommand
// and ForkCommand (client/job_control.h), over a JobService.
#ifndef RPGPE_CLIENT_JOB_COMMANDS_H_
#define RPGPE_CLIENT_JOB_COMMANDS_H_

#include <CLI/CLI.hpp>

namespace rpgpe {

void RegisterJobCommands(CLI::App& app);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_JOB_COMMANDS_H_
