#include "client/commands/local_command.h"

#include <fstream>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "client/command.h"
#include "client/job_flags.h"
#include "client/output/output.h"
#include "client/output/tensorboard.h"
#include "client/output/tensorboard_history.h"
#include "common/env_plugin_loader.h"
#include "common/rollout_backend.h"
#include "common/trainer.h"
#include "proto/convert.h"

namespace rpgpe {
namespace {

struct LocalOptions {
  // Registers the job flags and local's own flags on `app`.
  explicit LocalOptions(CLI::App* app) : job(app) {
    app->add_option("--threads", threads, "rollout threads (default 0: one per hardware thread)")
        ->type_name("K");
    app->add_option("--estimator-threads", estimator_threads,
                    "threads that compute the gradient estimate (default 0: one per hardware "
                    "thread; the history does not depend on it)")
        ->type_name("K");
    MarkGlobalFlag(app->add_option("--output", output,
                                   OutputFormatHelp({OutputFormat::kText, OutputFormat::kJson}))
                       ->type_name("FORMAT"));
    app->add_option("--plugin", plugins,
                    "environment plugin PATH.so to load (repeatable); runs in this process")
        ->type_name("PATH")
        ->expected(1)
        ->allow_extra_args(false)
        ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
    trace_option = app->add_option("--trace", trace, "write per-iteration samples as JSON lines")
                       ->type_name("FILE");
    app->add_option("--tensorboard-dir", tensorboard_dir,
                    "also write the learning curves to a TensorBoard event file in DIR (created "
                    "when missing; docs/observability.md)")
        ->type_name("DIR");
  }

  JobFlags job;
  std::string threads = "0";
  std::string estimator_threads = "0";
  std::string output = "text";
  std::string trace;
  std::string tensorboard_dir;
  std::vector<std::string> plugins;
  CLI::Option* trace_option = nullptr;
};

int RunLocal(const LocalOptions& options) {
  // Before the spec is resolved: it names the plugins' environments.
  if (absl::Status s = LoadEnvironmentPlugins(options.plugins, &EnvironmentRegistry::Global());
      !s.ok()) {
    return ReportError(s, kExitUsage);
  }
  absl::StatusOr<JobSpec> spec = options.job.Resolve();
  if (!spec.ok()) return ReportError(spec.status(), kExitUsage);

  absl::StatusOr<int32_t> threads = ParseInt32("--threads", options.threads);
  if (!threads.ok()) return ReportError(threads.status(), kExitUsage);
  if (*threads < 0) {
    return ReportError(absl::InvalidArgumentError(absl::StrCat(
                           "--threads: must be >= 0 (0: one per hardware thread), got ", *threads)),
                       kExitUsage);
  }
  absl::StatusOr<int32_t> estimator_threads =
      ParseInt32("--estimator-threads", options.estimator_threads);
  if (!estimator_threads.ok()) return ReportError(estimator_threads.status(), kExitUsage);
  if (*estimator_threads < 0 || *estimator_threads > 4096) {
    return ReportError(
        absl::InvalidArgumentError(absl::StrCat("--estimator-threads: must be in [0, 4096] (0: one "
                                                "per hardware thread), got ",
                                                *estimator_threads)),
        kExitUsage);
  }
  absl::StatusOr<OutputFormat> format = ParseOutputFormat("--output", options.output);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);

  std::ofstream trace;
  const bool tracing = options.trace_option->count() > 0;
  if (tracing) {
    trace.open(options.trace, std::ios::out | std::ios::trunc);
    if (!trace) {
      return ReportError(absl::InvalidArgumentError(absl::StrCat("--trace: cannot open '",
                                                                 options.trace, "' for writing")),
                         kExitUsage);
    }
  }

  std::unique_ptr<TensorBoardWriter> tensorboard;
  if (!options.tensorboard_dir.empty()) {
    absl::StatusOr<std::unique_ptr<TensorBoardWriter>> writer =
        TensorBoardWriter::Open(options.tensorboard_dir, UnixSecondsNow(), EventFileHost());
    if (!writer.ok()) return ReportError(writer.status(), kExitUsage);
    tensorboard = *std::move(writer);
  }

  InProcessBackend backend(*threads);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(*spec, &backend);
  if (!trainer.ok()) return ReportError(trainer.status(), ExitCodeFor(trainer.status()));
  ThreadPool estimator_pool(*estimator_threads);  // 0: hardware_concurrency
  (*trainer)->set_estimator_pool(&estimator_pool);

  TrainerState state = (*trainer)->InitialState();
  const IterationObserver observer = [&](const IterationRecord& record,
                                         const TrainerState&) -> absl::Status {
    if (*format == OutputFormat::kJson) {
      std::cout << RecordToJson(record, /*include_timing=*/true).dump() << std::endl;
    } else {
      std::cout << FormatIterationText(record) << std::endl;
    }
    if (tensorboard) {
      if (absl::Status s = tensorboard->Write(record, UnixSecondsNow()); !s.ok()) return s;
    }
    if (tracing) {
      trace << TraceToJson(record, spec->problem.seed, spec->samples, spec->sampling).dump()
            << '\n';
      if (!trace.flush()) {
        return absl::DataLossError(absl::StrCat("--trace: cannot write to '", options.trace, "'"));
      }
    }
    return absl::OkStatus();
  };
  absl::StatusOr<TrainingResult> result = (*trainer)->Run(&state, observer);
  if (!result.ok()) return ReportError(result.status(), kExitFailure);
  if (tensorboard) {
    if (absl::Status s = tensorboard->Close(); !s.ok()) return ReportError(s, kExitFailure);
  }

  if (*format == OutputFormat::kJson) {
    std::cout << ResultToJson(*result, spec->test_episodes > 0).dump() << std::endl;
  } else {
    std::cout << FormatResultText(*result, spec->test_episodes) << std::endl;
  }
  return kExitOk;
}

}  // namespace

void RegisterLocalCommand(CLI::App& app) {
  CLI::App* sub = app.add_subcommand("local", "Train a job in this process");
  sub->footer(absl::StrCat(kIterationColumnsHelp,
                           "--output json prints one {\"type\": \"iteration\", ...} line per "
                           "iteration, then one {\"type\": \"result\", ...} line "
                           "(docs/cli-output.md).\n"));
  auto options = std::make_shared<LocalOptions>(sub);
  SetRunCallback(sub, [options]() { return RunLocal(*options); });
}

}  // namespace rpgpe
