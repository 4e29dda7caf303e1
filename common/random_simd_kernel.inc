// The body of the bulk normal sampler (common/random.h, FillNormals).
// common/random_simd.cc includes this file once per instruction-set level,
// each time inside its own namespace and (on x86-64) under a
// `#pragma GCC target`, so GCC auto-vectorizes the same loops for SSE2, AVX2
// and AVX-512 (the uniform -> normal transform; Philox uses the unsigned
// multiply intrinsic on AVX2 and AVX-512, see PhiloxBatch). Not a header: no
// include guard, nothing else includes it.
//
// Bit-identity contract: every floating-point operation below is the
// operation of RandomStream::Uniform, PortableLog, PortableCosSinTwoPi and
// RandomStream::Normal, in the same order, with the same constants; the file
// is compiled with -ffp-contract=off (no fused multiply-adds) and
// -fno-math-errno (sqrt becomes the correctly rounded instruction with no
// errno branch; its inputs are positive, so no result changes). The steps
// that differ in form are exact in both forms:
//   - uint64 -> double of a 53-bit integer: two exact exponent-bit tricks and
//     an exact subtraction and addition instead of cvtsi2sd;
//   - frexp: the exponent and mantissa fields read from the bits, exact for
//     the positive normal inputs (uniforms are >= 2^-54);
//   - floor(4u) for 4u in [0, 4): three comparisons and selects;
//   - the quadrant switch: selects between sin_x, cos_x and their negations.
// Lanes are independent, so vectorizing the loops over blocks does not
// reorder any operation within a lane.
//
// Expects in the enclosing scope: uint32_t/uint64_t/int64_t, the Philox
// constants kPhiloxM0, kPhiloxM1, kPhiloxW0, kPhiloxW1, and kLn2Hi, kLn2Lo,
// kSqrtHalf, kHalfPi (random_simd.cc defines them once); and two macros:
// RPGPE_KERNEL_HAS_U64_TO_DOUBLE (1: vector int64 -> double conversions,
// AVX-512DQ) and RPGPE_KERNEL_PHILOX (512 or 256: the AVX-512 or AVX2
// intrinsic Philox; anything else: the portable lane loop).

inline uint64_t BitsOf(double x) { return __builtin_bit_cast(uint64_t, x); }
inline double DoubleOf(uint64_t bits) { return __builtin_bit_cast(double, bits); }

// condition ? a : b, as bit masks: GCC's jump threading turns chains of
// ternaries on comparisons into branches, which stop if-conversion and so
// vectorization; the masks stay straight-line code. Exact (selects bits).
inline double Select(bool condition, double a, double b) {
  const uint64_t mask = 0 - static_cast<uint64_t>(condition);
  return DoubleOf((BitsOf(a) & mask) | (BitsOf(b) & ~mask));
}

// static_cast<double>(x) for x < 2^53, exactly: hi = 2^84 + (x >> 32) 2^32
// and lo = 2^52 + (x mod 2^32) are exact doubles by construction; hi minus
// 2^84 + 2^52 is exact (Sterbenz), and adding lo gives x, which is
// representable, hence exact.
inline double Exact53ToDouble(uint64_t x) {
#if RPGPE_KERNEL_HAS_U64_TO_DOUBLE
  return static_cast<double>(x);  // One vcvtuqq2pd (AVX-512DQ); exact too.
#else
  const double hi = DoubleOf(0x4530000000000000ull | (x >> 32));
  const double lo = DoubleOf(0x4330000000000000ull | (x & 0xffffffffull));
  return (hi - 0x1.00000001p84) + lo;
#endif
}

// RandomStream::Uniform of the 64-bit value (hi << 32 | lo), lo, hi < 2^32.
inline double UniformOfWords(uint64_t lo, uint64_t hi) {
  const uint64_t bits = ((hi << 32) | lo) >> 11;
  const double u = (Exact53ToDouble(bits) + 0.5) * 0x1.0p-53;
  return Select(u < 1.0, u, 0x1.fffffffffffffp-1);
}

// PortableLog(x) for a positive normal x.
inline double LogOfPositiveNormal(double x) {
  // frexp: x = m 2^e with m in [1/2, 1): the biased exponent field b gives
  // e = b - 1022, and m keeps x's mantissa under the exponent of 1/2. The
  // double of e is (2^52 + b) - (2^52 + 1022), all exact.
  const uint64_t bits = BitsOf(x);
  const uint64_t biased = bits >> 52;
  const double m_frexp = DoubleOf((bits & 0x000fffffffffffffull) | 0x3fe0000000000000ull);
  const double e_frexp = DoubleOf(0x4330000000000000ull | biased) - (0x1.0p52 + 1022.0);
  // PortableLog's branch as a select; m * 2 and e - 1 are exact.
  const bool below = m_frexp < kSqrtHalf;
  const double m_doubled = m_frexp * 2.0;
  const double e_lowered = e_frexp - 1.0;
  const double m = Select(below, m_doubled, m_frexp);
  const double de = Select(below, e_lowered, e_frexp);
  const double f = m - 1.0;
  const double s = f / (2.0 + f);
  const double z = s * s;
  double r = 2.0 / 23.0;
  r = r * z + 2.0 / 21.0;
  r = r * z + 2.0 / 19.0;
  r = r * z + 2.0 / 17.0;
  r = r * z + 2.0 / 15.0;
  r = r * z + 2.0 / 13.0;
  r = r * z + 2.0 / 11.0;
  r = r * z + 2.0 / 9.0;
  r = r * z + 2.0 / 7.0;
  r = r * z + 2.0 / 5.0;
  r = r * z + 2.0 / 3.0;
  r = r * z;
  const double hfsq = 0.5 * f * f;
  return de * kLn2Hi - ((hfsq - (s * (hfsq + r) + de * kLn2Lo)) - f);
}

// PortableCosSinTwoPi(u) for u in [0, 1).
inline void CosSinTwoPiOfUnit(double u, double* cos_out, double* sin_out) {
  const double t = u * 4.0;
  // floor(t) for t in [0, 4).
  const double q_floor = Select(t >= 3.0, 3.0, Select(t >= 2.0, 2.0, Select(t >= 1.0, 1.0, 0.0)));
  const double r_floor = t - q_floor;
  const bool up = r_floor > 0.5;
  const double r_lowered = r_floor - 1.0;
  const double q_raised = q_floor + 1.0;
  const double r = Select(up, r_lowered, r_floor);
  const double q = Select(up, q_raised, q_floor);  // in {0, 1, 2, 3, 4}
  const double x = r * kHalfPi;
  const double x2 = x * x;
  double sp = -1.0 / 355687428096000.0;
  sp = sp * x2 + 1.0 / 1307674368000.0;
  sp = sp * x2 - 1.0 / 6227020800.0;
  sp = sp * x2 + 1.0 / 39916800.0;
  sp = sp * x2 - 1.0 / 362880.0;
  sp = sp * x2 + 1.0 / 5040.0;
  sp = sp * x2 - 1.0 / 120.0;
  sp = sp * x2 + 1.0 / 6.0;
  const double sin_x = x - x * (x2 * sp);
  double cp = 1.0 / 20922789888000.0;
  cp = cp * x2 - 1.0 / 87178291200.0;
  cp = cp * x2 + 1.0 / 479001600.0;
  cp = cp * x2 - 1.0 / 3628800.0;
  cp = cp * x2 + 1.0 / 40320.0;
  cp = cp * x2 - 1.0 / 720.0;
  cp = cp * x2 + 1.0 / 24.0;
  cp = cp * x2 - 1.0 / 2.0;
  const double cos_x = 1.0 + x2 * cp;
  // Quadrant k = q mod 4: k = 0 (cos_x, sin_x), 1 (-sin_x, cos_x),
  // 2 (-cos_x, -sin_x), 3 (sin_x, -cos_x).
  // (Non-short-circuit |: no branch.)
  const bool is1 = q == 1.0;
  const bool is2 = q == 2.0;
  const bool is3 = q == 3.0;
  const bool odd = is1 | is3;
  const bool negate_cos = is1 | is2;
  const bool negate_sin = is2 | is3;
  const double a = Select(odd, sin_x, cos_x);
  const double b = Select(odd, cos_x, sin_x);
  const double minus_a = -a;
  const double minus_b = -b;
  *cos_out = Select(negate_cos, minus_a, a);
  *sin_out = Select(negate_sin, minus_b, b);
}

// The Box-Muller radius of a block's first two words, as RandomStream::Normal.
inline double RadiusOfWords(uint64_t w0, uint64_t w1) {
  return __builtin_sqrt(-2.0 * LogOfPositiveNormal(UniformOfWords(w0, w1)));
}

// The per-round keys of Philox4x32-10 (32-bit values in 64-bit lanes).
struct RoundKeys {
  uint64_t k0[10];
  uint64_t k1[10];
};

inline RoundKeys RoundKeysOf(const std::array<uint32_t, 2>& key) {
  RoundKeys keys;
  uint32_t k0 = key[0];
  uint32_t k1 = key[1];
  for (int round = 0; round < 10; ++round) {
    keys.k0[round] = k0;
    keys.k1[round] = k1;
    k0 += kPhiloxW0;
    k1 += kPhiloxW1;
  }
  return keys;
}

// Philox4x32-10 of counter (x0, x1, x2, x3), in place (the scalar form;
// words in 64-bit lanes, all values < 2^32).
inline void PhiloxInPlace(const RoundKeys& keys, uint64_t& x0, uint64_t& x1, uint64_t& x2,
                          uint64_t& x3) {
  constexpr uint64_t kLow = 0xffffffffull;
#pragma GCC unroll 10
  for (int round = 0; round < 10; ++round) {
    const uint64_t p0 = (x0 & kLow) * uint64_t{kPhiloxM0};
    const uint64_t p1 = (x2 & kLow) * uint64_t{kPhiloxM1};
    const uint64_t y0 = (p1 >> 32) ^ x1 ^ keys.k0[round];
    const uint64_t y2 = (p0 >> 32) ^ x3 ^ keys.k1[round];
    x1 = p1 & kLow;
    x3 = p0 & kLow;
    x0 = y0;
    x2 = y2;
  }
}

// Blocks per batch: the Philox words of a batch live in four arrays of
// kBatch 64-bit lanes (2 KiB, in L1) between the two halves of FillPairs.
constexpr int kBatch = 64;

// Words of one batch, structure of arrays: w[k][i] is word k of block i.
struct Batch {
  alignas(64) uint64_t w[4][kBatch];
};

// Philox blocks first_block + i (mod 2^32) of the cell with counter words
// c1, c2, c3 into `batch` (values < 2^32), for i in [0, m) and, on the vector
// levels, up to the next multiple of the vector width (m <= kBatch, a
// multiple of every width).
//
// GCC vectorizes a 64-bit product of two zero-extended 32-bit values as a
// full 64 x 64 multiply (three vpmuludq and shifts on AVX2, vpmullq on
// AVX-512), so the vector levels spell the 32 x 32 -> 64 multiply with the
// unsigned-multiply intrinsic, which reads only the low 32 bits of each
// 64-bit lane: the high halves may then hold garbage between rounds (they
// reach neither a product nor, after the final mask, the output).
#if RPGPE_KERNEL_PHILOX == 512
inline void PhiloxBatch(const RoundKeys& keys, uint32_t c1, uint32_t c2, uint32_t c3,
                        uint32_t first_block, int m, Batch* batch) {
  const __m512i low = _mm512_set1_epi64(0xffffffffll);
  const __m512i m0 = _mm512_set1_epi64(kPhiloxM0);
  const __m512i m1 = _mm512_set1_epi64(kPhiloxM1);
  const __m512i lanes = _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 6, 7);
  for (int v = 0; v < m; v += 8) {
    __m512i x0 = _mm512_add_epi64(_mm512_set1_epi64(static_cast<uint32_t>(first_block + v)), lanes);
    __m512i x1 = _mm512_set1_epi64(c1);
    __m512i x2 = _mm512_set1_epi64(c2);
    __m512i x3 = _mm512_set1_epi64(c3);
    for (int round = 0; round < 10; ++round) {
      const __m512i p0 = _mm512_mul_epu32(x0, m0);
      const __m512i p1 = _mm512_mul_epu32(x2, m1);
      const __m512i y0 = _mm512_xor_si512(_mm512_xor_si512(_mm512_srli_epi64(p1, 32), x1),
                                          _mm512_set1_epi64(keys.k0[round]));
      const __m512i y2 = _mm512_xor_si512(_mm512_xor_si512(_mm512_srli_epi64(p0, 32), x3),
                                          _mm512_set1_epi64(keys.k1[round]));
      x1 = p1;
      x3 = p0;
      x0 = y0;
      x2 = y2;
    }
    _mm512_store_si512(&batch->w[0][v], _mm512_and_si512(x0, low));
    _mm512_store_si512(&batch->w[1][v], _mm512_and_si512(x1, low));
    _mm512_store_si512(&batch->w[2][v], _mm512_and_si512(x2, low));
    _mm512_store_si512(&batch->w[3][v], _mm512_and_si512(x3, low));
  }
}
#elif RPGPE_KERNEL_PHILOX == 256
inline void PhiloxBatch(const RoundKeys& keys, uint32_t c1, uint32_t c2, uint32_t c3,
                        uint32_t first_block, int m, Batch* batch) {
  const __m256i low = _mm256_set1_epi64x(0xffffffffll);
  const __m256i m0 = _mm256_set1_epi64x(kPhiloxM0);
  const __m256i m1 = _mm256_set1_epi64x(kPhiloxM1);
  const __m256i lanes = _mm256_setr_epi64x(0, 1, 2, 3);
  for (int v = 0; v < m; v += 4) {
    __m256i x0 =
        _mm256_add_epi64(_mm256_set1_epi64x(static_cast<uint32_t>(first_block + v)), lanes);
    __m256i x1 = _mm256_set1_epi64x(c1);
    __m256i x2 = _mm256_set1_epi64x(c2);
    __m256i x3 = _mm256_set1_epi64x(c3);
    for (int round = 0; round < 10; ++round) {
      const __m256i p0 = _mm256_mul_epu32(x0, m0);
      const __m256i p1 = _mm256_mul_epu32(x2, m1);
      const __m256i y0 = _mm256_xor_si256(_mm256_xor_si256(_mm256_srli_epi64(p1, 32), x1),
                                          _mm256_set1_epi64x(keys.k0[round]));
      const __m256i y2 = _mm256_xor_si256(_mm256_xor_si256(_mm256_srli_epi64(p0, 32), x3),
                                          _mm256_set1_epi64x(keys.k1[round]));
      x1 = p1;
      x3 = p0;
      x0 = y0;
      x2 = y2;
    }
    _mm256_store_si256(reinterpret_cast<__m256i*>(&batch->w[0][v]), _mm256_and_si256(x0, low));
    _mm256_store_si256(reinterpret_cast<__m256i*>(&batch->w[1][v]), _mm256_and_si256(x1, low));
    _mm256_store_si256(reinterpret_cast<__m256i*>(&batch->w[2][v]), _mm256_and_si256(x2, low));
    _mm256_store_si256(reinterpret_cast<__m256i*>(&batch->w[3][v]), _mm256_and_si256(x3, low));
  }
}
#else
inline void PhiloxBatch(const RoundKeys& keys, uint32_t c1, uint32_t c2, uint32_t c3,
                        uint32_t first_block, int m, Batch* batch) {
  for (int i = 0; i < m; ++i) {
    uint64_t x0 = static_cast<uint32_t>(first_block + static_cast<uint32_t>(i));
    uint64_t x1 = c1;
    uint64_t x2 = c2;
    uint64_t x3 = c3;
    PhiloxInPlace(keys, x0, x1, x2, x3);
    batch->w[0][i] = x0;
    batch->w[1][i] = x1;
    batch->w[2][i] = x2;
    batch->w[3][i] = x3;
  }
}
#endif

// out[2 i], out[2 i + 1] = the pairs of blocks i in [0, m) of `batch`:
// RandomStream::Normal's radius * cos and radius * sin. Two passes over the
// batch (radii, then angles and products) so that each loop's constants
// (11 log coefficients; 16 cos/sin ones) stay in vector registers; per lane
// the operations are the same.
inline void PairsOfBatch(const Batch& batch, int m, double* __restrict out) {
  alignas(64) double radius[kBatch];
  for (int i = 0; i < m; ++i) radius[i] = RadiusOfWords(batch.w[0][i], batch.w[1][i]);
  for (int i = 0; i < m; ++i) {
    double c;
    double s;
    CosSinTwoPiOfUnit(UniformOfWords(batch.w[2][i], batch.w[3][i]), &c, &s);
    out[2 * i] = radius[i] * c;
    out[2 * i + 1] = radius[i] * s;
  }
}

// out[2 i], out[2 i + 1] = the pair of block first_block + i (mod 2^32) of
// `cell`, for i in [0, n): batches of kBatch blocks, Philox then transform.
void FillPairs(const PhiloxCell& cell, uint32_t first_block, int64_t n, double* __restrict out) {
  const RoundKeys keys = RoundKeysOf(cell.key);
  Batch batch;
  for (int64_t start = 0; start < n; start += kBatch) {
    const int m = static_cast<int>(n - start < kBatch ? n - start : kBatch);
    PhiloxBatch(keys, cell.counter[1], cell.counter[2], cell.counter[3],
                first_block + static_cast<uint32_t>(start), m, &batch);
    // A constant trip count for full batches: no vector epilogue.
    if (m == kBatch) {
      PairsOfBatch(batch, kBatch, out + 2 * start);
    } else {
      PairsOfBatch(batch, m, out + 2 * start);
    }
  }
}

// The Philox half alone (benchmark breakdown, tests): words[4 i + k] = word
// k of block first_block + i (mod 2^32).
void PhiloxBlocks(const PhiloxCell& cell, uint32_t first_block, int64_t n,
                  uint32_t* __restrict words) {
  const RoundKeys keys = RoundKeysOf(cell.key);
  Batch batch;
  for (int64_t start = 0; start < n; start += kBatch) {
    const int m = static_cast<int>(n - start < kBatch ? n - start : kBatch);
    PhiloxBatch(keys, cell.counter[1], cell.counter[2], cell.counter[3],
                first_block + static_cast<uint32_t>(start), m, &batch);
    uint32_t* to = words + 4 * start;
    for (int i = 0; i < m; ++i) {
      for (int k = 0; k < 4; ++k) to[4 * i + k] = static_cast<uint32_t>(batch.w[k][i]);
    }
  }
}

// The transform half alone (benchmark breakdown, tests on crafted words):
// the words regrouped into batches and FillPairs' own PairsOfBatch.
void PairsOfWords(const uint32_t* __restrict words, int64_t n, double* __restrict out) {
  Batch batch;
  for (int64_t start = 0; start < n; start += kBatch) {
    const int m = static_cast<int>(n - start < kBatch ? n - start : kBatch);
    const uint32_t* from = words + 4 * start;
    for (int i = 0; i < m; ++i) {
      for (int k = 0; k < 4; ++k) batch.w[k][i] = from[4 * i + k];
    }
    if (m == kBatch) {
      PairsOfBatch(batch, kBatch, out + 2 * start);
    } else {
      PairsOfBatch(batch, m, out + 2 * start);
    }
  }
}
