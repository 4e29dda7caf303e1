// The materialized estimator rpgpe used before the streaming engine
// (common/estimator.cc, as of issue 13): it reads z = (theta - eta) / tau
// from an N x d matrix and sums every per-sample quantity in column order.
// Kept, unchanged, as the reference the streaming engine is compared with
// (tests/estimator_streaming_test.cc): same mathematics, another summation
// order.
#ifndef RPGPE_TESTS_SUPPORT_REFERENCE_ESTIMATOR_H_
#define RPGPE_TESTS_SUPPORT_REFERENCE_ESTIMATOR_H_

#include <optional>

#include "absl/status/statusor.h"
#include "common/estimator.h"

namespace rpgpe {

absl::StatusOr<GradientEstimate> ReferenceEstimateGradient(
    const SearchDistribution& dist, const RowMatrix& thetas, const Eigen::VectorXd& returns,
    const EstimatorOptions& options, const std::optional<Eigen::VectorXd>& weights = std::nullopt);

}  // namespace rpgpe

#endif  // RPGPE_TESTS_SUPPORT_REFERENCE_ESTIMATOR_H_
