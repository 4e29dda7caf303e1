// Where the estimator reads the standardised noise z of a batch from.
//
// z_{n,k} is sample n's noise in parameter k (theta_{n,k} = eta_k + tau_k
// z_{n,k}), for n < samples() and k < dim(). The estimator
// (common/estimator.h) never holds the N x d matrix: it asks for one sample's
// z over a range of columns at a time, so its memory is O(N + d) plus a block
// buffer, whatever the source.
//
// Two sources:
//   * CounterNoise regenerates z from (seed, iteration, sample index) with the
//     same counter-based stream the workers use (SampleNoise): the
//     coordinator's and `rpgpe local`'s source, O(1) memory.
//   * ThetaMatrixNoise reads z = (theta - eta) / tau from a given N x d matrix
//     of thetas: the source for batches that are not drawn from a job's
//     stream (quadrature nodes in the tests, hand-made batches).
//
// Thread safety: Fill is const and may be called from several threads at
// once.
#ifndef RPGPE_COMMON_NOISE_SOURCE_H_
#define RPGPE_COMMON_NOISE_SOURCE_H_

#include <cstdint>

#include "common/search_distribution.h"

namespace rpgpe {

class NoiseSource {
 public:
  virtual ~NoiseSource() = default;

  virtual int samples() const = 0;  // N
  virtual int dim() const = 0;      // d

  // z[j] = z_{n, begin + j} for j < count.
  // REQUIRES: 0 <= n < samples(), 0 <= begin, begin + count <= dim().
  virtual void Fill(int n, int begin, int count, double* z) const = 0;

  // True when every z the source yields is finite (a regenerated stream
  // always is); false when the source must be checked (a matrix may hold
  // anything).
  virtual bool always_finite() const = 0;

  // True when the source guarantees antithetic pairs: samples() is even and
  // z_{2m+1,k} = -z_{2m,k} exactly, for every m and k (what the
  // symmetric-difference estimator needs). False unless a source says so.
  virtual bool antithetic() const { return false; }
};

// The training noise of one iteration of a job: sample n's z is
// SampleNoise(seed, iteration, n, sampling, kParameterNoise), bit for bit.
class CounterNoise : public NoiseSource {
 public:
  CounterNoise(uint64_t seed, int64_t iteration, int samples, int dim, Sampling sampling);

  int samples() const override { return samples_; }
  int dim() const override { return dim_; }
  void Fill(int n, int begin, int count, double* z) const override;
  bool always_finite() const override { return true; }
  // Symmetric sampling negates the even sample's noise (SampleNoise).
  bool antithetic() const override {
    return sampling_ == Sampling::kSymmetric && samples_ % 2 == 0;
  }

 private:
  const uint64_t seed_;
  const int64_t iteration_;
  const int samples_;
  const int dim_;
  const Sampling sampling_;
};

// z_{n,k} = (thetas(n, k) - eta_k) * (1 / tau_k), the standardisation the
// materialized estimator always used. `thetas` and `dist` must outlive this.
class ThetaMatrixNoise : public NoiseSource {
 public:
  ThetaMatrixNoise(const RowMatrix& thetas, const SearchDistribution& dist);

  int samples() const override { return static_cast<int>(thetas_.rows()); }
  int dim() const override { return static_cast<int>(thetas_.cols()); }
  void Fill(int n, int begin, int count, double* z) const override;
  bool always_finite() const override { return false; }

 private:
  const RowMatrix& thetas_;
  const SearchDistribution& dist_;
  Eigen::VectorXd inv_tau_;  // d: 1 / tau, computed once
};

}  // namespace rpgpe

#endif  // RPGPE_COMMON_NOISE_SOURCE_H_
