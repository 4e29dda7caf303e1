#include "common/job_spec.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"
#include "common/environment.h"
#include "common/environment_fingerprint.h"
#include "common/names.h"
#include "common/observation_norm.h"
#include "common/policy.h"
#include "common/trainer.h"

namespace rpgpe {
namespace {

absl::Status OutOfRange(const std::string& field, const std::string& range, double value) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": must be ", range, ", got ", value));
}
// For 64-bit values, which a double would print rounded (6.048e+08).
absl::Status OutOfRangeInteger(const std::string& field, const std::string& range, int64_t value) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": must be ", range, ", got ", value));
}

absl::Status ValidateUnboundFields(const JobSpec& spec);

}  // namespace

namespace {

// Every string and list a request carries is bounded before anything else
// looks at it (a 10 MB name would make every `rpgpe list` reply fail; a
// 100 KB bad value would be echoed into an error too large for gRPC).
absl::Status ValidateRequestSizes(const JobRequest& r) {
  const auto too_long = [](const char* field, absl::string_view value, size_t max) {
    return absl::InvalidArgumentError(absl::StrCat(
        field, ": at most ", max, " bytes, got ", value.size(), " (", QuoteForMessage(value), ")"));
  };
  if (r.name.size() > kMaxJobNameBytes) return too_long("name", r.name, kMaxJobNameBytes);
  if (r.env.name.size() > kMaxNameBytes) return too_long("env.name", r.env.name, kMaxNameBytes);
  if (r.env_version.size() > kMaxNameBytes) {
    return too_long("env.version", r.env_version, kMaxNameBytes);
  }
  if (!r.env_fingerprint.empty() && !IsFingerprint(r.env_fingerprint)) {
    return absl::InvalidArgumentError(
        absl::StrCat("env.fingerprint: a fingerprint as `rpgpe envs` shows it (\"p1:\" and 16 "
                     "lower-case hex digits), got ",
                     QuoteForMessage(r.env_fingerprint.substr(0, kMaxNameBytes))));
  }
  if (r.env.params.size() > kMaxEnvParams) {
    return absl::InvalidArgumentError(absl::StrCat("env.params: at most ", kMaxEnvParams,
                                                   " parameters, got ", r.env.params.size()));
  }
  for (const auto& [key, value] : r.env.params) {
    if (key.size() > kMaxNameBytes) return too_long("env.params (a name)", key, kMaxNameBytes);
  }
  for (const auto& [field, value] :
       {std::pair<const char*, const std::string*>{"method", &r.method},
        {"variance_gradient", &r.variance_gradient},
        {"sampling", &r.sampling},
        {"fitness_shaping", &r.fitness_shaping},
        {"preset", &r.preset},
        {"obs_norm", &r.obs_norm},
        {"eta_init", &r.eta_init},
        {"step.kind", &r.step.kind},
        {"lambda.kind", &r.lambda.kind},
        {"policy.kind", &r.policy.kind},
        {"policy.features", &r.policy.features}}) {
    if (value->size() > kMaxNameBytes) return too_long(field, *value, kMaxNameBytes);
  }
  if (r.policy.rbf_centers.size() > kMaxRbfDimensions) {
    return absl::InvalidArgumentError(absl::StrCat("policy.rbf_centers: at most ",
                                                   kMaxRbfDimensions, " state dimensions, got ",
                                                   r.policy.rbf_centers.size()));
  }
  for (const auto& centers : r.policy.rbf_centers) {
    if (centers.size() > kMaxRbfCentresPerDimension) {
      return absl::InvalidArgumentError(
          absl::StrCat("policy.rbf_centers: at most ", kMaxRbfCentresPerDimension,
                       " centres per dimension, got ", centers.size()));
    }
  }
  if (r.policy.rbf_widths.size() > kMaxRbfDimensions) {
    return absl::InvalidArgumentError(absl::StrCat("policy.rbf_widths: at most ", kMaxRbfDimensions,
                                                   " state dimensions, got ",
                                                   r.policy.rbf_widths.size()));
  }
  if (r.policy.rbf_grid &&
      (*r.policy.rbf_grid < 1 || *r.policy.rbf_grid > kMaxRbfGridPerDimension)) {
    return absl::InvalidArgumentError(
        absl::StrCat("policy.rbf_grid: must be in [1, ", kMaxRbfGridPerDimension,
                     "] centres per dimension, got ", *r.policy.rbf_grid));
  }
  if (r.policy.hidden.size() > static_cast<size_t>(kMaxHiddenLayers)) {
    return absl::InvalidArgumentError(absl::StrCat("policy.hidden: at most ", kMaxHiddenLayers,
                                                   " layers, got ", r.policy.hidden.size()));
  }
  for (const auto& [field, list] :
       {std::pair<const char*, const std::vector<double>*>{"initial_eta", &r.initial_eta},
        {"initial_tau", &r.initial_tau_vector}}) {
    if (list->size() > static_cast<size_t>(kMaxParameters)) {
      return absl::InvalidArgumentError(
          absl::StrCat(field, ": at most ", kMaxParameters, " entries, got ", list->size()));
    }
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<JobSpec> ResolveJobSpec(const JobRequest& r) {
  if (absl::Status s = ValidateRequestSizes(r); !s.ok()) return s;
  if (r.env.name.empty())
    return absl::InvalidArgumentError("env.name: required (e.g. lq, mountain-car)");
  absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(r.env.name);
  if (!info.ok()) return info.status();
  return ResolveJobSpec(r, &*info);
}

absl::Status ApplyPreset(JobRequest* r) {
  if (r->preset.empty() || r->preset == kPresetPaper) return absl::OkStatus();
  if (r->preset != kPresetField) {
    return absl::InvalidArgumentError(absl::StrCat("preset: unknown ", QuoteForMessage(r->preset),
                                                   "; accepted: ", kPresetPaper, ", ",
                                                   kPresetField));
  }
  const auto fill = [](std::string* text, const char* value) {
    if (text->empty()) *text = value;
  };
  fill(&r->method, "sys-pgpe");
  fill(&r->sampling, "symmetric");
  fill(&r->fitness_shaping, "centered-ranks");
  fill(&r->eta_init, "zero");
  // The policy's inputs (EXPERIMENTS.md, "Presets"): normalized states, a
  // bias, and an RBF grid over them where it is small (features "auto").
  fill(&r->obs_norm, "running");
  fill(&r->policy.features, kAutoFeatures);
  if (!r->policy.bias) r->policy.bias = true;
  fill(&r->step.kind, "clipup");
  if (r->step.kind == "clipup") {
    if (!r->step.learning_rate) r->step.learning_rate = 0.5;
    if (!r->step.max_speed) r->step.max_speed = 1.0;
    if (!r->step.momentum) r->step.momentum = 0.9;
    if (!r->step.tau_learning_rate) r->step.tau_learning_rate = 0.1;
    if (!r->step.tau_max_change) r->step.tau_max_change = 0.2;
  }
  if (!r->samples) r->samples = 50;
  if (!r->iterations) r->iterations = 300;
  return absl::OkStatus();
}

absl::StatusOr<JobSpec> ResolveJobSpec(const JobRequest& request, const EnvironmentInfo* info) {
  if (absl::Status s = ValidateRequestSizes(request); !s.ok()) return s;
  JobRequest r = request;
  if (absl::Status s = ApplyPreset(&r); !s.ok()) return s;
  JobSpec spec;
  spec.preset = r.preset.empty() ? kPresetPaper : r.preset;
  if (r.env.name.empty())
    return absl::InvalidArgumentError("env.name: required (e.g. lq, mountain-car)");
  spec.problem.env = r.env;
  spec.environment = EnvironmentInfo();
  spec.environment.version = r.env_version;  // the pins, until bound
  spec.environment.fingerprint = r.env_fingerprint;

  PolicySpec& policy = spec.problem.policy;
  policy.kind = r.policy.kind.empty() ? "linear" : r.policy.kind;
  policy.features = r.policy.features;
  policy.bias = r.policy.bias;
  policy.rbf_centers = r.policy.rbf_centers;
  if (r.policy.rbf_width) policy.rbf_width = *r.policy.rbf_width;
  policy.rbf_widths = r.policy.rbf_widths;
  policy.rbf_grid = r.policy.rbf_grid.value_or(0);
  policy.hidden = r.policy.hidden;
  if (r.policy.output_tanh_scale) policy.output_tanh_scale = *r.policy.output_tanh_scale;

  // 0: the environment's, filled in by BindEnvironment.
  spec.problem.horizon = r.horizon.value_or(0);
  spec.problem.discount = r.discount.value_or(0.0);
  if (r.horizon && (*r.horizon < 1 || *r.horizon > kMaxHorizon)) {
    return OutOfRange("horizon", absl::StrCat("in [1, ", kMaxHorizon, "]"), *r.horizon);
  }
  if (r.discount && (!std::isfinite(*r.discount) || *r.discount <= 0.0 || *r.discount > 1.0)) {
    return OutOfRange("discount", "in (0, 1]", *r.discount);
  }
  spec.problem.seed = r.seed.value_or(1);
  // 0: the default of the horizon, filled in by BindEnvironment.
  spec.problem.rollout_budget_ms = r.rollout_budget_ms.value_or(0);
  if (r.rollout_budget_ms &&
      (*r.rollout_budget_ms < 1 || *r.rollout_budget_ms > kMaxRolloutBudgetMs)) {
    return OutOfRangeInteger("rollout_budget_ms",
                             absl::StrCat("in [1, ", kMaxRolloutBudgetMs, "] (ms)"),
                             *r.rollout_budget_ms);
  }

  const auto parse = [](const std::string& text, auto parser, auto* out) -> absl::Status {
    if (text.empty()) return absl::OkStatus();
    auto value = parser(text);
    if (!value.ok()) return value.status();
    *out = *value;
    return absl::OkStatus();
  };
  if (absl::Status s = parse(r.method, ParseMethod, &spec.method); !s.ok()) return s;
  if (absl::Status s = parse(r.variance_gradient, ParseVarianceGradient, &spec.variance_gradient);
      !s.ok()) {
    return s;
  }
  if (absl::Status s = parse(r.step.kind, ParseStepKind, &spec.step.kind); !s.ok()) return s;
  if (r.step.alpha) spec.step.alpha = *r.step.alpha;
  if (r.step.learning_rate) spec.step.learning_rate = *r.step.learning_rate;
  if (r.step.beta1) spec.step.beta1 = *r.step.beta1;
  if (r.step.beta2) spec.step.beta2 = *r.step.beta2;
  if (r.step.epsilon) spec.step.epsilon = *r.step.epsilon;
  if (r.step.tau_floor) spec.step.tau_floor = *r.step.tau_floor;
  if (r.step.momentum) spec.step.momentum = *r.step.momentum;
  // EvoTorch's ClipUp default: twice the step size (other rules ignore it
  // and keep StepRule's default).
  if (r.step.max_speed) {
    spec.step.max_speed = *r.step.max_speed;
  } else if (spec.step.kind == StepKind::kClipUp) {
    spec.step.max_speed = 2.0 * spec.step.learning_rate;
  }
  if (r.step.tau_learning_rate) spec.step.tau_learning_rate = *r.step.tau_learning_rate;
  if (r.step.tau_max_change) spec.step.tau_max_change = *r.step.tau_max_change;
  if (absl::Status s = parse(r.lambda.kind, ParseLambdaKind, &spec.lambda.kind); !s.ok()) return s;
  if (r.lambda.lambda0) spec.lambda.lambda0 = *r.lambda.lambda0;
  if (r.lambda.factor) spec.lambda.factor = *r.lambda.factor;
  if (r.lambda.min) spec.lambda.min = *r.lambda.min;
  if (r.lambda.max) spec.lambda.max = *r.lambda.max;
  if (absl::Status s = parse(r.sampling, ParseSampling, &spec.sampling); !s.ok()) return s;
  if (absl::Status s = parse(r.fitness_shaping, ParseFitnessShaping, &spec.fitness_shaping);
      !s.ok()) {
    return s;
  }
  if (absl::Status s = parse(r.obs_norm, ParseObsNorm, &spec.problem.obs_norm); !s.ok()) return s;
  if (r.samples) spec.samples = *r.samples;
  if (r.iterations) spec.iterations = *r.iterations;
  if (absl::Status s = parse(r.eta_init, ParseEtaInit, &spec.eta_init); !s.ok()) return s;
  spec.initial_eta = Eigen::Map<const Eigen::VectorXd>(
      r.initial_eta.data(), static_cast<Eigen::Index>(r.initial_eta.size()));
  if (r.initial_tau) spec.initial_tau = *r.initial_tau;
  spec.initial_tau_vector = Eigen::Map<const Eigen::VectorXd>(
      r.initial_tau_vector.data(), static_cast<Eigen::Index>(r.initial_tau_vector.size()));
  if (r.test_episodes) spec.test_episodes = *r.test_episodes;
  if (r.test_interval) spec.test_interval = *r.test_interval;
  absl::StatusOr<RecordVectors> record_vectors = ParseRecordVectors(r.record_vectors);
  if (!record_vectors.ok()) return record_vectors.status();
  spec.record_vectors = *record_vectors;

  if (info == nullptr) {
    if (absl::Status s = ValidateUnboundFields(spec); !s.ok()) return s;
    return spec;
  }
  if (absl::Status s = BindEnvironment(*info, &spec); !s.ok()) return s;
  return spec;
}

// With obs_norm running and RBF features without centres, the policy sees
// normalized states, so the grid is NormalizedRbfGrid (rbf_grid K, or
// kDefaultNormalizedRbfGrid), written into the spec as explicit centres and
// per-dimension widths (the spacing times rbf_width unless rbf_widths are
// given): what status shows and the workers build. Neither the environment's
// default grid nor its observation bounds apply (they are in raw units).
// Binding again changes nothing (the centres are then the job's own).
namespace {

absl::Status ExpandNormalizedRbfGrid(JobSpec* spec) {
  PolicySpec& policy = spec->problem.policy;
  const std::string& features =
      policy.features.empty() ? spec->environment.defaults.features : policy.features;
  if (spec->problem.obs_norm != ObsNorm::kRunning || features != "rbf" ||
      !policy.rbf_centers.empty() || spec->environment.state_dim < 1) {
    return absl::OkStatus();
  }
  absl::StatusOr<RbfGrid> grid =
      NormalizedRbfGrid(spec->environment.state_dim,
                        policy.rbf_grid != 0 ? policy.rbf_grid : kDefaultNormalizedRbfGrid);
  if (!grid.ok()) return grid.status();
  policy.features = "rbf";
  policy.rbf_centers = std::move(grid->centers);
  if (policy.rbf_widths.empty()) {
    for (double spacing : grid->widths) policy.rbf_widths.push_back(spacing * policy.rbf_width);
  }
  policy.rbf_grid = 0;
  return absl::OkStatus();
}

// features "auto" becomes "rbf" (with the normalized grid expanded) or
// "identity" (policy.h, kAutoFeatures).
absl::Status ResolveAutoFeatures(JobSpec* spec) {
  PolicySpec& policy = spec->problem.policy;
  if (policy.features != kAutoFeatures) return absl::OkStatus();
  if (policy.kind == "linear") {
    JobSpec rbf = *spec;
    rbf.problem.policy.features = "rbf";
    if (ExpandNormalizedRbfGrid(&rbf).ok()) {
      absl::StatusOr<std::unique_ptr<FeatureMap>> map =
          MakeFeatureMap(rbf.problem.policy, rbf.environment);
      const bool bias = rbf.problem.policy.bias.value_or(rbf.environment.defaults.bias);
      if (map.ok() && (*map)->output_dim() - (bias ? 1 : 0) <= kAutoRbfMaxKernels) {
        *spec = std::move(rbf);
        return absl::OkStatus();
      }
    }
  }
  policy.features = "identity";
  return absl::OkStatus();
}

}  // namespace

absl::Status BindEnvironment(const EnvironmentInfo& env, JobSpec* spec) {
  if (env.name != spec->problem.env.name) {
    return absl::InvalidArgumentError(absl::StrCat("env.name: the job's environment is ",
                                                   QuoteForMessage(spec->problem.env.name),
                                                   ", not ", QuoteForMessage(env.name)));
  }
  const std::string& pinned = spec->environment.version;
  if (!pinned.empty() && pinned != env.version) {
    return absl::InvalidArgumentError(absl::StrCat(
        "env.version: the job asks for ", QuoteForMessage(env.name), " version ",
        QuoteForMessage(pinned), ", the descriptor is version ", QuoteForMessage(env.version)));
  }
  const std::string& pinned_fingerprint = spec->environment.fingerprint;
  if (!pinned_fingerprint.empty() && pinned_fingerprint != env.fingerprint) {
    return absl::InvalidArgumentError(
        absl::StrCat("env.fingerprint: the job asks for the build of ", QuoteForMessage(env.name),
                     " with fingerprint ", QuoteForMessage(pinned_fingerprint),
                     ", the descriptor's is ", QuoteForMessage(env.fingerprint)));
  }
  JobSpec bound = *spec;
  bound.environment = env;
  if (bound.problem.horizon == 0) bound.problem.horizon = env.defaults.horizon;
  if (bound.problem.discount == 0.0) bound.problem.discount = env.defaults.discount;
  if (bound.problem.rollout_budget_ms == 0) {
    bound.problem.rollout_budget_ms = DefaultRolloutBudgetMs(bound.problem.horizon);
  }
  if (absl::Status s = ResolveAutoFeatures(&bound); !s.ok()) return s;
  if (absl::Status s = ExpandNormalizedRbfGrid(&bound); !s.ok()) return s;
  if (absl::Status s = ValidateJobSpec(bound); !s.ok()) return s;
  // The policy as the environment completes it (features, bias, centres,
  // widths), so that the job's spec says what its workers build.
  absl::StatusOr<PolicySpec> policy = ExplicitPolicySpec(bound.problem.policy, env);
  if (!policy.ok()) return policy.status();
  bound.problem.policy = *std::move(policy);
  if (bound.record_vectors.kind == RecordVectors::Kind::kAuto) {
    absl::StatusOr<int> dim = ParameterDimension(bound);
    if (!dim.ok()) return dim.status();
    bound.record_vectors.kind = *dim <= kRecordVectorsAutoMaxDimension ? RecordVectors::Kind::kAll
                                                                       : RecordVectors::Kind::kNone;
    bound.record_vectors.every = 0;
  }
  *spec = std::move(bound);
  return absl::OkStatus();
}

std::string RecordVectorsName(const RecordVectors& policy) {
  switch (policy.kind) {
    case RecordVectors::Kind::kAuto:
      return "auto";
    case RecordVectors::Kind::kAll:
      return "all";
    case RecordVectors::Kind::kNone:
      return "none";
    case RecordVectors::Kind::kEvery:
      return absl::StrCat("every:", policy.every);
  }
  return absl::StrCat("invalid(", static_cast<int>(policy.kind), ")");
}

absl::StatusOr<RecordVectors> ParseRecordVectors(absl::string_view text) {
  RecordVectors policy;
  if (text.empty() || text == "auto") return policy;
  if (text == "all") {
    policy.kind = RecordVectors::Kind::kAll;
    return policy;
  }
  if (text == "none") {
    policy.kind = RecordVectors::Kind::kNone;
    return policy;
  }
  absl::string_view k = text;
  int64_t every = 0;
  if (absl::ConsumePrefix(&k, "every:") && !k.empty() &&
      std::all_of(k.begin(), k.end(), [](char c) { return c >= '0' && c <= '9'; }) &&
      absl::SimpleAtoi(k, &every) && every >= 1) {
    policy.kind = RecordVectors::Kind::kEvery;
    policy.every = every;
    return policy;
  }
  return absl::InvalidArgumentError(absl::StrCat(
      "record_vectors: unknown ", QuoteForMessage(text), "; accepted: auto (all when d <= ",
      kRecordVectorsAutoMaxDimension, ", none above), all, none, every:K (K an integer >= 1)"));
}

bool RecordsVectors(const JobSpec& spec, int64_t iteration) {
  switch (spec.record_vectors.kind) {
    case RecordVectors::Kind::kNone:
      return false;
    case RecordVectors::Kind::kEvery:
      return spec.record_vectors.every >= 1 &&
             (iteration % spec.record_vectors.every == 0 || iteration == spec.iterations - 1);
    case RecordVectors::Kind::kAuto:
    case RecordVectors::Kind::kAll:
      return true;
  }
  return true;
}

void StripUnrecordedVectors(const JobSpec& spec, IterationRecord* record) {
  if (RecordsVectors(spec, record->iteration)) return;
  record->before = SearchDistribution();
  record->after = SearchDistribution();
  record->direction = Eigen::VectorXd();
  record->obs_mean = Eigen::VectorXd();
  record->obs_std = Eigen::VectorXd();
}

JobRequest RequestFor(const JobSpec& spec, std::string name) {
  JobRequest r;
  r.name = std::move(name);
  r.env = spec.problem.env;
  r.env_version = spec.environment.version;
  r.env_fingerprint = spec.environment.fingerprint;
  const PolicySpec& policy = spec.problem.policy;
  r.policy.kind = policy.kind;
  r.policy.features = policy.features;
  r.policy.bias = policy.bias;
  r.policy.rbf_centers = policy.rbf_centers;
  r.policy.rbf_width = policy.rbf_width;
  r.policy.rbf_widths = policy.rbf_widths;
  if (policy.rbf_grid != 0) r.policy.rbf_grid = policy.rbf_grid;
  r.policy.hidden = policy.hidden;
  r.policy.output_tanh_scale = policy.output_tanh_scale;
  r.method = MethodName(spec.method);
  r.variance_gradient = VarianceGradientName(spec.variance_gradient);
  r.step.kind = StepKindName(spec.step.kind);
  r.step.alpha = spec.step.alpha;
  r.step.learning_rate = spec.step.learning_rate;
  r.step.beta1 = spec.step.beta1;
  r.step.beta2 = spec.step.beta2;
  r.step.epsilon = spec.step.epsilon;
  r.step.tau_floor = spec.step.tau_floor;
  r.step.momentum = spec.step.momentum;
  r.step.max_speed = spec.step.max_speed;
  r.step.tau_learning_rate = spec.step.tau_learning_rate;
  r.step.tau_max_change = spec.step.tau_max_change;
  r.lambda.kind = LambdaKindName(spec.lambda.kind);
  r.lambda.lambda0 = spec.lambda.lambda0;
  r.lambda.factor = spec.lambda.factor;
  r.lambda.min = spec.lambda.min;
  r.lambda.max = spec.lambda.max;
  r.sampling = SamplingName(spec.sampling);
  r.fitness_shaping = FitnessShapingName(spec.fitness_shaping);
  r.preset = spec.preset;
  r.obs_norm = ObsNormName(spec.problem.obs_norm);
  r.samples = spec.samples;
  if (spec.problem.horizon != 0) r.horizon = spec.problem.horizon;
  if (spec.problem.rollout_budget_ms != 0) r.rollout_budget_ms = spec.problem.rollout_budget_ms;
  if (spec.problem.discount != 0.0) r.discount = spec.problem.discount;
  r.iterations = spec.iterations;
  r.seed = spec.problem.seed;
  r.eta_init = EtaInitName(spec.eta_init);
  r.initial_eta.assign(spec.initial_eta.data(), spec.initial_eta.data() + spec.initial_eta.size());
  r.initial_tau = spec.initial_tau;
  r.initial_tau_vector.assign(spec.initial_tau_vector.data(),
                              spec.initial_tau_vector.data() + spec.initial_tau_vector.size());
  r.test_episodes = spec.test_episodes;
  r.test_interval = spec.test_interval;
  if (spec.record_vectors.kind != RecordVectors::Kind::kAuto) {
    r.record_vectors = RecordVectorsName(spec.record_vectors);
  }
  return r;
}

absl::StatusOr<int> ParameterDimension(const RolloutProblem& problem) {
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  if (!runner.ok()) return runner.status();
  return (*runner)->num_params();
}

absl::StatusOr<int> ParameterDimension(const JobSpec& spec) {
  if (spec.environment.name.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("env.name: the job is not bound to a descriptor of ",
                     QuoteForMessage(spec.problem.env.name), " yet"));
  }
  return PolicyDimension(spec.problem.policy, spec.environment);
}

namespace {

// The checks of ValidateJobSpec that need no environment (horizon and
// discount may still be 0: the environment's).
absl::Status ValidateUnboundFields(const JobSpec& spec) {
  if (spec.samples < 1 || spec.samples > kMaxSamples) {
    return OutOfRange("samples", absl::StrCat("in [1, ", kMaxSamples, "]"), spec.samples);
  }
  if (IsSymmetricDifference(spec.method) && spec.sampling != Sampling::kSymmetric) {
    return absl::InvalidArgumentError(absl::StrCat(
        "sampling: method ", MethodName(spec.method), " needs antithetic pairs; accepted: ",
        SamplingName(Sampling::kSymmetric), " (got ", SamplingName(spec.sampling), ")"));
  }
  if (spec.sampling == Sampling::kSymmetric && spec.samples % 2 != 0) {
    return OutOfRange("samples", "even with symmetric sampling (antithetic pairs)", spec.samples);
  }
  if (spec.iterations < 0 || spec.iterations > kMaxIterations) {
    return OutOfRange("iterations", absl::StrCat("in [0, ", kMaxIterations, "]"), spec.iterations);
  }
  const bool bound = !spec.environment.name.empty();
  if ((bound || spec.problem.horizon != 0) &&
      (spec.problem.horizon < 1 || spec.problem.horizon > kMaxHorizon)) {
    return OutOfRange("horizon", absl::StrCat("in [1, ", kMaxHorizon, "]"), spec.problem.horizon);
  }
  if ((bound || spec.problem.rollout_budget_ms != 0) &&
      (spec.problem.rollout_budget_ms < 1 ||
       spec.problem.rollout_budget_ms > kMaxRolloutBudgetMs)) {
    return OutOfRangeInteger("rollout_budget_ms",
                             absl::StrCat("in [1, ", kMaxRolloutBudgetMs, "] (ms)"),
                             spec.problem.rollout_budget_ms);
  }
  if ((bound || spec.problem.discount != 0.0) &&
      (!std::isfinite(spec.problem.discount) || spec.problem.discount <= 0.0 ||
       spec.problem.discount > 1.0)) {
    return OutOfRange("discount", "in (0, 1]", spec.problem.discount);
  }
  if (spec.test_episodes < 0 || spec.test_episodes > kMaxTestEpisodes) {
    return OutOfRange("test_episodes", absl::StrCat("in [0, ", kMaxTestEpisodes, "]"),
                      spec.test_episodes);
  }
  if (spec.test_interval < 0) return OutOfRange("test_interval", ">= 0", spec.test_interval);
  switch (spec.record_vectors.kind) {
    case RecordVectors::Kind::kAuto:
    case RecordVectors::Kind::kAll:
    case RecordVectors::Kind::kNone:
      if (spec.record_vectors.every != 0) {
        return OutOfRange("record_vectors", "0 for a policy other than every:K (K)",
                          spec.record_vectors.every);
      }
      break;
    case RecordVectors::Kind::kEvery:
      if (spec.record_vectors.every < 1) {
        return OutOfRange("record_vectors", "every:K with K >= 1 (K)", spec.record_vectors.every);
      }
      break;
    default:
      return OutOfRange("record_vectors", "auto, all, none or every:K (kind)",
                        static_cast<int>(spec.record_vectors.kind));
  }
  if (!std::isfinite(spec.initial_tau) || spec.initial_tau <= 0.0) {
    return OutOfRange("initial_tau", "finite and > 0", spec.initial_tau);
  }
  if (absl::Status s = ValidateStepRule(spec.step); !s.ok()) return s;
  if (absl::Status s = ValidateLambdaSchedule(spec.lambda); !s.ok()) return s;
  for (Eigen::Index i = 0; i < spec.initial_eta.size(); ++i) {
    if (!std::isfinite(spec.initial_eta[i])) {
      return OutOfRange(absl::StrCat("initial_eta[", i, "]"), "finite", spec.initial_eta[i]);
    }
  }
  for (Eigen::Index i = 0; i < spec.initial_tau_vector.size(); ++i) {
    const double t = spec.initial_tau_vector[i];
    if (!std::isfinite(t) || t <= 0.0) {
      return OutOfRange(absl::StrCat("initial_tau[", i, "]"), "finite and > 0", t);
    }
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status ValidateJobSpec(const JobSpec& spec) {
  if (spec.environment.name.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("env.name: the job is not bound to a descriptor of ",
                     QuoteForMessage(spec.problem.env.name), " yet"));
  }
  if (spec.environment.name != spec.problem.env.name) {
    return absl::InvalidArgumentError(
        absl::StrCat("env.name: the job's environment is ", QuoteForMessage(spec.problem.env.name),
                     " but its descriptor is ", QuoteForMessage(spec.environment.name)));
  }
  if (absl::Status s = ValidateUnboundFields(spec); !s.ok()) return s;
  if (absl::Status s = ResolveEnvParams(spec.environment, spec.problem.env.params).status();
      !s.ok()) {
    return s;
  }
  absl::StatusOr<int> dim = ParameterDimension(spec);
  if (!dim.ok()) return dim.status();
  const std::string& features = spec.problem.policy.features.empty()
                                    ? spec.environment.defaults.features
                                    : spec.problem.policy.features;
  if (spec.problem.obs_norm == ObsNorm::kRunning && features == "rbf" &&
      spec.problem.policy.rbf_centers.empty()) {
    // BindEnvironment writes the normalized grid into the spec: the grid
    // over the bounds and the environment's own grid are in raw units, and
    // the policy would see normalized states.
    return absl::InvalidArgumentError(
        "policy.rbf_centers: with obs_norm running the policy sees normalized states, so an "
        "RBF grid needs its centres in normalized units (rbf_centers, --rbf-centers, or the "
        "grid binding lays over +-3 standard deviations)");
  }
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
  }
  if (spec.initial_tau_vector.size() != 0) {
    if (spec.initial_tau_vector.size() != *dim) {
      return absl::InvalidArgumentError(absl::StrCat("initial_tau: must have d = ", *dim,
                                                     " entries (the policy's parameters), got ",
                                                     spec.initial_tau_vector.size()));
    }
  }
  return absl::OkStatus();
}

}  // namespace rpgpe
