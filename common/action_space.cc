#include "common/action_space.h"

#include <algorithm>

namespace rpgpe {

ActionMap::ActionMap(const EnvironmentInfo& info)
    : clips_(!info.action_low.empty()),
      discrete_(info.discrete_actions),
      outputs_(info.policy_outputs()),
      action_dim_(info.action_dim) {
  if (clips_) {
    low_ = Eigen::Map<const Eigen::VectorXd>(info.action_low.data(),
                                             static_cast<Eigen::Index>(info.action_low.size()));
    high_ = Eigen::Map<const Eigen::VectorXd>(info.action_high.data(),
                                              static_cast<Eigen::Index>(info.action_high.size()));
  }
}

int ActionMap::ArgMax(const Eigen::VectorXd& output) {
  int best = 0;
  for (Eigen::Index i = 1; i < output.size(); ++i) {
    // NaN compares false: never larger, and a NaN first entry is overtaken
    // by any number after it.
    if (output[i] > output[best] || (output[best] != output[best] && output[i] == output[i])) {
      best = static_cast<int>(i);
    }
  }
  return best;
}

void ActionMap::Apply(const Eigen::VectorXd& output, Eigen::VectorXd* action) const {
  if (discrete_ > 0) {
    (*action)[0] = static_cast<double>(ArgMax(output));
    return;
  }
  if (!clips_) {
    *action = output;
    return;
  }
  for (Eigen::Index i = 0; i < output.size(); ++i) {
    // std::max(NaN, low) is NaN (the comparison is false), and so is
    // std::min(NaN, high): a NaN output reaches the environment unchanged.
    (*action)[i] = std::min(std::max(output[i], low_[i]), high_[i]);
  }
}

}  // namespace rpgpe
