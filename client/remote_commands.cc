#include "client/remote_commands.h"

#include <iostream>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "client/command.h"
#include "client/coordinator_client.h"
#include "client/job_control.h"
#include "client/job_flags.h"
#include "client/job_queries.h"
#include "client/output.h"
#include "client/remote_flags.h"
#include "client/tensorboard_history.h"
#include "common/env_plugin_loader.h"
#include "common/environment.h"
#include "common/environment_fingerprint.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe {
namespace {

const std::vector<OutputFormat> kTextJsonCsv = {OutputFormat::kText, OutputFormat::kJson,
                                                OutputFormat::kCsv};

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

// ------------------------------------------------------------------ job-id commands

struct JobIdOptions {
  explicit JobIdOptions(CLI::App* app, std::vector<OutputFormat> formats = TextOrJson())
      : remote(app, std::move(formats)) {
    app->add_option("id", id, "job id (from `rpgpe submit` or `rpgpe list`)")->required();
  }
  RemoteFlags remote;
  std::string id;
};

int RunStatus(const JobIdOptions& options) {
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return StatusCommand(jobs, options.id, io);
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

int RunCancel(const JobIdOptions& options) {
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return CancelCommand(jobs, options.id, io);
  });
}

int RunResult(const JobIdOptions& options) {
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return ResultCommand(jobs, options.id, io);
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

// ------------------------------------------------------------------ list, workers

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

struct WorkersOptions {
  explicit WorkersOptions(CLI::App* app) : remote(app) {
    app->add_option("--release", release,
                    "lift the quarantine of this identity (or of this worker id's identity)")
        ->type_name("IDENTITY|ID");
  }
  RemoteFlags remote;
  std::string release;
};

int RunWorkers(const WorkersOptions& options) {
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return WorkersCommand(jobs, options.release, io);
  });
}

struct EnvsOptions {
  explicit EnvsOptions(CLI::App* app) : remote(app) {
    app->add_option("name", name, "show this environment's parameters with their ranges and docs");
    app->add_flag("--local", local,
                  "the environments compiled into this rpgpe (what `rpgpe local` runs), "
                  "fingerprinted here, instead of the coordinator's catalog");
    app->add_option("--plugin", plugins,
                    "with --local: also the environment of plugin PATH.so (repeatable)")
        ->type_name("PATH")
        ->expected(1)
        ->allow_extra_args(false)
        ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
  }
  RemoteFlags remote;
  std::string name;
  bool local = false;
  std::vector<std::string> plugins;
};

// The environments compiled into this binary, fingerprinted here, as the
// offers of one local "worker".
absl::StatusOr<std::vector<EnvironmentOffer>> LocalCatalog() {
  absl::StatusOr<std::vector<EnvironmentInfo>> catalog = FingerprintedCatalog();
  if (!catalog.ok()) return catalog.status();
  std::vector<EnvironmentOffer> offers;
  for (EnvironmentInfo& info : *catalog) offers.push_back({std::move(info), {"local"}, {"local"}});
  return offers;
}

int RunEnvs(const EnvsOptions& options) {
  if (!options.plugins.empty() && !options.local) {
    return ReportError(absl::InvalidArgumentError(
                           "--plugin: only with --local (the coordinator's catalog lists the "
                           "plugins its workers load)"),
                       kExitUsage);
  }
  if (options.local) {
    if (absl::Status s = LoadEnvironmentPlugins(options.plugins, &EnvironmentRegistry::Global());
        !s.ok()) {
      return ReportError(s, kExitUsage);
    }
    absl::StatusOr<OutputFormat> format = ParseOutputFormat("--output", options.remote.output);
    if (!format.ok()) return ReportError(format.status(), kExitUsage);
    absl::StatusOr<std::vector<EnvironmentOffer>> offers = LocalCatalog();
    if (!offers.ok()) return FailCall(offers.status());
    return ShowOffers(*offers, options.name, /*local=*/true,
                      CommandIo{*format, std::cout, std::cerr});
  }
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return EnvsCommand(jobs, options.name, io);
  });
}

}  // namespace

void RegisterRemoteCommands(CLI::App& app) {
  AddCommand(app, "submit", "Submit a job to the coordinator; prints its id", &RunSubmit);
  AddCommand(app, "status", "Show a job's state and progress", &RunStatus)->footer(StatusHelp());
  AddCommand(app, "watch", "Follow a job to its end; exit code 0 only when it succeeded", &RunWatch)
      ->footer(WatchHelp());
  AddCommand(app, "cancel", "Cancel an unfinished job", &RunCancel);
  AddCommand(app, "result", "Print a finished job's eta, tau and test return", &RunResult);
  AddCommand(app, "history", "Print every iteration of a job (the same lines as `rpgpe local`)",
             &RunHistory)
      ->footer(absl::StrCat(kIterationColumnsHelp,
                            "--output json prints one {\"type\": \"iteration\", ...} line per "
                            "iteration, --output csv a header and one row per iteration "
                            "(docs/cli-output.md).\n"));
  AddCommand(app, "list", "List the coordinator's jobs", &RunList)->footer(kListColumnsHelp);
  AddCommand(app, "workers",
             "List the connected rollout workers and quarantined identities; --release lifts a "
             "quarantine",
             &RunWorkers);
  AddCommand(app, "envs",
             "List the environments the live workers offer (name, version, fingerprint, "
             "parameters); --local for those compiled into this rpgpe",
             &RunEnvs);
}

}  // namespace rpgpe
