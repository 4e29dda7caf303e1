#include "common/rollout.h"

#include <bit>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace rpgpe {

namespace {

constexpr absl::string_view kBudgetTag = "(rollout_budget_ms)";

}  // namespace

absl::Status RolloutBudgetExceeded(absl::string_view env, SampleKind kind, int64_t iteration,
                                   int64_t index, int64_t budget_ms) {
  return absl::ResourceExhaustedError(
      absl::StrCat("environment '", env, "': sample ", index, " (",
                   kind == SampleKind::kTest ? "test" : "train", ", iteration ", iteration,
                   ") ran past its rollout budget of ", budget_ms, " ms ", kBudgetTag));
}

bool IsRolloutBudgetExceeded(const absl::Status& status) {
  return status.code() == absl::StatusCode::kResourceExhausted &&
         absl::EndsWith(status.message(), kBudgetTag);
}

bool SameResults(const std::vector<RolloutResult>& a, const std::vector<RolloutResult>& b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i) {
    if (std::bit_cast<uint64_t>(a[i].ret) != std::bit_cast<uint64_t>(b[i].ret) ||
        a[i].steps != b[i].steps) {
      return false;
    }
  }
  return true;
}

absl::StatusOr<std::unique_ptr<RolloutRunner>> RolloutRunner::Create(
    const RolloutProblem& problem) {
  if (problem.horizon < 1 || problem.horizon > kMaxHorizon) {
    return absl::InvalidArgumentError(
        absl::StrCat("horizon: must be in [1, ", kMaxHorizon, "], got ", problem.horizon));
  }
  if (!std::isfinite(problem.discount) || problem.discount <= 0.0 || problem.discount > 1.0) {
    return absl::InvalidArgumentError(
        absl::StrCat("discount: must be in (0, 1], got ", problem.discount));
  }
  absl::StatusOr<std::unique_ptr<Environment>> env =
      EnvironmentRegistry::Global().Create(problem.env);
  if (!env.ok()) return env.status();
  absl::StatusOr<std::unique_ptr<Policy>> policy = MakePolicy(problem.policy, problem.env.name);
  if (!policy.ok()) return policy.status();
  if ((*policy)->state_dim() != (*env)->state_dim() ||
      (*policy)->action_dim() != (*env)->action_dim()) {
    return absl::InvalidArgumentError(
        absl::StrCat("policy: state/action dimensions ", (*policy)->state_dim(), "/",
                     (*policy)->action_dim(), " do not match environment '", problem.env.name,
                     "' (", (*env)->state_dim(), "/", (*env)->action_dim(), ")"));
  }
  return std::unique_ptr<RolloutRunner>(
      new RolloutRunner(problem, *std::move(env), *std::move(policy)));
}

RolloutRunner::RolloutRunner(RolloutProblem problem, std::unique_ptr<Environment> env,
                             std::unique_ptr<Policy> policy)
    : problem_(std::move(problem)),
      env_(std::move(env)),
      policy_(std::move(policy)),
      state_(env_->state_dim()),
      action_(env_->action_dim()),
      theta_(policy_->num_params()) {}

absl::StatusOr<RolloutResult> RolloutRunner::Run(const Eigen::VectorXd& theta, RandomStream& rng) {
  if (theta.size() != num_params()) {
    return absl::InvalidArgumentError(
        absl::StrCat("theta: length must be ", num_params(), ", got ", theta.size()));
  }
  const auto non_finite = [this](const char* what, int step) {
    const std::string detail = env_->ErrorDetail();
    return absl::FailedPreconditionError(absl::StrCat(
        "environment '", problem_.env.name, "' produced a non-finite ", what, " at step ", step,
        detail.empty() ? " (theta may be too large)" : absl::StrCat(": ", detail)));
  };
  const int64_t budget_ms = problem_.rollout_budget_ms;
  const auto started = std::chrono::steady_clock::now();
  const auto past_budget = [&] {
    return budget_ms > 0 &&
           std::chrono::steady_clock::now() - started > std::chrono::milliseconds(budget_ms);
  };
  const auto over_budget = [&] {
    return absl::ResourceExhaustedError(absl::StrCat(
        "environment '", problem_.env.name, "': the rollout ran past its rollout budget of ",
        budget_ms, " ms ", kBudgetTag));
  };
  env_->Reset(rng, &state_);
  if (past_budget()) return over_budget();
  if (!state_.allFinite()) return non_finite("initial state", 0);

  RolloutResult result;
  double weight = 1.0;  // gamma^(t-1)
  for (int t = 1; t <= problem_.horizon; ++t) {
    policy_->Act(theta, state_, &action_);
    const StepOutcome outcome = env_->Step(action_, rng, &state_);
    if (past_budget()) return over_budget();
    if (!std::isfinite(outcome.reward)) return non_finite("reward", t);
    if (!state_.allFinite()) return non_finite("state", t);
    result.ret += weight * outcome.reward;
    result.steps = t;
    if (outcome.done) break;
    weight *= problem_.discount;
  }
  return result;
}

absl::StatusOr<RolloutResult> RolloutRunner::EvaluateSample(const SearchDistribution& dist,
                                                            Sampling sampling, SampleKind kind,
                                                            int64_t iteration, int64_t index) {
  if (dist.eta.size() != num_params() || dist.tau.size() != num_params()) {
    return absl::InvalidArgumentError(
        absl::StrCat("dist: eta and tau must have length d = ", num_params(), ", got ",
                     dist.eta.size(), " and ", dist.tau.size()));
  }
  const bool test = kind == SampleKind::kTest;
  // Test episodes are always i.i.d.: they estimate J, not a gradient.
  SampleTheta(dist, problem_.seed, iteration, index, test ? Sampling::kIid : sampling,
              test ? StreamId::kTestParameter : StreamId::kParameterNoise, theta_);
  RandomStream rng(problem_.seed, static_cast<uint64_t>(iteration), static_cast<uint64_t>(index),
                   test ? StreamId::kTestRollout : StreamId::kRollout);
  absl::StatusOr<RolloutResult> result = Run(theta_, rng);
  if (!result.ok() && IsRolloutBudgetExceeded(result.status())) {
    return RolloutBudgetExceeded(problem_.env.name, kind, iteration, index,
                                 problem_.rollout_budget_ms);
  }
  return result;
}

}  // namespace rpgpe
