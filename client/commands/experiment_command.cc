#include "client/commands/experiment_command.h"

#include <sys/utsname.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <ctime>
#include <fstream>
#include <iostream>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_replace.h"
#include "client/command.h"
#include "client/coordinator_client.h"
#include "common/env_plugin_loader.h"
#include "common/environment.h"
#include "experiments/experiment.h"
#include "experiments/job_runner.h"

namespace rpgpe {
namespace {

struct ExperimentFlags {
  explicit ExperimentFlags(CLI::App* app) : connection(app) {
    app->add_option("name", name,
                    "trajectories, one-step, lq, mountain-car, brush, learning-curves (lq, "
                    "mountain-car, brush), all (the paper's five) or head-to-head (the field's "
                    "PGPE against the paper's)")
        ->required();
    app->add_option("--runs", options.runs,
                    "runs per method and start (default: the paper's: 100 for one-step, 20 else)")
        ->check(CLI::Range(1, 10000));
    app->add_option("--out", options.out_dir, "output directory (default ./experiments)");
    app->add_option("--seed", options.seed, "experiment seed; per-run seeds derive from it")
        ->capture_default_str();
    app->add_flag("--local", local, "run the jobs in this process instead of on the coordinator")
        ->excludes(connection.coordinator_option());
    app->add_option("--jobs", jobs,
                    "jobs in flight at once (default: 64 on a coordinator, one per core locally)")
        ->check(CLI::Range(1, 100000));
    app->add_option("--lambda0", options.lambda0,
                    "override the paper's initial lambda in every job (sensitivity study)")
        ->check(CLI::Range(1e-8, 1e-2));
    app->add_flag("--no-plot", no_plot, "write the gnuplot scripts but do not run gnuplot");
    app->add_option("--x-axis", options.x_axis,
                    "learning curves against iterations, episodes (training rollouts) or "
                    "seconds (the jobs' wall time: not reproducible)")
        ->capture_default_str();
    app->add_option("--envs", options.envs,
                    "head-to-head: environments, comma-separated (default "
                    "lq,mountain-car,brush,cartpole)")
        ->delimiter(',');
    app->add_option("--pilot-runs", options.pilot_runs,
                    "head-to-head: pilot runs per variant that choose the reported runs (0: no "
                    "pilot; --runs or 100 runs)")
        ->check(CLI::Range(0, 10000))
        ->capture_default_str();
    app->add_option("--max-runs", options.max_runs,
                    "head-to-head: the most reported runs the pilot may choose")
        ->check(CLI::Range(20, 10000))
        ->capture_default_str();
    app->add_option("--plugin", plugins,
                    "environment plugin PATH.so to load in this process (repeatable): the jobs "
                    "are resolved here, and --local runs them here (head-to-head's cartpole: "
                    "build/plugins/cartpole.so)");
    app->add_option("--figure-format", figure_formats,
                    "figure formats, comma-separated: png (always drawn), svg, pdf")
        ->delimiter(',');
  }

  ConnectionFlags connection;

  std::string name;
  ExperimentOptions options;
  bool local = false;
  int jobs = 0;
  bool no_plot = false;
  std::vector<std::string> figure_formats;
  std::vector<std::string> plugins;
};

std::string Machine() {
  utsname u{};
  uname(&u);
  return absl::StrCat(u.sysname, " ", u.release, " ", u.machine, ", ",
                      std::thread::hardware_concurrency(), " hardware threads");
}

std::string Now() {
  const std::time_t t = std::time(nullptr);
  char buffer[64];
  std::strftime(buffer, sizeof(buffer), "%Y-%m-%d %H:%M UTC", std::gmtime(&t));
  return buffer;
}

int RunExperimentCommand(ExperimentFlags& flags, const std::string& command_line) {
  if (absl::Status s = LoadEnvironmentPlugins(flags.plugins, &EnvironmentRegistry::Global());
      !s.ok()) {
    return ReportError(s, kExitUsage);
  }
  flags.options.plot = !flags.no_plot;
  flags.options.figure_formats = {"png"};
  for (const std::string& f : flags.figure_formats) {
    if (f != "png") flags.options.figure_formats.push_back(f);
  }
  std::vector<std::string> names;
  if (flags.name == "all") {
    names = ExperimentNames();
  } else if (flags.name == "learning-curves") {
    names = {"lq", "mountain-car", "brush"};
  } else {
    names = {flags.name};
  }
  std::unique_ptr<JobRunner> runner;
  if (flags.local) {
    runner = NewLocalJobRunner(flags.jobs);
  } else {
    absl::StatusOr<std::unique_ptr<CoordinatorClient>> client =
        CoordinatorClient::Connect(flags.connection);
    if (!client.ok()) return ReportError(client.status(), kExitUsage);
    const std::string where = (*client)->address();
    runner = NewCoordinatorJobRunner(*std::move(client), where, flags.jobs > 0 ? flags.jobs : 64);
  }
  const auto start = std::chrono::steady_clock::now();
  std::vector<ExperimentReport> reports;
  for (const std::string& name : names) {
    absl::StatusOr<ExperimentReport> report =
        RunExperiment(name, *runner, flags.options, std::cerr);
    if (!report.ok()) return ReportError(report.status(), ExitCodeFor(report.status()));
    std::cerr << absl::StrFormat("experiment %s done in %.1f s\n", name, report->seconds);
    for (const ClaimResult& c : report->claims) {
      std::cout << name << ": " << c.claim << ": " << c.verdict << " (" << c.Measured() << ")\n";
    }
    // The experiment's own summary, its figures relative to its directory.
    std::ofstream own(flags.options.out_dir + "/" + name + "/summary.md", std::ios::trunc);
    own << "## " << report->title << "\n\n"
        << absl::StrReplaceAll(report->markdown, {{"@DIR@", ""}});
    reports.push_back(std::move(*report));
  }
  const double total =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();

  std::string md =
      absl::StrCat("# rpgpe experiments\n\n", "- command: `", command_line, "`\n",
                   "- runner: ", runner->Describe(), "\n", "- machine: ", Machine(), "\n",
                   "- date: ", Now(), "\n", absl::StrFormat("- wall time: %.1f s\n", total),
                   "- experiment seed: ", flags.options.seed, "\n\n");
  for (const ExperimentReport& r : reports) {
    absl::StrAppend(&md, "## ", r.title, "\n\n",
                    absl::StrFormat("Wall time: %.1f s.\n\n", r.seconds),
                    absl::StrReplaceAll(r.markdown, {{"@DIR@", r.name + "/"}}), "\n");
  }
  const std::string summary = flags.options.out_dir + "/summary.md";
  std::ofstream out(summary, std::ios::trunc);
  out << md;
  out.close();
  if (!out) {
    return ReportError(absl::DataLossError(absl::StrCat("cannot write ", summary)), kExitFailure);
  }
  std::cerr << absl::StrFormat("summary in %s (%.1f s)\n", summary, total);
  return kExitOk;
}

}  // namespace

void RegisterExperimentCommand(CLI::App& app) {
  CLI::App* sub = app.add_subcommand("experiment", "Run the paper's experiments (section 4)");
  auto flags = std::make_shared<ExperimentFlags>(sub);
  SetRunCallback(sub, [flags, sub]() {
    std::vector<std::string> words = {"rpgpe", "experiment", flags->name};
    if (flags->options.runs > 0) words.push_back(absl::StrCat("--runs ", flags->options.runs));
    words.push_back("--out " + flags->options.out_dir);
    words.push_back(absl::StrCat("--seed ", flags->options.seed));
    words.push_back(flags->local ? "--local"
                                 : "--coordinator " + flags->connection.options().address);
    if (flags->jobs > 0) words.push_back(absl::StrCat("--jobs ", flags->jobs));
    if (flags->no_plot) words.push_back("--no-plot");
    if (flags->options.x_axis != "iterations") words.push_back("--x-axis " + flags->options.x_axis);
    if (!flags->figure_formats.empty()) {
      words.push_back("--figure-format " + absl::StrJoin(flags->figure_formats, ","));
    }
    for (const std::string& p : flags->plugins) words.push_back("--plugin " + p);
    if (!flags->options.envs.empty()) {
      words.push_back("--envs " + absl::StrJoin(flags->options.envs, ","));
    }
    if (flags->name == "head-to-head") {
      words.push_back(absl::StrCat("--pilot-runs ", flags->options.pilot_runs));
      words.push_back(absl::StrCat("--max-runs ", flags->options.max_runs));
    }
    if (flags->options.lambda0 > 0) {
      words.push_back(absl::StrCat("--lambda0 ", flags->options.lambda0));
    }
    (void)sub;
    return RunExperimentCommand(*flags, absl::StrJoin(words, " "));
  });
}

}  // namespace rpgpe
