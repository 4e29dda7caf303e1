// What every command that talks to a coordinator shares: the connection
// flags and --output (RemoteFlags), connecting and parsing them before the
// command's body runs (WithClient), where the body writes (CommandIo), and
// how a failed call is reported (FailCall). Used by the coordinator commands
// (client/commands/job_commands.cc, cluster_commands.cc); their bodies
// (client/commands/job_queries.h, job_control.h) see only a JobService and a
// CommandIo.
#ifndef RPGPE_CLIENT_REMOTE_FLAGS_H_
#define RPGPE_CLIENT_REMOTE_FLAGS_H_

#include <CLI/CLI.hpp>
#include <functional>
#include <iosfwd>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "client/coordinator_client.h"
#include "client/output/output.h"
#include "service/job.h"
#include "service/job_service.h"

namespace rpgpe {

inline const std::vector<OutputFormat>& TextOrJson() {
  static const std::vector<OutputFormat> formats = {OutputFormat::kText, OutputFormat::kJson};
  return formats;
}

// The connection flags and --output (one of `formats`, the first the
// default), all global flags (before or after the subcommand). Must outlive
// the parse.
struct RemoteFlags {
  explicit RemoteFlags(CLI::App* app, std::vector<OutputFormat> formats = TextOrJson());
  ConnectionFlags connection;
  std::vector<OutputFormat> formats;
  std::string output = "text";
};

// Where a command's body writes: in `format`, its output to `out` (the
// CLI's: std::cout) and its errors and notes to `err` (std::cerr). Both
// outlive the body.
struct CommandIo {
  OutputFormat format;
  std::ostream& out;
  std::ostream& err;
};

// Parses --output, connects, and runs `body(client, io)` with io writing
// to std::cout and std::cerr; reports a setup error (bad --output or
// transport flags) with exit code 2.
int WithClient(const RemoteFlags& flags,
               const std::function<int(JobService&, const CommandIo&)>& body);

// Reports a failed call ("error: MESSAGE" on `err`, std::cerr by default):
// exit 2 when the coordinator rejected the input (InvalidArgument), else 1.
int FailCall(const absl::Status& status);
int FailCall(const absl::Status& status, std::ostream& err);

// How a command that answers with a job ends: the call's error (FailCall on
// io.err), or the job on io.out as JobToJson's object (--output json) or as
// `text` writes it; kExitOk then.
int ReportJob(const absl::StatusOr<Job>& job, const CommandIo& io,
              const std::function<void(const Job&, std::ostream&)>& text);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_REMOTE_FLAGS_H_
