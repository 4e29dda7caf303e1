// Environment interface and registry.
//
// An environment is an episodic MDP with a continuous state vector and a
// continuous action vector. One Environment object runs one episode at a time
// and is not thread safe; the registry hands out a fresh object per rollout
// (or per thread). All randomness comes from the RandomStream passed in, so an
// episode is a pure function of (parameters, policy, stream).
//
// To add an environment: implement Environment in common/environments/X.cc
// with a RegisterX function that registers its info and factory (see
// common/environments/lq.cc), and add RegisterX to the built-in list in
// common/environments/builtin.cc.
#ifndef RPGPE_COMMON_ENVIRONMENT_H_
#define RPGPE_COMMON_ENVIRONMENT_H_

#include <Eigen/Core>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/random.h"

namespace rpgpe {

// Name plus numeric parameters, e.g. {"mountain-car", {{"max_force", 2.0}}}.
// Unknown parameter names are rejected by the factory.
struct EnvSpec {
  std::string name;
  std::map<std::string, double> params;
};

struct StepOutcome {
  double reward = 0.0;
  bool done = false;  // the episode ends after this step
};

class Environment {
 public:
  virtual ~Environment() = default;

  virtual int state_dim() const = 0;
  virtual int action_dim() const = 0;

  // Starts an episode. REQUIRES: state->size() == state_dim(). rng.stream()
  // is StreamId::kTestRollout for test episodes and kRollout for training
  // ones (the brush environment draws test episodes from its test shapes).
  virtual void Reset(RandomStream& rng, Eigen::VectorXd* state) = 0;

  // Applies `action` (size action_dim()) and writes the next state into
  // `state`. The action is what the descriptor's action space makes of the
  // policy's output (action_space.h): clipped to declared bounds, or for a
  // discrete space the chosen index in action[0]. REQUIRES: Reset was
  // called and the last step was not done.
  virtual StepOutcome Step(const Eigen::VectorXd& action, RandomStream& rng,
                           Eigen::VectorXd* state) = 0;

  // Why the last Reset or Step produced a non-finite state or reward, when
  // the environment knows (a plugin's error message, env_plugin_loader.h);
  // "" otherwise. RolloutRunner adds it to its FailedPrecondition.
  virtual std::string ErrorDetail() const { return ""; }
};

// What the environment suggests when a job does not say otherwise.
struct EnvironmentDefaults {
  int horizon = 10;
  double discount = 0.99;
  std::string features = "identity";  // a FeatureMap name, see policy.h
  bool bias = false;
  // For features "rbf" without explicit centres: per state dimension, the
  // grid of kernel centres (see PolicySpec::rbf_centers). Empty: none.
  std::vector<std::vector<double>> default_rbf_centers;
};

// One numeric parameter an environment accepts, with its range (inclusive
// unless the bound is marked exclusive; infinite bounds mean unbounded).
struct EnvParam {
  std::string name;
  double default_value = 0.0;
  double min = -std::numeric_limits<double>::infinity();
  double max = std::numeric_limits<double>::infinity();
  bool min_exclusive = false;
  bool max_exclusive = false;
  std::string doc;  // one line: what it means, its unit
};

// What an environment is, as a worker announces it and a job is resolved
// against (the coordinator sizes the policy and checks parameters from this
// alone; it never runs the environment).
struct EnvironmentInfo {
  std::string name;
  // Changes whenever the dynamics or their parameters change meaning; a job
  // runs only on workers offering its environment at the version (and
  // fingerprint, environment_fingerprint.h) it was resolved against.
  std::string version = "1";
  std::string description;
  std::vector<EnvParam> params;  // every accepted parameter, sorted by name
  EnvironmentDefaults defaults;
  int state_dim = 0;
  int action_dim = 0;
  // Per state dimension, the range the observations usually take (for
  // sizing RBF grids, policy.h); empty when unknown. A side may be infinite
  // (unbounded: no grid can cover it); low <= high, no NaN.
  std::vector<double> observation_low, observation_high;
  // The action space (common/action_space.h). Continuous (discrete_actions
  // == 0): Step receives action_dim reals, clipped to [action_low[i],
  // action_high[i]] when the bounds are given (one per action dimension, an
  // infinite side no bound; empty: no clipping, the policy's output as it
  // is). Discrete (discrete_actions = n >= 2, Gymnasium's Discrete(n)):
  // action_dim is 1, the policy has n outputs, and Step receives the index of
  // the largest (the first of equals) as action[0], a whole number in
  // [0, n). The estimator always sees the policy's raw output's return: the
  // mapping is part of the environment. Environments that declare nothing
  // behave exactly as before these fields existed.
  std::vector<double> action_low, action_high;
  int discrete_actions = 0;
  // Hash of probe rollouts (environment_fingerprint.h); empty until a worker
  // has computed it.
  std::string fingerprint;
  // The range every per-step reward of a legal rollout lies in, for any
  // accepted parameters: reward_min <= r_t <= reward_max. An infinite bound
  // is no bound; both infinite (the default) is no range. A TRUE bound, never
  // a typical one: the coordinator treats a return outside the range's
  // ReturnBounds (rollout.h) as a malformed answer and blames its worker.
  double reward_min = -std::numeric_limits<double>::infinity();
  double reward_max = std::numeric_limits<double>::infinity();

  // Whether either reward bound is finite.
  bool has_reward_range() const;
  // Whether the environment declares anything about its actions (bounds or
  // a discrete space).
  bool declares_actions() const {
    return discrete_actions != 0 || !action_low.empty() || !action_high.empty();
  }
  // The number of policy outputs: discrete_actions for a discrete space,
  // action_dim otherwise.
  int policy_outputs() const { return discrete_actions > 0 ? discrete_actions : action_dim; }

  // DescriptorDigest of the fields above (environment_fingerprint.h),
  // computed by the coordinator from what a worker announced (whatever the
  // worker says it is), and stored with the jobs bound to it. Empty for a
  // local descriptor and for jobs stored before digests existed: those
  // match on name, version and fingerprint alone.
  std::string digest;

  // name -> default value of every parameter.
  std::map<std::string, double> DefaultParams() const;
};

// Every accepted parameter of `info`, the given ones over the defaults.
// InvalidArgument naming `env.params` (an unknown parameter, listing the
// accepted ones) or `env.params.NAME` (non-finite, or outside its range,
// which the message states).
absl::StatusOr<std::map<std::string, double>> ResolveEnvParams(
    const EnvironmentInfo& info, const std::map<std::string, double>& params);

// OK, or InvalidArgument naming the field of a descriptor that a worker
// announced and is malformed or too large: name and version (1 to 128
// bytes), at most kMaxEnvParams parameters with distinct names and finite
// defaults within their ranges, dimensions in [1, kMaxEnvDim], horizon in
// [1, 1000000], discount in (0, 1], observation bounds empty or one per
// state dimension (no NaN, low <= high), strings and RBF grids bounded,
// reward_min and reward_max not NaN with reward_min <= reward_max
// (reward_min < +inf, reward_max > -inf), action bounds empty or one per
// action dimension (no NaN, low <= high), discrete_actions 0 or in
// [2, kMaxDiscreteActions] with action_dim 1 and no action bounds.
absl::Status ValidateEnvironmentInfo(const EnvironmentInfo& info);
inline constexpr int kMaxEnvDim = 1'000'000;
inline constexpr int kMaxDiscreteActions = 65536;

// A parameter's range as text, e.g. ">= 0", "in (0, 100]", "any".
std::string DescribeRange(const EnvParam& param);

using EnvironmentFactory =
    std::function<absl::StatusOr<std::unique_ptr<Environment>>(const EnvSpec&)>;

// Thread safety: Create, Info and Names are const and safe to call
// concurrently; Register is not, so register every environment before the
// registry is shared between threads (e.g. at start-up or at the top of a test).
class EnvironmentRegistry {
 public:
  // The process-wide registry with the built-in environments
  // (environments/builtin.cc) registered on first use.
  static EnvironmentRegistry& Global();

  // Adds or replaces the environment `info.name`. info.params lists every
  // accepted parameter with its range.
  void Register(EnvironmentInfo info, EnvironmentFactory factory);

  // InvalidArgument naming `env.name` (unknown name), or as
  // ResolveEnvParams. The factory is called with every accepted parameter
  // present (defaults filled in) and within its declared range; it checks
  // only what the ranges cannot say (e.g. brush's r_max >= r_min).
  absl::StatusOr<std::unique_ptr<Environment>> Create(const EnvSpec& env) const;
  // InvalidArgument naming `env.name` for an unknown name.
  absl::StatusOr<EnvironmentInfo> Info(const std::string& name) const;
  // Registered names, sorted.
  std::vector<std::string> Names() const;

 private:
  std::map<std::string, std::pair<EnvironmentInfo, EnvironmentFactory>> entries_;
};

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ENVIRONMENT_H_
