#include "client/commands/evaluate_command.h"

#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/command.h"
#include "client/job_flags.h"
#include "client/output/output.h"
#include "common/job_spec.h"
#include "common/random.h"
#include "common/rollout.h"
#include "proto/convert.h"

namespace rpgpe {
namespace {

struct EvaluateOptions {
  // Registers the problem flags and evaluate's own flags on `app`.
  explicit EvaluateOptions(CLI::App* app) : problem(app, JobFlagSet::kProblem) {
    theta_option =
        app->add_option("--theta", theta, "policy parameters (d entries)")->type_name("V1,V2,...");
    app->add_option("--episodes", episodes, "number of episodes (default 100)")->type_name("E");
    MarkGlobalFlag(app->add_option("--output", output,
                                   OutputFormatHelp({OutputFormat::kText, OutputFormat::kJson}))
                       ->type_name("FORMAT"));
  }

  JobFlags problem;
  std::string theta;
  CLI::Option* theta_option = nullptr;
  std::string episodes = "100";
  std::string output = "text";
};

int RunEvaluate(const EvaluateOptions& options) {
  // Resolves the environment's defaults and validates env, policy, horizon
  // and discount exactly as for a job.
  absl::StatusOr<JobSpec> spec = options.problem.Resolve();
  if (!spec.ok()) return ReportError(spec.status(), kExitUsage);

  absl::StatusOr<int32_t> episodes = ParseInt32("--episodes", options.episodes);
  if (!episodes.ok()) return ReportError(episodes.status(), kExitUsage);
  if (*episodes < 1 || *episodes > kMaxTestEpisodes) {
    return ReportError(absl::InvalidArgumentError(absl::StrCat(
                           "episodes: must be in [1, ", kMaxTestEpisodes, "], got ", *episodes)),
                       kExitUsage);
  }
  absl::StatusOr<OutputFormat> format = ParseOutputFormat("--output", options.output);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);

  if (options.theta_option->count() == 0) {
    return ReportError(
        absl::InvalidArgumentError("theta: required (--theta V1,V2,... with one entry per policy "
                                   "parameter)"),
        kExitUsage);
  }
  absl::StatusOr<std::vector<double>> values = ParseDoubleList("--theta", options.theta);
  if (!values.ok()) return ReportError(values.status(), kExitUsage);

  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(spec->problem);
  if (!runner.ok()) return ReportError(runner.status(), ExitCodeFor(runner.status()));
  const int d = (*runner)->num_params();
  if (static_cast<int>(values->size()) != d) {
    return ReportError(absl::InvalidArgumentError(
                           absl::StrCat("theta: must have d = ", d, " entries for ",
                                        spec->problem.env.name, "'s policy, got ", values->size())),
                       kExitUsage);
  }
  const Eigen::VectorXd theta = Eigen::Map<const Eigen::VectorXd>(values->data(), d);

  double sum = 0.0;
  for (int e = 0; e < *episodes; ++e) {
    RandomStream rng(spec->problem.seed, 0, e, StreamId::kTestRollout);
    absl::StatusOr<RolloutResult> result = (*runner)->Run(theta, rng);
    if (!result.ok()) return ReportError(result.status(), kExitFailure);
    sum += result->ret;
  }
  const double mean = sum / *episodes;

  if (*format == OutputFormat::kJson) {
    nlohmann::json j;
    j["episodes"] = *episodes;
    j["mean_return"] = mean;
    std::cout << j.dump() << std::endl;
  } else {
    std::cout << absl::StrFormat("mean return over %d episodes: %.6g", *episodes, mean)
              << std::endl;
  }
  return kExitOk;
}

}  // namespace

void RegisterEvaluateCommand(CLI::App& app) {
  CLI::App* sub =
      app.add_subcommand("evaluate", "Mean discounted return of a deterministic policy theta");
  auto options = std::make_shared<EvaluateOptions>(sub);
  SetRunCallback(sub, [options]() { return RunEvaluate(*options); });
}

}  // namespace rpgpe
