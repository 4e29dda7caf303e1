// Round trips of every protobuf <-> domain mapping in proto/convert.h.
//
// Each test fills every field of a domain value with a distinct, non-default
// value, converts it to its message and back, and compares field by field
// (a field forgotten in either direction comes back as its default). The
// request mapping is also checked from the proto side: optional fields
// left unset stay unset, so defaults are resolved once, by ResolveJobSpec.
#include "proto/convert.h"

#include <bit>
#include <cmath>
#include <cstdint>
#include <initializer_list>
#include <limits>
#include <string>
#include <vector>

#include "common/environment.h"
#include "common/observation_norm.h"
#include "gmock/gmock.h"
#include "google/protobuf/util/message_differencer.h"
#include "gtest/gtest.h"
#include "service/job.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

Eigen::VectorXd Vec(std::vector<double> v) {
  return Eigen::Map<Eigen::VectorXd>(v.data(), static_cast<Eigen::Index>(v.size()));
}

void ExpectSameDist(const SearchDistribution& a, const SearchDistribution& b) {
  EXPECT_EQ(a.eta, b.eta);
  EXPECT_EQ(a.tau, b.tau);
}

void ExpectSameRecord(const IterationRecord& a, const IterationRecord& b) {
  EXPECT_EQ(a.iteration, b.iteration);
  ExpectSameDist(a.before, b.before);
  ExpectSameDist(a.after, b.after);
  EXPECT_EQ(a.returns, b.returns);
  EXPECT_EQ(a.total_steps, b.total_steps);
  EXPECT_EQ(a.mean_return, b.mean_return);
  EXPECT_EQ(a.lambda, b.lambda);
  EXPECT_EQ(a.baseline, b.baseline);
  EXPECT_EQ(a.v_hat, b.v_hat);
  EXPECT_EQ(a.grad_j_norm, b.grad_j_norm);
  EXPECT_EQ(a.direction_norm, b.direction_norm);
  EXPECT_EQ(a.direction, b.direction);
  EXPECT_EQ(a.test_return, b.test_return);
  EXPECT_EQ(a.seconds, b.seconds);
}

void ExpectSameResult(const TrainingResult& a, const TrainingResult& b) {
  ExpectSameDist(a.dist, b.dist);
  EXPECT_EQ(a.test_return, b.test_return);
  EXPECT_EQ(a.iterations, b.iterations);
}

void ExpectSameProblem(const RolloutProblem& a, const RolloutProblem& b) {
  EXPECT_EQ(a.env.name, b.env.name);
  EXPECT_EQ(a.env.params, b.env.params);
  EXPECT_EQ(a.policy.kind, b.policy.kind);
  EXPECT_EQ(a.policy.features, b.policy.features);
  EXPECT_EQ(a.policy.bias, b.policy.bias);
  EXPECT_EQ(a.policy.rbf_centers, b.policy.rbf_centers);
  EXPECT_EQ(a.policy.rbf_width, b.policy.rbf_width);
  EXPECT_EQ(a.policy.hidden, b.policy.hidden);
  EXPECT_EQ(a.policy.output_tanh_scale, b.policy.output_tanh_scale);
  EXPECT_EQ(a.horizon, b.horizon);
  EXPECT_EQ(a.discount, b.discount);
  EXPECT_EQ(a.seed, b.seed);
  EXPECT_EQ(a.obs_norm, b.obs_norm);
}

ObservationSums SumsOf(std::initializer_list<std::vector<double>> states) {
  ObservationSums sums;
  for (const std::vector<double>& s : states) {
    EXPECT_TRUE(
        sums.Add(Eigen::Map<const Eigen::VectorXd>(s.data(), static_cast<Eigen::Index>(s.size()))));
  }
  return sums;
}

void ExpectSameSpec(const JobSpec& a, const JobSpec& b) {
  ExpectSameProblem(a.problem, b.problem);
  // The descriptor it is bound to (its own mapping is tested field by field
  // below; these are what binding and dispatch read).
  EXPECT_EQ(a.environment.name, b.environment.name);
  EXPECT_EQ(a.environment.version, b.environment.version);
  EXPECT_EQ(a.environment.fingerprint, b.environment.fingerprint);
  EXPECT_EQ(a.environment.state_dim, b.environment.state_dim);
  EXPECT_EQ(a.environment.action_dim, b.environment.action_dim);
  EXPECT_EQ(a.environment.DefaultParams(), b.environment.DefaultParams());
  EXPECT_EQ(a.environment.reward_min, b.environment.reward_min);
  EXPECT_EQ(a.environment.reward_max, b.environment.reward_max);
  EXPECT_EQ(a.method, b.method);
  EXPECT_EQ(a.variance_gradient, b.variance_gradient);
  EXPECT_EQ(a.step.kind, b.step.kind);
  EXPECT_EQ(a.step.alpha, b.step.alpha);
  EXPECT_EQ(a.step.learning_rate, b.step.learning_rate);
  EXPECT_EQ(a.step.beta1, b.step.beta1);
  EXPECT_EQ(a.step.beta2, b.step.beta2);
  EXPECT_EQ(a.step.epsilon, b.step.epsilon);
  EXPECT_EQ(a.step.tau_floor, b.step.tau_floor);
  EXPECT_EQ(a.step.momentum, b.step.momentum);
  EXPECT_EQ(a.step.max_speed, b.step.max_speed);
  EXPECT_EQ(a.step.tau_learning_rate, b.step.tau_learning_rate);
  EXPECT_EQ(a.step.tau_max_change, b.step.tau_max_change);
  EXPECT_EQ(a.fitness_shaping, b.fitness_shaping);
  EXPECT_EQ(a.lambda.kind, b.lambda.kind);
  EXPECT_EQ(a.lambda.lambda0, b.lambda.lambda0);
  EXPECT_EQ(a.lambda.factor, b.lambda.factor);
  EXPECT_EQ(a.lambda.min, b.lambda.min);
  EXPECT_EQ(a.lambda.max, b.lambda.max);
  EXPECT_EQ(a.sampling, b.sampling);
  EXPECT_EQ(a.samples, b.samples);
  EXPECT_EQ(a.iterations, b.iterations);
  EXPECT_EQ(a.eta_init, b.eta_init);
  EXPECT_EQ(a.initial_eta, b.initial_eta);
  EXPECT_EQ(a.initial_tau, b.initial_tau);
  EXPECT_EQ(a.initial_tau_vector, b.initial_tau_vector);
  EXPECT_EQ(a.test_episodes, b.test_episodes);
  EXPECT_EQ(a.test_interval, b.test_interval);
  EXPECT_EQ(a.record_vectors.kind, b.record_vectors.kind);
  EXPECT_EQ(a.record_vectors.every, b.record_vectors.every);
}

// A spec with no field at its default.
JobSpec FullSpec() {
  JobSpec s;
  s.problem.env = {"mountain-car", {{"max_force", 2.5}, {"mass", 0.25}}};
  s.environment = *EnvironmentRegistry::Global().Info("mountain-car");
  s.environment.fingerprint = "p1:0123456789abcdef";
  s.problem.policy.kind = "mlp";
  s.problem.policy.features = "rbf";
  s.problem.policy.bias = true;
  s.problem.policy.rbf_centers = {{-1.0, 0.5}, {2.0}};
  s.problem.policy.rbf_width = 0.75;
  s.problem.policy.hidden = {8, 4};
  s.problem.policy.output_tanh_scale = 1.5;
  s.problem.horizon = 33;
  s.problem.discount = 0.875;
  s.problem.seed = 0xfedcba9876543210ull;
  s.method = Method::kPgpeOb;
  s.variance_gradient = VarianceGradient::kExact;
  s.step = {StepKind::kAdam, 0.5, 0.02, 0.8, 0.99, 1e-7, 0.03, 0.7, 0.04, 0.05, 0.3};
  s.lambda = {LambdaKind::kFixed, 2e-5, 3.0, 1e-7, 1e-3};
  s.sampling = Sampling::kSymmetric;
  s.fitness_shaping = FitnessShaping::kCenteredRanks;
  s.samples = 12;
  s.iterations = 77;
  s.eta_init = EtaInit::kZero;
  s.initial_eta = Vec({0.1, -0.2});
  s.initial_tau = 0.6;
  s.initial_tau_vector = Vec({0.3, 0.4});
  s.test_episodes = 9;
  s.test_interval = 4;
  s.record_vectors = {RecordVectors::Kind::kEvery, 6};
  return s;
}

IterationRecord FullRecord() {
  IterationRecord r;
  r.iteration = 41;
  r.before = {Vec({1.0, 2.0}), Vec({0.5, 0.25})};
  r.after = {Vec({1.5, 2.5}), Vec({0.75, 0.125})};
  r.returns = Vec({-1.0, 3.5, 1e-300});
  r.total_steps = 123456789012;
  r.mean_return = 0.8333;
  r.lambda = 1e-5;
  r.baseline = -0.25;
  r.v_hat = 17.5;
  r.grad_j_norm = 2.25;
  r.direction_norm = 3.125;
  r.direction = Vec({0.1, 0.2, 0.3, 0.4});
  r.test_return = -7.5;
  r.seconds = 0.0625;
  return r;
}

TEST(Convert, JobRequestRoundTripsFromTheDomainSide) {
  JobRequest r;
  r.name = "my job";
  r.env = {"lq", {{"noise", 0.5}}};
  // Every field set (designated, so that a field added later cannot shift
  // the values into the wrong members): the converter checks no semantics.
  r.policy = {.kind = "mlp",
              .features = "identity",
              .bias = false,
              .rbf_centers = {{1.0}, {2.0, 3.0}},
              .rbf_width = 0.5,
              .rbf_widths = {0.25, 0.75},
              .rbf_grid = 7,
              .hidden = {16, 8},
              .output_tanh_scale = 2.0};
  r.method = "pgpe";
  r.variance_gradient = "exact";
  r.step = {.kind = "adam",
            .alpha = 0.5,
            .learning_rate = 0.01,
            .beta1 = 0.8,
            .beta2 = 0.9,
            .epsilon = 1e-6,
            .tau_floor = 0.02,
            .momentum = 0.85,
            .max_speed = 0.3,
            .tau_learning_rate = 0.04,
            .tau_max_change = 0.15};
  r.lambda = {"fixed", 1e-4, 5.0, 1e-6, 1e-3};
  r.sampling = "symmetric";
  r.samples = 14;
  r.horizon = 21;
  r.iterations = 3;
  r.test_episodes = 5;
  r.test_interval = 2;
  r.discount = 0.9;
  r.seed = 99;
  r.eta_init = "zero";
  r.initial_eta = {1.0, 2.0};
  r.initial_tau = 0.7;
  r.initial_tau_vector = {0.1, 0.2};
  r.record_vectors = "every:7";

  const JobRequest back = JobRequestFromProto(JobRequestToProto(r));
  EXPECT_EQ(back.name, r.name);
  EXPECT_EQ(back.env.name, r.env.name);
  EXPECT_EQ(back.env.params, r.env.params);
  EXPECT_EQ(back.policy.kind, r.policy.kind);
  EXPECT_EQ(back.policy.features, r.policy.features);
  EXPECT_EQ(back.policy.bias, r.policy.bias);
  EXPECT_EQ(back.policy.rbf_centers, r.policy.rbf_centers);
  EXPECT_EQ(back.policy.rbf_width, r.policy.rbf_width);
  EXPECT_EQ(back.policy.rbf_widths, r.policy.rbf_widths);
  EXPECT_EQ(back.policy.rbf_grid, r.policy.rbf_grid);
  EXPECT_EQ(back.policy.hidden, r.policy.hidden);
  EXPECT_EQ(back.policy.output_tanh_scale, r.policy.output_tanh_scale);
  EXPECT_EQ(back.method, r.method);
  EXPECT_EQ(back.variance_gradient, r.variance_gradient);
  EXPECT_EQ(back.step.kind, r.step.kind);
  EXPECT_EQ(back.step.alpha, r.step.alpha);
  EXPECT_EQ(back.step.learning_rate, r.step.learning_rate);
  EXPECT_EQ(back.step.beta1, r.step.beta1);
  EXPECT_EQ(back.step.beta2, r.step.beta2);
  EXPECT_EQ(back.step.epsilon, r.step.epsilon);
  EXPECT_EQ(back.step.tau_floor, r.step.tau_floor);
  EXPECT_EQ(back.step.momentum, r.step.momentum);
  EXPECT_EQ(back.step.max_speed, r.step.max_speed);
  EXPECT_EQ(back.step.tau_learning_rate, r.step.tau_learning_rate);
  EXPECT_EQ(back.step.tau_max_change, r.step.tau_max_change);
  EXPECT_EQ(back.lambda.kind, r.lambda.kind);
  EXPECT_EQ(back.lambda.lambda0, r.lambda.lambda0);
  EXPECT_EQ(back.lambda.factor, r.lambda.factor);
  EXPECT_EQ(back.lambda.min, r.lambda.min);
  EXPECT_EQ(back.lambda.max, r.lambda.max);
  EXPECT_EQ(back.sampling, r.sampling);
  EXPECT_EQ(back.samples, r.samples);
  EXPECT_EQ(back.horizon, r.horizon);
  EXPECT_EQ(back.iterations, r.iterations);
  EXPECT_EQ(back.test_episodes, r.test_episodes);
  EXPECT_EQ(back.test_interval, r.test_interval);
  EXPECT_EQ(back.discount, r.discount);
  EXPECT_EQ(back.seed, r.seed);
  EXPECT_EQ(back.eta_init, r.eta_init);
  EXPECT_EQ(back.initial_eta, r.initial_eta);
  EXPECT_EQ(back.initial_tau, r.initial_tau);
  EXPECT_EQ(back.initial_tau_vector, r.initial_tau_vector);
  EXPECT_EQ(back.record_vectors, r.record_vectors);
}

TEST(Convert, UnsetRequestFieldsStayUnset) {
  const v1::JobSpec empty;
  const JobRequest request = JobRequestFromProto(empty);
  EXPECT_FALSE(request.samples.has_value());
  EXPECT_FALSE(request.horizon.has_value());
  EXPECT_FALSE(request.discount.has_value());
  EXPECT_FALSE(request.seed.has_value());
  EXPECT_FALSE(request.step.alpha.has_value());
  EXPECT_FALSE(request.lambda.lambda0.has_value());
  EXPECT_FALSE(request.policy.bias.has_value());
  EXPECT_FALSE(request.policy.rbf_width.has_value());
  const v1::JobSpec proto = JobRequestToProto(request);
  EXPECT_FALSE(proto.has_samples() || proto.has_horizon() || proto.has_discount() ||
               proto.has_iterations() || proto.has_seed() || proto.has_initial_tau() ||
               proto.has_test_episodes() || proto.has_test_interval());
  EXPECT_FALSE(proto.step().has_alpha() || proto.step().has_learning_rate() ||
               proto.step().has_beta1() || proto.step().has_beta2() || proto.step().has_epsilon() ||
               proto.step().has_tau_floor() || proto.step().has_momentum() ||
               proto.step().has_max_speed() || proto.step().has_tau_learning_rate() ||
               proto.step().has_tau_max_change());
  EXPECT_FALSE(proto.lambda().has_lambda0() || proto.lambda().has_factor() ||
               proto.lambda().has_min() || proto.lambda().has_max());
  EXPECT_FALSE(proto.policy().has_bias() || proto.policy().has_rbf_width() ||
               proto.policy().has_output_tanh_scale());
}

TEST(Convert, ResolvedSpecRoundTripsWithEveryField) {
  const JobSpec spec = FullSpec();
  const v1::JobSpec proto = JobSpecToProto(spec, "named");
  EXPECT_EQ(proto.name(), "named");
  absl::StatusOr<JobSpec> back = DecodeJobSpec(proto);
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameSpec(*back, spec);
  // A resolved spec is its own request: resolving it again changes nothing.
  JobRequest request;
  request.env.name = "lq";
  absl::StatusOr<JobSpec> resolved = ResolveJobSpec(request);
  ASSERT_TRUE(resolved.ok()) << resolved.status();
  absl::StatusOr<JobSpec> again = ResolveJobSpec(RequestFor(*resolved));
  ASSERT_TRUE(again.ok()) << again.status();
  ExpectSameSpec(*again, *resolved);
}

TEST(Convert, AnUnboundSpecRoundTripsWithItsPinAndTheEnvironmentsDefaultsLeftOpen) {
  JobSpec spec = FullSpec();
  spec.environment = EnvironmentInfo();
  spec.environment.version = "3";  // the pin
  spec.problem.horizon = 0;        // the environment's, once bound
  spec.problem.discount = 0.0;
  const v1::JobSpec proto = JobSpecToProto(spec);
  EXPECT_FALSE(proto.has_environment());
  EXPECT_FALSE(proto.has_horizon() || proto.has_discount());
  EXPECT_EQ(proto.env_version(), "3");
  absl::StatusOr<JobSpec> back = DecodeJobSpec(proto);
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameSpec(*back, spec);
}

TEST(Convert, DecodingASpecWithAMissingFieldNamesIt) {
  v1::JobSpec proto = JobSpecToProto(FullSpec());
  proto.clear_horizon();  // a bound spec has every field
  absl::StatusOr<JobSpec> spec = DecodeJobSpec(proto);
  ASSERT_FALSE(spec.ok());
  EXPECT_THAT(spec.status().message(), HasSubstr("horizon"));
  proto = JobSpecToProto(FullSpec());
  proto.set_method("nope");
  spec = DecodeJobSpec(proto);
  ASSERT_FALSE(spec.ok());
  EXPECT_THAT(spec.status().message(), HasSubstr("method"));
}

TEST(Convert, EveryRecordVectorPolicyRoundTrips) {
  for (const RecordVectors& policy :
       {RecordVectors{RecordVectors::Kind::kAll, 0}, RecordVectors{RecordVectors::Kind::kNone, 0},
        RecordVectors{RecordVectors::Kind::kEvery, 1},
        RecordVectors{RecordVectors::Kind::kEvery, 1000000}}) {
    JobSpec spec = FullSpec();
    spec.record_vectors = policy;
    const v1::JobSpec proto = JobSpecToProto(spec);
    EXPECT_EQ(proto.record_vectors(), RecordVectorsName(policy));
    absl::StatusOr<JobSpec> back = DecodeJobSpec(proto);
    ASSERT_TRUE(back.ok()) << back.status();
    ExpectSameSpec(*back, spec);
    // Through a request: resolved, and the resolved spec is its own request.
    JobRequest request;
    request.env.name = "lq";
    request.record_vectors = RecordVectorsName(policy);
    absl::StatusOr<JobSpec> resolved = ResolveJobSpec(request);
    ASSERT_TRUE(resolved.ok()) << resolved.status();
    absl::StatusOr<JobSpec> again = ResolveJobSpec(RequestFor(*resolved));
    ASSERT_TRUE(again.ok()) << again.status();
    for (const JobSpec* s : {&*resolved, &*again}) {
      EXPECT_EQ(s->record_vectors.kind, policy.kind);
      EXPECT_EQ(s->record_vectors.every, policy.every);
    }
  }
  // Auto (an unbound spec, or one stored before the field) is the empty string.
  JobSpec spec = FullSpec();
  spec.record_vectors = RecordVectors();
  const v1::JobSpec proto = JobSpecToProto(spec);
  EXPECT_EQ(proto.record_vectors(), "");
  absl::StatusOr<JobSpec> back = DecodeJobSpec(proto);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->record_vectors.kind, RecordVectors::Kind::kAuto);
  // A stored spec with a bad policy names the field.
  v1::JobSpec bad = JobSpecToProto(FullSpec());
  bad.set_record_vectors("every:0");
  absl::StatusOr<JobSpec> decoded = DecodeJobSpec(bad);
  EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(decoded.status().message(), HasSubstr("record_vectors"));
}

TEST(RecordVectorsTest, ParseAcceptsTheFormsAndNamesTheFieldOtherwise) {
  const auto parsed = [](absl::string_view text) {
    absl::StatusOr<RecordVectors> p = ParseRecordVectors(text);
    return p.ok() ? RecordVectorsName(*p) : std::string("error");
  };
  EXPECT_EQ(parsed(""), "auto");
  EXPECT_EQ(parsed("auto"), "auto");
  EXPECT_EQ(parsed("all"), "all");
  EXPECT_EQ(parsed("none"), "none");
  EXPECT_EQ(parsed("every:1"), "every:1");
  EXPECT_EQ(parsed("every:12"), "every:12");
  for (const char* bad : {"every:0", "every:-1", "every:", "every", "every:+3", "every: 3",
                          "every:3 ", "every:1.5", "every:99999999999999999999", "ALL", "some"}) {
    absl::StatusOr<RecordVectors> p = ParseRecordVectors(bad);
    ASSERT_FALSE(p.ok()) << bad;
    EXPECT_EQ(p.status().code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(p.status().message(), HasSubstr("record_vectors"));
    EXPECT_THAT(p.status().message(), HasSubstr("every:K (K an integer >= 1)"));
  }
  JobRequest request;
  request.env.name = "lq";
  request.record_vectors = "sometimes";
  absl::StatusOr<JobSpec> resolved = ResolveJobSpec(request);
  EXPECT_EQ(resolved.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(resolved.status().message(), HasSubstr("record_vectors: unknown 'sometimes'"));
}

// Auto resolves when the spec is bound: all for d <= 16384, none above
// (d set by the width of an MLP's hidden layer, found on both sides of the
// bound); an explicit policy is kept whatever d is.
TEST(RecordVectorsTest, AutoResolvesByTheParameterDimensionAtBinding) {
  JobRequest request;
  request.env.name = "mountain-car";
  request.policy.kind = "mlp";
  const auto dimension = [&](int width) {
    JobRequest r = request;
    r.policy.hidden = {width};
    absl::StatusOr<JobSpec> spec = ResolveJobSpec(r);
    EXPECT_TRUE(spec.ok()) << spec.status();
    return spec.ok() ? *ParameterDimension(*spec) : -1;
  };
  int width = 1;
  while (dimension(width) <= kRecordVectorsAutoMaxDimension) width *= 2;
  int below = width / 2;  // d(below) <= 16384 < d(width): bisect to the last width at or below
  while (width - below > 1) {
    const int mid = (below + width) / 2;
    (dimension(mid) <= kRecordVectorsAutoMaxDimension ? below : width) = mid;
  }
  ASSERT_LE(dimension(below), kRecordVectorsAutoMaxDimension);
  ASSERT_GT(dimension(width), kRecordVectorsAutoMaxDimension);
  for (const auto& [w, expected] : {std::pair{below, RecordVectors::Kind::kAll},
                                    std::pair{width, RecordVectors::Kind::kNone}}) {
    JobRequest r = request;
    r.policy.hidden = {w};
    absl::StatusOr<JobSpec> spec = ResolveJobSpec(r);
    ASSERT_TRUE(spec.ok()) << spec.status();
    EXPECT_EQ(spec->record_vectors.kind, expected) << "d = " << dimension(w);
    // Unbound, it stays auto; binding resolves it the same way.
    absl::StatusOr<JobSpec> unbound = ResolveJobSpec(r, nullptr);
    ASSERT_TRUE(unbound.ok()) << unbound.status();
    EXPECT_EQ(unbound->record_vectors.kind, RecordVectors::Kind::kAuto);
    ASSERT_TRUE(BindEnvironment(spec->environment, &*unbound).ok());
    EXPECT_EQ(unbound->record_vectors.kind, expected);
    r.record_vectors = "every:4";
    spec = ResolveJobSpec(r);
    ASSERT_TRUE(spec.ok()) << spec.status();
    EXPECT_EQ(spec->record_vectors.kind, RecordVectors::Kind::kEvery);
    EXPECT_EQ(spec->record_vectors.every, 4);
  }
  // The built-in environments' default policies are small: all (their
  // histories keep every vector, as before the policy existed).
  for (const std::string& name : EnvironmentRegistry::Global().Names()) {
    JobRequest r;
    r.env.name = name;
    absl::StatusOr<JobSpec> spec = ResolveJobSpec(r);
    ASSERT_TRUE(spec.ok()) << name << ": " << spec.status();
    EXPECT_EQ(spec->record_vectors.kind, RecordVectors::Kind::kAll) << name;
  }
}

TEST(RecordVectorsTest, StripUnrecordedVectorsKeepsExactlyThePolicysIterations) {
  JobSpec spec;
  spec.iterations = 10;  // iterations 0..9; the last is 9
  const auto kept = [&](RecordVectors policy) {
    spec.record_vectors = policy;
    std::vector<int64_t> iterations;
    for (int64_t i = 0; i < spec.iterations; ++i) {
      IterationRecord record = FullRecord();
      record.iteration = i;
      StripUnrecordedVectors(spec, &record);
      IterationRecord expected = FullRecord();
      expected.iteration = i;
      const bool has = record.before.eta.size() > 0;
      if (!has) {
        expected.before = SearchDistribution();
        expected.after = SearchDistribution();
        expected.direction = Eigen::VectorXd();
        EXPECT_EQ(record.before.tau.size() + record.after.eta.size() + record.after.tau.size() +
                      record.direction.size(),
                  0)
            << i;
      } else {
        iterations.push_back(i);
      }
      ExpectSameRecord(record, expected);  // the scalars and returns are untouched
      EXPECT_EQ(RecordsVectors(spec, i), has) << i;
    }
    return iterations;
  };
  using V = std::vector<int64_t>;
  EXPECT_EQ(kept({RecordVectors::Kind::kAll, 0}), (V{0, 1, 2, 3, 4, 5, 6, 7, 8, 9}));
  EXPECT_EQ(kept({RecordVectors::Kind::kAuto, 0}), (V{0, 1, 2, 3, 4, 5, 6, 7, 8, 9}));
  EXPECT_EQ(kept({RecordVectors::Kind::kNone, 0}), V{});
  EXPECT_EQ(kept({RecordVectors::Kind::kEvery, 1}), (V{0, 1, 2, 3, 4, 5, 6, 7, 8, 9}));
  EXPECT_EQ(kept({RecordVectors::Kind::kEvery, 3}), (V{0, 3, 6, 9}));  // 9 is both
  EXPECT_EQ(kept({RecordVectors::Kind::kEvery, 4}), (V{0, 4, 8, 9}));  // and the last
  EXPECT_EQ(kept({RecordVectors::Kind::kEvery, 10}), (V{0, 9}));
  EXPECT_EQ(kept({RecordVectors::Kind::kEvery, 1000}), (V{0, 9}));
  spec.iterations = 1;
  EXPECT_EQ(kept({RecordVectors::Kind::kEvery, 5}), V{0});
}

TEST(Convert, IterationRecordRoundTrips) {
  ExpectSameRecord(IterationRecordFromProto(IterationRecordToProto(FullRecord())), FullRecord());
  IterationRecord untested = FullRecord();
  untested.test_return.reset();
  EXPECT_FALSE(IterationRecordFromProto(IterationRecordToProto(untested)).test_return.has_value());
}

TEST(Convert, TrainerStateRoundTrips) {
  TrainerState s;
  s.iteration = 12;
  s.dist = {Vec({1.0, -1.0}), Vec({0.5, 2.0})};
  s.lambda = 3e-4;
  s.previous_mean_return = -2.5;
  s.optimizer.m = Vec({0.1, 0.2, 0.3, 0.4});
  s.optimizer.v = Vec({0.5, 0.6, 0.7, 0.8});
  s.optimizer.t = 11;
  absl::StatusOr<TrainerState> back = TrainerStateFromProto(TrainerStateToProto(s));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->iteration, s.iteration);
  ExpectSameDist(back->dist, s.dist);
  EXPECT_EQ(back->lambda, s.lambda);
  EXPECT_EQ(back->previous_mean_return, s.previous_mean_return);
  EXPECT_EQ(back->optimizer.m, s.optimizer.m);
  EXPECT_EQ(back->optimizer.v, s.optimizer.v);
  EXPECT_EQ(back->optimizer.t, s.optimizer.t);

  s.previous_mean_return.reset();
  back = TrainerStateFromProto(TrainerStateToProto(s));
  ASSERT_TRUE(back.ok());
  EXPECT_FALSE(back->previous_mean_return.has_value());
  // Adam moments of the wrong size are rejected.
  v1::TrainerState bad = TrainerStateToProto(s);
  bad.add_adam_m(1.0);
  EXPECT_FALSE(TrainerStateFromProto(bad).ok());
}

TEST(Convert, TrainerStateKeepsTheObservationTotalsBitForBit) {
  TrainerState s;
  s.iteration = 4;
  s.dist = {Vec({1.0}), Vec({0.5})};
  EXPECT_FALSE(TrainerStateToProto(s).has_obs_totals());  // none: the message as before
  s.obs_totals = SumsOf({{0.1, 2.0}, {-0.3, 1e-12}, {5.0, -0.0}});
  absl::StatusOr<TrainerState> back = TrainerStateFromProto(TrainerStateToProto(s));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_TRUE(back->obs_totals.SameAs(s.obs_totals));
  EXPECT_EQ(back->obs_totals.count, 3);
  v1::TrainerState bad = TrainerStateToProto(s);
  bad.mutable_obs_totals()->set_sum(1, std::numeric_limits<double>::quiet_NaN());
  back = TrainerStateFromProto(bad);
  ASSERT_FALSE(back.ok());
  EXPECT_EQ(back.status().message(),
            "trainer_state.obs_totals.sum[1]: must be a finite number, got nan");
}

TEST(Convert, TrainingResultRoundTrips) {
  TrainingResult r{{Vec({0.5}), Vec({0.25})}, -3.5, 50, /*best=*/std::nullopt, /*obs_totals=*/{}};
  ExpectSameResult(TrainingResultFromProto(TrainingResultToProto(r)), r);
  EXPECT_FALSE(TrainingResultToProto(r).has_best());  // none: the message as before
  r.best = BestIterate{30, -1.25, {Vec({0.75}), Vec({0.5})}, SumsOf({{1.0}, {3.0}})};
  const TrainingResult back = TrainingResultFromProto(TrainingResultToProto(r));
  ASSERT_TRUE(back.best.has_value());
  EXPECT_EQ(back.best->iteration, 30);
  EXPECT_EQ(back.best->test_return, -1.25);
  ExpectSameDist(back.best->dist, r.best->dist);
  EXPECT_TRUE(back.best->obs_totals.SameAs(r.best->obs_totals));
}

// Best-so-far in checkpoints (with its vectors), in the status (without),
// and its checks naming the field.
TEST(Convert, TheBestTestRoundTripsAndBadOnesNameTheField) {
  TrainerState s;
  s.iteration = 9;
  s.dist = {Vec({1.0, 2.0}), Vec({0.5, 0.5})};
  EXPECT_FALSE(TrainerStateToProto(s).has_best());
  s.best = BestIterate{6, 12.5, {Vec({0.25, -1.0}), Vec({0.75, 1.5})}, SumsOf({{0.1, 2.0}})};
  absl::StatusOr<TrainerState> back = TrainerStateFromProto(TrainerStateToProto(s));
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_TRUE(back->best.has_value());
  EXPECT_EQ(back->best->iteration, 6);
  EXPECT_EQ(back->best->test_return, 12.5);
  ExpectSameDist(back->best->dist, s.best->dist);
  EXPECT_TRUE(back->best->obs_totals.SameAs(s.best->obs_totals));

  v1::TrainerState bad = TrainerStateToProto(s);
  bad.mutable_best()->add_eta(3.0);
  back = TrainerStateFromProto(bad);
  ASSERT_FALSE(back.ok());
  EXPECT_THAT(back.status().message(), HasSubstr("trainer_state.best: "));
  bad = TrainerStateToProto(s);
  bad.mutable_best()->set_test_return(std::numeric_limits<double>::infinity());
  back = TrainerStateFromProto(bad);
  ASSERT_FALSE(back.ok());
  EXPECT_THAT(back.status().message(),
              HasSubstr("trainer_state.best: iteration must be >= 0 and test_return finite"));

  // Job.best: the iteration and return only.
  const v1::BestIterate status = BestIterateToProto(*s.best, /*with_vectors=*/false);
  EXPECT_EQ(status.eta_size(), 0);
  EXPECT_FALSE(status.has_obs_totals());
  absl::StatusOr<BestIterate> scalars = BestIterateFromProto(status, "best");
  ASSERT_TRUE(scalars.ok()) << scalars.status();
  EXPECT_EQ(scalars->iteration, 6);
  EXPECT_EQ(scalars->dist.dim(), 0);
}

TEST(Convert, EveryJobStateRoundTripsAndUnspecifiedIsRejected) {
  for (JobState s : {JobState::kPending, JobState::kWaitingForWorkers, JobState::kRunning,
                     JobState::kSucceeded, JobState::kFailed, JobState::kCancelled}) {
    absl::StatusOr<JobState> back = JobStateFromProto(JobStateToProto(s));
    ASSERT_TRUE(back.ok()) << JobStateName(s);
    EXPECT_EQ(*back, s);
  }
  EXPECT_FALSE(JobStateFromProto(v1::JOB_STATE_UNSPECIFIED).ok());
  EXPECT_FALSE(JobStateFromProto(static_cast<v1::JobState>(42)).ok());
}

Job FullJob() {
  Job job;
  job.id = "j-7";
  job.name = "seven";
  job.spec = FullSpec();
  job.state = JobState::kRunning;
  job.iteration = 41;
  job.dist = {Vec({1.0, 2.0}), Vec({0.5, 0.25})};
  job.lambda = 2e-6;
  job.latest = FullRecord();
  job.error = "none yet";
  job.reason = "waiting for workers";
  job.result =
      TrainingResult{{Vec({9.0}), Vec({8.0})}, 1.25, 41, /*best=*/std::nullopt, /*obs_totals=*/{}};
  job.created_unix_ms = 1700000000000;
  job.updated_unix_ms = 1700000000123;
  job.forked_from = "j-k3x9q-2";
  job.first_iteration = 20;
  job.best = BestIterate{30, 2.5, {}, {}};
  return job;
}

void ExpectSameJob(const Job& a, const Job& b, bool latest_vectors_dropped) {
  EXPECT_EQ(a.id, b.id);
  EXPECT_EQ(a.name, b.name);
  ExpectSameSpec(a.spec, b.spec);
  EXPECT_EQ(a.state, b.state);
  EXPECT_EQ(a.iteration, b.iteration);
  ExpectSameDist(a.dist, b.dist);
  EXPECT_EQ(a.lambda, b.lambda);
  ASSERT_EQ(a.latest.has_value(), b.latest.has_value());
  if (a.latest.has_value()) {
    IterationRecord expected = *b.latest;
    if (latest_vectors_dropped) {
      expected.before = {};
      expected.after = {};
      expected.direction = Eigen::VectorXd();
    }
    ExpectSameRecord(*a.latest, expected);
  }
  EXPECT_EQ(a.error, b.error);
  EXPECT_EQ(a.reason, b.reason);
  ASSERT_EQ(a.result.has_value(), b.result.has_value());
  if (a.result.has_value()) ExpectSameResult(*a.result, *b.result);
  EXPECT_EQ(a.created_unix_ms, b.created_unix_ms);
  EXPECT_EQ(a.updated_unix_ms, b.updated_unix_ms);
  EXPECT_EQ(a.forked_from, b.forked_from);
  EXPECT_EQ(a.first_iteration, b.first_iteration);
  ASSERT_EQ(a.best.has_value(), b.best.has_value());
  if (a.best.has_value()) {
    EXPECT_EQ(a.best->iteration, b.best->iteration);
    EXPECT_EQ(a.best->test_return, b.best->test_return);
  }
}

TEST(Convert, JobRoundTripsWithTheLatestRecordWithoutItsVectors) {
  absl::StatusOr<Job> back = JobFromProto(JobToProto(FullJob()));
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameJob(*back, FullJob(), /*latest_vectors_dropped=*/true);
  // A job before its first iteration has no latest record and no result.
  Job fresh = FullJob();
  fresh.latest.reset();
  fresh.result.reset();
  back = JobFromProto(JobToProto(fresh));
  ASSERT_TRUE(back.ok()) << back.status();
  ExpectSameJob(*back, fresh, true);
}

TEST(Convert, JobSummaryRoundTrips) {
  JobSummary s{"j-3",
               "three",
               JobState::kFailed,
               4,
               50,
               "brush",
               "pgpe-ob",
               -1.5,
               -2.25,
               "diverged",
               /*best_test_return=*/std::nullopt};
  absl::StatusOr<JobSummary> back = JobSummaryFromProto(JobSummaryToProto(s));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->id, s.id);
  EXPECT_EQ(back->name, s.name);
  EXPECT_EQ(back->state, s.state);
  EXPECT_EQ(back->iteration, s.iteration);
  EXPECT_EQ(back->iterations, s.iterations);
  EXPECT_EQ(back->env, s.env);
  EXPECT_EQ(back->method, s.method);
  EXPECT_EQ(back->mean_return, s.mean_return);
  EXPECT_EQ(back->test_return, s.test_return);
  EXPECT_EQ(back->error, s.error);
  EXPECT_FALSE(back->best_test_return.has_value());
  s.best_test_return = -0.5;
  s.best_iteration = 30;
  back = JobSummaryFromProto(JobSummaryToProto(s));
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->best_test_return, -0.5);
  EXPECT_EQ(back->best_iteration, 30);
  s.mean_return.reset();  // not started: no mean return, not 0
  s.test_return.reset();
  back = JobSummaryFromProto(JobSummaryToProto(s));
  ASSERT_TRUE(back.ok());
  EXPECT_FALSE(back->mean_return.has_value());
  EXPECT_FALSE(back->test_return.has_value());
}

TEST(Convert, JobEventsRoundTrip) {
  JobEvent record_event;
  record_event.record = FullRecord();
  record_event.job = FullJob();
  absl::StatusOr<JobEvent> back = JobEventFromProto(JobEventToProto(record_event));
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_TRUE(back->record.has_value());
  ExpectSameRecord(*back->record, FullRecord());
  EXPECT_FALSE(back->state.has_value());
  Job expected = FullJob();
  expected.latest.reset();  // events carry the job without its latest record
  ExpectSameJob(back->job, expected, false);

  JobEvent state_event;
  state_event.state = JobState::kSucceeded;
  state_event.job = FullJob();
  back = JobEventFromProto(JobEventToProto(state_event));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_FALSE(back->record.has_value());
  EXPECT_EQ(back->state, JobState::kSucceeded);
}

// A record event with a job summary: the summary's fields come back, the
// spec, dist and result are not sent (and come back empty).
TEST(Convert, JobEventsWithASummaryRoundTrip) {
  JobEvent event;
  event.record = FullRecord();
  event.job = FullJob();
  event.job_is_summary = true;
  const v1::WatchJobEvent proto = JobEventToProto(event);
  EXPECT_FALSE(proto.job().has_spec());
  EXPECT_EQ(proto.job().eta_size(), 0);
  EXPECT_FALSE(proto.job().has_result());
  absl::StatusOr<JobEvent> back = JobEventFromProto(proto);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_TRUE(back->job_is_summary);
  ExpectSameRecord(*back->record, FullRecord());
  const Job full = FullJob();
  EXPECT_EQ(back->job.id, full.id);
  EXPECT_EQ(back->job.state, full.state);
  EXPECT_EQ(back->job.iteration, full.iteration);
  EXPECT_EQ(back->job.lambda, full.lambda);
  EXPECT_EQ(back->job.error, full.error);
  EXPECT_EQ(back->job.reason, full.reason);
  EXPECT_EQ(back->job.created_unix_ms, full.created_unix_ms);
  EXPECT_EQ(back->job.updated_unix_ms, full.updated_unix_ms);
  EXPECT_EQ(back->job.dist.eta.size(), 0);
  EXPECT_FALSE(back->job.result.has_value());
  // The whole job is sent otherwise.
  event.job_is_summary = false;
  EXPECT_TRUE(JobEventToProto(event).job().has_spec());
  EXPECT_FALSE(JobEventFromProto(JobEventToProto(event))->job_is_summary);
}

TEST(Convert, WorkerInfoRoundTrips) {
  WorkerInfo w{"w-1a2b3c4d-3",
               "10.1.2.3:7000",
               8,
               "node-3",
               1700000000456,
               11,
               2,
               1234,
               "0.1.0",
               "node-3@10.1.2.3",
               true,
               "3 consecutive failures",
               1700000600000,
               3,
               {"lq@1", "pendulum@2"}};
  const WorkerInfo back = WorkerInfoFromProto(WorkerInfoToProto(w));
  EXPECT_EQ(back.environments, w.environments);
  EXPECT_EQ(back.id, w.id);
  EXPECT_EQ(back.address, w.address);
  EXPECT_EQ(back.threads, w.threads);
  EXPECT_EQ(back.name, w.name);
  EXPECT_EQ(back.last_heartbeat_unix_ms, w.last_heartbeat_unix_ms);
  EXPECT_EQ(back.chunks_done, w.chunks_done);
  EXPECT_EQ(back.chunks_failed, w.chunks_failed);
  EXPECT_EQ(back.rollouts_done, w.rollouts_done);
  EXPECT_EQ(back.version, w.version);
  EXPECT_EQ(back.identity, w.identity);
  EXPECT_EQ(back.quarantined, w.quarantined);
  EXPECT_EQ(back.quarantine_reason, w.quarantine_reason);
  EXPECT_EQ(back.quarantined_until_unix_ms, w.quarantined_until_unix_ms);
  EXPECT_EQ(back.consecutive_failures, w.consecutive_failures);
}

TEST(Convert, RolloutProblemRoundTrips) {
  RolloutProblem problem = FullSpec().problem;
  for (ObsNorm obs_norm : {ObsNorm::kNone, ObsNorm::kRunning}) {
    problem.obs_norm = obs_norm;
    const v1::RolloutProblem proto = RolloutProblemToProto(problem);
    // None is the field's default, so a problem without normalization is the
    // message it was before the field existed.
    EXPECT_EQ(proto.obs_norm(), obs_norm == ObsNorm::kNone ? "" : "running");
    absl::StatusOr<RolloutProblem> back = RolloutProblemFromProto(proto);
    ASSERT_TRUE(back.ok()) << back.status();
    ExpectSameProblem(*back, problem);
  }
  v1::RolloutProblem bad = RolloutProblemToProto(problem);
  bad.set_obs_norm("batch");
  absl::StatusOr<RolloutProblem> back = RolloutProblemFromProto(bad);
  ASSERT_FALSE(back.ok());
  EXPECT_EQ(back.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(back.status().message(), HasSubstr("obs_norm"));
}

TEST(Convert, ChunkRequestCarriesTheFrozenNormalizerBitForBit) {
  RolloutProblem problem = FullSpec().problem;
  problem.obs_norm = ObsNorm::kRunning;
  const SearchDistribution dist{Vec({1.0, 2.0, 3.0}), Vec({0.1, 0.2, 0.3})};
  const ObservationNormalizer normalizer =
      ObservationNormalizer::FromSums(SumsOf({{0.1, -3.0}, {0.7, 2.5}, {-0.2, 1e-9}}), 2);
  RolloutBatch chunk{&problem, &dist, Sampling::kIid, SampleKind::kTrain, 3, 0, 4};
  chunk.normalizer = &normalizer;
  const v1::ChunkRequest proto = ChunkRequestToProto(5, "j-5", chunk);
  absl::StatusOr<OwnedRolloutBatch> back = ChunkRequestFromProto(proto);
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_TRUE(back->normalizer.has_value());
  EXPECT_EQ(back->problem.obs_norm, ObsNorm::kRunning);
  for (int i = 0; i < 2; ++i) {
    EXPECT_EQ(std::bit_cast<uint64_t>(back->normalizer->mean()[i]),
              std::bit_cast<uint64_t>(normalizer.mean()[i]));
    EXPECT_EQ(std::bit_cast<uint64_t>(back->normalizer->std()[i]),
              std::bit_cast<uint64_t>(normalizer.std()[i]));
  }
  EXPECT_EQ(back->view().normalizer, &*back->normalizer);
  // Without a normalizer (obs_norm none) the chunk carries none.
  chunk.normalizer = nullptr;
  back = ChunkRequestFromProto(ChunkRequestToProto(5, "j-5", chunk));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_FALSE(back->normalizer.has_value());
  EXPECT_EQ(back->view().normalizer, nullptr);
}

TEST(Convert, AMalformedNormalizerNamesTheFieldAndTheEntry) {
  RolloutProblem problem = FullSpec().problem;
  problem.obs_norm = ObsNorm::kRunning;
  const SearchDistribution dist{Vec({1.0}), Vec({0.1})};
  const ObservationNormalizer identity = ObservationNormalizer::Identity(2);
  RolloutBatch chunk{&problem, &dist, Sampling::kIid, SampleKind::kTrain, 0, 0, 1};
  chunk.normalizer = &identity;
  const v1::ChunkRequest good = ChunkRequestToProto(1, "j-1", chunk);
  const auto message_of = [](const v1::ChunkRequest& proto) {
    absl::StatusOr<OwnedRolloutBatch> back = ChunkRequestFromProto(proto);
    EXPECT_FALSE(back.ok());
    EXPECT_EQ(back.status().code(), absl::StatusCode::kInvalidArgument);
    return std::string(back.status().message());
  };
  v1::ChunkRequest bad = good;
  bad.set_obs_std(1, 0.0);
  EXPECT_EQ(message_of(bad), "obs_std[1]: must be finite and > 0, got 0");
  bad = good;
  bad.set_obs_mean(0, std::numeric_limits<double>::quiet_NaN());
  EXPECT_EQ(message_of(bad), "obs_mean[0]: must be a finite number, got nan");
  bad = good;
  bad.add_obs_std(1.0);
  EXPECT_EQ(message_of(bad), "obs_std: must have as many entries as obs_mean (2), got 3");
}

TEST(Convert, ChunkRequestRoundTrips) {
  const RolloutProblem problem = FullSpec().problem;
  const SearchDistribution dist{Vec({1.0, 2.0, 3.0}), Vec({0.1, 0.2, 0.3})};
  for (SampleKind kind : {SampleKind::kTrain, SampleKind::kTest}) {
    const RolloutBatch chunk{&problem, &dist, Sampling::kSymmetric, kind, 17, 4, 10};
    const v1::ChunkRequest proto = ChunkRequestToProto(42, "j-9", chunk);
    EXPECT_EQ(proto.chunk_id(), 42u);
    absl::StatusOr<OwnedRolloutBatch> back = ChunkRequestFromProto(proto);
    ASSERT_TRUE(back.ok()) << back.status();
    ExpectSameProblem(back->problem, problem);
    ExpectSameDist(back->dist, dist);
    EXPECT_EQ(back->sampling, Sampling::kSymmetric);
    EXPECT_EQ(back->kind, kind);
    EXPECT_EQ(back->iteration, 17);
    EXPECT_EQ(back->begin, 4);
    EXPECT_EQ(back->end, 10);
    EXPECT_EQ(back->job_id, "j-9");
    EXPECT_EQ(back->binding(), (ChunkBinding{"j-9", 17, 4, 10, kind}));
  }
}

TEST(Convert, ChunkRequestWithoutAProblemOrWithAnUnknownKindOrSamplingNamesTheField) {
  const RolloutProblem problem = FullSpec().problem;
  const SearchDistribution dist{Vec({1.0}), Vec({0.1})};
  const RolloutBatch chunk{&problem, &dist, Sampling::kIid, SampleKind::kTrain, 0, 0, 1};
  v1::ChunkRequest proto = ChunkRequestToProto(1, "j-1", chunk);
  proto.mutable_binding()->set_kind(static_cast<v1::SampleKind>(7));
  absl::StatusOr<OwnedRolloutBatch> back = ChunkRequestFromProto(proto);
  ASSERT_FALSE(back.ok());
  EXPECT_THAT(back.status().message(), HasSubstr("kind"));
  proto = ChunkRequestToProto(1, "j-1", chunk);
  proto.set_sampling("sobol");
  back = ChunkRequestFromProto(proto);
  ASSERT_FALSE(back.ok());
  EXPECT_THAT(back.status().message(), HasSubstr("sampling"));
  proto = ChunkRequestToProto(1, "j-1", chunk);
  proto.clear_problem();
  back = ChunkRequestFromProto(proto);
  ASSERT_FALSE(back.ok());
  EXPECT_EQ(back.status().message(), "problem: required");
}

TEST(Convert, ChunkResultsRoundTripWithTheirBindingAndErrors) {
  ChunkAnswer answer;
  answer.chunk_id = 7;
  answer.binding = ChunkBinding{"j-3", 5, 10, 13, SampleKind::kTest};
  answer.results = std::vector<RolloutResult>{{-1.5, 40, {}}, {2.25, 3, {}}, {0.0, 0, {}}};
  absl::StatusOr<ChunkAnswer> back = ChunkResultFromProto(ChunkResultToProto(answer));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->chunk_id, 7u);
  EXPECT_EQ(back->binding, answer.binding);
  ASSERT_TRUE(back->results.ok());
  ASSERT_EQ(back->results->size(), 3u);
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_EQ((*back->results)[i].ret, (*answer.results)[i].ret);
    EXPECT_EQ((*back->results)[i].steps, (*answer.results)[i].steps);
  }
  answer.results = absl::FailedPreconditionError("lq: non-finite reward at step 3");
  back = ChunkResultFromProto(ChunkResultToProto(answer));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->results.status(), answer.results.status());
  v1::ChunkResult bad = ChunkResultToProto(answer);
  bad.set_error_code(99);
  EXPECT_FALSE(ChunkResultFromProto(bad).ok());
}

TEST(Convert, ChunkResultsCarryEachSamplesCountedStatesBitForBit) {
  ChunkAnswer answer;
  answer.chunk_id = 8;
  answer.binding = ChunkBinding{"j-4", 2, 0, 2, SampleKind::kTrain};
  RolloutResult first{-1.5, 2, SumsOf({{0.1, -0.0}, {1e150, 3.0}})};
  RolloutResult second{0.5, 1, SumsOf({{-7.25, 0.3}})};
  answer.results = std::vector<RolloutResult>{first, second};
  const v1::ChunkResult proto = ChunkResultToProto(answer);
  absl::StatusOr<ChunkAnswer> back = ChunkResultFromProto(proto);
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_TRUE(back->results.ok());
  EXPECT_TRUE(SameResults(*back->results, *answer.results));
  EXPECT_TRUE((*back->results)[0].obs.SameAs(first.obs));
  // A sample without counted states is sent without them.
  answer.results = std::vector<RolloutResult>{{1.0, 3, {}}};
  EXPECT_FALSE(ChunkResultToProto(answer).results(0).has_obs());

  const auto message_of = [](const v1::ChunkResult& bad) {
    absl::StatusOr<ChunkAnswer> parsed = ChunkResultFromProto(bad);
    EXPECT_FALSE(parsed.ok());
    EXPECT_EQ(parsed.status().code(), absl::StatusCode::kInvalidArgument);
    return std::string(parsed.status().message());
  };
  v1::ChunkResult bad = proto;
  bad.mutable_results(1)->mutable_obs()->set_sum(0, std::numeric_limits<double>::infinity());
  EXPECT_EQ(message_of(bad), "results[1].obs.sum[0]: must be a finite number, got inf");
  bad = proto;
  bad.mutable_results(0)->mutable_obs()->set_sum_squares(1, -1.0);
  EXPECT_EQ(message_of(bad), "results[0].obs.sum_squares[1]: must be finite and >= 0, got -1");
  bad = proto;
  bad.mutable_results(0)->mutable_obs()->add_sum(1.0);
  EXPECT_EQ(message_of(bad),
            "results[0].obs.sum_squares: must have as many entries as sum (3), got 2");
  bad = proto;
  bad.mutable_results(1)->mutable_obs()->set_count(-2);
  EXPECT_EQ(message_of(bad), "results[1].obs.count: must be >= 0, got -2");
  bad = proto;
  bad.mutable_results(1)->mutable_obs()->set_count(0);
  EXPECT_EQ(message_of(bad), "results[1].obs.sum: must be empty with a count of 0, got 2 entries");
}

// Every field of a descriptor set to a value that differs from its default.
EnvironmentInfo FullDescriptor() {
  EnvironmentInfo e;
  e.name = "pendulum";
  e.version = "2";
  e.description = "swing-up";
  e.params = {{.name = "g",
               .default_value = 9.81,
               .min = 0.0,
               .max = 20.0,
               .min_exclusive = true,
               .max_exclusive = true,
               .doc = "gravity"},
              {.name = "m", .default_value = 1.0, .doc = "mass"}};
  e.defaults = {.horizon = 200,
                .discount = 0.97,
                .features = "rbf",
                .bias = true,
                .default_rbf_centers = {{-1.0, 0.0, 1.0}, {-8.0, 8.0}}};
  e.state_dim = 2;
  e.action_dim = 1;
  e.observation_low = {-3.2, -8.0};
  e.observation_high = {3.2, 8.0};
  e.fingerprint = "p1:0123456789abcdef";
  e.reward_min = -16.5;
  e.reward_max = 0.0;
  return e;
}

void ExpectSameDescriptor(const EnvironmentInfo& a, const EnvironmentInfo& b) {
  EXPECT_EQ(a.name, b.name);
  EXPECT_EQ(a.version, b.version);
  EXPECT_EQ(a.description, b.description);
  ASSERT_EQ(a.params.size(), b.params.size());
  for (size_t i = 0; i < a.params.size(); ++i) {
    EXPECT_EQ(a.params[i].name, b.params[i].name);
    EXPECT_EQ(a.params[i].default_value, b.params[i].default_value);
    EXPECT_EQ(a.params[i].min, b.params[i].min);
    EXPECT_EQ(a.params[i].max, b.params[i].max);
    EXPECT_EQ(a.params[i].min_exclusive, b.params[i].min_exclusive);
    EXPECT_EQ(a.params[i].max_exclusive, b.params[i].max_exclusive);
    EXPECT_EQ(a.params[i].doc, b.params[i].doc);
  }
  EXPECT_EQ(a.defaults.horizon, b.defaults.horizon);
  EXPECT_EQ(a.defaults.discount, b.defaults.discount);
  EXPECT_EQ(a.defaults.features, b.defaults.features);
  EXPECT_EQ(a.defaults.bias, b.defaults.bias);
  EXPECT_EQ(a.defaults.default_rbf_centers, b.defaults.default_rbf_centers);
  EXPECT_EQ(a.state_dim, b.state_dim);
  EXPECT_EQ(a.action_dim, b.action_dim);
  EXPECT_EQ(a.observation_low, b.observation_low);
  EXPECT_EQ(a.observation_high, b.observation_high);
  EXPECT_EQ(a.fingerprint, b.fingerprint);
  EXPECT_EQ(a.reward_min, b.reward_min);
  EXPECT_EQ(a.reward_max, b.reward_max);
}

TEST(Convert, EnvironmentDescriptorAndOfferRoundTrip) {
  const EnvironmentInfo e = FullDescriptor();
  ExpectSameDescriptor(EnvironmentInfoFromProto(EnvironmentInfoToProto(e)), e);
  // Unbounded ranges survive as infinities.
  EXPECT_TRUE(std::isinf(EnvironmentInfoFromProto(EnvironmentInfoToProto(e)).params[1].max));
  const EnvironmentOffer offer{e, {"w-1", "w-2"}, {"a", "b"}, /*identities=*/{}};
  const EnvironmentOffer back = EnvironmentOfferFromProto(EnvironmentOfferToProto(offer));
  ExpectSameDescriptor(back.descriptor, e);
  EXPECT_EQ(back.worker_ids, offer.worker_ids);
  EXPECT_EQ(back.worker_names, offer.worker_names);
}

TEST(Convert, TheRewardRangeIsSentOnlyWhereFiniteAndAbsentIsNoRange) {
  EnvironmentInfo e = FullDescriptor();
  e.reward_min = -std::numeric_limits<double>::infinity();  // half-infinite
  v1::EnvironmentDescriptor p = EnvironmentInfoToProto(e);
  EXPECT_FALSE(p.has_reward_min());
  ASSERT_TRUE(p.has_reward_max());
  EXPECT_EQ(p.reward_max(), 0.0);
  const EnvironmentInfo back = EnvironmentInfoFromProto(p);
  EXPECT_EQ(back.reward_min, -std::numeric_limits<double>::infinity());
  EXPECT_EQ(back.reward_max, 0.0);
  // A descriptor from before the fields (neither set): no range.
  p.clear_reward_max();
  EXPECT_FALSE(EnvironmentInfoFromProto(p).has_reward_range());
}

// Jobs are stored as their v1::JobSpec, bound descriptor included: the range
// survives the bytes, and a job stored before the range loads with none.
TEST(Convert, AStoredJobKeepsItsRewardRangeAndAnOlderOneLoadsWithout) {
  JobSpec spec = FullSpec();  // bound to mountain-car's descriptor
  spec.environment.reward_min = -1.0;
  spec.environment.reward_max = 1.0;
  v1::JobSpec stored;
  ASSERT_TRUE(stored.ParseFromString(JobSpecToProto(spec).SerializeAsString()));
  absl::StatusOr<JobSpec> back = DecodeJobSpec(stored);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->environment.reward_min, -1.0);
  EXPECT_EQ(back->environment.reward_max, 1.0);
  stored.mutable_environment()->clear_reward_min();
  stored.mutable_environment()->clear_reward_max();
  v1::JobSpec older;
  ASSERT_TRUE(older.ParseFromString(stored.SerializeAsString()));
  back = DecodeJobSpec(older);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_FALSE(back->environment.has_reward_range());
  EXPECT_TRUE(ValidateEnvironmentInfo(back->environment).ok());
}

TEST(Convert, WorkerHelloAndQuarantineRoundTrip) {
  const WorkerHello hello{"node-3-1234", 16, "0.1.0", {FullDescriptor()}};
  const WorkerHello back = WorkerHelloFromProto(WorkerHelloToProto(hello));
  EXPECT_EQ(back.name, hello.name);
  EXPECT_EQ(back.threads, hello.threads);
  EXPECT_EQ(back.version, hello.version);
  ASSERT_EQ(back.environments.size(), 1u);
  ExpectSameDescriptor(back.environments[0], hello.environments[0]);
  const QuarantineInfo q{"node-3@10.0.0.3", "3 consecutive failures", 1700000000999};
  const QuarantineInfo q_back = QuarantineInfoFromProto(QuarantineInfoToProto(q));
  EXPECT_EQ(q_back.identity, q.identity);
  EXPECT_EQ(q_back.reason, q.reason);
  EXPECT_EQ(q_back.until_unix_ms, q.until_unix_ms);
}

}  // namespace
}  // namespace rpgpe
