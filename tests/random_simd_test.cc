// FillNormals (common/random.h) against its definition, bit for bit, at every
// instruction-set level this CPU supports: element j of a cell's normal
// sequence is the (j + 1)-th RandomStream::Normal() of a fresh stream. Values
// are compared as bit patterns (memcmp), never with a tolerance: the stream
// is a contract (the Python port reproduces it).
#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <iostream>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "common/random.h"
#include "common/search_distribution.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

using random_internal::NormalPairFromWords;
using random_internal::PhiloxCell;

constexpr std::array<StreamId, 6> kStreams = {
    StreamId::kParameterNoise, StreamId::kTestParameter,  StreamId::kRollout,
    StreamId::kTestRollout,    StreamId::kInitialization, StreamId::kEnvironmentSetup};

std::vector<double> ScalarNormals(uint64_t seed, uint64_t iteration, uint64_t index,
                                  StreamId stream, int64_t n) {
  RandomStream rng(seed, iteration, index, stream);
  std::vector<double> z(n);
  for (double& v : z) v = rng.Normal();
  return z;
}

bool SameBits(const double* a, const double* b, int64_t n) {
  return n == 0 || std::memcmp(a, b, static_cast<size_t>(n) * sizeof(double)) == 0;
}

// The first index where the bit patterns differ, for failure messages.
std::string FirstDifference(const double* a, const double* b, int64_t n) {
  for (int64_t i = 0; i < n; ++i) {
    if (std::memcmp(&a[i], &b[i], sizeof(double)) != 0) {
      return "element " + std::to_string(i) + ": " + std::to_string(a[i]) + " vs " +
             std::to_string(b[i]);
    }
  }
  return "none";
}

// A bit pattern FillNormals never writes (a NaN with a payload), to detect
// writes outside [out, out + count).
constexpr uint64_t kGuardBits = 0x7ff4dead0000beefull;
double Guard() {
  double g;
  std::memcpy(&g, &kGuardBits, sizeof g);
  return g;
}
bool IsGuard(double v) { return std::memcmp(&v, &kGuardBits, sizeof v) == 0; }

// Fills [begin, begin + count) at `level` into a guarded buffer, checks
// nothing outside it was written, and returns the values.
std::vector<double> Filled(SimdLevel level, uint64_t seed, uint64_t iteration, uint64_t index,
                           StreamId stream, int64_t begin, int64_t count) {
  std::vector<double> buffer(count + 2, Guard());
  const absl::Status status =
      FillNormalsWith(level, seed, iteration, index, stream, begin, count, buffer.data() + 1);
  EXPECT_TRUE(status.ok()) << status;
  EXPECT_TRUE(IsGuard(buffer.front()) && IsGuard(buffer.back()))
      << SimdLevelName(level) << " wrote outside [begin, begin + count), begin " << begin
      << " count " << count;
  return std::vector<double>(buffer.begin() + 1, buffer.end() - 1);
}

TEST(SimdLevels, AvailableLevelsStartWithScalarAscendAndContainTheActiveOne) {
  const std::vector<SimdLevel> levels = AvailableSimdLevels();
  ASSERT_FALSE(levels.empty());
  EXPECT_EQ(levels.front(), SimdLevel::kScalar);
  EXPECT_TRUE(std::is_sorted(levels.begin(), levels.end()));
  EXPECT_EQ(std::adjacent_find(levels.begin(), levels.end()), levels.end());
  EXPECT_NE(std::find(levels.begin(), levels.end(), ActiveSimdLevel()), levels.end());
  std::cout << "[ levels   ] available:";
  for (const SimdLevel level : levels) std::cout << " " << SimdLevelName(level);
  std::cout << "; active: " << SimdLevelName(ActiveSimdLevel()) << std::endl;
}

TEST(SimdLevels, NamesAreTheEnvironmentVariableSpellings) {
  EXPECT_EQ(SimdLevelName(SimdLevel::kScalar), "scalar");
  EXPECT_EQ(SimdLevelName(SimdLevel::kAvx2), "avx2");
  EXPECT_EQ(SimdLevelName(SimdLevel::kAvx512), "avx512");
}

// RPGPE_SIMD caps the level; unset, empty or unknown means the best one.
TEST(SimdLevels, RequestCapsTheLevelAndUnknownValuesAreIgnored) {
  const std::vector<SimdLevel> levels = AvailableSimdLevels();
  const SimdLevel best = levels.back();
  EXPECT_EQ(random_internal::SimdLevelForRequest(nullptr), best);
  EXPECT_EQ(random_internal::SimdLevelForRequest(""), best);
  EXPECT_EQ(random_internal::SimdLevelForRequest("scalar"), SimdLevel::kScalar);
  EXPECT_EQ(random_internal::SimdLevelForRequest("avx512"), best);
  EXPECT_EQ(random_internal::SimdLevelForRequest("avx2"), std::min(best, SimdLevel::kAvx2));
  EXPECT_EQ(random_internal::SimdLevelForRequest("AVX2-please"), best);
}

TEST(FillNormalsWith, RejectsUnavailableLevelsAndNegativeRanges) {
  double out[4];
  const absl::Status bad_level =
      FillNormalsWith(static_cast<SimdLevel>(7), 1, 2, 3, StreamId::kParameterNoise, 0, 4, out);
  EXPECT_EQ(bad_level.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad_level.message().find("level"), std::string::npos) << bad_level;
  const absl::Status bad_begin =
      FillNormalsWith(SimdLevel::kScalar, 1, 2, 3, StreamId::kParameterNoise, -1, 4, out);
  EXPECT_EQ(bad_begin.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad_begin.message().find("begin"), std::string::npos) << bad_begin;
  const absl::Status bad_count =
      FillNormalsWith(SimdLevel::kScalar, 1, 2, 3, StreamId::kParameterNoise, 0, -1, out);
  EXPECT_EQ(bad_count.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad_count.message().find("count"), std::string::npos) << bad_count;
}

// Many cells (random seeds, iterations, indices with and without high bits,
// every stream), windows with even and odd starts and every count of the
// brief, at every level and through FillNormals itself.
TEST(FillNormals, EqualsTheScalarNormalSequenceBitForBit) {
  const std::vector<int64_t> begins = {0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 31, 1000, 1001};
  const std::vector<int64_t> counts = {0, 1, 2, 3, 7, 15, 16, 17, 1000, 4097};
  constexpr int64_t kLength = 1001 + 4097;
  std::mt19937_64 gen(20261217);
  int cells = 0;
  for (int c = 0; c < 24; ++c) {
    const uint64_t seed = gen();
    // Every fourth cell has iteration/index bits above 2^32 (folded into the
    // last counter word).
    const uint64_t iteration = c % 4 == 3 ? gen() : gen() % 5000;
    const uint64_t index = c % 4 == 3 ? gen() : gen() % 100000;
    const StreamId stream = kStreams[c % kStreams.size()];
    const std::vector<double> expected = ScalarNormals(seed, iteration, index, stream, kLength);
    for (const SimdLevel level : AvailableSimdLevels()) {
      for (const int64_t begin : begins) {
        for (const int64_t count : counts) {
          const std::vector<double> got =
              Filled(level, seed, iteration, index, stream, begin, count);
          ASSERT_TRUE(SameBits(got.data(), expected.data() + begin, count))
              << SimdLevelName(level) << " seed " << seed << " iteration " << iteration << " index "
              << index << " stream " << static_cast<int>(stream) << " begin " << begin << " count "
              << count << ": " << FirstDifference(got.data(), expected.data() + begin, count);
        }
      }
    }
    std::vector<double> active(kLength);
    FillNormals(seed, iteration, index, stream, 0, kLength, active.data());
    ASSERT_TRUE(SameBits(active.data(), expected.data(), kLength))
        << "FillNormals at " << SimdLevelName(ActiveSimdLevel()) << ": "
        << FirstDifference(active.data(), expected.data(), kLength);
    ++cells;
  }
  EXPECT_EQ(cells, 24);
}

// Filling [0, n) in one call equals filling it piece by piece: a first piece
// of `offset` elements, then pieces of `size`, for every size 1..40 and every
// offset 0..size-1.
TEST(FillNormals, PiecesEqualOneCall) {
  constexpr int64_t kN = 173;
  for (const SimdLevel level : AvailableSimdLevels()) {
    const std::vector<double> whole = Filled(level, 99, 7, 5, StreamId::kRollout, 0, kN);
    for (int64_t size = 1; size <= 40; ++size) {
      for (int64_t offset = 0; offset < size; ++offset) {
        std::vector<double> pieced(kN, Guard());
        int64_t begin = 0;
        int64_t piece = offset;
        while (begin < kN) {
          const int64_t count = std::min(piece, kN - begin);
          ASSERT_TRUE(FillNormalsWith(level, 99, 7, 5, StreamId::kRollout, begin, count,
                                      pieced.data() + begin)
                          .ok());
          begin += count;
          piece = size;
        }
        ASSERT_TRUE(SameBits(pieced.data(), whole.data(), kN))
            << SimdLevelName(level) << " size " << size << " offset " << offset << ": "
            << FirstDifference(pieced.data(), whole.data(), kN);
      }
    }
  }
}

// The extreme uniforms through the whole fused kernel: the two edge cells of
// tests/random_test.cc (found by inverting Philox), whose blocks give the
// capped uniform 1 - 2^-53 and the smallest one, 2^-54, as u1 (the radius).
TEST(FillNormals, EdgeUniformCellsMatchTheScalarStream) {
  struct EdgeCell {
    uint64_t seed, iteration, index;
    StreamId stream;
    int64_t block;
  };
  for (const EdgeCell& cell : {EdgeCell{0x806f033cbe160498ull, 0x0066d5fe7d990c9dull, 3972812556ull,
                                        StreamId::kInitialization, 24366},
                               EdgeCell{0x6cc2ef2d0e10fab6ull, 0x00b25fe89dbb2219ull, 800008977ull,
                                        StreamId::kRollout, 45642}}) {
    const int64_t length = 2 * cell.block + 40;
    const std::vector<double> expected =
        ScalarNormals(cell.seed, cell.iteration, cell.index, cell.stream, length);
    for (const SimdLevel level : AvailableSimdLevels()) {
      // Windows that put the edge block in a vector lane (even start, several
      // alignments) and at a scalar edge (odd start / odd end).
      for (const int64_t begin : {2 * cell.block - 30, 2 * cell.block - 16, 2 * cell.block - 1,
                                  2 * cell.block, 2 * cell.block + 1}) {
        const int64_t count = length - begin;
        const std::vector<double> got =
            Filled(level, cell.seed, cell.iteration, cell.index, cell.stream, begin, count);
        ASSERT_TRUE(SameBits(got.data(), expected.data() + begin, count))
            << SimdLevelName(level) << " block " << cell.block << " begin " << begin << ": "
            << FirstDifference(got.data(), expected.data() + begin, count);
      }
    }
  }
}

// Words whose 64-bit value (w_hi << 32 | w_lo) >> 11 is x, with the 11
// discarded low bits set to `junk`.
std::array<uint32_t, 2> WordsOf(uint64_t x, uint32_t junk) {
  const uint64_t bits = (x << 11) | junk;
  return {static_cast<uint32_t>(bits), static_cast<uint32_t>(bits >> 32)};
}

// The uniform Uniform() makes of x (for building crafted inputs).
double UniformOf(uint64_t x) {
  const double u = (static_cast<double>(x) + 0.5) * 0x1.0p-53;
  return u < 1.0 ? u : 0x1.fffffffffffffp-1;
}

// 53-bit values at the transform's edges: the smallest and largest (the
// capped uniform), values near 2^52 where x + 0.5 starts rounding, k 2^50
// and neighbours (u2 on or next to the quadrant and half-quadrant
// boundaries: exactly k / 8 for k >= 4, 4 u2 an integer or r = 1/2), powers of two for u1 (m = 1/2
// in PortableLog), and the neighbours of 2^-k sqrt(1/2) (the m < sqrt(1/2) branch).
std::vector<uint64_t> EdgeValues() {
  constexpr uint64_t kMax = (uint64_t{1} << 53) - 1;
  std::vector<uint64_t> x = {0,
                             1,
                             2,
                             3,
                             kMax,
                             kMax - 1,
                             kMax - 2,
                             (uint64_t{1} << 52) - 1,
                             uint64_t{1} << 52,
                             (uint64_t{1} << 52) + 1};
  for (uint64_t k = 0; k <= 8; ++k) {
    const uint64_t eighth = k << 50;
    for (const int64_t d : {-2, -1, 0, 1, 2}) {
      const int64_t v = static_cast<int64_t>(eighth) + d;
      if (v >= 0 && static_cast<uint64_t>(v) <= kMax) x.push_back(static_cast<uint64_t>(v));
    }
  }
  for (int k = 0; k < 53; ++k) {
    const uint64_t p = uint64_t{1} << k;
    for (const int64_t d : {-1, 0, 1}) {
      const int64_t v = static_cast<int64_t>(p) + d;
      if (v >= 0) x.push_back(static_cast<uint64_t>(v));
    }
    // x with (x + 0.5) 2^-53 nearest to 2^-k sqrt(1/2), and neighbours.
    const double target = 0.70710678118654752440 * std::ldexp(1.0, 53 - k) - 0.5;
    if (target >= 2.0) {
      const uint64_t center = static_cast<uint64_t>(target);
      for (const int64_t d : {-1, 0, 1, 2}) x.push_back(center + d);
    }
  }
  return x;
}

// The transform alone on crafted Philox words, every pairing of edge values
// as (u1, u2), at every level, against the scalar reference; and the scalar
// reference itself against RandomStream on real blocks (below).
TEST(NormalPairFromWords, VectorTransformEqualsTheScalarReferenceOnEdgeWords) {
  const std::vector<uint64_t> edges = EdgeValues();
  // Sanity of the crafted inputs: the cap and the smallest uniform are there.
  EXPECT_EQ(UniformOf((uint64_t{1} << 53) - 1), 0x1.fffffffffffffp-1);
  EXPECT_EQ(UniformOf(0), 0x1.0p-54);
  EXPECT_EQ(UniformOf(uint64_t{1} << 52), 0.5);
  // For x >= 2^52, x + 0.5 rounds to x (ties to even): exact eighths (4 u2
  // an integer at 6/8, r = 1/2 exactly at 5/8 and 7/8).
  EXPECT_EQ(UniformOf(uint64_t{5} << 50), 0.625);
  EXPECT_EQ(UniformOf(uint64_t{6} << 50), 0.75);
  // Below 2^52 x + 0.5 is exact: u2 is 2^-54 above the eighth.
  EXPECT_EQ(UniformOf(uint64_t{3} << 50), 0.375 + 0x1.0p-54);
  std::vector<uint32_t> words;
  for (const uint64_t a : edges) {
    for (const uint64_t b : edges) {
      const uint32_t junk = static_cast<uint32_t>((a ^ b) & 0x7ff);
      const auto lo = WordsOf(a, junk);
      const auto hi = WordsOf(b, 0x7ff - junk);
      words.insert(words.end(), {lo[0], lo[1], hi[0], hi[1]});
    }
  }
  // Random words too.
  std::mt19937 gen(7);
  for (int i = 0; i < 4 * 20000; ++i) words.push_back(static_cast<uint32_t>(gen()));
  const int64_t n = static_cast<int64_t>(words.size() / 4);
  std::vector<double> expected(2 * n);
  for (int64_t i = 0; i < n; ++i) {
    const auto pair =
        NormalPairFromWords({words[4 * i], words[4 * i + 1], words[4 * i + 2], words[4 * i + 3]});
    expected[2 * i] = pair[0];
    expected[2 * i + 1] = pair[1];
    ASSERT_TRUE(std::isfinite(pair[0]) && std::isfinite(pair[1])) << "block " << i;
  }
  for (const SimdLevel level : AvailableSimdLevels()) {
    std::vector<double> got(2 * n + 2, Guard());
    ASSERT_TRUE(
        random_internal::NormalPairsFromWordsWith(level, words.data(), n, got.data() + 1).ok());
    EXPECT_TRUE(IsGuard(got.front()) && IsGuard(got.back())) << SimdLevelName(level);
    ASSERT_TRUE(SameBits(got.data() + 1, expected.data(), 2 * n))
        << SimdLevelName(level) << ": " << FirstDifference(got.data() + 1, expected.data(), 2 * n);
  }
}

TEST(NormalPairFromWords, IsTheNormalPairOfAPhiloxBlock) {
  const PhiloxCell cell = random_internal::CellOf(5, 6, 7, StreamId::kTestRollout);
  RandomStream rng(5, 6, 7, StreamId::kTestRollout);
  for (uint32_t block = 0; block < 500; ++block) {
    const auto pair = NormalPairFromWords(
        Philox4x32({block, cell.counter[1], cell.counter[2], cell.counter[3]}, cell.key));
    const double cosine = rng.Normal();
    const double sine = rng.Normal();
    ASSERT_TRUE(SameBits(&pair[0], &cosine, 1) && SameBits(&pair[1], &sine, 1)) << block;
  }
}

// The Philox half at every level against Philox4x32, across the 2^32 wrap of
// the block counter.
TEST(PhiloxBlocksWith, EqualsPhilox4x32AcrossTheCounterWrap) {
  const PhiloxCell cell = random_internal::CellOf(0xfeedfacecafebeefull, 3, (uint64_t{9} << 32) | 4,
                                                  StreamId::kRollout);
  constexpr uint32_t kFirst = 0xffffffe3u;
  constexpr int64_t kN = 77;
  for (const SimdLevel level : AvailableSimdLevels()) {
    std::vector<uint32_t> words(4 * kN);
    ASSERT_TRUE(random_internal::PhiloxBlocksWith(level, cell, kFirst, kN, words.data()).ok());
    for (int64_t i = 0; i < kN; ++i) {
      const uint32_t block = kFirst + static_cast<uint32_t>(i);
      const auto expected =
          Philox4x32({block, cell.counter[1], cell.counter[2], cell.counter[3]}, cell.key);
      ASSERT_EQ((std::array<uint32_t, 4>{words[4 * i], words[4 * i + 1], words[4 * i + 2],
                                         words[4 * i + 3]}),
                expected)
          << SimdLevelName(level) << " block " << block;
    }
  }
}

// Elements at and past 2^33 wrap like RandomStream's 32-bit block counter:
// element j is the pair of block (j / 2) mod 2^32.
TEST(FillNormals, BlockCounterWrapsAtTwoToThe32Blocks) {
  const int64_t wrap = int64_t{1} << 33;
  const PhiloxCell cell = random_internal::CellOf(11, 12, 13, StreamId::kParameterNoise);
  const std::vector<double> head = ScalarNormals(11, 12, 13, StreamId::kParameterNoise, 40);
  for (const SimdLevel level : AvailableSimdLevels()) {
    const std::vector<double> got =
        Filled(level, 11, 12, 13, StreamId::kParameterNoise, wrap - 21, 61);
    for (int64_t k = 0; k < 61; ++k) {
      const uint64_t element = static_cast<uint64_t>(wrap - 21 + k);
      const uint32_t block = static_cast<uint32_t>(element / 2);
      const auto pair = NormalPairFromWords(
          Philox4x32({block, cell.counter[1], cell.counter[2], cell.counter[3]}, cell.key));
      ASSERT_TRUE(SameBits(&got[k], &pair[element % 2], 1)) << SimdLevelName(level) << " " << k;
    }
    // Past the wrap the stream repeats from element 0.
    ASSERT_TRUE(SameBits(got.data() + 21, head.data(), 40)) << SimdLevelName(level);
  }
}

// SampleNoise (now on FillNormals) equals its element-by-element definition:
// z[i] = the (i + 1)-th Normal() of cell (seed, iteration, index) for iid; for
// symmetric, cell index / 2, negated for odd indices.
TEST(SampleNoise, EqualsTheElementByElementDefinition) {
  for (const Sampling sampling : {Sampling::kIid, Sampling::kSymmetric}) {
    for (const int d : {0, 1, 2, 3, 16, 17, 1001}) {
      for (int64_t index = 0; index < 6; ++index) {
        for (const StreamId stream : {StreamId::kParameterNoise, StreamId::kTestParameter}) {
          const bool mirrored = sampling == Sampling::kSymmetric && index % 2 == 1;
          const int64_t cell = sampling == Sampling::kSymmetric ? index / 2 : index;
          RandomStream rng(0xabcdef12345ull, 9, static_cast<uint64_t>(cell), stream);
          Eigen::VectorXd expected(d);
          for (int i = 0; i < d; ++i) {
            const double z = rng.Normal();
            expected[i] = mirrored ? -z : z;
          }
          Eigen::VectorXd z(d);
          SampleNoise(0xabcdef12345ull, 9, index, sampling, stream, z);
          ASSERT_TRUE(SameBits(z.data(), expected.data(), d))
              << "sampling " << static_cast<int>(sampling) << " d " << d << " index " << index
              << ": " << FirstDifference(z.data(), expected.data(), d);
        }
      }
    }
  }
}

}  // namespace
}  // namespace rpgpe
