// A training job: everything the trainer (in-process or through the
// coordinator) needs, in domain types.
//
// A job arrives as a JobRequest (what the user set: flags, a spec file, a
// SubmitJob call; the wire format converts to it in proto/convert.h) and
// is resolved once, by ResolveJobSpec, into a JobSpec with every default
// explicit and every field validated. Stores and workers keep the resolved
// JobSpec; nothing resolves it again.
#ifndef RPGPE_COMMON_JOB_SPEC_H_
#define RPGPE_COMMON_JOB_SPEC_H_

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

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

// The policy as requested; unset fields take PolicySpec's defaults.
struct PolicyRequest {
  std::string kind;      // "" = "linear"
  std::string features;  // "" = the environment's
  std::optional<bool> bias;
  std::vector<std::vector<double>> rbf_centers;
  std::optional<double> rbf_width;
  std::vector<int> hidden;
  std::optional<double> output_tanh_scale;
};

struct StepRequest {
  std::string kind;  // "" = "normalized"
  std::optional<double> alpha, learning_rate, beta1, beta2, epsilon, tau_floor;
};

struct LambdaRequest {
  std::string kind;  // "" = "adaptive"
  std::optional<double> lambda0, factor, min, max;
};

// A job as submitted: names as text ("" = the default), numbers unset =
// the default (the environment's horizon and discount, JobSpec's other
// defaults).
struct JobRequest {
  std::string name;  // free-form label (not part of the spec)
  EnvSpec env;
  PolicyRequest policy;
  std::string method;             // "" = r-pgpe-ob
  std::string variance_gradient;  // "" = paper
  StepRequest step;
  LambdaRequest lambda;
  std::string sampling;  // "" = iid
  std::optional<int> samples, horizon, iterations, test_episodes, test_interval;
  std::optional<double> discount;
  std::optional<uint64_t> seed;
  std::string eta_init;  // "" = normal
  std::vector<double> initial_eta;
  std::optional<double> initial_tau;
  std::vector<double> initial_tau_vector;
};

// Limits that keep one job within a coordinator's means (kMaxHorizon is in
// rollout.h, kMaxParameters in policy.h).
inline constexpr int kMaxSamples = 1'000'000;
inline constexpr int kMaxIterations = 10'000'000;
inline constexpr int kMaxTestEpisodes = 1'000'000;
// Bounds on what a request may carry (checked first by ResolveJobSpec).
inline constexpr size_t kMaxJobNameBytes = 256;
inline constexpr size_t kMaxNameBytes = 128;  // env, parameter, method, ... names
inline constexpr size_t kMaxEnvParams = 256;
inline constexpr size_t kMaxRbfDimensions = 64;
inline constexpr size_t kMaxRbfCentresPerDimension = 4096;

// Applies the defaults (the environment's horizon and discount from
// EnvironmentRegistry::Global()), parses the names and validates the result
// (ValidateJobSpec). InvalidArgument naming the field otherwise, e.g.
// "env.name: required", "method: unknown 'x'; accepted: ...".
absl::StatusOr<JobSpec> ResolveJobSpec(const JobRequest& request);

// The request that resolves to `spec`: every field explicit.
JobRequest RequestFor(const JobSpec& spec, std::string name = "");

// Number of policy parameters d of the problem (builds the policy).
absl::StatusOr<int> ParameterDimension(const RolloutProblem& problem);

// OK, or InvalidArgument naming the field and its accepted range. Checks
// names (env, its parameters, policy), every numeric range, finiteness, and
// the lengths of the given initial vectors against d.
absl::Status ValidateJobSpec(const JobSpec& spec);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_JOB_SPEC_H_
