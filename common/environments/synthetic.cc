#include "common/environments/synthetic.h"

#include <chrono>
#include <cmath>
#include <memory>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

constexpr int kSyntheticStateDim = 4;

class SyntheticEnvironment : public Environment {
 public:
  SyntheticEnvironment(int state_dim, double step_us) : dim_(state_dim), step_us_(step_us) {}

  int state_dim() const override { return dim_; }
  int action_dim() const override { return 1; }

  void Reset(RandomStream& rng, Eigen::VectorXd* state) override {
    for (int i = 0; i < dim_; ++i) (*state)[i] = rng.Normal();
  }

  StepOutcome Step(const Eigen::VectorXd& action, RandomStream& /*rng*/,
                   Eigen::VectorXd* state) override {
    if (step_us_ > 0) {
      const auto until = std::chrono::steady_clock::now() +
                         std::chrono::nanoseconds(static_cast<int64_t>(step_us_ * 1e3));
      while (std::chrono::steady_clock::now() < until) {
      }
    }
    const double a = action[0];
    const double mean = state->mean();
    state->array() = 0.9 * state->array() + 0.1 * a;
    return {.reward = -(a - mean) * (a - mean), .done = false};
  }

 private:
  const int dim_;
  const double step_us_;
};

absl::StatusOr<std::unique_ptr<Environment>> MakeSynthetic(const EnvSpec& spec) {
  // The registry guarantees step_us is present and within range.
  return std::make_unique<SyntheticEnvironment>(kSyntheticStateDim, spec.params.at("step_us"));
}

}  // namespace

void RegisterSynthetic(EnvironmentRegistry* registry) {
  EnvironmentInfo info;
  info.name = "synthetic";
  info.description = "Benchmark environment: 4-D state, 1-D action, busy-wait step_us per step";
  info.params = {{.name = "step_us",
                  .default_value = 0.0,
                  .min = 0.0,
                  .max = 1e6,
                  .doc = "busy-wait per step (microseconds)"}};
  // Identity features, no bias (EnvironmentDefaults' own).
  info.defaults.horizon = 10;
  info.defaults.discount = 0.99;
  info.state_dim = kSyntheticStateDim;
  info.action_dim = 1;
  // r = -(a - mean)^2 <= 0; unbounded below (a is the policy's output).
  info.reward_max = 0.0;
  registry->Register(std::move(info), MakeSynthetic);
}

}  // namespace rpgpe
