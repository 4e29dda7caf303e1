#include "common/environments/brush.h"

#include <algorithm>
#include <cmath>
#include <memory>
#include <numbers>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

constexpr double kPi = std::numbers::pi;
using brush::Footprint;
using brush::Point;
using brush::StrokeShape;
using brush::WrapAngle;

struct ParamField {
  const char* name;
  double BrushParams::*field;
  double lo;  // accepted range [lo, hi]
  double hi;
  bool lo_open;  // (lo, hi]
  const char* doc;
};

constexpr ParamField kFields[] = {
    {"r_min", &BrushParams::r_min, 0.0, 100.0, true, "smallest footprint radius"},
    {"r_max", &BrushParams::r_max, 0.0, 100.0, true, "largest footprint radius (>= r_min)"},
    {"initial_radius", &BrushParams::initial_radius, 0.0, 1.0, true,
     "start radius as a fraction of the stroke width w(0)"},
    {"start_offset", &BrushParams::start_offset, 0.0, 0.9, false,
     "start centre offset, U(-1, 1) times this times w(0)"},
    {"start_heading", &BrushParams::start_heading, 0.0, kPi, false,
     "start heading perturbation, U(-1, 1) times this (radians)"},
    {"turn_scale", &BrushParams::turn_scale, 0.0, 100.0, true,
     "[ours] scale of the turn action before clipping"},
    {"radius_scale", &BrushParams::radius_scale, 0.0, 100.0, true,
     "[ours] scale of the radius action before clipping"},
    {"rotation_scale", &BrushParams::rotation_scale, 0.0, 100.0, true,
     "[ours] scale of the rotation action before clipping"},
    {"max_turn", &BrushParams::max_turn, 0.0, kPi, true, "largest turn per step (radians)"},
    {"max_log_radius_change", &BrushParams::max_log_radius_change, 0.0, 2.0, false,
     "largest |log r change| per step"},
    {"max_rotation", &BrushParams::max_rotation, 0.0, kPi, false,
     "largest rotation per step (radians)"},
    {"epsilon", &BrushParams::epsilon, 0.0, 10.0, true, "reward denominator offset"},
    {"backward_tolerance", &BrushParams::backward_tolerance, 0.0, 10.0, false,
     "backward motion tolerated before blocking (radii)"},
    {"coverage_weight", &BrushParams::coverage_weight, 0.0, 100.0, false,
     "[ours] weight of the coverage term in E_location (0: the note's)"},
    {"target_fill", &BrushParams::target_fill, 0.0, 1.0, true,
     "[ours] target radius as a fraction of the stroke width"},
};

}  // namespace

std::vector<EnvParam> BrushParams::Schema() {
  const BrushParams p;
  std::vector<EnvParam> out;
  for (const ParamField& f : kFields) {
    out.push_back({.name = f.name,
                   .default_value = p.*(f.field),
                   .min = f.lo,
                   .max = f.hi,
                   .min_exclusive = f.lo_open,
                   .max_exclusive = false,
                   .doc = f.doc});
  }
  std::sort(out.begin(), out.end(),
            [](const EnvParam& a, const EnvParam& b) { return a.name < b.name; });
  return out;
}

std::map<std::string, double> BrushParams::Defaults() {
  const BrushParams p;
  std::map<std::string, double> out;
  for (const ParamField& f : kFields) out[f.name] = p.*(f.field);
  return out;
}

absl::StatusOr<BrushParams> BrushParams::FromEnvParams(
    const std::map<std::string, double>& params) {
  BrushParams p;
  for (const ParamField& f : kFields) {
    auto it = params.find(f.name);
    if (it == params.end()) continue;
    const double v = it->second;
    const bool ok = std::isfinite(v) && (f.lo_open ? v > f.lo : v >= f.lo) && v <= f.hi;
    if (!ok) {
      return absl::InvalidArgumentError(absl::StrCat("env.params.", f.name, ": must be in ",
                                                     f.lo_open ? "(" : "[", f.lo, ", ", f.hi,
                                                     "], got ", v));
    }
    p.*(f.field) = v;
  }
  if (p.r_max < p.r_min) {
    return absl::InvalidArgumentError(
        absl::StrCat("env.params.r_max: must be >= r_min (", p.r_min, "), got ", p.r_max));
  }
  return p;
}

BrushEnvironment::BrushEnvironment(BrushParams params) : params_(params) {}

void BrushEnvironment::Reset(RandomStream& rng, Eigen::VectorXd* state) {
  const std::vector<StrokeShape>& set =
      rng.stream() == StreamId::kTestRollout ? brush::TestShapes() : brush::TrainingShapes();
  const StrokeShape& shape = set[rng.NextU64() % set.size()];
  ResetOnShape(shape, rng, state);
}

void BrushEnvironment::ResetOnShape(const StrokeShape& shape, RandomStream& rng,
                                    Eigen::VectorXd* state) {
  shape_ = &shape;
  const double w0 = shape.HalfWidthAt(0.0);
  const double tangent = shape.TangentAt(0.0);
  const double offset = (2 * rng.Uniform() - 1) * params_.start_offset * w0;
  const double heading = tangent + (2 * rng.Uniform() - 1) * params_.start_heading;
  const Point p0 = shape.PointAt(0.0);
  pose_.centre = {p0.x - std::sin(tangent) * offset, p0.y + std::cos(tangent) * offset};
  pose_.radius = std::clamp(params_.initial_radius * w0, params_.r_min, params_.r_max);
  pose_.heading = heading;
  const StrokeShape::Nearest nearest = shape.NearestAxisPoint(pose_.centre, 0.0, 2 * w0 + 2);
  s_nearest_ = nearest.s;
  s_furthest_ = nearest.s;
  omega_ = 0.0;
  phi_ = WrapAngle(heading - shape.TangentAt(s_nearest_));
  d_ = std::clamp(nearest.offset / pose_.radius, -2.0, 2.0);
  kappa1_ = std::clamp(pose_.radius * shape.CurvatureAt(s_nearest_), -0.99, 0.99);
  kappa2_ = std::clamp(pose_.radius * shape.CurvatureAt(s_nearest_ + pose_.radius), -0.99, 0.99);
  backward_ = false;
  blocked_ = false;
  footprints_.assign(1, pose_);
  WriteState(state);
}

void BrushEnvironment::WriteState(Eigen::VectorXd* state) const {
  (*state)[0] = omega_ / kPi;
  (*state)[1] = phi_ / kPi;
  (*state)[2] = d_ / 2.0;
  (*state)[3] = kappa1_;
  (*state)[4] = kappa2_;
  (*state)[5] = backward_ ? 1.0 : 0.0;
}

StepOutcome BrushEnvironment::Step(const Eigen::VectorXd& action, RandomStream& /*rng*/,
                                   Eigen::VectorXd* state) {
  const StrokeShape& shape = *shape_;
  auto clip = [](double a, double bound) {
    return std::isfinite(a) ? std::clamp(a, -bound, bound) : 0.0;  // NaN actions: no change
  };
  const double turn = clip(params_.turn_scale * action[0], params_.max_turn);
  const double log_dr = clip(params_.radius_scale * action[1], params_.max_log_radius_change);
  const double rotation = clip(params_.rotation_scale * action[2], params_.max_rotation);

  const double r_new = std::clamp(pose_.radius * std::exp(log_dr), params_.r_min, params_.r_max);
  const double direction = shape.TangentAt(s_nearest_) + turn;
  const Point c_new{pose_.centre.x + r_new * std::cos(direction),
                    pose_.centre.y + r_new * std::sin(direction)};
  const double heading_new = WrapAngle(pose_.heading + rotation);
  // The nearest axis point is searched near the previous one only, so it
  // cannot jump across a tight bend.
  const double window = 2 * r_new + 2;
  const StrokeShape::Nearest nearest =
      shape.NearestAxisPoint(c_new, s_nearest_ - window, s_nearest_ + window);
  const double d_new = nearest.offset / r_new;

  blocked_ = shape.SignedDistance(c_new) < r_new || std::abs(d_new) > 2.0;
  if (blocked_) {
    footprints_.push_back(pose_);
    WriteState(state);
    return {.reward = 0.0, .done = false};
  }

  const double tangent = shape.TangentAt(nearest.s);
  const double omega_new = WrapAngle(direction - tangent);
  const double phi_new = WrapAngle(heading_new - tangent);
  const double delta_omega = std::abs(WrapAngle(omega_new - omega_));
  const double delta_phi = std::abs(WrapAngle(phi_new - phi_));
  const double delta_r = std::abs(r_new - pose_.radius) / pose_.radius;

  pose_ = {c_new, r_new, heading_new};
  s_nearest_ = nearest.s;
  backward_ = s_nearest_ < s_furthest_ - params_.backward_tolerance * r_new;
  s_furthest_ = std::max(s_furthest_, s_nearest_);
  omega_ = omega_new;
  phi_ = phi_new;
  d_ = std::clamp(d_new, -2.0, 2.0);
  kappa1_ = std::clamp(r_new * shape.CurvatureAt(s_nearest_), -0.99, 0.99);
  kappa2_ = std::clamp(r_new * shape.CurvatureAt(s_nearest_ + r_new), -0.99, 0.99);
  footprints_.push_back(pose_);
  WriteState(state);

  const bool done = s_nearest_ >= shape.length() - r_new;
  if (backward_) return {.reward = 0.0, .done = done};
  const double w = shape.HalfWidthAt(s_nearest_);
  const double e_location = std::abs(omega_) / kPi + std::abs(d_) / 2.0 +
                            params_.coverage_weight * std::abs(r_new - params_.target_fill * w) / w;
  const double e_posture = delta_omega / kPi + delta_phi / kPi + delta_r;
  const double reward =
      (1.0 + std::abs(kappa1_) + std::abs(kappa2_)) / (e_location + e_posture + params_.epsilon);
  return {.reward = reward, .done = done};
}

namespace {

absl::StatusOr<std::unique_ptr<Environment>> MakeBrush(const EnvSpec& spec) {
  absl::StatusOr<BrushParams> params = BrushParams::FromEnvParams(spec.params);
  if (!params.ok()) return params.status();
  return std::make_unique<BrushEnvironment>(*params);
}

}  // namespace

void RegisterBrush(EnvironmentRegistry* registry) {
  EnvironmentInfo info;
  info.name = "brush";
  info.description =
      "Sumi-e brush agent (paper 4.3), our reconstruction (docs/brush.md): a footprint "
      "follows a stroke shape; 6 features, 3-D action, smoothness reward";
  info.params = BrushParams::Schema();
  // Identity features (EnvironmentDefaults' own).
  info.defaults.horizon = 30;
  info.defaults.discount = 0.99;
  info.defaults.bias = true;
  info.state_dim = kBrushStateDim;
  info.action_dim = kBrushActionDim;
  // r = 0 (blocked or backward), or (1 + |kappa1| + |kappa2|) / (E_location +
  // E_posture + epsilon): a positive numerator over a sum of non-negative
  // terms (absolute values, coverage_weight >= 0) and epsilon > 0, so r >= 0.
  // Above, r <= 2.98 / epsilon, and epsilon may be any value in (0, 10]: no
  // bound that holds for every parameter value.
  info.reward_min = 0.0;
  registry->Register(std::move(info), MakeBrush);
}

absl::StatusOr<std::vector<Footprint>> DrawStroke(const BrushParams& params,
                                                  const StrokeShape& shape, const Policy& policy,
                                                  const Eigen::VectorXd& theta, int max_steps,
                                                  uint64_t seed, double* total_reward) {
  if (policy.state_dim() != kBrushStateDim || policy.action_dim() != kBrushActionDim) {
    return absl::InvalidArgumentError("policy: not a brush policy (needs 6 inputs, 3 actions)");
  }
  if (theta.size() != policy.num_params()) {
    return absl::InvalidArgumentError(
        absl::StrCat("theta: must have d = ", policy.num_params(), " entries, got ", theta.size()));
  }
  BrushEnvironment env(params);
  RandomStream rng(seed, 0, 0, StreamId::kTestRollout);
  Eigen::VectorXd state(kBrushStateDim), action(kBrushActionDim);
  env.ResetOnShape(shape, rng, &state);
  double total = 0.0;
  for (int t = 0; t < max_steps; ++t) {
    policy.Act(theta, state, &action);
    const StepOutcome out = env.Step(action, rng, &state);
    total += out.reward;
    if (out.done) break;
  }
  if (total_reward != nullptr) *total_reward = total;
  return env.footprints();
}

}  // namespace rpgpe
