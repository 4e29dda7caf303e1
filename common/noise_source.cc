#include "common/noise_source.h"

#include "common/random.h"

namespace rpgpe {

CounterNoise::CounterNoise(uint64_t seed, int64_t iteration, int samples, int dim,
                           Sampling sampling)
    : seed_(seed), iteration_(iteration), samples_(samples), dim_(dim), sampling_(sampling) {}

void CounterNoise::Fill(int n, int begin, int count, double* z) const {
  // SampleNoise's cells: with symmetric sampling, samples 2m and 2m + 1 share
  // cell m and the odd one is negated.
  const bool mirrored = sampling_ == Sampling::kSymmetric && (n % 2 == 1);
  const int64_t cell = sampling_ == Sampling::kSymmetric ? n / 2 : n;
  FillNormals(seed_, static_cast<uint64_t>(iteration_), static_cast<uint64_t>(cell),
              StreamId::kParameterNoise, begin, count, z);
  if (mirrored) {
    for (int j = 0; j < count; ++j) z[j] = -z[j];
  }
}

ThetaMatrixNoise::ThetaMatrixNoise(const RowMatrix& thetas, const SearchDistribution& dist)
    : thetas_(thetas), dist_(dist), inv_tau_(dist.tau.cwiseInverse()) {}

void ThetaMatrixNoise::Fill(int n, int begin, int count, double* z) const {
  const double* theta = thetas_.row(n).data() + begin;
  const double* eta = dist_.eta.data() + begin;
  const double* inv_tau = inv_tau_.data() + begin;
  for (int j = 0; j < count; ++j) z[j] = (theta[j] - eta[j]) * inv_tau[j];
}

}  // namespace rpgpe
