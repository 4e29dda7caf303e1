// The Gaussian search distribution of PGPE (paper eq. 5):
//   p(theta | rho) = prod_i N(theta_i; eta_i, tau_i^2),  rho = (eta, tau).
//
// Vectors over rho have length 2d and are laid out eta part first:
//   v = [v_eta(0..d-1); v_tau(0..d-1)].
//
// With u = theta - eta and z = u / tau (the standardised noise):
//   d/d eta_i   log p =  u / tau^2                = z / tau
//   d/d tau_i   log p = (u^2 - tau^2) / tau^3     = (z^2 - 1) / tau
//   d2/d eta_i2 log p = -1 / tau^2
//   d2/d tau_i2 log p = (tau^2 - 3 u^2) / tau^4   = (1 - 3 z^2) / tau^2
//   d2/d eta_i d tau_i log p = -2 u / tau^3       = -2 z / tau^2
// and every other mixed second derivative is zero.
#ifndef RPGPE_COMMON_SEARCH_DISTRIBUTION_H_
#define RPGPE_COMMON_SEARCH_DISTRIBUTION_H_

#include <Eigen/Core>
#include <cstdint>

#include "absl/status/status.h"
#include "common/random.h"

namespace rpgpe {

// N x d matrices are row-major so one sample is one contiguous row.
using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

struct SearchDistribution {
  Eigen::VectorXd eta;  // d
  Eigen::VectorXd tau;  // d, every entry > 0

  int dim() const { return static_cast<int>(eta.size()); }
};

// InvalidArgument naming `eta`/`tau` when sizes differ, an entry is not
// finite, or a tau entry is <= 0.
absl::Status ValidateDistribution(const SearchDistribution& dist);

enum class Sampling {
  kIid = 0,        // z_n ~ N(0, I) independently (the paper).
  kSymmetric = 1,  // antithetic pairs: z_{2m+1} = -z_{2m}.
};

// The standardised noise z (size d) of sample `index` of `iteration`, drawn
// from stream `stream` of the job's seed. With kSymmetric, odd indices are the
// negation of the preceding even one.
void SampleNoise(uint64_t seed, int64_t iteration, int64_t index, Sampling sampling,
                 StreamId stream, Eigen::Ref<Eigen::VectorXd> z);

// theta = eta + tau .* z for the same cell. REQUIRES: theta.size() == dist.dim().
void SampleTheta(const SearchDistribution& dist, uint64_t seed, int64_t iteration, int64_t index,
                 Sampling sampling, StreamId stream, Eigen::Ref<Eigen::VectorXd> theta);

// All N training thetas of an iteration, N x d (row n = sample n).
RowMatrix SampleThetas(const SearchDistribution& dist, uint64_t seed, int64_t iteration, int n,
                       Sampling sampling);

// log p(theta | rho). REQUIRES: theta.size() == dist.dim().
double LogDensity(const SearchDistribution& dist, const Eigen::VectorXd& theta);

// grad_rho log p(theta | rho), length 2d, eta part first.
Eigen::VectorXd Score(const SearchDistribution& dist, const Eigen::VectorXd& theta);

// The per-component second derivatives d2/d rho_i^2 log p(theta | rho),
// length 2d (the diagonal of the Hessian of log p), eta part first.
Eigen::VectorXd ScoreSecondDerivative(const SearchDistribution& dist, const Eigen::VectorXd& theta);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_SEARCH_DISTRIBUTION_H_
