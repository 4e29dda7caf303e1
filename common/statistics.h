// Statistics for paired comparisons: the Student t distribution (CDF,
// two-sided p-value, quantile), the paired t-test with its confidence
// interval, and the Holm-Bonferroni adjustment of a family of p-values.
// Pure numerics (no gRPC), used by `rpgpe experiment` (experiments/experiment.h).
//
// Accuracy (what tests/statistics_test.cc checks against closed forms and
// published tables):
//   - RegularizedIncompleteBeta: the continued fraction (modified Lentz) is
//     run until a step changes it by less than 1e-15 relative, with the
//     prefactor x^a (1-x)^b / B(a, b) taken in logs (LogBeta below). It
//     needs O(sqrt(max(a, b))) steps near its switch point x = (a + 1) /
//     (a + b + 2), and its rounding grows with them: the relative error of
//     the two-sided p-value, measured against mpmath at 40 digits for t =
//     0.5, 2 and 5, is below 1e-14 for df <= 1000, below 1e-12 for df <= 1e5
//     and 2e-11 at df = 1e6. The experiments use df = runs - 1 <= 9999.
//   - StudentTQuantile: bisection of the CDF to adjacent doubles, so its
//     error is the CDF's relative error times tail / density (0.43 for the
//     97.5% point at large df, 1 at df = 1).
#ifndef RPGPE_COMMON_STATISTICS_H_
#define RPGPE_COMMON_STATISTICS_H_

#include <vector>

#include "absl/status/statusor.h"

namespace rpgpe {

// log B(a, b) = lgamma(a) + lgamma(b) - lgamma(a + b) for a, b > 0, taken
// without cancellation when a or b is large (Stirling's series for the
// large arguments). NaN outside the domain.
double LogBeta(double a, double b);

// The regularized incomplete beta function I_x(a, b), a, b > 0, x in
// [0, 1]. NaN outside the domain.
double RegularizedIncompleteBeta(double a, double b, double x);

// The Student t distribution with df > 0 degrees of freedom (df may be
// fractional). NaN for df <= 0 or a NaN argument.
//   StudentTCdf(t, df)       P(T <= t)
//   StudentTTwoSidedP(t, df) P(|T| >= |t|) (1 at t = 0, 0 at t = +-inf),
//                            taken directly (no 1 - CDF cancellation)
//   StudentTQuantile(p, df)  the t with P(T <= t) = p, p in (0, 1)
double StudentTCdf(double t, double df);
double StudentTTwoSidedP(double t, double df);
double StudentTQuantile(double p, double df);

// The paired t-test of H0: mean(a - b) = 0 against a two-sided
// alternative, with the confidence interval of the mean difference.
struct PairedTTestResult {
  int n = 0;            // pairs
  double mean = 0.0;    // mean of d = a - b
  double sd = 0.0;      // sample standard deviation of d (n - 1 denominator)
  double se = 0.0;      // sd / sqrt(n)
  double t = 0.0;       // mean / se; +-inf when se = 0 and mean != 0, 0 when both are 0
  double df = 0.0;      // n - 1
  double p = 1.0;       // two-sided p-value P(|T_df| >= |t|)
  double ci_low = 0.0;  // mean -+ StudentTQuantile(1 - (1 - confidence) / 2, df) * se
  double ci_high = 0.0;
  double confidence = 0.95;
};

// InvalidArgument when the sizes differ, there are fewer than 2 pairs, a
// value is not finite or confidence is not in (0, 1).
absl::StatusOr<PairedTTestResult> PairedTTest(const std::vector<double>& a,
                                              const std::vector<double>& b,
                                              double confidence = 0.95);

// Paired runs needed to resolve a mean difference: the smallest n in
// [2, max_runs] with
//   n >= ((t_{1 - alpha/2, n-1} + t_{power, n-1}) sd / |mean|)^2,
// the usual t approximation to the power of the two-sided paired t-test at
// level alpha (it matches the noncentral-t solution rounded up for effect
// sizes |mean| / sd of 0.2 to 0.8 at alpha = 0.05, power = 0.8). Returns
// max_runs + 1 when no n <= max_runs suffices (mean = 0 included), 2 when
// sd = 0 and mean != 0. Requires alpha and power in (0, 1), max_runs >= 2,
// finite mean and sd >= 0; otherwise returns -1.
int PairedRunsNeeded(double mean, double sd, double alpha, double power, int max_runs);

// Holm's step-down adjustment of m p-values (in any order; the result is in
// the same order): with p_(1) <= ... <= p_(m) sorted ascending,
// adjusted_(i) = max_{j <= i} min(1, (m - j + 1) p_(j)). Rejecting where
// adjusted < alpha controls the family-wise error rate at alpha. Ties keep
// their input order (the adjusted values of tied p are equal either way).
// InvalidArgument naming the index when a p-value is not in [0, 1].
absl::StatusOr<std::vector<double>> HolmAdjust(const std::vector<double>& p);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_STATISTICS_H_
