// Specification of the Gaussian search distribution (common/search_distribution.h):
// the score functions against finite differences of LogDensity, sampling, and
// validation.
//
// Finite-difference tolerances. For f(x) = LogDensity as a function of one
// component x of rho, evaluated in floating point with absolute error at most
// delta (see LogDensityRoundingBound), Taylor's theorem with remainder gives
//   central first difference  (f(x+h) - f(x-h)) / 2h       = f'  + h^2/6 f'''(xi)
//   central second difference (f(x+h) - 2 f(x) + f(x-h))/h^2 = f'' + h^2/12 f''''(xi)
// for some xi in [x - h, x + h], and rounding adds at most delta/h resp.
// 4 delta/h^2. Each test bounds the derivative on the interval from its closed
// form. With u = theta - eta, as a function of eta log p is a quadratic (so its
// third and fourth derivatives vanish: the eta differences are exact up to
// rounding), and as a function of tau
//   f'''  =  12 u^2 / tau^5 - 2 / tau^3,   f'''' = -60 u^2 / tau^6 + 6 / tau^4.
// All parameters and steps are dyadic (short binary fractions), so x +- h and
// every stencil point are exact doubles and the stencils are exactly centred.
#include "common/search_distribution.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <string>

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/support/numerics.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::Dist;

using ::testing::HasSubstr;

constexpr double kUnitRoundoff = std::numeric_limits<double>::epsilon() / 2;  // u = 2^-53

// A d = 3 distribution and a point with |z| from 0.3 to 1.8 in different
// coordinates. Dyadic values throughout.
SearchDistribution TestDist() {
  return Dist(Eigen::Vector3d(0.375, -1.25, 2.5), Eigen::Vector3d(0.75, 1.5, 1.25));
}
Eigen::VectorXd TestTheta() { return Eigen::Vector3d(1.0, -1.6875, 0.25); }

// Bound on |fl(LogDensity) - LogDensity|. LogDensity evaluates, per
// coordinate, a subtraction, a division and a square (z^2 carries relative
// error <= 5u), sums d squares and d logarithms (libm log within 1 ulp = 2u
// relative) and adds two terms: at most 3d + 8 roundings along any path, each a
// relative error u of a partial sum bounded by
//   S = 0.5 sum z^2 + sum |log tau| + 0.5 d log(2 pi).
// Higham's gamma_n bound then gives |error| <= 2 (3d + 8) u S, the factor 2
// for the log's ulp.
double LogDensityRoundingBound(const SearchDistribution& dist, const Eigen::VectorXd& theta) {
  const int d = dist.dim();
  const Eigen::ArrayXd z = (theta - dist.eta).array() / dist.tau.array();
  const double s = 0.5 * z.square().sum() + dist.tau.array().log().abs().sum() +
                   0.5 * d * std::log(2.0 * std::numbers::pi);
  return 2.0 * (3 * d + 8) * kUnitRoundoff * s;
}

// rho component k (eta first, then tau) of a copy of dist, shifted by step.
SearchDistribution Shifted(const SearchDistribution& dist, int k, double step) {
  SearchDistribution out = dist;
  const int d = dist.dim();
  if (k < d) {
    out.eta[k] += step;
  } else {
    out.tau[k - d] += step;
  }
  return out;
}

TEST(Score, MatchesCentralDifferencesOfLogDensity) {
  const SearchDistribution dist = TestDist();
  const Eigen::VectorXd theta = TestTheta();
  const int d = dist.dim();
  const double h = 0x1.0p-17;  // ~7.6e-6
  const Eigen::VectorXd score = Score(dist, theta);
  ASSERT_EQ(score.size(), 2 * d);
  for (int k = 0; k < 2 * d; ++k) {
    const SearchDistribution plus = Shifted(dist, k, h), minus = Shifted(dist, k, -h);
    const double fd = (LogDensity(plus, theta) - LogDensity(minus, theta)) / (2.0 * h);
    // Rounding: delta/h with delta the larger of the two evaluations' bounds;
    // the score's own evaluation: <= 4 roundings of a value <= |score_k|.
    const double delta =
        std::max(LogDensityRoundingBound(plus, theta), LogDensityRoundingBound(minus, theta));
    double bound = delta / h + 4.0 * kUnitRoundoff * std::abs(score[k]);
    if (k >= d) {
      // Truncation h^2/6 max|f'''| on [tau - h, tau + h].
      const int i = k - d;
      const double u = theta[i] - dist.eta[i], tau_lo = dist.tau[i] - h;
      bound += h * h / 6.0 * (12.0 * u * u / std::pow(tau_lo, 5) + 2.0 / std::pow(tau_lo, 3));
    }
    EXPECT_NEAR(score[k], fd, bound) << "rho component " << k;
  }
}

TEST(Score, MatchesClosedForm) {
  const SearchDistribution dist = TestDist();
  const Eigen::VectorXd theta = TestTheta();
  const int d = dist.dim();
  const Eigen::VectorXd score = Score(dist, theta);
  for (int i = 0; i < d; ++i) {
    const double u = theta[i] - dist.eta[i], tau = dist.tau[i];
    // Paper section 2.2; a handful of roundings of values of size |score|.
    EXPECT_NEAR(score[i], u / (tau * tau), 8 * kUnitRoundoff * std::abs(score[i]));
    EXPECT_NEAR(score[d + i], (u * u - tau * tau) / (tau * tau * tau),
                8 * kUnitRoundoff * (u * u + tau * tau) / (tau * tau * tau));
  }
}

TEST(Score, VanishesInEtaAndIsMinusOneOverTauInTauAtTheMean) {
  const SearchDistribution dist = TestDist();
  const Eigen::VectorXd score = Score(dist, dist.eta);
  const int d = dist.dim();
  for (int i = 0; i < d; ++i) {
    // z = 0 exactly; (0 - 1) / tau is the same single rounding as -1 / tau.
    EXPECT_EQ(score[i], 0.0);
    EXPECT_EQ(score[d + i], -1.0 / dist.tau[i]);
  }
}

TEST(ScoreSecondDerivative, MatchesSecondDifferencesOfLogDensity) {
  const SearchDistribution dist = TestDist();
  const Eigen::VectorXd theta = TestTheta();
  const int d = dist.dim();
  // h near the optimum (48 delta / f'''')^(1/4) ~ 1e-4 of the tau differences.
  const double h = 0x1.0p-13;  // ~1.2e-4
  const Eigen::VectorXd second = ScoreSecondDerivative(dist, theta);
  ASSERT_EQ(second.size(), 2 * d);
  const double f0 = LogDensity(dist, theta);
  for (int k = 0; k < 2 * d; ++k) {
    const SearchDistribution plus = Shifted(dist, k, h), minus = Shifted(dist, k, -h);
    const double fd = (LogDensity(plus, theta) - 2.0 * f0 + LogDensity(minus, theta)) / (h * h);
    const double delta =
        std::max({LogDensityRoundingBound(plus, theta), LogDensityRoundingBound(minus, theta),
                  LogDensityRoundingBound(dist, theta)});
    double bound = 4.0 * delta / (h * h) + 8.0 * kUnitRoundoff * std::abs(second[k]);
    if (k >= d) {
      // Truncation h^2/12 max|f''''| on [tau - h, tau + h].
      const int i = k - d;
      const double u = theta[i] - dist.eta[i], tau_lo = dist.tau[i] - h;
      bound += h * h / 12.0 * (60.0 * u * u / std::pow(tau_lo, 6) + 6.0 / std::pow(tau_lo, 4));
    }
    EXPECT_NEAR(second[k], fd, bound) << "rho component " << k;
  }
}

// The Hessian of log p is block diagonal in the coordinates: the only non-zero
// off-diagonal entries are d2 log p / d eta_k d tau_k = -2 z_k / tau_k^2 (used
// by the exact variance gradient; stated in search_distribution.h). Checked
// with the four-point mixed stencil
//   D = (f(+h,+h) - f(+h,-h) - f(-h,+h) + f(-h,-h)) / (4 h^2).
// log p is a quadratic in eta_k, so the eta difference inside D is exact and D
// is a central first difference in tau_k of d log p / d eta_k = u / tau^2:
// truncation h^2/6 max|d^3/dtau^3 (u / tau^2)| = h^2/6 * 24 |u| / tau_lo^5.
// Rounding: 4 delta / (4 h^2). For a pair of different coordinates log p is
// separable, so D is exactly 0 in exact arithmetic and only rounding remains.
double MixedDifference(const SearchDistribution& dist, const Eigen::VectorXd& theta, int a, int b,
                       double h) {
  auto f = [&](double sa, double sb) {
    return LogDensity(Shifted(Shifted(dist, a, sa), b, sb), theta);
  };
  return (f(h, h) - f(h, -h) - f(-h, h) + f(-h, -h)) / (4.0 * h * h);
}

// The largest LogDensityRoundingBound over the four stencil corners.
double MixedRoundingBound(const SearchDistribution& dist, const Eigen::VectorXd& theta, int a,
                          int b, double h) {
  double delta = 0.0;
  for (double sa : {-h, h}) {
    for (double sb : {-h, h}) {
      delta = std::max(delta, LogDensityRoundingBound(Shifted(Shifted(dist, a, sa), b, sb), theta));
    }
  }
  return delta;
}

TEST(ScoreSecondDerivative, MixedEtaTauDerivativeIsMinusTwoZOverTauSquared) {
  const SearchDistribution dist = TestDist();
  const Eigen::VectorXd theta = TestTheta();
  const int d = dist.dim();
  const double h = 0x1.0p-13;
  for (int i = 0; i < d; ++i) {
    const double tau = dist.tau[i], u = theta[i] - dist.eta[i], z = u / tau;
    const double fd = MixedDifference(dist, theta, i, d + i, h);
    const double delta = MixedRoundingBound(dist, theta, i, d + i, h);
    const double tau_lo = tau - h;
    const double bound = delta / (h * h) + h * h / 6.0 * 24.0 * std::abs(u) / std::pow(tau_lo, 5);
    EXPECT_NEAR(fd, -2.0 * z / (tau * tau), bound) << "coordinate " << i;
  }
}

TEST(ScoreSecondDerivative, OtherMixedDerivativesVanish) {
  const SearchDistribution dist = TestDist();
  const Eigen::VectorXd theta = TestTheta();
  const int d = dist.dim();
  const double h = 0x1.0p-13;
  for (int a = 0; a < 2 * d; ++a) {
    for (int b = a + 1; b < 2 * d; ++b) {
      if (b == a + d) continue;  // the (eta_k, tau_k) pair, tested above
      EXPECT_NEAR(MixedDifference(dist, theta, a, b, h), 0.0,
                  MixedRoundingBound(dist, theta, a, b, h) / (h * h))
          << "components " << a << ", " << b;
    }
  }
}

TEST(ScoreSecondDerivative, MatchesPaperClosedForm) {
  const SearchDistribution dist = TestDist();
  const Eigen::VectorXd theta = TestTheta();
  const int d = dist.dim();
  const Eigen::VectorXd second = ScoreSecondDerivative(dist, theta);
  for (int i = 0; i < d; ++i) {
    const double u = theta[i] - dist.eta[i], tau = dist.tau[i];
    const double tau2 = tau * tau;
    EXPECT_EQ(second[i], -1.0 / tau2);  // the same two roundings
    EXPECT_NEAR(second[d + i], (tau2 - 3.0 * u * u) / (tau2 * tau2),
                16 * kUnitRoundoff * (tau2 + 3.0 * u * u) / (tau2 * tau2));
  }
}

TEST(LogDensity, IsTheProductOfUnivariateGaussianDensities) {
  const SearchDistribution dist = TestDist();
  const Eigen::VectorXd theta = TestTheta();
  double expected = 0.0;
  for (int i = 0; i < dist.dim(); ++i) {
    const double z = (theta[i] - dist.eta[i]) / dist.tau[i];
    expected +=
        std::log(std::exp(-0.5 * z * z) / (dist.tau[i] * std::sqrt(2.0 * std::numbers::pi)));
  }
  // Both sides within LogDensityRoundingBound (the reference uses exp, log
  // and a product per coordinate: a few more ulps of terms of the same size).
  EXPECT_NEAR(LogDensity(dist, theta), expected, 2.0 * LogDensityRoundingBound(dist, theta));
}

TEST(SampleTheta, IsDeterministicInTheCell) {
  const SearchDistribution dist = TestDist();
  Eigen::VectorXd a(3), b(3);
  for (Sampling sampling : {Sampling::kIid, Sampling::kSymmetric}) {
    SampleTheta(dist, 17, 4, 9, sampling, StreamId::kParameterNoise, a);
    SampleTheta(dist, 17, 4, 9, sampling, StreamId::kParameterNoise, b);
    EXPECT_EQ(a, b);
  }
  SampleTheta(dist, 17, 5, 9, Sampling::kIid, StreamId::kParameterNoise, b);
  EXPECT_NE(a, b) << "another iteration";
  SampleTheta(dist, 17, 4, 9, Sampling::kIid, StreamId::kTestParameter, b);
  EXPECT_NE(a, b) << "another stream";
}

TEST(SampleTheta, IsEtaPlusTauTimesTheCellNoise) {
  const SearchDistribution dist = TestDist();
  Eigen::VectorXd z(3), theta(3);
  SampleNoise(3, 2, 1, Sampling::kIid, StreamId::kRollout, z);
  SampleTheta(dist, 3, 2, 1, Sampling::kIid, StreamId::kRollout, theta);
  // The same two roundings (product, sum) on both sides: bitwise equal.
  const Eigen::VectorXd expected = dist.eta.array() + dist.tau.array() * z.array();
  EXPECT_EQ(theta, expected);
}

TEST(SampleNoise, SymmetricPairsAreExactNegations) {
  Eigen::VectorXd even(5), odd(5);
  for (int m = 0; m < 20; ++m) {
    SampleNoise(11, 3, 2 * m, Sampling::kSymmetric, StreamId::kParameterNoise, even);
    SampleNoise(11, 3, 2 * m + 1, Sampling::kSymmetric, StreamId::kParameterNoise, odd);
    EXPECT_EQ(odd, (-even).eval()) << "pair " << m;
  }
  // Distinct pairs have distinct noise.
  Eigen::VectorXd other(5);
  SampleNoise(11, 3, 2, Sampling::kSymmetric, StreamId::kParameterNoise, other);
  SampleNoise(11, 3, 0, Sampling::kSymmetric, StreamId::kParameterNoise, even);
  EXPECT_NE(other, even);
}

// theta_{2m+1} - eta = -(theta_{2m} - eta). tau * z and tau * (-z) round to
// exact negations, so theta_{2m} = fl(eta + t), theta_{2m+1} = fl(eta - t):
// each within u |theta| of its exact value, and forming the differences and
// their sum in the test adds at most 3 roundings of values bounded by
// |theta| + |eta|. Hence
//   |(theta_odd - eta) + (theta_even - eta)| <= 4u (|theta_odd| + |theta_even| + 2|eta|).
TEST(SampleThetas, SymmetricPairsAreMirroredAboutEta) {
  const SearchDistribution dist = TestDist();
  const RowMatrix thetas = SampleThetas(dist, 8, 6, 40, Sampling::kSymmetric);
  ASSERT_EQ(thetas.rows(), 40);
  ASSERT_EQ(thetas.cols(), 3);
  for (int m = 0; m < 20; ++m) {
    for (int i = 0; i < 3; ++i) {
      const double even = thetas(2 * m, i), odd = thetas(2 * m + 1, i), eta = dist.eta[i];
      EXPECT_NEAR((odd - eta) + (even - eta), 0.0,
                  4 * kUnitRoundoff * (std::abs(odd) + std::abs(even) + 2 * std::abs(eta)))
          << "pair " << m << ", coordinate " << i;
      EXPECT_NE(odd, even);
    }
  }
}

TEST(SampleThetas, RowNIsSampleThetaOfIndexNFromTheParameterNoiseStream) {
  const SearchDistribution dist = TestDist();
  for (Sampling sampling : {Sampling::kIid, Sampling::kSymmetric}) {
    const RowMatrix thetas = SampleThetas(dist, 8, 6, 7, sampling);
    Eigen::VectorXd theta(3);
    for (int n = 0; n < 7; ++n) {
      SampleTheta(dist, 8, 6, n, sampling, StreamId::kParameterNoise, theta);
      EXPECT_EQ(thetas.row(n).transpose(), theta) << "row " << n;
    }
  }
}

TEST(ValidateDistribution, AcceptsFinitePositiveTau) {
  EXPECT_TRUE(ValidateDistribution(TestDist()).ok());
}

TEST(ValidateDistribution, RejectsMismatchedLengthsNamingTau) {
  const absl::Status status =
      ValidateDistribution(Dist(Eigen::Vector3d(0, 0, 0), Eigen::Vector2d(1, 1)));
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(status.message()), HasSubstr("tau"));
}

TEST(ValidateDistribution, RejectsNonFiniteEtaNamingTheEntry) {
  for (double bad : {std::nan(""), std::numeric_limits<double>::infinity()}) {
    const absl::Status status =
        ValidateDistribution(Dist(Eigen::Vector2d(0, bad), Eigen::Vector2d(1, 1)));
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(status.message()), HasSubstr("eta[1]"));
  }
}

TEST(ValidateDistribution, RejectsNonPositiveOrNonFiniteTauNamingTheEntry) {
  for (double bad : {0.0, -1.0, std::nan(""), std::numeric_limits<double>::infinity()}) {
    const absl::Status status =
        ValidateDistribution(Dist(Eigen::Vector2d(0, 0), Eigen::Vector2d(bad, 1)));
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(std::string(status.message()), HasSubstr("tau[0]")) << bad;
  }
}

}  // namespace
}  // namespace rpgpe
