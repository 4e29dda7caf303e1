#include "common/search_distribution.h"

#include <cmath>
#include <numbers>

#include "absl/strings/str_cat.h"

namespace rpgpe {

absl::Status ValidateDistribution(const SearchDistribution& dist) {
  if (dist.eta.size() != dist.tau.size()) {
    return absl::InvalidArgumentError(absl::StrCat("tau: length must equal eta's (",
                                                   dist.eta.size(), "), got ", dist.tau.size()));
  }
  for (int i = 0; i < dist.dim(); ++i) {
    if (!std::isfinite(dist.eta[i])) {
      return absl::InvalidArgumentError(
          absl::StrCat("eta[", i, "]: must be a finite number, got ", dist.eta[i]));
    }
    if (!std::isfinite(dist.tau[i]) || dist.tau[i] <= 0.0) {
      return absl::InvalidArgumentError(
          absl::StrCat("tau[", i, "]: must be finite and > 0, got ", dist.tau[i]));
    }
  }
  return absl::OkStatus();
}

void SampleNoise(uint64_t seed, int64_t iteration, int64_t index, Sampling sampling,
                 StreamId stream, Eigen::Ref<Eigen::VectorXd> z) {
  const bool mirrored = sampling == Sampling::kSymmetric && (index % 2 == 1);
  const int64_t cell = sampling == Sampling::kSymmetric ? index / 2 : index;
  // z[i] is the (i + 1)-th Normal() of the cell's stream (FillNormals is
  // bit-identical to the scalar loop); an Eigen::Ref<VectorXd> is contiguous.
  FillNormals(seed, static_cast<uint64_t>(iteration), static_cast<uint64_t>(cell), stream, 0,
              z.size(), z.data());
  if (mirrored) z = -z;
}

void SampleTheta(const SearchDistribution& dist, uint64_t seed, int64_t iteration, int64_t index,
                 Sampling sampling, StreamId stream, Eigen::Ref<Eigen::VectorXd> theta) {
  SampleNoise(seed, iteration, index, sampling, stream, theta);
  theta = dist.eta.array() + dist.tau.array() * theta.array();
}

RowMatrix SampleThetas(const SearchDistribution& dist, uint64_t seed, int64_t iteration, int n,
                       Sampling sampling) {
  RowMatrix thetas(n, dist.dim());
  Eigen::VectorXd row(dist.dim());
  for (int i = 0; i < n; ++i) {
    SampleTheta(dist, seed, iteration, i, sampling, StreamId::kParameterNoise, row);
    thetas.row(i) = row.transpose();
  }
  return thetas;
}

double LogDensity(const SearchDistribution& dist, const Eigen::VectorXd& theta) {
  const Eigen::ArrayXd z = (theta - dist.eta).array() / dist.tau.array();
  return -0.5 * z.square().sum() - dist.tau.array().log().sum() -
         0.5 * dist.dim() * std::log(2.0 * std::numbers::pi);
}

Eigen::VectorXd Score(const SearchDistribution& dist, const Eigen::VectorXd& theta) {
  const int d = dist.dim();
  const Eigen::ArrayXd z = (theta - dist.eta).array() / dist.tau.array();
  Eigen::VectorXd score(2 * d);
  score.head(d) = (z / dist.tau.array()).matrix();
  score.tail(d) = ((z.square() - 1.0) / dist.tau.array()).matrix();
  return score;
}

Eigen::VectorXd ScoreSecondDerivative(const SearchDistribution& dist,
                                      const Eigen::VectorXd& theta) {
  const int d = dist.dim();
  const Eigen::ArrayXd z = (theta - dist.eta).array() / dist.tau.array();
  const Eigen::ArrayXd tau2 = dist.tau.array().square();
  Eigen::VectorXd second(2 * d);
  second.head(d) = (-1.0 / tau2).matrix();
  second.tail(d) = ((1.0 - 3.0 * z.square()) / tau2).matrix();
  return second;
}

}  // namespace rpgpe
