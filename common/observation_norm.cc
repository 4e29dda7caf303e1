#include "common/observation_norm.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "common/text.h"

namespace rpgpe {

std::string ObsNormName(ObsNorm kind) { return kind == ObsNorm::kRunning ? "running" : "none"; }

absl::StatusOr<ObsNorm> ParseObsNorm(absl::string_view text) {
  if (text == "none") return ObsNorm::kNone;
  if (text == "running") return ObsNorm::kRunning;
  return absl::InvalidArgumentError(
      absl::StrCat("obs_norm: unknown ", QuoteForMessage(text), "; accepted: none, running"));
}

std::string ObservationOverflowMessage(absl::string_view env_name, int step) {
  return absl::StrCat("environment '", env_name,
                      "' produced a state too large to normalize at step ", step,
                      " (its sums of squares overflow; obs_norm running)");
}

bool ObservationSums::Add(const Eigen::VectorXd& state) {
  if (sum.size() == 0) {
    sum = Eigen::VectorXd::Zero(state.size());
    sum_squares = Eigen::VectorXd::Zero(state.size());
  }
  ++count;
  bool finite = true;
  for (Eigen::Index i = 0; i < state.size(); ++i) {
    sum[i] += state[i];
    sum_squares[i] += state[i] * state[i];
    finite &= std::isfinite(sum[i]) && std::isfinite(sum_squares[i]);
  }
  return finite;
}

void ObservationSums::Merge(const ObservationSums& other) {
  if (other.sum.size() == 0) {
    count += other.count;
    return;
  }
  if (sum.size() == 0) {
    sum = Eigen::VectorXd::Zero(other.sum.size());
    sum_squares = Eigen::VectorXd::Zero(other.sum.size());
  }
  count += other.count;
  for (Eigen::Index i = 0; i < other.sum.size(); ++i) {
    sum[i] += other.sum[i];
    sum_squares[i] += other.sum_squares[i];
  }
}

bool ObservationSums::SameAs(const ObservationSums& other) const {
  if (count != other.count || sum.size() != other.sum.size() ||
      sum_squares.size() != other.sum_squares.size()) {
    return false;
  }
  const auto same = [](const Eigen::VectorXd& a, const Eigen::VectorXd& b) {
    for (Eigen::Index i = 0; i < a.size(); ++i) {
      if (std::bit_cast<uint64_t>(a[i]) != std::bit_cast<uint64_t>(b[i])) return false;
    }
    return true;
  };
  return same(sum, other.sum) && same(sum_squares, other.sum_squares);
}

ObservationNormalizer ObservationNormalizer::Identity(int dim) {
  ObservationNormalizer n;
  n.mean_ = Eigen::VectorXd::Zero(dim);
  n.std_ = Eigen::VectorXd::Ones(dim);
  return n;
}

ObservationNormalizer ObservationNormalizer::FromSums(const ObservationSums& totals, int dim) {
  if (totals.count == 0 || totals.dim() != dim) return Identity(dim);
  ObservationNormalizer n;
  n.mean_.resize(dim);
  n.std_.resize(dim);
  const double count = static_cast<double>(totals.count);
  for (int i = 0; i < dim; ++i) {
    const double mean = totals.sum[i] / count;
    const double variance = std::max(totals.sum_squares[i] / count - mean * mean, 0.0);
    n.mean_[i] = mean;
    n.std_[i] = std::max(std::sqrt(variance), kObservationStdFloor);
  }
  return n;
}

absl::StatusOr<ObservationNormalizer> ObservationNormalizer::FromMoments(Eigen::VectorXd mean,
                                                                         Eigen::VectorXd std) {
  if (mean.size() != std.size()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "obs_std: must have as many entries as obs_mean (", mean.size(), "), got ", std.size()));
  }
  for (Eigen::Index i = 0; i < mean.size(); ++i) {
    if (!std::isfinite(mean[i])) {
      return absl::InvalidArgumentError(
          absl::StrCat("obs_mean[", i, "]: must be a finite number, got ", mean[i]));
    }
    if (!std::isfinite(std[i]) || !(std[i] > 0.0)) {
      return absl::InvalidArgumentError(
          absl::StrCat("obs_std[", i, "]: must be finite and > 0, got ", std[i]));
    }
  }
  ObservationNormalizer n;
  n.mean_ = std::move(mean);
  n.std_ = std::move(std);
  return n;
}

void ObservationNormalizer::Apply(const Eigen::VectorXd& state, Eigen::VectorXd* out) const {
  for (Eigen::Index i = 0; i < state.size(); ++i) {
    (*out)[i] = std::clamp((state[i] - mean_[i]) / std_[i], -kObservationClip, kObservationClip);
  }
}

}  // namespace rpgpe
