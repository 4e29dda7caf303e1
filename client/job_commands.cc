#include "client/job_commands.h"

#include <cstdint>
#include <string>

#include "client/command.h"
#include "client/job_control.h"
#include "client/remote_flags.h"
#include "common/job_spec.h"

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
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return DeleteCommand(jobs, options.id, io);
  });
}

int RunResume(const JobOptions& options) {
  return WithClient(options.remote, [&](JobService& jobs, const CommandIo& io) {
    return ResumeCommand(jobs, options.id, io);
  });
}

int RunFork(const ForkOptions& options) {
  return WithClient(options.job.remote, [&](JobService& jobs, const CommandIo& io) {
    return ForkCommand(jobs, options.job.id, options.iterations, options.name, io);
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
