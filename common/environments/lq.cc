#include "common/environments/lq.h"

#include <cmath>
#include <memory>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

constexpr char kLqName[] = "lq";

class LqEnvironment : public Environment {
 public:
  LqEnvironment(double noise, double initial_std) : noise_(noise), initial_std_(initial_std) {}

  int state_dim() const override { return 1; }
  int action_dim() const override { return 1; }

  void Reset(RandomStream& rng, Eigen::VectorXd* state) override {
    (*state)[0] = initial_std_ * rng.Normal();
  }

  StepOutcome Step(const Eigen::VectorXd& action, RandomStream& rng,
                   Eigen::VectorXd* state) override {
    const double s = (*state)[0];
    const double a = action[0];
    const double eps = noise_ * rng.Normal();
    (*state)[0] = s + a + eps;
    return {.reward = std::exp(-0.5 * s * s - 0.5 * a * a) + 1.0, .done = false};
  }

 private:
  const double noise_;
  const double initial_std_;
};

absl::StatusOr<std::unique_ptr<Environment>> MakeLq(const EnvSpec& spec) {
  // The registry guarantees both parameters are present and within range.
  return std::make_unique<LqEnvironment>(spec.params.at("noise"), spec.params.at("initial_std"));
}

}  // namespace

void RegisterLq(EnvironmentRegistry* registry) {
  EnvironmentInfo info;
  info.name = kLqName;
  info.description =
      "Illustrative 1-D task (paper 4.1): s' = s + a + N(0, noise^2), "
      "r = exp(-s^2/2 - a^2/2) + 1, s1 ~ N(0, initial_std^2)";
  info.params = {
      {.name = "initial_std", .default_value = 1.0, .min = 0.0, .doc = "std of the start state s1"},
      {.name = "noise", .default_value = 0.3, .min = 0.0, .doc = "std of the transition noise"},
  };
  // The paper's illustrative task: T = 10, gamma = 0.99; identity features,
  // no bias (EnvironmentDefaults' own).
  info.defaults.horizon = 10;
  info.defaults.discount = 0.99;
  info.state_dim = 1;
  info.action_dim = 1;
  // r = exp(x) + 1 with x = -s^2/2 - a^2/2 <= 0 (or -inf when s^2 or a^2
  // overflows), and exp maps [-inf, 0] into [0, 1] (monotone, exp(0) = 1
  // exactly): r in [1, 2] for every parameter value. A NaN action makes a
  // NaN reward, which RolloutRunner rejects.
  info.reward_min = 1.0;
  info.reward_max = 2.0;
  registry->Register(std::move(info), MakeLq);
}

}  // namespace rpgpe
