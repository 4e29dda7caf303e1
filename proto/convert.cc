#include "proto/convert.h"

#include <google/protobuf/util/json_util.h>

#include <cmath>

#include "absl/strings/str_cat.h"
#include "common/environment.h"

namespace rpgpe {

std::string SamplingName(Sampling sampling) {
  return sampling == Sampling::kSymmetric ? "symmetric" : "iid";
}

absl::StatusOr<Sampling> ParseSampling(const std::string& name) {
  if (name == "iid") return Sampling::kIid;
  if (name == "symmetric") return Sampling::kSymmetric;
  return absl::InvalidArgumentError(
      absl::StrCat("sampling: unknown '", name, "'; accepted: iid, symmetric"));
}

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

PolicySpec PolicyFromProto(const v1::PolicySpec& p) {
  PolicySpec policy;
  policy.kind = p.kind().empty() ? "linear" : p.kind();
  policy.features = p.features();
  if (p.has_bias()) policy.bias = p.bias();
  for (const v1::DoubleList& centers : p.rbf_centers()) {
    policy.rbf_centers.emplace_back(centers.values().begin(), centers.values().end());
  }
  if (p.has_rbf_width()) policy.rbf_width = p.rbf_width();
  policy.hidden.assign(p.hidden().begin(), p.hidden().end());
  if (p.has_output_tanh_scale()) policy.output_tanh_scale = p.output_tanh_scale();
  return policy;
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

}  // namespace

absl::StatusOr<JobSpec> JobSpecFromProto(const v1::JobSpec& proto) {
  JobSpec spec;
  if (proto.env().name().empty()) {
    return absl::InvalidArgumentError("env.name: required (e.g. lq, mountain-car)");
  }
  spec.problem.env = EnvFromProto(proto.env());
  absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(proto.env().name());
  if (!info.ok()) return info.status();
  spec.problem.policy = PolicyFromProto(proto.policy());
  spec.problem.horizon = proto.has_horizon() ? proto.horizon() : info->defaults.horizon;
  spec.problem.discount = proto.has_discount() ? proto.discount() : info->defaults.discount;
  spec.problem.seed = proto.has_seed() ? proto.seed() : 1;

  if (!proto.method().empty()) {
    absl::StatusOr<Method> method = ParseMethod(proto.method());
    if (!method.ok()) return method.status();
    spec.method = *method;
  }
  if (!proto.variance_gradient().empty()) {
    absl::StatusOr<VarianceGradient> form = ParseVarianceGradient(proto.variance_gradient());
    if (!form.ok()) return form.status();
    spec.variance_gradient = *form;
  }
  const v1::StepRule& step = proto.step();
  if (!step.kind().empty()) {
    absl::StatusOr<StepKind> kind = ParseStepKind(step.kind());
    if (!kind.ok()) return kind.status();
    spec.step.kind = *kind;
  }
  if (step.has_alpha()) spec.step.alpha = step.alpha();
  if (step.has_learning_rate()) spec.step.learning_rate = step.learning_rate();
  if (step.has_beta1()) spec.step.beta1 = step.beta1();
  if (step.has_beta2()) spec.step.beta2 = step.beta2();
  if (step.has_epsilon()) spec.step.epsilon = step.epsilon();
  if (step.has_tau_floor()) spec.step.tau_floor = step.tau_floor();

  const v1::LambdaSchedule& lambda = proto.lambda();
  if (!lambda.kind().empty()) {
    absl::StatusOr<LambdaKind> kind = ParseLambdaKind(lambda.kind());
    if (!kind.ok()) return kind.status();
    spec.lambda.kind = *kind;
  }
  if (lambda.has_lambda0()) spec.lambda.lambda0 = lambda.lambda0();
  if (lambda.has_factor()) spec.lambda.factor = lambda.factor();
  if (lambda.has_min()) spec.lambda.min = lambda.min();
  if (lambda.has_max()) spec.lambda.max = lambda.max();

  if (!proto.sampling().empty()) {
    absl::StatusOr<Sampling> sampling = ParseSampling(proto.sampling());
    if (!sampling.ok()) return sampling.status();
    spec.sampling = *sampling;
  }
  if (proto.has_samples()) spec.samples = proto.samples();
  if (proto.has_iterations()) spec.iterations = proto.iterations();
  if (!proto.eta_init().empty()) {
    if (proto.eta_init() == "normal") {
      spec.eta_init = EtaInit::kNormal;
    } else if (proto.eta_init() == "zero") {
      spec.eta_init = EtaInit::kZero;
    } else {
      return absl::InvalidArgumentError(
          absl::StrCat("eta_init: unknown '", proto.eta_init(), "'; accepted: normal, zero"));
    }
  }
  spec.initial_eta = ToVector(proto.initial_eta());
  if (proto.has_initial_tau()) spec.initial_tau = proto.initial_tau();
  spec.initial_tau_vector = ToVector(proto.initial_tau_vector());
  if (proto.has_test_episodes()) spec.test_episodes = proto.test_episodes();
  if (proto.has_test_interval()) spec.test_interval = proto.test_interval();

  if (absl::Status s = ValidateJobSpec(spec); !s.ok()) return s;
  return spec;
}

v1::JobSpec JobSpecToProto(const JobSpec& spec, const std::string& name) {
  v1::JobSpec p;
  p.set_name(name);
  EnvToProto(spec.problem.env, p.mutable_env());
  PolicyToProto(spec.problem.policy, p.mutable_policy());
  p.set_method(MethodName(spec.method));
  p.set_variance_gradient(VarianceGradientName(spec.variance_gradient));
  v1::StepRule* step = p.mutable_step();
  step->set_kind(StepKindName(spec.step.kind));
  step->set_alpha(spec.step.alpha);
  step->set_learning_rate(spec.step.learning_rate);
  step->set_beta1(spec.step.beta1);
  step->set_beta2(spec.step.beta2);
  step->set_epsilon(spec.step.epsilon);
  step->set_tau_floor(spec.step.tau_floor);
  v1::LambdaSchedule* lambda = p.mutable_lambda();
  lambda->set_kind(LambdaKindName(spec.lambda.kind));
  lambda->set_lambda0(spec.lambda.lambda0);
  lambda->set_factor(spec.lambda.factor);
  lambda->set_min(spec.lambda.min);
  lambda->set_max(spec.lambda.max);
  p.set_sampling(SamplingName(spec.sampling));
  p.set_samples(spec.samples);
  p.set_horizon(spec.problem.horizon);
  p.set_discount(spec.problem.discount);
  p.set_iterations(spec.iterations);
  p.set_seed(spec.problem.seed);
  p.set_eta_init(spec.eta_init == EtaInit::kZero ? "zero" : "normal");
  FromVector(spec.initial_eta, p.mutable_initial_eta());
  p.set_initial_tau(spec.initial_tau);
  FromVector(spec.initial_tau_vector, p.mutable_initial_tau_vector());
  p.set_test_episodes(spec.test_episodes);
  p.set_test_interval(spec.test_interval);
  return p;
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

absl::StatusOr<RolloutProblem> RolloutProblemFromProto(const v1::RolloutProblem& proto) {
  RolloutProblem problem;
  problem.env = EnvFromProto(proto.env());
  problem.policy = PolicyFromProto(proto.policy());
  problem.horizon = proto.horizon();
  problem.discount = proto.discount();
  problem.seed = proto.seed();
  return problem;
}

v1::RolloutProblem RolloutProblemToProto(const RolloutProblem& problem) {
  v1::RolloutProblem p;
  EnvToProto(problem.env, p.mutable_env());
  PolicyToProto(problem.policy, p.mutable_policy());
  p.set_horizon(problem.horizon);
  p.set_discount(problem.discount);
  p.set_seed(problem.seed);
  return p;
}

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
  return r;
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
  return s;
}

}  // namespace rpgpe
