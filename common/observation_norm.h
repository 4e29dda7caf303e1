// Deterministic running observation normalization (JobSpec's obs_norm
// "running"; docs/observation-normalization.md): the policy sees each state
// as (s - mean) / std, with mean and std from the training rollouts of the
// earlier iterations only, frozen for the whole of an iteration.
//
// The update, exactly:
//   counted    every state a training episode's policy acts on: the initial
//              state and the state after each step that does not end the
//              episode (what Policy::Act receives), as the environment
//              returned it. Test episodes count nothing.
//   per sample c (the states counted) and, per state dimension i,
//              S_i = sum_t s_t,i and Q_i = sum_t s_t,i^2, each a plain
//              left-to-right double sum in step order (ObservationSums::Add).
//   per batch  after iteration k's training batch, the running totals
//              (C, S, Q) += the samples' sums in sample-index order, n = 0
//              .. N-1 (ObservationSums::Merge, element by element), whatever
//              workers or chunks computed them.
//   frozen     iteration k's normalizer comes from the totals of iterations
//              0 .. k-1: mean_i = S_i / C, var_i = max(Q_i / C - mean_i^2, 0),
//              std_i = max(sqrt(var_i), kObservationStdFloor); with C = 0
//              (iteration 0) mean 0 and std 1. The policy's input is
//              clip((s_i - mean_i) / std_i, -kObservationClip,
//              kObservationClip).
// Every step is a correctly rounded IEEE operation in a fixed order, so a
// history is the same for any number of workers and threads.
#ifndef RPGPE_COMMON_OBSERVATION_NORM_H_
#define RPGPE_COMMON_OBSERVATION_NORM_H_

#include <Eigen/Core>
#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace rpgpe {

enum class ObsNorm { kNone = 0, kRunning = 1 };
// "none", "running".
std::string ObsNormName(ObsNorm kind);
// InvalidArgument naming obs_norm and the accepted names otherwise.
absl::StatusOr<ObsNorm> ParseObsNorm(absl::string_view text);

inline constexpr double kObservationStdFloor = 1e-6;
inline constexpr double kObservationClip = 10.0;

// Counts and sums of states (one sample's, or a running total). Empty
// (dim() == 0, count 0) until the first Add or Merge of a non-empty one.
struct ObservationSums {
  int64_t count = 0;
  Eigen::VectorXd sum;          // S, state_dim
  Eigen::VectorXd sum_squares;  // Q, state_dim

  int dim() const { return static_cast<int>(sum.size()); }
  // One state: count += 1, S += s, Q += s .* s. Returns false when an entry
  // of S or Q is no longer finite after it (the episode then fails with
  // ObservationOverflowMessage; the sums are not used again). REQUIRES:
  // dim() is 0 or s.size(), and S and Q finite before the call.
  [[nodiscard]] bool Add(const Eigen::VectorXd& state);
  // this += other, element by element. REQUIRES: dims equal, or one is 0.
  void Merge(const ObservationSums& other);
  // Bit for bit (so -0.0 and 0.0 differ): what two evaluations of a chunk
  // are compared with.
  bool SameAs(const ObservationSums& other) const;
};

// Why a training episode fails (FailedPrecondition: the environment's doing)
// when a counted state makes its sums or sums of squares overflow: "environment
// 'NAME' produced a state too large to normalize at step T (its sums of
// squares overflow; obs_norm running)". T is the step after which the state
// came (0: the initial state).
std::string ObservationOverflowMessage(absl::string_view env_name, int step);

// The frozen map of one iteration: input_i = clip((s_i - mean_i) / std_i).
class ObservationNormalizer {
 public:
  // The identity of `dim` dimensions (mean 0, std 1): iteration 0's.
  static ObservationNormalizer Identity(int dim);
  // From running totals (the header's "frozen" rule); totals with count 0
  // give Identity(dim).
  static ObservationNormalizer FromSums(const ObservationSums& totals, int dim);
  // The normalizer a chunk carries (ChunkRequest obs_mean, obs_std): equal
  // sizes, every mean finite, every std finite and positive; InvalidArgument
  // naming obs_mean or obs_std and the entry otherwise.
  static absl::StatusOr<ObservationNormalizer> FromMoments(Eigen::VectorXd mean,
                                                           Eigen::VectorXd std);

  const Eigen::VectorXd& mean() const { return mean_; }
  const Eigen::VectorXd& std() const { return std_; }
  int dim() const { return static_cast<int>(mean_.size()); }

  // *out = the policy's input for `state`. REQUIRES: sizes dim(); allocates
  // nothing.
  void Apply(const Eigen::VectorXd& state, Eigen::VectorXd* out) const;

 private:
  Eigen::VectorXd mean_, std_;
};

}  // namespace rpgpe

#endif  // RPGPE_COMMON_OBSERVATION_NORM_H_
