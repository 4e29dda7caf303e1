// The streaming estimator engine (contract and passes in estimator.h).
//
// Layout of every 2d-sized quantity: eta part [0, d), tau part [d, 2d).
// Per element, with z the standardised noise, it = 1 / tau, it2 = it^2:
//   g_eta = z it,  g_tau = (z^2 - 1) it,  h_eta = -it2,  h_tau = (1 - 3 z^2) it2,
//   m = d2 log p / d eta d tau = -2 z it2,  |g|^2 term = (z^2 + (z^2 - 1)^2) it2.
//
// Built with -O3 -ffp-contract=off (common/CMakeLists.txt): the chunk kernels
// are compiled once per instruction set (x86-64 baseline, AVX2, AVX-512) and
// picked at run time; without contraction every variant rounds every
// operation alike, so the choice never changes a bit.
#include "common/estimator.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <vector>

#include "absl/strings/str_cat.h"

namespace rpgpe {

EstimatorOptions OptionsFor(Method method, VarianceGradient form, double lambda) {
  EstimatorOptions options;
  options.subtract_baseline = UsesBaseline(method);
  options.regularize = IsRegularized(method);
  options.variance_gradient = form;
  options.lambda = options.regularize ? lambda : 0.0;
  options.symmetric_difference = IsSymmetricDifference(method);
  return options;
}

namespace {

constexpr int kChunk = kEstimatorChunk;
constexpr int kLanes = 8;

absl::Status ValidateInputs(const SearchDistribution& dist, const NoiseSource& noise,
                            const Eigen::VectorXd& returns,
                            const std::optional<Eigen::VectorXd>& weights) {
  if (absl::Status s = ValidateDistribution(dist); !s.ok()) return s;
  if (noise.samples() < 1) return absl::InvalidArgumentError("thetas: need at least 1 sample");
  if (noise.dim() != dist.dim()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "thetas: must have ", dist.dim(), " columns (one per parameter), got ", noise.dim()));
  }
  if (returns.size() != noise.samples()) {
    return absl::InvalidArgumentError(absl::StrCat("returns: must have one entry per sample (",
                                                   noise.samples(), "), got ", returns.size()));
  }
  for (Eigen::Index n = 0; n < returns.size(); ++n) {
    if (!std::isfinite(returns[n])) {
      return absl::InvalidArgumentError(
          absl::StrCat("returns[", n, "]: must be finite, got ", returns[n]));
    }
  }
  if (weights.has_value()) {
    if (weights->size() != noise.samples()) {
      return absl::InvalidArgumentError(absl::StrCat("weights: must have one entry per sample (",
                                                     noise.samples(), "), got ", weights->size()));
    }
    if (!weights->allFinite() || (weights->array() < 0.0).any()) {
      return absl::InvalidArgumentError("weights: must be finite and >= 0");
    }
    if (std::abs(weights->sum() - 1.0) > 1e-9) {
      return absl::InvalidArgumentError(
          absl::StrCat("weights: must sum to 1, got ", weights->sum()));
    }
  }
  return absl::OkStatus();
}

// The lane sum of the contract: terms[k] goes to lane k mod 8, lanes are
// combined as a fixed tree.
inline __attribute__((always_inline)) double LaneSum(const double* terms, int count) {
  double lane[kLanes] = {0, 0, 0, 0, 0, 0, 0, 0};
  int k = 0;
  for (; k + kLanes <= count; k += kLanes) {
    for (int l = 0; l < kLanes; ++l) lane[l] += terms[k + l];
  }
  for (int l = 0; k + l < count; ++l) lane[l] += terms[k + l];
  return ((lane[0] + lane[1]) + (lane[2] + lane[3])) + ((lane[4] + lane[5]) + (lane[6] + lane[7]));
}

// Everything the chunk kernels read; every pointer outlives the passes.
struct Batch {
  const NoiseSource* noise = nullptr;
  int n = 0, d = 0, chunks = 0;
  int groups = 0, chunks_per_group = 1;  // see estimator.h's determinism
  const double* w = nullptr;             // N: sample weights
  const double* shifted = nullptr;       // N: R' = R - shift
  const double* inv_tau = nullptr;       // d
  const double* inv_tau2 = nullptr;
  bool baseline = false;  // accumulate the b-linear terms
  bool paper = false;     // accumulate the paper-form moments
  bool norms = false;     // per-sample |g_n|^2 partials
};

// Pass 1's per-parameter sums live in an EstimatorWorkspace, 2d each (only
// those the batch needs are sized): with a1 = w R', a2 = w R'^2,
//   s1 = sum a1 g, s0 = sum w g, q2 = sum a2 g^2, q1 = sum a1 g^2,
//   q0 = sum w g^2, c2/c1/c0 = the same weights on g^3 + 2 g h,
//   k1/k0 = a1 and w on g^2 + h;
// norm_partial (groups x N) holds group g's part of |g_n|^2.
using Moments = EstimatorWorkspace;

// One chunk's local accumulators, eta part then tau part (2 * kChunk each).
struct ChunkAccumulators {
  std::array<double, 2 * kChunk> s1, s0, q2, q1, q0, c2, c1, c0, k1, k0;
};

// Chunk `chunk`'s part of sample n's sum, into its group's slot: the first
// chunk of a group sets it, the others add in chunk order.
inline __attribute__((always_inline)) void AddToGroup(const Batch& b, int chunk, int n,
                                                      double value, double* partial) {
  double& slot = partial[static_cast<size_t>(chunk / b.chunks_per_group) * b.n + n];
  slot = chunk % b.chunks_per_group == 0 ? value : slot + value;
}

// Adds weight * eta to column k of accumulator `a`'s eta part and weight *
// tau to the same column of its tau part (one rounded multiply and one
// rounded add each).
inline __attribute__((always_inline)) void AddTerms(std::array<double, 2 * kChunk>& a, int k,
                                                    double weight, double eta, double tau) {
  a[k] += weight * eta;
  a[kChunk + k] += weight * tau;
}

// Calls fn(accumulator, its sum) for each accumulator a chunk with these
// terms uses (the others are neither read nor stored).
template <bool kBaseline, bool kPaper, typename Fn>
inline __attribute__((always_inline)) void ForEachUsedSum(ChunkAccumulators& acc, Moments* out,
                                                          const Fn& fn) {
  fn(acc.s1, out->s1);
  fn(acc.q2, out->q2);
  if (kBaseline) {
    fn(acc.s0, out->s0);
    fn(acc.q1, out->q1);
    fn(acc.q0, out->q0);
  }
  if (kPaper) {
    fn(acc.c2, out->c2);
    fn(acc.k1, out->k1);
    if (kBaseline) {
      fn(acc.c1, out->c1);
      fn(acc.c0, out->c0);
      fn(acc.k0, out->k0);
    }
  }
}

// Pass 1 for chunk `chunk`: its columns of every sum the batch needs, and
// (kNorms) its part of every |g_n|^2. False when a z was not finite.
template <bool kBaseline, bool kPaper, bool kNorms>
inline __attribute__((always_inline)) bool MomentsChunk(const Batch& b, int chunk, Moments* out) {
  const int c0 = chunk * kChunk;
  const int width = std::min(kChunk, b.d - c0);
  ChunkAccumulators acc;
  using Accumulator = std::array<double, 2 * kChunk>;
  ForEachUsedSum<kBaseline, kPaper>(acc, out, [width](Accumulator& a, std::vector<double>&) {
    std::fill(a.begin(), a.begin() + width, 0.0);
    std::fill(a.begin() + kChunk, a.begin() + kChunk + width, 0.0);
  });
  alignas(64) double z[kChunk];
  alignas(64) double norm_terms[kChunk];
  const double* __restrict it = b.inv_tau + c0;
  const double* __restrict it2 = b.inv_tau2 + c0;
  bool finite = true;
  for (int n = 0; n < b.n; ++n) {
    b.noise->Fill(n, c0, width, z);
    const double w = b.w[n];
    const double a1 = w * b.shifted[n];
    const double a2 = a1 * b.shifted[n];
    double nonfinite = 0.0;  // z * 0 is 0 for every finite z, NaN otherwise
    for (int k = 0; k < width; ++k) {
      const double zk = z[k];
      nonfinite += zk * 0.0;
      const double z2 = zk * zk;
      const double ge = zk * it[k];
      const double gt = (z2 - 1.0) * it[k];
      const double ge2 = ge * ge;
      const double gt2 = gt * gt;
      AddTerms(acc.s1, k, a1, ge, gt);
      AddTerms(acc.q2, k, a2, ge2, gt2);
      if (kBaseline) {
        AddTerms(acc.s0, k, w, ge, gt);
        AddTerms(acc.q1, k, a1, ge2, gt2);
        AddTerms(acc.q0, k, w, ge2, gt2);
      }
      if (kPaper) {
        const double he = -it2[k];
        const double ht = (1.0 - 3.0 * z2) * it2[k];
        const double cube_e = ge * (ge2 + 2.0 * he);
        const double cube_t = gt * (gt2 + 2.0 * ht);
        const double curv_e = ge2 + he;
        const double curv_t = gt2 + ht;
        AddTerms(acc.c2, k, a2, cube_e, cube_t);
        AddTerms(acc.k1, k, a1, curv_e, curv_t);
        if (kBaseline) {
          AddTerms(acc.c1, k, a1, cube_e, cube_t);
          AddTerms(acc.c0, k, w, cube_e, cube_t);
          AddTerms(acc.k0, k, w, curv_e, curv_t);
        }
      }
      if (kNorms) norm_terms[k] = (z2 + (z2 - 1.0) * (z2 - 1.0)) * it2[k];
    }
    if (!(nonfinite == 0.0)) finite = false;
    if (kNorms) {
      AddToGroup(b, chunk, n, LaneSum(norm_terms, width), out->norm_partial.data());
    }
  }
  // Each sum's columns [c0, c0 + width) of the eta part and the same of the tau part.
  ForEachUsedSum<kBaseline, kPaper>(acc, out, [&](Accumulator& a, std::vector<double>& to) {
    std::copy(a.begin(), a.begin() + width, to.begin() + c0);
    std::copy(a.begin() + kChunk, a.begin() + kChunk + width, to.begin() + b.d + c0);
  });
  return finite;
}

// Pass 2 (exact form): chunk c's part of s_n = g_n . J for every n.
inline __attribute__((always_inline)) void DotChunk(const Batch& b, int chunk, const double* grad_j,
                                                    double* partial) {
  const int c0 = chunk * kChunk;
  const int width = std::min(kChunk, b.d - c0);
  alignas(64) double z[kChunk];
  alignas(64) double terms[kChunk];
  const double* __restrict it = b.inv_tau + c0;
  const double* __restrict je = grad_j + c0;
  const double* __restrict jt = grad_j + b.d + c0;
  for (int n = 0; n < b.n; ++n) {
    b.noise->Fill(n, c0, width, z);
    for (int k = 0; k < width; ++k) {
      const double zk = z[k];
      terms[k] = (zk * it[k]) * je[k] + ((zk * zk - 1.0) * it[k]) * jt[k];
    }
    AddToGroup(b, chunk, n, LaneSum(terms, width), partial);
  }
}

// Pass 3 (exact form): grad V for the chunk's parameters, with per sample
// r = R' - b', |g|^2 and s known. Per coordinate, m = -2 z it2:
//   A_eta = g_eta |g|^2 + 2 (g_eta h_eta + g_tau m)
//   A_tau = g_tau |g|^2 + 2 (g_tau h_tau + g_eta m)
//   B_eta = g_eta s + (J_eta h_eta + J_tau m)
//   B_tau = g_tau s + (J_tau h_tau + J_eta m)
//   grad_v += w r^2 A - 2 w r B.
inline __attribute__((always_inline)) void ExactChunk(const Batch& b, int chunk,
                                                      const double* residual, const double* norm2,
                                                      const double* dot, const double* grad_j,
                                                      double* grad_v) {
  const int c0 = chunk * kChunk;
  const int width = std::min(kChunk, b.d - c0);
  alignas(64) double z[kChunk];
  alignas(64) double ve[kChunk];
  alignas(64) double vt[kChunk];
  std::fill(ve, ve + width, 0.0);
  std::fill(vt, vt + width, 0.0);
  const double* __restrict it = b.inv_tau + c0;
  const double* __restrict it2 = b.inv_tau2 + c0;
  const double* __restrict je = grad_j + c0;
  const double* __restrict jt = grad_j + b.d + c0;
  for (int n = 0; n < b.n; ++n) {
    b.noise->Fill(n, c0, width, z);
    const double r = residual[n];
    const double wr = b.w[n] * r;
    const double wr2 = wr * r;
    const double nn = norm2[n];
    const double s = dot[n];
    for (int k = 0; k < width; ++k) {
      const double zk = z[k];
      const double z2 = zk * zk;
      const double ge = zk * it[k];
      const double gt = (z2 - 1.0) * it[k];
      const double he = -it2[k];
      const double ht = (1.0 - 3.0 * z2) * it2[k];
      const double m = -2.0 * zk * it2[k];
      const double ae = ge * nn + 2.0 * (ge * he + gt * m);
      const double at = gt * nn + 2.0 * (gt * ht + ge * m);
      const double be = ge * s + (je[k] * he + jt[k] * m);
      const double bt = gt * s + (jt[k] * ht + je[k] * m);
      ve[k] += wr2 * ae - 2.0 * wr * be;
      vt[k] += wr2 * at - 2.0 * wr * bt;
    }
  }
  std::copy(ve, ve + width, grad_v + c0);
  std::copy(vt, vt + width, grad_v + b.d + c0);
}

// The symmetric-difference estimator's batch (estimator.h): M pairs, per pair
// the weighted coefficients of its + member's score.
struct PairBatch {
  const NoiseSource* noise = nullptr;
  int m = 0, d = 0;
  const double* wd = nullptr;   // M: W_m d_m
  const double* wa = nullptr;   // M: W_m a_m
  const double* wd2 = nullptr;  // M: W_m d_m^2
  const double* wa2 = nullptr;  // M: W_m a_m^2
  const double* inv_tau = nullptr;
};

// Chunk `chunk` of the SyS sums, over pairs in index order, reading only the
// even samples' noise: grad_j = sum (wd g_eta, wa g_tau) and
// second = sum (wd2 g_eta^2, wa2 g_tau^2), eta part [0, d), tau part [d, 2d).
// False when a z was not finite.
inline __attribute__((always_inline)) bool PairChunk(const PairBatch& b, int chunk, double* grad_j,
                                                     double* second) {
  const int c0 = chunk * kChunk;
  const int width = std::min(kChunk, b.d - c0);
  alignas(64) double z[kChunk];
  alignas(64) double je[kChunk];
  alignas(64) double jt[kChunk];
  alignas(64) double qe[kChunk];
  alignas(64) double qt[kChunk];
  std::fill(je, je + width, 0.0);
  std::fill(jt, jt + width, 0.0);
  std::fill(qe, qe + width, 0.0);
  std::fill(qt, qt + width, 0.0);
  const double* __restrict it = b.inv_tau + c0;
  bool finite = true;
  for (int m = 0; m < b.m; ++m) {
    b.noise->Fill(2 * m, c0, width, z);
    const double wd = b.wd[m], wa = b.wa[m], wd2 = b.wd2[m], wa2 = b.wa2[m];
    double nonfinite = 0.0;
    for (int k = 0; k < width; ++k) {
      const double zk = z[k];
      nonfinite += zk * 0.0;
      const double ge = zk * it[k];
      const double gt = (zk * zk - 1.0) * it[k];
      je[k] += wd * ge;
      jt[k] += wa * gt;
      qe[k] += wd2 * (ge * ge);
      qt[k] += wa2 * (gt * gt);
    }
    if (!(nonfinite == 0.0)) finite = false;
  }
  std::copy(je, je + width, grad_j + c0);
  std::copy(jt, jt + width, grad_j + b.d + c0);
  std::copy(qe, qe + width, second + c0);
  std::copy(qt, qt + width, second + b.d + c0);
  return finite;
}

// MomentsChunk with the batch's run-time flags (baseline, paper, norms) as
// its template arguments: kFixed holds the first ones already chosen.
template <bool... kFixed>
inline __attribute__((always_inline)) bool MomentsChunkFor(const Batch& b, int chunk,
                                                           Moments* out) {
  constexpr size_t kChosen = sizeof...(kFixed);
  if constexpr (kChosen == 3) {
    return MomentsChunk<kFixed...>(b, chunk, out);
  } else {
    const bool next = kChosen == 0 ? b.baseline : kChosen == 1 ? b.paper : b.norms;
    return next ? MomentsChunkFor<kFixed..., true>(b, chunk, out)
                : MomentsChunkFor<kFixed..., false>(b, chunk, out);
  }
}

// The kernels for one instruction set. Each wrapper inlines the
// always_inline kernels, so they are vectorized for its target.
#define RPGPE_ESTIMATOR_KERNELS(SUFFIX, TARGET)                                                    \
  TARGET bool MomentsChunk##SUFFIX(const Batch& b, int chunk, Moments* out) {                      \
    return MomentsChunkFor<>(b, chunk, out);                                                       \
  }                                                                                                \
  TARGET void DotChunk##SUFFIX(const Batch& b, int chunk, const double* grad_j, double* partial) { \
    DotChunk(b, chunk, grad_j, partial);                                                           \
  }                                                                                                \
  TARGET void ExactChunk##SUFFIX(const Batch& b, int chunk, const double* residual,                \
                                 const double* norm2, const double* dot, const double* grad_j,     \
                                 double* grad_v) {                                                 \
    ExactChunk(b, chunk, residual, norm2, dot, grad_j, grad_v);                                    \
  }                                                                                                \
  TARGET bool PairChunk##SUFFIX(const PairBatch& b, int chunk, double* grad_j, double* second) {   \
    return PairChunk(b, chunk, grad_j, second);                                                    \
  }

RPGPE_ESTIMATOR_KERNELS(Baseline, )
#if defined(__x86_64__)
RPGPE_ESTIMATOR_KERNELS(Avx2, __attribute__((target("avx2"))))
RPGPE_ESTIMATOR_KERNELS(Avx512, __attribute__((target("avx512f,avx512dq,avx512vl"))))
#endif
#undef RPGPE_ESTIMATOR_KERNELS

struct Kernels {
  bool (*moments)(const Batch&, int, Moments*);
  void (*dot)(const Batch&, int, const double*, double*);
  void (*exact)(const Batch&, int, const double*, const double*, const double*, const double*,
                double*);
  bool (*pair)(const PairBatch&, int, double*, double*);
};

const Kernels& SelectedKernels() {
  static const Kernels kernels = [] {
#if defined(__x86_64__)
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
        __builtin_cpu_supports("avx512vl")) {
      return Kernels{&MomentsChunkAvx512, &DotChunkAvx512, &ExactChunkAvx512, &PairChunkAvx512};
    }
    if (__builtin_cpu_supports("avx2")) {
      return Kernels{&MomentsChunkAvx2, &DotChunkAvx2, &ExactChunkAvx2, &PairChunkAvx2};
    }
#endif
    return Kernels{&MomentsChunkBaseline, &DotChunkBaseline, &ExactChunkBaseline,
                   &PairChunkBaseline};
  }();
  return kernels;
}

// Runs fn(chunk) for every chunk, over the pool's threads or inline.
template <typename Fn>
void ForEachChunk(ThreadPool* pool, int chunks, const Fn& fn) {
  if (pool == nullptr || pool->size() <= 1 || chunks <= 1) {
    for (int c = 0; c < chunks; ++c) fn(c);
    return;
  }
  pool->ParallelFor(0, chunks, [&fn](int64_t lo, int64_t hi) {
    for (int64_t c = lo; c < hi; ++c) fn(static_cast<int>(c));
  });
}

// Runs fn(chunk) for every chunk, a group's chunks in order on one thread
// (the per-sample partial sums of a group are added in chunk order).
template <typename Fn>
void ForEachGroup(ThreadPool* pool, const Batch& b, const Fn& fn) {
  auto run = [&](int64_t lo, int64_t hi) {
    for (int64_t g = lo; g < hi; ++g) {
      const int first = static_cast<int>(g) * b.chunks_per_group;
      const int last = std::min(b.chunks, first + b.chunks_per_group);
      for (int c = first; c < last; ++c) fn(c);
    }
  };
  if (pool == nullptr || pool->size() <= 1 || b.groups <= 1) {
    run(0, b.groups);
  } else {
    pool->ParallelFor(0, b.groups, run);
  }
}

// sum over groups, in group order, of partial[g * n + i], for every i < n.
std::vector<double> SumGroups(const std::vector<double>& partial, int groups, int n) {
  std::vector<double> total(n, 0.0);
  for (int g = 0; g < groups; ++g) {
    const double* row = partial.data() + static_cast<size_t>(g) * n;
    for (int i = 0; i < n; ++i) total[i] += row[i];
  }
  return total;
}

// The SyS-PGPE estimate (estimator.h); inputs validated by the caller.
absl::StatusOr<GradientEstimate> EstimateSymmetricDifference(
    const SearchDistribution& dist, const NoiseSource& noise, const Eigen::VectorXd& returns,
    const EstimatorOptions& options, const std::vector<double>& w, ThreadPool* pool,
    EstimatorWorkspace* m) {
  const int n = noise.samples();
  const int d = noise.dim();
  if (options.subtract_baseline || options.regularize) {
    return absl::InvalidArgumentError(
        "method: the symmetric-difference estimator has its own baseline (the batch mean) and "
        "no variance regularizer");
  }
  if (n % 2 != 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "samples: the symmetric-difference estimator needs an even number (antithetic pairs), got ",
        n));
  }
  if (!noise.antithetic()) {
    return absl::InvalidArgumentError(
        "sampling: the symmetric-difference estimator needs antithetic pairs "
        "(z_{2m+1} = -z_{2m}: sampling symmetric)");
  }
  const int pairs = n / 2;
  // R' = R - R_min (exactly 0 for equal returns, so the tau part is too).
  const double shift = returns.minCoeff();
  std::vector<double> weight(pairs), diff(pairs), mean(pairs);
  double b_shifted = 0.0;
  for (int p = 0; p < pairs; ++p) {
    weight[p] = w[2 * p] + w[2 * p + 1];
    diff[p] = 0.5 * (returns[2 * p] - returns[2 * p + 1]);
    mean[p] = 0.5 * ((returns[2 * p] - shift) + (returns[2 * p + 1] - shift));
    b_shifted += weight[p] * mean[p];
  }
  std::vector<double> wd(pairs), wa(pairs), wd2(pairs), wa2(pairs);
  for (int p = 0; p < pairs; ++p) {
    const double a = mean[p] - b_shifted;
    wd[p] = weight[p] * diff[p];
    wa[p] = weight[p] * a;
    wd2[p] = wd[p] * diff[p];
    wa2[p] = wa[p] * a;
  }
  std::vector<double>& inv_tau = m->inv_tau;
  inv_tau.resize(d);
  for (int k = 0; k < d; ++k) inv_tau[k] = 1.0 / dist.tau[k];
  PairBatch b;
  b.noise = &noise;
  b.m = pairs;
  b.d = d;
  b.wd = wd.data();
  b.wa = wa.data();
  b.wd2 = wd2.data();
  b.wa2 = wa2.data();
  b.inv_tau = inv_tau.data();
  const int chunks = (d + kChunk - 1) / kChunk;
  const size_t two_d = 2 * static_cast<size_t>(d);
  GradientEstimate out;
  out.baseline = shift + b_shifted;
  out.grad_j.resize(two_d);
  out.grad_v = Eigen::VectorXd::Zero(two_d);
  m->q2.resize(two_d);
  const Kernels& kernels = SelectedKernels();
  std::vector<char> chunk_finite(chunks, 1);
  ForEachChunk(pool, chunks, [&](int c) {
    chunk_finite[c] = kernels.pair(b, c, out.grad_j.data(), m->q2.data());
  });
  if (!noise.always_finite()) {
    for (int c = 0; c < chunks; ++c) {
      if (!chunk_finite[c]) return absl::InvalidArgumentError("thetas: must be finite");
    }
  }
  // V-hat: per chunk, the lane sum over its columns of both parts' terms.
  std::vector<double> v_partial(chunks);
  ForEachChunk(pool, chunks, [&](int c) {
    const int c0 = c * kChunk;
    const int width = std::min(kChunk, d - c0);
    alignas(64) double terms[kChunk];
    for (int k = 0; k < width; ++k) {
      const size_t e = static_cast<size_t>(c0 + k), t = static_cast<size_t>(d + c0 + k);
      terms[k] =
          (m->q2[e] - out.grad_j[e] * out.grad_j[e]) + (m->q2[t] - out.grad_j[t] * out.grad_j[t]);
    }
    v_partial[c] = LaneSum(terms, width);
  });
  double v_hat = 0.0;
  for (int c = 0; c < chunks; ++c) v_hat += v_partial[c];
  out.v_hat = v_hat;
  out.direction = out.grad_j;
  return out;
}

// m->inv_tau = 1 / tau and m->inv_tau2 = inv_tau^2, per parameter (d).
void InverseScales(const SearchDistribution& dist, int d, Moments* m) {
  std::vector<double>& inv_tau = m->inv_tau;
  std::vector<double>& inv_tau2 = m->inv_tau2;
  inv_tau.resize(d);
  inv_tau2.resize(d);
  for (int k = 0; k < d; ++k) {
    inv_tau[k] = 1.0 / dist.tau[k];
    inv_tau2[k] = inv_tau[k] * inv_tau[k];
  }
}

// The batch of the chunk kernels; w and shifted (N) and m's inverse scales
// outlive it.
Batch MakeBatch(const NoiseSource& noise, const std::vector<double>& w,
                const std::vector<double>& shifted, const Moments& m,
                const EstimatorOptions& options, bool paper, bool exact) {
  Batch b;
  b.noise = &noise;
  b.n = noise.samples();
  b.d = noise.dim();
  b.chunks = (b.d + kChunk - 1) / kChunk;
  b.chunks_per_group = (b.chunks + kEstimatorGroups - 1) / kEstimatorGroups;
  b.groups = (b.chunks + b.chunks_per_group - 1) / b.chunks_per_group;
  b.w = w.data();
  b.shifted = shifted.data();
  b.inv_tau = m.inv_tau.data();
  b.inv_tau2 = m.inv_tau2.data();
  b.baseline = options.subtract_baseline;
  b.paper = paper;
  b.norms = options.subtract_baseline || exact;
  return b;
}

// Sizes pass 1's sums the batch needs (every sized sum is overwritten chunk
// by chunk: no zeroing).
void SizeMoments(const Batch& b, Moments* m) {
  const size_t two_d = 2 * static_cast<size_t>(b.d);
  m->s1.resize(two_d);
  m->q2.resize(two_d);
  if (b.baseline) {
    m->s0.resize(two_d);
    m->q1.resize(two_d);
    m->q0.resize(two_d);
  }
  if (b.paper) {
    m->c2.resize(two_d);
    m->k1.resize(two_d);
    if (b.baseline) {
      m->c1.resize(two_d);
      m->c0.resize(two_d);
      m->k0.resize(two_d);
    }
  }
  if (b.norms) m->norm_partial.resize(static_cast<size_t>(b.groups) * b.n);
}

// b' = E_w[R' |g|^2] / E_w[|g|^2] (0 when every score is zero).
double ShiftedOptimalBaseline(const Batch& b, const std::vector<double>& norm2) {
  double numerator = 0.0, denominator = 0.0;
  for (int i = 0; i < b.n; ++i) {
    numerator += b.w[i] * b.shifted[i] * norm2[i];
    denominator += b.w[i] * norm2[i];
  }
  return denominator > 0.0 ? numerator / denominator : 0.0;
}

// Combines pass 1's sums with the baseline bb, per chunk (so V-hat's sum
// follows the chunk order too): J = s1 - b' s0, second = (q2 - 2 b' q1) +
// b'^2 q0, the paper form's grad V; returns V-hat. out->grad_j (2d) and
// out->grad_v (2d) are sized.
double CombineMoments(const Batch& b, const Moments& m, double bb, ThreadPool* pool,
                      GradientEstimate* out) {
  const int d = b.d;
  const bool paper = b.paper;
  std::vector<double> v_partial(b.chunks);
  ForEachChunk(pool, b.chunks, [&](int c) {
    const int c0 = c * kChunk;
    const int width = std::min(kChunk, d - c0);
    alignas(64) double terms[kChunk];
    for (int k = 0; k < width; ++k) {
      double term = 0.0;
      for (const size_t i : {static_cast<size_t>(c0 + k), static_cast<size_t>(d + c0 + k)}) {
        const double j = b.baseline ? m.s1[i] - bb * m.s0[i] : m.s1[i];
        const double second =
            b.baseline ? (m.q2[i] - 2.0 * bb * m.q1[i]) + bb * bb * m.q0[i] : m.q2[i];
        out->grad_j[i] = j;
        term += second - j * j;
        if (paper) {
          const double cubic =
              b.baseline ? (m.c2[i] - 2.0 * bb * m.c1[i]) + bb * bb * m.c0[i] : m.c2[i];
          const double curvature = b.baseline ? m.k1[i] - bb * m.k0[i] : m.k1[i];
          out->grad_v[i] = cubic - 2.0 * j * curvature;
        }
      }
      terms[k] = term;
    }
    v_partial[c] = LaneSum(terms, width);
  });
  double v_hat = 0.0;
  for (int c = 0; c < b.chunks; ++c) v_hat += v_partial[c];
  return v_hat;
}

// The exact form's grad V into out->grad_v: pass 2 (s_n = g_n . J) and
// pass 3, with residuals R' - bb and the samples' |g|^2 (norm2).
void ExactVarianceGradient(const Batch& b, const Kernels& kernels, double bb,
                           const std::vector<double>& norm2, ThreadPool* pool, Moments* m,
                           GradientEstimate* out) {
  const int n = b.n;
  std::vector<double>& dot_partial = m->dot_partial;
  dot_partial.resize(static_cast<size_t>(b.groups) * n);
  ForEachGroup(pool, b, [&](int c) { kernels.dot(b, c, out->grad_j.data(), dot_partial.data()); });
  const std::vector<double> dot = SumGroups(dot_partial, b.groups, n);
  std::vector<double> residual(n);
  for (int i = 0; i < n; ++i) residual[i] = b.shifted[i] - bb;
  ForEachChunk(pool, b.chunks, [&](int c) {
    kernels.exact(b, c, residual.data(), norm2.data(), dot.data(), out->grad_j.data(),
                  out->grad_v.data());
  });
}

}  // namespace

absl::StatusOr<GradientEstimate> EstimateGradient(const SearchDistribution& dist,
                                                  const NoiseSource& noise,
                                                  const Eigen::VectorXd& returns,
                                                  const EstimatorOptions& options,
                                                  const std::optional<Eigen::VectorXd>& weights,
                                                  ThreadPool* pool, EstimatorWorkspace* workspace) {
  if (absl::Status s = ValidateInputs(dist, noise, returns, weights); !s.ok()) return s;
  if (!std::isfinite(options.lambda) || options.lambda < 0.0) {
    return absl::InvalidArgumentError(
        absl::StrCat("lambda: must be finite and >= 0, got ", options.lambda));
  }
  const int n = noise.samples();
  const int d = noise.dim();
  const bool paper = options.regularize && options.variance_gradient == VarianceGradient::kPaper;
  const bool exact = options.regularize && options.variance_gradient == VarianceGradient::kExact;

  std::vector<double> w(n, 1.0 / n);
  if (weights.has_value()) {
    for (int i = 0; i < n; ++i) w[i] = (*weights)[i];
  }
  if (options.symmetric_difference) {
    EstimatorWorkspace local_pairs;
    return EstimateSymmetricDifference(dist, noise, returns, options, w, pool,
                                       workspace != nullptr ? workspace : &local_pairs);
  }
  // R' = R - R_min with a baseline (less cancellation, and exactly zero when
  // every return is equal, so that the step is too); R itself without.
  const double shift = options.subtract_baseline ? returns.minCoeff() : 0.0;
  std::vector<double> shifted(n);
  for (int i = 0; i < n; ++i) shifted[i] = returns[i] - shift;
  EstimatorWorkspace local;
  Moments& m = workspace != nullptr ? *workspace : local;
  InverseScales(dist, d, &m);
  const Batch b = MakeBatch(noise, w, shifted, m, options, paper, exact);

  // Pass 1.
  SizeMoments(b, &m);
  const Kernels& kernels = SelectedKernels();
  std::vector<char> chunk_finite(b.chunks, 1);
  ForEachGroup(pool, b, [&](int c) { chunk_finite[c] = kernels.moments(b, c, &m); });
  if (!noise.always_finite()) {
    for (int c = 0; c < b.chunks; ++c) {
      if (!chunk_finite[c]) return absl::InvalidArgumentError("thetas: must be finite");
    }
  }
  std::vector<double> norm2;
  if (b.norms) norm2 = SumGroups(m.norm_partial, b.groups, n);
  const double b_shifted = options.subtract_baseline ? ShiftedOptimalBaseline(b, norm2) : 0.0;

  const size_t two_d = 2 * static_cast<size_t>(d);
  GradientEstimate out;
  out.baseline = options.subtract_baseline ? shift + b_shifted : 0.0;
  out.grad_j.resize(two_d);
  out.grad_v = Eigen::VectorXd::Zero(two_d);
  out.v_hat = CombineMoments(b, m, b_shifted, pool, &out);
  if (exact) ExactVarianceGradient(b, kernels, b_shifted, norm2, pool, &m, &out);
  out.direction = out.grad_j;
  if (options.regularize) out.direction -= options.lambda * out.grad_v;
  return out;
}

Eigen::VectorXd ShapeReturns(FitnessShaping shaping, const Eigen::VectorXd& returns) {
  if (shaping == FitnessShaping::kNone) return returns;
  const Eigen::Index n = returns.size();
  Eigen::VectorXd shaped(n);
  if (n == 1) {
    shaped[0] = 0.0;
    return shaped;
  }
  std::vector<Eigen::Index> order(n);
  for (Eigen::Index i = 0; i < n; ++i) order[i] = i;
  // Ascending returns; equal returns keep index order (stable).
  std::stable_sort(order.begin(), order.end(),
                   [&returns](Eigen::Index a, Eigen::Index b) { return returns[a] < returns[b]; });
  const double top = static_cast<double>(n - 1);
  for (Eigen::Index rank = 0; rank < n; ++rank) {
    shaped[order[rank]] = static_cast<double>(rank) / top - 0.5;
  }
  return shaped;
}

absl::StatusOr<GradientEstimate> EstimateGradient(const SearchDistribution& dist,
                                                  const RowMatrix& thetas,
                                                  const Eigen::VectorXd& returns,
                                                  const EstimatorOptions& options,
                                                  const std::optional<Eigen::VectorXd>& weights) {
  if (absl::Status s = ValidateDistribution(dist); !s.ok()) return s;
  if (thetas.cols() != dist.dim()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "thetas: must have ", dist.dim(), " columns (one per parameter), got ", thetas.cols()));
  }
  const ThetaMatrixNoise noise(thetas, dist);
  return EstimateGradient(dist, noise, returns, options, weights, nullptr);
}

double OptimalBaseline(const SearchDistribution& dist, const RowMatrix& thetas,
                       const Eigen::VectorXd& returns,
                       const std::optional<Eigen::VectorXd>& weights) {
  EstimatorOptions options;
  options.subtract_baseline = true;
  absl::StatusOr<GradientEstimate> estimate =
      EstimateGradient(dist, thetas, returns, options, weights);
  return estimate.ok() ? estimate->baseline : std::nan("");
}

double GradientVariance(const SearchDistribution& dist, const RowMatrix& thetas,
                        const Eigen::VectorXd& returns,
                        const std::optional<Eigen::VectorXd>& weights) {
  absl::StatusOr<GradientEstimate> estimate =
      EstimateGradient(dist, thetas, returns, EstimatorOptions{}, weights);
  return estimate.ok() ? estimate->v_hat : std::nan("");
}

}  // namespace rpgpe
