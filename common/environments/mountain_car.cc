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

constexpr char kName[] = "mountain-car";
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

absl::Status OutOfRange(const char* param, const char* range, double value) {
  return absl::InvalidArgumentError(
      absl::StrCat("env.params.", param, ": must be finite and ", range, ", got ", value));
}

absl::StatusOr<std::unique_ptr<Environment>> MakeMountainCar(const EnvSpec& spec) {
  // The registry guarantees every parameter is present and finite.
  const MountainCarParams p{.mass = spec.params.at("mass"),
                            .friction = spec.params.at("friction"),
                            .dt = spec.params.at("dt"),
                            .goal = spec.params.at("goal"),
                            .max_force = spec.params.at("max_force")};
  if (p.mass <= 0.0) return OutOfRange("mass", "> 0", p.mass);
  if (p.friction < 0.0) return OutOfRange("friction", ">= 0", p.friction);
  if (p.dt <= 0.0) return OutOfRange("dt", "> 0", p.dt);
  if (p.goal <= kMinPosition || p.goal > kMaxPosition) {
    return OutOfRange("goal", "in (-1.2, 0.5]", p.goal);
  }
  if (p.max_force < 0.0) return OutOfRange("max_force", ">= 0 (0: unbounded)", p.max_force);
  return std::make_unique<MountainCar>(p);
}

}  // namespace

void RegisterMountainCar(EnvironmentRegistry* registry) {
  EnvironmentInfo info;
  info.name = kName;
  info.description =
      "Mountain car (paper 4.2): state (x, v), 1-D force, +1 and episode end on "
      "reaching x >= goal, -1 otherwise; starts at x = -pi/6, v = 0";
  info.default_params = {
      {"mass", 0.2}, {"friction", 0.3}, {"dt", 0.1}, {"goal", 0.45}, {"max_force", 0.0}};
  info.defaults = {.horizon = 40,
                   .discount = 0.95,
                   .features = "rbf",
                   .bias = false,
                   .default_rbf_centers = {{-1.2, -0.35, 0.5}, {-1.5, -0.5, 0.5, 1.5}}};
  info.state_dim = 2;
  info.action_dim = 1;
  registry->Register(std::move(info), MakeMountainCar);
}

}  // namespace rpgpe
