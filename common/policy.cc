#include "common/policy.h"

#include <cmath>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "common/environment.h"

namespace rpgpe {
namespace {

// W of a linear policy: action_dim x feature_dim, a view of theta.
using WeightMap =
    Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;

// A feature map that can also apply a linear map to its features without
// materialising them, so that Policy::Act is const (thread safe) and does not
// allocate.
class LinearFeatureMap : public FeatureMap {
 public:
  // *action = w * phi(state). REQUIRES: w.cols() == output_dim(),
  // action->size() == w.rows(), state.size() == input_dim().
  virtual void Apply(const WeightMap& w, const Eigen::VectorXd& state,
                     Eigen::VectorXd* action) const = 0;
};

// phi(s) = s, then 1 with bias.
class IdentityFeatures : public LinearFeatureMap {
 public:
  IdentityFeatures(int input_dim, bool bias) : input_dim_(input_dim), bias_(bias) {}

  int input_dim() const override { return input_dim_; }
  int output_dim() const override { return input_dim_ + (bias_ ? 1 : 0); }

  void Map(const Eigen::VectorXd& state, Eigen::VectorXd* out) const override {
    out->head(input_dim_) = state;
    if (bias_) (*out)[input_dim_] = 1.0;
  }

  void Apply(const WeightMap& w, const Eigen::VectorXd& state,
             Eigen::VectorXd* action) const override {
    action->noalias() = w.leftCols(input_dim_) * state;
    if (bias_) *action += w.col(input_dim_);
  }

 private:
  const int input_dim_;
  const bool bias_;
};

// Gaussian kernels on a grid of centres, then 1 with bias.
class RbfFeatures : public LinearFeatureMap {
 public:
  // centres: K x input_dim, row k = centre of kernel k.
  RbfFeatures(Eigen::MatrixXd centres, double width, bool bias)
      : centres_(std::move(centres)), inv_two_width_sq_(1.0 / (2.0 * width * width)), bias_(bias) {}

  int input_dim() const override { return static_cast<int>(centres_.cols()); }
  int output_dim() const override { return num_kernels() + (bias_ ? 1 : 0); }

  void Map(const Eigen::VectorXd& state, Eigen::VectorXd* out) const override {
    for (int k = 0; k < num_kernels(); ++k) (*out)[k] = Kernel(k, state);
    if (bias_) (*out)[num_kernels()] = 1.0;
  }

  void Apply(const WeightMap& w, const Eigen::VectorXd& state,
             Eigen::VectorXd* action) const override {
    action->setZero();
    for (int k = 0; k < num_kernels(); ++k) action->noalias() += Kernel(k, state) * w.col(k);
    if (bias_) *action += w.col(num_kernels());
  }

 private:
  int num_kernels() const { return static_cast<int>(centres_.rows()); }

  double Kernel(int k, const Eigen::VectorXd& state) const {
    return std::exp(-(centres_.row(k).transpose() - state).squaredNorm() * inv_two_width_sq_);
  }

  const Eigen::MatrixXd centres_;
  const double inv_two_width_sq_;
  const bool bias_;
};

// a = W phi(s), theta = W row-major.
class LinearPolicy : public Policy {
 public:
  LinearPolicy(std::unique_ptr<LinearFeatureMap> features, int action_dim)
      : features_(std::move(features)), action_dim_(action_dim) {}

  int num_params() const override { return action_dim_ * features_->output_dim(); }
  int state_dim() const override { return features_->input_dim(); }
  int action_dim() const override { return action_dim_; }

  void Act(const Eigen::VectorXd& theta, const Eigen::VectorXd& state,
           Eigen::VectorXd* action) const override {
    const WeightMap w(theta.data(), action_dim_, features_->output_dim());
    features_->Apply(w, state, action);
  }

 private:
  const std::unique_ptr<LinearFeatureMap> features_;
  const int action_dim_;
};

// The Cartesian product of the per-dimension grids, first dimension slowest:
// K x n with K = prod_i grids[i].size(). Validates the grids against
// `state_dim` and the kMaxParameters limit on K.
absl::StatusOr<Eigen::MatrixXd> CentreGrid(const std::vector<std::vector<double>>& grids,
                                           int state_dim) {
  if (static_cast<int64_t>(grids.size()) != state_dim) {
    return absl::InvalidArgumentError(
        absl::StrCat("policy.rbf_centers: need one list of centres per state dimension (",
                     state_dim, "), got ", grids.size()));
  }
  int64_t kernels = 1;
  for (int i = 0; i < state_dim; ++i) {
    if (grids[i].empty()) {
      return absl::InvalidArgumentError(
          absl::StrCat("policy.rbf_centers[", i, "]: must not be empty"));
    }
    for (size_t j = 0; j < grids[i].size(); ++j) {
      if (!std::isfinite(grids[i][j])) {
        return absl::InvalidArgumentError(absl::StrCat(
            "policy.rbf_centers[", i, "][", j, "]: must be a finite number, got ", grids[i][j]));
      }
    }
    kernels *= static_cast<int64_t>(grids[i].size());
    if (kernels > kMaxParameters) {
      return absl::InvalidArgumentError(absl::StrCat(
          "policy.rbf_centers: the grid must have at most ", kMaxParameters, " kernels"));
    }
  }
  Eigen::MatrixXd centres(kernels, state_dim);
  // Row k's multi-index, last dimension fastest (an odometer).
  std::vector<size_t> digit(state_dim, 0);
  for (int64_t k = 0; k < kernels; ++k) {
    for (int i = 0; i < state_dim; ++i) centres(k, i) = grids[i][digit[i]];
    for (int i = state_dim - 1; i >= 0; --i) {
      if (++digit[i] < grids[i].size()) break;
      digit[i] = 0;
    }
  }
  return centres;
}

// The validated features of the linear policy of `spec` for `env`.
absl::StatusOr<std::unique_ptr<LinearFeatureMap>> MakeLinearFeatures(const PolicySpec& spec,
                                                                     const EnvironmentInfo& env) {
  if (spec.kind != "linear") {
    return absl::InvalidArgumentError(
        absl::StrCat("policy.kind: unknown '", spec.kind, "'; accepted: linear"));
  }
  const std::string& name = spec.features.empty() ? env.defaults.features : spec.features;
  const bool bias = spec.bias.value_or(env.defaults.bias);
  std::unique_ptr<LinearFeatureMap> features;
  if (name == "identity") {
    features = std::make_unique<IdentityFeatures>(env.state_dim, bias);
  } else if (name == "rbf") {
    if (!std::isfinite(spec.rbf_width) || spec.rbf_width <= 0.0) {
      return absl::InvalidArgumentError(
          absl::StrCat("policy.rbf_width: must be finite and > 0, got ", spec.rbf_width));
    }
    absl::StatusOr<Eigen::MatrixXd> centres =
        CentreGrid(spec.rbf_centers.empty() ? env.defaults.default_rbf_centers : spec.rbf_centers,
                   env.state_dim);
    if (!centres.ok()) return centres.status();
    features = std::make_unique<RbfFeatures>(*std::move(centres), spec.rbf_width, bias);
  } else {
    return absl::InvalidArgumentError(
        absl::StrCat("policy.features: unknown '", name, "'; accepted: identity, rbf"));
  }
  if (static_cast<int64_t>(env.action_dim) * features->output_dim() > kMaxParameters) {
    return absl::InvalidArgumentError(
        absl::StrCat("policy: action_dim x feature_dim must be at most ", kMaxParameters, ", got ",
                     env.action_dim, " x ", features->output_dim()));
  }
  return features;
}

}  // namespace

absl::StatusOr<std::unique_ptr<FeatureMap>> MakeFeatureMap(const PolicySpec& spec,
                                                           const std::string& env_name) {
  absl::StatusOr<EnvironmentInfo> env = EnvironmentRegistry::Global().Info(env_name);
  if (!env.ok()) return env.status();
  absl::StatusOr<std::unique_ptr<LinearFeatureMap>> features = MakeLinearFeatures(spec, *env);
  if (!features.ok()) return features.status();
  return std::unique_ptr<FeatureMap>(*std::move(features));
}

absl::StatusOr<std::unique_ptr<Policy>> MakePolicy(const PolicySpec& spec,
                                                   const std::string& env_name) {
  absl::StatusOr<EnvironmentInfo> env = EnvironmentRegistry::Global().Info(env_name);
  if (!env.ok()) return env.status();
  absl::StatusOr<std::unique_ptr<LinearFeatureMap>> features = MakeLinearFeatures(spec, *env);
  if (!features.ok()) return features.status();
  return std::make_unique<LinearPolicy>(*std::move(features), env->action_dim);
}

}  // namespace rpgpe
