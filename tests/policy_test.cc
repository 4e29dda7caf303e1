// Linear policies and their feature maps: hand-computed RBF features, the
// paper's 12-kernel mountain-car default, bias, theta layout and errors; MLP
// policies: dimension, a plain-loop reference forward pass, the tanh output
// bound, validation and concurrent Act.
#include "common/policy.h"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <memory>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "common/environment.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

// A do-nothing environment with 3-D state and 2-D action, to check the
// row-major layout of theta for action_dim > 1.
class Still : public Environment {
 public:
  int state_dim() const override { return 3; }
  int action_dim() const override { return 2; }
  void Reset(RandomStream&, Eigen::VectorXd* state) override { state->setZero(); }
  StepOutcome Step(const Eigen::VectorXd&, RandomStream&, Eigen::VectorXd*) override { return {}; }
};

void RegisterStill() {
  static const bool registered = [] {
    EnvironmentInfo info;
    info.name = "policy-test-still";
    info.state_dim = 3;
    info.action_dim = 2;
    EnvironmentRegistry::Global().Register(
        info, [](const EnvSpec&) -> absl::StatusOr<std::unique_ptr<Environment>> {
          return std::make_unique<Still>();
        });
    return true;
  }();
  (void)registered;
}

Eigen::VectorXd Features(const PolicySpec& spec, const std::string& env,
                         const Eigen::VectorXd& state) {
  absl::StatusOr<std::unique_ptr<FeatureMap>> phi = MakeFeatureMap(spec, env);
  EXPECT_TRUE(phi.ok()) << phi.status();
  if (!phi.ok()) return {};
  EXPECT_EQ((*phi)->input_dim(), state.size());
  Eigen::VectorXd out((*phi)->output_dim());
  (*phi)->Map(state, &out);
  return out;
}

Eigen::Vector2d CarState(double x, double v) { return Eigen::Vector2d(x, v); }

// The paper's basis: 12 unit-width kernels on {-1.2, -0.35, 0.5} x
// {-1.5, -0.5, 0.5, 1.5}, x-major (kernel 4 * ix + iv). At s = (-0.35, 0.5):
//   k0  c = (-1.2, -1.5): ||s - c||^2 = 0.85^2 + 2^2 = 4.7225 -> exp(-2.36125)
//   k6  c = (-0.35, 0.5): 0                                 -> 1
//   k7  c = (-0.35, 1.5): 1                                 -> exp(-0.5)
//   k9  c = (0.5, -0.5):  0.7225 + 1 = 1.7225               -> exp(-0.86125)
//   k11 c = (0.5, 1.5):   0.7225 + 1 = 1.7225               -> exp(-0.86125)
TEST(RbfFeatures, MountainCarDefaultIsThePapersTwelveKernels) {
  const Eigen::VectorXd phi = Features({}, "mountain-car", CarState(-0.35, 0.5));
  ASSERT_EQ(phi.size(), 12);
  EXPECT_NEAR(phi[0], std::exp(-2.36125), 1e-15);
  EXPECT_NEAR(phi[6], 1.0, 1e-15);
  EXPECT_NEAR(phi[7], std::exp(-0.5), 1e-15);
  EXPECT_NEAR(phi[9], std::exp(-0.86125), 1e-15);
  EXPECT_NEAR(phi[11], std::exp(-0.86125), 1e-15);
  // Every kernel, in x-major order.
  const double xs[] = {-1.2, -0.35, 0.5};
  const double vs[] = {-1.5, -0.5, 0.5, 1.5};
  for (int ix = 0; ix < 3; ++ix) {
    for (int iv = 0; iv < 4; ++iv) {
      const double dx = -0.35 - xs[ix];
      const double dv = 0.5 - vs[iv];
      EXPECT_NEAR(phi[4 * ix + iv], std::exp(-(dx * dx + dv * dv) / 2.0), 1e-15) << ix << " " << iv;
    }
  }
  absl::StatusOr<std::unique_ptr<Policy>> policy = MakePolicy({}, "mountain-car");
  ASSERT_TRUE(policy.ok()) << policy.status();
  EXPECT_EQ((*policy)->num_params(), 12);
  EXPECT_EQ((*policy)->state_dim(), 2);
  EXPECT_EQ((*policy)->action_dim(), 1);
}

// Centres {-1, 0, 1}, width 0.5, s = 0.5: exp(-d^2 / (2 * 0.25)) with
// d = 1.5, 0.5, 0.5 -> exp(-4.5), exp(-0.5), exp(-0.5); then the bias 1.
TEST(RbfFeatures, CustomGridWidthAndBias) {
  PolicySpec spec;
  spec.features = "rbf";
  spec.rbf_centers = {{-1.0, 0.0, 1.0}};
  spec.rbf_width = 0.5;
  spec.bias = true;
  const Eigen::VectorXd phi = Features(spec, "lq", Eigen::VectorXd::Constant(1, 0.5));
  ASSERT_EQ(phi.size(), 4);
  EXPECT_NEAR(phi[0], std::exp(-4.5), 1e-15);
  EXPECT_NEAR(phi[1], std::exp(-0.5), 1e-15);
  EXPECT_NEAR(phi[2], std::exp(-0.5), 1e-15);
  EXPECT_EQ(phi[3], 1.0);
}

TEST(IdentityFeatures, BiasAppendsAConstantOne) {
  PolicySpec spec;
  spec.features = "identity";
  spec.bias = true;
  const Eigen::VectorXd phi = Features(spec, "mountain-car", CarState(-0.5, 0.25));
  ASSERT_EQ(phi.size(), 3);
  EXPECT_EQ(phi, Eigen::Vector3d(-0.5, 0.25, 1.0));
  spec.bias = false;
  EXPECT_EQ(Features(spec, "mountain-car", CarState(-0.5, 0.25)), CarState(-0.5, 0.25));
}

TEST(LinearPolicy, BiasOverridesTheEnvironmentDefault) {
  PolicySpec spec;
  spec.bias = true;
  absl::StatusOr<std::unique_ptr<Policy>> policy = MakePolicy(spec, "mountain-car");
  ASSERT_TRUE(policy.ok()) << policy.status();
  EXPECT_EQ((*policy)->num_params(), 13);
}

// theta[a * feature_dim + f] = W(a, f); a = W phi(s).
TEST(LinearPolicy, ActIsWTimesFeaturesWithRowMajorTheta) {
  RegisterStill();
  for (const char* features : {"identity", "rbf"}) {
    PolicySpec spec;
    spec.features = features;
    spec.bias = true;
    spec.rbf_centers = {{-1.0, 1.0}, {0.0}, {-0.5, 0.0, 0.5}};
    absl::StatusOr<std::unique_ptr<Policy>> policy = MakePolicy(spec, "policy-test-still");
    ASSERT_TRUE(policy.ok()) << policy.status();
    const Eigen::Vector3d s(0.3, -0.2, 0.7);
    const Eigen::VectorXd phi = Features(spec, "policy-test-still", s);
    const int f = static_cast<int>(phi.size());
    EXPECT_EQ(f, std::string(features) == "identity" ? 4 : 7);
    ASSERT_EQ((*policy)->num_params(), 2 * f);

    Eigen::VectorXd theta(2 * f);
    for (int i = 0; i < theta.size(); ++i) theta[i] = 0.1 * i - 0.5;
    Eigen::VectorXd a(2);
    (*policy)->Act(theta, s, &a);
    EXPECT_NEAR(a[0], theta.head(f).dot(phi), 1e-14) << features;
    EXPECT_NEAR(a[1], theta.tail(f).dot(phi), 1e-14) << features;
  }
}

absl::Status PolicyStatus(const PolicySpec& spec, const std::string& env = "mountain-car") {
  return MakePolicy(spec, env).status();
}

TEST(MakePolicy, RejectsBadSpecsNamingTheField) {
  PolicySpec spec;
  spec.kind = "conv";
  absl::Status status = PolicyStatus(spec);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(), "policy.kind: unknown 'conv'; accepted: linear, mlp");

  spec = {};
  spec.features = "poly";
  status = PolicyStatus(spec);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(), "policy.features: unknown 'poly'; accepted: identity, rbf");

  spec = {};
  spec.rbf_centers = {{0.0, 1.0}};
  status = PolicyStatus(spec);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(),
            "policy.rbf_centers: need one list of centres per state dimension (2), got 1");

  spec.rbf_centers = {{0.0, 1.0}, {}};
  EXPECT_EQ(PolicyStatus(spec).message(), "policy.rbf_centers[1]: must not be empty");

  spec.rbf_centers = {{0.0, NAN}, {1.0}};
  EXPECT_EQ(PolicyStatus(spec).message(),
            "policy.rbf_centers[0][1]: must be a finite number, got nan");

  spec = {};
  spec.rbf_width = 0.0;
  status = PolicyStatus(spec);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(), "policy.rbf_width: must be finite and > 0, got 0");

  // lq has no default grid.
  spec = {};
  spec.features = "rbf";
  EXPECT_THAT(PolicyStatus(spec, "lq").message(), HasSubstr("policy.rbf_centers: "));

  // Grids whose product overflows are rejected, not allocated.
  spec = {};
  spec.rbf_centers = {std::vector<double>(100000, 0.0), std::vector<double>(100000, 0.0)};
  EXPECT_THAT(PolicyStatus(spec).message(), HasSubstr("policy.rbf_centers: the grid must have"));

  status = PolicyStatus({}, "nowhere");
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("env.name: unknown 'nowhere'"));
}

// ---------------------------------------------------------------- MLP

PolicySpec MlpSpec(std::vector<int> hidden, double output_tanh_scale = 0.0) {
  PolicySpec spec;
  spec.kind = "mlp";
  spec.hidden = std::move(hidden);
  spec.output_tanh_scale = output_tanh_scale;
  return spec;
}

std::unique_ptr<Policy> Make(const PolicySpec& spec, const std::string& env) {
  absl::StatusOr<std::unique_ptr<Policy>> policy = MakePolicy(spec, env);
  EXPECT_TRUE(policy.ok()) << policy.status();
  return policy.ok() ? *std::move(policy) : nullptr;
}

Eigen::VectorXd RandomVector(int n, double stddev, unsigned seed) {
  std::mt19937_64 gen(seed);
  std::normal_distribution<double> normal(0.0, stddev);
  Eigen::VectorXd v(n);
  for (int i = 0; i < n; ++i) v[i] = normal(gen);
  return v;
}

// The MLP of policy.h written out with plain loops: `widths` are n_1, ...,
// n_{L+1} (hidden layers, then the action), x the features phi(s).
std::vector<double> ReferenceMlp(const Eigen::VectorXd& theta, const Eigen::VectorXd& phi,
                                 const std::vector<int>& widths, double output_tanh_scale) {
  std::vector<double> x(phi.data(), phi.data() + phi.size());
  size_t offset = 0;
  for (size_t l = 0; l < widths.size(); ++l) {
    const size_t in = x.size();
    const size_t out = static_cast<size_t>(widths[l]);
    const bool last = l + 1 == widths.size();
    std::vector<double> y(out);
    for (size_t i = 0; i < out; ++i) {
      double z = theta[static_cast<Eigen::Index>(offset + out * in + i)];  // b_l(i)
      for (size_t j = 0; j < in; ++j) {
        z += theta[static_cast<Eigen::Index>(offset + i * in + j)] * x[j];  // W_l(i, j)
      }
      if (!last) {
        y[i] = std::tanh(z);
      } else {
        y[i] = output_tanh_scale > 0.0 ? output_tanh_scale * std::tanh(z) : z;
      }
    }
    offset += out * in + out;
    x = std::move(y);
  }
  EXPECT_EQ(offset, static_cast<size_t>(theta.size()));
  return x;
}

TEST(MlpPolicy, DimensionIsTheSumOverLayersOfInTimesOutPlusOut) {
  RegisterStill();
  // lq: 1 identity feature, no bias; 1 -> 4 -> 1.
  EXPECT_EQ(Make(MlpSpec({4}), "lq")->num_params(), (1 * 4 + 4) + (4 * 1 + 1));
  // Still with the bias feature: 4 -> 5 -> 4 -> 2.
  PolicySpec spec = MlpSpec({5, 4});
  spec.bias = true;
  std::unique_ptr<Policy> still = Make(spec, "policy-test-still");
  EXPECT_EQ(still->num_params(), (4 * 5 + 5) + (5 * 4 + 4) + (4 * 2 + 2));
  EXPECT_EQ(still->state_dim(), 3);
  EXPECT_EQ(still->action_dim(), 2);
  // The MLP's input is the environment's default feature map: mountain-car's
  // 12 RBF kernels, 12 -> 1000 -> 1000 -> 1 (the header's example).
  std::unique_ptr<Policy> big = Make(MlpSpec({1000, 1000}), "mountain-car");
  EXPECT_EQ(big->num_params(), 1'015'001);
  absl::StatusOr<std::unique_ptr<FeatureMap>> phi = MakeFeatureMap(MlpSpec({8}), "mountain-car");
  ASSERT_TRUE(phi.ok()) << phi.status();
  EXPECT_EQ((*phi)->output_dim(), 12);
}

TEST(MlpPolicy, ActEqualsAPlainLoopForwardPass) {
  RegisterStill();
  for (const char* features : {"identity", "rbf"}) {
    for (double scale : {0.0, 1.5}) {
      SCOPED_TRACE(std::string(features) + " scale " + std::to_string(scale));
      PolicySpec spec = MlpSpec({7, 5}, scale);
      spec.features = features;
      spec.bias = true;
      spec.rbf_centers = {{-1.0, 1.0}, {0.0}, {-0.5, 0.0, 0.5}};
      std::unique_ptr<Policy> policy = Make(spec, "policy-test-still");
      ASSERT_NE(policy, nullptr);
      const int f = std::string(features) == "identity" ? 4 : 7;
      ASSERT_EQ(policy->num_params(), (f * 7 + 7) + (7 * 5 + 5) + (5 * 2 + 2));
      for (unsigned trial = 0; trial < 5; ++trial) {
        const Eigen::VectorXd theta = RandomVector(policy->num_params(), 0.7, 100 + trial);
        const Eigen::VectorXd s = RandomVector(3, 1.0, 200 + trial);
        Eigen::VectorXd a(2);
        policy->Act(theta, s, &a);
        const std::vector<double> want =
            ReferenceMlp(theta, Features(spec, "policy-test-still", s), {7, 5, 2}, scale);
        EXPECT_NEAR(a[0], want[0], 1e-12);
        EXPECT_NEAR(a[1], want[1], 1e-12);
      }
    }
  }
}

TEST(MlpPolicy, ZeroThetaGivesZeroAction) {
  for (double scale : {0.0, 2.0}) {
    std::unique_ptr<Policy> policy = Make(MlpSpec({16, 8}, scale), "mountain-car");
    Eigen::VectorXd a = Eigen::VectorXd::Constant(1, 7.0);
    policy->Act(Eigen::VectorXd::Zero(policy->num_params()), CarState(-0.5, 0.1), &a);
    EXPECT_EQ(a[0], 0.0) << scale;
  }
}

TEST(MlpPolicy, TanhOutputScaleBoundsTheAction) {
  // Large weights saturate the output: |a| <= scale, and close to it.
  const double scale = 0.75;
  std::unique_ptr<Policy> bounded = Make(MlpSpec({8}, scale), "lq");
  std::unique_ptr<Policy> linear = Make(MlpSpec({8}), "lq");
  double largest = 0.0;
  for (unsigned trial = 0; trial < 50; ++trial) {
    const Eigen::VectorXd theta = RandomVector(bounded->num_params(), 20.0, trial);
    const Eigen::VectorXd s = RandomVector(1, 2.0, 1000 + trial);
    Eigen::VectorXd a(1), z(1);
    bounded->Act(theta, s, &a);
    linear->Act(theta, s, &z);
    EXPECT_LE(std::abs(a[0]), scale);
    EXPECT_NEAR(a[0], scale * std::tanh(z[0]), 1e-15);
    largest = std::max(largest, std::abs(a[0]));
  }
  EXPECT_GT(largest, 0.99 * scale);
}

TEST(MlpPolicy, RejectsBadSpecsNamingTheField) {
  const auto message = [](const PolicySpec& spec, const std::string& env = "mountain-car") {
    absl::Status status = PolicyStatus(spec, env);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
    return std::string(status.message());
  };
  EXPECT_EQ(message(MlpSpec({})),
            "policy.hidden: policy.kind 'mlp' needs 1 to 16 layer widths, got 0");
  EXPECT_EQ(message(MlpSpec(std::vector<int>(17, 2))),
            "policy.hidden: policy.kind 'mlp' needs 1 to 16 layer widths, got 17");
  EXPECT_TRUE(PolicyStatus(MlpSpec(std::vector<int>(16, 2))).ok());
  EXPECT_EQ(message(MlpSpec({4, 0})), "policy.hidden[1]: must be in [1, 65536], got 0");
  EXPECT_EQ(message(MlpSpec({-3})), "policy.hidden[0]: must be in [1, 65536], got -3");
  EXPECT_EQ(message(MlpSpec({65537})), "policy.hidden[0]: must be in [1, 65536], got 65537");
  EXPECT_TRUE(PolicyStatus(MlpSpec({65536})).ok());  // 12 * 65536 + ... < 1e7
  // 12 -> 4000 -> 4000 -> 1: 52000 + 16004000 + 4001 parameters.
  EXPECT_EQ(message(MlpSpec({4000, 4000})),
            "policy.hidden: the MLP must have at most 10000000 parameters, got 16060001 "
            "(feature_dim 12, hidden 4000,4000, outputs 1)");
  EXPECT_EQ(message(MlpSpec({8}, -1.0)),
            "policy.output_tanh_scale: must be finite and >= 0 (0: linear output), got -1");
  EXPECT_EQ(message(MlpSpec({8}, INFINITY)),
            "policy.output_tanh_scale: must be finite and >= 0 (0: linear output), got inf");
  PolicySpec spec = MlpSpec({8});
  spec.features = "poly";
  EXPECT_EQ(message(spec), "policy.features: unknown 'poly'; accepted: identity, rbf");

  // The MLP's fields are rejected for a linear policy rather than ignored.
  spec = {};
  spec.hidden = {8, 8};
  EXPECT_EQ(message(spec),
            "policy.hidden: only for policy.kind 'mlp', got 2 widths with kind 'linear'");
  spec = {};
  spec.output_tanh_scale = 2.0;
  EXPECT_EQ(message(spec),
            "policy.output_tanh_scale: only for policy.kind 'mlp', got 2 with kind 'linear'");
  // MakeFeatureMap validates the same way.
  EXPECT_EQ(MakeFeatureMap(MlpSpec({0}), "lq").status().message(),
            "policy.hidden[0]: must be in [1, 65536], got 0");
}

// Act is const and uses per-thread scratch: two threads running two
// policies of different sizes interleaved on one shared pair of policies
// give bit-for-bit the sequential results.
TEST(MlpPolicy, ConcurrentActMatchesSequential) {
  RegisterStill();
  PolicySpec wide_spec = MlpSpec({64, 32}, 1.0);
  wide_spec.bias = true;
  const std::unique_ptr<Policy> wide = Make(wide_spec, "policy-test-still");
  const std::unique_ptr<Policy> narrow = Make(MlpSpec({3}), "policy-test-still");
  const Eigen::VectorXd theta_wide = RandomVector(wide->num_params(), 0.3, 1);
  const Eigen::VectorXd theta_narrow = RandomVector(narrow->num_params(), 0.3, 2);
  constexpr int kStates = 500;
  std::vector<Eigen::VectorXd> states;
  for (int i = 0; i < kStates; ++i) states.push_back(RandomVector(3, 1.0, 10 + i));

  // Row i: wide's action then narrow's, for state i.
  using Actions = std::vector<Eigen::Vector4d>;
  const auto run = [&](bool reverse) {
    Actions actions(kStates);
    Eigen::VectorXd a(2);
    for (int k = 0; k < kStates; ++k) {
      const int i = reverse ? kStates - 1 - k : k;
      wide->Act(theta_wide, states[i], &a);
      actions[i].head(2) = a;
      narrow->Act(theta_narrow, states[i], &a);
      actions[i].tail(2) = a;
    }
    return actions;
  };
  const Actions sequential = run(false);
  Actions first, second;
  std::thread t1([&] { first = run(false); });
  std::thread t2([&] { second = run(true); });
  t1.join();
  t2.join();
  for (int i = 0; i < kStates; ++i) {
    EXPECT_EQ(first[i], sequential[i]) << i;
    EXPECT_EQ(second[i], sequential[i]) << i;
  }
}

}  // namespace
}  // namespace rpgpe
