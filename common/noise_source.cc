#include "common/noise_source.h"

#include <array>
#include <cmath>

#include "common/portable_math.h"
#include "common/random.h"

namespace rpgpe {
namespace {

// INTERIM (replaced by random.h's vectorized FillNormals): element begin + j
// of the normal sequence of a cell, from its Philox blocks directly.
void FillNormals(uint64_t seed, uint64_t iteration, uint64_t index, StreamId stream,
                 int64_t begin, int64_t count, double* out) {
  const std::array<uint32_t, 2> key = {static_cast<uint32_t>(seed),
                                       static_cast<uint32_t>(seed >> 32)};
  std::array<uint32_t, 4> counter = {
      0u, static_cast<uint32_t>(index), static_cast<uint32_t>(iteration),
      static_cast<uint32_t>(stream) |
          (static_cast<uint32_t>((index >> 32) ^ (iteration >> 32)) << 8)};
  auto uniform = [](uint32_t lo, uint32_t hi) {
    const uint64_t bits = (uint64_t{hi} << 32) | lo;
    const double u = (static_cast<double>(bits >> 11) + 0.5) * 0x1.0p-53;
    return u < 1.0 ? u : 0x1.fffffffffffffp-1;
  };
  for (int64_t j = 0; j < count; ++j) {
    const int64_t element = begin + j;
    counter[0] = static_cast<uint32_t>(element / 2);
    const std::array<uint32_t, 4> block = Philox4x32(counter, key);
    const double radius = std::sqrt(-2.0 * PortableLog(uniform(block[0], block[1])));
    double c = 0.0, s = 0.0;
    PortableCosSinTwoPi(uniform(block[2], block[3]), &c, &s);
    out[j] = element % 2 == 0 ? radius * c : radius * s;
  }
}

}  // namespace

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
