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

}  // namespace rpgpe

#endif  // RPGPE_COMMON_RANDOM_H_
