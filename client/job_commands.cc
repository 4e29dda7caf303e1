#include "client/job_commands.h"

#include <cstdint>
#include <iostream>
#include <memory>
#include <string>

#include "absl/strings/str_cat.h"
#include "client/command.h"
#include "client/coordinator_client.h"
#include "client/output.h"
#include "common/job_spec.h"
#include "common/names.h"

namespace rpgpe {
namespace {

// The job id argument, the connection flags and --output.
struct JobOptions {
  explicit JobOptions(CLI::App* app) : connection(app) {
    app->add_option("id", id, "job id (from `rpgpe submit` or `rpgpe list`)")->required();
    MarkGlobalFlag(app->add_option("--output", output,
                                   OutputFormatHelp({OutputFormat::kText, OutputFormat::kJson}))
                       ->type_name("FORMAT"));
  }
  ConnectionFlags connection;
  std::string id;
  std::string output = "text";
};

struct ForkOptions {
  explicit ForkOptions(CLI::App* app) : job(app) {
    app->add_option("--iterations", iterations,
                    "iterations to run after the parent's last one (>= 1)")
        ->required()
        ->check(CLI::Range(int64_t{1}, int64_t{kMaxIterations}));
    app->add_option("--name", name, "the new job's label (default: the parent's)");
  }
  JobOptions job;
  int64_t iterations = 0;
  std::string name;
};

// Parses --output, connects and runs `body`; a setup error exits 2, a
// failed call with ExitCodeFor.
template <typename Body>
int WithClient(const JobOptions& options, const Body& body) {
  absl::StatusOr<OutputFormat> format =
      ParseOutputFormat("--output", options.output, {OutputFormat::kText, OutputFormat::kJson});
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  absl::StatusOr<std::unique_ptr<CoordinatorClient>> client =
      CoordinatorClient::Connect(options.connection);
  if (!client.ok()) return ReportError(client.status(), kExitUsage);
  return body(**client, *format);
}

int Fail(const absl::Status& status) { return ReportError(status, ExitCodeFor(status)); }

int RunDelete(const JobOptions& options) {
  return WithClient(options, [&](CoordinatorClient& client, OutputFormat format) {
    if (absl::Status s = client.Delete(options.id); !s.ok()) return Fail(s);
    if (format == OutputFormat::kJson) {
      std::cout << nlohmann::json{{"id", options.id}, {"deleted", true}}.dump() << std::endl;
    } else {
      std::cout << "job " << options.id << " deleted" << std::endl;
    }
    return kExitOk;
  });
}

int RunResume(const JobOptions& options) {
  return WithClient(options, [&](CoordinatorClient& client, OutputFormat format) {
    absl::StatusOr<Job> job = client.Resume(options.id);
    if (!job.ok()) return Fail(job.status());
    if (format == OutputFormat::kJson) {
      std::cout << JobToJson(*job).dump() << std::endl;
    } else {
      std::cout << "job " << job->id << ": " << JobStateName(job->state)
                << ", continues at iteration " << job->iteration << "/" << job->spec.iterations
                << std::endl;
    }
    return kExitOk;
  });
}

int RunFork(const ForkOptions& options) {
  return WithClient(options.job, [&](CoordinatorClient& client, OutputFormat format) {
    absl::StatusOr<Job> job = client.Fork(options.job.id, options.iterations, options.name);
    if (!job.ok()) return Fail(job.status());
    if (format == OutputFormat::kJson) {
      std::cout << JobToJson(*job).dump() << std::endl;
    } else {
      std::cout << job->id << std::endl;
    }
    return kExitOk;
  });
}

template <typename Options>
void AddCommand(CLI::App& app, const char* name, const char* help, int (*run)(const Options&)) {
  CLI::App* sub = app.add_subcommand(name, help);
  auto options = std::make_shared<Options>(sub);
  SetRunCallback(sub, [options, run] { return run(*options); });
}

}  // namespace

void RegisterJobCommands(CLI::App& app) {
  AddCommand(app, "delete",
             "Delete a finished job (succeeded, failed, cancelled): its spec, history and state",
             &RunDelete);
  AddCommand(app, "resume", "Continue a cancelled job from its last committed iteration",
             &RunResume);
  AddCommand(app, "fork",
             "Continue a finished job's last distribution and lambda as a new job for "
             "--iterations more iterations; prints the new job's id",
             &RunFork);
}

}  // namespace rpgpe
