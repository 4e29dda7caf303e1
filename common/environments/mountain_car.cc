#include "common/environments/mountain_car.h"

#include <algorithm>
#include <cmath>
#include <memory>
#include <numbers>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

constexpr char kMountainCarName[] = "mountain-car";
constexpr double kMinPosition = -1.2;
constexpr double kMaxPosition = 0.5;
constexpr double kMaxSpeed = 1.5;
constexpr double kGravity = 9.8;

struct MountainCarParams {
  double mass;
  double friction;
  double dt;
  double goal;
  double max_force;  // 0: unbounded
};

class MountainCar : public Environment {
 public:
  explicit MountainCar(const MountainCarParams& params) : p_(params) {}

  int state_dim() const override { return 2; }
  int action_dim() const override { return 1; }

  void Reset(RandomStream& /*rng*/, Eigen::VectorXd* state) override {
    (*state)[0] = -std::numbers::pi / 6.0;
    (*state)[1] = 0.0;
  }

  StepOutcome Step(const Eigen::VectorXd& action, RandomStream& /*rng*/,
                   Eigen::VectorXd* state) override {
    const double x = (*state)[0];
    const double v = (*state)[1];
    double a = action[0];
    if (p_.max_force > 0.0) a = std::clamp(a, -p_.max_force, p_.max_force);

    double v_next =
        v + (-kGravity * p_.mass * std::cos(3.0 * x) + a / p_.mass - p_.friction * v) * p_.dt;
    v_next = std::clamp(v_next, -kMaxSpeed, kMaxSpeed);
    double x_next = x + v_next * p_.dt;
    if (x_next <= kMinPosition) {
      x_next = kMinPosition;
      v_next = 0.0;
    } else if (x_next > kMaxPosition) {
      x_next = kMaxPosition;
    }
    (*state)[0] = x_next;
    (*state)[1] = v_next;
    const bool reached = x_next >= p_.goal;
    return {.reward = reached ? 1.0 : -1.0, .done = reached};
  }

 private:
  const MountainCarParams p_;
};

absl::StatusOr<std::unique_ptr<Environment>> MakeMountainCar(const EnvSpec& spec) {
  // The registry guarantees every parameter is present and within range.
  const MountainCarParams p{.mass = spec.params.at("mass"),
                            .friction = spec.params.at("friction"),
                            .dt = spec.params.at("dt"),
                            .goal = spec.params.at("goal"),
                            .max_force = spec.params.at("max_force")};
  return std::make_unique<MountainCar>(p);
}

}  // namespace

void RegisterMountainCar(EnvironmentRegistry* registry) {
  EnvironmentInfo info;
  info.name = kMountainCarName;
  info.description =
      "Mountain car (paper 4.2): state (x, v), 1-D force, +1 and episode end on "
      "reaching x >= goal, -1 otherwise; starts at x = -pi/6, v = 0";
  info.params = {
      {.name = "dt",
       .default_value = 0.1,
       .min = 0.0,
       .min_exclusive = true,
       .doc = "time step (s)"},
      {.name = "friction", .default_value = 0.3, .min = 0.0, .doc = "friction coefficient k"},
      {.name = "goal",
       .default_value = 0.45,
       .min = kMinPosition,
       .max = kMaxPosition,
       .min_exclusive = true,
       .doc = "position that ends the episode with +1"},
      {.name = "mass",
       .default_value = 0.2,
       .min = 0.0,
       .min_exclusive = true,
       .doc = "mass of the car"},
      {.name = "max_force",
       .default_value = 0.0,
       .min = 0.0,
       .doc = "the action is clipped to [-max_force, max_force] (0: unbounded)"},
  };
  info.observation_low = {kMinPosition, -kMaxSpeed};
  info.observation_high = {kMaxPosition, kMaxSpeed};
  info.defaults = {.horizon = 40,
                   .discount = 0.95,
                   .features = "rbf",
                   .bias = false,
                   .default_rbf_centers = {{-1.2, -0.35, 0.5}, {-1.5, -0.5, 0.5, 1.5}}};
  info.state_dim = 2;
  info.action_dim = 1;
  // Every step rewards exactly +1 (goal reached) or -1.
  info.reward_min = -1.0;
  info.reward_max = 1.0;
  registry->Register(std::move(info), MakeMountainCar);
}

}  // namespace rpgpe
