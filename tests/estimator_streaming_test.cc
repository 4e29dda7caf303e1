// The streaming estimator engine (common/estimator.h) against the
// materialized estimator it replaced (tests/support/reference_estimator.h),
// and its determinism: the same bits for any number of threads.
//
// Both compute the same real numbers from the same doubles z = (theta - eta)
// / tau (ThetaMatrixNoise standardises exactly as the reference does) but sum
// in another order, and the engine expands the baseline linearly. Each result
// is therefore within the classical summation bound of the exact value of
// the same expression (Higham, "Accuracy and Stability of Numerical
// Algorithms", 2nd ed., section 3.1: |fl(E) - E| <= gamma_K E~, with E~ the
// expression on absolute values and gamma_K = K u / (1 - K u), K the longest
// chain of operations), so the two are within 2 gamma_K E~ of each other,
// plus what the baseline's own rounding moves (derived term by term below).
#include <Eigen/Core>
#include <cmath>
#include <cstring>
#include <random>
#include <vector>

#include "common/estimator.h"
#include "common/noise_source.h"
#include "common/search_distribution.h"
#include "common/thread_pool.h"
#include "gtest/gtest.h"
#include "tests/support/numerics.h"
#include "tests/support/reference_estimator.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::Gamma;
using ::rpgpe::testing::kU;

struct Case {
  int n, d;
  Method method;
  VarianceGradient form;
  bool weighted;
  uint32_t seed;
};

SearchDistribution RandomDist(int d, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> eta(-2.0, 2.0), log_tau(std::log(0.2), std::log(3.0));
  SearchDistribution dist;
  dist.eta.resize(d);
  dist.tau.resize(d);
  for (int k = 0; k < d; ++k) {
    dist.eta[k] = eta(rng);
    dist.tau[k] = std::exp(log_tau(rng));
  }
  return dist;
}

// Bounds on |engine - reference| per output, from majorants of every term.
struct Bounds {
  double baseline = 0.0;
  Eigen::VectorXd grad_j, grad_v;  // 2d
  double v_hat = 0.0;
};

Bounds DeriveBounds(const SearchDistribution& dist, const RowMatrix& thetas,
                    const Eigen::VectorXd& returns, const Eigen::VectorXd& w,
                    const EstimatorOptions& options, const GradientEstimate& ref) {
  const int n = static_cast<int>(thetas.rows());
  const int d = dist.dim();
  // Every chain: a sum over N samples or over 2d parameters, a dozen
  // operations per term, the shift, the combine and the lane/chunk tree.
  const double g = Gamma(2.0 * (n + 2 * d) + 64);
  const double r_min = returns.minCoeff();
  const double b = ref.baseline;
  const double b_shift = options.subtract_baseline ? b - r_min : 0.0;

  // Per sample: z, |g| majorants, |g|^2, and the return majorant rho_n that
  // dominates |R - b| (the reference's r) and |R'| + |b'| (the engine's).
  std::vector<Eigen::ArrayXd> ge(n), gt(n), he(n), ht(n), mm(n);
  std::vector<double> norm2(n), rho(n), resid(n);
  const Eigen::ArrayXd inv_tau = dist.tau.array().inverse();
  const Eigen::ArrayXd inv_tau2 = inv_tau.square();
  for (int i = 0; i < n; ++i) {
    const Eigen::ArrayXd z = (thetas.row(i).transpose().array() - dist.eta.array()) * inv_tau;
    const Eigen::ArrayXd z2 = z.square();
    ge[i] = z.abs() * inv_tau;
    gt[i] = (z2 + 1.0) * inv_tau;  // majorant of |z^2 - 1| / tau
    he[i] = inv_tau2;
    ht[i] = (1.0 + 3.0 * z2) * inv_tau2;
    mm[i] = 2.0 * z.abs() * inv_tau2;
    norm2[i] = ((z2 + (z2 - 1.0).square()) * inv_tau2).sum();
    const double shifted = options.subtract_baseline ? returns[i] - r_min : returns[i];
    // fl(R - b) and fl(R - R_min) are single roundings of exact differences,
    // so the reference's r errs by u |R - b|, the engine's by u (|R'| + |b'|).
    rho[i] = std::abs(returns[i] - b) + (std::abs(shifted) + std::abs(b_shift));
    resid[i] = std::abs(returns[i] - b);
  }

  // The baseline: b' = num / den, sums of non-negative terms over N samples
  // (|g_n|^2 each a sum over d), so each has relative error <= gamma, b' <=
  // 2 gamma + u; b = R_min + b' adds one rounding of |b|.
  Bounds out;
  out.baseline =
      options.subtract_baseline ? 3.0 * g * std::abs(b_shift) + 2.0 * kU * std::abs(b) : 0.0;
  const double db = out.baseline;

  auto over_samples = [&](auto term) {  // sum_n w_n term(n), 2d
    Eigen::ArrayXd sum = Eigen::ArrayXd::Zero(2 * d);
    for (int i = 0; i < n; ++i) sum += w[i] * term(i);
    return sum;
  };
  auto stack = [d](const Eigen::ArrayXd& eta_part,
                   const Eigen::ArrayXd& tau_part) -> Eigen::ArrayXd {
    Eigen::ArrayXd v(2 * d);
    v << eta_part, tau_part;
    return v;
  };
  auto G = [&](int i) -> Eigen::ArrayXd { return stack(ge[i], gt[i]); };
  auto H = [&](int i) -> Eigen::ArrayXd { return stack(he[i], ht[i]); };
  auto M = [&](int i) -> Eigen::ArrayXd { return stack(mm[i], mm[i]); };

  // grad J = E[r g]: rounding 2 gamma E[rho |g|], and b's error times E[|g|].
  const Eigen::ArrayXd j_maj = over_samples([&](int i) -> Eigen::ArrayXd { return rho[i] * G(i); });
  const Eigen::ArrayXd dj =
      2.0 * g * j_maj + db * over_samples([&](int i) -> Eigen::ArrayXd { return G(i); });
  out.grad_j = dj.matrix();

  // second = E[r^2 g^2]: rounding, and d/db = -2 E[r g^2].
  const Eigen::ArrayXd sq_maj =
      over_samples([&](int i) -> Eigen::ArrayXd { return rho[i] * rho[i] * G(i).square(); });
  const Eigen::ArrayXd dsq = 2.0 * g * sq_maj + db * over_samples([&](int i) -> Eigen::ArrayXd {
                                                  return 2.0 * (resid[i] + db) * G(i).square();
                                                });
  const Eigen::ArrayXd j_abs = ref.grad_j.array().abs();
  out.v_hat = (dsq + 2.0 * j_abs * dj + dj.square()).sum() +
              2.0 * g * (sq_maj + (j_abs + dj).square()).sum();

  out.grad_v = Eigen::VectorXd::Zero(2 * d);
  if (options.regularize && options.variance_gradient == VarianceGradient::kPaper) {
    // cubic = E[r^2 (g^3 + 2 g h)], curvature = E[r (g^2 + h)].
    auto c3 = [&](int i) -> Eigen::ArrayXd { return G(i) * (G(i).square() + 2.0 * H(i)); };
    auto cv = [&](int i) -> Eigen::ArrayXd { return G(i).square() + H(i); };
    const Eigen::ArrayXd cubic_maj =
        over_samples([&](int i) -> Eigen::ArrayXd { return rho[i] * rho[i] * c3(i); });
    const Eigen::ArrayXd dcubic =
        2.0 * g * cubic_maj +
        db * over_samples([&](int i) -> Eigen::ArrayXd { return 2.0 * (resid[i] + db) * c3(i); });
    const Eigen::ArrayXd curv_maj =
        over_samples([&](int i) -> Eigen::ArrayXd { return rho[i] * cv(i); });
    const Eigen::ArrayXd dcurv = 2.0 * g * curv_maj + db * over_samples(cv);
    out.grad_v = (dcubic + 2.0 * ((j_abs + dj) * dcurv + curv_maj * dj) +
                  2.0 * g * (cubic_maj + 2.0 * (j_abs + dj) * curv_maj))
                     .matrix();
  } else if (options.regularize) {
    // Exact form: per sample |g|^2 (relative error <= gamma) and s = g . J
    // (rounding plus J's own error), then A = g |g|^2 + 2 (g h + g' m) and
    // B = g s + (J h + J' m) with g' the other half of the pair.
    auto swap_halves = [&](const Eigen::ArrayXd& v) -> Eigen::ArrayXd {
      return stack(v.tail(d), v.head(d));
    };
    const Eigen::ArrayXd j_pair = swap_halves(j_abs + dj);
    const Eigen::ArrayXd dj_pair = swap_halves(dj);
    Eigen::ArrayXd a_term = Eigen::ArrayXd::Zero(2 * d), b_term = a_term, d_term = a_term;
    for (int i = 0; i < n; ++i) {
      const Eigen::ArrayXd gi = G(i), hi = H(i), mi = M(i);
      const double s_maj = (gi * (j_abs + dj)).sum();
      const double ds = 2.0 * g * s_maj + (gi * dj).sum();
      const Eigen::ArrayXd a_maj = gi * norm2[i] + 2.0 * (gi * hi + swap_halves(gi) * mi);
      const Eigen::ArrayXd b_maj = gi * (s_maj + ds) + ((j_abs + dj) * hi + j_pair * mi);
      const Eigen::ArrayXd da = 2.0 * g * a_maj + gi * (2.0 * g * norm2[i]);
      const Eigen::ArrayXd dbb = 2.0 * g * b_maj + gi * ds + (dj * hi + dj_pair * mi);
      a_term += w[i] * (rho[i] * rho[i] * (a_maj + da) + 2.0 * rho[i] * (b_maj + dbb));
      d_term += w[i] * (rho[i] * rho[i] * da + 2.0 * rho[i] * dbb);
      b_term += w[i] * (2.0 * (resid[i] + db) * (a_maj + da) + 2.0 * (b_maj + dbb));
    }
    out.grad_v = (2.0 * g * a_term + d_term + db * b_term).matrix();
  }
  return out;
}

std::vector<Case> Cases() {
  std::vector<Case> cases;
  uint32_t seed = 1;
  for (int n : {1, 2, 7, 64}) {
    for (int d : {1, 3, 127, 128, 129, 700}) {
      for (Method method : {Method::kPgpe, Method::kPgpeOb, Method::kRPgpe, Method::kRPgpeOb}) {
        for (VarianceGradient form : {VarianceGradient::kPaper, VarianceGradient::kExact}) {
          if (!IsRegularized(method) && form == VarianceGradient::kExact) continue;
          cases.push_back({n, d, method, form, (seed % 2) == 0, seed});
          ++seed;
        }
      }
    }
  }
  return cases;
}

TEST(StreamingEstimator, MatchesTheMaterializedEstimatorWithinTheDerivedSummationBound) {
  for (const Case& c : Cases()) {
    SCOPED_TRACE(::testing::Message()
                 << "N = " << c.n << ", d = " << c.d << ", method " << static_cast<int>(c.method)
                 << ", form " << static_cast<int>(c.form) << ", weighted " << c.weighted);
    std::mt19937_64 rng(c.seed);
    const SearchDistribution dist = RandomDist(c.d, rng);
    const RowMatrix thetas = SampleThetas(dist, c.seed, 3, c.n, Sampling::kIid);
    // Returns around -50 with spread 5: the baseline matters and cancels.
    std::normal_distribution<double> ret(-50.0, 5.0);
    Eigen::VectorXd returns(c.n);
    for (int i = 0; i < c.n; ++i) returns[i] = ret(rng);
    Eigen::VectorXd w = Eigen::VectorXd::Constant(c.n, 1.0 / c.n);
    std::optional<Eigen::VectorXd> weights;
    if (c.weighted) {
      std::uniform_real_distribution<double> u(0.1, 1.0);
      for (int i = 0; i < c.n; ++i) w[i] = u(rng);
      w /= w.sum();
      weights = w;
    }
    const EstimatorOptions options = OptionsFor(c.method, c.form, 0.3);
    const absl::StatusOr<GradientEstimate> ref =
        ReferenceEstimateGradient(dist, thetas, returns, options, weights);
    const absl::StatusOr<GradientEstimate> got =
        EstimateGradient(dist, thetas, returns, options, weights);
    ASSERT_TRUE(ref.ok()) << ref.status();
    ASSERT_TRUE(got.ok()) << got.status();
    const Bounds bound = DeriveBounds(dist, thetas, returns, w, options, *ref);

    EXPECT_LE(std::abs(got->baseline - ref->baseline), bound.baseline);
    EXPECT_LE(std::abs(got->v_hat - ref->v_hat), bound.v_hat);
    // The bounds are not vacuous: far below the quantities they bound, so an
    // error of the engine's formulas (of the order of the values) would show.
    // (Tiny batches are left out: with one or two samples and a baseline the
    // outputs are themselves cancellations, 0 up to rounding.)
    const bool degenerate = c.n < 7;
    for (int i = 0; i < 2 * c.d; ++i) {
      ASSERT_LE(std::abs(got->grad_j[i] - ref->grad_j[i]), bound.grad_j[i]) << "grad_j " << i;
      ASSERT_LE(std::abs(got->grad_v[i] - ref->grad_v[i]), bound.grad_v[i]) << "grad_v " << i;
    }
    if (!degenerate) {
      EXPECT_LT(bound.v_hat, 1e-8 * std::abs(ref->v_hat));
      EXPECT_LT(bound.grad_j.norm(), 1e-8 * ref->grad_j.norm());
      if (options.regularize) {
        EXPECT_LT(bound.grad_v.norm(), 1e-8 * ref->grad_v.norm());
      }
    }
  }
}

bool SameBits(const Eigen::VectorXd& a, const Eigen::VectorXd& b) {
  return a.size() == b.size() &&
         std::memcmp(a.data(), b.data(), sizeof(double) * static_cast<size_t>(a.size())) == 0;
}

bool SameBits(double a, double b) { return std::memcmp(&a, &b, sizeof a) == 0; }

TEST(StreamingEstimator, GivesTheSameBitsForAnyNumberOfThreadsAndAReusedWorkspace) {
  ThreadPool one(1), two(2), three(3), five(5);
  // d = 1300: 11 chunks (the last one partial), each its own group; d =
  // 9000: 71 chunks in 36 groups of 2 (the last of one). Split between 1, 2,
  // 3 and 5 threads.
  const int n = 40;
  EstimatorWorkspace workspace;
  for (const int d : {1300, 9000}) {
    std::mt19937_64 rng(11);
    const SearchDistribution dist = RandomDist(d, rng);
    std::normal_distribution<double> ret(3.0, 2.0);
    Eigen::VectorXd returns(n);
    for (int i = 0; i < n; ++i) returns[i] = ret(rng);
    for (Sampling sampling : {Sampling::kIid, Sampling::kSymmetric}) {
      const CounterNoise noise(99, 4, n, d, sampling);
      for (Method method : {Method::kPgpe, Method::kPgpeOb, Method::kRPgpe, Method::kRPgpeOb}) {
        for (VarianceGradient form : {VarianceGradient::kPaper, VarianceGradient::kExact}) {
          const EstimatorOptions options = OptionsFor(method, form, 0.5);
          const absl::StatusOr<GradientEstimate> inline_estimate =
              EstimateGradient(dist, noise, returns, options, std::nullopt, nullptr);
          ASSERT_TRUE(inline_estimate.ok()) << inline_estimate.status();
          for (ThreadPool* pool : {&one, &two, &three, &five}) {
            SCOPED_TRACE(::testing::Message()
                         << pool->size() << " threads, method " << static_cast<int>(method)
                         << ", form " << static_cast<int>(form));
            // A workspace reused across calls (of other methods and forms
            // before) changes nothing either.
            const absl::StatusOr<GradientEstimate> e =
                EstimateGradient(dist, noise, returns, options, std::nullopt, pool, &workspace);
            ASSERT_TRUE(e.ok()) << e.status();
            EXPECT_TRUE(SameBits(e->grad_j, inline_estimate->grad_j));
            EXPECT_TRUE(SameBits(e->grad_v, inline_estimate->grad_v));
            EXPECT_TRUE(SameBits(e->direction, inline_estimate->direction));
            EXPECT_TRUE(SameBits(e->v_hat, inline_estimate->v_hat));
            EXPECT_TRUE(SameBits(e->baseline, inline_estimate->baseline));
          }
        }
      }
    }
  }
}

TEST(CounterNoise, FillsWhatSampleNoiseDrawsForAnyColumnRange) {
  const int d = 600;
  for (Sampling sampling : {Sampling::kIid, Sampling::kSymmetric}) {
    const CounterNoise noise(5, 17, 6, d, sampling);
    for (int n = 0; n < 6; ++n) {
      Eigen::VectorXd z(d);
      SampleNoise(5, 17, n, sampling, StreamId::kParameterNoise, z);
      for (const auto& [begin, count] : std::vector<std::pair<int, int>>{
               {0, d}, {0, 1}, {1, 1}, {1, 2}, {127, 3}, {128, 128}, {513, 87}, {599, 1}}) {
        std::vector<double> part(count);
        noise.Fill(n, begin, count, part.data());
        EXPECT_EQ(std::memcmp(part.data(), z.data() + begin, sizeof(double) * count), 0)
            << "sample " << n << " columns [" << begin << ", " << begin + count << ")";
      }
    }
  }
}

TEST(StreamingEstimator, RejectsANonFiniteThetaNamingTheField) {
  const SearchDistribution dist{Eigen::VectorXd::Zero(300), Eigen::VectorXd::Ones(300)};
  RowMatrix thetas = RowMatrix::Zero(3, 300);
  thetas(2, 290) = std::numeric_limits<double>::infinity();
  const absl::StatusOr<GradientEstimate> e =
      EstimateGradient(dist, thetas, Eigen::VectorXd::Ones(3), EstimatorOptions{});
  ASSERT_FALSE(e.ok());
  EXPECT_EQ(e.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(e.status().message(), "thetas: must be finite");
}

}  // namespace
}  // namespace rpgpe
