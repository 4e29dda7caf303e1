// Specification of the PGPE / R-PGPE estimators (common/estimator.h).
//
// Three kinds of check, each with its own tolerance argument:
//  * Monte Carlo (unbiasedness, variance reduction): many independent batches
//    at a fixed seed, compared with closed forms within 5 standard errors
//    estimated from the batches (plus, for the baseline, a derived O(1/N)
//    bias bound).
//  * Population identities: with tensor Gauss-Hermite nodes as thetas and the
//    quadrature weights as sample weights, every weighted average the
//    estimator forms is an exact expectation (the integrands are polynomials
//    of low enough degree), so grad V must equal the derivative of V(rho),
//    which we take by finite differences that are exact for the function class
//    (zero truncation error); only rounding remains.
//  * Against naive re-implementations of the same formulas on random batches.
//
// Rounding bounds follow Higham (Accuracy and Stability of Numerical
// Algorithms, ch. 3): a value computed with at most k roundings along any path
// of the expression tree (recursive sums of N terms count N) differs from its
// exact value by at most gamma_k = k u / (1 - k u) times the same expression
// evaluated on absolute values, subtractions turned into additions. The
// `Majorants` helper below evaluates those absolute-value expressions.
#include "common/estimator.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "common/names.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/support/gauss_hermite.h"
#include "tests/support/numerics.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::Dist;
using ::rpgpe::testing::Gamma;
using ::rpgpe::testing::kU;

using ::testing::HasSubstr;

// ---------------------------------------------------------------------------
// Polynomial returns R(theta) = sum_t c_t prod_k theta_k^{p_tk}.

struct PolynomialReturn {
  struct Term {
    double coefficient;
    std::vector<int> powers;  // one per coordinate
  };
  std::vector<Term> terms;

  double operator()(const Eigen::VectorXd& theta) const {
    double sum = 0.0;
    for (const Term& t : terms) {
      double product = t.coefficient;
      for (int k = 0; k < theta.size(); ++k) {
        for (int p = 0; p < t.powers[k]; ++p) product *= theta[k];
      }
      sum += product;
    }
    return sum;
  }
  // The same expression on absolute values: sum_t |c_t| prod_k |theta_k|^p.
  double Abs(const Eigen::VectorXd& theta_abs) const {
    PolynomialReturn abs = *this;
    for (Term& t : abs.terms) t.coefficient = std::abs(t.coefficient);
    return abs(theta_abs.cwiseAbs());
  }
  // Largest power of any single coordinate.
  int DegreeIn(int k) const {
    int degree = 0;
    for (const Term& t : terms) degree = std::max(degree, t.powers[k]);
    return degree;
  }
  Eigen::VectorXd Evaluate(const RowMatrix& thetas) const {
    Eigen::VectorXd r(thetas.rows());
    for (Eigen::Index n = 0; n < thetas.rows(); ++n) r[n] = (*this)(thetas.row(n).transpose());
    return r;
  }
};

// The coupled return of the variance-gradient tests (d = 2):
//   R = 1 + theta_1 + 0.5 theta_2 + 0.3 theta_1 theta_2 + 0.2 theta_1^2.
PolynomialReturn CoupledReturn() {
  return {{{1.0, {0, 0}}, {1.0, {1, 0}}, {0.5, {0, 1}}, {0.3, {1, 1}}, {0.2, {2, 0}}}};
}

// R = c - sum_i a_i (theta_i - m_i)^2 in d = 2, expanded:
//   c - sum_i a_i m_i^2 + sum_i 2 a_i m_i theta_i - sum_i a_i theta_i^2.
// J(rho) = c - sum_i a_i ((eta_i - m_i)^2 + tau_i^2), so
//   dJ/d eta_i = -2 a_i (eta_i - m_i),  dJ/d tau_i = -2 a_i tau_i.
struct Quadratic {
  double c;
  Eigen::Vector2d a, m;

  PolynomialReturn Return() const {
    return {{{c - a[0] * m[0] * m[0] - a[1] * m[1] * m[1], {0, 0}},
             {2 * a[0] * m[0], {1, 0}},
             {2 * a[1] * m[1], {0, 1}},
             {-a[0], {2, 0}},
             {-a[1], {0, 2}}}};
  }
  Eigen::VectorXd GradJ(const SearchDistribution& dist) const {
    Eigen::VectorXd g(4);
    g.head(2) = -2.0 * a.array() * (dist.eta.array() - m.array());
    g.tail(2) = -2.0 * a.array() * dist.tau.array();
    return g;
  }
};

// Gauss-Hermite quadrature for N(0, 1): tests/support/gauss_hermite.h.
using quadrature::GaussHermite;
using quadrature::Rule1d;

// Tensor-product rule for p(theta | rho): Q = n^d nodes theta = eta + tau .* x.
// Exact for integrands whose degree in each x_k is <= 2n - 1.
struct Quadrature {
  RowMatrix x;              // Q x d standard nodes
  RowMatrix thetas;         // Q x d
  Eigen::VectorXd weights;  // Q
  int n1d = 0;
};

Quadrature TensorGaussHermite(const SearchDistribution& dist, const Rule1d& rule) {
  const int d = dist.dim(), n = static_cast<int>(rule.x.size());
  int q = 1;
  for (int k = 0; k < d; ++k) q *= n;
  Quadrature quad{RowMatrix(q, d), RowMatrix(q, d), Eigen::VectorXd(q), n};
  for (int i = 0; i < q; ++i) {
    int rest = i;
    quad.weights[i] = 1.0;
    for (int k = 0; k < d; ++k) {
      const int j = rest % n;
      rest /= n;
      quad.x(i, k) = rule.x[j];
      quad.thetas(i, k) = dist.eta[k] + dist.tau[k] * rule.x[j];
      quad.weights[i] *= rule.w[j];
    }
  }
  return quad;
}

// 12 nodes: exact up to degree 23 in each coordinate. The highest degree any
// test integrates is 12 (the (R - b)^2 |g|^4 of the bias bound); the variance
// gradient needs 10 (see ExactVarianceGradient tests).
constexpr int kNodes = 12;

// ---------------------------------------------------------------------------
// Rounding majorants.

// Absolute-value versions of the quantities the estimator forms, given
// absolute versions z_abs (N x d) of the standardised noise and r_abs (N) of
// the returns minus baseline:
//   g_abs = (z/tau, (z^2 + 1)/tau),  h_abs = (1/tau^2, (1 + 3 z^2)/tau^2),
//   m_abs = 2 z / tau^2 (the eta/tau mixed second derivative),
//   a_j = E_w[r_abs g_abs_j]  (majorises |J_j| and sets its error scale).
struct Majorants {
  double second = 0.0;       // sum_j E_w[r_abs^2 g_abs_j^2]
  double baseline = 0.0;     // E_w[r_abs |g_abs|^2]: numerator scale of b-hat
  double score_norm2 = 0.0;  // E_w[|g_abs|^2]
  Eigen::VectorXd grad_v;    // 2d: E_w[r^2 (g_i |g|^2 + 2 sum_j g_j |H_ij|)
                             //      + 2 r (g_i sum_j g_j a_j + sum_j |H_ij| a_j)]
};

Majorants ComputeMajorants(const SearchDistribution& dist, const RowMatrix& z_abs,
                           const Eigen::VectorXd& r_abs, const Eigen::VectorXd& w) {
  const int d = dist.dim();
  const Eigen::Index n = z_abs.rows();
  auto scores = [&](Eigen::Index row, Eigen::VectorXd* g, Eigen::VectorXd* h, Eigen::VectorXd* m) {
    g->resize(2 * d);
    h->resize(2 * d);
    m->resize(d);
    for (int k = 0; k < d; ++k) {
      const double z = z_abs(row, k), tau = dist.tau[k];
      (*g)[k] = z / tau;
      (*g)[d + k] = (z * z + 1.0) / tau;
      (*h)[k] = 1.0 / (tau * tau);
      (*h)[d + k] = (1.0 + 3.0 * z * z) / (tau * tau);
      (*m)[k] = 2.0 * z / (tau * tau);
    }
  };
  Majorants out;
  Eigen::VectorXd a = Eigen::VectorXd::Zero(2 * d), g, h, m;
  for (Eigen::Index row = 0; row < n; ++row) {
    scores(row, &g, &h, &m);
    a += w[row] * r_abs[row] * g;
    out.second += w[row] * r_abs[row] * r_abs[row] * g.squaredNorm();
    out.baseline += w[row] * r_abs[row] * g.squaredNorm();
    out.score_norm2 += w[row] * g.squaredNorm();
  }
  out.grad_v = Eigen::VectorXd::Zero(2 * d);
  for (Eigen::Index row = 0; row < n; ++row) {
    scores(row, &g, &h, &m);
    const double r = r_abs[row], norm2 = g.squaredNorm(), s = g.dot(a);
    for (int k = 0; k < d; ++k) {
      const int e = k, t = d + k;  // eta_k, tau_k
      out.grad_v[e] += w[row] * (r * r * (g[e] * norm2 + 2.0 * (g[e] * h[e] + g[t] * m[k])) +
                                 2.0 * r * (g[e] * s + h[e] * a[e] + m[k] * a[t]));
      out.grad_v[t] += w[row] * (r * r * (g[t] * norm2 + 2.0 * (g[t] * h[t] + g[e] * m[k])) +
                                 2.0 * r * (g[t] * s + h[t] * a[t] + m[k] * a[e]));
    }
  }
  return out;
}

// Majorants for a quadrature batch: the expression chain starts at the
// standard nodes x, so theta = eta + tau x has absolute version |eta| + tau|x|,
// z = (theta - eta) / tau has |x| + 2|eta| / tau, and r = R(theta) - b has
// R.Abs(|eta| + tau |x|) + |b|.
Majorants QuadratureMajorants(const SearchDistribution& dist, const Quadrature& quad,
                              const PolynomialReturn& R, double b) {
  const int d = dist.dim();
  RowMatrix z_abs(quad.x.rows(), d);
  Eigen::VectorXd r_abs(quad.x.rows());
  for (Eigen::Index i = 0; i < quad.x.rows(); ++i) {
    Eigen::VectorXd theta_abs(d);
    for (int k = 0; k < d; ++k) {
      const double x = std::abs(quad.x(i, k));
      theta_abs[k] = std::abs(dist.eta[k]) + dist.tau[k] * x;
      z_abs(i, k) = x + 2.0 * std::abs(dist.eta[k]) / dist.tau[k];
    }
    r_abs[i] = R.Abs(theta_abs) + std::abs(b);
  }
  return ComputeMajorants(dist, z_abs, r_abs, quad.weights);
}

// Majorants for a batch of given thetas and returns. Here theta, eta and R are
// exact inputs, so the leaf subtractions z = (theta - eta) / tau and
// r = R - b (the estimator's own b-hat, used by both sides) carry only their
// own few roundings relative to |z| and |r|: their absolute versions are |z|
// and |R - b|.
Majorants BatchMajorants(const SearchDistribution& dist, const RowMatrix& thetas,
                         const Eigen::VectorXd& returns, double b, const Eigen::VectorXd& w) {
  RowMatrix z_abs(thetas.rows(), thetas.cols());
  for (Eigen::Index i = 0; i < thetas.rows(); ++i) {
    for (int k = 0; k < dist.dim(); ++k) {
      z_abs(i, k) = std::abs(thetas(i, k) - dist.eta[k]) / dist.tau[k];
    }
  }
  return ComputeMajorants(dist, z_abs, (returns.array() - b).abs().matrix(), w);
}

// Rounding path lengths. Per sample the estimator forms theta (quadrature: 2
// roundings), R (<= 10), r (1), z (3), g and h (3), the weighted products (4)
// and inner sums over d (<= 2d); then a recursive sum over N samples, and V-hat
// combines 2d moments. 48 covers the per-sample and final parts for d <= 3.
// grad V runs a second pass of N samples on J-hat (itself N deep) and, at
// quadrature nodes, inherits the rule's own node and weight errors (Newton-
// polished nodes within 2 ulps, Christoffel weights within ~n ulps: 8 n more).
// n1d = 0 for a plain batch. (For finite differences of V at quadrature nodes
// the rule's own errors would not matter, since the stencil is exact for any
// fixed nodes and weights, but closed-form comparisons need them.)
int VHatDepth(Eigen::Index n, int n1d) { return static_cast<int>(n) + 48 + 8 * n1d; }
int GradVDepth(Eigen::Index n, int n1d) { return 2 * static_cast<int>(n) + 64 + 8 * n1d; }

// |fl(V-hat) - V-hat| <= 4 gamma_K * second: the second moments carry
// gamma_K second; J_j carries gamma_K a_j with a_j^2 <= second_j (Cauchy-
// Schwarz, weights summing to 1), so |fl(J_j)^2 - J_j^2| <= (2 + gamma) gamma_K
// second_j; the final combination is inside K.
double VHatRoundingBound(const Majorants& maj, Eigen::Index n, int n1d) {
  return 4.0 * Gamma(VHatDepth(n, n1d)) * maj.second;
}

// b-hat = R_min + E_w[(R - R_min) |g|^2] / E_w[|g|^2] (the estimator's
// shifted form): numerator and denominator each within gamma_K of their
// absolute versions, so |fl(b-hat) - b-hat| <=
//   2 gamma_K (E_w[r_abs |g_abs|^2] + |R_min| E_w[|g_abs|^2]) / E_w[|g|^2]
// (r_abs includes |b|), plus the final addition's u |b-hat|, inside gamma_K.
double BaselineRoundingBound(const Majorants& maj, double r_min, double score_norm2, Eigen::Index n,
                             int n1d) {
  return 2.0 * Gamma(VHatDepth(n, n1d)) * (maj.baseline + std::abs(r_min) * maj.score_norm2) /
         score_norm2;
}

// ---------------------------------------------------------------------------
// Finite differences.

// The 7-point central first difference, exact for polynomials of degree <= 6:
//   f'(x) = sum_j c_j f(x + j h) / (60 h),  j = -3..3.
constexpr double kStencil[7] = {-1, 9, -45, 0, 45, -9, 1};

struct FiniteDifference {
  Eigen::VectorXd gradient;   // 2d
  Eigen::VectorXd tolerance;  // 2d: bound on |gradient - exact derivative|
};

// dF/d rho_k of a function of the distribution, for every component k, where
// `value(rho)` differs from a function F with the stencil-exact shape below by
// at most `perturbation(rho)` (rounding, or a known non-polynomial part):
//   eta components: F is a polynomial of degree <= 6 in eta_k;
//   tau components: s^2 F(s) is a polynomial of degree <= 6 in s = tau_k,
//     so F' = ((s^2 F)' - 2 s F) / s^2 with (s^2 F)' from the stencil.
// Then the stencil's truncation error (h^6/140 times a 7th derivative) is
// zero and the tolerance is propagated perturbation plus the rounding of the
// stencil sums (7 terms, <= 8 roundings each, 2u per product s^2 F).
// Steps are powers of two (2^-e * |rho_k| rounded) and rho is dyadic, so every
// stencil point is exact.
FiniteDifference StencilGradient(
    const SearchDistribution& dist, int step_exponent,
    const std::function<double(const SearchDistribution&)>& value,
    const std::function<double(const SearchDistribution&)>& perturbation) {
  const int d = dist.dim();
  FiniteDifference out{Eigen::VectorXd(2 * d), Eigen::VectorXd(2 * d)};
  const double v0 = value(dist), p0 = perturbation(dist);
  for (int k = 0; k < 2 * d; ++k) {
    const bool is_tau = k >= d;
    const double rho = is_tau ? dist.tau[k - d] : dist.eta[k];
    const int scale = rho == 0.0 ? 0 : std::ilogb(std::abs(rho));
    const double h = std::ldexp(1.0, scale - step_exponent);
    double sum = 0.0, abs_sum = 0.0, error = 0.0;
    for (int j = -3; j <= 3; ++j) {
      if (j == 0) continue;
      SearchDistribution shifted = dist;
      (is_tau ? shifted.tau[k - d] : shifted.eta[k]) += j * h;  // exact: dyadic
      const double s2 = is_tau ? (rho + j * h) * (rho + j * h) : 1.0;
      const double f = s2 * value(shifted), c = kStencil[j + 3];
      sum += c * f;
      abs_sum += std::abs(c * f);
      error += std::abs(c) * s2 * (perturbation(shifted) + 2.0 * kU * std::abs(value(shifted)));
    }
    const double derivative = sum / (60.0 * h);
    error = (error + Gamma(8) * abs_sum) / (60.0 * h);
    if (is_tau) {
      const double s = rho;
      out.gradient[k] = (derivative - 2.0 * s * v0) / (s * s);
      out.tolerance[k] =
          (error + 2.0 * s * p0 + Gamma(4) * (std::abs(derivative) + 2.0 * s * std::abs(v0))) /
          (s * s);
    } else {
      out.gradient[k] = derivative;
      out.tolerance[k] = error;
    }
  }
  return out;
}

EstimatorOptions ExactOptions(bool baseline) {
  EstimatorOptions options;
  options.regularize = true;
  options.variance_gradient = VarianceGradient::kExact;
  options.subtract_baseline = baseline;
  return options;
}

EstimatorOptions PaperOptions(bool baseline) {
  EstimatorOptions options = ExactOptions(baseline);
  options.variance_gradient = VarianceGradient::kPaper;
  return options;
}

// V^b(rho) = Var[(R - b) grad log p] at the quadrature nodes for rho.
double QuadratureVariance(const SearchDistribution& dist, const Rule1d& rule,
                          const PolynomialReturn& R, double b) {
  const Quadrature quad = TensorGaussHermite(dist, rule);
  return GradientVariance(dist, quad.thetas, R.Evaluate(quad.thetas).array() - b, quad.weights);
}

double QuadratureVarianceBound(const SearchDistribution& dist, const Rule1d& rule,
                               const PolynomialReturn& R, double b) {
  const Quadrature quad = TensorGaussHermite(dist, rule);
  return VHatRoundingBound(QuadratureMajorants(dist, quad, R, b), quad.thetas.rows(), kNodes);
}

// The population optimal baseline b*(rho) = E[R |g|^2] / E[|g|^2].
double QuadratureOptimalBaseline(const SearchDistribution& dist, const Rule1d& rule,
                                 const PolynomialReturn& R) {
  const Quadrature quad = TensorGaussHermite(dist, rule);
  return OptimalBaseline(dist, quad.thetas, R.Evaluate(quad.thetas), quad.weights);
}

// ===========================================================================
// The quadrature itself: the reference for everything below.

// Gaussian moments E[x^{2k}] = (2k - 1)!!, odd moments 0, for degree <= 2n - 1.
// The rule's sums have n positive terms (even moments); with nodes within 2 ulps
// and weights within ~n ulps (see GradVDepth) the relative error of the even
// moments is below gamma_{3n + 4k}; the odd moments cancel by the rule's
// symmetry up to the same relative error of the absolute moment E|x|^{2k+1}
// (bounded by E[x^{2k+2}] + 1).
TEST(GaussHermiteQuadrature, IntegratesGaussianMomentsExactlyUpToDegree2nMinus1) {
  const Rule1d rule = GaussHermite(kNodes);
  double double_factorial = 1.0;  // (2k - 1)!!
  for (int k = 0; 2 * k <= 2 * kNodes - 1; ++k) {
    if (k > 0) double_factorial *= 2 * k - 1;
    const double even = (rule.w.array() * rule.x.array().pow(2 * k)).sum();
    EXPECT_NEAR(even, double_factorial, Gamma(3 * kNodes + 4 * k) * double_factorial)
        << "E x^" << 2 * k;
    if (2 * k + 1 <= 2 * kNodes - 1) {
      const double odd = (rule.w.array() * rule.x.array().pow(2 * k + 1)).sum();
      EXPECT_NEAR(odd, 0.0, Gamma(3 * kNodes + 4 * k + 2) * (double_factorial * (2 * k + 1) + 1))
          << "E x^" << 2 * k + 1;
    }
  }
  // And not beyond: E x^{2n} = (2n - 1)!! is not integrated exactly.
  const double beyond = (rule.w.array() * rule.x.array().pow(2 * kNodes)).sum();
  EXPECT_GT(std::abs(beyond - double_factorial * (2 * kNodes - 1)), 1.0);
}

// ===========================================================================
// grad J-hat.

SearchDistribution QuadraticDist() {
  return Dist(Eigen::Vector2d(0.25, 0.5), Eigen::Vector2d(0.75, 0.5));
}
Quadratic TestQuadratic() { return {3.0, Eigen::Vector2d(1.0, 0.5), Eigen::Vector2d(1.0, -0.5)}; }

// At quadrature weights grad J-hat is the population gradient, in closed form.
TEST(GradJ, AtQuadratureNodesEqualsTheClosedFormGradientOfJ) {
  const SearchDistribution dist = QuadraticDist();
  const Quadratic quadratic = TestQuadratic();
  const PolynomialReturn R = quadratic.Return();
  const Quadrature quad = TensorGaussHermite(dist, GaussHermite(kNodes));
  const absl::StatusOr<GradientEstimate> estimate = EstimateGradient(
      dist, quad.thetas, R.Evaluate(quad.thetas), EstimatorOptions{}, quad.weights);
  ASSERT_TRUE(estimate.ok()) << estimate.status();
  // grad J-hat_i = E_w[r g_i] is a sum of the same terms as the a_i of the
  // majorants; a_i <= second^(1/2) (Cauchy-Schwarz).
  const Majorants maj = QuadratureMajorants(dist, quad, R, 0.0);
  const Eigen::VectorXd expected = quadratic.GradJ(dist);
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(estimate->grad_j[i], expected[i],
                Gamma(VHatDepth(quad.thetas.rows(), kNodes)) * std::sqrt(maj.second))
        << "component " << i;
  }
}

struct BatchStatistics {
  Eigen::VectorXd mean;            // 2d
  Eigen::VectorXd standard_error;  // 2d, of the mean over batches
};

// The mean and its standard error over `batches` independent batches of n
// samples (iteration m draws batch m) of `estimate`.
BatchStatistics OverBatches(
    const SearchDistribution& dist, const PolynomialReturn& R, int batches, int n,
    const std::function<Eigen::VectorXd(const RowMatrix&, const Eigen::VectorXd&)>& estimate) {
  const int d2 = 2 * dist.dim();
  Eigen::VectorXd sum = Eigen::VectorXd::Zero(d2), sum2 = Eigen::VectorXd::Zero(d2);
  for (int m = 0; m < batches; ++m) {
    const RowMatrix thetas =
        SampleThetas(dist, /*seed=*/20150901, /*iteration=*/m, n, Sampling::kIid);
    const Eigen::VectorXd g = estimate(thetas, R.Evaluate(thetas));
    sum += g;
    sum2 += g.cwiseAbs2();
  }
  BatchStatistics stats;
  stats.mean = sum / batches;
  const Eigen::VectorXd variance =
      (sum2 - batches * stats.mean.cwiseAbs2()) / static_cast<double>(batches - 1);
  stats.standard_error = (variance / static_cast<double>(batches)).cwiseSqrt();
  return stats;
}

Eigen::VectorXd GradJOf(const SearchDistribution& dist, const RowMatrix& thetas,
                        const Eigen::VectorXd& returns, const EstimatorOptions& options) {
  const absl::StatusOr<GradientEstimate> estimate =
      EstimateGradient(dist, thetas, returns, options);
  EXPECT_TRUE(estimate.ok()) << estimate.status();
  return estimate.ok() ? estimate->grad_j : Eigen::VectorXd::Constant(2 * dist.dim(), NAN);
}

// E[grad J-hat] = grad J exactly without baseline (eq. 4 is a sample mean of
// an unbiased single-sample estimator). 2000 batches of N = 250 at a fixed
// seed: the batch-mean estimator has standard error SE (estimated from the
// batches; its own relative error is ~1/sqrt(2 * 2000) = 1.6%), and we allow
// 5 SE.
TEST(GradJ, IsUnbiasedForAQuadraticReturn) {
  const SearchDistribution dist = QuadraticDist();
  const Quadratic quadratic = TestQuadratic();
  const BatchStatistics stats = OverBatches(dist, quadratic.Return(), 2000, 250,
                                            [&](const RowMatrix& t, const Eigen::VectorXd& r) {
                                              return GradJOf(dist, t, r, EstimatorOptions{});
                                            });
  const Eigen::VectorXd expected = quadratic.GradJ(dist);  // (1.5, -1, -1.5, -0.5)
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(stats.mean[i], expected[i], 5.0 * stats.standard_error[i]) << "component " << i;
    // Power: the check resolves 10% of every component, so a wrong factor or
    // sign in any component fails.
    EXPECT_LT(5.0 * stats.standard_error[i], 0.1 * std::abs(expected[i])) << "component " << i;
  }
}

// With b = b-hat from the same batch, grad J-hat^b = mean(R g) - b-hat mean(g)
// is biased by -E[(b-hat - b*) g-bar] (E g = 0). Writing b-hat - b* = D-bar /
// B-bar with D_n = (R_n - b*) |g_n|^2 (E D = 0 by definition of b*) and
// B-bar = mean |g_n|^2 >= B_min = (3/4) sum_k 1/tau_k^2 (z^2 + (z^2 - 1)^2 >=
// 3/4 pointwise), Cauchy-Schwarz bounds the bias without approximation:
//   |bias_i| <= sqrt(E[D-bar^2] E[g-bar_i^2]) / B_min
//            =  sqrt(E[D^2] E[g_i^2]) / (N B_min),
// with E[D^2] and E[g_i^2] (1/tau^2 for eta, 2/tau^2 for tau) computed by
// quadrature (degree 12 in each x_k: exact). We allow 5 SE + that bound.
TEST(GradJ, WithOptimalBaselineIsBiasedAtMostByADerivedOrderOneOverNBound) {
  const SearchDistribution dist = QuadraticDist();
  const Quadratic quadratic = TestQuadratic();
  const PolynomialReturn R = quadratic.Return();
  constexpr int kBatch = 2000;
  EstimatorOptions options;
  options.subtract_baseline = true;
  const BatchStatistics stats = OverBatches(
      dist, R, 300, kBatch,
      [&](const RowMatrix& t, const Eigen::VectorXd& r) { return GradJOf(dist, t, r, options); });

  const Rule1d rule = GaussHermite(kNodes);
  const Quadrature quad = TensorGaussHermite(dist, rule);
  const double b_star = QuadratureOptimalBaseline(dist, rule, R);
  const Eigen::VectorXd returns = R.Evaluate(quad.thetas);
  double e_d2 = 0.0;
  for (Eigen::Index n = 0; n < quad.thetas.rows(); ++n) {
    const double norm2 = Score(dist, quad.thetas.row(n).transpose()).squaredNorm();
    e_d2 += quad.weights[n] * std::pow((returns[n] - b_star) * norm2, 2);
  }
  const double b_min = 0.75 * dist.tau.array().square().inverse().sum();
  const Eigen::VectorXd expected = quadratic.GradJ(dist);
  for (int i = 0; i < 4; ++i) {
    const double tau = dist.tau[i % 2];
    const double e_g2 = (i < 2 ? 1.0 : 2.0) / (tau * tau);
    const double bias_bound = std::sqrt(e_d2 * e_g2) / (kBatch * b_min);
    EXPECT_NEAR(stats.mean[i], expected[i], 5.0 * stats.standard_error[i] + bias_bound)
        << "component " << i;
    EXPECT_LT(5.0 * stats.standard_error[i] + bias_bound, 0.25 * std::abs(expected[i]))
        << "component " << i;
  }
}

// ===========================================================================
// The optimal baseline.

// tr Var[grad J-hat^b] over 20000 batches of N = 20 for b = b-hat, b = 0 and
// b = the batch mean return, on the quadratic return plus a constant 1000.
// Population picture: V^b = (E[(R - b)^2 |g|^2] - |grad J|^2) / N is a
// parabola in b with minimum at b*, so V^b - V^{b*} = (b - b*)^2 E|g|^2 / N.
//  * b = 0: (b*)^2 ~ 1000^2 makes the gap ~1e6 E|g|^2 / N, certain by far.
//  * b = mean return ~ J: b-hat and the mean are both shift-equivariant, so
//    this gap does not depend on the offset; it is (J - b*)^2 E|g|^2 / N with
//    J - b* = -Cov(R, |g|^2) / E|g|^2 != 0 for a return quadratic in theta
//    (R and |g|^2 both move with z^2).
// Certainty: the two variances come from the same batches, so we test the
// paired per-batch differences q_m = |G^mean_m - mean|^2 - |G^bhat_m - mean|^2:
// their mean must exceed 5 standard errors of q.
TEST(OptimalBaseline, MinimisesEstimatorVariance) {
  const SearchDistribution dist = QuadraticDist();
  Quadratic quadratic = TestQuadratic();
  quadratic.c += 1000.0;
  const PolynomialReturn R = quadratic.Return();
  constexpr int kBatches = 20000, kBatch = 20;
  std::vector<Eigen::VectorXd> with_bhat, with_zero, with_mean;
  EstimatorOptions baseline;
  baseline.subtract_baseline = true;
  for (int m = 0; m < kBatches; ++m) {
    const RowMatrix thetas = SampleThetas(dist, 77, m, kBatch, Sampling::kIid);
    const Eigen::VectorXd returns = R.Evaluate(thetas);
    with_bhat.push_back(GradJOf(dist, thetas, returns, baseline));
    with_zero.push_back(GradJOf(dist, thetas, returns, EstimatorOptions{}));
    with_mean.push_back(
        GradJOf(dist, thetas, returns.array() - returns.mean(), EstimatorOptions{}));
  }
  auto squared_deviations = [](const std::vector<Eigen::VectorXd>& g) {
    Eigen::VectorXd mean = Eigen::VectorXd::Zero(g[0].size());
    for (const Eigen::VectorXd& x : g) mean += x;
    mean /= static_cast<double>(g.size());
    Eigen::VectorXd dev(g.size());
    for (size_t m = 0; m < g.size(); ++m) dev[m] = (g[m] - mean).squaredNorm();
    return dev;
  };
  const Eigen::VectorXd dev_bhat = squared_deviations(with_bhat);
  // The paired difference of trace variances and its standard error.
  auto paired = [&](const Eigen::VectorXd& dev_other, double* gap, double* se) {
    const Eigen::VectorXd q = dev_other - dev_bhat;
    *gap = q.mean();
    *se = std::sqrt((q.array() - *gap).square().sum() / (kBatches - 1) / kBatches);
  };
  double gap_zero, se_zero, gap_mean, se_mean;
  paired(squared_deviations(with_zero), &gap_zero, &se_zero);
  paired(squared_deviations(with_mean), &gap_mean, &se_mean);
  EXPECT_GT(gap_zero, 5.0 * se_zero);
  EXPECT_GT(gap_mean, 5.0 * se_mean);
}

// All returns equal to R0 and the baseline on. The estimator computes b-hat
// as R_min + E_w[(R - R_min) |g|^2] / E_w[|g|^2] (estimator.cc), so with equal
// returns the numerator is a sum of exact zeros and b-hat = R0 exactly, for any
// R0: every r is 0 and every output is exactly zero, both variance forms.
TEST(OptimalBaseline, EqualReturnsGiveExactlyZeroGradients) {
  const SearchDistribution dist = Dist(Eigen::Vector3d(0.1, -0.2, 0.3), Eigen::Vector3d(1, 2, 0.5));
  const RowMatrix thetas = SampleThetas(dist, 5, 0, 64, Sampling::kIid);
  for (double r0 : {4.0, 3.7, -12.3, 1234.5678}) {
    const Eigen::VectorXd returns = Eigen::VectorXd::Constant(64, r0);
    EXPECT_EQ(OptimalBaseline(dist, thetas, returns), r0);
    for (const EstimatorOptions& options : {PaperOptions(true), ExactOptions(true)}) {
      EstimatorOptions with_lambda = options;
      with_lambda.lambda = 0.5;
      const absl::StatusOr<GradientEstimate> estimate =
          EstimateGradient(dist, thetas, returns, with_lambda);
      ASSERT_TRUE(estimate.ok()) << estimate.status();
      EXPECT_EQ(estimate->baseline, r0);
      EXPECT_EQ(estimate->v_hat, 0.0) << r0;
      for (int i = 0; i < 6; ++i) {
        EXPECT_EQ(estimate->grad_j[i], 0.0) << r0 << ", component " << i;
        EXPECT_EQ(estimate->grad_v[i], 0.0) << r0 << ", component " << i;
        EXPECT_EQ(estimate->direction[i], 0.0) << r0 << ", component " << i;
      }
    }
  }
}

// Without the baseline, equal returns R0 give grad J-hat = R0 E_w[g]: not
// zero for a finite batch, so the exact zero above is the baseline's doing.
TEST(OptimalBaseline, EqualReturnsWithoutBaselineGiveRZeroTimesTheMeanScore) {
  const SearchDistribution dist = Dist(Eigen::Vector3d(0.1, -0.2, 0.3), Eigen::Vector3d(1, 2, 0.5));
  constexpr int kN = 64;
  const RowMatrix thetas = SampleThetas(dist, 5, 0, kN, Sampling::kIid);
  const double r0 = 3.7;
  const absl::StatusOr<GradientEstimate> estimate =
      EstimateGradient(dist, thetas, Eigen::VectorXd::Constant(kN, r0), EstimatorOptions{});
  ASSERT_TRUE(estimate.ok()) << estimate.status();
  Eigen::VectorXd mean_score = Eigen::VectorXd::Zero(6), abs_mean = Eigen::VectorXd::Zero(6);
  for (int n = 0; n < kN; ++n) {
    const Eigen::VectorXd g = Score(dist, thetas.row(n).transpose());
    mean_score += g / kN;
    abs_mean += g.cwiseAbs() / kN;
  }
  for (int i = 0; i < 6; ++i) {
    // Both sides: sums of N products of exact inputs, within gamma_{N+8}
    // r0 E_w|g_i| each.
    EXPECT_NEAR(estimate->grad_j[i], r0 * mean_score[i], 2 * Gamma(kN + 8) * r0 * abs_mean[i]);
    EXPECT_GT(std::abs(estimate->grad_j[i]), 1e3 * Gamma(kN + 8) * r0 * abs_mean[i]);
  }
}

// b-hat minimises the batch V-hat^b = sum_i E_w[((R - b) g_i)^2] - E_w[(R - b)
// g_i]^2 over b when E_w[g] = 0, which holds exactly at quadrature weights.
// V-hat^b is then a parabola with curvature 2 E_w|g|^2, so a step +-delta
// from b-hat raises it by delta^2 E_w|g|^2 (0.01 * E|g|^2 here), far above
// the rounding bound of V-hat.
TEST(OptimalBaseline, AtQuadratureWeightsMinimisesTheVarianceOverB) {
  const SearchDistribution dist = QuadraticDist();
  const PolynomialReturn R = TestQuadratic().Return();
  const Rule1d rule = GaussHermite(kNodes);
  const double b_star = QuadratureOptimalBaseline(dist, rule, R);
  const double v_star = QuadratureVariance(dist, rule, R, b_star);
  const double score_norm2 = 3.0 * dist.tau.array().square().inverse().sum();  // E|g|^2
  for (double delta : {-0.1, 0.1}) {
    const double v = QuadratureVariance(dist, rule, R, b_star + delta);
    const double bound = QuadratureVarianceBound(dist, rule, R, b_star + delta) +
                         QuadratureVarianceBound(dist, rule, R, b_star);
    EXPECT_NEAR(v - v_star, delta * delta * score_norm2, bound) << delta;
  }
}

// ===========================================================================
// The variance gradient against finite differences of V(rho).
//
// Degree count for the coupled R (degree 2 in theta_1, 1 in theta_2) in the
// standard nodes x: V needs E[R^2 g_j^2] (degree 4 + 4 = 8 in x_1) and J
// (2 + 2); the exact grad V needs E[r^2 g_i |g|^2] (4 + 2 + 4 = 10) and
// E[r g_i (g . J)] (2 + 2 + 2); b* needs E[R |g|^2] (2 + 4). All <= 23, the
// exactness degree of 12 nodes. As a function of rho, V is a polynomial of
// degree 4 = 2 deg R in eta_1 (and 2 in eta_2), and tau_k^2 V is a polynomial of
// degree <= 2 deg R + 2 = 6 in tau_k, so StencilGradient is exact.
SearchDistribution CoupledDist() {
  return Dist(Eigen::Vector2d(0.375, -0.625), Eigen::Vector2d(0.75, 1.25));
}

struct VarianceGradientCheck {
  Eigen::VectorXd grad_v;     // the estimator's
  Eigen::VectorXd reference;  // finite differences
  Eigen::VectorXd tolerance;  // derived bound on |grad_v - reference|
};

// Exact-form grad V of V^b for a fixed b (returns R - b, no baseline) against
// finite differences of QuadratureVariance.
VarianceGradientCheck CheckFixedBaseline(const SearchDistribution& dist, const PolynomialReturn& R,
                                         double b, const EstimatorOptions& options) {
  const Rule1d rule = GaussHermite(kNodes);
  const Quadrature quad = TensorGaussHermite(dist, rule);
  const absl::StatusOr<GradientEstimate> estimate = EstimateGradient(
      dist, quad.thetas, R.Evaluate(quad.thetas).array() - b, options, quad.weights);
  EXPECT_TRUE(estimate.ok()) << estimate.status();
  const FiniteDifference fd = StencilGradient(
      dist, /*step_exponent=*/10,
      [&](const SearchDistribution& s) { return QuadratureVariance(s, rule, R, b); },
      [&](const SearchDistribution& s) { return QuadratureVarianceBound(s, rule, R, b); });
  const Majorants maj = QuadratureMajorants(dist, quad, R, b);
  return {estimate->grad_v, fd.gradient,
          fd.tolerance + Gamma(GradVDepth(quad.thetas.rows(), kNodes)) * maj.grad_v};
}

TEST(ExactVarianceGradient, MatchesFiniteDifferencesOfTheQuadratureVariance) {
  const VarianceGradientCheck check =
      CheckFixedBaseline(CoupledDist(), CoupledReturn(), 0.0, ExactOptions(false));
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(check.grad_v[i], check.reference[i], check.tolerance[i]) << "component " << i;
    // Power: the tolerance resolves the gradient to 1e-6.
    EXPECT_LT(check.tolerance[i], 1e-6 * check.reference.norm()) << "component " << i;
  }
}

// The paper differentiates only the j = i term of sum_j (E[R^2 g_j^2] - J_j^2):
// for this coupled R the dropped terms d/d rho_i (E[R^2 g_j^2] - J_j^2), j != i,
// are non-zero in every component, so the paper form misses the true gradient
// by far more than the finite-difference tolerance.
TEST(PaperVarianceGradient, DiffersFromFiniteDifferencesForACoupledReturn) {
  const VarianceGradientCheck exact =
      CheckFixedBaseline(CoupledDist(), CoupledReturn(), 0.0, ExactOptions(false));
  const VarianceGradientCheck paper =
      CheckFixedBaseline(CoupledDist(), CoupledReturn(), 0.0, PaperOptions(false));
  for (int i = 0; i < 4; ++i) {
    EXPECT_GT(std::abs(paper.grad_v[i] - paper.reference[i]), 1e3 * exact.tolerance[i])
        << "component " << i;
  }
}

// Exact form with a fixed baseline b: V^b(rho) = Var[(R - b) g].
TEST(ExactVarianceGradient, WithAFixedBaselineMatchesFiniteDifferencesOfVb) {
  const VarianceGradientCheck check =
      CheckFixedBaseline(CoupledDist(), CoupledReturn(), 1.5, ExactOptions(false));
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(check.grad_v[i], check.reference[i], check.tolerance[i]) << "component " << i;
  }
}

// With subtract_baseline the estimator uses b-hat from the same samples; at
// quadrature weights that is the population b*(rho), and grad V is that of V^b
// at b = b*(rho) held fixed. By the envelope theorem (b* minimises V^b, so
// dV^b/db = 0 there) this is also the total derivative of
// G(rho) = V^{b*(rho)}(rho).
//
// G is not a polynomial, so the stencil is not exact for it; but with b0 =
// b*(rho0), G(rho) = V^{b0}(rho) - gap(rho) where gap = (b*(rho) - b0)^2 E|g|^2
// >= 0, and V^{b0} is stencil-exact. So the stencil applied to G differs from
// dV^{b0}/drho by at most the stencil applied to |gap|, which we bound by the
// computed gaps V^{b0}(rho_j) - G(rho_j) at the stencil points (plus their
// rounding). gap_j = O((j h)^2), so this part of the tolerance is O(h);
// steps of 2^-17 |rho| keep it ~1e-5 of the gradient.
TEST(ExactVarianceGradient, WithOptimalBaselineMatchesTheTotalDerivativeByTheEnvelopeTheorem) {
  const SearchDistribution dist = CoupledDist();
  const PolynomialReturn R = CoupledReturn();
  const Rule1d rule = GaussHermite(kNodes);
  const Quadrature quad = TensorGaussHermite(dist, rule);
  const absl::StatusOr<GradientEstimate> estimate = EstimateGradient(
      dist, quad.thetas, R.Evaluate(quad.thetas), ExactOptions(true), quad.weights);
  ASSERT_TRUE(estimate.ok()) << estimate.status();
  const double b0 = QuadratureOptimalBaseline(dist, rule, R);
  // b-hat at quadrature weights is b*(rho): the same sums.
  EXPECT_EQ(estimate->baseline, b0);

  auto g_of_rho = [&](const SearchDistribution& s) {
    return QuadratureVariance(s, rule, R, QuadratureOptimalBaseline(s, rule, R));
  };
  auto perturbation = [&](const SearchDistribution& s) {
    const double bs = QuadratureOptimalBaseline(s, rule, R);
    const double delta_g = QuadratureVarianceBound(s, rule, R, bs);
    const double delta_b0 = QuadratureVarianceBound(s, rule, R, b0);
    const double gap = QuadratureVariance(s, rule, R, b0) - QuadratureVariance(s, rule, R, bs);
    return std::abs(gap) + delta_b0 + 2.0 * delta_g;
  };
  const FiniteDifference fd = StencilGradient(dist, /*step_exponent=*/17, g_of_rho, perturbation);
  const Majorants maj = QuadratureMajorants(dist, quad, R, b0);
  for (int i = 0; i < 4; ++i) {
    const double tolerance =
        fd.tolerance[i] + Gamma(GradVDepth(quad.thetas.rows(), kNodes)) * maj.grad_v[i];
    EXPECT_NEAR(estimate->grad_v[i], fd.gradient[i], tolerance) << "component " << i;
    EXPECT_LT(tolerance, 1e-4 * fd.gradient.norm()) << "component " << i;
  }
  // And the numbers of the fixed-baseline form at b = b0, up to rounding: the
  // streaming estimator forms r = fl(fl(R - R_min) - b') with b' = b0 - R_min
  // where the fixed form has fl(R - b0); the two are the same real number
  // rounded differently (a few units of roundoff of |R| + |b0| apart), and
  // the rest is the same computation. Each is within the estimator's rounding
  // bound of the exact value, so they are within twice it (three more
  // operations for the shift) of each other.
  const VarianceGradientCheck fixed = CheckFixedBaseline(dist, R, b0, ExactOptions(false));
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(estimate->grad_v[i], fixed.grad_v[i],
                2.0 * Gamma(GradVDepth(quad.thetas.rows(), kNodes) + 3) * maj.grad_v[i])
        << "component " << i;
  }
}

// d = 1, R = a + c theta. With m = a + c eta and theta = eta + tau x:
//   E[R^2 x^2] = m^2 + 3 c^2 tau^2,  E[R^2 (x^2 - 1)^2] = 2 m^2 + 10 c^2 tau^2,
//   J_eta = c, J_tau = 0, so V = 3 m^2 / tau^2 + 12 c^2 and
//   dV/d eta = 6 m c / tau^2,  dV/d tau = -6 m^2 / tau^3.
// The paper form keeps only the (eta, eta) and (tau, tau) terms:
//   eta: E[R^2 (x^3 - 2x)] / tau^3 - 2 J_eta E[R (x^2 - 1)] / tau^2 = 2 m c / tau^2,
//   tau: E[R^2 ((x^2-1)^3 + 2 (x^2-1)(1 - 3x^2))] / tau^3 - 0 = -4 m^2 / tau^3
// (using E x^2 (x^2-1)^3 = 68 = -2 E x^2 (x^2-1)(1-3x^2) and E (x^2-1)^3 = 8,
// E (x^2-1)(1-3x^2) = -6). So even for d = 1 the forms differ: the eta/tau pair
// of the same coordinate is a j != i term. Exact: 3x the paper's eta component,
// 1.5x its tau component. With the optimal baseline b* = m both vanish.
TEST(VarianceGradient, OneDimensionalLinearReturnMatchesClosedForms) {
  const double a = 0.5, c = 0.75;
  const SearchDistribution dist =
      Dist(Eigen::VectorXd::Constant(1, 0.25), Eigen::VectorXd::Constant(1, 0.75));
  const PolynomialReturn R{{{a, {0}}, {c, {1}}}};
  const double m = a + c * dist.eta[0], tau = dist.tau[0];
  const Quadrature quad = TensorGaussHermite(dist, GaussHermite(kNodes));
  const Eigen::VectorXd returns = R.Evaluate(quad.thetas);
  const absl::StatusOr<GradientEstimate> exact =
      EstimateGradient(dist, quad.thetas, returns, ExactOptions(false), quad.weights);
  const absl::StatusOr<GradientEstimate> paper =
      EstimateGradient(dist, quad.thetas, returns, PaperOptions(false), quad.weights);
  const absl::StatusOr<GradientEstimate> exact_ob =
      EstimateGradient(dist, quad.thetas, returns, ExactOptions(true), quad.weights);
  ASSERT_TRUE(exact.ok() && paper.ok() && exact_ob.ok());
  const Majorants maj = QuadratureMajorants(dist, quad, R, 0.0);
  const double tol_v = VHatRoundingBound(maj, quad.thetas.rows(), kNodes);
  const Eigen::VectorXd tol_g = Gamma(GradVDepth(quad.thetas.rows(), kNodes)) * maj.grad_v;

  EXPECT_NEAR(exact->v_hat, 3 * m * m / (tau * tau) + 12 * c * c, tol_v);
  EXPECT_NEAR(exact->grad_j[0], c, tol_v);
  EXPECT_NEAR(exact->grad_j[1], 0.0, tol_v);
  EXPECT_NEAR(exact->grad_v[0], 6 * m * c / (tau * tau), tol_g[0]);
  EXPECT_NEAR(exact->grad_v[1], -6 * m * m / (tau * tau * tau), tol_g[1]);
  EXPECT_NEAR(paper->grad_v[0], 2 * m * c / (tau * tau), tol_g[0]);
  EXPECT_NEAR(paper->grad_v[1], -4 * m * m / (tau * tau * tau), tol_g[1]);

  // Optimal baseline: b* = E[R |g|^2] / E|g|^2 = m (E[x |g|^2] = 0), then
  // V^{b*} = 12 c^2 whatever rho, and grad V^{b*} = 0.
  const Majorants maj_ob = QuadratureMajorants(dist, quad, R, m);
  EXPECT_NEAR(exact_ob->baseline, m,
              BaselineRoundingBound(maj_ob, returns.minCoeff(), 3.0 / (tau * tau),
                                    quad.thetas.rows(), kNodes));
  EXPECT_NEAR(exact_ob->v_hat, 12 * c * c, VHatRoundingBound(maj_ob, quad.thetas.rows(), kNodes));
  for (int i = 0; i < 2; ++i) {
    EXPECT_NEAR(exact_ob->grad_v[i], 0.0,
                Gamma(GradVDepth(quad.thetas.rows(), kNodes)) * maj_ob.grad_v[i]);
  }
}

// ===========================================================================
// Against naive implementations on a random batch.

struct RandomBatch {
  SearchDistribution dist;
  RowMatrix thetas;         // N x d
  Eigen::VectorXd returns;  // N
  Eigen::VectorXd weights;  // N, uniform
};

// d = 3, N = 64, a smooth non-polynomial return with an offset.
RandomBatch MakeRandomBatch() {
  RandomBatch batch;
  batch.dist = Dist(Eigen::Vector3d(0.3, -0.7, 1.1), Eigen::Vector3d(0.8, 1.3, 0.4));
  batch.thetas = SampleThetas(batch.dist, 31337, 2, 64, Sampling::kIid);
  batch.returns.resize(64);
  for (int n = 0; n < 64; ++n) {
    const auto t = batch.thetas.row(n);
    batch.returns[n] = 2.0 + std::sin(t[0]) * t[1] - 0.5 * t[2] * t[2] + std::exp(-t[0] * t[0]);
  }
  batch.weights = Eigen::VectorXd::Constant(64, 1.0 / 64);
  return batch;
}

// Two evaluations of the same sums in different orders each lie within
// gamma_K * majorant of the exact value, so they differ by at most twice that.
double NaiveTolerance(const Majorants& maj, int i, Eigen::Index n) {
  return 2.0 * Gamma(GradVDepth(n, 0)) * maj.grad_v[i];
}

// The paper's section-3 estimator, written out as printed:
//   (1/N) sum_n r_n^2 (g_ni^3 + 2 g_ni h_ni) - 2 J_i (1/N) sum_n r_n (g_ni^2 + h_ni).
Eigen::VectorXd NaivePaperGradV(const SearchDistribution& dist, const RowMatrix& thetas,
                                const Eigen::VectorXd& r) {
  const Eigen::Index n_samples = thetas.rows();
  const int d2 = 2 * dist.dim();
  Eigen::VectorXd grad_j = Eigen::VectorXd::Zero(d2), cubic = Eigen::VectorXd::Zero(d2),
                  curvature = Eigen::VectorXd::Zero(d2);
  for (Eigen::Index n = 0; n < n_samples; ++n) {
    const Eigen::VectorXd theta = thetas.row(n).transpose();
    const Eigen::VectorXd g = Score(dist, theta), h = ScoreSecondDerivative(dist, theta);
    for (int i = 0; i < d2; ++i) {
      grad_j[i] += r[n] * g[i] / n_samples;
      cubic[i] += r[n] * r[n] * (g[i] * g[i] * g[i] + 2.0 * g[i] * h[i]) / n_samples;
      curvature[i] += r[n] * (g[i] * g[i] + h[i]) / n_samples;
    }
  }
  Eigen::VectorXd out(d2);
  for (int i = 0; i < d2; ++i) out[i] = cubic[i] - 2.0 * grad_j[i] * curvature[i];
  return out;
}

// The full 2d x 2d Hessian of log p: diagonal ScoreSecondDerivative, and
// -2 z_k / tau_k^2 at (eta_k, tau_k) and (tau_k, eta_k).
Eigen::MatrixXd LogDensityHessian(const SearchDistribution& dist, const Eigen::VectorXd& theta) {
  const int d = dist.dim();
  Eigen::MatrixXd hessian = ScoreSecondDerivative(dist, theta).asDiagonal();
  for (int k = 0; k < d; ++k) {
    const double z = (theta[k] - dist.eta[k]) / dist.tau[k];
    hessian(k, d + k) = hessian(d + k, k) = -2.0 * z / (dist.tau[k] * dist.tau[k]);
  }
  return hessian;
}

// The exact form with dense algebra, O(N d^2):
//   E[r^2 (g |g|^2 + 2 H g)] - 2 E[r (g (g . J) + H J)].
Eigen::VectorXd NaiveExactGradV(const SearchDistribution& dist, const RowMatrix& thetas,
                                const Eigen::VectorXd& r) {
  const Eigen::Index n_samples = thetas.rows();
  const int d2 = 2 * dist.dim();
  Eigen::VectorXd grad_j = Eigen::VectorXd::Zero(d2);
  for (Eigen::Index n = 0; n < n_samples; ++n) {
    grad_j += r[n] * Score(dist, thetas.row(n).transpose()) / n_samples;
  }
  Eigen::VectorXd out = Eigen::VectorXd::Zero(d2);
  for (Eigen::Index n = 0; n < n_samples; ++n) {
    const Eigen::VectorXd theta = thetas.row(n).transpose();
    const Eigen::VectorXd g = Score(dist, theta);
    const Eigen::MatrixXd hessian = LogDensityHessian(dist, theta);
    out += (r[n] * r[n] * (g * g.squaredNorm() + 2.0 * hessian * g) -
            2.0 * r[n] * (g * g.dot(grad_j) + hessian * grad_j)) /
           n_samples;
  }
  return out;
}

TEST(PaperVarianceGradient, MatchesTheNaivePaperFormula) {
  const RandomBatch batch = MakeRandomBatch();
  for (bool baseline : {false, true}) {
    const absl::StatusOr<GradientEstimate> estimate =
        EstimateGradient(batch.dist, batch.thetas, batch.returns, PaperOptions(baseline));
    ASSERT_TRUE(estimate.ok()) << estimate.status();
    const Eigen::VectorXd r = batch.returns.array() - estimate->baseline;
    const Eigen::VectorXd naive = NaivePaperGradV(batch.dist, batch.thetas, r);
    const Majorants maj =
        BatchMajorants(batch.dist, batch.thetas, batch.returns, estimate->baseline, batch.weights);
    for (int i = 0; i < 6; ++i) {
      EXPECT_NEAR(estimate->grad_v[i], naive[i], NaiveTolerance(maj, i, 64))
          << "component " << i << (baseline ? " with baseline" : "");
    }
  }
}

TEST(ExactVarianceGradient, MatchesANaiveDenseImplementation) {
  const RandomBatch batch = MakeRandomBatch();
  for (bool baseline : {false, true}) {
    const absl::StatusOr<GradientEstimate> estimate =
        EstimateGradient(batch.dist, batch.thetas, batch.returns, ExactOptions(baseline));
    ASSERT_TRUE(estimate.ok()) << estimate.status();
    const Eigen::VectorXd r = batch.returns.array() - estimate->baseline;
    const Eigen::VectorXd naive = NaiveExactGradV(batch.dist, batch.thetas, r);
    const Majorants maj =
        BatchMajorants(batch.dist, batch.thetas, batch.returns, estimate->baseline, batch.weights);
    for (int i = 0; i < 6; ++i) {
      EXPECT_NEAR(estimate->grad_v[i], naive[i], NaiveTolerance(maj, i, 64))
          << "component " << i << (baseline ? " with baseline" : "");
    }
  }
}

// grad J-hat = (1/N) sum r g (eq. 4) and b-hat of eq. 8, naively. b-hat is a
// ratio of sums of N terms with a positive denominator (the estimator shifts
// the returns by R_min first, which is the same value in exact arithmetic):
// either way within gamma_{2N + 16} sum (|R| + |R_min|) s / sum s of exact.
TEST(EstimateGradient, GradJAndBaselineMatchTheirDefinitions) {
  const RandomBatch batch = MakeRandomBatch();
  const EstimatorOptions options = OptionsFor(Method::kPgpeOb, VarianceGradient::kPaper, 0.0);
  const absl::StatusOr<GradientEstimate> estimate =
      EstimateGradient(batch.dist, batch.thetas, batch.returns, options);
  ASSERT_TRUE(estimate.ok()) << estimate.status();
  double num = 0.0, den = 0.0, num_abs = 0.0;
  for (int n = 0; n < 64; ++n) {
    const double s = Score(batch.dist, batch.thetas.row(n).transpose()).squaredNorm();
    num += batch.returns[n] * s;
    num_abs += (std::abs(batch.returns[n]) + std::abs(batch.returns.minCoeff())) * s;
    den += s;
  }
  EXPECT_NEAR(estimate->baseline, num / den, 2 * Gamma(2 * 64 + 16) * num_abs / den);
  EXPECT_EQ(estimate->baseline, OptimalBaseline(batch.dist, batch.thetas, batch.returns));

  const Eigen::VectorXd r = batch.returns.array() - estimate->baseline;
  Eigen::VectorXd grad_j = Eigen::VectorXd::Zero(6), grad_j_abs = Eigen::VectorXd::Zero(6);
  for (int n = 0; n < 64; ++n) {
    const Eigen::VectorXd g = Score(batch.dist, batch.thetas.row(n).transpose());
    grad_j += r[n] * g / 64.0;
    grad_j_abs += (std::abs(batch.returns[n]) + std::abs(estimate->baseline)) * g.cwiseAbs() / 64.0;
  }
  for (int i = 0; i < 6; ++i) {
    EXPECT_NEAR(estimate->grad_j[i], grad_j[i], 2 * Gamma(VHatDepth(64, 0)) * grad_j_abs[i]) << i;
  }
}

// V-hat (eq. 7) is the trace of the 1/N-normalised sample covariance of
// r_n g_n, here computed in two passes (mean, then squared deviations). Both
// lie within a small multiple of gamma_K * second of the exact value: the
// one-pass moments by VHatRoundingBound, the two-pass sum (N positive terms of
// deviations bounded by 2 second-moment scales) by 4 gamma_K second.
TEST(GradientVariance, EqualsTheTraceOfTheSampleCovarianceOfRTimesG) {
  const RandomBatch batch = MakeRandomBatch();
  for (bool baseline : {false, true}) {
    EstimatorOptions options;
    options.subtract_baseline = baseline;
    const absl::StatusOr<GradientEstimate> estimate =
        EstimateGradient(batch.dist, batch.thetas, batch.returns, options);
    ASSERT_TRUE(estimate.ok()) << estimate.status();
    const Eigen::VectorXd r = batch.returns.array() - estimate->baseline;
    RowMatrix products(64, 6);  // row n = r_n g_n^T
    for (int n = 0; n < 64; ++n) {
      products.row(n) = r[n] * Score(batch.dist, batch.thetas.row(n).transpose()).transpose();
    }
    const Eigen::RowVectorXd mean = products.colwise().mean();
    const double trace = (products.rowwise() - mean).rowwise().squaredNorm().mean();
    const Majorants maj =
        BatchMajorants(batch.dist, batch.thetas, batch.returns, estimate->baseline, batch.weights);
    EXPECT_NEAR(estimate->v_hat, trace, 2 * VHatRoundingBound(maj, 64, 0));
    if (!baseline) {
      EXPECT_EQ(GradientVariance(batch.dist, batch.thetas, batch.returns), estimate->v_hat);
    }
  }
}

TEST(EstimateGradient, DirectionIsGradJMinusLambdaGradV) {
  const RandomBatch batch = MakeRandomBatch();
  for (Method method : {Method::kPgpe, Method::kPgpeOb, Method::kRPgpe, Method::kRPgpeOb}) {
    for (VarianceGradient form : {VarianceGradient::kPaper, VarianceGradient::kExact}) {
      const absl::StatusOr<GradientEstimate> estimate = EstimateGradient(
          batch.dist, batch.thetas, batch.returns, OptionsFor(method, form, 0.125));
      ASSERT_TRUE(estimate.ok()) << estimate.status();
      if (IsRegularized(method)) {
        // One product (exact: lambda a power of two) and one subtraction.
        const Eigen::VectorXd expected = estimate->grad_j - 0.125 * estimate->grad_v;
        EXPECT_EQ(estimate->direction, expected) << MethodName(method);
      } else {
        EXPECT_EQ(estimate->grad_v, Eigen::VectorXd::Zero(6)) << MethodName(method);
        EXPECT_EQ(estimate->direction, estimate->grad_j) << MethodName(method);
      }
      if (!UsesBaseline(method)) {
        EXPECT_EQ(estimate->baseline, 0.0) << MethodName(method);
      }
    }
  }
}

// Explicit uniform weights 1/N are the same numbers as the default.
TEST(EstimateGradient, UniformWeightsReproduceTheSampleMeans) {
  const RandomBatch batch = MakeRandomBatch();
  const EstimatorOptions options = ExactOptions(true);
  const absl::StatusOr<GradientEstimate> plain =
      EstimateGradient(batch.dist, batch.thetas, batch.returns, options);
  const absl::StatusOr<GradientEstimate> weighted =
      EstimateGradient(batch.dist, batch.thetas, batch.returns, options, batch.weights);
  ASSERT_TRUE(plain.ok() && weighted.ok());
  EXPECT_EQ(plain->baseline, weighted->baseline);
  EXPECT_EQ(plain->grad_j, weighted->grad_j);
  EXPECT_EQ(plain->grad_v, weighted->grad_v);
  EXPECT_EQ(plain->v_hat, weighted->v_hat);
}

// ===========================================================================
// Input validation.

void ExpectInvalid(const absl::StatusOr<GradientEstimate>& result, const std::string& field) {
  EXPECT_EQ(result.status().code(), absl::StatusCode::kInvalidArgument) << field;
  EXPECT_THAT(std::string(result.status().message()), HasSubstr(field));
}

TEST(EstimateGradient, RejectsThetasOfTheWrongShape) {
  const RandomBatch batch = MakeRandomBatch();
  ExpectInvalid(EstimateGradient(batch.dist, batch.thetas.leftCols(2), batch.returns, {}),
                "thetas");
  ExpectInvalid(EstimateGradient(batch.dist, RowMatrix(0, 3), Eigen::VectorXd(0), {}), "thetas");
}

TEST(EstimateGradient, RejectsReturnsOfTheWrongLength) {
  const RandomBatch batch = MakeRandomBatch();
  ExpectInvalid(EstimateGradient(batch.dist, batch.thetas, batch.returns.head(63), {}), "returns");
}

TEST(EstimateGradient, RejectsNonFiniteReturnsNamingTheEntry) {
  const RandomBatch batch = MakeRandomBatch();
  for (double bad : {std::nan(""), std::numeric_limits<double>::infinity()}) {
    Eigen::VectorXd returns = batch.returns;
    returns[5] = bad;
    ExpectInvalid(EstimateGradient(batch.dist, batch.thetas, returns, {}), "returns[5]");
  }
}

TEST(EstimateGradient, RejectsNonFiniteThetas) {
  const RandomBatch batch = MakeRandomBatch();
  RowMatrix thetas = batch.thetas;
  thetas(3, 1) = std::nan("");
  ExpectInvalid(EstimateGradient(batch.dist, thetas, batch.returns, {}), "thetas");
}

TEST(EstimateGradient, RejectsBadWeights) {
  const RandomBatch batch = MakeRandomBatch();
  auto with = [&](const Eigen::VectorXd& w) {
    return EstimateGradient(batch.dist, batch.thetas, batch.returns, {}, w);
  };
  ExpectInvalid(with(batch.weights.head(10)), "weights");
  Eigen::VectorXd negative = batch.weights;
  negative[0] = -negative[0];
  negative[1] += 2 * batch.weights[0];  // still sums to 1
  ExpectInvalid(with(negative), "weights");
  Eigen::VectorXd nan = batch.weights;
  nan[2] = std::nan("");
  ExpectInvalid(with(nan), "weights");
  ExpectInvalid(with(0.9 * batch.weights), "weights");
}

TEST(EstimateGradient, RejectsNegativeOrNonFiniteLambda) {
  const RandomBatch batch = MakeRandomBatch();
  for (double lambda : {-1e-6, std::nan(""), std::numeric_limits<double>::infinity()}) {
    EstimatorOptions options = ExactOptions(true);
    options.lambda = lambda;
    ExpectInvalid(EstimateGradient(batch.dist, batch.thetas, batch.returns, options), "lambda");
  }
}

TEST(EstimateGradient, RejectsAnInvalidDistribution) {
  RandomBatch batch = MakeRandomBatch();
  batch.dist.tau[1] = 0.0;
  ExpectInvalid(EstimateGradient(batch.dist, batch.thetas, batch.returns, {}), "tau[1]");
}

// ===========================================================================
// Names and options.

TEST(Method, NamesRoundTrip) {
  for (Method m : {Method::kPgpe, Method::kPgpeOb, Method::kRPgpe, Method::kRPgpeOb}) {
    const absl::StatusOr<Method> parsed = ParseMethod(MethodName(m));
    ASSERT_TRUE(parsed.ok()) << parsed.status();
    EXPECT_EQ(*parsed, m);
  }
  EXPECT_EQ(MethodName(Method::kRPgpeOb), "r-pgpe-ob");
  const absl::StatusOr<Method> bad = ParseMethod("rpgpe");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(bad.status().message()), HasSubstr("method"));
}

TEST(VarianceGradientName, RoundTrips) {
  for (VarianceGradient f : {VarianceGradient::kPaper, VarianceGradient::kExact}) {
    const absl::StatusOr<VarianceGradient> parsed = ParseVarianceGradient(VarianceGradientName(f));
    ASSERT_TRUE(parsed.ok()) << parsed.status();
    EXPECT_EQ(*parsed, f);
  }
  const absl::StatusOr<VarianceGradient> bad = ParseVarianceGradient("full");
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(bad.status().message()), HasSubstr("variance_gradient"));
}

TEST(OptionsFor, SetsBaselineAndRegularizationFromTheMethod) {
  const EstimatorOptions pgpe = OptionsFor(Method::kPgpe, VarianceGradient::kExact, 0.3);
  EXPECT_FALSE(pgpe.subtract_baseline);
  EXPECT_FALSE(pgpe.regularize);
  EXPECT_EQ(pgpe.lambda, 0.0);
  const EstimatorOptions ob = OptionsFor(Method::kRPgpeOb, VarianceGradient::kExact, 0.3);
  EXPECT_TRUE(ob.subtract_baseline);
  EXPECT_TRUE(ob.regularize);
  EXPECT_EQ(ob.variance_gradient, VarianceGradient::kExact);
  EXPECT_EQ(ob.lambda, 0.3);
}

}  // namespace
}  // namespace rpgpe
