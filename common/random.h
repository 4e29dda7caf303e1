// Counter-based random numbers (Philox4x32-10, Salmon et al., SC'11).
//
// Every random number in a job is a pure function of (job seed, iteration,
// sample index, stream), so a sample's parameter noise and its rollout noise
// are the same whichever thread, worker or process produces them. This is what
// makes distributed runs bit-identical to in-process ones.
//
// Example:
//   RandomStream rng(seed, iteration, index, StreamId::kParameterNoise);
//   double z = rng.Normal();
//
// Thread safety: a RandomStream is a small value type; do not share one
// between threads without external synchronisation.
#ifndef RPGPE_COMMON_RANDOM_H_
#define RPGPE_COMMON_RANDOM_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"

namespace rpgpe {

// Which independent sequence of a (seed, iteration, index) cell is drawn.
enum class StreamId : uint32_t {
  kParameterNoise = 0,    // z of theta = eta + tau .* z for a training sample.
  kRollout = 1,           // environment noise of a training rollout.
  kTestParameter = 2,     // z of a test episode's theta.
  kTestRollout = 3,       // environment noise of a test episode.
  kInitialization = 4,    // initial eta ~ N(0, I) of a job.
  kEnvironmentSetup = 5,  // anything an environment draws outside a rollout.
};

// One Philox4x32-10 block: 4 x 32-bit outputs for a 128-bit counter and a
// 64-bit key.
std::array<uint32_t, 4> Philox4x32(std::array<uint32_t, 4> counter, std::array<uint32_t, 2> key);

namespace random_internal {

// The Philox key and initial counter of cell (seed, iteration, index, stream):
// key [seed low, seed high], counter [0, index, iteration, stream | high
// bits] (see the RandomStream constructor). Block b of the cell's stream is
// Philox4x32({b, counter[1], counter[2], counter[3]}, key).
struct PhiloxCell {
  std::array<uint32_t, 2> key;
  std::array<uint32_t, 4> counter;
};
PhiloxCell CellOf(uint64_t seed, uint64_t iteration, uint64_t index, StreamId stream);

}  // namespace random_internal

class RandomStream {
 public:
  // The stream of cell (seed, iteration, index, stream). Draws walk a 32-bit
  // block counter, so one stream yields up to 2^33 64-bit values.
  RandomStream(uint64_t seed, uint64_t iteration, uint64_t index, StreamId stream);

  uint64_t NextU64();
  // Uniform on (0, 1): never exactly 0 or 1.
  double Uniform();
  // Standard normal: Box-Muller on the next two uniforms (one Philox block in
  // a stream that only draws normals), with the log and cos/sin of
  // common/portable_math.h; the second value (the sine) is cached. Draw k of
  // a stream that only draws normals is therefore the cosine (k even) or sine
  // (k odd) half of block k / 2: element j of a sample's noise is addressable.
  double Normal();

  // The stream this was created for (environments read it to tell training
  // episodes, kRollout, from test episodes, kTestRollout).
  StreamId stream() const { return stream_; }

 private:
  void Refill();

  StreamId stream_;

  std::array<uint32_t, 2> key_;
  std::array<uint32_t, 4> counter_;
  std::array<uint32_t, 4> block_{};
  int next_word_ = 4;
  bool has_cached_normal_ = false;
  double cached_normal_ = 0.0;
};

// ------------------------------------------------------------ bulk normals

// out[k] = element begin + k of the normal sequence of cell (seed, iteration,
// index, stream), for k in [0, count): exactly (bit for bit) what the
// (begin + k + 1)-th call of Normal() on a fresh RandomStream(seed, iteration,
// index, stream) returns. Element j is the cosine (j even) or sine (j odd)
// half of the Box-Muller pair of Philox block j / 2 (taken mod 2^32, as
// RandomStream's 32-bit block counter wraps), so any window is addressable:
// begin may be odd, and filling [0, n) in pieces gives the same values as in
// one call.
//
// Cost: one Philox4x32-10 block and one log, sqrt, division and cos/sin
// polynomial pair per two normals, computed over many blocks at once with the
// widest vector instructions ActiveSimdLevel() allows; the values do not
// depend on the level (the same IEEE operations in the same order, no fused
// multiply-adds). An odd begin or end costs one extra block (half used).
// rpgpe-bench's BM_FillNormals measures it (bench/README.md).
// count <= 0 writes nothing. REQUIRES: begin >= 0; out has room for count
// doubles. Thread safe (no shared state beyond the once-resolved level).
void FillNormals(uint64_t seed, uint64_t iteration, uint64_t index, StreamId stream, int64_t begin,
                 int64_t count, double* out);

// The instruction-set levels FillNormals can run at. kScalar is the build's
// baseline target (on x86-64: SSE2, which GCC may still use two lanes wide;
// the only level on other architectures); kAvx2 is AVX2 (4 doubles per
// vector, no FMA); kAvx512 is AVX-512 F/DQ/VL/BW (8 doubles per vector).
enum class SimdLevel { kScalar = 0, kAvx2 = 1, kAvx512 = 2 };

// "scalar", "avx2" or "avx512".
std::string SimdLevelName(SimdLevel level);

// The levels this binary was built with and this CPU supports, ascending;
// always starts with kScalar.
std::vector<SimdLevel> AvailableSimdLevels();

// The level FillNormals uses: the highest available one, capped by the
// environment variable RPGPE_SIMD if it is set to "scalar", "avx2" or
// "avx512" (a cap: RPGPE_SIMD=avx512 on an AVX2-only CPU gives kAvx2). An
// empty RPGPE_SIMD is the same as unset; any other value is ignored with one
// message on stderr naming the accepted values. Read once, at the first call
// of FillNormals or ActiveSimdLevel.
SimdLevel ActiveSimdLevel();

// FillNormals at a given level (tests and benchmarks). InvalidArgument
// naming `level` if it is not in AvailableSimdLevels(), `begin` if begin < 0
// and `count` if count < 0.
absl::Status FillNormalsWith(SimdLevel level, uint64_t seed, uint64_t iteration, uint64_t index,
                             StreamId stream, int64_t begin, int64_t count, double* out);

namespace random_internal {

// The two normals {cosine, sine} that Normal() draws from one Philox block
// with words w: u1 from (w[1] << 32 | w[0]), u2 from (w[3] << 32 | w[2]),
// radius sqrt(-2 PortableLog(u1)), angle 2 pi u2. The scalar reference the
// vector kernels are tested against, on crafted words too.
std::array<double, 2> NormalPairFromWords(std::array<uint32_t, 4> w);

// The vector kernels' halves at `level`, for tests and the benchmark's
// breakdown. InvalidArgument naming `level` if it is not available or `n` if
// n < 0.
//   PhiloxBlocksWith: words[4 i + k] = Philox4x32({first_block + i (mod
//     2^32), counter[1], counter[2], counter[3]}, key)[k] for i in [0, n).
//   NormalPairsFromWordsWith: out[2 i], out[2 i + 1] = NormalPairFromWords(
//     words[4 i .. 4 i + 3]) for i in [0, n).
absl::Status PhiloxBlocksWith(SimdLevel level, const PhiloxCell& cell, uint32_t first_block,
                              int64_t n, uint32_t* words);
absl::Status NormalPairsFromWordsWith(SimdLevel level, const uint32_t* words, int64_t n,
                                      double* out);

// The level ActiveSimdLevel() picks when RPGPE_SIMD is `requested` (nullptr:
// unset); prints the stderr message for an unknown value.
SimdLevel SimdLevelForRequest(const char* requested);

}  // namespace random_internal

}  // namespace rpgpe

#endif  // RPGPE_COMMON_RANDOM_H_
