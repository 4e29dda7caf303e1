#include "tests/support/reference_estimator.h"

#include <cmath>
#include <vector>

#include "absl/strings/str_cat.h"

namespace rpgpe {

namespace {

absl::Status ValidateBatch(const SearchDistribution& dist, const RowMatrix& thetas,
                           const Eigen::VectorXd& returns,
                           const std::optional<Eigen::VectorXd>& weights) {
  if (absl::Status s = ValidateDistribution(dist); !s.ok()) return s;
  if (thetas.rows() < 1) return absl::InvalidArgumentError("thetas: need at least 1 sample");
  if (thetas.cols() != dist.dim()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "thetas: must have ", dist.dim(), " columns (one per parameter), got ", thetas.cols()));
  }
  if (returns.size() != thetas.rows()) {
    return absl::InvalidArgumentError(absl::StrCat("returns: must have one entry per sample (",
                                                   thetas.rows(), "), got ", returns.size()));
  }
  for (Eigen::Index n = 0; n < returns.size(); ++n) {
    if (!std::isfinite(returns[n])) {
      return absl::InvalidArgumentError(
          absl::StrCat("returns[", n, "]: must be finite, got ", returns[n]));
    }
  }
  if (!thetas.allFinite()) return absl::InvalidArgumentError("thetas: must be finite");
  if (weights.has_value()) {
    if (weights->size() != thetas.rows()) {
      return absl::InvalidArgumentError(absl::StrCat("weights: must have one entry per sample (",
                                                     thetas.rows(), "), got ", weights->size()));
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

// Standardised noise of row n: z = (theta - eta) / tau, into `z` (size d).
inline void RowNoise(const double* theta, const double* eta, const double* inv_tau, int d,
                     double* z) {
  for (int k = 0; k < d; ++k) z[k] = (theta[k] - eta[k]) * inv_tau[k];
}

// |g|^2 for a row of standardised noise:
// sum_k (z_k^2 + (z_k^2 - 1)^2) / tau_k^2.
inline double ScoreSquaredNorm(const double* z, const double* inv_tau2, int d) {
  double sum = 0.0;
  for (int k = 0; k < d; ++k) {
    const double z2 = z[k] * z[k];
    sum += (z2 + (z2 - 1.0) * (z2 - 1.0)) * inv_tau2[k];
  }
  return sum;
}

// b-hat = E_w[R |g|^2] / E_w[|g|^2], computed as R_min + E_w[(R - R_min) |g|^2] /
// E_w[|g|^2]: the same value, with less cancellation, and exactly R when all
// returns equal R, so that R - b-hat is exactly zero and the step is too.
double Baseline(const RowMatrix& thetas, const Eigen::VectorXd& returns,
                const std::vector<double>& score_norm2, const std::vector<double>& w) {
  const double r_min = returns.minCoeff();
  double numerator = 0.0, denominator = 0.0;
  for (Eigen::Index n = 0; n < thetas.rows(); ++n) {
    numerator += w[n] * (returns[n] - r_min) * score_norm2[n];
    denominator += w[n] * score_norm2[n];
  }
  return denominator > 0.0 ? r_min + numerator / denominator : 0.0;
}

struct BatchPrecomputation {
  int n = 0, d = 0;
  std::vector<double> w;            // N
  std::vector<double> inv_tau;      // d
  std::vector<double> inv_tau2;     // d
  std::vector<double> score_norm2;  // N: |g_n|^2
};

BatchPrecomputation Precompute(const SearchDistribution& dist, const RowMatrix& thetas,
                               const std::optional<Eigen::VectorXd>& weights) {
  BatchPrecomputation pre;
  pre.n = static_cast<int>(thetas.rows());
  pre.d = dist.dim();
  pre.w.assign(pre.n, 1.0 / pre.n);
  if (weights.has_value()) {
    for (int i = 0; i < pre.n; ++i) pre.w[i] = (*weights)[i];
  }
  pre.inv_tau.resize(pre.d);
  pre.inv_tau2.resize(pre.d);
  for (int k = 0; k < pre.d; ++k) {
    pre.inv_tau[k] = 1.0 / dist.tau[k];
    pre.inv_tau2[k] = pre.inv_tau[k] * pre.inv_tau[k];
  }
  pre.score_norm2.resize(pre.n);
  std::vector<double> z(pre.d);
  for (int i = 0; i < pre.n; ++i) {
    RowNoise(thetas.row(i).data(), dist.eta.data(), pre.inv_tau.data(), pre.d, z.data());
    pre.score_norm2[i] = ScoreSquaredNorm(z.data(), pre.inv_tau2.data(), pre.d);
  }
  return pre;
}

}  // namespace

absl::StatusOr<GradientEstimate> ReferenceEstimateGradient(
    const SearchDistribution& dist, const RowMatrix& thetas, const Eigen::VectorXd& returns,
    const EstimatorOptions& options, const std::optional<Eigen::VectorXd>& weights) {
  if (absl::Status s = ValidateBatch(dist, thetas, returns, weights); !s.ok()) return s;
  if (!std::isfinite(options.lambda) || options.lambda < 0.0) {
    return absl::InvalidArgumentError(
        absl::StrCat("lambda: must be finite and >= 0, got ", options.lambda));
  }
  const BatchPrecomputation pre = Precompute(dist, thetas, weights);
  const int n_samples = pre.n, d = pre.d;
  const double* eta = dist.eta.data();
  const double* inv_tau = pre.inv_tau.data();
  const double* inv_tau2 = pre.inv_tau2.data();

  GradientEstimate out;
  out.baseline =
      options.subtract_baseline ? Baseline(thetas, returns, pre.score_norm2, pre.w) : 0.0;

  // Pass 2: grad J, the V-hat moments and the paper-form moments.
  // Per component i (2d): grad_j_i = E[r g_i], second_i = E[(r g_i)^2],
  // cubic_i = E[r^2 (g_i^3 + 2 g_i h_i)], curvature_i = E[r (g_i^2 + h_i)].
  out.grad_j = Eigen::VectorXd::Zero(2 * d);
  Eigen::VectorXd second = Eigen::VectorXd::Zero(2 * d);
  Eigen::VectorXd cubic, curvature;
  const bool paper_form =
      options.regularize && options.variance_gradient == VarianceGradient::kPaper;
  if (paper_form) {
    cubic = Eigen::VectorXd::Zero(2 * d);
    curvature = Eigen::VectorXd::Zero(2 * d);
  }
  std::vector<double> z(d);
  double* gj_eta = out.grad_j.data();
  double* gj_tau = gj_eta + d;
  double* sq_eta = second.data();
  double* sq_tau = sq_eta + d;
  for (int n = 0; n < n_samples; ++n) {
    RowNoise(thetas.row(n).data(), eta, inv_tau, d, z.data());
    const double r = returns[n] - out.baseline;
    const double wr = pre.w[n] * r;
    const double wr2 = wr * r;
    for (int k = 0; k < d; ++k) {
      const double z2 = z[k] * z[k];
      const double g_eta = z[k] * inv_tau[k];
      const double g_tau = (z2 - 1.0) * inv_tau[k];
      gj_eta[k] += wr * g_eta;
      gj_tau[k] += wr * g_tau;
      sq_eta[k] += wr2 * g_eta * g_eta;
      sq_tau[k] += wr2 * g_tau * g_tau;
    }
    if (paper_form) {
      double* cu_eta = cubic.data();
      double* cu_tau = cu_eta + d;
      double* cv_eta = curvature.data();
      double* cv_tau = cv_eta + d;
      for (int k = 0; k < d; ++k) {
        const double z2 = z[k] * z[k];
        const double g_eta = z[k] * inv_tau[k];
        const double g_tau = (z2 - 1.0) * inv_tau[k];
        const double h_eta = -inv_tau2[k];
        const double h_tau = (1.0 - 3.0 * z2) * inv_tau2[k];
        cu_eta[k] += wr2 * g_eta * (g_eta * g_eta + 2.0 * h_eta);
        cu_tau[k] += wr2 * g_tau * (g_tau * g_tau + 2.0 * h_tau);
        cv_eta[k] += wr * (g_eta * g_eta + h_eta);
        cv_tau[k] += wr * (g_tau * g_tau + h_tau);
      }
    }
  }
  out.v_hat = (second.array() - out.grad_j.array().square()).sum();

  out.grad_v = Eigen::VectorXd::Zero(2 * d);
  if (paper_form) {
    out.grad_v = cubic - 2.0 * out.grad_j.cwiseProduct(curvature);
  } else if (options.regularize) {
    // Pass 3, exact form. Per sample: s = g . J-hat, then per coordinate k with
    // m = d2 log p / d eta_k d tau_k = -2 z / tau^2:
    //   A_eta = g_eta |g|^2 + 2 (g_eta h_eta + g_tau m)
    //   A_tau = g_tau |g|^2 + 2 (g_tau h_tau + g_eta m)
    //   B_eta = g_eta s + (J_eta h_eta + J_tau m)
    //   B_tau = g_tau s + (J_tau h_tau + J_eta m)
    //   grad_v += w r^2 A - 2 w r B.
    double* gv_eta = out.grad_v.data();
    double* gv_tau = gv_eta + d;
    for (int n = 0; n < n_samples; ++n) {
      RowNoise(thetas.row(n).data(), eta, inv_tau, d, z.data());
      const double r = returns[n] - out.baseline;
      const double wr = pre.w[n] * r;
      const double wr2 = wr * r;
      const double norm2 = pre.score_norm2[n];
      double s = 0.0;
      for (int k = 0; k < d; ++k) {
        s += z[k] * inv_tau[k] * gj_eta[k] + (z[k] * z[k] - 1.0) * inv_tau[k] * gj_tau[k];
      }
      for (int k = 0; k < d; ++k) {
        const double z2 = z[k] * z[k];
        const double g_eta = z[k] * inv_tau[k];
        const double g_tau = (z2 - 1.0) * inv_tau[k];
        const double h_eta = -inv_tau2[k];
        const double h_tau = (1.0 - 3.0 * z2) * inv_tau2[k];
        const double m = -2.0 * z[k] * inv_tau2[k];
        const double a_eta = g_eta * norm2 + 2.0 * (g_eta * h_eta + g_tau * m);
        const double a_tau = g_tau * norm2 + 2.0 * (g_tau * h_tau + g_eta * m);
        const double b_eta = g_eta * s + (gj_eta[k] * h_eta + gj_tau[k] * m);
        const double b_tau = g_tau * s + (gj_tau[k] * h_tau + gj_eta[k] * m);
        gv_eta[k] += wr2 * a_eta - 2.0 * wr * b_eta;
        gv_tau[k] += wr2 * a_tau - 2.0 * wr * b_tau;
      }
    }
  }
  out.direction = out.grad_j;
  if (options.regularize) out.direction -= options.lambda * out.grad_v;
  return out;
}

}  // namespace rpgpe
