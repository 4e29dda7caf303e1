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
#include "common/environment.h"
#include "common/estimator.h"
#include "common/optimizer.h"
#include "common/rollout.h"
#include "common/search_distribution.h"

namespace rpgpe {

enum class EtaInit { kNormal = 0, kZero = 1 };  // eta0 ~ N(0, I) (from the seed) or 0

struct IterationRecord;  // common/trainer.h

// Which iterations keep their d-sized vectors (the record's before, after
// and direction: 6d doubles) in the job's history; the scalars and returns
// are always kept. kEvery records iterations 0, K, 2K, ... and always the
// last one (iterations - 1). kAuto is what a request asks for by default;
// BindEnvironment resolves it to kAll when the policy's dimension d is at
// most kRecordVectorsAutoMaxDimension and to kNone above, so a bound spec
// made by ResolveJobSpec never holds kAuto. A bound spec stored before the
// policy existed decodes as kAuto and records everything (what it did).
struct RecordVectors {
  enum class Kind { kAuto = 0, kAll = 1, kNone = 2, kEvery = 3 };
  Kind kind = Kind::kAuto;
  int64_t every = 0;  // K >= 1 for kEvery; 0 otherwise
};
inline constexpr int kRecordVectorsAutoMaxDimension = 16384;

// "auto", "all", "none", "every:K".
std::string RecordVectorsName(const RecordVectors& policy);
// The inverse of RecordVectorsName ("" is "auto"). InvalidArgument naming
// record_vectors and the accepted forms otherwise (K an integer >= 1).
absl::StatusOr<RecordVectors> ParseRecordVectors(absl::string_view text);

struct JobSpec {
  // env, policy, horizon T, discount gamma, seed. Until the environment is
  // bound (environment.name empty), horizon and discount are 0 when the
  // request left them to the environment.
  RolloutProblem problem;
  // The descriptor the job was resolved against (dimensions, version,
  // defaults, fingerprint), stored with the job: the coordinator sizes the
  // policy from it and sends chunks only to workers offering this name,
  // version and fingerprint. Empty name: not bound yet (a job submitted with
  // wait_for_env before any worker offered its environment).
  EnvironmentInfo environment;
  Method method = Method::kRPgpeOb;
  VarianceGradient variance_gradient = VarianceGradient::kPaper;
  StepRule step;
  LambdaSchedule lambda;
  Sampling sampling = Sampling::kIid;  // kSymmetric required by Method::kSysPgpe
  // Applied to each batch's returns before the estimator (estimator.h).
  FitnessShaping fitness_shaping = FitnessShaping::kNone;
  int samples = 10;     // N per iteration
  int iterations = 50;  // number of updates
  EtaInit eta_init = EtaInit::kNormal;
  Eigen::VectorXd initial_eta;         // d, or empty for eta_init
  double initial_tau = 1.0;            // every tau_i, unless initial_tau_vector is given
  Eigen::VectorXd initial_tau_vector;  // d, or empty
  int test_episodes = 100;             // fresh episodes for the final test return
  int test_interval = 0;               // also measure it every k iterations (0: only at the end)
  RecordVectors record_vectors;        // which records keep their d-sized vectors
  // The preset the request named ("paper" or "field"; "" for requests
  // before presets, which are "paper"): shown by status, every value it
  // filled in already resolved above.
  std::string preset;
};

// The policy as requested; unset fields take PolicySpec's defaults.
struct PolicyRequest {
  std::string kind;      // "" = "linear"
  std::string features;  // "" = the environment's
  std::optional<bool> bias;
  std::vector<std::vector<double>> rbf_centers;
  std::optional<double> rbf_width;
  std::vector<double> rbf_widths;  // empty = rbf_width in every dimension
  std::optional<int> rbf_grid;     // unset = the environment's grid, or the default
  std::vector<int> hidden;
  std::optional<double> output_tanh_scale;
};

struct StepRequest {
  std::string kind;  // "" = "normalized"
  std::optional<double> alpha, learning_rate, beta1, beta2, epsilon, tau_floor;
  // ClipUp; max_speed unset = 2 x the resolved learning_rate.
  std::optional<double> momentum, max_speed, tau_learning_rate, tau_max_change;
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
  std::string env_version;  // "" = whichever version the workers offer (if only one)
  // "" = whichever fingerprint the build rule chooses
  // (server/environment_catalog.h); else only workers whose build of the
  // environment has this fingerprint ("p1:" + 16 hex digits, as `rpgpe envs`
  // shows it).
  std::string env_fingerprint;
  // Accept the job although no live worker offers its environment; it then
  // waits for one (and is resolved against the first offer).
  bool wait_for_env = false;
  PolicyRequest policy;
  std::string method;             // "" = r-pgpe-ob
  std::string variance_gradient;  // "" = paper
  StepRequest step;
  LambdaRequest lambda;
  std::string sampling;         // "" = iid
  std::string fitness_shaping;  // "" = none
  std::optional<int> samples, horizon, iterations, test_episodes, test_interval;
  std::optional<double> discount;
  std::optional<uint64_t> seed;
  std::optional<int64_t> rollout_budget_ms;  // default DefaultRolloutBudgetMs(T) (rollout.h)
  std::string eta_init;                      // "" = normal
  std::vector<double> initial_eta;
  std::optional<double> initial_tau;
  std::vector<double> initial_tau_vector;
  std::string record_vectors;  // "" = auto; see ParseRecordVectors
  std::string preset;          // "" = paper; see ApplyPreset
  std::string obs_norm;        // "" = none; "running": observation_norm.h
};

// The presets a request may name: "paper" (the default: the paper's
// R-PGPE_OB with its normalized steps, every default as JobSpec's) and
// "field" (the configuration of the field's PGPE, EvoTorch's and estool's
// defaults: method sys-pgpe on symmetric samples, fitness shaping
// centered-ranks, step clipup with step size 0.5, maximum speed 1, momentum
// 0.9, tau learning rate 0.1 and tau max change 0.2, eta_init zero, 50
// samples and 300 iterations; EXPERIMENTS.md, "Presets", has what it
// reaches). A preset fills only the fields the request leaves unset, so
// explicit values win; the step rule's parameters only when the step rule
// is the preset's (an explicit --step adam keeps Adam's defaults).
// InvalidArgument naming preset and the accepted names for another name.
absl::Status ApplyPreset(JobRequest* request);
inline constexpr char kPresetPaper[] = "paper";
inline constexpr char kPresetField[] = "field";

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

// Applies the defaults (the environment's horizon and discount from `env`),
// parses the names, binds `env` (BindEnvironment) and validates the result
// (ValidateJobSpec). With env == nullptr (the environment is not known yet)
// everything that does not depend on the environment is resolved and
// validated, and the spec stays unbound. InvalidArgument naming the field
// otherwise, e.g. "env.name: required", "method: unknown 'x'; accepted: ...".
absl::StatusOr<JobSpec> ResolveJobSpec(const JobRequest& request, const EnvironmentInfo* env);
// As above, against the descriptor of EnvironmentRegistry::Global() (the
// compiled-in environments and loaded plugins: what `rpgpe local` runs).
// InvalidArgument naming env.name for an unknown environment.
absl::StatusOr<JobSpec> ResolveJobSpec(const JobRequest& request);

// Binds an unbound (or rebinds a) spec to `env`: stores the descriptor,
// fills in the environment's horizon and discount where the spec has 0,
// resolves features "auto" (and the normalized RBF grid), validates the
// result (ValidateJobSpec) and writes the policy out as the environment
// completes it (ExplicitPolicySpec: features, bias, centres and widths, so
// that the spec shows the policy its workers build; the policy is the same
// one, so a spec bound before this was written resumes unchanged). InvalidArgument naming env.name
// when env.name differs from the spec's, env.version when a pinned version
// differs, or the field ValidateJobSpec names.
absl::Status BindEnvironment(const EnvironmentInfo& env, JobSpec* spec);

// The request that resolves to `spec`: every field explicit.
JobRequest RequestFor(const JobSpec& spec, std::string name = "");

// Number of policy parameters d of the problem, built with the environment
// of EnvironmentRegistry::Global() (what a worker runs).
absl::StatusOr<int> ParameterDimension(const RolloutProblem& problem);
// Number of policy parameters d of a bound spec, from its descriptor alone.
// InvalidArgument naming env.name when the spec is not bound.
absl::StatusOr<int> ParameterDimension(const JobSpec& spec);

// OK, or InvalidArgument naming the field and its accepted range. Checks
// the environment's parameters against the bound descriptor, the policy,
// every numeric range, finiteness, and the lengths of the given initial
// vectors against d. An unbound spec fails with env.name.
absl::Status ValidateJobSpec(const JobSpec& spec);

// True when `spec`'s record-vector policy keeps the vectors of `iteration`
// (kAuto and kAll: always; kNone: never; kEvery K: iteration % K == 0 or
// iteration == spec.iterations - 1).
bool RecordsVectors(const JobSpec& spec, int64_t iteration);
// Clears record->before, ->after, ->direction and the normalizer
// (obs_mean, obs_std) when the policy does not keep the vectors of
// record->iteration; leaves the record as it is otherwise.
void StripUnrecordedVectors(const JobSpec& spec, IterationRecord* record);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_JOB_SPEC_H_
