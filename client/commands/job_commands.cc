#include "client/commands/job_commands.h"

#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "client/command.h"
#include "client/commands/job_control.h"
#include "client/commands/job_queries.h"
#include "client/coordinator_client.h"
#include "client/job_flags.h"
#include "client/output/output.h"
#include "client/output/tensorboard_history.h"
#include "client/remote_flags.h"
#include "common/job_spec.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe {
namespace {

// ------------------------------------------------------------------ submit

struct SubmitOptions {
  explicit SubmitOptions(CLI::App* app) : remote(app), job(app) {}
  RemoteFlags remote;
  JobFlags job;
};

int RunSubmit(const SubmitOptions& options) {
  absl::StatusOr<v1::JobSpec> spec = options.job.ToProto();
  if (!spec.ok()) return ReportError(spec.status(), kExitUsage);
  const JobRequest request = JobRequestFromProto(*spec);
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return SubmitCommand(jobs, request, io);
  });
}

// ------------------------------------------------------------------ commands on one job

struct JobIdOptions {
  explicit JobIdOptions(CLI::App* app, std::vector<OutputFormat> formats = TextOrJson())
      : remote(app, std::move(formats)) {
    app->add_option("id", id, "job id (from `rpgpe submit` or `rpgpe list`)")->required();
  }
  RemoteFlags remote;
  std::string id;
};

// The commands whose body takes the job id alone: status, cancel, result,
// delete, resume.
template <int (*kCommand)(JobService&, const std::string&, const CommandIo&)>
int RunOnJob(const JobIdOptions& options) {
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return kCommand(jobs, options.id, io);
  });
}

struct WatchOptions {
  explicit WatchOptions(CLI::App* app) : job(app) {
    app->add_option("--reconnect-seconds", reconnect_seconds,
                    "keep retrying this long when the coordinator goes away (default 30)")
        ->check(CLI::Range(0.0, 86400.0));
    app->add_option("--max-seconds", max_seconds,
                    "give up watching after this long (default 86400)")
        ->check(CLI::Range(0.001, 31.0 * 86400.0));
    CLI::Option* from = app->add_option(
        "--from", from_iteration,
        "replay the records from this iteration on (0: the whole history); by default the "
        "watch starts at the latest record");
    from->check(CLI::Range(int64_t{0}, std::numeric_limits<int64_t>::max()));
    app->add_option("--tail", tail, "start with the last K records (default 1)")
        ->check(CLI::Range(int64_t{0}, std::numeric_limits<int64_t>::max()))
        ->excludes(from);
  }
  JobIdOptions job;
  double reconnect_seconds = 30;
  double max_seconds = 86400;
  std::optional<int64_t> from_iteration;
  std::optional<int64_t> tail;
};

std::string StatusHelp() {
  return absl::StrCat(
      "`rpgpe status` prints the job's state, iteration i/K, the spec's environment, method, N, "
      "horizon T and seed, the latest iteration's line (columns below), the current lambda and "
      "the distribution (eta, tau: the first 6 entries) the next iteration samples from, the "
      "final test return once succeeded, and why it waits or failed.\n",
      kIterationColumnsHelp);
}

std::string WatchHelp() {
  return absl::StrCat(
      "Each iteration line (columns below) is followed by [done/K] and the progress:\n"
      "  elapsed     since the job was submitted (the coordinator's clock against this one's)\n"
      "  it/s        iterations per second, rollouts/s the training and test rollouts per\n"
      "              second, both over the last (up to 20) iterations that finished while\n"
      "              watching, from their arrival times ('-' until two have arrived)\n"
      "  ETA         the iterations left at that rate (the final test episodes not counted)\n"
      "By default the watch starts at the latest iteration; --from 0 replays the whole\n"
      "history, --tail K the last K records. --output json prints the iteration lines of\n"
      "`rpgpe history` and {\"type\": \"state\", ...} lines (then the {\"type\": \"result\"}\n"
      "line when the job succeeded), without the progress (docs/cli-output.md).\n",
      kIterationColumnsHelp);
}

int RunWatch(const WatchOptions& options) {
  WatchArgs args;
  args.id = options.job.id;
  args.reconnect_seconds = options.reconnect_seconds;
  args.max_seconds = options.max_seconds;
  args.from_iteration = options.from_iteration;
  args.tail = options.tail;
  return WithClient(options.job.remote, [&](JobService& jobs, const CommandIo& io) {
    return WatchCommand(jobs, args, io);
  });
}

struct HistoryOptions {
  explicit HistoryOptions(CLI::App* app)
      : job(app, {OutputFormat::kText, OutputFormat::kJson, OutputFormat::kCsv,
                  OutputFormat::kTensorBoard}) {
    app->add_option("--fields", fields,
                    "print only these IterationRecord fields (comma list, e.g. "
                    "mean_return,test_return), as one JSON object per line (type, iteration "
                    "and the fields; not with --output csv); the server then "
                    "sends only them (without eta, tau, eta_next, tau_next and direction it does "
                    "not even read the d-sized vectors)");
    app->add_option("--tensorboard-dir", tensorboard_dir,
                    "with --output tensorboard: write the learning curves to a TensorBoard "
                    "event file in DIR (created when missing; docs/observability.md)")
        ->type_name("DIR");
  }
  JobIdOptions job;
  std::string fields;
  std::string tensorboard_dir;
};

int RunHistory(const HistoryOptions& options) {
  if (options.job.remote.output == "tensorboard" || !options.tensorboard_dir.empty()) {
    if (options.job.remote.output != "tensorboard" || !options.fields.empty()) {
      return ReportError(absl::InvalidArgumentError(
                             "--tensorboard-dir: only with --output tensorboard (and no --fields)"),
                         kExitUsage);
    }
    absl::StatusOr<std::unique_ptr<CoordinatorClient>> client =
        CoordinatorClient::Connect(options.job.remote.connection);
    if (!client.ok()) return ReportError(client.status(), kExitUsage);
    return HistoryToTensorBoard(**client, options.job.id, options.tensorboard_dir);
  }
  absl::StatusOr<std::vector<std::string>> fields = ParseHistoryFields(options.fields);
  if (!fields.ok()) return FailCall(fields.status());
  return WithClient(options.job.remote, [&](JobService& jobs, const CommandIo& io) {
    return HistoryCommand(jobs, options.job.id, *fields, io);
  });
}

struct ForkOptions {
  explicit ForkOptions(CLI::App* app) : job(app) {
    app->add_option("--iterations", iterations,
                    "iterations to run after the parent's last one (>= 1)")
        ->required()
        ->check(CLI::Range(int64_t{1}, int64_t{kMaxIterations}));
    app->add_option("--name", name, "the new job's label (default: the parent's)");
  }
  JobIdOptions job;
  int64_t iterations = 0;
  std::string name;
};

int RunFork(const ForkOptions& options) {
  return WithClient(options.job.remote, [&](JobService& jobs, const CommandIo& io) {
    return ForkCommand(jobs, options.job.id, options.iterations, options.name, io);
  });
}

// ------------------------------------------------------------------ list

const std::vector<OutputFormat> kTextJsonCsv = {OutputFormat::kText, OutputFormat::kJson,
                                                OutputFormat::kCsv};

struct ListOptions {
  explicit ListOptions(CLI::App* app) : remote(app, kTextJsonCsv) {
    app->add_option("--state", states,
                    "only jobs in these states (repeatable or comma list): pending, "
                    "waiting_for_workers, running, succeeded, failed, cancelled")
        ->type_name("STATE")
        ->delimiter(',');
    app->add_option("--limit", limit, "only the N most recently submitted matching jobs (N >= 1)")
        ->type_name("N");
    app->add_option("--name", name,
                    "only jobs whose name matches: a glob over the whole name when PATTERN has "
                    "* or ?, else a substring")
        ->type_name("PATTERN");
  }
  RemoteFlags remote;
  std::vector<std::string> states;
  std::optional<int64_t> limit;
  std::string name;
};

const char kListColumnsHelp[] =
    "Columns of `rpgpe list`:\n"
    "  ID           the job id (for status, watch, history, result, cancel)\n"
    "  STATE        pending, waiting_for_workers, running, succeeded, failed, cancelled\n"
    "  ITERATION    completed iterations / iterations of the spec\n"
    "  ENV, METHOD  the environment and the estimator (pgpe, pgpe-ob, r-pgpe, r-pgpe-ob,\n"
    "               sys-pgpe)\n"
    "  MEAN RETURN  mean training return of the latest iteration; '-' before the first\n"
    "  TEST RETURN  the final test return of a succeeded job, else that of the latest test\n"
    "               iteration the coordinator holds; '-' when there is none\n"
    "  NAME         the job's label (--name at submit)\n"
    "Jobs are listed oldest first; --limit keeps the newest N of those that match.\n"
    "--output json prints {\"items\": [...]}, --output csv a header and one row per job\n"
    "(docs/cli-output.md).\n";

int RunList(const ListOptions& options) {
  absl::StatusOr<ListFilter> filter = ParseListFilter(options.states, options.limit, options.name);
  if (!filter.ok()) return ReportError(filter.status(), kExitUsage);
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return ListCommand(jobs, *filter, io);
  });
}

}  // namespace

void RegisterJobCommands(CLI::App& app) {
  AddCommand(app, "submit", "Submit a job to the coordinator; prints its id", &RunSubmit);
  AddCommand(app, "status", "Show a job's state and progress", &RunOnJob<&StatusCommand>)
      ->footer(StatusHelp());
  AddCommand(app, "watch", "Follow a job to its end; exit code 0 only when it succeeded", &RunWatch)
      ->footer(WatchHelp());
  AddCommand(app, "cancel", "Cancel an unfinished job", &RunOnJob<&CancelCommand>);
  AddCommand(app, "result", "Print a finished job's eta, tau and test return",
             &RunOnJob<&ResultCommand>);
  AddCommand(app, "history", "Print every iteration of a job (the same lines as `rpgpe local`)",
             &RunHistory)
      ->footer(absl::StrCat(kIterationColumnsHelp,
                            "--output json prints one {\"type\": \"iteration\", ...} line per "
                            "iteration, --output csv a header and one row per iteration "
                            "(docs/cli-output.md).\n"));
  AddCommand(app, "list", "List the coordinator's jobs", &RunList)->footer(kListColumnsHelp);
  AddCommand(app, "delete",
             "Delete a finished job (succeeded, failed, cancelled): its spec, history and state",
             &RunOnJob<&DeleteCommand>);
  AddCommand(app, "resume", "Continue a cancelled job from its last committed iteration",
             &RunOnJob<&ResumeCommand>);
  AddCommand(app, "fork",
             "Continue a finished job's last distribution and lambda as a new job for "
             "--iterations more iterations; prints the new job's id",
             &RunFork);
}

}  // namespace rpgpe
