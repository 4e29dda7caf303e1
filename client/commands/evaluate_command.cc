#include "client/commands/evaluate_command.h"

#include <algorithm>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "client/command.h"
#include "client/job_flags.h"
#include "client/output/output.h"
#include "common/env_plugin_loader.h"
#include "common/environment.h"
#include "common/exported_policy.h"
#include "common/job_spec.h"
#include "common/random.h"
#include "common/rollout.h"
#include "common/text.h"
#include "proto/convert.h"
#include "proto/policy_file.h"

namespace rpgpe {
namespace {

struct EvaluateOptions {
  // Registers the problem flags and evaluate's own flags on `app`.
  explicit EvaluateOptions(CLI::App* app) : problem(app, JobFlagSet::kProblem) {
    theta_option =
        app->add_option("--theta", theta, "policy parameters (d entries)")->type_name("V1,V2,...");
    policy_file_option =
        app->add_option("--policy-file", policy_file,
                        "a policy file from `rpgpe export` (docs/policy-file.md): its "
                        "environment, policy, normalizer and eta; not with --theta or the "
                        "problem flags")
            ->type_name("FILE")
            ->excludes(theta_option);
    app->add_flag("--test", test,
                  "with --policy-file: run the job's test of the file's distribution again "
                  "(theta ~ N(eta, tau^2) on the test streams of the file's iteration): with "
                  "--episodes equal to the job's test_episodes (the default then), exactly the "
                  "job's test return");
    app->add_option("--plugin", plugins,
                    "environment plugin PATH.so to load (repeatable), for a plugin's "
                    "environment");
    app->add_option("--episodes", episodes,
                    "number of episodes (default 100; with --test, the job's test_episodes)")
        ->type_name("E");
    MarkGlobalFlag(app->add_option("--output", output,
                                   OutputFormatHelp({OutputFormat::kText, OutputFormat::kJson}))
                       ->type_name("FORMAT"));
  }

  JobFlags problem;
  std::string theta;
  CLI::Option* theta_option = nullptr;
  std::string policy_file;
  CLI::Option* policy_file_option = nullptr;
  bool test = false;
  std::vector<std::string> plugins;
  std::string episodes;
  std::string output = "text";
};

absl::StatusOr<int32_t> ParseEpisodes(const std::string& text, int32_t default_episodes) {
  if (text.empty()) return default_episodes;
  absl::StatusOr<int32_t> episodes = ParseInt32("--episodes", text);
  if (!episodes.ok()) return episodes.status();
  if (*episodes < 1 || *episodes > kMaxTestEpisodes) {
    return absl::InvalidArgumentError(
        absl::StrCat("episodes: must be in [1, ", kMaxTestEpisodes, "], got ", *episodes));
  }
  return *episodes;
}

void PrintMean(OutputFormat format, int episodes, double mean, const ExportedPolicy* policy,
               bool test) {
  if (format == OutputFormat::kJson) {
    nlohmann::json j;
    j["episodes"] = episodes;
    j["mean_return"] = mean;
    if (policy != nullptr) {
      j["mode"] = test ? "test" : "mean-policy";
      j["job_id"] = policy->job_id;
      j["iteration"] = policy->iteration;
      j["job_test_return"] =
          policy->test_return.has_value() ? nlohmann::json(*policy->test_return) : nlohmann::json();
    }
    std::cout << j.dump() << std::endl;
    return;
  }
  std::cout << absl::StrFormat("mean return over %d episodes: %.6g", episodes, mean);
  if (policy != nullptr && test && policy->test_return.has_value()) {
    std::cout << absl::StrFormat(" (the job's test at iteration %d: %.6g)", policy->iteration,
                                 *policy->test_return);
  }
  std::cout << std::endl;
}

// The problem flags `--policy-file` takes: the environment's name (it must
// be the file's), its parameters, the streams' seed and the horizon, each
// overriding the file's.
bool OverridesPolicyFile(const std::string& flag) {
  return flag == "--env" || flag == "--env-param" || flag == "--seed" || flag == "--horizon";
}

// `--policy-file FILE`: the exported policy on this build's environment.
int RunPolicyFile(const EvaluateOptions& options, OutputFormat format) {
  std::vector<std::string> refused;
  for (const std::string& flag : options.problem.GivenFlags()) {
    if (!OverridesPolicyFile(flag)) refused.push_back(flag);
  }
  if (!refused.empty()) {
    return ReportError(
        absl::InvalidArgumentError(absl::StrCat(
            "--policy-file: the file says the policy and the problem; not with ",
            absl::StrJoin(refused, ", "), " (it takes --env, --env-param, --seed and --horizon)")),
        kExitUsage);
  }
  if (absl::Status s = LoadEnvironmentPlugins(options.plugins, &EnvironmentRegistry::Global());
      !s.ok()) {
    return ReportError(s, ExitCodeFor(s));
  }
  absl::StatusOr<std::string> text =
      ReadFlagFile("--policy-file", options.policy_file, kMaxPolicyFileBytes);
  if (!text.ok()) return ReportError(text.status(), kExitUsage);
  absl::StatusOr<ExportedPolicy> policy = PolicyFileFromJson(*text);
  if (!policy.ok()) {
    return ReportError(absl::InvalidArgumentError(absl::StrCat(
                           "--policy-file ", options.policy_file, ": ", policy.status().message())),
                       kExitUsage);
  }
  // The overrides: the same job's policy on another parameter setting,
  // other streams or another horizon (no longer the job's own test).
  absl::StatusOr<v1::JobSpec> flags = options.problem.ToProto();
  if (!flags.ok()) return ReportError(flags.status(), kExitUsage);
  if (options.problem.Given("--env") && flags->env().name() != policy->problem.env.name) {
    return ReportError(
        absl::InvalidArgumentError(absl::StrCat("env.name: the policy file's environment is ",
                                                QuoteForMessage(policy->problem.env.name), ", not ",
                                                QuoteForMessage(flags->env().name()))),
        kExitUsage);
  }
  const RolloutProblem file_problem = policy->problem;
  for (const auto& [name, value] : flags->env().params()) policy->problem.env.params[name] = value;
  if (options.problem.Given("--seed")) policy->problem.seed = flags->seed();
  if (options.problem.Given("--horizon")) {
    policy->problem.horizon = flags->horizon();
    // A longer episode gets at least the default budget of its length.
    policy->problem.rollout_budget_ms =
        std::max(policy->problem.rollout_budget_ms, DefaultRolloutBudgetMs(flags->horizon()));
  }
  if (policy->problem.env.params != file_problem.env.params ||
      policy->problem.seed != file_problem.seed ||
      policy->problem.horizon != file_problem.horizon) {
    policy->test_return.reset();  // not the job's test any more
  }
  if (!EnvironmentRegistry::Global().Info(policy->problem.env.name).ok()) {
    return ReportError(
        absl::FailedPreconditionError(absl::StrCat(
            "environment ", QuoteForMessage(policy->problem.env.name),
            " of the policy file is not built in; load its plugin with --plugin PATH.so")),
        kExitFailure);
  }
  const int32_t default_episodes =
      options.test && policy->test_episodes > 0 ? policy->test_episodes : 100;
  absl::StatusOr<int32_t> episodes = ParseEpisodes(options.episodes, default_episodes);
  if (!episodes.ok()) return ReportError(episodes.status(), kExitUsage);
  absl::StatusOr<double> mean = options.test ? RunTestEpisodes(*policy, *episodes)
                                             : RunMeanPolicyEpisodes(*policy, *episodes);
  if (!mean.ok()) return ReportError(mean.status(), ExitCodeFor(mean.status()));
  PrintMean(format, *episodes, *mean, &*policy, options.test);
  return kExitOk;
}

int RunEvaluate(const EvaluateOptions& options) {
  absl::StatusOr<OutputFormat> format = ParseOutputFormat("--output", options.output);
  if (!format.ok()) return ReportError(format.status(), kExitUsage);
  if (options.policy_file_option->count() > 0) return RunPolicyFile(options, *format);
  if (options.test) {
    return ReportError(absl::InvalidArgumentError("--test: only with --policy-file"), kExitUsage);
  }
  if (absl::Status s = LoadEnvironmentPlugins(options.plugins, &EnvironmentRegistry::Global());
      !s.ok()) {
    return ReportError(s, ExitCodeFor(s));
  }
  // Resolves the environment's defaults and validates env, policy, horizon
  // and discount exactly as for a job.
  absl::StatusOr<JobSpec> spec = options.problem.Resolve();
  if (!spec.ok()) return ReportError(spec.status(), kExitUsage);

  absl::StatusOr<int32_t> episodes = ParseEpisodes(options.episodes, 100);
  if (!episodes.ok()) return ReportError(episodes.status(), kExitUsage);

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
  PrintMean(*format, *episodes, sum / *episodes, nullptr, false);
  return kExitOk;
}

}  // namespace

void RegisterEvaluateCommand(CLI::App& app) {
  CLI::App* sub =
      app.add_subcommand("evaluate",
                         "Mean discounted return of a deterministic policy theta, or of an "
                         "exported policy (--policy-file)");
  auto options = std::make_shared<EvaluateOptions>(sub);
  SetRunCallback(sub, [options]() { return RunEvaluate(*options); });
}

}  // namespace rpgpe
