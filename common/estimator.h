// Policy-gradient estimators of PGPE and variance-regularized PGPE from one
// batch of N samples (paper sections 2 and 3).
//
// Inputs: thetas (N x d, row n = theta_n), returns R (N), the distribution
// rho = (eta, tau) the thetas were drawn from, and optional sample weights w
// (N, summing to 1; default 1/N). Weighted averages E_w[f] = sum_n w_n f_n
// reduce to the paper's sample means for uniform weights; non-uniform weights
// let the same code compute exact expectations from quadrature nodes.
//
// With g_n = grad_rho log p(theta_n | rho) (2d), h_n its per-component second
// derivative and r_n = R_n - b (b = 0 without baseline):
//   grad J-hat   = E_w[r g]                                          (eq. 4)
//   b-hat        = E_w[R |g|^2] / E_w[|g|^2]                         (eq. 8)
//   V-hat        = sum_i E_w[(r g_i)^2] - (E_w[r g_i])^2             (eq. 7)
//   grad V paper = E_w[r^2 (g_i^3 + 2 g_i h_i)] - 2 J_i E_w[r (g_i^2 + h_i)]
//                  (section 3: only the j = i term of sum_j is differentiated)
//   grad V exact = E_w[r^2 (g_i |g|^2 + 2 sum_j g_j d_i g_j)]
//                  - 2 E_w[r (g_i (g . J) + sum_j J_j d_i g_j)]
//     where d_i g_j = d2 log p / d rho_i d rho_j is non-zero only for j = i and
//     for the (eta_k, tau_k) pair of the same coordinate (-2 z_k / tau_k^2).
//     This is d/d rho_i of V(rho) = sum_j E[R^2 g_j^2] - sum_j J_j^2 with
//     every j kept (see docs/variance-gradient.md for the derivation).
//   direction    = grad J-hat - lambda grad V-hat
//
// The symmetric-difference estimator (SyS-PGPE, Sehnke et al. 2010; derived
// in docs/estimators-field.md) needs antithetic pairs: samples 2m and 2m + 1
// with z_{2m+1} = -z_{2m} (Sampling::kSymmetric), M = N / 2 pairs, pair
// weights W_m = w_{2m} + w_{2m+1}, and reads only the even samples' noise.
// With R^+_m = R_{2m}, R^-_m = R_{2m+1}, d_m = (R^+ - R^-) / 2,
// b = E_W[(R^+ + R^-) / 2] (the batch mean return) and
// a_m = (R^+ + R^-) / 2 - b, and g = the score at the + member:
//   grad J-hat eta = E_W[d g_eta] = E_W[d z / tau]
//   grad J-hat tau = E_W[a g_tau] = E_W[a (z^2 - 1) / tau]
//   V-hat          = sum_i E_W[X_i^2] - (E_W[X_i])^2, X = (d g_eta, a g_tau)
// (the trace of the sample covariance of the per-pair term). It is not
// regularized (see the doc for why the paper's grad V does not carry over).
//
// The engine streams: it never holds the N x d matrix, but asks a
// NoiseSource (common/noise_source.h) for one sample's z over a chunk of
// kEstimatorChunk columns at a time and reduces per parameter. The baseline
// enters linearly, so one pass over the noise computes grad J, V-hat and the
// paper-form moments for any b: with R' = R - R_min and b' = b - R_min,
//   E_w[(R' - b') X] = E_w[R' X] - b' E_w[X],
//   E_w[(R' - b')^2 X] = E_w[R'^2 X] - 2 b' E_w[R' X] + b'^2 E_w[X],
// and b' = E_w[R' |g|^2] / E_w[|g|^2] from per-sample |g_n|^2 of the same
// pass. The exact grad V needs s_n = g_n . J-hat, hence two more passes
// (s_n, then the per-parameter sums). Passes over the noise:
//   no regularizer or paper form: 1; exact form: 3.
// Cost O(N d) per pass; memory O(N + d): at most 20 d-sized accumulators, the
// outputs (6 d) and N x kEstimatorGroups per-sample partial sums.
//
// Determinism: per-parameter sums run over samples in index order. A
// per-sample sum over parameters (|g_n|^2, s_n) is the sum, in group order,
// of each group's sum, where the chunks are cut into at most kEstimatorGroups
// runs of ceil(chunks / kEstimatorGroups) consecutive chunks; a group's sum
// is its chunks' sums added in order, and a chunk's sum is taken over 8
// interleaved lanes (k mod 8) combined as ((l0 + l1) + (l2 + l3)) +
// ((l4 + l5) + (l6 + l7)). Nothing depends on the number of threads, how
// groups are split between them, or the vector width the code runs with.
#ifndef RPGPE_COMMON_ESTIMATOR_H_
#define RPGPE_COMMON_ESTIMATOR_H_

#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/noise_source.h"
#include "common/search_distribution.h"
#include "common/thread_pool.h"

namespace rpgpe {

enum class Method { kPgpe = 0, kPgpeOb = 1, kRPgpe = 2, kRPgpeOb = 3, kSysPgpe = 4 };
enum class VarianceGradient { kPaper = 0, kExact = 1 };

// Names: MethodName, ParseMethod, VarianceGradientName, ... in names.h.

// What the trainer feeds the estimator instead of the raw returns
// (docs/estimators-field.md). The optimal baseline, V-hat and grad V then
// act on the shaped values; records and the adaptive lambda rule keep the
// raw returns.
enum class FitnessShaping {
  kNone = 0,           // the returns themselves
  kCenteredRanks = 1,  // OpenAI ES: rank / (N - 1) - 0.5, in [-0.5, 0.5]
};

// The shaped returns (N). kCenteredRanks: sample n's rank is the number of
// samples with a smaller return, plus the number of earlier samples (index
// < n) with an equal one (ties broken by sample index, so equal returns get
// distinct, deterministic ranks); the shaped value is rank / (N - 1) - 0.5
// (exactly representable ends -0.5 and 0.5). N = 1: 0 (the only sample is
// the median). N = 0: empty.
Eigen::VectorXd ShapeReturns(FitnessShaping shaping, const Eigen::VectorXd& returns);

inline bool UsesBaseline(Method m) { return m == Method::kPgpeOb || m == Method::kRPgpeOb; }
inline bool IsRegularized(Method m) { return m == Method::kRPgpe || m == Method::kRPgpeOb; }
// The symmetric-difference estimator (needs Sampling::kSymmetric).
inline bool IsSymmetricDifference(Method m) { return m == Method::kSysPgpe; }

struct EstimatorOptions {
  bool subtract_baseline = false;
  // Compute grad V-hat (and use it in the direction with weight lambda).
  bool regularize = false;
  VarianceGradient variance_gradient = VarianceGradient::kPaper;
  double lambda = 0.0;  // >= 0; used only when regularize
  // The SyS-PGPE estimator (above) instead of the score-function one; then
  // subtract_baseline and regularize must be false (its baseline is the
  // batch mean, part of the estimator).
  bool symmetric_difference = false;
};

EstimatorOptions OptionsFor(Method method, VarianceGradient form, double lambda);

struct GradientEstimate {
  double baseline = 0.0;      // b subtracted from every return (0 when off; SyS: the mean)
  Eigen::VectorXd grad_j;     // 2d
  Eigen::VectorXd grad_v;     // 2d; zero when !regularize
  double v_hat = 0.0;         // V-hat of (R - b) grad log p
  Eigen::VectorXd direction;  // 2d: grad_j - lambda grad_v
};

// Columns per reduction chunk: part of the definition of the per-sample sums
// (see above), not a tuning knob.
inline constexpr int kEstimatorChunk = 128;
// At most this many groups of chunks hold per-sample partial sums (also the
// most threads one estimate can use): part of the definition too.
inline constexpr int kEstimatorGroups = 64;

// Buffers the engine reuses between calls (its d-sized accumulators, 1 / tau
// and the per-sample partial sums), so that an iteration does not allocate
// and fault in fresh pages each time (at N = 100, d = 1e6 that was half of
// the iteration). Contents between calls mean nothing. Not thread safe: one
// call at a time per workspace.
struct EstimatorWorkspace {
  std::vector<double> s1, s0, q2, q1, q0, c2, c1, c0, k1, k0;  // 2d each, as needed
  std::vector<double> inv_tau, inv_tau2;                       // d
  std::vector<double> norm_partial, dot_partial;               // groups x N
};

// The estimate from the batch whose noise `noise` yields (N = noise.samples(),
// d = noise.dim()). Chunks of columns are spread over `pool`'s threads (the
// caller only waits); nullptr runs them on the calling thread. `workspace`
// (optional) keeps the buffers for the next call. The result is the same,
// bit for bit, for any pool and workspace.
// InvalidArgument for a shape mismatch, N < 1, a non-finite return, weight or
// noise value, negative weights, weights not summing to 1 (within 1e-9), or
// an invalid distribution; with symmetric_difference also for an odd N, a
// noise source without antithetic pairs (NoiseSource::antithetic()), or
// subtract_baseline / regularize set.
absl::StatusOr<GradientEstimate> EstimateGradient(
    const SearchDistribution& dist, const NoiseSource& noise, const Eigen::VectorXd& returns,
    const EstimatorOptions& options, const std::optional<Eigen::VectorXd>& weights = std::nullopt,
    ThreadPool* pool = nullptr, EstimatorWorkspace* workspace = nullptr);

// The same from a matrix of thetas (ThetaMatrixNoise), N x d.
absl::StatusOr<GradientEstimate> EstimateGradient(
    const SearchDistribution& dist, const RowMatrix& thetas, const Eigen::VectorXd& returns,
    const EstimatorOptions& options, const std::optional<Eigen::VectorXd>& weights = std::nullopt);

// The optimal baseline b-hat of eq. 8 alone. 0 when every score is zero.
double OptimalBaseline(const SearchDistribution& dist, const RowMatrix& thetas,
                       const Eigen::VectorXd& returns,
                       const std::optional<Eigen::VectorXd>& weights = std::nullopt);

// V-hat (eq. 7) of R grad log p for the given returns, without baseline.
double GradientVariance(const SearchDistribution& dist, const RowMatrix& thetas,
                        const Eigen::VectorXd& returns,
                        const std::optional<Eigen::VectorXd>& weights = std::nullopt);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ESTIMATOR_H_
