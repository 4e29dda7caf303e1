#include "common/trainer.h"

#include <bit>
#include <chrono>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "common/estimator.h"
#include "common/noise_source.h"
#include "common/random.h"

namespace rpgpe {
namespace {

double SecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

}  // namespace

absl::StatusOr<std::unique_ptr<Trainer>> Trainer::Create(JobSpec spec, RolloutBackend* backend) {
  if (backend == nullptr) return absl::InvalidArgumentError("backend: must not be null");
  if (spec.environment.name.empty()) {
    // A spec built by hand (not by ResolveJobSpec): this binary's descriptor.
    absl::StatusOr<EnvironmentInfo> env = EnvironmentRegistry::Global().Info(spec.problem.env.name);
    if (!env.ok()) return env.status();
    if (absl::Status s = BindEnvironment(*env, &spec); !s.ok()) return s;
  }
  if (absl::Status s = ValidateJobSpec(spec); !s.ok()) return s;
  absl::StatusOr<int> dim = ParameterDimension(spec);
  if (!dim.ok()) return dim.status();
  return std::unique_ptr<Trainer>(new Trainer(std::move(spec), backend, *dim));
}

Trainer::Trainer(JobSpec spec, RolloutBackend* backend, int num_params)
    : spec_(std::move(spec)), backend_(backend), num_params_(num_params) {}

TrainerState Trainer::InitialState() const {
  TrainerState state;
  const int d = num_params_;
  if (spec_.initial_eta.size() == d) {
    state.dist.eta = spec_.initial_eta;
  } else if (spec_.eta_init == EtaInit::kZero) {
    state.dist.eta = Eigen::VectorXd::Zero(d);
  } else {
    state.dist.eta.resize(d);
    RandomStream rng(spec_.problem.seed, 0, 0, StreamId::kInitialization);
    for (int i = 0; i < d; ++i) state.dist.eta[i] = rng.Normal();
  }
  state.dist.tau = spec_.initial_tau_vector.size() == d
                       ? spec_.initial_tau_vector
                       : Eigen::VectorXd::Constant(d, spec_.initial_tau);
  state.lambda = spec_.lambda.lambda0;
  return state;
}

const ObservationNormalizer* Trainer::NormalizerFor(const ObservationSums& totals,
                                                    ObservationNormalizer* storage) const {
  if (spec_.problem.obs_norm != ObsNorm::kRunning) return nullptr;
  *storage = ObservationNormalizer::FromSums(totals, spec_.environment.state_dim);
  return storage;
}

absl::StatusOr<double> Trainer::TestReturn(const SearchDistribution& dist, int64_t iteration,
                                           int episodes, const ObservationSums& obs_totals) {
  if (episodes <= 0) return 0.0;
  ObservationNormalizer normalizer;
  RolloutBatch batch;
  batch.normalizer = NormalizerFor(obs_totals, &normalizer);
  batch.problem = &spec_.problem;
  batch.dist = &dist;
  batch.sampling = Sampling::kIid;
  batch.kind = SampleKind::kTest;
  batch.iteration = iteration;
  batch.begin = 0;
  batch.end = episodes;
  absl::StatusOr<std::vector<RolloutResult>> results = backend_->Evaluate(batch);
  if (!results.ok()) return results.status();
  double sum = 0.0;
  for (const RolloutResult& r : *results) sum += r.ret;
  return sum / episodes;
}

absl::Status Trainer::StepFrom(const std::vector<RolloutResult>& results, const TrainerState* state,
                               IterationRecord* record, TrainerState* next) {
  record->returns.resize(spec_.samples);
  record->total_steps = 0;
  for (int n = 0; n < spec_.samples; ++n) {
    const double ret = results[n].ret;
    if (!std::isfinite(ret)) {
      return absl::FailedPreconditionError(
          absl::StrCat("environment '", spec_.problem.env.name, "' produced a non-finite return (",
                       ret, ") for sample ", n, " of iteration ", state->iteration));
    }
    record->returns[n] = ret;
    record->total_steps += results[n].steps;
  }
  record->mean_return = record->returns.mean();

  // The paper's adaptive rule, applied before this iteration's step: the
  // iteration made progress when its batch mean beats the previous batch's.
  double lambda = state->lambda;
  if (state->previous_mean_return.has_value()) {
    lambda = NextLambda(spec_.lambda, lambda, record->mean_return > *state->previous_mean_return);
  }

  // The estimator regenerates the batch's noise chunk by chunk (the workers
  // drew the same z): no N x d matrix is ever held.
  const CounterNoise noise(spec_.problem.seed, state->iteration, spec_.samples, num_params_,
                           spec_.sampling);
  // Fitness shaping acts on what the estimator sees only: the record keeps
  // the raw returns, and the lambda rule above compared raw means.
  const Eigen::VectorXd shaped = ShapeReturns(spec_.fitness_shaping, record->returns);
  const auto estimate_start = std::chrono::steady_clock::now();
  absl::StatusOr<GradientEstimate> estimate = EstimateGradient(
      state->dist, noise, shaped, OptionsFor(spec_.method, spec_.variance_gradient, lambda),
      std::nullopt, estimator_pool_, &estimator_workspace_);
  record->timing.estimate += SecondsSince(estimate_start);
  if (!estimate.ok()) return estimate.status();
  record->lambda = IsRegularized(spec_.method) ? lambda : 0.0;
  record->baseline = estimate->baseline;
  record->v_hat = estimate->v_hat;
  record->grad_j_norm = estimate->grad_j.norm();
  record->direction_norm = estimate->direction.norm();
  record->direction = estimate->direction;

  *next = *state;
  if (absl::Status s = ApplyStep(spec_.step, estimate->direction, &next->optimizer, &next->dist);
      !s.ok()) {
    return absl::FailedPreconditionError(absl::StrCat(
        "iteration ", state->iteration, ": the step is non-finite (", s.message(), "; returns in [",
        record->returns.minCoeff(), ", ", record->returns.maxCoeff(), "])"));
  }
  next->iteration = state->iteration + 1;
  next->lambda = lambda;
  next->previous_mean_return = record->mean_return;
  if (spec_.problem.obs_norm == ObsNorm::kRunning) {
    // In sample-index order, whatever workers computed them.
    for (int n = 0; n < spec_.samples; ++n) next->obs_totals.Merge(results[n].obs);
  }
  return absl::OkStatus();
}

IterationInProgress::Need IterationInProgress::need() const {
  switch (stage_) {
    case Stage::kTrain:
    case Stage::kTest:
      return Need::kEvaluate;
    case Stage::kRecheck:
      return Need::kRecheck;
    case Stage::kFinalTest:
      return Need::kEvaluate;
    case Stage::kDone:
      break;
  }
  return Need::kNothing;
}

std::unique_ptr<IterationInProgress> Trainer::BeginIteration(const TrainerState& state) {
  std::unique_ptr<IterationInProgress> it = StartStages(state);
  it->stage_ = IterationInProgress::Stage::kTrain;
  it->evaluation_started_ = std::chrono::steady_clock::now();
  return it;
}

std::unique_ptr<IterationInProgress> Trainer::BeginFinalTest(const TrainerState& state) {
  std::unique_ptr<IterationInProgress> it = StartStages(state);
  it->final_test_ = true;
  it->stage_ = spec_.test_episodes > 0 ? IterationInProgress::Stage::kFinalTest
                                       : IterationInProgress::Stage::kDone;
  if (spec_.test_episodes <= 0) it->record_.test_return = 0.0;  // TestReturn of no episodes
  it->evaluation_started_ = std::chrono::steady_clock::now();
  return it;
}

absl::StatusOr<TrainingResult> Trainer::FinishFinalTest(IterationInProgress* it,
                                                        const TrainerState& state) {
  if (it->stage_ != IterationInProgress::Stage::kDone) {
    return absl::InternalError("FinishFinalTest: the test still needs an evaluation");
  }
  if (!it->failure_.ok()) return it->failure_;
  TrainingResult result;
  result.dist = state.dist;
  result.iterations = state.iteration;
  result.test_return = it->record_.test_return.value_or(0.0);
  result.best = state.best;
  result.obs_totals = state.obs_totals;
  if (spec_.test_episodes > 0) {
    ConsiderBest(&result.best, state.iteration, result.test_return, state.dist, state.obs_totals);
  }
  return result;
}

std::unique_ptr<IterationInProgress> Trainer::StartStages(const TrainerState& state) {
  std::unique_ptr<IterationInProgress> it(new IterationInProgress());
  it->started_ = std::chrono::steady_clock::now();
  it->state_ = &state;
  it->record_.iteration = state.iteration;
  it->record_.before = state.dist;

  RolloutBatch& batch = it->train_batch_;
  batch.normalizer = NormalizerFor(state.obs_totals, &it->normalizer_);
  if (batch.normalizer != nullptr) {
    it->record_.obs_mean = it->normalizer_.mean();
    it->record_.obs_std = it->normalizer_.std();
  }
  batch.problem = &spec_.problem;
  batch.dist = &state.dist;
  batch.sampling = spec_.sampling;
  batch.kind = SampleKind::kTrain;
  batch.iteration = state.iteration;
  batch.begin = 0;
  batch.end = spec_.samples;
  // The test episodes (TestReturn's batch): the same distribution and frozen
  // normalizer, fresh test streams.
  it->test_batch_ = batch;
  it->test_batch_.sampling = Sampling::kIid;
  it->test_batch_.kind = SampleKind::kTest;
  it->test_batch_.end = spec_.test_episodes;
  return it;
}

void Trainer::Advance(IterationInProgress* it, absl::StatusOr<std::vector<RolloutResult>> outcome) {
  using Stage = IterationInProgress::Stage;
  const double took = SecondsSince(it->evaluation_started_);
  auto fail = [it](absl::Status status) {
    it->failure_ = std::move(status);
    it->stage_ = Stage::kDone;
  };
  switch (it->stage_) {
    case Stage::kTrain: {
      it->record_.timing.evaluate = took;
      if (!outcome.ok()) return fail(outcome.status());
      if (static_cast<int>(outcome->size()) != spec_.samples) {
        return fail(absl::InternalError(absl::StrCat("backend returned ", outcome->size(),
                                                     " results for ", spec_.samples, " samples")));
      }
      it->results_ = *std::move(outcome);
      const int64_t iteration = it->state_->iteration;
      if (spec_.test_interval > 0 && iteration % spec_.test_interval == 0) {
        if (spec_.test_episodes > 0) {
          it->stage_ = Stage::kTest;
          it->evaluation_started_ = std::chrono::steady_clock::now();
          return;
        }
        it->record_.test_return = 0.0;  // TestReturn of no episodes
      }
      return TakeStep(it, /*round=*/0);
    }
    case Stage::kTest:
    case Stage::kFinalTest: {
      it->record_.timing.test = took;
      if (!outcome.ok()) return fail(outcome.status());
      double sum = 0.0;
      for (const RolloutResult& r : *outcome) sum += r.ret;
      it->record_.test_return = sum / spec_.test_episodes;
      if (it->stage_ == Stage::kFinalTest) {
        it->stage_ = Stage::kDone;
        return;
      }
      return TakeStep(it, /*round=*/0);
    }
    case Stage::kRecheck: {
      it->record_.timing.evaluate += took;
      if (!outcome.ok()) return fail(outcome.status());
      // The same returns again: the step's failure is the job's own.
      if (SameResults(*outcome, it->results_)) return fail(it->step_failure_);
      it->results_ = *std::move(outcome);
      return TakeStep(it, /*round=*/1);
    }
    case Stage::kDone:
      break;
  }
  fail(absl::InternalError("Advance: the iteration needs no evaluation"));
}

void Trainer::TakeStep(IterationInProgress* it, int round) {
  using Stage = IterationInProgress::Stage;
  IterationRecord& record = it->record_;
  const double estimated = record.timing.estimate;
  const auto phase_start = std::chrono::steady_clock::now();
  absl::Status step = StepFrom(it->results_, it->state_, &record, &it->next_);
  record.timing.step += SecondsSince(phase_start) - (record.timing.estimate - estimated);
  it->stage_ = Stage::kDone;
  if (step.ok()) return;
  // A non-finite step may come from a worker's absurd (finite) returns: the
  // backend evaluates the batch again, trusting nothing of the first answer,
  // and only when the same returns come back is the step the job's own.
  if (step.code() == absl::StatusCode::kFailedPrecondition && round == 0) {
    it->step_failure_ = std::move(step);
    it->stage_ = Stage::kRecheck;
    it->evaluation_started_ = std::chrono::steady_clock::now();
    return;
  }
  it->failure_ = std::move(step);
}

absl::StatusOr<IterationRecord> Trainer::FinishIteration(IterationInProgress* it,
                                                         TrainerState* state) {
  if (it->stage_ != IterationInProgress::Stage::kDone) {
    return absl::InternalError("FinishIteration: the iteration still needs an evaluation");
  }
  if (!it->failure_.ok()) return it->failure_;
  IterationRecord& record = it->record_;
  if (record.test_return.has_value() && spec_.test_episodes > 0) {
    ConsiderBest(&it->next_.best, state->iteration, *record.test_return, state->dist,
                 state->obs_totals);
  }
  *state = std::move(it->next_);
  record.after = state->dist;
  record.seconds = SecondsSince(it->started_);
  return std::move(record);
}

absl::StatusOr<IterationRecord> Trainer::RunIteration(TrainerState* state) {
  std::unique_ptr<IterationInProgress> it = BeginIteration(*state);
  while (true) {
    switch (it->need()) {
      case IterationInProgress::Need::kEvaluate:
        Advance(it.get(), backend_->Evaluate(it->batch()));
        continue;
      case IterationInProgress::Need::kRecheck:
        Advance(it.get(), backend_->Recheck(it->batch(), it->suspect()));
        continue;
      case IterationInProgress::Need::kNothing:
        break;
    }
    return FinishIteration(it.get(), state);
  }
}

absl::StatusOr<TrainingResult> Trainer::Run(TrainerState* state,
                                            const IterationObserver& observer) {
  while (state->iteration < spec_.iterations) {
    absl::StatusOr<IterationRecord> record = RunIteration(state);
    if (!record.ok()) return record.status();
    if (observer) {
      if (absl::Status s = observer(*record, *state); !s.ok()) return s;
    }
  }
  return FinalResult(*state);
}

absl::StatusOr<TrainingResult> Trainer::FinalResult(const TrainerState& state) {
  std::unique_ptr<IterationInProgress> final = BeginFinalTest(state);
  while (final->need() == IterationInProgress::Need::kEvaluate) {
    Advance(final.get(), backend_->Evaluate(final->batch()));
  }
  return FinishFinalTest(final.get(), state);
}

void ConsiderBest(std::optional<BestIterate>* best, int64_t iteration, double test_return,
                  const SearchDistribution& dist, const ObservationSums& obs_totals) {
  if (best->has_value() && !(test_return > (*best)->test_return)) return;
  *best = BestIterate{iteration, test_return, dist, obs_totals};
}

}  // namespace rpgpe
