// The bodies of the coordinator commands that read: status, result,
// history, list, workers (and --release) and envs. Each runs against a
// JobService (service/job_service.h) and writes to a CommandIo
// (client/remote_flags.h), so the commands' unit tests
// (tests/cli_commands_test.cc) run them on a fake; the flags, their help and
// the registration are in job_commands.cc and cluster_commands.cc.
//
// Output: as docs/cli.md and docs/cli-output.md say. A failed call prints
// "error: MESSAGE" on io.err and returns kExitUsage for InvalidArgument,
// else kExitFailure (FailCall); so does input these functions check
// (the flag named first in the message).
//
// Example:
//   CommandIo io{OutputFormat::kText, std::cout, std::cerr};
//   absl::StatusOr<ListFilter> filter = ParseListFilter({"running"}, std::nullopt, "");
//   int exit_code = ListCommand(client, *filter, io);
#ifndef RPGPE_CLIENT_COMMANDS_JOB_QUERIES_H_
#define RPGPE_CLIENT_COMMANDS_JOB_QUERIES_H_

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "client/remote_flags.h"
#include "service/job.h"
#include "service/job_service.h"
#include "service/worker_info.h"

namespace rpgpe {

// The job's state, progress, spec and distribution (json: the job).
int StatusCommand(JobService& jobs, const std::string& id, const CommandIo& io);
// A succeeded job's test return, eta and tau (json: the result, asking
// GetJob whether the test return was measured).
int ResultCommand(JobService& jobs, const std::string& id, const CommandIo& io);

// --fields: a comma list of IterationRecord field names (blanks around
// them ignored); InvalidArgument naming --fields when `text` is not empty
// but names none.
absl::StatusOr<std::vector<std::string>> ParseHistoryFields(const std::string& text);
// Prints the history as its pages arrive: one line per record in io.format
// (text, json, csv), or with `fields` one JSON object of those fields per
// line (InvalidArgument naming --fields with csv).
int HistoryCommand(JobService& jobs, const std::string& id, const std::vector<std::string>& fields,
                   const CommandIo& io);

// Which jobs `rpgpe list` shows.
struct ListFilter {
  std::vector<JobState> states;  // empty: every state
  std::optional<int64_t> limit;  // the newest N of those that match
  std::string name;              // a glob (with * or ?) or a substring; "" any
};
// InvalidArgument naming --state or --limit.
absl::StatusOr<ListFilter> ParseListFilter(const std::vector<std::string>& states,
                                           std::optional<int64_t> limit, std::string name);
// The jobs that match, oldest first: a table, {"items": [...]} or CSV.
int ListCommand(JobService& jobs, const ListFilter& filter, const CommandIo& io);

// What `rpgpe workers` does: list (every field empty), or one operator's
// action on a worker or identity.
struct WorkersAction {
  std::string release;      // lift this quarantine
  std::string quarantine;   // quarantine this worker id's (or this) identity
  std::string evict;        // quarantine this worker's identity and end its session
  std::string reason;       // for quarantine and evict
  int64_t duration_ms = 0;  // for quarantine and evict; 0: the coordinator's
};

// The live workers and the quarantined identities; or the action, printing
// the identities released or quarantined.
int WorkersCommand(JobService& jobs, const WorkersAction& action, const CommandIo& io);
inline int WorkersCommand(JobService& jobs, const std::string& release, const CommandIo& io) {
  return WorkersCommand(
      jobs, WorkersAction{.release = release, .quarantine = "", .evict = "", .reason = ""}, io);
}

// The offers (all, or those of environment `name` with their parameters);
// NotFound listing what is offered when none is `name`. `local`: the
// offers are this rpgpe's (says so in that message).
int ShowOffers(const std::vector<EnvironmentOffer>& offers, const std::string& name, bool local,
               const CommandIo& io);
// ShowOffers of the live workers' catalog.
int EnvsCommand(JobService& jobs, const std::string& name, const CommandIo& io);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COMMANDS_JOB_QUERIES_H_
