#include "client/job_commands.h"

#include <cstdint>
#include <iostream>
#include <memory>
#include <string>

#include "absl/strings/str_cat.h"
#include "client/command.h"
#include "client/coordinator_client.h"
#include "client/output.h"
#include "client/remote_flags.h"
#include "common/job_spec.h"
#include "common/names.h"

namespace rpgpe {
namespace {

// The job id argument, the connection flags and --output.
struct JobOptions {
  explicit JobOptions(CLI::App* app) : remote(app) {
    app->add_option("id", id, "job id (from `rpgpe submit` or `rpgpe list`)")->required();
  }
  RemoteFlags remote;
  std::string id;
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

int RunDelete(const JobOptions& options) {
  return WithClient(options.remote, [&](CoordinatorClient& client, OutputFormat format) {
    if (absl::Status s = client.Delete(options.id); !s.ok()) return FailCall(s);
    if (format == OutputFormat::kJson) {
      std::cout << nlohmann::json{{"id", options.id}, {"deleted", true}}.dump() << std::endl;
    } else {
      std::cout << "job " << options.id << " deleted" << std::endl;
    }
    return kExitOk;
  });
}

int RunResume(const JobOptions& options) {
  return WithClient(options.remote, [&](CoordinatorClient& client, OutputFormat format) {
    absl::StatusOr<Job> job = client.Resume(options.id);
    if (!job.ok()) return FailCall(job.status());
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
  return WithClient(options.job.remote, [&](CoordinatorClient& client, OutputFormat format) {
    absl::StatusOr<Job> job = client.Fork(options.job.id, options.iterations, options.name);
    if (!job.ok()) return FailCall(job.status());
    if (format == OutputFormat::kJson) {
      std::cout << JobToJson(*job).dump() << std::endl;
    } else {
      std::cout << job->id << std::endl;
    }
    return kExitOk;
  });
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
