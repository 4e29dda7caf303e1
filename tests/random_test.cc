// Specification of the counter-based random numbers (common/random.h):
// Philox4x32-10 against the Random123 known-answer vectors, the cell layout of
// RandomStream, and the ranges and moments of Uniform and Normal.
//
// Statistical checks run at fixed seeds, so they are deterministic; their
// tolerances are 5 standard errors of the CLT, i.e. a correct generator would
// fail one with probability ~6e-7 for an arbitrary seed.
#include "common/random.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <iostream>
#include <set>
#include <vector>

#include "common/portable_math.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

using Block = std::array<uint32_t, 4>;

// Known-answer vectors from Random123's kat_vectors ("philox4x32 10 ..."):
// counter words c0..c3, key words k0 k1, output words o0..o3, each listed in
// array-index order. Our Philox4x32(counter, key) takes the same word order.
TEST(Philox4x32, MatchesRandom123KnownAnswerForZeroCounterAndKey) {
  EXPECT_EQ(Philox4x32({0u, 0u, 0u, 0u}, {0u, 0u}),
            (Block{0x6627e8d5u, 0xe169c58du, 0xbc57ac4cu, 0x9b00dbd8u}));
}

TEST(Philox4x32, MatchesRandom123KnownAnswerForAllOnesCounterAndKey) {
  EXPECT_EQ(
      Philox4x32({0xffffffffu, 0xffffffffu, 0xffffffffu, 0xffffffffu}, {0xffffffffu, 0xffffffffu}),
      (Block{0x408f276du, 0x41c83b0eu, 0xa20bc7c6u, 0x6d5451fdu}));
}

TEST(Philox4x32, MatchesRandom123KnownAnswerForPiDigits) {
  EXPECT_EQ(
      Philox4x32({0x243f6a88u, 0x85a308d3u, 0x13198a2eu, 0x03707344u}, {0xa4093822u, 0x299f31d0u}),
      (Block{0xd16cfe09u, 0x94fdccebu, 0x5001e420u, 0x24126ea1u}));
}

// The stream of a cell is the sequence of Philox blocks with counter
// [block, index, iteration, stream] under key [seed low, seed high], read as
// 64-bit values (word1 << 32 | word0), (word3 << 32 | word2). Pinning this
// layout pins every random number a job draws, in every process.
TEST(RandomStream, DrawsPhiloxBlocksOfTheCellCounterUnderTheSeedKey) {
  const uint64_t seed = 0x0123456789abcdefull;
  RandomStream rng(seed, /*iteration=*/7, /*index=*/11, StreamId::kRollout);
  for (uint32_t block = 0; block < 3; ++block) {
    const Block expected = Philox4x32({block, 11u, 7u, 1u}, {0x89abcdefu, 0x01234567u});
    EXPECT_EQ(rng.NextU64(), (uint64_t{expected[1]} << 32) | expected[0]) << "block " << block;
    EXPECT_EQ(rng.NextU64(), (uint64_t{expected[3]} << 32) | expected[2]) << "block " << block;
  }
}

std::vector<uint64_t> FirstDraws(uint64_t seed, uint64_t iteration, uint64_t index, StreamId stream,
                                 int count) {
  RandomStream rng(seed, iteration, index, stream);
  std::vector<uint64_t> draws(count);
  for (uint64_t& x : draws) x = rng.NextU64();
  return draws;
}

TEST(RandomStream, SameCellGivesTheSameSequence) {
  RandomStream a(42, 3, 5, StreamId::kParameterNoise);
  RandomStream b(42, 3, 5, StreamId::kParameterNoise);
  for (int i = 0; i < 1000; ++i) {
    ASSERT_EQ(a.NextU64(), b.NextU64()) << "draw " << i;
    // Bitwise equality, Normal's cached second value included.
    ASSERT_EQ(a.Normal(), b.Normal()) << "draw " << i;
    ASSERT_EQ(a.Uniform(), b.Uniform()) << "draw " << i;
  }
}

// Cells that differ in iteration, index or stream have different counters,
// and Philox is a bijection of the counter for a fixed key, so their first
// blocks are necessarily different (not merely with high probability).
TEST(RandomStream, CellsDifferingInIterationIndexOrStreamHaveDifferentSequences) {
  const std::vector<uint64_t> base = FirstDraws(42, 3, 5, StreamId::kParameterNoise, 2);
  EXPECT_NE(FirstDraws(42, 4, 5, StreamId::kParameterNoise, 2), base);
  EXPECT_NE(FirstDraws(42, 3, 6, StreamId::kParameterNoise, 2), base);
  EXPECT_NE(FirstDraws(42, 3, 5, StreamId::kRollout, 2), base);
  // Swapping iteration and index must not alias either.
  EXPECT_NE(FirstDraws(42, 5, 3, StreamId::kParameterNoise, 2), base);
  // A different seed is a different key.
  EXPECT_NE(FirstDraws(43, 3, 5, StreamId::kParameterNoise, 2), base);

  // All cells of a small grid are pairwise distinct.
  std::set<std::vector<uint64_t>> seen;
  int cells = 0;
  for (uint64_t iteration = 0; iteration < 4; ++iteration) {
    for (uint64_t index = 0; index < 4; ++index) {
      for (StreamId stream :
           {StreamId::kParameterNoise, StreamId::kRollout, StreamId::kTestParameter,
            StreamId::kTestRollout, StreamId::kInitialization, StreamId::kEnvironmentSetup}) {
        seen.insert(FirstDraws(42, iteration, index, stream, 2));
        ++cells;
      }
    }
  }
  EXPECT_EQ(static_cast<int>(seen.size()), cells);
}

// Successive draws of one stream walk the block counter: no block repeats.
TEST(RandomStream, SuccessiveBlocksOfAStreamDiffer) {
  const std::vector<uint64_t> draws = FirstDraws(7, 0, 0, StreamId::kParameterNoise, 2000);
  EXPECT_EQ(std::set<uint64_t>(draws.begin(), draws.end()).size(), draws.size());
}

TEST(RandomStream, UniformLiesInOpenUnitIntervalWithMeanOneHalf) {
  constexpr int kDraws = 1'000'000;
  RandomStream rng(2024, 0, 0, StreamId::kRollout);
  double sum = 0.0;
  for (int i = 0; i < kDraws; ++i) {
    const double u = rng.Uniform();
    ASSERT_GT(u, 0.0) << "draw " << i;
    ASSERT_LT(u, 1.0) << "draw " << i;
    sum += u;
  }
  // Var U(0,1) = 1/12; the sample mean has standard error sqrt(1/(12 n)).
  const double standard_error = std::sqrt(1.0 / (12.0 * kDraws));
  EXPECT_NEAR(sum / kDraws, 0.5, 5.0 * standard_error);
}

// Draws `blocks` whole Philox blocks so the next NextU64 reads block `blocks`.
void SkipBlocks(RandomStream* rng, uint32_t blocks) {
  for (uint32_t b = 0; b < blocks; ++b) {
    rng->NextU64();
    rng->NextU64();
  }
}

// Edge cells, found offline by inverting Philox4x32-10 (each round is
// invertible: the multipliers are odd). The cells use iterations above 2^32,
// outside any job, but Uniform's contract "(0, 1): never exactly 0 or 1" holds
// for every cell.
//
// Block 24366 of this cell has word1 = 0xffffffff and word0 >= 0xfffff800, so
// NextU64() >> 11 == 2^53 - 1: the largest 53-bit value Uniform can see.
TEST(RandomStream, UniformIsBelowOneForTheLargest53BitValue) {
  RandomStream rng(0x806f033cbe160498ull, 0x0066d5fe7d990c9dull, 3972812556ull,
                   StreamId::kInitialization);
  SkipBlocks(&rng, 24366);
  // The exact value (2^53 - 1 + 0.5) 2^-53 = 1 - 2^-54 is not a double; the
  // largest double below 1 is 1 - 2^-53.
  EXPECT_LT(rng.Uniform(), 1.0);
}

// Block 45642 of this cell has word1 = 0 and word0 < 0x800, so
// NextU64() >> 11 == 0: the smallest value Uniform can see.
TEST(RandomStream, UniformIsAboveZeroForTheSmallest53BitValue) {
  RandomStream rng(0x6cc2ef2d0e10fab6ull, 0x00b25fe89dbb2219ull, 800008977ull, StreamId::kRollout);
  SkipBlocks(&rng, 45642);
  EXPECT_EQ(rng.Uniform(), 0x1.0p-54);  // (0 + 0.5) 2^-53, exact.
}

TEST(RandomStream, NormalHasStandardNormalMoments) {
  constexpr int kDraws = 1'000'000;
  RandomStream rng(99, 1, 2, StreamId::kParameterNoise);
  double sum = 0.0, sum2 = 0.0, sum4 = 0.0, lag_product = 0.0, previous = 0.0;
  for (int i = 0; i < kDraws; ++i) {
    const double z = rng.Normal();
    ASSERT_TRUE(std::isfinite(z));
    sum += z;
    sum2 += z * z;
    sum4 += z * z * z * z;
    if (i > 0) lag_product += z * previous;
    previous = z;
  }
  const double n = kDraws;
  const double mean = sum / n;
  const double variance = sum2 / n - mean * mean;
  // CLT at 5 sigma, for Z ~ N(0, 1):
  //   sample mean: Var Z = 1                     -> SE sqrt(1 / n)
  //   sample variance: Var Z^2 = E Z^4 - 1 = 2   -> SE sqrt(2 / n)
  //   fourth moment: Var Z^4 = E Z^8 - 9 = 96    -> SE sqrt(96 / n)
  //   lag-1 product (independent pairs, cached Box-Muller partner included):
  //   Var(Z_i Z_{i+1}) = 1                       -> SE sqrt(1 / n)
  EXPECT_NEAR(mean, 0.0, 5.0 * std::sqrt(1.0 / n));
  EXPECT_NEAR(variance, 1.0, 5.0 * std::sqrt(2.0 / n));
  EXPECT_NEAR(sum4 / n, 3.0, 5.0 * std::sqrt(96.0 / n));
  EXPECT_NEAR(lag_product / (n - 1), 0.0, 5.0 * std::sqrt(1.0 / (n - 1)));
}

// The Gaussian tail: P(|Z| > 3) = erfc(3 / sqrt 2) = 2.6998e-3. A binomial
// proportion of n draws has SE sqrt(p (1 - p) / n).
TEST(RandomStream, NormalHasGaussianTails) {
  constexpr int kDraws = 1'000'000;
  const double kTail = std::erfc(3.0 / std::sqrt(2.0));
  RandomStream rng(5, 0, 0, StreamId::kTestParameter);
  int beyond = 0;
  for (int i = 0; i < kDraws; ++i) beyond += std::abs(rng.Normal()) > 3.0;
  EXPECT_NEAR(static_cast<double>(beyond) / kDraws, kTail,
              5.0 * std::sqrt(kTail * (1.0 - kTail) / kDraws));
}

// ---------------------------------------------------- the portable functions

// Distance in units in the last place between a double and a long double
// reference (the ulp of the double nearest the reference).
double UlpDistance(double value, long double reference) {
  const double nearest = static_cast<double>(reference);
  const double ulp = std::nextafter(std::abs(nearest), INFINITY) - std::abs(nearest);
  return static_cast<double>(std::abs(static_cast<long double>(value) - reference) / ulp);
}

// PortableLog against glibc's logl (x87 extended precision: its own error,
// under 1 ulp of long double, is 2^-11 of a double ulp) on every input the
// Box-Muller transform sees (uniforms in (0, 1), across all their binades)
// and beyond. The bound: 0.5 ulp from the final rounding, and the rounding of
// the correction terms hfsq and s (hfsq + R), each at most |f| / 2 of the
// result, under 0.5 ulp together: a faithful logarithm, within 1 ulp.
TEST(PortableLog, IsWithinTwoUlpOfTheExactLogarithm) {
  RandomStream rng(2026, 12, 15, StreamId::kEnvironmentSetup);
  double worst = 0.0;
  for (int i = 0; i < 1'000'000; ++i) {
    // Uniform in (0, 1), then scaled into a random binade in [2^-60, 2^60).
    const double u = rng.Uniform();
    const int binade = static_cast<int>(rng.NextU64() % 121) - 60;
    for (const double x : {u, std::ldexp(0.5 + 0.5 * u, binade)}) {
      worst = std::max(worst, UlpDistance(PortableLog(x), std::log(static_cast<long double>(x))));
    }
  }
  EXPECT_LT(worst, 1.0);
  std::cout << "[ accuracy ] PortableLog: worst " << worst << " ulp" << std::endl;
  EXPECT_EQ(PortableLog(1.0), 0.0);
}

// cos(2 pi u), sin(2 pi u) against long double references, including the
// quadrant boundaries where the reduction switches branches. The bound: the
// final rounding (0.5 ulp of 1, 1.1e-16), x = r fl(pi/2) rounded (0.5 ulp of
// pi/4, 5.6e-17) and fl(pi/2)'s own error times |r| <= 1/2 (3.1e-17), and the
// Horner steps (below 5e-17 after the factor x^2 <= 0.62): 2.5e-16 in all,
// within 2 ulp of 1.
TEST(PortableCosSinTwoPi, IsWithinTwoUlpOfOneOfTheExactValues) {
  const long double kTwoPi = 6.283185307179586476925286766559L;
  RandomStream rng(7, 7, 7, StreamId::kEnvironmentSetup);
  double worst = 0.0;
  auto check = [&](double u) {
    double c = 0.0, s = 0.0;
    PortableCosSinTwoPi(u, &c, &s);
    const long double angle = kTwoPi * static_cast<long double>(u);
    worst = std::max({worst, static_cast<double>(std::abs(c - std::cos(angle))),
                      static_cast<double>(std::abs(s - std::sin(angle)))});
  };
  for (int i = 0; i < 1'000'000; ++i) check(rng.Uniform());
  for (const double edge : {0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875}) {
    check(edge);
    check(std::nextafter(edge, 1.0));
    if (edge > 0.0) check(std::nextafter(edge, 0.0));
  }
  check(0x1.fffffffffffffp-1);
  EXPECT_LE(worst, 2.0 * 0x1.0p-52);
  std::cout << "[ accuracy ] PortableCosSinTwoPi: worst absolute error " << worst << std::endl;
  double c = 0.0, s = 0.0;
  PortableCosSinTwoPi(0.0, &c, &s);
  EXPECT_EQ(c, 1.0);
  EXPECT_EQ(s, 0.0);
}

// Kolmogorov-Smirnov against the standard normal CDF: for n draws the
// statistic D exceeds sqrt(-ln(alpha / 2) / (2n)) with probability at most
// alpha (the asymptotic Kolmogorov bound); alpha = 1e-6 as for the 5-sigma
// checks above.
TEST(RandomStream, NormalPassesKolmogorovSmirnov) {
  constexpr int kDraws = 200'000;
  RandomStream rng(31, 4, 1, StreamId::kParameterNoise);
  std::vector<double> z(kDraws);
  for (double& v : z) v = rng.Normal();
  std::sort(z.begin(), z.end());
  double d = 0.0;
  for (int i = 0; i < kDraws; ++i) {
    const double cdf = 0.5 * std::erfc(-z[i] / std::sqrt(2.0));
    d = std::max(
        {d, cdf - static_cast<double>(i) / kDraws, static_cast<double>(i + 1) / kDraws - cdf});
  }
  EXPECT_LT(d, std::sqrt(-std::log(1e-6 / 2.0) / (2.0 * kDraws)));
}

// Deeper tails than the 3-sigma check: P(|Z| > 4) = 6.334e-5 and
// P(|Z| > 4.5) = 6.795e-6 over 4e6 draws (expected counts 253 and 27), each a
// binomial count within 5 standard errors.
TEST(RandomStream, NormalHasGaussianFarTails) {
  constexpr int kDraws = 4'000'000;
  RandomStream rng(8, 8, 8, StreamId::kRollout);
  int beyond4 = 0, beyond45 = 0;
  for (int i = 0; i < kDraws; ++i) {
    const double a = std::abs(rng.Normal());
    beyond4 += a > 4.0;
    beyond45 += a > 4.5;
  }
  for (const auto& [threshold, count] : {std::pair{4.0, beyond4}, std::pair{4.5, beyond45}}) {
    const double p = std::erfc(threshold / std::sqrt(2.0));
    EXPECT_NEAR(count, kDraws * p, 5.0 * std::sqrt(kDraws * p * (1.0 - p)))
        << "P(|Z| > " << threshold << ")";
  }
}

}  // namespace
}  // namespace rpgpe
