// One episode of a deterministic policy, and the evaluation of sample n of
// iteration k: regenerate theta from (seed, k, n), run its rollout with the
// rollout stream of (seed, k, n). Both the in-process backend and the remote
// workers call EvaluateSample, which is why their returns agree bit for bit.
#ifndef RPGPE_COMMON_ROLLOUT_H_
#define RPGPE_COMMON_ROLLOUT_H_

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/action_space.h"
#include "common/environment.h"
#include "common/observation_norm.h"
#include "common/policy.h"
#include "common/random.h"
#include "common/search_distribution.h"

namespace rpgpe {

// Largest episode length a problem may have.
inline constexpr int kMaxHorizon = 1'000'000;

// The rollout budget (JobSpec.rollout_budget_ms): the wall time one rollout
// may take, in [1, kMaxRolloutBudgetMs] ms; by default
// DefaultRolloutBudgetMs(T) = 10 s + 100 ms per step.
inline constexpr int64_t kMaxRolloutBudgetMs = int64_t{7} * 24 * 3600 * 1000;  // 7 days
inline constexpr int64_t DefaultRolloutBudgetMs(int horizon) {
  return 10'000 + 100 * static_cast<int64_t>(horizon);
}

// Everything a stateless worker needs to run rollouts of a job.
struct RolloutProblem {
  EnvSpec env;
  PolicySpec policy;
  int horizon = 10;        // T >= 1
  double discount = 0.99;  // gamma in (0, 1]
  uint64_t seed = 0;
  // Wall time one rollout may take (ms); 0: unlimited. See RolloutRunner::Run.
  int64_t rollout_budget_ms = 0;
  // kRunning: the policy sees normalized states (observation_norm.h), and
  // training rollouts count the states they see.
  ObsNorm obs_norm = ObsNorm::kNone;
};

struct RolloutResult {
  double ret = 0.0;  // sum_{t=1..steps} gamma^(t-1) r_t
  int32_t steps = 0;
  // With obs_norm kRunning, a training rollout's counted states
  // (observation_norm.h); empty otherwise.
  ObservationSums obs;
};

// The closed interval [low, high] every return (RolloutResult::ret) of a
// legal rollout of `info`'s environment lies in, at most `horizon` steps
// discounted by `discount`, as the worker computes it in floating point
// (RolloutRunner::Run's loop, or any loop with monotone rounding).
// Infinite sides are no bound: with info's default (no reward range) both
// are. See the derivation in rollout.cc.
// REQUIRES: horizon in [1, kMaxHorizon], discount in (0, 1], and info's
// reward range valid (ValidateEnvironmentInfo).
struct ReturnInterval {
  double low = 0.0;
  double high = 0.0;
};
ReturnInterval ReturnBounds(const EnvironmentInfo& info, int horizon, double discount);

// True when a and b have the same length and every result agrees bit for bit
// (so -0.0 and 0.0 differ, and a NaN equals the same NaN), the observation
// sums included: the test used when two evaluations of one chunk are
// compared.
bool SameResults(const std::vector<RolloutResult>& a, const std::vector<RolloutResult>& b);

// Which kind of sample: training samples use the kParameterNoise/kRollout
// streams, test episodes the kTestParameter/kTestRollout streams.
enum class SampleKind { kTrain = 0, kTest = 1 };

// The error of sample `index` of `iteration` whose rollout ran past the
// budget: ResourceExhausted
//   "environment 'NAME': sample I (train|test, iteration K) ran past its
//   rollout budget of B ms (rollout_budget_ms)"
// Every kind of worker (in-process, plugin host, Python) answers with
// exactly this, so two workers' answers for the same chunk compare equal.
absl::Status RolloutBudgetExceeded(absl::string_view env, SampleKind kind, int64_t iteration,
                                   int64_t index, int64_t budget_ms);
// True for an error made by RolloutBudgetExceeded (or Run's budget error).
bool IsRolloutBudgetExceeded(const absl::Status& status);

// A ready-to-run problem: environment and policy built once, reused for many
// rollouts by one thread. Not thread safe (the environment holds state).
class RolloutRunner {
 public:
  // InvalidArgument naming `horizon` (outside [1, kMaxHorizon]), `discount`
  // (outside (0, 1]), or the env/policy field that is invalid.
  static absl::StatusOr<std::unique_ptr<RolloutRunner>> Create(const RolloutProblem& problem);

  int num_params() const { return policy_->num_params(); }

  // Runs one episode of the deterministic policy theta: at most `horizon`
  // steps, stopping after a step that is done; each step's action is the
  // policy's output mapped by the environment's ActionMap (clipped to its
  // declared bounds, or the argmax of a discrete space's outputs). FailedPrecondition (naming the
  // environment and the step) when the environment produces a non-finite
  // reward or state; InvalidArgument when theta.size() != num_params();
  // ResourceExhausted (IsRolloutBudgetExceeded) when the episode is still
  // running rollout_budget_ms after it started (the clock is read after each
  // step; a step that never returns is the caller's to stop: plugin hosts
  // are killed by the worker). Allocates nothing per step.
  //
  // `normalizer` (may be null: the identity) maps each state before the
  // policy sees it; `sums` (may be null) counts each state the policy acts
  // on, as the environment returned it (observation_norm.h).
  absl::StatusOr<RolloutResult> Run(const Eigen::VectorXd& theta, RandomStream& rng,
                                    const ObservationNormalizer* normalizer = nullptr,
                                    ObservationSums* sums = nullptr);

  // Sample `index` of `iteration`: theta regenerated by SampleTheta (see
  // search_distribution.h) from stream kParameterNoise (kTrain, with
  // `sampling`) or kTestParameter (kTest, always Sampling::kIid), then Run
  // with the stream kRollout or kTestRollout of the same cell (seed,
  // iteration, index). InvalidArgument when dist.dim() != num_params(); a
  // budget error as RolloutBudgetExceeded names it. With obs_norm kRunning,
  // the policy sees states through `normalizer` (null: the identity) and a
  // training sample's result carries its counted states (result.obs).
  // REQUIRES: ValidateDistribution(dist) is OK, iteration >= 0, index >= 0.
  absl::StatusOr<RolloutResult> EvaluateSample(const SearchDistribution& dist, Sampling sampling,
                                               SampleKind kind, int64_t iteration, int64_t index,
                                               const ObservationNormalizer* normalizer = nullptr);

 private:
  RolloutRunner(RolloutProblem problem, std::unique_ptr<Environment> env,
                std::unique_ptr<Policy> policy, ActionMap actions);

  RolloutProblem problem_;
  std::unique_ptr<Environment> env_;
  std::unique_ptr<Policy> policy_;
  ActionMap actions_;  // the policy's output -> Step's action (action_space.h)
  // output_: the policy's (policy_outputs()); action_: Step's (action_dim),
  // unused when actions_.identity() (the policy writes the action itself).
  Eigen::VectorXd state_, output_, action_, theta_;
  Eigen::VectorXd normalized_;  // the policy's input under a normalizer
};

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ROLLOUT_H_
