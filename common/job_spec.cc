#include "common/job_spec.h"

#include <cmath>

#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

absl::Status OutOfRange(const std::string& field, const std::string& range, double value) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": must be ", range, ", got ", value));
}

}  // namespace

absl::StatusOr<int> ParameterDimension(const RolloutProblem& problem) {
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  if (!runner.ok()) return runner.status();
  return (*runner)->num_params();
}

absl::Status ValidateJobSpec(const JobSpec& spec) {
  if (spec.samples < 1 || spec.samples > kMaxSamples) {
    return OutOfRange("samples", absl::StrCat("in [1, ", kMaxSamples, "]"), spec.samples);
  }
  if (spec.sampling == Sampling::kSymmetric && spec.samples % 2 != 0) {
    return OutOfRange("samples", "even with symmetric sampling (antithetic pairs)", spec.samples);
  }
  if (spec.iterations < 0 || spec.iterations > kMaxIterations) {
    return OutOfRange("iterations", absl::StrCat("in [0, ", kMaxIterations, "]"), spec.iterations);
  }
  if (spec.problem.horizon < 1 || spec.problem.horizon > kMaxHorizon) {
    return OutOfRange("horizon", absl::StrCat("in [1, ", kMaxHorizon, "]"), spec.problem.horizon);
  }
  if (!std::isfinite(spec.problem.discount) || spec.problem.discount <= 0.0 ||
      spec.problem.discount > 1.0) {
    return OutOfRange("discount", "in (0, 1]", spec.problem.discount);
  }
  if (spec.test_episodes < 0 || spec.test_episodes > kMaxTestEpisodes) {
    return OutOfRange("test_episodes", absl::StrCat("in [0, ", kMaxTestEpisodes, "]"),
                      spec.test_episodes);
  }
  if (spec.test_interval < 0) return OutOfRange("test_interval", ">= 0", spec.test_interval);
  if (!std::isfinite(spec.initial_tau) || spec.initial_tau <= 0.0) {
    return OutOfRange("initial_tau", "finite and > 0", spec.initial_tau);
  }
  if (absl::Status s = ValidateStepRule(spec.step); !s.ok()) return s;
  if (absl::Status s = ValidateLambdaSchedule(spec.lambda); !s.ok()) return s;

  absl::StatusOr<int> dim = ParameterDimension(spec.problem);
  if (!dim.ok()) return dim.status();
  if (*dim < 1 || *dim > kMaxParameters) {
    return OutOfRange("policy", absl::StrCat("a policy with 1 to ", kMaxParameters, " parameters"),
                      *dim);
  }
  if (spec.initial_eta.size() != 0) {
    if (spec.initial_eta.size() != *dim) {
      return absl::InvalidArgumentError(absl::StrCat("initial_eta: must have d = ", *dim,
                                                     " entries (the policy's parameters), got ",
                                                     spec.initial_eta.size()));
    }
    for (Eigen::Index i = 0; i < spec.initial_eta.size(); ++i) {
      if (!std::isfinite(spec.initial_eta[i])) {
        return OutOfRange(absl::StrCat("initial_eta[", i, "]"), "finite", spec.initial_eta[i]);
      }
    }
  }
  if (spec.initial_tau_vector.size() != 0) {
    if (spec.initial_tau_vector.size() != *dim) {
      return absl::InvalidArgumentError(absl::StrCat("initial_tau: must have d = ", *dim,
                                                     " entries (the policy's parameters), got ",
                                                     spec.initial_tau_vector.size()));
    }
    for (Eigen::Index i = 0; i < spec.initial_tau_vector.size(); ++i) {
      const double t = spec.initial_tau_vector[i];
      if (!std::isfinite(t) || t <= 0.0) {
        return OutOfRange(absl::StrCat("initial_tau[", i, "]"), "finite and > 0", t);
      }
    }
  }
  return absl::OkStatus();
}

}  // namespace rpgpe
