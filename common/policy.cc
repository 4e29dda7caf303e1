#include "common/policy.h"

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/environment.h"
#include "common/text.h"

namespace rpgpe {
namespace {

// A weight matrix (rows x cols, row-major) viewed in theta.
using WeightMap =
    Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;
// A bias vector viewed in theta.
using BiasMap = Eigen::Map<const Eigen::VectorXd>;

// A feature map that can also apply a linear map to its features without
// materialising them, so that Policy::Act is const (thread safe) and does not
// allocate, and can write its features into a segment of a larger buffer.
class LinearFeatureMap : public FeatureMap {
 public:
  // *action = w * phi(state). REQUIRES: w.cols() == output_dim(),
  // action->size() == w.rows(), state.size() == input_dim().
  virtual void Apply(const WeightMap& w, const Eigen::VectorXd& state,
                     Eigen::VectorXd* action) const = 0;

  // out = phi(state). REQUIRES: out.size() == output_dim(), state.size() ==
  // input_dim().
  virtual void MapTo(const Eigen::VectorXd& state, Eigen::Ref<Eigen::VectorXd> out) const = 0;

  void Map(const Eigen::VectorXd& state, Eigen::VectorXd* out) const final { MapTo(state, *out); }
};

// phi(s) = s, then 1 with bias.
class IdentityFeatures : public LinearFeatureMap {
 public:
  IdentityFeatures(int input_dim, bool bias) : input_dim_(input_dim), bias_(bias) {}

  int input_dim() const override { return input_dim_; }
  int output_dim() const override { return input_dim_ + (bias_ ? 1 : 0); }

  void MapTo(const Eigen::VectorXd& state, Eigen::Ref<Eigen::VectorXd> out) const override {
    out.head(input_dim_) = state;
    if (bias_) out[input_dim_] = 1.0;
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
  // centres: K x input_dim, row k = centre of kernel k; one width for every
  // dimension.
  RbfFeatures(Eigen::MatrixXd centres, double width, bool bias)
      : centres_(std::move(centres)), inv_two_width_sq_(1.0 / (2.0 * width * width)), bias_(bias) {}
  // As above with one width per dimension (widths.size() == input_dim).
  RbfFeatures(Eigen::MatrixXd centres, const std::vector<double>& widths, bool bias)
      : centres_(std::move(centres)), inv_two_width_sq_(0.0), bias_(bias) {
    inv_widths_.resize(static_cast<Eigen::Index>(widths.size()));
    for (size_t i = 0; i < widths.size(); ++i) inv_widths_[i] = 1.0 / widths[i];
  }

  int input_dim() const override { return static_cast<int>(centres_.cols()); }
  int output_dim() const override { return num_kernels() + (bias_ ? 1 : 0); }

  void MapTo(const Eigen::VectorXd& state, Eigen::Ref<Eigen::VectorXd> out) const override {
    for (int k = 0; k < num_kernels(); ++k) out[k] = Kernel(k, state);
    if (bias_) out[num_kernels()] = 1.0;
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
    if (inv_widths_.size() == 0) {
      return std::exp(-(centres_.row(k).transpose() - state).squaredNorm() * inv_two_width_sq_);
    }
    double sum = 0.0;  // sum_i ((c_i - s_i) / w_i)^2, i in order
    for (Eigen::Index i = 0; i < state.size(); ++i) {
      const double z = (centres_(k, i) - state[i]) * inv_widths_[i];
      sum += z * z;
    }
    return std::exp(-0.5 * sum);
  }

  const Eigen::MatrixXd centres_;
  const double inv_two_width_sq_;  // for one width (inv_widths_ empty)
  Eigen::VectorXd inv_widths_;     // 1 / w_i, for per-dimension widths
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

// Per-thread buffers for the MLP's activations. They only grow, so after a
// thread's first call with a given network no call allocates.
struct MlpScratch {
  Eigen::VectorXd x;
  Eigen::VectorXd y;
};

MlpScratch& ThreadScratch(Eigen::Index size) {
  thread_local MlpScratch scratch;
  if (scratch.x.size() < size) {
    scratch.x.resize(size);
    scratch.y.resize(size);
  }
  return scratch;
}

// The multilayer perceptron of policy.h: tanh hidden layers, a linear (or
// scaled-tanh) output layer, each layer's W (row-major) then b in theta.
class MlpPolicy : public Policy {
 public:
  // widths: n_1, ..., n_L (the hidden layers) then n_{L+1} = action_dim.
  // REQUIRES: the dimension of policy.h fits in an int.
  MlpPolicy(std::unique_ptr<LinearFeatureMap> features, std::vector<int> widths,
            double output_tanh_scale)
      : features_(std::move(features)),
        widths_(std::move(widths)),
        output_tanh_scale_(output_tanh_scale) {
    int in = features_->output_dim();
    max_activation_ = in;
    for (size_t l = 0; l < widths_.size(); ++l) {
      num_params_ += in * widths_[l] + widths_[l];
      in = widths_[l];
      if (l + 1 < widths_.size()) max_activation_ = std::max(max_activation_, in);
    }
  }

  int num_params() const override { return num_params_; }
  int state_dim() const override { return features_->input_dim(); }
  int action_dim() const override { return widths_.back(); }

  void Act(const Eigen::VectorXd& theta, const Eigen::VectorXd& state,
           Eigen::VectorXd* action) const override {
    MlpScratch& scratch = ThreadScratch(max_activation_);
    Eigen::VectorXd* x = &scratch.x;  // the layer's input x_{l-1}
    Eigen::VectorXd* y = &scratch.y;  // its output x_l
    int in = features_->output_dim();
    features_->MapTo(state, x->head(in));
    const double* p = theta.data();
    const int hidden_layers = static_cast<int>(widths_.size()) - 1;
    for (int l = 0; l < hidden_layers; ++l) {
      const int out = widths_[l];
      const WeightMap w(p, out, in);
      const BiasMap b(p + static_cast<std::ptrdiff_t>(out) * in, out);
      p += static_cast<std::ptrdiff_t>(out) * in + out;
      auto z = y->head(out);
      z.noalias() = w * x->head(in);
      z = (z + b).array().tanh().matrix();
      std::swap(x, y);
      in = out;
    }
    const int out = widths_.back();
    const WeightMap w(p, out, in);
    const BiasMap b(p + static_cast<std::ptrdiff_t>(out) * in, out);
    action->noalias() = w * x->head(in);
    *action += b;
    if (output_tanh_scale_ > 0.0) {
      *action = (output_tanh_scale_ * action->array().tanh()).matrix();
    }
  }

 private:
  const std::unique_ptr<LinearFeatureMap> features_;
  const std::vector<int> widths_;
  const double output_tanh_scale_;
  int num_params_ = 0;
  int max_activation_ = 0;  // max(n_0, ..., n_L): the scratch size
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

// The centres and widths of an "rbf" feature map (policy.h's order of
// precedence): rbf_centers; else, with rbf_grid K, a grid over the bounds;
// else the environment's default grid; else a grid of kDefaultRbfGrid over
// the bounds. widths empty: the one rbf_width. The centres and widths are
// not yet validated against the state dimension.
absl::StatusOr<RbfGrid> ResolveRbfGrid(const PolicySpec& spec, const EnvironmentInfo& env) {
  if (!std::isfinite(spec.rbf_width) || spec.rbf_width <= 0.0) {
    return absl::InvalidArgumentError(
        absl::StrCat("policy.rbf_width: must be finite and > 0, got ", spec.rbf_width));
  }
  if (spec.rbf_grid != 0 && !spec.rbf_centers.empty()) {
    return absl::InvalidArgumentError(
        "policy.rbf_grid: give rbf_grid (a grid over the observation bounds) or rbf_centers, "
        "not both");
  }
  RbfGrid resolved{spec.rbf_centers, spec.rbf_widths};
  if (resolved.centers.empty() &&
      (spec.rbf_grid != 0 || env.defaults.default_rbf_centers.empty())) {
    absl::StatusOr<RbfGrid> grid =
        RbfGridFromBounds(env, spec.rbf_grid != 0 ? spec.rbf_grid : kDefaultRbfGrid);
    if (!grid.ok()) return grid.status();
    resolved.centers = std::move(grid->centers);
    if (resolved.widths.empty()) {
      // rbf_width scales the spacing (1, the default: the spacing itself).
      resolved.widths = std::move(grid->widths);
      for (double& w : resolved.widths) w *= spec.rbf_width;
    }
  } else if (resolved.centers.empty()) {
    resolved.centers = env.defaults.default_rbf_centers;
  }
  return resolved;
}

// The validated feature map of `spec` for `env` (the kind is not checked).
absl::StatusOr<std::unique_ptr<LinearFeatureMap>> MakeFeatures(const PolicySpec& spec,
                                                               const EnvironmentInfo& env) {
  const std::string& name = spec.features.empty() ? env.defaults.features : spec.features;
  const bool bias = spec.bias.value_or(env.defaults.bias);
  if (name == "identity") return std::make_unique<IdentityFeatures>(env.state_dim, bias);
  if (name == "rbf") {
    absl::StatusOr<RbfGrid> grid = ResolveRbfGrid(spec, env);
    if (!grid.ok()) return grid.status();
    const std::vector<std::vector<double>>& grids = grid->centers;
    const std::vector<double>& widths = grid->widths;
    absl::StatusOr<Eigen::MatrixXd> centres = CentreGrid(grids, env.state_dim);
    if (!centres.ok()) return centres.status();
    if (widths.empty()) {
      return std::make_unique<RbfFeatures>(*std::move(centres), spec.rbf_width, bias);
    }
    if (static_cast<int64_t>(widths.size()) != env.state_dim) {
      return absl::InvalidArgumentError(
          absl::StrCat("policy.rbf_widths: need one width per state dimension (", env.state_dim,
                       "), got ", widths.size()));
    }
    for (size_t i = 0; i < widths.size(); ++i) {
      if (!std::isfinite(widths[i]) || widths[i] <= 0.0) {
        return absl::InvalidArgumentError(
            absl::StrCat("policy.rbf_widths[", i, "]: must be finite and > 0, got ", widths[i]));
      }
    }
    return std::make_unique<RbfFeatures>(*std::move(centres), widths, bias);
  }
  return absl::InvalidArgumentError(absl::StrCat("policy.features: unknown ", QuoteForMessage(name),
                                                 "; accepted: identity, rbf"));
}

// A validated spec: its features and, for "mlp", the layer widths n_1, ...,
// n_{L+1} (empty for "linear").
struct PolicyParts {
  std::unique_ptr<LinearFeatureMap> features;
  int action_dim = 0;
  std::vector<int> mlp_widths;
};

// Checks the kind-specific fields of `spec` that do not need the features.
absl::Status ValidateKind(const PolicySpec& spec) {
  if (spec.kind == "linear") {
    if (!spec.hidden.empty()) {
      return absl::InvalidArgumentError(
          absl::StrCat("policy.hidden: only for policy.kind 'mlp', got ", spec.hidden.size(),
                       " widths with kind 'linear'"));
    }
    if (spec.output_tanh_scale != 0.0) {
      return absl::InvalidArgumentError(
          absl::StrCat("policy.output_tanh_scale: only for policy.kind 'mlp', got ",
                       spec.output_tanh_scale, " with kind 'linear'"));
    }
    return absl::OkStatus();
  }
  if (spec.kind == "mlp") {
    if (spec.hidden.empty() || spec.hidden.size() > kMaxHiddenLayers) {
      return absl::InvalidArgumentError(absl::StrCat("policy.hidden: policy.kind 'mlp' needs 1 to ",
                                                     kMaxHiddenLayers, " layer widths, got ",
                                                     spec.hidden.size()));
    }
    for (size_t l = 0; l < spec.hidden.size(); ++l) {
      if (spec.hidden[l] < 1 || spec.hidden[l] > kMaxHiddenWidth) {
        return absl::InvalidArgumentError(absl::StrCat("policy.hidden[", l, "]: must be in [1, ",
                                                       kMaxHiddenWidth, "], got ", spec.hidden[l]));
      }
    }
    if (!std::isfinite(spec.output_tanh_scale) || spec.output_tanh_scale < 0.0) {
      return absl::InvalidArgumentError(
          absl::StrCat("policy.output_tanh_scale: must be finite and >= 0 (0: linear output), got ",
                       spec.output_tanh_scale));
    }
    return absl::OkStatus();
  }
  return absl::InvalidArgumentError(
      absl::StrCat("policy.kind: unknown ", QuoteForMessage(spec.kind), "; accepted: linear, mlp"));
}

absl::StatusOr<PolicyParts> MakePolicyParts(const PolicySpec& spec, const EnvironmentInfo* env) {
  if (absl::Status s = ValidateKind(spec); !s.ok()) return s;
  absl::StatusOr<std::unique_ptr<LinearFeatureMap>> features = MakeFeatures(spec, *env);
  if (!features.ok()) return features.status();
  PolicyParts parts;
  parts.features = *std::move(features);
  // The policy's outputs: n for Discrete(n), action_dim otherwise.
  parts.action_dim = env->policy_outputs();
  const int feature_dim = parts.features->output_dim();
  if (spec.kind == "linear") {
    if (static_cast<int64_t>(parts.action_dim) * feature_dim > kMaxParameters) {
      return absl::InvalidArgumentError(
          absl::StrCat("policy: outputs x feature_dim must be at most ", kMaxParameters, ", got ",
                       parts.action_dim, " x ", feature_dim));
    }
    return parts;
  }
  parts.mlp_widths = spec.hidden;
  parts.mlp_widths.push_back(parts.action_dim);
  // Widths are <= 65536 and there are <= 17 layers, so no int64 overflow.
  int64_t d = 0;
  int64_t in = feature_dim;
  for (int out : parts.mlp_widths) {
    d += in * out + out;
    in = out;
  }
  if (d > kMaxParameters) {
    return absl::InvalidArgumentError(
        absl::StrCat("policy.hidden: the MLP must have at most ", kMaxParameters,
                     " parameters, got ", d, " (feature_dim ", feature_dim, ", hidden ",
                     absl::StrJoin(spec.hidden, ","), ", outputs ", parts.action_dim, ")"));
  }
  return parts;
}

}  // namespace

absl::StatusOr<RbfGrid> RbfGridFromBounds(const EnvironmentInfo& env, int per_dimension) {
  if (per_dimension < 1 || per_dimension > kMaxRbfGridPerDimension) {
    return absl::InvalidArgumentError(absl::StrCat("policy.rbf_grid: must be in [1, ",
                                                   kMaxRbfGridPerDimension,
                                                   "] centres per "
                                                   "dimension, got ",
                                                   per_dimension));
  }
  if (env.observation_low.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("policy.rbf_centers: environment ", QuoteForMessage(env.name),
                     " declares no observation bounds to lay an RBF grid over; give the centres "
                     "(rbf_centers, --rbf-centers)"));
  }
  std::vector<std::string> unbounded;
  for (int i = 0; i < env.state_dim; ++i) {
    if (!std::isfinite(env.observation_low[i]) || !std::isfinite(env.observation_high[i])) {
      unbounded.push_back(absl::StrCat(i));
    }
  }
  if (!unbounded.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "policy.rbf_centers: the observation bounds of environment ", QuoteForMessage(env.name),
        " are infinite in state dimension", unbounded.size() > 1 ? "s " : " ",
        absl::StrJoin(unbounded, ", "),
        ", so no RBF grid covers them; give the centres (rbf_centers, --rbf-centers)"));
  }
  int64_t kernels = 1;
  for (int i = 0; i < env.state_dim; ++i) {
    kernels *= per_dimension;
    if (kernels > kMaxRbfGridKernels) {
      return absl::InvalidArgumentError(
          absl::StrCat("policy.rbf_grid: ", per_dimension, " centres in each of ", env.state_dim,
                       " dimensions is more than ", kMaxRbfGridKernels,
                       " kernels; give a smaller rbf_grid or "
                       "the centres (rbf_centers)"));
    }
  }
  RbfGrid grid;
  for (int i = 0; i < env.state_dim; ++i) {
    const double low = env.observation_low[i], high = env.observation_high[i];
    std::vector<double> centres(per_dimension);
    double width;
    if (per_dimension == 1) {
      centres[0] = low + 0.5 * (high - low);
      width = 0.5 * (high - low);
    } else {
      const double spacing = (high - low) / (per_dimension - 1);
      for (int j = 0; j < per_dimension; ++j) {
        centres[j] = low + (high - low) * j / (per_dimension - 1);
      }
      width = spacing;
    }
    if (!(width > 0.0)) width = 1.0;  // a degenerate dimension (low == high)
    grid.centers.push_back(std::move(centres));
    grid.widths.push_back(width);
  }
  return grid;
}

absl::StatusOr<RbfGrid> NormalizedRbfGrid(int state_dim, int per_dimension) {
  EnvironmentInfo normalized;
  normalized.name = "(normalized states)";
  normalized.state_dim = state_dim;
  normalized.observation_low.assign(state_dim, -kNormalizedRbfGridRange);
  normalized.observation_high.assign(state_dim, kNormalizedRbfGridRange);
  return RbfGridFromBounds(normalized, per_dimension);
}

absl::StatusOr<std::unique_ptr<FeatureMap>> MakeFeatureMap(const PolicySpec& spec,
                                                           const EnvironmentInfo& env) {
  absl::StatusOr<PolicyParts> parts = MakePolicyParts(spec, &env);
  if (!parts.ok()) return parts.status();
  return std::unique_ptr<FeatureMap>(std::move(parts->features));
}

absl::StatusOr<std::unique_ptr<FeatureMap>> MakeFeatureMap(const PolicySpec& spec,
                                                           const std::string& env_name) {
  absl::StatusOr<EnvironmentInfo> env = EnvironmentRegistry::Global().Info(env_name);
  if (!env.ok()) return env.status();
  return MakeFeatureMap(spec, *env);
}

absl::StatusOr<int> PolicyDimension(const PolicySpec& spec, const EnvironmentInfo& env) {
  absl::StatusOr<PolicyParts> parts = MakePolicyParts(spec, &env);
  if (!parts.ok()) return parts.status();
  const int feature_dim = parts->features->output_dim();
  if (parts->mlp_widths.empty()) return parts->action_dim * feature_dim;
  int64_t d = 0;
  int64_t in = feature_dim;
  for (int out : parts->mlp_widths) {
    d += in * out + out;
    in = out;
  }
  return static_cast<int>(d);  // MakePolicyParts checked d <= kMaxParameters
}

absl::StatusOr<std::unique_ptr<Policy>> MakePolicy(const PolicySpec& spec,
                                                   const std::string& env_name) {
  absl::StatusOr<EnvironmentInfo> env = EnvironmentRegistry::Global().Info(env_name);
  if (!env.ok()) return env.status();
  return MakePolicy(spec, *env);
}

absl::StatusOr<std::unique_ptr<Policy>> MakePolicy(const PolicySpec& spec,
                                                   const EnvironmentInfo& env) {
  absl::StatusOr<PolicyParts> parts = MakePolicyParts(spec, &env);
  if (!parts.ok()) return parts.status();
  if (parts->mlp_widths.empty()) {
    return std::make_unique<LinearPolicy>(std::move(parts->features), parts->action_dim);
  }
  return std::make_unique<MlpPolicy>(std::move(parts->features), std::move(parts->mlp_widths),
                                     spec.output_tanh_scale);
}

absl::StatusOr<PolicySpec> ExplicitPolicySpec(const PolicySpec& spec, const EnvironmentInfo& env) {
  // Validates everything first: what is written out is a policy MakePolicy builds.
  if (absl::StatusOr<int> d = PolicyDimension(spec, env); !d.ok()) return d.status();
  PolicySpec explicit_spec = spec;
  explicit_spec.features = spec.features.empty() ? env.defaults.features : spec.features;
  explicit_spec.bias = spec.bias.value_or(env.defaults.bias);
  if (explicit_spec.features == "rbf") {
    absl::StatusOr<RbfGrid> grid = ResolveRbfGrid(spec, env);
    if (!grid.ok()) return grid.status();
    explicit_spec.rbf_centers = std::move(grid->centers);
    explicit_spec.rbf_widths = std::move(grid->widths);
    explicit_spec.rbf_grid = 0;
  }
  return explicit_spec;
}

}  // namespace rpgpe
