// common/statistics.h against closed forms, published tables and
// hand-worked examples. Tolerances (each stated where it is used):
//   - published values are rounded to the digits printed, so the tolerance
//     is half a unit of the last digit plus the method's own error;
//   - the method's error (common/statistics.h): the tails' relative error is
//     below 1e-14 for df <= 1000, so tails are compared with a relative
//     tolerance of 1e-13, and quantiles, whose error is the CDF's times
//     tail / (density * t) (between 0.4 and 3 for the points below), with a
//     relative tolerance of 1e-12;
//   - closed forms evaluated in double carry a few ulps of their own
//     operations: 1e-15 absolute on a CDF value in [0, 1] (9 ulps of 1).
#include "common/statistics.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <vector>

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

// The points at which closed forms are compared: 0 and +-{0.001 .. 1000}.
std::vector<double> TPoints() {
  std::vector<double> t = {0.0};
  for (double base : {0.001, 0.01, 0.1, 1.0, 10.0, 100.0}) {
    for (double m : {1.0, 1.3, 2.0, 2.5, 3.7, 5.0, 7.9}) {
      t.push_back(base * m);
      t.push_back(-base * m);
    }
  }
  t.push_back(1000.0);
  t.push_back(-1000.0);
  return t;
}

// P(T >= t) for t > 0 in closed forms without cancellation.
double UpperTailDf1(double t) { return std::atan(1.0 / t) / std::numbers::pi; }
double UpperTailDf2(double t) {
  const double s = std::sqrt(2.0 + t * t);
  return 1.0 / (s * (s + t));  // 1/2 - t / (2 s), rationalised
}
double CdfDf3(double t) {
  const double r3 = std::sqrt(3.0);
  return 0.5 + (t / (r3 * (1.0 + t * t / 3.0)) + std::atan(t / r3)) / std::numbers::pi;
}
double CdfDf4(double t) {
  const double u = 1.0 + t * t / 4.0;
  return 0.5 + 0.375 * (t / std::sqrt(u)) * (1.0 - t * t / (12.0 * u));
}

void ExpectRelNear(double actual, double expected, double rel) {
  EXPECT_NEAR(actual, expected, rel * std::abs(expected)) << "expected " << expected;
}

TEST(StudentT, CdfMatchesTheClosedFormsForOneAndTwoDegreesOfFreedomInBothTails) {
  for (double t : TPoints()) {
    SCOPED_TRACE(t);
    if (t == 0.0) {
      EXPECT_EQ(StudentTCdf(0.0, 1.0), 0.5);
      EXPECT_EQ(StudentTTwoSidedP(0.0, 2.0), 1.0);
      continue;
    }
    const double a = std::abs(t);
    // The smaller tail, relative: P(T <= -|t|) = P(T >= |t|).
    ExpectRelNear(0.5 * StudentTTwoSidedP(t, 1.0), UpperTailDf1(a), 1e-13);
    ExpectRelNear(0.5 * StudentTTwoSidedP(t, 2.0), UpperTailDf2(a), 1e-13);
    ExpectRelNear(StudentTCdf(-a, 1.0), UpperTailDf1(a), 1e-13);
    ExpectRelNear(StudentTCdf(-a, 2.0), UpperTailDf2(a), 1e-13);
    // The CDF itself, absolute, against the textbook forms.
    EXPECT_NEAR(StudentTCdf(t, 1.0), 0.5 + std::atan(t) / std::numbers::pi, 1e-15);
    EXPECT_NEAR(StudentTCdf(t, 2.0), 0.5 + t / (2.0 * std::sqrt(2.0 + t * t)), 1e-15);
  }
}

TEST(StudentT, CdfMatchesTheClosedFormsForThreeAndFourDegreesOfFreedom) {
  for (double t : TPoints()) {
    SCOPED_TRACE(t);
    EXPECT_NEAR(StudentTCdf(t, 3.0), CdfDf3(t), 1e-15);
    EXPECT_NEAR(StudentTCdf(t, 4.0), CdfDf4(t), 1e-15);
    // Symmetry: F(t) + F(-t) = 1.
    EXPECT_NEAR(StudentTCdf(t, 7.5) + StudentTCdf(-t, 7.5), 1.0, 1e-15);
  }
}

TEST(StudentT, TwoSidedPValuesMatchPublishedAndHighPrecisionValues) {
  // The brief's value, printed to 8 decimals: half a unit is 5e-9.
  EXPECT_NEAR(StudentTTwoSidedP(2.0, 10.0), 0.07338803, 5e-9);
  // 20-digit values from mpmath 1.2.1 (30 significant digits, betainc),
  // an independent implementation: the method's 1e-13 relative.
  struct Case {
    double t, df, p;
  };
  for (const Case& c : std::vector<Case>{{2.0, 10, 0.073388034770740365618},
                                         {3.0, 5, 0.030099247897462573847},
                                         {2.5, 19, 0.021740411168397446851},
                                         {5.0, 99, 2.4813960130409478239e-6},
                                         {0.5, 3, 0.65144796484815099444},
                                         {10.0, 4, 0.00056200362271599115571},
                                         {40.0, 2, 0.0006244146721847406375},
                                         {2.0, 1000, 0.045770346493251640049},
                                         {-2.0, 1000, 0.045770346493251640049}}) {
    SCOPED_TRACE(testing::Message() << "t = " << c.t << ", df = " << c.df);
    ExpectRelNear(StudentTTwoSidedP(c.t, c.df), c.p, 1e-13);
  }
  EXPECT_EQ(StudentTTwoSidedP(INFINITY, 3.0), 0.0);
  EXPECT_EQ(StudentTTwoSidedP(-INFINITY, 3.0), 0.0);
}

TEST(StudentT, QuantilesMatchPublishedTables) {
  // Published two-sided 95% points, to 9 decimals: half a unit is 5e-10,
  // the method's error (below 1e-11 here) on top.
  constexpr double kTol = 5e-10 + 1e-11;
  EXPECT_NEAR(StudentTQuantile(0.975, 1), 12.706204736, kTol);
  EXPECT_NEAR(StudentTQuantile(0.975, 4), 2.776445105, kTol);
  EXPECT_NEAR(StudentTQuantile(0.975, 19), 2.093024054, kTol);
  EXPECT_NEAR(StudentTQuantile(0.975, 99), 1.984216952, kTol);
  EXPECT_NEAR(StudentTQuantile(0.025, 99), -1.984216952, kTol);
  // Large df: the normal's 1.959963985 plus the Cornish-Fisher terms
  // (z^3 + z) / (4 df) + (5 z^5 + 16 z^3 + 3 z) / (96 df^2), whose
  // truncation is O(df^-3) = 1e-18 at df = 1e6; z to 20 digits (mpmath).
  // At df = 1e6 the tail's relative error is 2e-11 (common/statistics.h),
  // times tail / density = 0.025 / 0.058: 8.6e-12 on the quantile.
  const double z = 1.9599639845400542355;
  const double df = 1e6;
  const double cf = z + (z * z * z + z) / (4 * df) +
                    (5 * std::pow(z, 5) + 16 * z * z * z + 3 * z) / (96 * df * df);
  EXPECT_NEAR(StudentTQuantile(0.975, df), cf, 1e-11);
  EXPECT_NEAR(StudentTQuantile(0.975, df), 1.959963985, 2.5e-6);  // within the first term
  EXPECT_EQ(StudentTQuantile(0.5, 3), 0.0);
}

TEST(StudentT, QuantilesInvertTheClosedFormsForOneAndTwoDegreesOfFreedom) {
  for (double p : {0.001, 0.01, 0.025, 0.1, 0.3, 0.49, 0.51, 0.7, 0.9, 0.975, 0.99, 0.999}) {
    SCOPED_TRACE(p);
    ExpectRelNear(StudentTQuantile(p, 1), std::tan(std::numbers::pi * (p - 0.5)), 1e-12);
    const double u = 2 * p - 1;
    ExpectRelNear(StudentTQuantile(p, 2), u * std::sqrt(2.0 / (1.0 - u * u)), 1e-12);
    // And the quantile is the CDF's inverse at other df.
    EXPECT_NEAR(StudentTCdf(StudentTQuantile(p, 9.0), 9.0), p, 1e-13);
  }
}

TEST(StudentT, OutOfDomainIsNaN) {
  EXPECT_TRUE(std::isnan(StudentTCdf(1.0, 0.0)));
  EXPECT_TRUE(std::isnan(StudentTCdf(NAN, 3.0)));
  EXPECT_TRUE(std::isnan(StudentTTwoSidedP(1.0, -1.0)));
  EXPECT_TRUE(std::isnan(StudentTQuantile(0.0, 3.0)));
  EXPECT_TRUE(std::isnan(StudentTQuantile(1.0, 3.0)));
  EXPECT_TRUE(std::isnan(StudentTQuantile(0.9, 0.0)));
  EXPECT_TRUE(std::isnan(RegularizedIncompleteBeta(1.0, 1.0, 1.5)));
  EXPECT_TRUE(std::isnan(RegularizedIncompleteBeta(0.0, 1.0, 0.5)));
  EXPECT_TRUE(std::isnan(LogBeta(-1.0, 2.0)));
}

TEST(IncompleteBeta, ClosedFormsAndIdentities) {
  for (double x : {1e-6, 0.01, 0.2, 0.5, 0.77, 0.99, 1 - 1e-6}) {
    SCOPED_TRACE(x);
    // I_x(a, 1) = x^a, I_x(1, b) = 1 - (1 - x)^b.
    ExpectRelNear(RegularizedIncompleteBeta(3.5, 1.0, x), std::pow(x, 3.5), 1e-13);
    EXPECT_NEAR(RegularizedIncompleteBeta(1.0, 2.5, x), 1.0 - std::pow(1.0 - x, 2.5), 1e-15);
    // Reflection I_x(a, b) + I_{1-x}(b, a) = 1.
    EXPECT_NEAR(
        RegularizedIncompleteBeta(4.0, 30.0, x) + RegularizedIncompleteBeta(30.0, 4.0, 1.0 - x),
        1.0, 1e-15);
  }
  EXPECT_NEAR(RegularizedIncompleteBeta(7.0, 7.0, 0.5), 0.5, 1e-15);
  EXPECT_EQ(RegularizedIncompleteBeta(2.0, 3.0, 0.0), 0.0);
  EXPECT_EQ(RegularizedIncompleteBeta(2.0, 3.0, 1.0), 1.0);
}

TEST(LogBeta, AgreesWithLgammaAndClosedFormsOnEveryBranch) {
  // Small arguments: lgamma directly. B(2, 3) = 1/12.
  EXPECT_NEAR(LogBeta(2.0, 3.0), std::log(1.0 / 12.0), 1e-15);
  // One large (q >= 10): B(a, 1) = 1 / a, B(a, 2) = 1 / (a (a + 1)); the
  // values are ~14 and ~28 in magnitude, so 1e-15 relative is ~5 ulps.
  for (double a : {10.0, 123.5, 1e6}) {
    ExpectRelNear(LogBeta(a, 1.0), -std::log(a), 1e-15);
    ExpectRelNear(LogBeta(2.0, a), -std::log(a) - std::log1p(a), 1e-15);
  }
  // Both large: mpmath's log B, 25 digits.
  ExpectRelNear(LogBeta(12.5, 3000.25), -81.37021316841859407348915, 1e-15);
  ExpectRelNear(LogBeta(0.5, 500000.0), -5.988816495777464310315311, 1e-15);
  // Against lgamma where that does not cancel much (values ~ 100: 1e-14).
  EXPECT_NEAR(LogBeta(12.0, 30.0), std::lgamma(12.0) + std::lgamma(30.0) - std::lgamma(42.0),
              1e-12);
}

TEST(PairedTTest, HandWorkedExample) {
  // d = 1..5: mean 3, sd sqrt(2.5), se sqrt(0.5), t = 3 / sqrt(0.5) =
  // sqrt(18), df = 4; p = 2 P(T_4 >= sqrt(18)) from the df = 4 closed form.
  absl::StatusOr<PairedTTestResult> r = PairedTTest({2, 4, 6, 8, 10}, {1, 2, 3, 4, 5});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->n, 5);
  EXPECT_EQ(r->df, 4.0);
  EXPECT_DOUBLE_EQ(r->mean, 3.0);
  EXPECT_DOUBLE_EQ(r->sd, std::sqrt(2.5));
  EXPECT_DOUBLE_EQ(r->se, std::sqrt(0.5));
  EXPECT_DOUBLE_EQ(r->t, std::sqrt(18.0));
  EXPECT_NEAR(r->p, 2 * (1 - CdfDf4(std::sqrt(18.0))), 1e-14);
  EXPECT_NEAR(r->p, 0.01323559956368268951952414, 1e-13 * 0.0132);  // mpmath
  // CI: 3 -+ t_{0.975, 4} se (table value to 9 decimals; se < 1).
  EXPECT_NEAR(r->ci_low, 3 - 2.776445105 * std::sqrt(0.5), 5.1e-10);
  EXPECT_NEAR(r->ci_high, 3 + 2.776445105 * std::sqrt(0.5), 5.1e-10);
  EXPECT_EQ(r->confidence, 0.95);
}

TEST(PairedTTest, DegenerateDifferences) {
  // A constant nonzero difference: t = +-inf, p = 0, the CI is the point.
  absl::StatusOr<PairedTTestResult> up = PairedTTest({2, 3, 4}, {1, 2, 3});
  ASSERT_TRUE(up.ok());
  EXPECT_EQ(up->t, INFINITY);
  EXPECT_EQ(up->p, 0.0);
  EXPECT_EQ(up->ci_low, 1.0);
  EXPECT_EQ(up->ci_high, 1.0);
  absl::StatusOr<PairedTTestResult> down = PairedTTest({1, 2, 3}, {2, 3, 4});
  ASSERT_TRUE(down.ok());
  EXPECT_EQ(down->t, -INFINITY);
  EXPECT_EQ(down->p, 0.0);
  // No difference at all: no evidence either way.
  absl::StatusOr<PairedTTestResult> none = PairedTTest({1, 1}, {1, 1});
  ASSERT_TRUE(none.ok());
  EXPECT_EQ(none->t, 0.0);
  EXPECT_EQ(none->p, 1.0);
}

TEST(PairedTTest, TwoPairsUseOneDegreeOfFreedom) {
  // The example: at n = 2 the 95% interval is mean -+ 12.7 se.
  absl::StatusOr<PairedTTestResult> r = PairedTTest({1, 3}, {0, 0});
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->df, 1.0);
  EXPECT_DOUBLE_EQ(r->se, 1.0);
  EXPECT_NEAR(r->ci_high - r->mean, 12.706204736, 5.1e-10);
  // t = 2, df = 1: p = 1 - 2 atan(2) / pi.
  EXPECT_NEAR(r->p, 1 - 2 * std::atan(2.0) / std::numbers::pi, 1e-15);
}

TEST(PairedTTest, BadInputIsInvalidArgument) {
  EXPECT_THAT(PairedTTest({1, 2}, {1}).status().message(), HasSubstr("paired"));
  EXPECT_EQ(PairedTTest({1}, {0}).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(PairedTTest({1}, {0}).status().message(), HasSubstr("at least 2"));
  EXPECT_THAT(PairedTTest({1, NAN}, {0, 0}).status().message(), HasSubstr("pair 1"));
  EXPECT_THAT(PairedTTest({1, 2}, {0, 0}, 1.0).status().message(), HasSubstr("confidence"));
}

TEST(Holm, HandWorkedExample) {
  // p = (0.01, 0.04, 0.03, 0.005), m = 4. Sorted: 0.005, 0.01, 0.03, 0.04;
  // times 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04; running maximum: 0.02, 0.03,
  // 0.06, 0.06. Back in input order: 0.03, 0.06, 0.06, 0.02.
  absl::StatusOr<std::vector<double>> adj = HolmAdjust({0.01, 0.04, 0.03, 0.005});
  ASSERT_TRUE(adj.ok());
  ASSERT_EQ(adj->size(), 4u);
  EXPECT_DOUBLE_EQ((*adj)[0], 0.03);
  EXPECT_DOUBLE_EQ((*adj)[1], 0.06);  // monotone: not 0.04
  EXPECT_DOUBLE_EQ((*adj)[2], 0.06);
  EXPECT_DOUBLE_EQ((*adj)[3], 0.02);
  // At 5%: the first and last are rejected, the middle two are not (the
  // second would be at 0.04 without the step-down's monotonicity).
}

TEST(Holm, ClipsAtOneKeepsTiesAndOneClaimIsUnadjusted) {
  absl::StatusOr<std::vector<double>> adj = HolmAdjust({0.5, 0.6});
  ASSERT_TRUE(adj.ok());
  EXPECT_EQ((*adj)[0], 1.0);  // min(1, 2 * 0.5)
  EXPECT_EQ((*adj)[1], 1.0);  // max(1.0, 0.6)
  absl::StatusOr<std::vector<double>> ties = HolmAdjust({0.02, 0.02, 0.02});
  ASSERT_TRUE(ties.ok());
  for (double a : *ties) EXPECT_DOUBLE_EQ(a, 0.06);
  absl::StatusOr<std::vector<double>> one = HolmAdjust({0.037});
  ASSERT_TRUE(one.ok());
  EXPECT_EQ((*one)[0], 0.037);
  EXPECT_TRUE(HolmAdjust({})->empty());
  EXPECT_THAT(HolmAdjust({0.1, 1.5}).status().message(), HasSubstr("p-value 1"));
  EXPECT_EQ(HolmAdjust({NAN}).status().code(), absl::StatusCode::kInvalidArgument);
}

// The runs a paired t-test needs: the noncentral-t solutions of R's
// pwr.t.test(d, sig.level = 0.05, power = 0.8, type = "paired") are
// n = 198.15 (d = 0.2), 33.37 (d = 0.5) and 14.30 (d = 0.8), so 199, 34 and
// 15 runs. The central-t approximation's own n differs from those by less
// than 0.1 there (it gives 198.1, 33.3 and 14.2 at the chosen n), far from the
// integer boundaries, so the rounded values must agree exactly.
TEST(PairedRunsNeeded, MatchesPublishedPowerAnalysisValues) {
  EXPECT_EQ(PairedRunsNeeded(0.2, 1.0, 0.05, 0.8, 10000), 199);
  EXPECT_EQ(PairedRunsNeeded(-0.5, 1.0, 0.05, 0.8, 10000), 34);  // the sign does not matter
  EXPECT_EQ(PairedRunsNeeded(0.8, 1.0, 0.05, 0.8, 10000), 15);
  // Only the ratio sd / |mean| matters.
  EXPECT_EQ(PairedRunsNeeded(1.5, 3.0, 0.05, 0.8, 10000), 34);
}

TEST(PairedRunsNeeded, IsTheSmallestRunCountThatSatisfiesTheCondition) {
  for (double effect : {0.15, 0.3, 0.45, 1.0, 2.5}) {
    for (double alpha : {0.05, 0.05 / 9}) {
      const int n = PairedRunsNeeded(effect, 1.0, alpha, 0.8, 100000);
      ASSERT_GE(n, 2);
      auto lhs = [&](int k) {
        const double q = StudentTQuantile(1 - alpha / 2, k - 1) + StudentTQuantile(0.8, k - 1);
        return q * q / (effect * effect);
      };
      EXPECT_GE(n, lhs(n)) << effect << " " << alpha;
      if (n > 2) {
        EXPECT_LT(n - 1, lhs(n - 1)) << effect << " " << alpha;
      }
    }
  }
}

TEST(PairedRunsNeeded, CapsZeroSpreadAndBadInput) {
  EXPECT_EQ(PairedRunsNeeded(0.01, 1.0, 0.05, 0.8, 200), 201);  // needs ~78,500
  EXPECT_EQ(PairedRunsNeeded(0.0, 1.0, 0.05, 0.8, 200), 201);
  EXPECT_EQ(PairedRunsNeeded(0.3, 0.0, 0.05, 0.8, 200), 2);
  EXPECT_EQ(PairedRunsNeeded(0.3, 1.0, 0.0, 0.8, 200), -1);
  EXPECT_EQ(PairedRunsNeeded(0.3, 1.0, 0.05, 1.0, 200), -1);
  EXPECT_EQ(PairedRunsNeeded(NAN, 1.0, 0.05, 0.8, 200), -1);
  EXPECT_EQ(PairedRunsNeeded(0.3, -1.0, 0.05, 0.8, 200), -1);
  EXPECT_EQ(PairedRunsNeeded(0.3, 1.0, 0.05, 0.8, 1), -1);
}

}  // namespace
}  // namespace rpgpe
