// From a policy's output to the action an environment's Step receives, as
// the environment's descriptor declares it (EnvironmentInfo's action_low,
// action_high and discrete_actions, common/environment.h). Every kind of
// worker (in-process, plugin host, Python through rpgpe._core) maps actions
// with this one class, so their rollouts agree bit for bit.
//
//   nothing declared   action = output (no copy: RolloutRunner writes the
//                      policy's output straight into the action);
//   bounds             action_i = min(max(output_i, low_i), high_i), an
//                      infinite bound leaving its side alone (a NaN output
//                      stays NaN, so the environment sees it as before);
//   Discrete(n)        action = (k), k the index of the largest of the n
//                      outputs, the first of equals; outputs that are NaN
//                      are never larger (all NaN: k = 0).
//
// Example (RolloutRunner::Run):
//   ActionMap map(info);
//   policy.Act(theta, state, &output);          // output: policy_outputs()
//   map.Apply(output, &action);                 // action: info.action_dim
//   env.Step(action, rng, &state);
#ifndef RPGPE_COMMON_ACTION_SPACE_H_
#define RPGPE_COMMON_ACTION_SPACE_H_

#include <Eigen/Core>

#include "common/environment.h"

namespace rpgpe {

class ActionMap {
 public:
  // REQUIRES: ValidateEnvironmentInfo(info) is OK.
  explicit ActionMap(const EnvironmentInfo& info);

  // Whether the action is the policy's output itself (nothing declared).
  bool identity() const { return !clips_ && discrete_ == 0; }
  int policy_outputs() const { return outputs_; }
  int action_dim() const { return action_dim_; }
  bool discrete() const { return discrete_ > 0; }

  // *action = the action for `output`. REQUIRES: output.size() ==
  // policy_outputs(), action->size() == action_dim(); allocates nothing.
  void Apply(const Eigen::VectorXd& output, Eigen::VectorXd* action) const;

  // The index of the largest of `output` (the first of equals, NaN never
  // larger), for Discrete(n). REQUIRES: output.size() >= 1.
  static int ArgMax(const Eigen::VectorXd& output);

 private:
  Eigen::VectorXd low_, high_;  // action_dim each when clips_
  bool clips_ = false;
  int discrete_ = 0;
  int outputs_ = 0;
  int action_dim_ = 0;
};

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ACTION_SPACE_H_
