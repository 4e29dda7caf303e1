// The PGPE-family trainer: one job's loop of
//   sample N thetas from rho -> rollouts (through a RolloutBackend) ->
//   estimate direction (estimator.h) -> adapt lambda -> step rho.
//
// The trainer is deterministic: a record depends only on the job spec and
// seed, never on the backend's threads or workers, because every random
// number is counter-based and returns are aggregated in sample-index order.
// The state between iterations is a TrainerState value, so a job can be
// checkpointed after any iteration and resumed bit-identically.
//
// Example:
//   InProcessBackend backend(2);
//   auto trainer = Trainer::Create(spec, &backend);
//   TrainerState state = (*trainer)->InitialState();
//   auto result = (*trainer)->Run(&state, [](const IterationRecord& r,
//                                            const TrainerState&) {
//     std::cout << r.iteration << " " << r.mean_return << "\n";
//     return absl::OkStatus();
//   });
//
// Thread safety: a Trainer is used by one thread at a time (a staged
// iteration may move from thread to thread between its evaluations).
#ifndef RPGPE_COMMON_TRAINER_H_
#define RPGPE_COMMON_TRAINER_H_

#include <Eigen/Core>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <vector>

#include "absl/status/statusor.h"
#include "common/estimator.h"
#include "common/job_spec.h"
#include "common/observation_norm.h"
#include "common/optimizer.h"
#include "common/rollout_backend.h"
#include "common/search_distribution.h"
#include "common/thread_pool.h"

namespace rpgpe {

// The best test so far (docs/cli.md, "Best so far"): the
// distribution whose test episodes scored the highest test return, with the
// iteration they were run at and the observation totals they were normalized
// with. Record k's test measures the distribution iteration k sampled from
// (before its step: IterationRecord::before) with iteration k's frozen
// statistics; the final test (iteration == spec.iterations) the last one.
// Of equal returns the earliest is kept. Only tests with at least one
// episode count.
struct BestIterate {
  int64_t iteration = 0;
  double test_return = 0.0;
  SearchDistribution dist;
  ObservationSums obs_totals;  // empty without obs_norm running
};

// *best becomes the candidate when it is unset or the candidate's test return
// is strictly higher. Deterministic: a function of the tests alone.
void ConsiderBest(std::optional<BestIterate>* best, int64_t iteration, double test_return,
                  const SearchDistribution& dist, const ObservationSums& obs_totals);

// What the trainer needs to continue after iteration `iteration - 1`.
struct TrainerState {
  int64_t iteration = 0;  // the next iteration to run
  SearchDistribution dist;
  double lambda = 0.0;  // the lambda the last iteration used (lambda0 before the first)
  std::optional<double> previous_mean_return;
  OptimizerState optimizer;
  // With obs_norm kRunning: the states counted by the training rollouts of
  // iterations 0 .. iteration - 1, merged in sample-index order
  // (observation_norm.h); iteration `iteration` normalizes with them.
  ObservationSums obs_totals;
  // The best of the tests of iterations 0 .. iteration - 1 (unset before the
  // first test): checkpointed with the rest, so it survives restarts, resume
  // and fork (a fork continues its parent's history, best included).
  std::optional<BestIterate> best;
};

struct IterationRecord {
  int64_t iteration = 0;
  SearchDistribution before;  // the distribution this iteration sampled from
  SearchDistribution after;   // after the step
  Eigen::VectorXd returns;    // N, in sample-index order
  int64_t total_steps = 0;    // environment steps over the N rollouts
  double mean_return = 0.0;
  double lambda = 0.0;    // effective lambda of this step (0 for unregularized methods)
  double baseline = 0.0;  // on the shaped returns (JobSpec::fitness_shaping)
  double v_hat = 0.0;     // likewise
  double grad_j_norm = 0.0;
  double direction_norm = 0.0;
  Eigen::VectorXd direction;  // 2d, before normalisation, eta part first
  // With obs_norm kRunning: the frozen normalizer this iteration's policy
  // saw states through (state_dim each; observation_norm.h), kept only when
  // the d-sized vectors are (StripUnrecordedVectors); empty otherwise.
  Eigen::VectorXd obs_mean, obs_std;
  // J(before) estimated from test episodes, when this iteration is on the
  // job's test_interval.
  std::optional<double> test_return;
  double seconds = 0.0;  // wall time; not part of the deterministic record
  // Where `seconds` went (wall time too, not deterministic): the backend's
  // Evaluate of the training batch (with a recheck's, when there was one),
  // the test episodes, the gradient estimate, and the rest of the step
  // (returns, lambda, ApplyStep, the state). What is left of `seconds` is
  // the trainer's own bookkeeping (copies of the distribution, the frozen
  // normalizer).
  struct Timing {
    double evaluate = 0.0, test = 0.0, estimate = 0.0, step = 0.0;
  };
  Timing timing;
};

struct TrainingResult {
  SearchDistribution dist;
  double test_return = 0.0;  // over spec.test_episodes fresh episodes (0 if none)
  int64_t iterations = 0;
  // The best of every test, the final one included (unset when the job ran
  // no test episodes; results stored before best-so-far have none).
  std::optional<BestIterate> best;
  // With obs_norm kRunning, the totals the final test normalized with (the
  // final state's); empty otherwise (and for results stored before them).
  ObservationSums obs_totals;
};

// Called after every iteration with the record and the state to continue
// from. A non-OK status stops training and is returned by Run (this is how a
// cancelled or shut-down job stops between iterations).
using IterationObserver =
    std::function<absl::Status(const IterationRecord& record, const TrainerState& next)>;

// One iteration on its way, one evaluation at a time (Trainer::BeginIteration):
// its training batch, then its test episodes when the iteration is on the
// job's test_interval, then, only when the step came out non-finite, a
// recheck of the training batch (RolloutBackend::Recheck). Whoever drives it
// evaluates what need() asks for (synchronously, as RunIteration does, or
// asynchronously, as the coordinator does: no thread waits for the batch)
// and hands the outcome to Trainer::Advance; once need() is kNothing,
// Trainer::FinishIteration gives the record. Either way the record is the
// same, bit for bit.
//
// Not copyable: batch() points into it.
class IterationInProgress {
 public:
  enum class Need {
    kEvaluate,  // RolloutBackend::Evaluate(batch())
    kRecheck,   // RolloutBackend::Recheck(batch(), suspect())
    kNothing,   // ready for FinishIteration
  };

  IterationInProgress(const IterationInProgress&) = delete;
  IterationInProgress& operator=(const IterationInProgress&) = delete;

  Need need() const;
  // The batch to evaluate (not kNothing). Its pointees live in this object
  // and in the state the iteration began from.
  const RolloutBatch& batch() const {
    return stage_ == Stage::kTest || stage_ == Stage::kFinalTest ? test_batch_ : train_batch_;
  }
  // kRecheck: the training batch's answer under suspicion.
  const std::vector<RolloutResult>& suspect() const { return results_; }
  int64_t iteration() const { return record_.iteration; }
  // A job's final test (Trainer::BeginFinalTest), not an iteration.
  bool final_test() const { return final_test_; }

 private:
  friend class Trainer;
  enum class Stage { kTrain, kTest, kRecheck, kFinalTest, kDone };
  IterationInProgress() = default;

  Stage stage_ = Stage::kTrain;
  bool final_test_ = false;
  const TrainerState* state_ = nullptr;  // the state it began from
  ObservationNormalizer normalizer_;
  RolloutBatch train_batch_, test_batch_;
  std::vector<RolloutResult> results_;  // the training batch's (rechecked, when it was)
  IterationRecord record_;
  TrainerState next_;          // after the step
  absl::Status step_failure_;  // the step's first failure (kRecheck)
  absl::Status failure_;       // the iteration's outcome (kDone)
  std::chrono::steady_clock::time_point started_, evaluation_started_;
};

class Trainer {
 public:
  // InvalidArgument for an invalid spec. An unbound spec (one built by hand,
  // not by ResolveJobSpec) is bound to EnvironmentRegistry::Global()'s
  // descriptor of its environment first. `backend` must outlive the trainer.
  static absl::StatusOr<std::unique_ptr<Trainer>> Create(JobSpec spec, RolloutBackend* backend);

  // Runs the estimator's column chunks on `pool` (shared, e.g. by every job
  // of a coordinator: --estimator-threads); nullptr (the default) runs them
  // on the calling thread. Records do not depend on it. `pool` must outlive
  // the trainer.
  void set_estimator_pool(ThreadPool* pool) { estimator_pool_ = pool; }

  const JobSpec& spec() const { return spec_; }
  int num_params() const { return num_params_; }

  // Iteration 0's state: eta0 (given, zero, or N(0, I) from the seed's
  // kInitialization stream), tau0, lambda0.
  TrainerState InitialState() const;

  // Runs iteration state->iteration and advances *state. FailedPrecondition
  // when the environment yields non-finite values or the step is not finite
  // (after the backend rechecked the batch: RolloutBackend::Recheck); then
  // *state is unchanged and nothing of the iteration is reported.
  absl::StatusOr<IterationRecord> RunIteration(TrainerState* state);

  // The same iteration as RunIteration, staged around its evaluations
  // (IterationInProgress). `state` must stay alive and unchanged until
  // FinishIteration.
  std::unique_ptr<IterationInProgress> BeginIteration(const TrainerState& state);
  // The outcome of the evaluation `iteration->need()` asked for; the
  // iteration moves on (its estimate and step run here, on the calling
  // thread, once the batches they need are in). An error ends it.
  void Advance(IterationInProgress* iteration, absl::StatusOr<std::vector<RolloutResult>> outcome);
  // REQUIRES: iteration->need() == kNothing, and `state` the state it began
  // from. What RunIteration returns, and *state advanced as it does.
  absl::StatusOr<IterationRecord> FinishIteration(IterationInProgress* iteration,
                                                  TrainerState* state);

  // FinalResult, staged the same way: its one evaluation is the final test
  // episodes (none when spec.test_episodes is 0: then need() is kNothing at
  // once). `state` must stay alive and unchanged until FinishFinalTest.
  std::unique_ptr<IterationInProgress> BeginFinalTest(const TrainerState& state);
  // REQUIRES: final->need() == kNothing. What FinalResult returns.
  absl::StatusOr<TrainingResult> FinishFinalTest(IterationInProgress* final,
                                                 const TrainerState& state);

  // Mean return of `episodes` test episodes (theta ~ dist, fresh test
  // streams at `iteration`), with obs_norm kRunning normalized by the frozen
  // statistics of `obs_totals` (empty: the identity).
  absl::StatusOr<double> TestReturn(const SearchDistribution& dist, int64_t iteration, int episodes,
                                    const ObservationSums& obs_totals = {});

  // Runs until spec.iterations, then measures the final test return.
  absl::StatusOr<TrainingResult> Run(TrainerState* state, const IterationObserver& observer);

  // The result of a job that ran to `state` (state.iteration ==
  // spec.iterations): the final test at state.iteration, and the best of it
  // and state.best. What Run returns, for callers that drive RunIteration
  // themselves (the coordinator).
  absl::StatusOr<TrainingResult> FinalResult(const TrainerState& state);

 private:
  Trainer(JobSpec spec, RolloutBackend* backend, int num_params);

  // The returns, estimate and step of iteration state->iteration from the
  // batch's results, into *record and *next (the state after the step).
  // FailedPrecondition for a non-finite return or a non-finite step.
  absl::Status StepFrom(const std::vector<RolloutResult>& results, const TrainerState* state,
                        IterationRecord* record, TrainerState* next);

  // The stages' common start: `state`'s batches (training, and test
  // episodes at `state.iteration`) and frozen normalizer.
  std::unique_ptr<IterationInProgress> StartStages(const TrainerState& state);

  // The iteration's step from its training batch's results (after a
  // recheck when `round` is 1), ending it or asking for a recheck.
  void TakeStep(IterationInProgress* iteration, int round);

  // The frozen normalizer of `totals` when the job normalizes, else null
  // (written into *storage).
  const ObservationNormalizer* NormalizerFor(const ObservationSums& totals,
                                             ObservationNormalizer* storage) const;

  const JobSpec spec_;
  RolloutBackend* const backend_;
  const int num_params_;
  ThreadPool* estimator_pool_ = nullptr;
  // The estimator's buffers, kept between iterations (O(d + N d / 128)).
  EstimatorWorkspace estimator_workspace_;
};

}  // namespace rpgpe

#endif  // RPGPE_COMMON_TRAINER_H_
