#include "common/exported_policy.h"

#include <cmath>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/environment_fingerprint.h"
#include "common/job_spec.h"
#include "common/random.h"
#include "common/text.h"

namespace rpgpe {

std::string ExportSourceName(ExportSource source) {
  switch (source) {
    case ExportSource::kFinal:
      return "final";
    case ExportSource::kCurrent:
      return "current";
    case ExportSource::kBest:
      return "best";
    case ExportSource::kIteration:
      return "iteration";
  }
  return "final";
}

absl::StatusOr<ExportSource> ParseExportSource(absl::string_view text, absl::string_view field) {
  for (ExportSource s : {ExportSource::kFinal, ExportSource::kCurrent, ExportSource::kBest,
                         ExportSource::kIteration}) {
    if (text == ExportSourceName(s)) return s;
  }
  return absl::InvalidArgumentError(absl::StrCat(field, ": unknown ", QuoteForMessage(text),
                                                 "; accepted: final, current, best, iteration"));
}

absl::Status ValidateExportedPolicy(const ExportedPolicy& policy) {
  if (absl::Status s = ValidateEnvironmentInfo(policy.environment); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("environment.", s.message()));
  }
  if (policy.problem.env.name != policy.environment.name) {
    return absl::InvalidArgumentError(
        absl::StrCat("problem.env.name: ", QuoteForMessage(policy.problem.env.name),
                     " is not the descriptor's ", QuoteForMessage(policy.environment.name)));
  }
  absl::StatusOr<int> d = PolicyDimension(policy.problem.policy, policy.environment);
  if (!d.ok()) return absl::InvalidArgumentError(absl::StrCat("problem.", d.status().message()));
  for (const auto& [name, values] :
       {std::pair<const char*, const Eigen::VectorXd*>{"eta", &policy.dist.eta},
        {"tau", &policy.dist.tau}}) {
    if (values->size() != *d) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, ": must have d = ", *d, " entries, got ", values->size()));
    }
  }
  for (Eigen::Index i = 0; i < policy.dist.eta.size(); ++i) {
    if (!std::isfinite(policy.dist.eta[i])) {
      return absl::InvalidArgumentError(
          absl::StrCat("eta[", i, "]: must be finite, got ", policy.dist.eta[i]));
    }
    if (!std::isfinite(policy.dist.tau[i]) || policy.dist.tau[i] <= 0.0) {
      return absl::InvalidArgumentError(
          absl::StrCat("tau[", i, "]: must be finite and > 0, got ", policy.dist.tau[i]));
    }
  }
  const bool running = policy.problem.obs_norm == ObsNorm::kRunning;
  if (running != policy.normalizer.has_value()) {
    return absl::InvalidArgumentError(
        running ? "obs_mean: a policy with obs_norm running needs its normalizer (obs_mean, "
                  "obs_std)"
                : "obs_mean: only a policy with obs_norm running has a normalizer");
  }
  if (running && policy.normalizer->dim() != policy.environment.state_dim) {
    return absl::InvalidArgumentError(
        absl::StrCat("obs_mean: must have state_dim = ", policy.environment.state_dim,
                     " entries, got ", policy.normalizer->dim()));
  }
  if (policy.test_episodes < 0 || policy.test_episodes > kMaxTestEpisodes) {
    return absl::InvalidArgumentError(absl::StrCat(
        "test_episodes: must be in [0, ", kMaxTestEpisodes, "], got ", policy.test_episodes));
  }
  if (policy.iteration < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("iteration: must be >= 0, got ", policy.iteration));
  }
  return absl::OkStatus();
}

PolicyActor::PolicyActor(std::unique_ptr<Policy> policy, const EnvironmentInfo& env,
                         std::optional<ObservationNormalizer> normalizer, Eigen::VectorXd eta)
    : policy_(std::move(policy)),
      actions_(env),
      normalizer_(std::move(normalizer)),
      eta_(std::move(eta)),
      input_(env.state_dim),
      output_(policy_->action_dim()) {}

absl::StatusOr<std::unique_ptr<PolicyActor>> PolicyActor::Create(const ExportedPolicy& policy) {
  if (absl::Status s = ValidateExportedPolicy(policy); !s.ok()) return s;
  absl::StatusOr<std::unique_ptr<Policy>> built =
      MakePolicy(policy.problem.policy, policy.environment);
  if (!built.ok()) return built.status();
  return std::unique_ptr<PolicyActor>(
      new PolicyActor(*std::move(built), policy.environment, policy.normalizer, policy.dist.eta));
}

void PolicyActor::Output(const Eigen::VectorXd& theta, const Eigen::VectorXd& state,
                         Eigen::VectorXd* output) {
  if (normalizer_.has_value()) {
    normalizer_->Apply(state, &input_);
    policy_->Act(theta, input_, output);
  } else {
    policy_->Act(theta, state, output);
  }
}

void PolicyActor::Act(const Eigen::VectorXd& theta, const Eigen::VectorXd& state,
                      Eigen::VectorXd* action) {
  if (actions_.identity()) {
    Output(theta, state, action);
    return;
  }
  Output(theta, state, &output_);
  actions_.Apply(output_, action);
}

namespace {

// A runner for the file's environment as registered here, refused when the
// registered build is not the one the job trained on.
absl::StatusOr<std::unique_ptr<RolloutRunner>> RunnerFor(const ExportedPolicy& policy,
                                                         int episodes) {
  if (absl::Status s = ValidateExportedPolicy(policy); !s.ok()) return s;
  if (episodes < 1 || episodes > kMaxTestEpisodes) {
    return absl::InvalidArgumentError(
        absl::StrCat("episodes: must be in [1, ", kMaxTestEpisodes, "], got ", episodes));
  }
  const std::string& name = policy.problem.env.name;
  // The registered descriptor must be the file's in what the policy and the
  // action map depend on, fingerprint or not.
  absl::StatusOr<EnvironmentInfo> registered = EnvironmentRegistry::Global().Info(name);
  if (!registered.ok()) return registered.status();
  const EnvironmentInfo& file = policy.environment;
  if (registered->version != file.version || registered->state_dim != file.state_dim ||
      registered->action_dim != file.action_dim ||
      registered->discrete_actions != file.discrete_actions ||
      registered->action_low != file.action_low || registered->action_high != file.action_high) {
    return absl::FailedPreconditionError(absl::StrCat(
        "environment ", QuoteForMessage(name), ": this build's descriptor (version ",
        QuoteForMessage(registered->version), ", state_dim ", registered->state_dim,
        ", action_dim ", registered->action_dim, ", discrete_actions ",
        registered->discrete_actions, ") is not the one the policy was trained on (version ",
        QuoteForMessage(file.version), ", state_dim ", file.state_dim, ", action_dim ",
        file.action_dim, ", discrete_actions ", file.discrete_actions,
        ", or other action bounds)"));
  }
  if (!policy.environment.fingerprint.empty()) {
    absl::StatusOr<std::string> here = EnvironmentFingerprint(name);
    if (!here.ok()) return here.status();
    if (*here != policy.environment.fingerprint) {
      return absl::FailedPreconditionError(
          absl::StrCat("environment ", QuoteForMessage(name), ": this build's fingerprint is ",
                       *here, ", the policy was trained on ", policy.environment.fingerprint,
                       " (another build of the environment; its returns would not compare)"));
    }
  }
  return RolloutRunner::Create(policy.problem);
}

const ObservationNormalizer* NormalizerOf(const ExportedPolicy& policy) {
  return policy.normalizer.has_value() ? &*policy.normalizer : nullptr;
}

}  // namespace

absl::StatusOr<double> RunTestEpisodes(const ExportedPolicy& policy, int episodes) {
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RunnerFor(policy, episodes);
  if (!runner.ok()) return runner.status();
  // Trainer::TestReturn's sum, in episode order.
  double sum = 0.0;
  for (int e = 0; e < episodes; ++e) {
    absl::StatusOr<RolloutResult> result = (*runner)->EvaluateSample(
        policy.dist, Sampling::kIid, SampleKind::kTest, policy.iteration, e, NormalizerOf(policy));
    if (!result.ok()) return result.status();
    sum += result->ret;
  }
  return sum / episodes;
}

absl::StatusOr<double> RunMeanPolicyEpisodes(const ExportedPolicy& policy, int episodes) {
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RunnerFor(policy, episodes);
  if (!runner.ok()) return runner.status();
  double sum = 0.0;
  for (int e = 0; e < episodes; ++e) {
    RandomStream rng(policy.problem.seed, policy.iteration, e, StreamId::kTestRollout);
    absl::StatusOr<RolloutResult> result =
        (*runner)->Run(policy.dist.eta, rng, NormalizerOf(policy));
    if (!result.ok()) return result.status();
    sum += result->ret;
  }
  return sum / episodes;
}

}  // namespace rpgpe
