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
  double r = 2.0 / 23.0;
  r = r * z + 2.0 / 21.0;
  r = r * z + 2.0 / 19.0;
  r = r * z + 2.0 / 17.0;
  r = r * z + 2.0 / 15.0;
  r = r * z + 2.0 / 13.0;
  r = r * z + 2.0 / 11.0;
  r = r * z + 2.0 / 9.0;
  r = r * z + 2.0 / 7.0;
  r = r * z + 2.0 / 5.0;
  r = r * z + 2.0 / 3.0;
  r = r * z;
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
  double sp = -1.0 / 355687428096000.0;  // -1/17!
  sp = sp * x2 + 1.0 / 1307674368000.0;  // 1/15!
  sp = sp * x2 - 1.0 / 6227020800.0;     // 1/13!
  sp = sp * x2 + 1.0 / 39916800.0;       // 1/11!
  sp = sp * x2 - 1.0 / 362880.0;         // 1/9!
  sp = sp * x2 + 1.0 / 5040.0;           // 1/7!
  sp = sp * x2 - 1.0 / 120.0;            // 1/5!
  sp = sp * x2 + 1.0 / 6.0;              // 1/3!
  const double sin_x = x - x * (x2 * sp);
  double cp = 1.0 / 20922789888000.0;  // 1/16!
  cp = cp * x2 - 1.0 / 87178291200.0;  // 1/14!
  cp = cp * x2 + 1.0 / 479001600.0;    // 1/12!
  cp = cp * x2 - 1.0 / 3628800.0;      // 1/10!
  cp = cp * x2 + 1.0 / 40320.0;        // 1/8!
  cp = cp * x2 - 1.0 / 720.0;          // 1/6!
  cp = cp * x2 + 1.0 / 24.0;           // 1/4!
  cp = cp * x2 - 1.0 / 2.0;            // 1/2!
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
