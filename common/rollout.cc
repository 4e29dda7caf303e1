#include "common/rollout.h"

#include <algorithm>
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

// ReturnBounds. The worker computes ret = fl(sum_t fl(w_t r_t)), t = 1..n,
// n <= T (the episode may end early), with w_1 = 1, w_{t+1} = fl(w_t gamma),
// so 0 <= w_t <= 1, and every r_t in [reward_min, reward_max]. Let
// H = max(0, reward_max) and L = min(0, reward_min).
//
// Upper side. Rounding is monotone: w_t >= 0 and r_t <= H give
// fl(w_t r_t) <= fl(w_t H), a sum rounded step by step is monotone in each
// term, and adding a term fl(w_t H) >= 0 never lowers it. So ret is at most
// the same loop run with r_t = H for all T steps, U = fl(sum fl(w_t H)).
// Its error: w_t = gamma^(t-1) (1 + d)^(t-1), one more rounding for the
// product, and at most T - 1 additions of non-negative terms, each |d| <= u
// = 2^-53, so U <= H S (1 + u)^(2T) <= H S (1 + gamma_2T) with
// S = sum_{t<T} gamma^t <= T and gamma_n = n u / (1 - n u) < 2.0001 T u for
// T <= kMaxHorizon: U <= H S + 2.0001 T u T H. Our own S (the same loop)
// and the product H S carry the same relative error once more, so
//   high = H S + slack(H), slack(R) = 8 T u T R,
// twice the 4 T u T R that both errors together can reach (weights that
// underflow to subnormals add absolute errors near 2^-1074 H per step, far
// below it; H S overflowing gives +inf, no bound). Symmetrically
// low = L S - slack(|L|). The sides are separate: a half-infinite range
// ([-inf, 0], say) still bounds its finite side, and H = 0 gives high = 0
// exactly (a sum of non-positive terms stays <= 0).
ReturnInterval ReturnBounds(const EnvironmentInfo& info, int horizon, double discount) {
  constexpr double kU = 0x1.0p-53;
  double sum_of_weights = 0.0;  // S, as RolloutRunner::Run sums its weights
  double weight = 1.0;
  for (int t = 1; t <= horizon; ++t) {
    sum_of_weights += weight;
    weight *= discount;
  }
  const double t = static_cast<double>(horizon);
  const double high_reward = std::max(0.0, info.reward_max);
  const double low_reward = std::min(0.0, info.reward_min);
  const auto slack = [&](double r) { return 8.0 * t * kU * t * r; };
  return {.low = low_reward * sum_of_weights - slack(-low_reward),
          .high = high_reward * sum_of_weights + slack(high_reward)};
}

bool SameResults(const std::vector<RolloutResult>& a, const std::vector<RolloutResult>& b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i) {
    if (std::bit_cast<uint64_t>(a[i].ret) != std::bit_cast<uint64_t>(b[i].ret) ||
        a[i].steps != b[i].steps || !a[i].obs.SameAs(b[i].obs)) {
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
  absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(problem.env.name);
  if (!info.ok()) return info.status();
  absl::StatusOr<std::unique_ptr<Policy>> policy = MakePolicy(problem.policy, *info);
  if (!policy.ok()) return policy.status();
  ActionMap actions(*info);
  if ((*policy)->state_dim() != (*env)->state_dim() ||
      (*policy)->action_dim() != actions.policy_outputs() ||
      actions.action_dim() != (*env)->action_dim()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "policy: state/output dimensions ", (*policy)->state_dim(), "/", (*policy)->action_dim(),
        " do not match environment '", problem.env.name, "' (state ", (*env)->state_dim(),
        ", action ", (*env)->action_dim(), ", policy outputs ", actions.policy_outputs(), ")"));
  }
  return std::unique_ptr<RolloutRunner>(
      new RolloutRunner(problem, *std::move(env), *std::move(policy), std::move(actions)));
}

RolloutRunner::RolloutRunner(RolloutProblem problem, std::unique_ptr<Environment> env,
                             std::unique_ptr<Policy> policy, ActionMap actions)
    : problem_(std::move(problem)),
      env_(std::move(env)),
      policy_(std::move(policy)),
      actions_(std::move(actions)),
      state_(env_->state_dim()),
      output_(policy_->action_dim()),
      action_(env_->action_dim()),
      theta_(policy_->num_params()),
      normalized_(env_->state_dim()) {}

absl::StatusOr<RolloutResult> RolloutRunner::Run(const Eigen::VectorXd& theta, RandomStream& rng,
                                                 const ObservationNormalizer* normalizer,
                                                 ObservationSums* sums) {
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
    if (sums != nullptr) {
      if (!sums->Add(state_)) {
        return absl::FailedPreconditionError(ObservationOverflowMessage(problem_.env.name, t - 1));
      }
    }
    const Eigen::VectorXd* input = &state_;
    if (normalizer != nullptr) {
      normalizer->Apply(state_, &normalized_);
      input = &normalized_;
    }
    if (actions_.identity()) {
      policy_->Act(theta, *input, &action_);
    } else {
      policy_->Act(theta, *input, &output_);
      actions_.Apply(output_, &action_);
    }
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

absl::StatusOr<RolloutResult> RolloutRunner::EvaluateSample(
    const SearchDistribution& dist, Sampling sampling, SampleKind kind, int64_t iteration,
    int64_t index, const ObservationNormalizer* normalizer) {
  if (dist.eta.size() != num_params() || dist.tau.size() != num_params()) {
    return absl::InvalidArgumentError(
        absl::StrCat("dist: eta and tau must have length d = ", num_params(), ", got ",
                     dist.eta.size(), " and ", dist.tau.size()));
  }
  const bool test = kind == SampleKind::kTest;
  if (problem_.obs_norm == ObsNorm::kRunning && normalizer != nullptr &&
      normalizer->dim() != state_.size()) {
    return absl::InvalidArgumentError(
        absl::StrCat("obs_norm: the normalizer has ", normalizer->dim(),
                     " dimensions, the environment's state ", state_.size()));
  }
  // Test episodes are always i.i.d.: they estimate J, not a gradient.
  SampleTheta(dist, problem_.seed, iteration, index, test ? Sampling::kIid : sampling,
              test ? StreamId::kTestParameter : StreamId::kParameterNoise, theta_);
  RandomStream rng(problem_.seed, static_cast<uint64_t>(iteration), static_cast<uint64_t>(index),
                   test ? StreamId::kTestRollout : StreamId::kRollout);
  const bool normalized = problem_.obs_norm == ObsNorm::kRunning;
  ObservationSums sums;
  absl::StatusOr<RolloutResult> result =
      Run(theta_, rng, normalized ? normalizer : nullptr, normalized && !test ? &sums : nullptr);
  if (!result.ok() && IsRolloutBudgetExceeded(result.status())) {
    return RolloutBudgetExceeded(problem_.env.name, kind, iteration, index,
                                 problem_.rollout_budget_ms);
  }
  if (result.ok() && normalized && !test) result->obs = std::move(sums);
  return result;
}

}  // namespace rpgpe
