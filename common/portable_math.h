// Elementary functions built from correctly rounded IEEE-754 operations only
// (+, -, *, /, sqrt, and the exact frexp and floor), with floating-point
// contraction off, so that every platform, compiler and language that follows
// the same sequence of operations gets the same bits. glibc's log, sin and cos
// are not correctly rounded and differ between versions, and numpy's SIMD
// versions differ again; the random streams (common/random.h) therefore use
// these instead. The Python SDK (python/rpgpe/_random.py) is a line for
// line port: change both or neither.
//
// Accuracy (tests/random_test.cc checks it against long double libm): within
// 1 ulp of the exact value for log (faithful); within 2 ulp of 1 (4.4e-16)
// absolute for the cosine and sine.
#ifndef RPGPE_COMMON_PORTABLE_MATH_H_
#define RPGPE_COMMON_PORTABLE_MATH_H_

namespace rpgpe {

// Natural logarithm of a positive, finite, normal x. Not for 0, negatives,
// subnormals, infinities or NaN (the callers' inputs are in (0, 1)).
double PortableLog(double x);

// cos(2 pi u) and sin(2 pi u) for u in [0, 1). The angle is reduced exactly
// (4u, its integer part and the remainder are exact), so there is no large
// argument reduction error.
void PortableCosSinTwoPi(double u, double* cos_out, double* sin_out);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_PORTABLE_MATH_H_
