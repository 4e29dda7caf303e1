#include "common/optimizer.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"

namespace rpgpe {

namespace {

bool Positive(double x) { return std::isfinite(x) && x > 0.0; }

absl::Status RangeError(const std::string& field, const std::string& range, double value) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": must be ", range, ", got ", value));
}

}  // namespace

absl::Status ValidateStepRule(const StepRule& rule) {
  if (!Positive(rule.alpha)) return RangeError("step.alpha", "finite and > 0", rule.alpha);
  if (!Positive(rule.learning_rate)) {
    return RangeError("step.learning_rate", "finite and > 0", rule.learning_rate);
  }
  if (!(rule.beta1 >= 0.0 && rule.beta1 < 1.0)) {
    return RangeError("step.beta1", "in [0, 1)", rule.beta1);
  }
  if (!(rule.beta2 >= 0.0 && rule.beta2 < 1.0)) {
    return RangeError("step.beta2", "in [0, 1)", rule.beta2);
  }
  if (!Positive(rule.epsilon)) return RangeError("step.epsilon", "finite and > 0", rule.epsilon);
  if (!Positive(rule.tau_floor)) {
    return RangeError("step.tau_floor", "finite and > 0", rule.tau_floor);
  }
  if (!(rule.momentum >= 0.0 && rule.momentum < 1.0)) {
    return RangeError("step.momentum", "in [0, 1)", rule.momentum);
  }
  if (!Positive(rule.max_speed)) {
    return RangeError("step.max_speed", "finite and > 0", rule.max_speed);
  }
  if (!std::isfinite(rule.tau_learning_rate) || rule.tau_learning_rate < 0.0) {
    return RangeError("step.tau_learning_rate", "finite and >= 0", rule.tau_learning_rate);
  }
  if (!(rule.tau_max_change > 0.0 && rule.tau_max_change < 1.0)) {
    return RangeError("step.tau_max_change", "in (0, 1)", rule.tau_max_change);
  }
  return absl::OkStatus();
}

absl::Status ApplyStep(const StepRule& rule, const Eigen::VectorXd& direction,
                       OptimizerState* state, SearchDistribution* dist) {
  const int d = dist->dim();
  if (direction.size() != 2 * d) {
    return absl::InvalidArgumentError(
        absl::StrCat("direction: must have 2d = ", 2 * d, " entries, got ", direction.size()));
  }
  if (!direction.allFinite()) {
    return absl::InvalidArgumentError(
        "direction: the gradient estimate is not finite (returns too large or tau too small)");
  }
  // stableNorm: the plain norm() squares the entries, so a finite direction
  // beyond ~1e154 would get norm inf (a silent zero step) and one below
  // ~1e-154 norm 0 (treated as no direction at all).
  const double norm = direction.stableNorm();
  if (norm == 0.0) return absl::OkStatus();

  // The optimizer state is updated on a copy, committed with rho only when
  // the step is finite.
  OptimizerState updated = *state;
  Eigen::VectorXd delta;
  switch (rule.kind) {
    case StepKind::kNormalized:
      delta = (rule.alpha / norm) * direction;
      break;
    case StepKind::kConstant:
      delta = rule.learning_rate * direction;
      break;
    case StepKind::kAdam: {
      if (updated.m.size() != 2 * d) {
        updated.m = Eigen::VectorXd::Zero(2 * d);
        updated.v = Eigen::VectorXd::Zero(2 * d);
        updated.t = 0;
      }
      ++updated.t;
      updated.m = rule.beta1 * updated.m + (1.0 - rule.beta1) * direction;
      updated.v = rule.beta2 * updated.v + (1.0 - rule.beta2) * direction.cwiseAbs2();
      const double m_scale = 1.0 / (1.0 - std::pow(rule.beta1, static_cast<double>(updated.t)));
      const double v_scale = 1.0 / (1.0 - std::pow(rule.beta2, static_cast<double>(updated.t)));
      delta = rule.learning_rate * (updated.m * m_scale).array() /
              ((updated.v * v_scale).array().sqrt() + rule.epsilon);
      break;
    }
    case StepKind::kClipUp: {
      if (updated.velocity.size() != d) updated.velocity = Eigen::VectorXd::Zero(d);
      const Eigen::VectorXd g = direction.head(d);
      const double g_norm = g.stableNorm();
      updated.velocity *= rule.momentum;
      if (g_norm > 0.0) updated.velocity += (rule.learning_rate / g_norm) * g;
      const double speed = updated.velocity.stableNorm();
      if (speed > rule.max_speed) updated.velocity *= rule.max_speed / speed;
      delta.resize(2 * d);
      delta.head(d) = updated.velocity;
      for (int i = 0; i < d; ++i) {
        const double bound = rule.tau_max_change * dist->tau[i];
        delta[d + i] = std::clamp(rule.tau_learning_rate * direction[d + i], -bound, bound);
      }
      break;
    }
  }
  Eigen::VectorXd eta = dist->eta + delta.head(d);
  Eigen::VectorXd tau = (dist->tau + delta.tail(d)).cwiseMax(rule.tau_floor);
  if (!eta.allFinite() || !tau.allFinite()) {
    // E.g. a learning rate of 1e308 times a finite direction. Nothing is
    // changed, so a caller that fails the job has stored no infinities.
    return absl::FailedPreconditionError(absl::StrCat(
        "the step makes ", !eta.allFinite() ? "eta" : "tau", " non-finite (|direction| = ", norm,
        "; step.learning_rate or step.alpha too large?)"));
  }
  dist->eta = std::move(eta);
  dist->tau = std::move(tau);
  *state = std::move(updated);
  return absl::OkStatus();
}

absl::Status ValidateLambdaSchedule(const LambdaSchedule& s) {
  if (!std::isfinite(s.lambda0) || s.lambda0 < 0.0) {
    return RangeError("lambda.lambda0", "finite and >= 0", s.lambda0);
  }
  if (s.kind == LambdaKind::kFixed) return absl::OkStatus();
  if (!Positive(s.min)) return RangeError("lambda.min", "finite and > 0", s.min);
  if (!std::isfinite(s.max) || s.max < s.min) {
    return RangeError("lambda.max", absl::StrCat("finite and >= lambda.min (", s.min, ")"), s.max);
  }
  if (!std::isfinite(s.factor) || s.factor <= 1.0) {
    return RangeError("lambda.factor", "finite and > 1", s.factor);
  }
  if (s.lambda0 < s.min || s.lambda0 > s.max) {
    return RangeError("lambda.lambda0",
                      absl::StrCat("in [lambda.min, lambda.max] = [", s.min, ", ", s.max,
                                   "] for the adaptive schedule"),
                      s.lambda0);
  }
  return absl::OkStatus();
}

double NextLambda(const LambdaSchedule& s, double lambda, bool progress) {
  if (s.kind == LambdaKind::kFixed) return lambda;
  const double next = progress ? lambda * s.factor : lambda / s.factor;
  return std::clamp(next, s.min, s.max);
}

}  // namespace rpgpe
