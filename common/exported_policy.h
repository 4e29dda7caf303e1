// A trained policy taken out of a job (`rpgpe export`; docs/policy-file.md)
// and what runs it outside the service.
//
// ExportedPolicy is the file's content as domain types (proto/ converts it
// to and from rpgpe.v1.PolicyFile): the job's problem with its policy
// written out (ExplicitPolicySpec), the environment descriptor it was bound
// to, a search distribution (eta, tau) and, with obs_norm running, the
// frozen normalizer of the iteration it comes from. PolicyActor acts with
// it exactly as RolloutRunner::Run does inside a rollout:
//   input  = normalizer(state)                   (the identity without one)
//   output = policy(theta, input)                (policy_outputs() values)
//   action = ActionMap(output)                   (clipped, or the argmax index)
// so a user's own loop of Act and Step on the same streams reproduces a
// rollout's return bit for bit, and RunTestEpisodes reproduces the job's
// test return.
#ifndef RPGPE_COMMON_EXPORTED_POLICY_H_
#define RPGPE_COMMON_EXPORTED_POLICY_H_

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "common/action_space.h"
#include "common/environment.h"
#include "common/observation_norm.h"
#include "common/policy.h"
#include "common/rollout.h"
#include "common/search_distribution.h"

namespace rpgpe {

inline constexpr char kPolicyFileFormat[] = "rpgpe.policy";
inline constexpr int kPolicyFileVersion = 1;

// Where an export's distribution comes from (PolicyFile.source).
enum class ExportSource {
  kFinal = 0,      // a succeeded job's result
  kCurrent = 1,    // the distribution an unfinished job samples next
  kBest = 2,       // the best test so far
  kIteration = 3,  // the distribution a recorded iteration sampled from
};
std::string ExportSourceName(ExportSource source);  // "final", "current", ...
// InvalidArgument naming `field` and the accepted names otherwise.
absl::StatusOr<ExportSource> ParseExportSource(absl::string_view text,
                                               absl::string_view field = "source");

struct ExportedPolicy {
  std::string rpgpe_version;
  std::string job_id;
  std::string job_name;
  ExportSource source = ExportSource::kFinal;
  // The iteration whose distribution and normalizer these are (the job's
  // iterations for kFinal and a finished kCurrent).
  int64_t iteration = 0;
  // The job's test of `dist` at `iteration`, when it ran one.
  std::optional<double> test_return;
  int test_episodes = 0;
  // problem.policy is explicit (ExplicitPolicySpec of the bound job).
  RolloutProblem problem;
  EnvironmentInfo environment;
  SearchDistribution dist;  // d each
  // Set exactly when problem.obs_norm is kRunning.
  std::optional<ObservationNormalizer> normalizer;
};

// OK when `policy` can be acted with: a valid descriptor, a policy it
// builds, eta and tau of the policy's d with finite eta and finite positive
// tau, and a normalizer of state_dim exactly when obs_norm is running.
// InvalidArgument naming the PolicyFile field otherwise (e.g. "eta: must have
// d = 50 entries, got 49").
absl::Status ValidateExportedPolicy(const ExportedPolicy& policy);

// The exported policy, ready to act: thread-compatible (one per thread; Act
// reuses its buffers).
class PolicyActor {
 public:
  // REQUIRES nothing: ValidateExportedPolicy's errors.
  static absl::StatusOr<std::unique_ptr<PolicyActor>> Create(const ExportedPolicy& policy);

  int num_params() const { return policy_->num_params(); }
  int state_dim() const { return policy_->state_dim(); }
  int policy_outputs() const { return policy_->action_dim(); }
  // The environment's action size (1 for a Discrete(n) space).
  int action_dim() const { return actions_.action_dim(); }
  bool discrete() const { return actions_.discrete(); }
  const Eigen::VectorXd& eta() const { return eta_; }

  // *output = the policy's raw output for `state` with parameters `theta`
  // (what the estimator's policy computes; before the action map).
  // REQUIRES: theta.size() == num_params(), state.size() == state_dim(),
  // output->size() == policy_outputs().
  void Output(const Eigen::VectorXd& theta, const Eigen::VectorXd& state, Eigen::VectorXd* output);
  // *action = the action Step receives for `state` (Output, then the action
  // map: clipped to the declared bounds, or (k) the index of the largest
  // output). REQUIRES: as Output, action->size() == action_dim().
  void Act(const Eigen::VectorXd& theta, const Eigen::VectorXd& state, Eigen::VectorXd* action);

 private:
  PolicyActor(std::unique_ptr<Policy> policy, const EnvironmentInfo& env,
              std::optional<ObservationNormalizer> normalizer, Eigen::VectorXd eta);

  std::unique_ptr<Policy> policy_;
  ActionMap actions_;
  std::optional<ObservationNormalizer> normalizer_;
  Eigen::VectorXd eta_;
  Eigen::VectorXd input_, output_;
};

// The job's test of `policy` run again: the mean return of `episodes` test
// episodes at policy.iteration (theta ~ N(eta, tau^2) from the
// kTestParameter streams, the environment on kTestRollout, index e = 0 ..
// episodes - 1, normalized by policy.normalizer), on the environment of
// EnvironmentRegistry::Global() named by policy.problem.env (a built-in or
// a loaded plugin). With episodes == test_episodes, exactly the job's
// test_return. FailedPrecondition when the registered environment's
// descriptor (version, dimensions, action space) or fingerprint differs
// from the file's (another build of the environment), else RolloutRunner's
// errors.
absl::StatusOr<double> RunTestEpisodes(const ExportedPolicy& policy, int episodes);

// The mean return of `episodes` episodes of the deterministic policy eta
// (the one a user deploys) on the test streams kTestRollout of (seed,
// policy.iteration, e): what `rpgpe evaluate --policy-file` reports.
// Same errors as RunTestEpisodes.
absl::StatusOr<double> RunMeanPolicyEpisodes(const ExportedPolicy& policy, int episodes);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_EXPORTED_POLICY_H_
