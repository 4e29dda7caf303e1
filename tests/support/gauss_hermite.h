// Gauss-Hermite quadrature for N(0, 1) (probabilists' Hermite polynomials),
// shared by the estimator tests that check against closed forms.
#ifndef RPGPE_TESTS_SUPPORT_GAUSS_HERMITE_H_
#define RPGPE_TESTS_SUPPORT_GAUSS_HERMITE_H_

#include <Eigen/Dense>
#include <cmath>

namespace rpgpe::quadrature {

struct Rule1d {
  Eigen::VectorXd x;  // n nodes
  Eigen::VectorXd w;  // n weights, sum 1
};

// The n-point Gauss rule for the standard normal, exact for polynomials of
// degree <= 2n - 1. Golub-Welsch (eigenvalues of the Jacobi matrix of the
// orthonormal Hermite polynomials p_k = He_k / sqrt(k!): zero diagonal,
// off-diagonal sqrt(k)), then Newton-polished on p_n (p_n' = sqrt(n) p_{n-1})
// and weighted by the Christoffel function w = 1 / sum_{k<n} p_k(x)^2.
inline Rule1d GaussHermite(int n) {
  Eigen::VectorXd diagonal = Eigen::VectorXd::Zero(n), sub(n - 1);
  for (int k = 1; k < n; ++k) sub[k - 1] = std::sqrt(static_cast<double>(k));
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> solver;
  solver.computeFromTridiagonal(diagonal, sub, Eigen::EigenvaluesOnly);
  Rule1d rule{solver.eigenvalues(), Eigen::VectorXd(n)};
  for (int i = 0; i < n; ++i) {
    double& x = rule.x[i];
    double christoffel = 0.0;
    for (int iteration = 0; iteration < 4; ++iteration) {
      double previous = 0.0, current = 1.0;  // p_{-1}, p_0
      christoffel = 1.0;
      for (int k = 0; k < n; ++k) {
        const double next = (x * current - std::sqrt(static_cast<double>(k)) * previous) /
                            std::sqrt(static_cast<double>(k + 1));
        previous = current;
        current = next;
        if (k + 1 < n) christoffel += current * current;
      }
      // Now current = p_n(x), previous = p_{n-1}(x).
      if (iteration < 3) x -= current / (std::sqrt(static_cast<double>(n)) * previous);
    }
    rule.w[i] = 1.0 / christoffel;
  }
  rule.w /= rule.w.sum();
  return rule;
}

// GaussHermite(n) symmetrised: x_{n-1-j} = -x_j with equal weights, so that
// pairing every node with its mirror stays on the rule (antithetic pairs).
inline Rule1d SymmetricGaussHermite(int n) {
  Rule1d rule = GaussHermite(n);
  for (int i = 0; i < n / 2; ++i) {
    const double x = 0.5 * (rule.x[n - 1 - i] - rule.x[i]);
    const double w = 0.5 * (rule.w[n - 1 - i] + rule.w[i]);
    rule.x[i] = -x;
    rule.x[n - 1 - i] = x;
    rule.w[i] = rule.w[n - 1 - i] = w;
  }
  rule.w /= rule.w.sum();
  return rule;
}

}  // namespace rpgpe::quadrature

#endif  // RPGPE_TESTS_SUPPORT_GAUSS_HERMITE_H_
