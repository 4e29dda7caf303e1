// FillNormals and its instruction-set levels (common/random.h).
//
// Built with -O3 -ffp-contract=off -fno-math-errno (common/CMakeLists.txt):
// the kernel (random_simd_kernel.inc) is compiled once for the baseline
// target and, on x86-64 with GCC or Clang, again for AVX2 and for AVX-512,
// each copy in its own namespace; the level is chosen at run time with
// __builtin_cpu_supports. The kernel's header comment states why every copy
// gives the same bits as RandomStream::Normal.
#include <array>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "common/random.h"

// RPGPE_X86_KERNELS: build the AVX2 and AVX-512 copies (x86-64 with GCC or
// Clang; -DRPGPE_X86_KERNELS=0 builds the portable copy only, as on other
// architectures).
#if !defined(RPGPE_X86_KERNELS)
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define RPGPE_X86_KERNELS 1
#else
#define RPGPE_X86_KERNELS 0
#endif
#endif
#if RPGPE_X86_KERNELS
#include <immintrin.h>
#endif

namespace rpgpe {
namespace {

using random_internal::PhiloxCell;

// Philox4x32-10 (common/random.cc).
constexpr uint32_t kPhiloxM0 = 0xD2511F53u;
constexpr uint32_t kPhiloxM1 = 0xCD9E8D57u;
constexpr uint32_t kPhiloxW0 = 0x9E3779B9u;
constexpr uint32_t kPhiloxW1 = 0xBB67AE85u;
// PortableLog and PortableCosSinTwoPi (common/portable_math.cc).
constexpr double kLn2Hi = 6.93147180369123816490e-01;
constexpr double kLn2Lo = 1.90821492927058770002e-10;
constexpr double kSqrtHalf = 0.70710678118654752440;
constexpr double kHalfPi = 1.57079632679489661923;

// Each copy of the kernel sees RPGPE_KERNEL_HAS_U64_TO_DOUBLE (1 where the
// target converts 64-bit integers to double in vectors, AVX-512DQ) and
// RPGPE_KERNEL_PHILOX (which Philox batch: 512, 256 or portable 0).
#define RPGPE_KERNEL_HAS_U64_TO_DOUBLE 0
#define RPGPE_KERNEL_PHILOX 0
namespace scalar_kernel {
#include "common/random_simd_kernel.inc"
}  // namespace scalar_kernel

#if RPGPE_X86_KERNELS
// No "fma" in either target: and -ffp-contract=off keeps a * b + c two
// roundings even where AVX-512F makes fused multiply-adds available.
#if defined(__clang__)
#pragma clang attribute push(__attribute__((target("avx2"))), apply_to = function)
#else
#pragma GCC push_options
#pragma GCC target("avx2")
#endif
#undef RPGPE_KERNEL_PHILOX
#define RPGPE_KERNEL_PHILOX 256
namespace avx2_kernel {
#include "common/random_simd_kernel.inc"
}  // namespace avx2_kernel
#if defined(__clang__)
#pragma clang attribute pop
#pragma clang attribute push(__attribute__((target("avx512f,avx512dq,avx512vl,avx512bw"))), \
                             apply_to = function)
#else
#pragma GCC pop_options
#pragma GCC push_options
#pragma GCC target("avx512f,avx512dq,avx512vl,avx512bw")
// GCC 12 warns inside avx512fintrin.h that the undefined pass-through vector
// of _mm512_mul_epu32 / _mm512_srli_epi64 "may be used uninitialized" (a false
// positive of its unmasked forms).
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#undef RPGPE_KERNEL_HAS_U64_TO_DOUBLE
#define RPGPE_KERNEL_HAS_U64_TO_DOUBLE 1
#undef RPGPE_KERNEL_PHILOX
#define RPGPE_KERNEL_PHILOX 512
namespace avx512_kernel {
#include "common/random_simd_kernel.inc"
}  // namespace avx512_kernel
#undef RPGPE_KERNEL_HAS_U64_TO_DOUBLE
#undef RPGPE_KERNEL_PHILOX
#if defined(__clang__)
#pragma clang attribute pop
#else
#pragma GCC diagnostic pop
#pragma GCC pop_options
#endif
#endif  // RPGPE_X86_KERNELS

struct Kernels {
  void (*fill_pairs)(const PhiloxCell&, uint32_t, int64_t, double*);
  void (*philox_blocks)(const PhiloxCell&, uint32_t, int64_t, uint32_t*);
  void (*pairs_of_words)(const uint32_t*, int64_t, double*);
};

Kernels KernelsOf(SimdLevel level) {
  switch (level) {
#if RPGPE_X86_KERNELS
    case SimdLevel::kAvx512:
      return {avx512_kernel::FillPairs, avx512_kernel::PhiloxBlocks, avx512_kernel::PairsOfWords};
    case SimdLevel::kAvx2:
      return {avx2_kernel::FillPairs, avx2_kernel::PhiloxBlocks, avx2_kernel::PairsOfWords};
#endif
    default:
      return {scalar_kernel::FillPairs, scalar_kernel::PhiloxBlocks, scalar_kernel::PairsOfWords};
  }
}

bool IsAvailable(SimdLevel level) {
  switch (level) {
    case SimdLevel::kScalar:
      return true;
#if RPGPE_X86_KERNELS
    case SimdLevel::kAvx2:
      __builtin_cpu_init();
      return __builtin_cpu_supports("avx2");
    case SimdLevel::kAvx512:
      __builtin_cpu_init();
      return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
             __builtin_cpu_supports("avx512vl") && __builtin_cpu_supports("avx512bw");
#endif
    default:
      return false;
  }
}

const Kernels& ActiveKernels() {
  static const Kernels kernels = KernelsOf(ActiveSimdLevel());
  return kernels;
}

absl::Status CheckLevel(SimdLevel level) {
  if (!IsAvailable(level)) {
    return absl::InvalidArgumentError(absl::StrCat("level: ", SimdLevelName(level),
                                                   " is not available in this build on this CPU"));
  }
  return absl::OkStatus();
}

void Fill(const Kernels& kernels, uint64_t seed, uint64_t iteration, uint64_t index,
          StreamId stream, int64_t begin, int64_t count, double* out) {
  if (count <= 0) return;
  const PhiloxCell cell = random_internal::CellOf(seed, iteration, index, stream);
  auto pair_of_block = [&cell](uint64_t block) {
    return random_internal::NormalPairFromWords(Philox4x32(
        {static_cast<uint32_t>(block), cell.counter[1], cell.counter[2], cell.counter[3]},
        cell.key));
  };
  uint64_t element = static_cast<uint64_t>(begin);
  if (element % 2 == 1) {  // The sine half of the first block.
    *out++ = pair_of_block(element / 2)[1];
    ++element;
    --count;
  }
  const int64_t pairs = count / 2;
  kernels.fill_pairs(cell, static_cast<uint32_t>(element / 2), pairs, out);
  if (count % 2 == 1) {  // The cosine half of the last block.
    out[2 * pairs] = pair_of_block(element / 2 + static_cast<uint64_t>(pairs))[0];
  }
}

}  // namespace

std::string SimdLevelName(SimdLevel level) {
  switch (level) {
    case SimdLevel::kScalar:
      return "scalar";
    case SimdLevel::kAvx2:
      return "avx2";
    case SimdLevel::kAvx512:
      return "avx512";
  }
  return absl::StrCat("SimdLevel(", static_cast<int>(level), ")");
}

std::vector<SimdLevel> AvailableSimdLevels() {
  std::vector<SimdLevel> levels;
  for (const SimdLevel level : {SimdLevel::kScalar, SimdLevel::kAvx2, SimdLevel::kAvx512}) {
    if (IsAvailable(level)) levels.push_back(level);
  }
  return levels;
}

SimdLevel ActiveSimdLevel() {
  static const SimdLevel level = random_internal::SimdLevelForRequest(std::getenv("RPGPE_SIMD"));
  return level;
}

void FillNormals(uint64_t seed, uint64_t iteration, uint64_t index, StreamId stream, int64_t begin,
                 int64_t count, double* out) {
  Fill(ActiveKernels(), seed, iteration, index, stream, begin, count, out);
}

absl::Status FillNormalsWith(SimdLevel level, uint64_t seed, uint64_t iteration, uint64_t index,
                             StreamId stream, int64_t begin, int64_t count, double* out) {
  if (absl::Status status = CheckLevel(level); !status.ok()) return status;
  if (begin < 0)
    return absl::InvalidArgumentError(absl::StrCat("begin: must be >= 0, got ", begin));
  if (count < 0)
    return absl::InvalidArgumentError(absl::StrCat("count: must be >= 0, got ", count));
  Fill(KernelsOf(level), seed, iteration, index, stream, begin, count, out);
  return absl::OkStatus();
}

namespace random_internal {

SimdLevel SimdLevelForRequest(const char* requested) {
  const std::vector<SimdLevel> available = AvailableSimdLevels();
  const SimdLevel best = available.back();
  if (requested == nullptr || *requested == '\0') return best;
  for (const SimdLevel cap : {SimdLevel::kScalar, SimdLevel::kAvx2, SimdLevel::kAvx512}) {
    if (std::string_view(requested) == SimdLevelName(cap)) {
      return static_cast<int>(cap) < static_cast<int>(best) ? cap : best;
    }
  }
  std::fprintf(stderr,
               "rpgpe: RPGPE_SIMD=%s is not one of scalar, avx2, avx512; ignored (using %s)\n",
               requested, SimdLevelName(best).c_str());
  return best;
}

absl::Status PhiloxBlocksWith(SimdLevel level, const PhiloxCell& cell, uint32_t first_block,
                              int64_t n, uint32_t* words) {
  if (absl::Status status = CheckLevel(level); !status.ok()) return status;
  if (n < 0) return absl::InvalidArgumentError(absl::StrCat("n: must be >= 0, got ", n));
  KernelsOf(level).philox_blocks(cell, first_block, n, words);
  return absl::OkStatus();
}

absl::Status NormalPairsFromWordsWith(SimdLevel level, const uint32_t* words, int64_t n,
                                      double* out) {
  if (absl::Status status = CheckLevel(level); !status.ok()) return status;
  if (n < 0) return absl::InvalidArgumentError(absl::StrCat("n: must be >= 0, got ", n));
  KernelsOf(level).pairs_of_words(words, n, out);
  return absl::OkStatus();
}

}  // namespace random_internal
}  // namespace rpgpe
