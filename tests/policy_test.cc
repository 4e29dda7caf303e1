// Linear policies and their feature maps: hand-computed RBF features, the
// paper's 12-kernel mountain-car default, bias, theta layout and errors.
#include "common/policy.h"

#include <Eigen/Core>
#include <cmath>
#include <memory>
#include <string>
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
  spec.kind = "mlp";
  absl::Status status = PolicyStatus(spec);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(), "policy.kind: unknown 'mlp'; accepted: linear");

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

}  // namespace
}  // namespace rpgpe
