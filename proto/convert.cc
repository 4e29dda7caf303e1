#include "proto/convert.h"

#include <google/protobuf/util/json_util.h>

#include <cmath>

#include "absl/strings/str_cat.h"
#include "common/names.h"

namespace rpgpe {

Eigen::VectorXd ToVector(const google::protobuf::RepeatedField<double>& values) {
  Eigen::VectorXd v(values.size());
  for (int i = 0; i < values.size(); ++i) v[i] = values.Get(i);
  return v;
}

void FromVector(const Eigen::VectorXd& v, google::protobuf::RepeatedField<double>* out) {
  out->Clear();
  out->Reserve(static_cast<int>(v.size()));
  for (Eigen::Index i = 0; i < v.size(); ++i) out->Add(v[i]);
}

namespace {

std::vector<double> ToStdVector(const google::protobuf::RepeatedField<double>& values) {
  return std::vector<double>(values.begin(), values.end());
}

absl::Status Missing(const std::string& field) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": missing from a resolved job spec"));
}

void PolicyToProto(const PolicySpec& policy, v1::PolicySpec* p) {
  p->set_kind(policy.kind);
  p->set_features(policy.features);
  if (policy.bias.has_value()) p->set_bias(*policy.bias);
  for (const std::vector<double>& centers : policy.rbf_centers) {
    v1::DoubleList* list = p->add_rbf_centers();
    for (double c : centers) list->add_values(c);
  }
  p->set_rbf_width(policy.rbf_width);
  for (int width : policy.hidden) p->add_hidden(width);
  p->set_output_tanh_scale(policy.output_tanh_scale);
  // Left unset when not used, so specs from before these fields encode as
  // they did.
  for (double width : policy.rbf_widths) p->add_rbf_widths(width);
  if (policy.rbf_grid != 0) p->set_rbf_grid(policy.rbf_grid);
}

// Every field of a resolved policy is set by PolicyToProto; unset optional
// fields take PolicySpec's defaults (the worker's view of a problem).
PolicySpec PolicyFromProto(const v1::PolicySpec& p) {
  PolicySpec policy;
  policy.kind = p.kind().empty() ? "linear" : p.kind();
  policy.features = p.features();
  if (p.has_bias()) policy.bias = p.bias();
  for (const v1::DoubleList& centers : p.rbf_centers()) {
    policy.rbf_centers.push_back(ToStdVector(centers.values()));
  }
  if (p.has_rbf_width()) policy.rbf_width = p.rbf_width();
  policy.hidden.assign(p.hidden().begin(), p.hidden().end());
  if (p.has_output_tanh_scale()) policy.output_tanh_scale = p.output_tanh_scale();
  policy.rbf_widths.assign(p.rbf_widths().begin(), p.rbf_widths().end());
  if (p.has_rbf_grid()) policy.rbf_grid = p.rbf_grid();
  return policy;
}

EnvSpec EnvFromProto(const v1::EnvSpec& e) {
  EnvSpec env;
  env.name = e.name();
  for (const auto& [key, value] : e.params()) env.params[key] = value;
  return env;
}

void EnvToProto(const EnvSpec& env, v1::EnvSpec* e) {
  e->set_name(env.name);
  for (const auto& [key, value] : env.params) (*e->mutable_params())[key] = value;
}

// The latest record as Job and JobEvent carry it: without d-sized vectors.
IterationRecord WithoutVectors(IterationRecord record) {
  record.before = SearchDistribution{};
  record.after = SearchDistribution{};
  record.direction = Eigen::VectorXd();
  return record;
}

}  // namespace

// ---------------------------------------------------------------- job specs

JobRequest JobRequestFromProto(const v1::JobSpec& p) {
  JobRequest r;
  r.name = p.name();
  r.env = EnvFromProto(p.env());
  r.env_version = p.env_version();
  r.env_fingerprint = p.env_fingerprint();
  r.wait_for_env = p.wait_for_env();
  const v1::PolicySpec& policy = p.policy();
  r.policy.kind = policy.kind();
  r.policy.features = policy.features();
  if (policy.has_bias()) r.policy.bias = policy.bias();
  for (const v1::DoubleList& centers : policy.rbf_centers()) {
    r.policy.rbf_centers.push_back(ToStdVector(centers.values()));
  }
  if (policy.has_rbf_width()) r.policy.rbf_width = policy.rbf_width();
  r.policy.hidden.assign(policy.hidden().begin(), policy.hidden().end());
  if (policy.has_output_tanh_scale()) r.policy.output_tanh_scale = policy.output_tanh_scale();
  r.policy.rbf_widths.assign(policy.rbf_widths().begin(), policy.rbf_widths().end());
  if (policy.has_rbf_grid()) r.policy.rbf_grid = policy.rbf_grid();
  r.method = p.method();
  r.variance_gradient = p.variance_gradient();
  const v1::StepRule& step = p.step();
  r.step.kind = step.kind();
  if (step.has_alpha()) r.step.alpha = step.alpha();
  if (step.has_learning_rate()) r.step.learning_rate = step.learning_rate();
  if (step.has_beta1()) r.step.beta1 = step.beta1();
  if (step.has_beta2()) r.step.beta2 = step.beta2();
  if (step.has_epsilon()) r.step.epsilon = step.epsilon();
  if (step.has_tau_floor()) r.step.tau_floor = step.tau_floor();
  if (step.has_momentum()) r.step.momentum = step.momentum();
  if (step.has_max_speed()) r.step.max_speed = step.max_speed();
  if (step.has_tau_learning_rate()) r.step.tau_learning_rate = step.tau_learning_rate();
  if (step.has_tau_max_change()) r.step.tau_max_change = step.tau_max_change();
  const v1::LambdaSchedule& lambda = p.lambda();
  r.lambda.kind = lambda.kind();
  if (lambda.has_lambda0()) r.lambda.lambda0 = lambda.lambda0();
  if (lambda.has_factor()) r.lambda.factor = lambda.factor();
  if (lambda.has_min()) r.lambda.min = lambda.min();
  if (lambda.has_max()) r.lambda.max = lambda.max();
  r.sampling = p.sampling();
  r.fitness_shaping = p.fitness_shaping();
  r.preset = p.preset();
  r.obs_norm = p.obs_norm();
  if (p.has_samples()) r.samples = p.samples();
  if (p.has_horizon()) r.horizon = p.horizon();
  if (p.has_discount()) r.discount = p.discount();
  if (p.has_iterations()) r.iterations = p.iterations();
  if (p.has_seed()) r.seed = p.seed();
  r.eta_init = p.eta_init();
  r.initial_eta = ToStdVector(p.initial_eta());
  if (p.has_initial_tau()) r.initial_tau = p.initial_tau();
  r.initial_tau_vector = ToStdVector(p.initial_tau_vector());
  if (p.has_test_episodes()) r.test_episodes = p.test_episodes();
  if (p.has_test_interval()) r.test_interval = p.test_interval();
  if (p.has_rollout_budget_ms()) r.rollout_budget_ms = p.rollout_budget_ms();
  r.record_vectors = p.record_vectors();
  return r;
}

v1::JobSpec JobRequestToProto(const JobRequest& r) {
  v1::JobSpec p;
  p.set_name(r.name);
  EnvToProto(r.env, p.mutable_env());
  p.set_env_version(r.env_version);
  p.set_env_fingerprint(r.env_fingerprint);
  p.set_wait_for_env(r.wait_for_env);
  v1::PolicySpec* policy = p.mutable_policy();
  policy->set_kind(r.policy.kind);
  policy->set_features(r.policy.features);
  if (r.policy.bias) policy->set_bias(*r.policy.bias);
  for (const std::vector<double>& centers : r.policy.rbf_centers) {
    v1::DoubleList* list = policy->add_rbf_centers();
    for (double c : centers) list->add_values(c);
  }
  if (r.policy.rbf_width) policy->set_rbf_width(*r.policy.rbf_width);
  for (int width : r.policy.hidden) policy->add_hidden(width);
  if (r.policy.output_tanh_scale) policy->set_output_tanh_scale(*r.policy.output_tanh_scale);
  for (double width : r.policy.rbf_widths) policy->add_rbf_widths(width);
  if (r.policy.rbf_grid) policy->set_rbf_grid(*r.policy.rbf_grid);
  p.set_method(r.method);
  p.set_variance_gradient(r.variance_gradient);
  v1::StepRule* step = p.mutable_step();
  step->set_kind(r.step.kind);
  if (r.step.alpha) step->set_alpha(*r.step.alpha);
  if (r.step.learning_rate) step->set_learning_rate(*r.step.learning_rate);
  if (r.step.beta1) step->set_beta1(*r.step.beta1);
  if (r.step.beta2) step->set_beta2(*r.step.beta2);
  if (r.step.epsilon) step->set_epsilon(*r.step.epsilon);
  if (r.step.tau_floor) step->set_tau_floor(*r.step.tau_floor);
  if (r.step.momentum) step->set_momentum(*r.step.momentum);
  if (r.step.max_speed) step->set_max_speed(*r.step.max_speed);
  if (r.step.tau_learning_rate) step->set_tau_learning_rate(*r.step.tau_learning_rate);
  if (r.step.tau_max_change) step->set_tau_max_change(*r.step.tau_max_change);
  v1::LambdaSchedule* lambda = p.mutable_lambda();
  lambda->set_kind(r.lambda.kind);
  if (r.lambda.lambda0) lambda->set_lambda0(*r.lambda.lambda0);
  if (r.lambda.factor) lambda->set_factor(*r.lambda.factor);
  if (r.lambda.min) lambda->set_min(*r.lambda.min);
  if (r.lambda.max) lambda->set_max(*r.lambda.max);
  p.set_sampling(r.sampling);
  p.set_fitness_shaping(r.fitness_shaping);
  p.set_preset(r.preset);
  p.set_obs_norm(r.obs_norm);
  if (r.samples) p.set_samples(*r.samples);
  if (r.horizon) p.set_horizon(*r.horizon);
  if (r.discount) p.set_discount(*r.discount);
  if (r.iterations) p.set_iterations(*r.iterations);
  if (r.seed) p.set_seed(*r.seed);
  p.set_eta_init(r.eta_init);
  for (double x : r.initial_eta) p.add_initial_eta(x);
  if (r.initial_tau) p.set_initial_tau(*r.initial_tau);
  for (double x : r.initial_tau_vector) p.add_initial_tau_vector(x);
  if (r.test_episodes) p.set_test_episodes(*r.test_episodes);
  if (r.test_interval) p.set_test_interval(*r.test_interval);
  if (r.rollout_budget_ms) p.set_rollout_budget_ms(*r.rollout_budget_ms);
  p.set_record_vectors(r.record_vectors);
  return p;
}

v1::JobSpec JobSpecToProto(const JobSpec& spec, const std::string& name) {
  v1::JobSpec p = JobRequestToProto(RequestFor(spec, name));
  if (!spec.environment.name.empty()) {
    *p.mutable_environment() = EnvironmentInfoToProto(spec.environment);
  }
  return p;
}

absl::StatusOr<JobSpec> DecodeJobSpec(const v1::JobSpec& p) {
  JobSpec spec;
  spec.problem.env = EnvFromProto(p.env());
  // Unbound (no descriptor yet): horizon and discount may be the
  // environment's, 0 until bound.
  const bool bound = p.has_environment();
  if (bound) {
    spec.environment = EnvironmentInfoFromProto(p.environment());
  } else {
    spec.environment = EnvironmentInfo();
    spec.environment.version = p.env_version();
    spec.environment.fingerprint = p.env_fingerprint();
  }
  if (!p.policy().has_rbf_width()) return Missing("policy.rbf_width");
  if (!p.policy().has_output_tanh_scale()) return Missing("policy.output_tanh_scale");
  spec.problem.policy = PolicyFromProto(p.policy());
  if (bound && !p.has_horizon()) return Missing("horizon");
  if (bound && !p.has_discount()) return Missing("discount");
  if (!p.has_seed()) return Missing("seed");
  spec.problem.horizon = p.horizon();
  spec.problem.discount = p.discount();
  spec.problem.seed = p.seed();
  // Stored before budgets existed: the default of its horizon once bound.
  spec.problem.rollout_budget_ms = p.has_rollout_budget_ms() ? p.rollout_budget_ms()
                                   : bound                   ? DefaultRolloutBudgetMs(p.horizon())
                                                             : 0;
  absl::StatusOr<Method> method = ParseMethod(p.method());
  if (!method.ok()) return method.status();
  spec.method = *method;
  absl::StatusOr<VarianceGradient> form = ParseVarianceGradient(p.variance_gradient());
  if (!form.ok()) return form.status();
  spec.variance_gradient = *form;
  const v1::StepRule& step = p.step();
  absl::StatusOr<StepKind> step_kind = ParseStepKind(step.kind());
  if (!step_kind.ok()) return step_kind.status();
  spec.step.kind = *step_kind;
  if (!step.has_alpha() || !step.has_learning_rate() || !step.has_beta1() || !step.has_beta2() ||
      !step.has_epsilon() || !step.has_tau_floor()) {
    return Missing("step");
  }
  spec.step.alpha = step.alpha();
  spec.step.learning_rate = step.learning_rate();
  spec.step.beta1 = step.beta1();
  spec.step.beta2 = step.beta2();
  spec.step.epsilon = step.epsilon();
  spec.step.tau_floor = step.tau_floor();
  // The ClipUp fields: a spec stored before they existed lacks them (and
  // is not a ClipUp job); it keeps StepRule's defaults.
  if (step.has_momentum()) spec.step.momentum = step.momentum();
  if (step.has_max_speed()) spec.step.max_speed = step.max_speed();
  if (step.has_tau_learning_rate()) spec.step.tau_learning_rate = step.tau_learning_rate();
  if (step.has_tau_max_change()) spec.step.tau_max_change = step.tau_max_change();
  if (spec.step.kind == StepKind::kClipUp &&
      (!step.has_momentum() || !step.has_max_speed() || !step.has_tau_learning_rate() ||
       !step.has_tau_max_change())) {
    return Missing("step");
  }
  const v1::LambdaSchedule& lambda = p.lambda();
  absl::StatusOr<LambdaKind> lambda_kind = ParseLambdaKind(lambda.kind());
  if (!lambda_kind.ok()) return lambda_kind.status();
  spec.lambda.kind = *lambda_kind;
  if (!lambda.has_lambda0() || !lambda.has_factor() || !lambda.has_min() || !lambda.has_max()) {
    return Missing("lambda");
  }
  spec.lambda.lambda0 = lambda.lambda0();
  spec.lambda.factor = lambda.factor();
  spec.lambda.min = lambda.min();
  spec.lambda.max = lambda.max();
  absl::StatusOr<Sampling> sampling = ParseSampling(p.sampling());
  if (!sampling.ok()) return sampling.status();
  spec.sampling = *sampling;
  // "" (none): a spec stored before the field existed.
  if (!p.fitness_shaping().empty()) {
    absl::StatusOr<FitnessShaping> shaping = ParseFitnessShaping(p.fitness_shaping());
    if (!shaping.ok()) return shaping.status();
    spec.fitness_shaping = *shaping;
  }
  // "" for a spec stored before presets (what the paper's defaults gave).
  spec.preset = p.preset();
  // "" (none): a spec stored before observation normalization.
  if (!p.obs_norm().empty()) {
    absl::StatusOr<ObsNorm> obs_norm = ParseObsNorm(p.obs_norm());
    if (!obs_norm.ok()) return obs_norm.status();
    spec.problem.obs_norm = *obs_norm;
  }
  if (!p.has_samples()) return Missing("samples");
  if (!p.has_iterations()) return Missing("iterations");
  if (!p.has_initial_tau()) return Missing("initial_tau");
  if (!p.has_test_episodes()) return Missing("test_episodes");
  if (!p.has_test_interval()) return Missing("test_interval");
  spec.samples = p.samples();
  spec.iterations = p.iterations();
  absl::StatusOr<EtaInit> eta_init = ParseEtaInit(p.eta_init());
  if (!eta_init.ok()) return eta_init.status();
  spec.eta_init = *eta_init;
  spec.initial_eta = ToVector(p.initial_eta());
  spec.initial_tau = p.initial_tau();
  spec.initial_tau_vector = ToVector(p.initial_tau_vector());
  spec.test_episodes = p.test_episodes();
  spec.test_interval = p.test_interval();
  // "" (auto): an unbound spec, or a bound one stored before the field existed.
  absl::StatusOr<RecordVectors> record_vectors = ParseRecordVectors(p.record_vectors());
  if (!record_vectors.ok()) return record_vectors.status();
  spec.record_vectors = *record_vectors;
  return spec;
}

absl::StatusOr<v1::JobSpec> JobSpecProtoFromJson(const std::string& json) {
  v1::JobSpec proto;
  google::protobuf::util::JsonParseOptions options;
  options.ignore_unknown_fields = false;
  const auto status = google::protobuf::util::JsonStringToMessage(json, &proto, options);
  if (!status.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("spec: not a valid JobSpec JSON document: ", status.ToString()));
  }
  return proto;
}

std::string ToJson(const google::protobuf::Message& message, bool multiline) {
  std::string out;
  google::protobuf::util::JsonPrintOptions options;
  options.add_whitespace = multiline;
  options.preserve_proto_field_names = true;
  (void)google::protobuf::util::MessageToJsonString(message, &out, options);
  return out;
}

// ---------------------------------------------------------------- records and state

v1::IterationRecord IterationRecordToProto(const IterationRecord& r) {
  v1::IterationRecord p;
  p.set_iteration(r.iteration);
  FromVector(r.before.eta, p.mutable_eta());
  FromVector(r.before.tau, p.mutable_tau());
  FromVector(r.after.eta, p.mutable_eta_next());
  FromVector(r.after.tau, p.mutable_tau_next());
  FromVector(r.returns, p.mutable_returns());
  p.set_total_steps(r.total_steps);
  p.set_mean_return(r.mean_return);
  p.set_lambda(r.lambda);
  p.set_baseline(r.baseline);
  p.set_v_hat(r.v_hat);
  p.set_grad_j_norm(r.grad_j_norm);
  p.set_direction_norm(r.direction_norm);
  FromVector(r.direction, p.mutable_direction());
  if (r.test_return.has_value()) p.set_test_return(*r.test_return);
  p.set_seconds(r.seconds);
  FromVector(r.obs_mean, p.mutable_obs_mean());
  FromVector(r.obs_std, p.mutable_obs_std());
  return p;
}

IterationRecord IterationRecordFromProto(const v1::IterationRecord& p) {
  IterationRecord r;
  r.iteration = p.iteration();
  r.before.eta = ToVector(p.eta());
  r.before.tau = ToVector(p.tau());
  r.after.eta = ToVector(p.eta_next());
  r.after.tau = ToVector(p.tau_next());
  r.returns = ToVector(p.returns());
  r.total_steps = p.total_steps();
  r.mean_return = p.mean_return();
  r.lambda = p.lambda();
  r.baseline = p.baseline();
  r.v_hat = p.v_hat();
  r.grad_j_norm = p.grad_j_norm();
  r.direction_norm = p.direction_norm();
  r.direction = ToVector(p.direction());
  if (p.has_test_return()) r.test_return = p.test_return();
  r.seconds = p.seconds();
  r.obs_mean = ToVector(p.obs_mean());
  r.obs_std = ToVector(p.obs_std());
  return r;
}

v1::ObservationSums ObservationSumsToProto(const ObservationSums& sums) {
  v1::ObservationSums p;
  p.set_count(sums.count);
  FromVector(sums.sum, p.mutable_sum());
  FromVector(sums.sum_squares, p.mutable_sum_squares());
  return p;
}

absl::StatusOr<ObservationSums> ObservationSumsFromProto(const v1::ObservationSums& p,
                                                         absl::string_view field) {
  if (p.count() < 0) {
    return absl::InvalidArgumentError(absl::StrCat(field, ".count: must be >= 0, got ", p.count()));
  }
  if (p.sum_size() != p.sum_squares_size()) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, ".sum_squares: must have as many entries as sum (", p.sum_size(),
                     "), got ", p.sum_squares_size()));
  }
  if (p.count() == 0 && p.sum_size() != 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        field, ".sum: must be empty with a count of 0, got ", p.sum_size(), " entries"));
  }
  for (int i = 0; i < p.sum_size(); ++i) {
    if (!std::isfinite(p.sum(i))) {
      return absl::InvalidArgumentError(
          absl::StrCat(field, ".sum[", i, "]: must be a finite number, got ", p.sum(i)));
    }
    if (!std::isfinite(p.sum_squares(i)) || p.sum_squares(i) < 0.0) {
      return absl::InvalidArgumentError(absl::StrCat(
          field, ".sum_squares[", i, "]: must be finite and >= 0, got ", p.sum_squares(i)));
    }
  }
  ObservationSums sums;
  sums.count = p.count();
  sums.sum = ToVector(p.sum());
  sums.sum_squares = ToVector(p.sum_squares());
  return sums;
}

v1::BestIterate BestIterateToProto(const BestIterate& best, bool with_vectors) {
  v1::BestIterate p;
  p.set_iteration(best.iteration);
  p.set_test_return(best.test_return);
  if (with_vectors) {
    FromVector(best.dist.eta, p.mutable_eta());
    FromVector(best.dist.tau, p.mutable_tau());
    if (best.obs_totals.count > 0)
      *p.mutable_obs_totals() = ObservationSumsToProto(best.obs_totals);
  }
  return p;
}

absl::StatusOr<BestIterate> BestIterateFromProto(const v1::BestIterate& p,
                                                 absl::string_view field) {
  BestIterate best;
  best.iteration = p.iteration();
  best.test_return = p.test_return();
  if (best.iteration < 0 || !std::isfinite(best.test_return)) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, ": iteration must be >= 0 and test_return finite, got ", best.iteration,
                     " and ", best.test_return));
  }
  best.dist.eta = ToVector(p.eta());
  best.dist.tau = ToVector(p.tau());
  if (best.dist.eta.size() != 0 || best.dist.tau.size() != 0) {
    if (absl::Status st = ValidateDistribution(best.dist); !st.ok()) {
      return absl::InvalidArgumentError(absl::StrCat(field, ": ", st.message()));
    }
  }
  absl::StatusOr<ObservationSums> totals =
      ObservationSumsFromProto(p.obs_totals(), absl::StrCat(field, ".obs_totals"));
  if (!totals.ok()) return totals.status();
  best.obs_totals = *std::move(totals);
  return best;
}

v1::TrainerState TrainerStateToProto(const TrainerState& s) {
  v1::TrainerState p;
  p.set_iteration(s.iteration);
  FromVector(s.dist.eta, p.mutable_eta());
  FromVector(s.dist.tau, p.mutable_tau());
  p.set_lambda(s.lambda);
  if (s.previous_mean_return.has_value()) p.set_previous_mean_return(*s.previous_mean_return);
  FromVector(s.optimizer.m, p.mutable_adam_m());
  FromVector(s.optimizer.v, p.mutable_adam_v());
  p.set_adam_t(s.optimizer.t);
  FromVector(s.optimizer.velocity, p.mutable_clipup_velocity());
  if (s.obs_totals.count > 0) *p.mutable_obs_totals() = ObservationSumsToProto(s.obs_totals);
  if (s.best.has_value()) *p.mutable_best() = BestIterateToProto(*s.best, /*with_vectors=*/true);
  return p;
}

absl::StatusOr<TrainerState> TrainerStateFromProto(const v1::TrainerState& p) {
  TrainerState s;
  s.iteration = p.iteration();
  s.dist.eta = ToVector(p.eta());
  s.dist.tau = ToVector(p.tau());
  if (absl::Status st = ValidateDistribution(s.dist); !st.ok()) return st;
  s.lambda = p.lambda();
  if (p.has_previous_mean_return()) s.previous_mean_return = p.previous_mean_return();
  s.optimizer.m = ToVector(p.adam_m());
  s.optimizer.v = ToVector(p.adam_v());
  s.optimizer.t = p.adam_t();
  if (s.optimizer.m.size() != s.optimizer.v.size() ||
      (s.optimizer.m.size() != 0 && s.optimizer.m.size() != 2 * s.dist.dim())) {
    return absl::InvalidArgumentError("trainer_state: Adam moments do not match 2d");
  }
  s.optimizer.velocity = ToVector(p.clipup_velocity());
  if (s.optimizer.velocity.size() != 0 && s.optimizer.velocity.size() != s.dist.dim()) {
    return absl::InvalidArgumentError("trainer_state: the ClipUp velocity does not match d");
  }
  absl::StatusOr<ObservationSums> totals =
      ObservationSumsFromProto(p.obs_totals(), "trainer_state.obs_totals");
  if (!totals.ok()) return totals.status();
  s.obs_totals = *std::move(totals);
  if (p.has_best()) {
    absl::StatusOr<BestIterate> best = BestIterateFromProto(p.best(), "trainer_state.best");
    if (!best.ok()) return best.status();
    if (best->dist.dim() != s.dist.dim()) {
      return absl::InvalidArgumentError("trainer_state.best: eta and tau do not match d");
    }
    s.best = *std::move(best);
  }
  return s;
}

v1::JobResult TrainingResultToProto(const TrainingResult& r, bool best_vectors) {
  v1::JobResult p;
  FromVector(r.dist.eta, p.mutable_eta());
  FromVector(r.dist.tau, p.mutable_tau());
  p.set_test_return(r.test_return);
  p.set_iterations(r.iterations);
  if (r.best.has_value()) *p.mutable_best() = BestIterateToProto(*r.best, best_vectors);
  if (r.obs_totals.count > 0) *p.mutable_obs_totals() = ObservationSumsToProto(r.obs_totals);
  return p;
}

TrainingResult TrainingResultFromProto(const v1::JobResult& p) {
  TrainingResult r;
  r.dist.eta = ToVector(p.eta());
  r.dist.tau = ToVector(p.tau());
  r.test_return = p.test_return();
  r.iterations = p.iterations();
  if (p.has_best()) {
    // Results are written by the coordinator itself; one that does not
    // decode is shown without its best rather than not at all.
    absl::StatusOr<BestIterate> best = BestIterateFromProto(p.best(), "result.best");
    if (best.ok()) r.best = *std::move(best);
  }
  if (p.has_obs_totals()) {
    absl::StatusOr<ObservationSums> totals =
        ObservationSumsFromProto(p.obs_totals(), "result.obs_totals");
    if (totals.ok()) r.obs_totals = *std::move(totals);
  }
  return r;
}

// ---------------------------------------------------------------- jobs

v1::JobState JobStateToProto(JobState state) { return static_cast<v1::JobState>(state); }

absl::StatusOr<JobState> JobStateFromProto(v1::JobState proto) {
  if (!v1::JobState_IsValid(proto) || proto == v1::JOB_STATE_UNSPECIFIED) {
    return absl::InvalidArgumentError(
        absl::StrCat("state: must be a job state, got ", static_cast<int>(proto)));
  }
  return static_cast<JobState>(proto);
}

v1::Job JobToProto(const Job& job) {
  v1::Job p;
  p.set_id(job.id);
  *p.mutable_spec() = JobSpecToProto(job.spec, job.name);
  p.set_state(JobStateToProto(job.state));
  p.set_iteration(job.iteration);
  FromVector(job.dist.eta, p.mutable_eta());
  FromVector(job.dist.tau, p.mutable_tau());
  p.set_lambda(job.lambda);
  if (job.latest.has_value()) {
    *p.mutable_latest() = IterationRecordToProto(WithoutVectors(*job.latest));
  }
  p.set_error(job.error);
  p.set_reason(job.reason);
  // The status's result keeps its size: the best test's vectors travel with
  // GetResult only (Job.eta and tau already double the result's).
  if (job.result.has_value()) {
    *p.mutable_result() = TrainingResultToProto(*job.result, /*best_vectors=*/false);
  }
  if (job.best.has_value()) *p.mutable_best() = BestIterateToProto(*job.best, false);
  p.set_created_unix_ms(job.created_unix_ms);
  p.set_updated_unix_ms(job.updated_unix_ms);
  p.set_forked_from(job.forked_from);
  p.set_first_iteration(job.first_iteration);
  if (job.obs_totals.count > 0) *p.mutable_obs_totals() = ObservationSumsToProto(job.obs_totals);
  return p;
}

absl::StatusOr<Job> JobFromProto(const v1::Job& p) {
  Job job;
  job.id = p.id();
  job.name = p.spec().name();
  absl::StatusOr<JobSpec> spec = DecodeJobSpec(p.spec());
  if (!spec.ok()) return spec.status();
  job.spec = *std::move(spec);
  absl::StatusOr<JobState> state = JobStateFromProto(p.state());
  if (!state.ok()) return state.status();
  job.state = *state;
  job.iteration = p.iteration();
  job.dist.eta = ToVector(p.eta());
  job.dist.tau = ToVector(p.tau());
  job.lambda = p.lambda();
  if (p.has_latest()) job.latest = IterationRecordFromProto(p.latest());
  job.error = p.error();
  job.reason = p.reason();
  if (p.has_result()) job.result = TrainingResultFromProto(p.result());
  if (p.has_best()) {
    absl::StatusOr<BestIterate> best = BestIterateFromProto(p.best(), "best");
    if (!best.ok()) return best.status();
    job.best = *std::move(best);
  }
  job.created_unix_ms = p.created_unix_ms();
  job.updated_unix_ms = p.updated_unix_ms();
  job.forked_from = p.forked_from();
  job.first_iteration = p.first_iteration();
  if (p.has_obs_totals()) {
    absl::StatusOr<ObservationSums> totals = ObservationSumsFromProto(p.obs_totals(), "obs_totals");
    if (!totals.ok()) return totals.status();
    job.obs_totals = *std::move(totals);
  }
  return job;
}

v1::JobSummary JobSummaryToProto(const JobSummary& s) {
  v1::JobSummary p;
  p.set_id(s.id);
  p.set_name(s.name);
  p.set_state(JobStateToProto(s.state));
  p.set_iteration(s.iteration);
  p.set_iterations(s.iterations);
  p.set_env(s.env);
  p.set_method(s.method);
  if (s.mean_return.has_value()) p.set_mean_return(*s.mean_return);
  if (s.test_return.has_value()) p.set_test_return(*s.test_return);
  if (s.best_test_return.has_value()) {
    p.set_best_test_return(*s.best_test_return);
    p.set_best_iteration(s.best_iteration);
  }
  p.set_error(s.error);
  return p;
}

absl::StatusOr<JobSummary> JobSummaryFromProto(const v1::JobSummary& p) {
  JobSummary s;
  s.id = p.id();
  s.name = p.name();
  absl::StatusOr<JobState> state = JobStateFromProto(p.state());
  if (!state.ok()) return state.status();
  s.state = *state;
  s.iteration = p.iteration();
  s.iterations = p.iterations();
  s.env = p.env();
  s.method = p.method();
  if (p.has_mean_return()) s.mean_return = p.mean_return();
  if (p.has_test_return()) s.test_return = p.test_return();
  if (p.has_best_test_return()) {
    s.best_test_return = p.best_test_return();
    s.best_iteration = p.best_iteration();
  }
  s.error = p.error();
  return s;
}

v1::WatchJobEvent JobEventToProto(const JobEvent& event) {
  v1::WatchJobEvent p;
  if (event.record.has_value()) {
    *p.mutable_record() = IterationRecordToProto(*event.record);
  } else if (event.state.has_value()) {
    p.set_state(JobStateToProto(*event.state));
  }
  if (event.job_is_summary) {
    v1::Job* job = p.mutable_job();
    job->set_id(event.job.id);
    job->set_state(JobStateToProto(event.job.state));
    job->set_iteration(event.job.iteration);
    job->set_lambda(event.job.lambda);
    job->set_error(event.job.error);
    job->set_reason(event.job.reason);
    job->set_created_unix_ms(event.job.created_unix_ms);
    job->set_updated_unix_ms(event.job.updated_unix_ms);
    return p;
  }
  *p.mutable_job() = JobToProto(event.job);
  p.mutable_job()->clear_latest();
  return p;
}

absl::StatusOr<JobEvent> JobEventFromProto(const v1::WatchJobEvent& p) {
  JobEvent event;
  if (p.has_record()) {
    event.record = IterationRecordFromProto(p.record());
  } else if (p.event_case() == v1::WatchJobEvent::kState) {
    absl::StatusOr<JobState> state = JobStateFromProto(p.state());
    if (!state.ok()) return state.status();
    event.state = *state;
  }
  if (!p.job().has_spec()) {  // a summary (JobEvent::job_is_summary)
    event.job_is_summary = true;
    event.job.id = p.job().id();
    absl::StatusOr<JobState> state = JobStateFromProto(p.job().state());
    if (!state.ok()) return state.status();
    event.job.state = *state;
    event.job.iteration = p.job().iteration();
    event.job.lambda = p.job().lambda();
    event.job.error = p.job().error();
    event.job.reason = p.job().reason();
    event.job.created_unix_ms = p.job().created_unix_ms();
    event.job.updated_unix_ms = p.job().updated_unix_ms();
    return event;
  }
  absl::StatusOr<Job> job = JobFromProto(p.job());
  if (!job.ok()) return job.status();
  event.job = *std::move(job);
  event.job.latest.reset();
  return event;
}

// ---------------------------------------------------------------- rollout problems
// (the problem of a job spec, and of every chunk: convert_workers.cc)

v1::RolloutProblem RolloutProblemToProto(const RolloutProblem& problem) {
  v1::RolloutProblem p;
  EnvToProto(problem.env, p.mutable_env());
  PolicyToProto(problem.policy, p.mutable_policy());
  p.set_horizon(problem.horizon);
  p.set_discount(problem.discount);
  p.set_seed(problem.seed);
  p.set_rollout_budget_ms(problem.rollout_budget_ms);
  if (problem.obs_norm != ObsNorm::kNone) p.set_obs_norm(ObsNormName(problem.obs_norm));
  return p;
}

PolicySpec PolicySpecFromProto(const v1::PolicySpec& proto) { return PolicyFromProto(proto); }

absl::StatusOr<RolloutProblem> RolloutProblemFromProto(const v1::RolloutProblem& p) {
  RolloutProblem problem;
  if (!p.obs_norm().empty()) {
    absl::StatusOr<ObsNorm> obs_norm = ParseObsNorm(p.obs_norm());
    if (!obs_norm.ok()) return obs_norm.status();
    problem.obs_norm = *obs_norm;
  }
  problem.env = EnvFromProto(p.env());
  problem.policy = PolicyFromProto(p.policy());
  problem.horizon = p.horizon();
  problem.discount = p.discount();
  problem.seed = p.seed();
  problem.rollout_budget_ms = p.rollout_budget_ms();
  return problem;
}

}  // namespace rpgpe
