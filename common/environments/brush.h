// The sumi-e brush agent of the paper (section 4.3), registered as "brush".
// A RECONSTRUCTION: the original environment (Xie et al. 2012) is not public.
// What is ours and why is in docs/brush.md; every constant is a parameter.
//
// A footprint (centre C, radius r, heading psi) moves along a stroke shape
// (common/brush/shape.h). State: the six features of the paper, scaled to
// about [-1, 1]:
//   [omega / pi, phi / pi, d / 2, kappa1, kappa2, l]
// omega: direction of the last move relative to the axis tangent at the
// nearest axis point P; phi: heading relative to that tangent; d: signed
// offset |C - P| / r (left positive) clamped to [-2, 2]; kappa1, kappa2:
// r * curvature at P and one radius further, clamped to +-0.99; l: 1 when
// drawing backward (P fell behind the furthest point reached by more than
// backward_tolerance radii).
// Action (3-D, scaled by turn_scale, radius_scale, rotation_scale, then
// clipped): a1 the move direction relative to the tangent (+-max_turn), a2
// the log radius change (+-max_log_radius_change, r kept in [r_min, r_max]),
// a3 the heading rotation (+-max_rotation). A move is one
// (new) radius long; it is blocked when the new footprint would leave the
// shape (signed distance < r) or |d| would exceed 2, and the footprint then
// stays where it was.
// Reward: 0 when blocked or drawing backward, else
//   (1 + |kappa1| + |kappa2|) / (E_location + E_posture + epsilon),
//   E_location = |omega| / pi + |d| / 2 + coverage_weight * |r - target_fill w| / w,
//   E_posture = |delta omega| / pi + |delta phi| / pi + |delta r| / r.
// The episode ends at the horizon or when P reaches the end of the axis.
// Training episodes draw their shape from TrainingShapes(), test episodes
// (rng.stream() == kTestRollout) from TestShapes(), both from the rollout's
// stream; the start pose is perturbed from it too.
// Job defaults: T = 30, gamma = 0.99, identity features with a bias: a
// linear policy of 7 parameters per action dimension, d = 21.
#ifndef RPGPE_COMMON_ENVIRONMENTS_BRUSH_H_
#define RPGPE_COMMON_ENVIRONMENTS_BRUSH_H_

#include <Eigen/Core>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/brush/geometry.h"
#include "common/brush/shape.h"
#include "common/environment.h"
#include "common/policy.h"

namespace rpgpe {

struct BrushParams {
  double r_min = 0.5;
  double r_max = 4.0;
  double initial_radius = 0.6;  // r0 = initial_radius * w(0), then clipped to [r_min, r_max]
  double start_offset = 0.3;    // start centre offset ~ U(-1, 1) * start_offset * w(0)
  double start_heading = 0.2;   // start heading ~ tangent + U(-1, 1) * start_heading
  // [ours] Each action is scaled before it is clipped, so that the policy's
  // O(1) outputs (and PGPE's tau = 1 exploration) make moderate moves.
  double turn_scale = 0.2;
  double radius_scale = 0.1;
  double rotation_scale = 0.2;
  double max_turn = 1.0;  // radians
  double max_log_radius_change = 0.3;
  double max_rotation = 0.5;  // radians
  double epsilon = 0.05;
  double backward_tolerance = 0.25;  // radii
  // [ours] Coverage: E_location also charges coverage_weight * |r - target_fill
  // * w(s_P)| / w(s_P), so a brush much thinner than the stroke is not free
  // (without it the radius drifts to r_min). 0 gives the note's E_location.
  double coverage_weight = 1.0;
  double target_fill = 0.6;

  // As EnvSpec parameters: names, defaults, ranges and docs (sorted by
  // name), and name -> default.
  static std::vector<EnvParam> Schema();
  static std::map<std::string, double> Defaults();
  static absl::StatusOr<BrushParams> FromEnvParams(const std::map<std::string, double>& params);
};

inline constexpr int kBrushStateDim = 6;
inline constexpr int kBrushActionDim = 3;

class BrushEnvironment : public Environment {
 public:
  explicit BrushEnvironment(BrushParams params);

  int state_dim() const override { return kBrushStateDim; }
  int action_dim() const override { return kBrushActionDim; }
  void Reset(RandomStream& rng, Eigen::VectorXd* state) override;
  StepOutcome Step(const Eigen::VectorXd& action, RandomStream& rng,
                   Eigen::VectorXd* state) override;

  // Starts an episode on `shape` (which must outlive the episode); the start
  // pose is perturbed from `rng` as in Reset.
  void ResetOnShape(const brush::StrokeShape& shape, RandomStream& rng, Eigen::VectorXd* state);

  // The footprints of the current episode, the start pose first.
  const std::vector<brush::Footprint>& footprints() const { return footprints_; }
  const brush::StrokeShape* shape() const { return shape_; }
  bool last_step_blocked() const { return blocked_; }

 private:
  void WriteState(Eigen::VectorXd* state) const;

  const BrushParams params_;
  const brush::StrokeShape* shape_ = nullptr;
  brush::Footprint pose_;
  double s_nearest_ = 0.0;
  double s_furthest_ = 0.0;
  double omega_ = 0.0, phi_ = 0.0, d_ = 0.0, kappa1_ = 0.0, kappa2_ = 0.0;
  bool backward_ = false;
  bool blocked_ = false;
  std::vector<brush::Footprint> footprints_;
};

// Adds "brush" to `registry`. Called by EnvironmentRegistry::Global().
void RegisterBrush(EnvironmentRegistry* registry);

// Paints one stroke: the deterministic policy `theta` on `shape` for up to
// `max_steps` steps (or until the end of the axis), start pose from
// RandomStream(seed, 0, 0, kTestRollout). Returns the footprints (and the
// summed reward in *total_reward when not null).
absl::StatusOr<std::vector<brush::Footprint>> DrawStroke(
    const BrushParams& params, const brush::StrokeShape& shape, const Policy& policy,
    const Eigen::VectorXd& theta, int max_steps, uint64_t seed, double* total_reward = nullptr);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ENVIRONMENTS_BRUSH_H_
