// Built with -ffp-contract=off (common/CMakeLists.txt): an a * b + c must stay
// two rounded operations, never become one fused multiply-add.
#include "common/portable_math.h"

#include <cmath>

namespace rpgpe {
namespace {

// ln 2 split as in fdlibm: kLn2Hi has 32 significant bits, so e * kLn2Hi is
// exact for |e| < 2^21.
constexpr double kLn2Hi = 6.93147180369123816490e-01;
constexpr double kLn2Lo = 1.90821492927058770002e-10;
constexpr double kSqrtHalf = 0.70710678118654752440;
constexpr double kHalfPi = 1.57079632679489661923;

// Horner's rule, highest degree first: c[0] x^(N-1) + ... + c[N-1], as
// r = r * x + c[i], each step one rounded multiply and one rounded add. A
// negative coefficient gives the same bits as subtracting its magnitude.
template <int N>
double Horner(double x, const double (&c)[N]) {
  double r = c[0];
  for (int i = 1; i < N; ++i) r = r * x + c[i];
  return r;
}

// R / s^2 in s^2: 2 / (2k + 1) for k = 11 down to 1.
constexpr double kLogSeries[] = {2.0 / 23.0, 2.0 / 21.0, 2.0 / 19.0, 2.0 / 17.0,
                                 2.0 / 15.0, 2.0 / 13.0, 2.0 / 11.0, 2.0 / 9.0,
                                 2.0 / 7.0,  2.0 / 5.0,  2.0 / 3.0};
// (x - sin x) / x^3 in x^2: -1/17!, 1/15!, ..., -1/5!, 1/3!.
constexpr double kSinSeries[] = {
    -1.0 / 355687428096000.0, 1.0 / 1307674368000.0, -1.0 / 6227020800.0, 1.0 / 39916800.0,
    -1.0 / 362880.0,          1.0 / 5040.0,          -1.0 / 120.0,        1.0 / 6.0};
// (cos x - 1) / x^2 in x^2: 1/16!, -1/14!, ..., 1/4!, -1/2!.
constexpr double kCosSeries[] = {
    1.0 / 20922789888000.0, -1.0 / 87178291200.0, 1.0 / 479001600.0, -1.0 / 3628800.0,
    1.0 / 40320.0,          -1.0 / 720.0,         1.0 / 24.0,        -1.0 / 2.0};

}  // namespace

double PortableLog(double x) {
  // x = m 2^e with m in [sqrt(1/2), sqrt(2)); frexp is exact.
  int e = 0;
  double m = std::frexp(x, &e);  // m in [1/2, 1)
  if (m < kSqrtHalf) {
    m = m * 2.0;  // exact
    e = e - 1;
  }
  // With f = m - 1 (exact, by Sterbenz) and s = f / (2 + f):
  //   log m = 2 atanh s = 2s + s R,  R = 2 s^2 / 3 + 2 s^4 / 5 + ...,
  // and since 2s = f - s f = f - hfsq + s hfsq with hfsq = f^2 / 2,
  //   log m = f - (hfsq - s (hfsq + R))      (as in fdlibm's e_log.c),
  // so the rounding errors of s and R only touch the small correction terms.
  // |s| < 0.1716, so s^2 < 0.0295 and the series to s^22 leaves < 1e-19.
  const double f = m - 1.0;
  const double s = f / (2.0 + f);
  const double z = s * s;
  const double r = Horner(z, kLogSeries) * z;
  const double hfsq = 0.5 * f * f;
  const double de = static_cast<double>(e);
  return de * kLn2Hi - ((hfsq - (s * (hfsq + r) + de * kLn2Lo)) - f);
}

void PortableCosSinTwoPi(double u, double* cos_out, double* sin_out) {
  // 2 pi u = (q + r) pi / 2 with q an integer and r in [-1/2, 1/2]: every
  // step here is exact for u in [0, 1).
  const double t = u * 4.0;
  double q = std::floor(t);
  double r = t - q;
  if (r > 0.5) {
    r = r - 1.0;
    q = q + 1.0;
  }
  const double x = r * kHalfPi;  // |x| <= pi / 4
  const double x2 = x * x;
  // Taylor series; on |x| <= pi/4 the first omitted terms are below 1e-18.
  const double sp = Horner(x2, kSinSeries);
  const double sin_x = x - x * (x2 * sp);
  const double cp = Horner(x2, kCosSeries);
  const double cos_x = 1.0 + x2 * cp;
  // Rotate by q quarter turns.
  switch (static_cast<int>(q) & 3) {
    case 0:
      *cos_out = cos_x;
      *sin_out = sin_x;
      break;
    case 1:
      *cos_out = -sin_x;
      *sin_out = cos_x;
      break;
    case 2:
      *cos_out = -cos_x;
      *sin_out = -sin_x;
      break;
    default:
      *cos_out = sin_x;
      *sin_out = -cos_x;
      break;
  }
}

}  // namespace rpgpe
