#include "common/statistics.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kLnSqrt2Pi = 0.918938533204672741780329736406;  // log(sqrt(2 pi))

// lgamma(x) - ((x - 1/2) log x - x + log sqrt(2 pi)) for x >= 10: the
// Stirling series up to x^-13; the first omitted term, 3617 / (122400
// x^15), is below 3e-17 at x = 10.
double LogGammaCorrection(double x) {
  const double r = 1.0 / x;
  const double r2 = r * r;
  return r * (1.0 / 12 +
              r2 * (-1.0 / 360 +
                    r2 * (1.0 / 1260 +
                          r2 * (-1.0 / 1680 +
                                r2 * (1.0 / 1188 + r2 * (-691.0 / 360360 + r2 * (1.0 / 156)))))));
}

// The continued fraction of I_x(a, b) (Numerical Recipes' betacf, modified
// Lentz), to be used for x < (a + 1) / (a + b + 2) where it converges
// quickly. NaN when it has not converged after kMaxSteps.
double BetaContinuedFraction(double a, double b, double x) {
  constexpr double kTiny = 1e-300;
  constexpr double kEps = 1e-15;
  constexpr int kMaxSteps = 1000000;
  const double qab = a + b, qap = a + 1, qam = a - 1;
  double c = 1.0;
  double d = 1.0 - qab * x / qap;
  if (std::abs(d) < kTiny) d = kTiny;
  d = 1.0 / d;
  double h = d;
  for (int m = 1; m <= kMaxSteps; ++m) {
    const int m2 = 2 * m;
    double aa = m * (b - m) * x / ((qam + m2) * (a + m2));
    d = 1.0 + aa * d;
    if (std::abs(d) < kTiny) d = kTiny;
    c = 1.0 + aa / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1.0 / d;
    h *= d * c;
    aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
    d = 1.0 + aa * d;
    if (std::abs(d) < kTiny) d = kTiny;
    c = 1.0 + aa / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1.0 / d;
    const double del = d * c;
    h *= del;
    if (std::abs(del - 1.0) < kEps) return h;
  }
  return kNaN;
}

// I_x(a, b) given x, y = 1 - x and their logarithms, each computed by the
// caller without cancellation.
double IncompleteBeta(double a, double b, double x, double y, double log_x, double log_y) {
  if (x <= 0.0) return 0.0;
  if (y <= 0.0) return 1.0;
  const double log_front = a * log_x + b * log_y - LogBeta(a, b);
  if (x < (a + 1) / (a + b + 2)) {
    return std::exp(log_front) * BetaContinuedFraction(a, b, x) / a;
  }
  return 1.0 - std::exp(log_front) * BetaContinuedFraction(b, a, y) / b;
}

}  // namespace

double LogBeta(double a, double b) {
  if (!(a > 0.0) || !(b > 0.0)) return kNaN;
  const double p = std::min(a, b);
  const double q = std::max(a, b);
  if (p >= 10.0) {
    // Both large: Stirling for all three gammas.
    const double corr = LogGammaCorrection(p) + LogGammaCorrection(q) - LogGammaCorrection(p + q);
    return -0.5 * std::log(q) + kLnSqrt2Pi + corr + (p - 0.5) * std::log(p / (p + q)) +
           q * std::log1p(-p / (p + q));
  }
  if (q >= 10.0) {
    // q large: Stirling for Gamma(q) / Gamma(p + q).
    const double corr = LogGammaCorrection(q) - LogGammaCorrection(p + q);
    return std::lgamma(p) + corr + p - p * std::log(p + q) + (q - 0.5) * std::log1p(-p / (p + q));
  }
  return std::lgamma(p) + std::lgamma(q) - std::lgamma(p + q);
}

double RegularizedIncompleteBeta(double a, double b, double x) {
  if (!(a > 0.0) || !(b > 0.0) || !(x >= 0.0 && x <= 1.0)) return kNaN;
  if (x == 0.0) return 0.0;
  if (x == 1.0) return 1.0;
  return IncompleteBeta(a, b, x, 1.0 - x, std::log(x), std::log1p(-x));
}

double StudentTTwoSidedP(double t, double df) {
  if (!(df > 0.0) || std::isnan(t)) return kNaN;
  if (std::isinf(t)) return 0.0;
  if (t == 0.0) return 1.0;
  // P(|T| >= |t|) = I_x(df / 2, 1 / 2) with x = df / (df + t^2); 1 - x =
  // t^2 / (df + t^2) and log x = -log1p(t^2 / df) are taken directly.
  const double t2 = t * t;
  const double x = df / (df + t2);
  const double y = t2 / (df + t2);
  const double log_x = -std::log1p(t2 / df);
  const double log_y = std::log(y);
  return IncompleteBeta(0.5 * df, 0.5, x, y, log_x, log_y);
}

double StudentTCdf(double t, double df) {
  if (!(df > 0.0) || std::isnan(t)) return kNaN;
  const double tail = 0.5 * StudentTTwoSidedP(t, df);  // P(T >= |t|)
  return t < 0 ? tail : 1.0 - tail;
}

double StudentTQuantile(double p, double df) {
  if (!(df > 0.0) || !(p > 0.0 && p < 1.0)) return kNaN;
  if (p == 0.5) return 0.0;
  // Solve P(|T| >= t) = target for t > 0; 1 - p is exact for p >= 1/2.
  const double target = p < 0.5 ? 2.0 * p : 2.0 * (1.0 - p);
  double lo = 0.0, hi = 1.0;
  while (StudentTTwoSidedP(hi, df) > target) {
    lo = hi;
    hi *= 2.0;
    if (std::isinf(hi)) return p < 0.5 ? -hi : hi;
  }
  // Bisection until lo and hi are adjacent doubles.
  for (int step = 0; step < 2200; ++step) {
    const double mid = lo + 0.5 * (hi - lo);
    if (mid <= lo || mid >= hi) break;
    if (StudentTTwoSidedP(mid, df) > target) {
      lo = mid;
    } else {
      hi = mid;
    }
  }
  const double t = lo + 0.5 * (hi - lo);
  return p < 0.5 ? -t : t;
}

absl::StatusOr<PairedTTestResult> PairedTTest(const std::vector<double>& a,
                                              const std::vector<double>& b, double confidence) {
  if (a.size() != b.size()) {
    return absl::InvalidArgumentError(absl::StrCat("paired t-test: a has ", a.size(),
                                                   " values and b ", b.size(),
                                                   "; the samples must be paired"));
  }
  if (a.size() < 2) {
    return absl::InvalidArgumentError(
        absl::StrCat("paired t-test: needs at least 2 pairs, got ", a.size()));
  }
  if (!(confidence > 0.0 && confidence < 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("paired t-test: confidence must be in (0, 1), got ", confidence));
  }
  std::vector<double> d(a.size());
  for (size_t i = 0; i < a.size(); ++i) {
    if (!std::isfinite(a[i]) || !std::isfinite(b[i])) {
      return absl::InvalidArgumentError(
          absl::StrCat("paired t-test: pair ", i, " is not finite (", a[i], ", ", b[i], ")"));
    }
    d[i] = a[i] - b[i];
  }
  PairedTTestResult r;
  r.n = static_cast<int>(d.size());
  r.confidence = confidence;
  r.df = r.n - 1;
  r.mean = std::accumulate(d.begin(), d.end(), 0.0) / r.n;
  double ss = 0.0;
  for (double x : d) ss += (x - r.mean) * (x - r.mean);
  r.sd = std::sqrt(ss / (r.n - 1));
  r.se = r.sd / std::sqrt(static_cast<double>(r.n));
  if (r.se == 0.0) {
    r.t = r.mean == 0.0 ? 0.0 : std::copysign(std::numeric_limits<double>::infinity(), r.mean);
  } else {
    r.t = r.mean / r.se;
  }
  r.p = StudentTTwoSidedP(r.t, r.df);
  const double q = StudentTQuantile(1.0 - 0.5 * (1.0 - confidence), r.df);
  r.ci_low = r.mean - q * r.se;
  r.ci_high = r.mean + q * r.se;
  return r;
}

int PairedRunsNeeded(double mean, double sd, double alpha, double power, int max_runs) {
  if (!(alpha > 0.0 && alpha < 1.0) || !(power > 0.0 && power < 1.0) || max_runs < 2 ||
      !std::isfinite(mean) || !(sd >= 0.0) || !std::isfinite(sd)) {
    return -1;
  }
  if (mean == 0.0) return max_runs + 1;
  if (sd == 0.0) return 2;
  const double ratio = sd / std::fabs(mean);
  for (int n = 2; n <= max_runs; ++n) {
    const double df = n - 1;
    const double q =
        (StudentTQuantile(1.0 - 0.5 * alpha, df) + StudentTQuantile(power, df)) * ratio;
    if (n >= q * q) return n;
  }
  return max_runs + 1;
}

absl::StatusOr<std::vector<double>> HolmAdjust(const std::vector<double>& p) {
  for (size_t i = 0; i < p.size(); ++i) {
    if (!(p[i] >= 0.0 && p[i] <= 1.0)) {
      return absl::InvalidArgumentError(
          absl::StrCat("Holm adjustment: p-value ", i, " must be in [0, 1], got ", p[i]));
    }
  }
  const size_t m = p.size();
  std::vector<size_t> order(m);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](size_t i, size_t j) { return p[i] < p[j]; });
  std::vector<double> adjusted(m);
  double running = 0.0;
  for (size_t rank = 0; rank < m; ++rank) {
    const size_t i = order[rank];
    running = std::max(running, std::min(1.0, static_cast<double>(m - rank) * p[i]));
    adjusted[i] = running;
  }
  return adjusted;
}

}  // namespace rpgpe
