// Specification of the field's PGPE configuration (issue 17;
// docs/estimators-field.md): the symmetric-difference estimator (SyS-PGPE),
// centered-rank fitness shaping, the ClipUp step rule, and their job-spec,
// wire and checkpoint plumbing.
//
// Tolerances: exact equality where the arithmetic is exact (dyadic inputs,
// the shift that makes equal returns give 0, hand-worked ClipUp vectors);
// Higham's gamma_k bounds on absolute-value majorants for sums (as in
// estimator_test.cc); 5 standard errors estimated from the batches for the
// Monte Carlo checks, each with a power check that the tolerance resolves the
// effect being tested.
#include <Eigen/Eigenvalues>
#include <cmath>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "common/estimator.h"
#include "common/job_spec.h"
#include "common/names.h"
#include "common/noise_source.h"
#include "common/optimizer.h"
#include "common/thread_pool.h"
#include "common/trainer.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "proto/convert.h"
#include "tests/support/gauss_hermite.h"
#include "tests/support/numerics.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::Dist;
using ::rpgpe::testing::Gamma;
using ::rpgpe::testing::kU;

using ::testing::HasSubstr;

// Antithetic noise given by its even rows: z_{2m} = plus.row(m), z_{2m+1} =
// -plus.row(m) (what symmetric sampling yields, for hand-made batches).
class PairNoise : public NoiseSource {
 public:
  explicit PairNoise(RowMatrix plus) : plus_(std::move(plus)) {}
  int samples() const override { return 2 * static_cast<int>(plus_.rows()); }
  int dim() const override { return static_cast<int>(plus_.cols()); }
  void Fill(int n, int begin, int count, double* z) const override {
    const double sign = n % 2 == 0 ? 1.0 : -1.0;
    for (int j = 0; j < count; ++j) z[j] = sign * plus_(n / 2, begin + j);
  }
  bool always_finite() const override { return false; }
  bool antithetic() const override { return true; }

 private:
  RowMatrix plus_;
};

EstimatorOptions SysOptions() { return OptionsFor(Method::kSysPgpe, VarianceGradient::kPaper, 0); }

// R = c - sum_i a_i (theta_i - m_i)^2 (d = 2):
//   dJ/d eta_i = -2 a_i (eta_i - m_i),  dJ/d tau_i = -2 a_i tau_i.
struct Quadratic {
  double c = 3.0;
  Eigen::Vector2d a{0.5, 0.25}, m{1.0, -2.0};
  double operator()(const Eigen::VectorXd& theta) const {
    double r = c;
    for (int i = 0; i < 2; ++i) r -= a[i] * (theta[i] - m[i]) * (theta[i] - m[i]);
    return r;
  }
  // The same on absolute values (a majorant of |R| and of its rounding).
  double Abs(const Eigen::VectorXd& theta) const {
    double r = std::abs(c);
    for (int i = 0; i < 2; ++i)
      r += a[i] * (std::abs(theta[i]) + std::abs(m[i])) * (std::abs(theta[i]) + std::abs(m[i]));
    return r;
  }
  Eigen::VectorXd GradJ(const SearchDistribution& dist) const {
    Eigen::VectorXd g(4);
    for (int i = 0; i < 2; ++i) {
      g[i] = -2.0 * a[i] * (dist.eta[i] - m[i]);
      g[2 + i] = -2.0 * a[i] * dist.tau[i];
    }
    return g;
  }
};

SearchDistribution QuadraticDist() {
  return Dist(Eigen::Vector2d(-0.5, 0.0), Eigen::Vector2d(1.0, 2.0));
}

// The symmetrised Gauss-Hermite rule (tests/support/gauss_hermite.h): pairing
// every node with its mirror stays on the rule.
using quadrature::Rule1d;
Rule1d GaussHermite(int n) { return quadrature::SymmetricGaussHermite(n); }

// ---------------------------------------------------------------- SyS-PGPE

// With the tensor Gauss-Hermite nodes x_q as the + members (pair weight w_q,
// each member w_q / 2), every pair average is an exact expectation (degree
// <= 5 in each x_k; 8 nodes are exact to 15), so
//   E_W[(R+ - R-) / 2 z / tau] = E[R g_eta] = dJ/d eta,
//   E_W[((R+ + R-) / 2 - b) (z^2 - 1) / tau] = dJ/d tau - b E[g_tau] = dJ/d tau
// for the constant b (the population mean) and the closed form must come
// out up to rounding: gamma_{Q + 16} (a recursive sum over Q pairs plus the
// per-term operations, the shift and the quadrature's own node rounding,
// which we count as 8 more) times the majorant sum_q W_q (|R+| + |R-| +
// 2 |R_min| + |b|) |g|.
TEST(SysPgpe, AtQuadratureNodesEqualsTheClosedFormGradientOfJ) {
  const SearchDistribution dist = QuadraticDist();
  const Quadratic quadratic;
  const Rule1d rule = GaussHermite(8);
  const int n1 = 8, q = n1 * n1;
  RowMatrix plus(q, 2);
  Eigen::VectorXd weights(2 * q), returns(2 * q);
  for (int i = 0; i < q; ++i) {
    const int j0 = i % n1, j1 = i / n1;
    plus(i, 0) = rule.x[j0];
    plus(i, 1) = rule.x[j1];
    const double w = rule.w[j0] * rule.w[j1];
    weights[2 * i] = weights[2 * i + 1] = 0.5 * w;
    const Eigen::Vector2d z = plus.row(i).transpose();
    returns[2 * i] = quadratic(dist.eta + dist.tau.cwiseProduct(z));
    returns[2 * i + 1] = quadratic(dist.eta - dist.tau.cwiseProduct(z));
  }
  weights /= weights.sum();
  const PairNoise noise(plus);
  const absl::StatusOr<GradientEstimate> estimate =
      EstimateGradient(dist, noise, returns, SysOptions(), weights);
  ASSERT_TRUE(estimate.ok()) << estimate.status();
  const double r_min = returns.minCoeff();
  Eigen::VectorXd majorant = Eigen::VectorXd::Zero(4);
  for (int i = 0; i < q; ++i) {
    const Eigen::Vector2d z = plus.row(i).transpose();
    const double scale = quadratic.Abs(dist.eta + dist.tau.cwiseProduct(z)) +
                         quadratic.Abs(dist.eta - dist.tau.cwiseProduct(z)) + 2 * std::abs(r_min) +
                         std::abs(estimate->baseline);
    for (int k = 0; k < 2; ++k) {
      majorant[k] += 2 * weights[2 * i] * scale * std::abs(z[k]) / dist.tau[k];
      majorant[2 + k] += 2 * weights[2 * i] * scale * (z[k] * z[k] + 1.0) / dist.tau[k];
    }
  }
  const Eigen::VectorXd expected = quadratic.GradJ(dist);  // (1.5, -1, -1, -1)
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(estimate->grad_j[i], expected[i], Gamma(q + 16) * majorant[i]) << "component " << i;
  }
  EXPECT_EQ(estimate->direction, estimate->grad_j);
  EXPECT_EQ(estimate->grad_v, Eigen::VectorXd::Zero(4));
  // b = E_W[(R+ + R-) / 2] = J(rho) = c - sum a ((eta - m)^2 + tau^2) = -0.625.
  EXPECT_NEAR(estimate->baseline, -0.625, Gamma(q + 16) * (majorant.sum()));
}

// Monte Carlo over the trainer's own stream (CounterNoise, symmetric): the
// eta part is unbiased; the tau part, with b the batch mean of the same M
// pairs, has E = (1 - 1/M) dJ/d tau exactly (docs/estimators-field.md: the
// pair's own mean is in b). M = 5 pairs so that the 20% shrinkage is
// resolved (power check), 20000 batches, 5 SE.
TEST(SysPgpe, EtaPartIsUnbiasedAndTauPartShrinksByExactlyOneMinusOneOverM) {
  const SearchDistribution dist = QuadraticDist();
  const Quadratic quadratic;
  const int pairs = 5, n = 2 * pairs, batches = 20000;
  Eigen::VectorXd sum = Eigen::VectorXd::Zero(4), sum2 = Eigen::VectorXd::Zero(4);
  for (int b = 0; b < batches; ++b) {
    const RowMatrix thetas = SampleThetas(dist, 777, b, n, Sampling::kSymmetric);
    Eigen::VectorXd returns(n);
    for (int i = 0; i < n; ++i) returns[i] = quadratic(thetas.row(i).transpose());
    const CounterNoise noise(777, b, n, 2, Sampling::kSymmetric);
    const absl::StatusOr<GradientEstimate> e = EstimateGradient(dist, noise, returns, SysOptions());
    ASSERT_TRUE(e.ok()) << e.status();
    sum += e->grad_j;
    sum2 += e->grad_j.cwiseAbs2();
  }
  const Eigen::VectorXd mean = sum / batches;
  const Eigen::VectorXd se =
      ((sum2 - batches * mean.cwiseAbs2()) / (batches - 1.0) / static_cast<double>(batches))
          .cwiseSqrt();
  Eigen::VectorXd expected = quadratic.GradJ(dist);
  expected.tail(2) *= 1.0 - 1.0 / pairs;
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(mean[i], expected[i], 5.0 * se[i]) << "component " << i;
  }
  for (int i = 2; i < 4; ++i) {
    // Power: the unshrunk dJ/d tau is more than 5 SE away.
    EXPECT_LT(5.0 * se[i], std::abs(expected[i]) / (pairs - 1.0)) << "component " << i;
  }
}

// The definition, term by term, on a random batch (d = 3, M = 4), against a
// naive implementation in long double: within gamma_{M + 12} of the majorant.
// V-hat is the trace of the per-pair terms' sample covariance.
TEST(SysPgpe, MatchesANaiveImplementationOfItsDefinition) {
  const int d = 3, pairs = 4;
  const SearchDistribution dist =
      Dist(Eigen::Vector3d(0.3, -1.0, 2.0), Eigen::Vector3d(0.5, 1.5, 0.25));
  RowMatrix plus(pairs, d);
  plus << 0.1, -1.2, 0.7, 1.9, 0.4, -0.3, -0.6, 2.2, 1.1, 0.05, -0.8, -1.7;
  Eigen::VectorXd returns(2 * pairs);
  returns << 1.0, -2.5, 3.25, 0.5, -1.0, 4.0, 2.0, 2.0;
  const absl::StatusOr<GradientEstimate> e =
      EstimateGradient(dist, PairNoise(plus), returns, SysOptions());
  ASSERT_TRUE(e.ok()) << e.status();
  long double b = 0;
  for (int i = 0; i < 2 * pairs; ++i) b += returns[i];
  b /= 2 * pairs;
  EXPECT_NEAR(e->baseline, static_cast<double>(b), Gamma(2 * pairs + 4) * 4.0);
  std::vector<long double> mean(2 * d, 0), second(2 * d, 0);
  std::vector<double> majorant(2 * d, 0);
  for (int m = 0; m < pairs; ++m) {
    const long double dm = (returns[2 * m] - static_cast<long double>(returns[2 * m + 1])) / 2;
    const long double am = (returns[2 * m] + static_cast<long double>(returns[2 * m + 1])) / 2 - b;
    for (int k = 0; k < d; ++k) {
      const long double z = plus(m, k);
      const long double xe = dm * z / dist.tau[k];
      const long double xt = am * (z * z - 1) / dist.tau[k];
      mean[k] += xe / pairs;
      mean[d + k] += xt / pairs;
      second[k] += xe * xe / pairs;
      second[d + k] += xt * xt / pairs;
      const double abs_r = std::abs(returns[2 * m]) + std::abs(returns[2 * m + 1]) + 2 * 2.5 + 4.0;
      majorant[k] += abs_r * std::abs(plus(m, k)) / dist.tau[k] / pairs;
      majorant[d + k] += abs_r * (plus(m, k) * plus(m, k) + 1) / dist.tau[k] / pairs;
    }
  }
  long double v = 0;
  double v_majorant = 0;
  for (int i = 0; i < 2 * d; ++i) {
    EXPECT_NEAR(e->grad_j[i], static_cast<double>(mean[i]), Gamma(pairs + 12) * majorant[i])
        << "component " << i;
    v += second[i] - mean[i] * mean[i];
    v_majorant += 2 * majorant[i] * majorant[i] * pairs;
  }
  EXPECT_NEAR(e->v_hat, static_cast<double>(v), Gamma(pairs + 2 * d + 16) * v_majorant);
}

// With equal returns the shift makes every d_m and a_m exactly 0.
TEST(SysPgpe, EqualReturnsGiveExactlyZeroGradients) {
  const SearchDistribution dist = Dist(Eigen::Vector2d(0.1, 0.2), Eigen::Vector2d(0.3, 0.7));
  RowMatrix plus(3, 2);
  plus << 0.3, -1.1, 1.7, 0.2, -0.9, 0.4;
  const absl::StatusOr<GradientEstimate> e =
      EstimateGradient(dist, PairNoise(plus), Eigen::VectorXd::Constant(6, 0.1), SysOptions());
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->grad_j, Eigen::VectorXd::Zero(4));
  EXPECT_EQ(e->v_hat, 0.0);
  EXPECT_EQ(e->baseline, 0.1);
}

// The fast path (column chunks over the pool, only even rows regenerated)
// gives the same bits for any number of threads and a reused workspace, at
// a d that spans many chunks and groups; and it equals a plain Eigen
// evaluation of the definition over SampleThetas' rows within gamma bounds.
TEST(SysPgpe, LargeDimensionIsThreadInvariantAndMatchesTheSimplePath) {
  const int d = 20000, n = 6;
  const SearchDistribution dist =
      Dist(Eigen::VectorXd::LinSpaced(d, -1.0, 1.0), Eigen::VectorXd::LinSpaced(d, 0.5, 2.0));
  Eigen::VectorXd returns(n);
  returns << 3.0, -1.0, 0.5, 2.5, -4.0, 1.0;
  const CounterNoise noise(42, 7, n, d, Sampling::kSymmetric);
  const absl::StatusOr<GradientEstimate> one = EstimateGradient(dist, noise, returns, SysOptions());
  ASSERT_TRUE(one.ok()) << one.status();
  ThreadPool pool(3);
  EstimatorWorkspace workspace;
  for (int repeat = 0; repeat < 2; ++repeat) {
    const absl::StatusOr<GradientEstimate> many =
        EstimateGradient(dist, noise, returns, SysOptions(), std::nullopt, &pool, &workspace);
    ASSERT_TRUE(many.ok()) << many.status();
    EXPECT_EQ(many->grad_j, one->grad_j);
    EXPECT_EQ(many->v_hat, one->v_hat);
    EXPECT_EQ(many->baseline, one->baseline);
  }
  // The simple path: each even sample's z drawn whole by SampleNoise.
  const double b = returns.mean();
  Eigen::VectorXd expected = Eigen::VectorXd::Zero(2 * d);
  Eigen::VectorXd majorant = Eigen::VectorXd::Zero(2 * d);
  for (int m = 0; m < n / 2; ++m) {
    Eigen::VectorXd z(d);
    SampleNoise(42, 7, 2 * m, Sampling::kSymmetric, StreamId::kParameterNoise, z);
    const double dm = 0.5 * (returns[2 * m] - returns[2 * m + 1]);
    const double am = 0.5 * (returns[2 * m] + returns[2 * m + 1]) - b;
    const Eigen::ArrayXd ge = z.array() / dist.tau.array();
    const Eigen::ArrayXd gt = (z.array().square() - 1.0) / dist.tau.array();
    expected.head(d).array() += dm * ge / (n / 2);
    expected.tail(d).array() += am * gt / (n / 2);
    const double abs_r = 2 * (std::abs(returns[2 * m]) + std::abs(returns[2 * m + 1])) + 8.0;
    majorant.head(d).array() += abs_r * ge.abs() / (n / 2);
    majorant.tail(d).array() += abs_r * (z.array().square() + 1.0) / dist.tau.array() / (n / 2);
  }
  for (int i = 0; i < 2 * d; ++i) {
    ASSERT_NEAR(one->grad_j[i], expected[i], Gamma(2 * n + 16) * majorant[i]) << "component " << i;
  }
}

TEST(SysPgpe, RejectsOddBatchesNonAntitheticNoiseAndOtherOptions) {
  const SearchDistribution dist = Dist(Eigen::Vector2d(0, 0), Eigen::Vector2d(1, 1));
  RowMatrix thetas(4, 2);
  thetas << 1, 2, -1, -2, 0.5, 0.25, -0.5, -0.25;
  // A matrix of thetas does not promise antithetic pairs.
  absl::StatusOr<GradientEstimate> e =
      EstimateGradient(dist, thetas, Eigen::VectorXd::Ones(4), SysOptions());
  ASSERT_FALSE(e.ok());
  EXPECT_EQ(e.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(e.status().message(), HasSubstr("sampling"));
  // Iid counter noise neither.
  e = EstimateGradient(dist, CounterNoise(1, 0, 4, 2, Sampling::kIid), Eigen::VectorXd::Ones(4),
                       SysOptions());
  ASSERT_FALSE(e.ok());
  EXPECT_THAT(e.status().message(), HasSubstr("antithetic"));
  // An odd batch.
  e = EstimateGradient(dist, CounterNoise(1, 0, 3, 2, Sampling::kSymmetric),
                       Eigen::VectorXd::Ones(3), SysOptions());
  ASSERT_FALSE(e.ok());
  EXPECT_THAT(e.status().message(), HasSubstr("samples"));
  // Its own baseline, no regularizer.
  EstimatorOptions options = SysOptions();
  options.regularize = true;
  e = EstimateGradient(dist, CounterNoise(1, 0, 4, 2, Sampling::kSymmetric),
                       Eigen::VectorXd::Ones(4), options);
  ASSERT_FALSE(e.ok());
  EXPECT_THAT(e.status().message(), HasSubstr("method"));
}

TEST(SysPgpe, NamesAndOptions) {
  EXPECT_EQ(MethodName(Method::kSysPgpe), "sys-pgpe");
  EXPECT_EQ(*ParseMethod("sys-pgpe"), Method::kSysPgpe);
  EXPECT_THAT(ParseMethod("sys").status().message(),
              HasSubstr("accepted: pgpe, pgpe-ob, r-pgpe, r-pgpe-ob, sys-pgpe"));
  const EstimatorOptions options = SysOptions();
  EXPECT_TRUE(options.symmetric_difference);
  EXPECT_FALSE(options.subtract_baseline);
  EXPECT_FALSE(options.regularize);
  EXPECT_FALSE(OptionsFor(Method::kRPgpeOb, VarianceGradient::kPaper, 1e-3).symmetric_difference);
}

// ---------------------------------------------------------------- fitness shaping

Eigen::VectorXd Vec(std::initializer_list<double> values) {
  Eigen::VectorXd v(values.size());
  int i = 0;
  for (double x : values) v[i++] = x;
  return v;
}

TEST(CenteredRanks, MapsRanksToRankOverNMinusOneMinusAHalf) {
  // Ranks 2, 0, 1, 3: values 2/3 - 1/2, -1/2, 1/3 - 1/2, 1/2.
  const Eigen::VectorXd shaped =
      ShapeReturns(FitnessShaping::kCenteredRanks, Vec({3.0, -7.0, 1.0, 100.0}));
  EXPECT_EQ(shaped, Vec({2.0 / 3.0 - 0.5, -0.5, 1.0 / 3.0 - 0.5, 0.5}));
  EXPECT_EQ(ShapeReturns(FitnessShaping::kCenteredRanks, Vec({5.0, -5.0})), Vec({0.5, -0.5}));
  // Five samples: exact quarters.
  EXPECT_EQ(ShapeReturns(FitnessShaping::kCenteredRanks, Vec({0.1, 0.5, 0.3, 0.2, 0.4})),
            Vec({-0.5, 0.5, 0.0, -0.25, 0.25}));
}

TEST(CenteredRanks, BreaksTiesBySampleIndex) {
  // Three equal returns get ranks 1, 2, 3 in index order; the smaller one 0.
  EXPECT_EQ(ShapeReturns(FitnessShaping::kCenteredRanks, Vec({5.0, 5.0, 1.0, 5.0, 9.0})),
            Vec({-0.25, 0.0, -0.5, 0.25, 0.5}));
  // All equal: the ranks are the indices.
  EXPECT_EQ(ShapeReturns(FitnessShaping::kCenteredRanks, Vec({2.0, 2.0, 2.0})),
            Vec({-0.5, 0.0, 0.5}));
  // -0 and +0 compare equal: a tie too.
  EXPECT_EQ(ShapeReturns(FitnessShaping::kCenteredRanks, Vec({0.0, -0.0})), Vec({-0.5, 0.5}));
}

TEST(CenteredRanks, OneSampleIsZeroAndNoneIsTheIdentity) {
  EXPECT_EQ(ShapeReturns(FitnessShaping::kCenteredRanks, Vec({42.0})), Vec({0.0}));
  EXPECT_EQ(ShapeReturns(FitnessShaping::kCenteredRanks, Eigen::VectorXd()).size(), 0);
  const Eigen::VectorXd r = Vec({3.5, -1e300, 0.25});
  EXPECT_EQ(ShapeReturns(FitnessShaping::kNone, r), r);
}

TEST(CenteredRanks, DependsOnlyOnTheOrderAndIsDeterministic) {
  Eigen::VectorXd r(64);
  for (int i = 0; i < 64; ++i) r[i] = std::sin(1.0 + 3.7 * i) * (i % 5 == 0 ? 1.0 : 2.0);
  const Eigen::VectorXd shaped = ShapeReturns(FitnessShaping::kCenteredRanks, r);
  EXPECT_EQ(ShapeReturns(FitnessShaping::kCenteredRanks, r), shaped);
  // A strictly increasing transform keeps the ranks.
  EXPECT_EQ(ShapeReturns(FitnessShaping::kCenteredRanks, (r.array() * 3.0 + 1.0).exp().matrix()),
            shaped);
  // A permutation of {k / 63 - 1/2}.
  std::vector<double> sorted(shaped.data(), shaped.data() + 64);
  std::sort(sorted.begin(), sorted.end());
  for (int k = 0; k < 64; ++k) EXPECT_EQ(sorted[k], k / 63.0 - 0.5);
}

TEST(FitnessShaping, NamesRoundTrip) {
  EXPECT_EQ(FitnessShapingName(FitnessShaping::kNone), "none");
  EXPECT_EQ(FitnessShapingName(FitnessShaping::kCenteredRanks), "centered-ranks");
  EXPECT_EQ(*ParseFitnessShaping("centered-ranks"), FitnessShaping::kCenteredRanks);
  const absl::Status s = ParseFitnessShaping("ranks").status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(s.message(), HasSubstr("fitness_shaping: unknown 'ranks'; accepted: none, "
                                     "centered-ranks"));
}

// ---------------------------------------------------------------- ClipUp

StepRule ClipUp(double lr, double momentum, double max_speed, double tau_lr, double max_change) {
  StepRule rule;
  rule.kind = StepKind::kClipUp;
  rule.learning_rate = lr;
  rule.momentum = momentum;
  rule.max_speed = max_speed;
  rule.tau_learning_rate = tau_lr;
  rule.tau_max_change = max_change;
  return rule;
}

Eigen::VectorXd Direction(std::initializer_list<double> eta, std::initializer_list<double> tau) {
  Eigen::VectorXd d(eta.size() + tau.size());
  int i = 0;
  for (double x : eta) d[i++] = x;
  for (double x : tau) d[i++] = x;
  return d;
}

// Dyadic vectors: every operation below is exact.
TEST(ClipUp, NormalizesTheEtaGradientAndAccumulatesMomentum) {
  const StepRule rule = ClipUp(0.5, 0.5, 10.0, 0.25, 0.5);
  SearchDistribution dist = Dist(Eigen::Vector4d::Zero(), Eigen::Vector4d::Ones());
  OptimizerState state;
  // |g| = 4: g / |g| = 1/2 each; v = 0.5 * 0.5 = 0.25.
  ASSERT_TRUE(ApplyStep(rule, Direction({2, 2, 2, 2}, {1, -1, 4, -4}), &state, &dist).ok());
  EXPECT_EQ(state.velocity, Eigen::Vector4d::Constant(0.25));
  EXPECT_EQ(dist.eta, Eigen::Vector4d::Constant(0.25));
  // tau: 0.25 * (1, -1, 4, -4) = (0.25, -0.25, 1, -1), the last two clamped
  // to +-0.5 tau = +-0.5.
  EXPECT_EQ(dist.tau, Eigen::Vector4d(1.25, 0.75, 1.5, 0.5));
  // Second step: v = 0.5 * 0.25 + 0.5 * (-1/2) = -0.125.
  ASSERT_TRUE(ApplyStep(rule, Direction({-3, -3, -3, -3}, {0, 0, 0, 0}), &state, &dist).ok());
  EXPECT_EQ(state.velocity, Eigen::Vector4d::Constant(-0.125));
  EXPECT_EQ(dist.eta, Eigen::Vector4d::Constant(0.125));
  EXPECT_EQ(dist.tau, Eigen::Vector4d(1.25, 0.75, 1.5, 0.5));
  // The Adam moments are not touched.
  EXPECT_EQ(state.m.size(), 0);
  EXPECT_EQ(state.t, 0);
}

TEST(ClipUp, ClipsTheVelocityAtTheMaximumSpeed) {
  const StepRule rule = ClipUp(1.0, 0.5, 0.25, 0.0, 0.2);
  SearchDistribution dist = Dist(Eigen::Vector4d::Zero(), Eigen::Vector4d::Ones());
  OptimizerState state;
  // v = (1/2, ...) has |v| = 1 > 0.25: v = 0.25 v / 1 = 1/8 each.
  ASSERT_TRUE(ApplyStep(rule, Direction({7, 7, 7, 7}, {1, 1, 1, 1}), &state, &dist).ok());
  EXPECT_EQ(state.velocity, Eigen::Vector4d::Constant(0.125));
  EXPECT_EQ(dist.eta, Eigen::Vector4d::Constant(0.125));
  // tau_learning_rate 0: tau fixed.
  EXPECT_EQ(dist.tau, Eigen::Vector4d::Ones());
  // Against momentum: v = 1/16 - 1/2 = -7/16 each, |v| = 7/8 > 1/4: the
  // clipped v has norm 1/4 (within the rounding of one norm, one division
  // and one product) and points along -(1, 1, 1, 1).
  ASSERT_TRUE(ApplyStep(rule, Direction({-1, -1, -1, -1}, {0, 0, 0, 0}), &state, &dist).ok());
  EXPECT_NEAR(state.velocity.norm(), 0.25, 8 * kU * 0.25);
  for (int i = 0; i < 4; ++i) EXPECT_EQ(state.velocity[i], state.velocity[0]);
  EXPECT_LT(state.velocity[0], 0.0);
  // Below the maximum speed nothing is clipped: from v = 0, one step of
  // lr 1/8 with max speed 1/4.
  const StepRule slow = ClipUp(0.125, 0.0, 0.25, 0.0, 0.2);
  OptimizerState fresh;
  SearchDistribution d2 = Dist(Eigen::Vector4d::Zero(), Eigen::Vector4d::Ones());
  ASSERT_TRUE(ApplyStep(slow, Direction({0, 3, 0, 4}, {0, 0, 0, 0}), &fresh, &d2).ok());
  EXPECT_EQ(d2.eta, Eigen::Vector4d(0.0, 0.125 / 5.0 * 3.0, 0.0, 0.125 / 5.0 * 4.0));
}

TEST(ClipUp, BoundsTheRelativeChangeOfTauInBothDirections) {
  const StepRule rule = ClipUp(0.5, 0.9, 1.0, 1.0, 0.25);
  SearchDistribution dist = Dist(Eigen::Vector4d::Zero(), Eigen::Vector4d(1.0, 2.0, 4.0, 0.5));
  OptimizerState state;
  // tau_lr d_tau = (100, -100, 0.5, -0.0625): bounds 0.25 tau = (0.25, 0.5,
  // 1, 0.125), so (0.25, -0.5, 0.5, -0.0625).
  ASSERT_TRUE(
      ApplyStep(rule, Direction({0, 0, 0, 1}, {100, -100, 0.5, -0.0625}), &state, &dist).ok());
  EXPECT_EQ(dist.tau, Eigen::Vector4d(1.25, 1.5, 4.5, 0.4375));
  // The floor still applies after the bound: 0.02 - 0.25 * 0.02 = 0.015 is
  // raised to the floor 0.016.
  StepRule floored = rule;
  floored.tau_floor = 0.016;
  SearchDistribution small = Dist(Eigen::Vector4d::Zero(), Eigen::Vector4d::Constant(0.02));
  OptimizerState s2;
  ASSERT_TRUE(
      ApplyStep(floored, Direction({1, 0, 0, 0}, {-1e9, -1e9, -1e9, -1e9}), &s2, &small).ok());
  EXPECT_EQ(small.tau, Eigen::Vector4d::Constant(0.016));
}

TEST(ClipUp, AZeroEtaGradientOnlyDecaysTheVelocityAndAZeroDirectionDoesNothing) {
  const StepRule rule = ClipUp(0.5, 0.5, 10.0, 0.25, 0.5);
  SearchDistribution dist = Dist(Eigen::Vector4d::Zero(), Eigen::Vector4d::Ones());
  OptimizerState state;
  ASSERT_TRUE(ApplyStep(rule, Direction({2, 2, 2, 2}, {0, 0, 0, 0}), &state, &dist).ok());
  ASSERT_EQ(state.velocity, Eigen::Vector4d::Constant(0.25));
  // g_eta = 0, g_tau != 0: v = 0.5 v; eta moves by it.
  ASSERT_TRUE(ApplyStep(rule, Direction({0, 0, 0, 0}, {1, 1, 1, 1}), &state, &dist).ok());
  EXPECT_EQ(state.velocity, Eigen::Vector4d::Constant(0.125));
  EXPECT_EQ(dist.eta, Eigen::Vector4d::Constant(0.375));
  EXPECT_EQ(dist.tau, Eigen::Vector4d::Constant(1.25));
  // A zero direction: no step, no velocity update.
  const SearchDistribution before = dist;
  ASSERT_TRUE(ApplyStep(rule, Eigen::VectorXd::Zero(8), &state, &dist).ok());
  EXPECT_EQ(state.velocity, Eigen::Vector4d::Constant(0.125));
  EXPECT_EQ(dist.eta, before.eta);
  EXPECT_EQ(dist.tau, before.tau);
}

TEST(ClipUp, ValidatesEveryParameterNamingTheFieldAndRange) {
  struct Case {
    void (*set)(StepRule*);
    const char* message;
  };
  const std::vector<Case> cases = {
      {[](StepRule* r) { r->momentum = 1.0; }, "step.momentum: must be in [0, 1)"},
      {[](StepRule* r) { r->momentum = -0.1; }, "step.momentum: must be in [0, 1)"},
      {[](StepRule* r) { r->momentum = NAN; }, "step.momentum: must be in [0, 1)"},
      {[](StepRule* r) { r->max_speed = 0.0; }, "step.max_speed: must be finite and > 0"},
      {[](StepRule* r) { r->max_speed = INFINITY; }, "step.max_speed: must be finite and > 0"},
      {[](StepRule* r) { r->tau_learning_rate = -1.0; },
       "step.tau_learning_rate: must be finite and >= 0"},
      {[](StepRule* r) { r->tau_learning_rate = INFINITY; },
       "step.tau_learning_rate: must be finite and >= 0"},
      {[](StepRule* r) { r->tau_max_change = 0.0; }, "step.tau_max_change: must be in (0, 1)"},
      {[](StepRule* r) { r->tau_max_change = 1.0; }, "step.tau_max_change: must be in (0, 1)"},
      {[](StepRule* r) { r->learning_rate = 0.0; }, "step.learning_rate: must be finite and > 0"},
  };
  for (const Case& c : cases) {
    StepRule rule = ClipUp(0.1, 0.9, 0.2, 0.1, 0.2);
    c.set(&rule);
    const absl::Status s = ValidateStepRule(rule);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << c.message;
    EXPECT_THAT(s.message(), HasSubstr(c.message));
  }
  EXPECT_TRUE(ValidateStepRule(ClipUp(0.1, 0.0, 0.2, 0.0, 0.2)).ok());
  EXPECT_EQ(StepKindName(StepKind::kClipUp), "clipup");
  EXPECT_EQ(*ParseStepKind("clipup"), StepKind::kClipUp);
}

// ---------------------------------------------------------------- job specs and wire

JobRequest FieldRequest() {
  JobRequest r;
  r.env.name = "lq";
  r.method = "sys-pgpe";
  r.sampling = "symmetric";
  r.step.kind = "clipup";
  r.step.learning_rate = 0.05;
  r.fitness_shaping = "centered-ranks";
  r.samples = 8;
  r.iterations = 6;
  r.test_episodes = 0;
  r.seed = 9;
  return r;
}

TEST(FieldSpec, SysPgpeWithIidSamplingIsRejectedNamingSamplingAndTheAcceptedValue) {
  JobRequest r = FieldRequest();
  r.sampling = "iid";
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(r);
  ASSERT_FALSE(spec.ok());
  EXPECT_EQ(spec.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(spec.status().message(),
              HasSubstr("sampling: method sys-pgpe needs antithetic pairs; accepted: symmetric"));
  r.sampling = "";  // the default, iid
  EXPECT_THAT(ResolveJobSpec(r).status().message(), HasSubstr("accepted: symmetric"));
}

TEST(FieldSpec, ResolvesClipUpDefaultsAndRejectsBadValuesNamingTheField) {
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(FieldRequest());
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->method, Method::kSysPgpe);
  EXPECT_EQ(spec->fitness_shaping, FitnessShaping::kCenteredRanks);
  EXPECT_EQ(spec->step.kind, StepKind::kClipUp);
  EXPECT_EQ(spec->step.max_speed, 0.1);  // 2 x learning_rate
  EXPECT_EQ(spec->step.momentum, 0.9);
  EXPECT_EQ(spec->step.tau_learning_rate, 0.1);
  EXPECT_EQ(spec->step.tau_max_change, 0.2);
  JobRequest r = FieldRequest();
  r.step.max_speed = 0.7;
  EXPECT_EQ(ResolveJobSpec(r)->step.max_speed, 0.7);
  r.step.momentum = 1.5;
  EXPECT_THAT(ResolveJobSpec(r).status().message(), HasSubstr("step.momentum"));
  r = FieldRequest();
  r.fitness_shaping = "rank";
  EXPECT_THAT(ResolveJobSpec(r).status().message(),
              HasSubstr("fitness_shaping: unknown 'rank'; accepted: none, centered-ranks"));
  // The paper's defaults are untouched: no shaping, StepRule's max speed.
  JobRequest plain;
  plain.env.name = "lq";
  absl::StatusOr<JobSpec> paper = ResolveJobSpec(plain);
  ASSERT_TRUE(paper.ok()) << paper.status();
  EXPECT_EQ(paper->fitness_shaping, FitnessShaping::kNone);
  EXPECT_EQ(paper->step.max_speed, StepRule{}.max_speed);
}

TEST(FieldSpec, RoundTripsThroughTheWireAndOldSpecsDecodeToTheDefaults) {
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(FieldRequest());
  ASSERT_TRUE(spec.ok()) << spec.status();
  const v1::JobSpec proto = JobSpecToProto(*spec);
  EXPECT_EQ(proto.fitness_shaping(), "centered-ranks");
  EXPECT_EQ(proto.step().max_speed(), 0.1);
  absl::StatusOr<JobSpec> back = DecodeJobSpec(proto);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(JobSpecToProto(*back).SerializeAsString(), proto.SerializeAsString());
  // A request round trip keeps unset fields unset.
  const JobRequest request = JobRequestFromProto(JobRequestToProto(FieldRequest()));
  EXPECT_EQ(request.fitness_shaping, "centered-ranks");
  EXPECT_FALSE(request.step.max_speed.has_value());
  // A stored spec from before the fields existed: no shaping, default rule.
  JobRequest plain_request;
  plain_request.env.name = "lq";
  v1::JobSpec old = JobSpecToProto(*ResolveJobSpec(plain_request));
  old.clear_fitness_shaping();
  old.mutable_step()->clear_momentum();
  old.mutable_step()->clear_max_speed();
  old.mutable_step()->clear_tau_learning_rate();
  old.mutable_step()->clear_tau_max_change();
  absl::StatusOr<JobSpec> decoded = DecodeJobSpec(old);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->fitness_shaping, FitnessShaping::kNone);
  EXPECT_EQ(decoded->step.momentum, StepRule{}.momentum);
  // A ClipUp spec without its fields is incomplete.
  v1::JobSpec broken = proto;
  broken.mutable_step()->clear_max_speed();
  EXPECT_THAT(DecodeJobSpec(broken).status().message(), HasSubstr("step"));
}

TEST(FieldCheckpoint, TheClipUpVelocityRoundTripsAndIsSizeChecked) {
  TrainerState state;
  state.iteration = 3;
  state.dist = Dist(Eigen::Vector2d(0.1, 0.2), Eigen::Vector2d(1.0, 0.5));
  state.optimizer.velocity = Eigen::Vector2d(0.1 / 3.0, -1e-17);
  absl::StatusOr<TrainerState> back = TrainerStateFromProto(TrainerStateToProto(state));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->optimizer.velocity, state.optimizer.velocity);
  v1::TrainerState bad = TrainerStateToProto(state);
  bad.add_clipup_velocity(1.0);
  EXPECT_THAT(TrainerStateFromProto(bad).status().message(), HasSubstr("ClipUp velocity"));
}

// ---------------------------------------------------------------- trainer

std::vector<IterationRecord> RunRecords(const JobSpec& spec, TrainerState* state, int64_t until) {
  InProcessBackend backend(2);
  auto trainer = Trainer::Create(spec, &backend);
  EXPECT_TRUE(trainer.ok()) << trainer.status();
  std::vector<IterationRecord> records;
  while (state->iteration < until) {
    absl::StatusOr<IterationRecord> r = (*trainer)->RunIteration(state);
    EXPECT_TRUE(r.ok()) << r.status();
    if (!r.ok()) break;
    records.push_back(*r);
  }
  return records;
}

// The record keeps the raw returns (and their mean); the estimator saw the
// centered ranks: its direction is the SyS estimate of ShapeReturns(raw) on
// the iteration's own noise, bit for bit.
TEST(FieldTrainer, ShapingFeedsTheEstimatorWhileRecordsKeepRawReturns) {
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(FieldRequest());
  ASSERT_TRUE(spec.ok()) << spec.status();
  InProcessBackend backend(2);
  auto trainer = Trainer::Create(*spec, &backend);
  ASSERT_TRUE(trainer.ok()) << trainer.status();
  TrainerState state = (*trainer)->InitialState();
  for (int k = 0; k < 3; ++k) {
    const SearchDistribution before = state.dist;
    absl::StatusOr<IterationRecord> r = (*trainer)->RunIteration(&state);
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ(r->mean_return, r->returns.mean());
    // Raw lq returns, not ranks (which lie in [-0.5, 0.5]).
    EXPECT_GT(r->returns.cwiseAbs().maxCoeff(), 0.5);
    const CounterNoise noise(spec->problem.seed, k, spec->samples, (*trainer)->num_params(),
                             Sampling::kSymmetric);
    const absl::StatusOr<GradientEstimate> e = EstimateGradient(
        before, noise, ShapeReturns(FitnessShaping::kCenteredRanks, r->returns), SysOptions());
    ASSERT_TRUE(e.ok()) << e.status();
    EXPECT_EQ(r->direction, e->direction) << "iteration " << k;
    // The mean of the centered ranks, 0 up to the rounding of a sum of N terms.
    EXPECT_NEAR(r->baseline, 0.0, Gamma(2 * spec->samples));
    EXPECT_EQ(r->lambda, 0.0);  // not regularized
  }
}

// The adaptive lambda rule compares raw batch means: with shaping, each
// iteration's lambda is the previous one times or over the factor as the
// RAW mean rose or fell (the shaped means are all 0).
TEST(FieldTrainer, AdaptiveLambdaComparesRawMeansUnderShaping) {
  JobRequest r = FieldRequest();
  r.method = "r-pgpe-ob";
  r.sampling = "iid";
  r.samples = 6;
  r.iterations = 8;
  r.lambda.lambda0 = 1e-4;
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(r);
  ASSERT_TRUE(spec.ok()) << spec.status();
  InProcessBackend backend(2);
  auto trainer = Trainer::Create(*spec, &backend);
  ASSERT_TRUE(trainer.ok());
  TrainerState state = (*trainer)->InitialState();
  std::vector<IterationRecord> records = RunRecords(*spec, &state, 8);
  ASSERT_EQ(records.size(), 8u);
  EXPECT_EQ(records[0].lambda, 1e-4);
  int rises = 0, falls = 0;
  for (size_t k = 1; k < records.size(); ++k) {
    const bool progress = records[k].mean_return > records[k - 1].mean_return;
    (progress ? rises : falls)++;
    EXPECT_EQ(records[k].lambda, NextLambda(spec->lambda, records[k - 1].lambda, progress))
        << "iteration " << k;
  }
  // Both branches were exercised (else the check could not tell raw from shaped).
  EXPECT_GT(rises, 0);
  EXPECT_GT(falls, 0);
}

// A checkpoint in the middle (through the wire format) continues with the
// ClipUp velocity: records equal an uninterrupted run's, bit for bit.
TEST(FieldTrainer, ResumingFromACheckpointKeepsTheVelocityBitForBit) {
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(FieldRequest());
  ASSERT_TRUE(spec.ok()) << spec.status();
  InProcessBackend backend(1);
  auto trainer = Trainer::Create(*spec, &backend);
  ASSERT_TRUE(trainer.ok());
  TrainerState straight = (*trainer)->InitialState();
  const std::vector<IterationRecord> all = RunRecords(*spec, &straight, 6);
  TrainerState first = (*trainer)->InitialState();
  RunRecords(*spec, &first, 3);
  ASSERT_EQ(first.optimizer.velocity.size(), (*trainer)->num_params());
  ASSERT_GT(first.optimizer.velocity.norm(), 0.0);
  absl::StatusOr<TrainerState> restored = TrainerStateFromProto(TrainerStateToProto(first));
  ASSERT_TRUE(restored.ok());
  const std::vector<IterationRecord> rest = RunRecords(*spec, &*restored, 6);
  ASSERT_EQ(rest.size(), 3u);
  for (int k = 0; k < 3; ++k) {
    EXPECT_EQ(IterationRecordToProto(rest[k]).returns_size(), spec->samples);
    v1::IterationRecord a = IterationRecordToProto(all[3 + k]);
    v1::IterationRecord b = IterationRecordToProto(rest[k]);
    a.clear_seconds();
    b.clear_seconds();
    EXPECT_EQ(a.SerializeAsString(), b.SerializeAsString()) << "iteration " << 3 + k;
  }
  // Without the velocity the continuation differs (the check has power).
  TrainerState forgetful = *TrainerStateFromProto(TrainerStateToProto(first));
  forgetful.optimizer.velocity = Eigen::VectorXd();
  const std::vector<IterationRecord> other = RunRecords(*spec, &forgetful, 4);
  ASSERT_EQ(other.size(), 1u);
  EXPECT_NE(other[0].after.eta, all[3].after.eta);
}

}  // namespace
}  // namespace rpgpe
