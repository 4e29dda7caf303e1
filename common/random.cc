#include "common/random.h"

#include <cmath>

#include "common/portable_math.h"

namespace rpgpe {
namespace {

constexpr uint32_t kPhiloxM0 = 0xD2511F53u;
constexpr uint32_t kPhiloxM1 = 0xCD9E8D57u;
constexpr uint32_t kPhiloxW0 = 0x9E3779B9u;
constexpr uint32_t kPhiloxW1 = 0xBB67AE85u;

inline void MulHiLo(uint32_t a, uint32_t b, uint32_t* hi, uint32_t* lo) {
  const uint64_t product = static_cast<uint64_t>(a) * b;
  *hi = static_cast<uint32_t>(product >> 32);
  *lo = static_cast<uint32_t>(product);
}

// 53 random bits, offset by half a unit: values in (0, 1). For the largest
// value, 2^53 - 1, the sum 2^53 - 0.5 is not a double and rounds (ties to
// even) to 2^53, i.e. to exactly 1: cap at the largest double below 1. Every
// other value is unchanged.
inline double UniformFromBits(uint64_t bits) {
  const double u = (static_cast<double>(bits >> 11) + 0.5) * 0x1.0p-53;
  return u < 1.0 ? u : 0x1.fffffffffffffp-1;
}

}  // namespace

std::array<uint32_t, 4> Philox4x32(std::array<uint32_t, 4> ctr, std::array<uint32_t, 2> key) {
  for (int round = 0; round < 10; ++round) {
    uint32_t hi0, lo0, hi1, lo1;
    MulHiLo(kPhiloxM0, ctr[0], &hi0, &lo0);
    MulHiLo(kPhiloxM1, ctr[2], &hi1, &lo1);
    ctr = {hi1 ^ ctr[1] ^ key[0], lo1, hi0 ^ ctr[3] ^ key[1], lo0};
    key[0] += kPhiloxW0;
    key[1] += kPhiloxW1;
  }
  return ctr;
}

namespace random_internal {

PhiloxCell CellOf(uint64_t seed, uint64_t iteration, uint64_t index, StreamId stream) {
  return PhiloxCell{
      .key = {static_cast<uint32_t>(seed), static_cast<uint32_t>(seed >> 32)},
      // Counter words: [block, index, iteration, stream | high bits].
      // Iterations and indices are below 2^32 in any valid job; their high
      // bits are folded into the last word so distinct cells never collide
      // for iteration, index < 2^32 and stream < 2^8.
      .counter = {0u, static_cast<uint32_t>(index), static_cast<uint32_t>(iteration),
                  static_cast<uint32_t>(stream) |
                      (static_cast<uint32_t>((index >> 32) ^ (iteration >> 32)) << 8)}};
}

}  // namespace random_internal

RandomStream::RandomStream(uint64_t seed, uint64_t iteration, uint64_t index, StreamId stream)
    : stream_(stream) {
  const random_internal::PhiloxCell cell = random_internal::CellOf(seed, iteration, index, stream);
  key_ = cell.key;
  counter_ = cell.counter;
}

void RandomStream::Refill() {
  block_ = Philox4x32(counter_, key_);
  ++counter_[0];
  next_word_ = 0;
}

uint64_t RandomStream::NextU64() {
  if (next_word_ > 2) Refill();
  const uint64_t lo = block_[next_word_];
  const uint64_t hi = block_[next_word_ + 1];
  next_word_ += 2;
  return (hi << 32) | lo;
}

double RandomStream::Uniform() { return UniformFromBits(NextU64()); }

double RandomStream::Normal() {
  if (has_cached_normal_) {
    has_cached_normal_ = false;
    return cached_normal_;
  }
  // Box-Muller with rpgpe's own log and cos/sin (common/portable_math.h):
  // correctly rounded operations only, so every platform draws the same bits.
  // One Philox block (two uniforms) makes two normals.
  const double radius = std::sqrt(-2.0 * PortableLog(Uniform()));
  double cos_angle = 0.0;
  double sin_angle = 0.0;
  PortableCosSinTwoPi(Uniform(), &cos_angle, &sin_angle);
  cached_normal_ = radius * sin_angle;
  has_cached_normal_ = true;
  return radius * cos_angle;
}

namespace random_internal {

std::array<double, 2> NormalPairFromWords(std::array<uint32_t, 4> w) {
  // The same operations as Normal() on a fresh block.
  const double u1 = UniformFromBits((uint64_t{w[1]} << 32) | w[0]);
  const double u2 = UniformFromBits((uint64_t{w[3]} << 32) | w[2]);
  const double radius = std::sqrt(-2.0 * PortableLog(u1));
  double cos_angle = 0.0;
  double sin_angle = 0.0;
  PortableCosSinTwoPi(u2, &cos_angle, &sin_angle);
  return {radius * cos_angle, radius * sin_angle};
}

}  // namespace random_internal

}  // namespace rpgpe
