// The bodies of the coordinator commands that change jobs: submit, cancel,
// delete, resume, fork, and watch (which follows one to its end). Each runs
// against a JobService (service/job_service.h) and writes to a CommandIo
// (client/remote_flags.h), so the commands' unit tests
// (tests/cli_commands_test.cc) run them on a fake; the flags and the
// registration are in job_commands.cc.
//
// Output: as docs/cli.md and docs/cli-output.md say (text, or --output json
// one object per line). A failed call prints "error: MESSAGE" on io.err and
// returns kExitUsage for InvalidArgument, else kExitFailure (FailCall).
//
// Example:
//   CommandIo io{OutputFormat::kText, std::cout, std::cerr};
//   int exit_code = CancelCommand(client, "j-1", io);  // "job j-1: cancelled"
#ifndef RPGPE_CLIENT_COMMANDS_JOB_CONTROL_H_
#define RPGPE_CLIENT_COMMANDS_JOB_CONTROL_H_

#include <cstdint>
#include <optional>
#include <string>

#include "client/remote_flags.h"
#include "common/job_spec.h"
#include "service/job_service.h"

namespace rpgpe {

// Prints the new job's id (json: {"id": ID}).
int SubmitCommand(JobService& jobs, const JobRequest& request, const CommandIo& io);
// Prints "job ID: STATE" (json: {"id", "state"}).
int CancelCommand(JobService& jobs, const std::string& id, const CommandIo& io);
// Prints "job ID deleted" (json: {"id", "deleted": true}).
int DeleteCommand(JobService& jobs, const std::string& id, const CommandIo& io);
// Prints "job ID: STATE, continues at iteration K/N" (json: the job).
int ResumeCommand(JobService& jobs, const std::string& id, const CommandIo& io);
// Prints the new job's id (json: the job).
int ForkCommand(JobService& jobs, const std::string& id, int64_t iterations,
                const std::string& name, const CommandIo& io);

// What `rpgpe watch` follows and for how long.
struct WatchArgs {
  std::string id;
  double reconnect_seconds = 30;          // retrying while the coordinator is away
  double max_seconds = 86400;             // of each watch call
  std::optional<int64_t> from_iteration;  // unset: from the latest `tail` records
  std::optional<int64_t> tail;            // unset: 1 (without from_iteration)
};

// Prints every iteration and state change of job `args.id` until it is
// final; on Unavailable notes "coordinator unavailable; reconnecting..." on
// io.err and resumes after the last record shown, for up to
// `reconnect_seconds`. kExitOk only when the job succeeded; a failed job's
// error goes to io.err.
int WatchCommand(JobService& jobs, const WatchArgs& args, const CommandIo& io);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COMMANDS_JOB_CONTROL_H_
