// A training job: everything the trainer (in-process or through the
// coordinator) needs, in domain types. The protobuf JobSpec (proto/) converts
// to and from this in one place.
#ifndef RPGPE_COMMON_JOB_SPEC_H_
#define RPGPE_COMMON_JOB_SPEC_H_

#include <Eigen/Core>
#include <cstdint>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/estimator.h"
#include "common/optimizer.h"
#include "common/rollout.h"
#include "common/search_distribution.h"

namespace rpgpe {

enum class EtaInit { kNormal = 0, kZero = 1 };  // eta0 ~ N(0, I) (from the seed) or 0

struct JobSpec {
  RolloutProblem problem;  // env, policy, horizon T, discount gamma, seed
  Method method = Method::kRPgpeOb;
  VarianceGradient variance_gradient = VarianceGradient::kPaper;
  StepRule step;
  LambdaSchedule lambda;
  Sampling sampling = Sampling::kIid;
  int samples = 10;     // N per iteration
  int iterations = 50;  // number of updates
  EtaInit eta_init = EtaInit::kNormal;
  Eigen::VectorXd initial_eta;         // d, or empty for eta_init
  double initial_tau = 1.0;            // every tau_i, unless initial_tau_vector is given
  Eigen::VectorXd initial_tau_vector;  // d, or empty
  int test_episodes = 100;             // fresh episodes for the final test return
  int test_interval = 0;               // also measure it every k iterations (0: only at the end)
};

// Limits that keep one job within a coordinator's means (kMaxHorizon is in
// rollout.h, kMaxParameters in policy.h).
inline constexpr int kMaxSamples = 1'000'000;
inline constexpr int kMaxIterations = 10'000'000;
inline constexpr int kMaxTestEpisodes = 1'000'000;

// Number of policy parameters d of the problem (builds the policy).
absl::StatusOr<int> ParameterDimension(const RolloutProblem& problem);

// OK, or InvalidArgument naming the field and its accepted range. Checks
// names (env, its parameters, policy), every numeric range, finiteness, and
// the lengths of the given initial vectors against d.
absl::Status ValidateJobSpec(const JobSpec& spec);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_JOB_SPEC_H_
