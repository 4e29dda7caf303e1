// Deterministic policies a = pi(s; theta) used by PGPE.
//
// kind "linear" (the paper's) computes a = W phi(s), where phi is a
// FeatureMap (optionally with a constant 1 appended as bias) and W is
// action_dim x feature_dim, stored in theta row-major:
// theta[a * feature_dim + f] = W(a, f). d = num_params() = action_dim *
// feature_dim.
//
// kind "mlp" is a multilayer perceptron on the same features:
//   x_0 = phi(s)                                   (n_0 = feature_dim)
//   x_l = tanh(W_l x_{l-1} + b_l), l = 1..L        (n_l = hidden[l - 1])
//   z   = W_{L+1} x_L + b_{L+1}                    (n_{L+1} = action_dim)
//   a   = z, or output_tanh_scale * tanh(z) when output_tanh_scale > 0.
// theta holds the layers in order l = 1..L+1, each as W_l (n_l x n_{l-1},
// row-major: W_l(i, j) at offset + i * n_{l-1} + j) followed by b_l (n_l):
// d = sum_l (n_{l-1} * n_l + n_l). The layers have their own biases, so the
// feature bias stays the environment's default unless set. E.g. hidden
// {1000, 1000} on mountain-car's 12 RBF features: d = 12*1000 + 1000 +
// 1000*1000 + 1000 + 1000*1 + 1 = 1'015'001.
//
// Thread safety: Act is const and safe to call concurrently. The MLP's Act
// works on Eigen::Map views of theta and per-thread scratch buffers that are
// only reallocated when a thread first needs larger ones.
#ifndef RPGPE_COMMON_POLICY_H_
#define RPGPE_COMMON_POLICY_H_

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/environment.h"

namespace rpgpe {

// Largest number of policy parameters d.
inline constexpr int kMaxParameters = 10'000'000;
// Limits of the "mlp" policy: number of hidden layers and width of each.
inline constexpr int kMaxHiddenLayers = 16;
inline constexpr int kMaxHiddenWidth = 65536;

struct PolicySpec {
  // "linear" (the paper's) or "mlp".
  std::string kind = "linear";
  // Feature map: "" (the environment's default), "identity", "rbf"; "auto"
  // only in a job's spec before it is bound (kAutoFeatures).
  std::string features;
  // Append a constant feature 1. Unset: the environment's default.
  std::optional<bool> bias;
  // For "rbf": per state dimension, the grid of kernel centres; the kernels
  // are the Cartesian product. Empty: the environment's default grid, or
  // else a grid over its observation bounds (RbfGridFromBounds).
  std::vector<std::vector<double>> rbf_centers;
  // For "rbf": kernel width (standard deviation), > 0, the same in every
  // dimension; for a grid from the observation bounds, the factor its
  // spacing is multiplied by in each dimension (1: the spacing itself).
  // Not used when rbf_widths is given.
  double rbf_width = 1.0;
  // For "rbf": per state dimension, the kernel's width (each finite and
  // > 0); empty: rbf_width as above.
  std::vector<double> rbf_widths;
  // For "rbf": K >= 1 centres per dimension over the observation bounds
  // (RbfGridFromBounds), instead of the environment's default grid. 0: not
  // asked for (a grid of kDefaultRbfGrid from the bounds only when neither
  // the job nor the environment gives centres). Not with rbf_centers.
  int rbf_grid = 0;
  // For "mlp": the hidden layer widths, input side first; 1 to
  // kMaxHiddenLayers entries, each in [1, kMaxHiddenWidth]. Must be empty for
  // "linear".
  std::vector<int> hidden;
  // For "mlp": 0 (default) for a linear output layer, > 0 for
  // a = output_tanh_scale * tanh(z), which bounds every |a_i| by it. Must be
  // 0 for "linear".
  double output_tanh_scale = 0.0;
};

// A grid of RBF centres over an environment's observation bounds: in
// dimension i, K centres low_i + (high_i - low_i) j / (K - 1), j = 0..K-1
// (for K = 1, the midpoint), and in widths the spacing (high_i - low_i) /
// (K - 1) (for K = 1, half the range; for a dimension with low_i == high_i,
// 1): the kernels' standard deviations, times PolicySpec::rbf_width. At most kMaxRbfGridKernels
// kernels (K^state_dim) and K <= kMaxRbfGridPerDimension.
inline constexpr int kDefaultRbfGrid = 5;
inline constexpr int kMaxRbfGridPerDimension = 4096;
inline constexpr int64_t kMaxRbfGridKernels = 65536;
struct RbfGrid {
  std::vector<std::vector<double>> centers;  // state_dim lists of K
  std::vector<double> widths;                // state_dim
};
// InvalidArgument naming policy.rbf_grid (K outside [1,
// kMaxRbfGridPerDimension], or K^state_dim > kMaxRbfGridKernels) or
// policy.rbf_centers (the environment declares no observation bounds, or
// some are infinite: the message lists those dimensions).
absl::StatusOr<RbfGrid> RbfGridFromBounds(const EnvironmentInfo& env, int per_dimension);

// The grid of a job with running observation normalization (obs_norm
// running), whose policy sees states in standard deviations from the running
// mean: in each of `state_dim` dimensions, K centres evenly over
// [-kNormalizedRbfGridRange, kNormalizedRbfGridRange] and in widths the
// spacing, i.e. RbfGridFromBounds over the bounds +-kNormalizedRbfGridRange.
// The default K is kDefaultNormalizedRbfGrid: centres one standard deviation
// apart, 7^state_dim kernels. Same errors and limits as RbfGridFromBounds.
inline constexpr double kNormalizedRbfGridRange = 3.0;
// PolicySpec::features "auto" (what --preset field asks for): resolved when
// the job is bound to its environment (BindEnvironment), never seen by
// MakePolicy: for kind "linear", "rbf" when the RBF features the job would
// get are valid and have at most kAutoRbfMaxKernels kernels (with obs_norm
// running the normalized grid: 7^3 = 343 for 3 state dimensions, 7^4 = 2,401
// for 4 is over), else "identity"; for "mlp", "identity".
inline constexpr char kAutoFeatures[] = "auto";
inline constexpr int64_t kAutoRbfMaxKernels = 512;
inline constexpr int kDefaultNormalizedRbfGrid = 7;
absl::StatusOr<RbfGrid> NormalizedRbfGrid(int state_dim, int per_dimension);

class FeatureMap {
 public:
  virtual ~FeatureMap() = default;
  virtual int input_dim() const = 0;
  virtual int output_dim() const = 0;
  // REQUIRES: state.size() == input_dim(), out->size() == output_dim().
  virtual void Map(const Eigen::VectorXd& state, Eigen::VectorXd* out) const = 0;
};

class Policy {
 public:
  virtual ~Policy() = default;
  virtual int num_params() const = 0;
  virtual int state_dim() const = 0;
  virtual int action_dim() const = 0;
  // REQUIRES: theta.size() == num_params(), state.size() == state_dim();
  // action->size() == action_dim().
  virtual void Act(const Eigen::VectorXd& theta, const Eigen::VectorXd& state,
                   Eigen::VectorXd* action) const = 0;
};

// Builds the policy of `spec` for the environment described by `env`
// (its dimensions and defaults fill in what the spec leaves open; the
// coordinator sizes policies from the descriptors workers announce, without
// the environment's code), or for the environment `env_name` registered in
// EnvironmentRegistry::Global(). InvalidArgument naming the field on bad input:
// `policy.kind` (accepted: linear, mlp), `policy.features` (accepted:
// identity, rbf), `policy.rbf_centers` (not one non-empty list of finite
// centres per state dimension, or too many kernels), `policy.rbf_width` (not
// finite and > 0), `policy.hidden` (for mlp: not 1 to kMaxHiddenLayers widths
// in [1, kMaxHiddenWidth], or d > kMaxParameters; for linear: not empty),
// `policy.output_tanh_scale` (not finite and >= 0; for linear: not 0), or
// `env.name` for an unknown environment.
absl::StatusOr<std::unique_ptr<Policy>> MakePolicy(const PolicySpec& spec,
                                                   const EnvironmentInfo& env);
absl::StatusOr<std::unique_ptr<Policy>> MakePolicy(const PolicySpec& spec,
                                                   const std::string& env_name);

// num_params() of the policy MakePolicy(spec, env) builds, with the same
// validation, without allocating its buffers.
absl::StatusOr<int> PolicyDimension(const PolicySpec& spec, const EnvironmentInfo& env);

// The feature map phi of the policy MakePolicy builds for the same arguments
// (the input of the MLP's first layer), bias feature included: output_dim()
// is its feature_dim, and
// input_dim() the environment's state dimension. Features:
//   "identity": phi(s) = s.
//   "rbf": one Gaussian kernel exp(-||s - c||^2 / (2 rbf_width^2)) per centre
//          c of the grid rbf_centers[0] x rbf_centers[1] x ..., ordered with
//          the first dimension slowest (for c0 in rbf_centers[0], for c1 in
//          rbf_centers[1], ...); with per-dimension widths w (rbf_widths, or
//          a grid from the bounds), exp(-sum_i ((s_i - c_i) / w_i)^2 / 2).
//          The centres: rbf_centers; else, with rbf_grid K, RbfGridFromBounds
//          (K); else the environment's default grid; else
//          RbfGridFromBounds(kDefaultRbfGrid). (A job with obs_norm running
//          always has rbf_centers: BindEnvironment writes NormalizedRbfGrid
//          into its spec.)
// With bias, a constant 1 is appended last. Same errors as MakePolicy.
absl::StatusOr<std::unique_ptr<FeatureMap>> MakeFeatureMap(const PolicySpec& spec,
                                                           const EnvironmentInfo& env);
absl::StatusOr<std::unique_ptr<FeatureMap>> MakeFeatureMap(const PolicySpec& spec,
                                                           const std::string& env_name);

// `spec` with everything `env` supplies written out (what a job records once
// bound, and what an exported policy carries): features and bias always set;
// for "rbf", the centres of every dimension (rbf_centers) and, where the
// kernels have per-dimension widths (a grid over the bounds), rbf_widths;
// rbf_grid 0. MakePolicy(result, env) is the same policy as MakePolicy(spec,
// env), parameter for parameter and bit for bit, for any env with the same
// dimensions and action space; applying it again changes nothing. Same
// errors as MakePolicy.
absl::StatusOr<PolicySpec> ExplicitPolicySpec(const PolicySpec& spec, const EnvironmentInfo& env);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_POLICY_H_
