// Test support: what the numerical tests share to state their tolerances (unit roundoff,
// Higham's gamma_k) and to write a search distribution down.
#ifndef RPGPE_TESTS_SUPPORT_NUMERICS_H_
#define RPGPE_TESTS_SUPPORT_NUMERICS_H_

#include <Eigen/Core>
#include <limits>
#include <utility>

#include "common/search_distribution.h"

namespace rpgpe::testing {

// The unit roundoff of binary64, u = 2^-53.
inline constexpr double kU = std::numeric_limits<double>::epsilon() / 2;

// Higham's gamma_k = k u / (1 - k u): the relative error bound of k roundings.
inline double Gamma(double k) { return k * kU / (1.0 - k * kU); }

// The distribution with mean eta and standard deviations tau (both d x 1).
inline SearchDistribution Dist(Eigen::VectorXd eta, Eigen::VectorXd tau) {
  SearchDistribution dist;
  dist.eta = std::move(eta);
  dist.tau = std::move(tau);
  return dist;
}

}  // namespace rpgpe::testing

#endif  // RPGPE_TESTS_SUPPORT_NUMERICS_H_
