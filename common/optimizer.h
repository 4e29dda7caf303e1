// Step rules on rho = (eta, tau) and the regularization weight schedule.
//
// Step rules, for a direction d (2d, eta part first):
//   normalized (the paper):  rho <- rho + alpha d / |d|
//   constant:                rho <- rho + learning_rate d
//   adam:                    Adam (Kingma & Ba) ascent on d with learning_rate
//   clipup (Toklu et al. 2020, ClipUp; EvoTorch's PGPE for tau): with
//     g = d_eta (the eta part), lr = learning_rate, and velocity v (d):
//       v <- momentum v + lr g / |g|     (v <- momentum v when g = 0)
//       v <- max_speed v / |v|           when |v| > max_speed
//       eta <- eta + v
//     and, per coordinate, from the tau part d_tau:
//       tau_i <- tau_i + clamp(tau_learning_rate d_tau_i,
//                              -tau_max_change tau_i, +tau_max_change tau_i)
//     so each tau_i changes by at most the fraction tau_max_change per step.
// A zero direction means no step (and no Adam moment or ClipUp velocity
// update), never NaN. After every step each tau_i is raised to tau_floor if
// it fell below it, so tau stays > 0.
#ifndef RPGPE_COMMON_OPTIMIZER_H_
#define RPGPE_COMMON_OPTIMIZER_H_

#include <Eigen/Core>
#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/search_distribution.h"

namespace rpgpe {

enum class StepKind { kNormalized = 0, kConstant = 1, kAdam = 2, kClipUp = 3 };
// StepKindName / ParseStepKind: names.h.

struct StepRule {
  StepKind kind = StepKind::kNormalized;
  double alpha = 1.0;          // normalized: step length, > 0
  double learning_rate = 0.1;  // constant, adam and clipup (its step size), > 0
  double beta1 = 0.9;          // adam, in [0, 1)
  double beta2 = 0.999;        // adam, in [0, 1)
  double epsilon = 1e-8;       // adam, > 0
  double tau_floor = 1e-2;     // > 0: tau never goes below it
  // ClipUp. A request that leaves max_speed unset gets 2 learning_rate
  // (EvoTorch's rule; ResolveJobSpec applies it).
  double momentum = 0.9;           // in [0, 1)
  double max_speed = 0.2;          // finite and > 0
  double tau_learning_rate = 0.1;  // finite and >= 0 (0: tau stays fixed)
  double tau_max_change = 0.2;     // in (0, 1): the largest relative change of tau_i per step
};

// InvalidArgument naming the field (e.g. "step.alpha") and its range.
absl::Status ValidateStepRule(const StepRule& rule);

// Adam's moments and ClipUp's velocity; each empty (size 0) until the
// rule's first non-zero step.
struct OptimizerState {
  Eigen::VectorXd m;  // 2d
  Eigen::VectorXd v;  // 2d
  int64_t t = 0;
  Eigen::VectorXd velocity;  // d: ClipUp's eta velocity
};

// Applies one step of `rule` along `direction` (2d) to `dist` and `state`.
// InvalidArgument for a direction of the wrong size or with non-finite
// entries; FailedPrecondition when the resulting eta or tau would not be
// finite (a learning rate of 1e308, say). On any error neither `dist` nor
// `state` is changed (the trainer turns it into a failed job).
absl::Status ApplyStep(const StepRule& rule, const Eigen::VectorXd& direction,
                       OptimizerState* state, SearchDistribution* dist);

enum class LambdaKind { kFixed = 0, kAdaptive = 1 };
// LambdaKindName / ParseLambdaKind: names.h.

// The paper's adaptive rule: start at lambda0; after each iteration multiply
// by `factor` when the iteration made progress (its batch mean return is
// above the previous batch's), divide by `factor` otherwise; keep within
// [min, max].
struct LambdaSchedule {
  LambdaKind kind = LambdaKind::kAdaptive;
  double lambda0 = 1e-6;  // >= 0 (fixed) or in [min, max] (adaptive)
  double factor = 10.0;   // > 1
  double min = 1e-8;      // > 0
  double max = 1e-2;      // >= min
};

absl::Status ValidateLambdaSchedule(const LambdaSchedule& schedule);

// The next lambda after an iteration that did (or did not) make progress.
double NextLambda(const LambdaSchedule& schedule, double lambda, bool progress);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_OPTIMIZER_H_
