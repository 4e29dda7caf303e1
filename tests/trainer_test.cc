// The trainer: determinism across thread counts, resumption from a
// checkpointed state, the adaptive lambda rule in the loop, and failures.
#include "common/trainer.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "common/names.h"
#include "common/rollout_backend.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

JobSpec MountainCarSpec(Method method = Method::kRPgpeOb) {
  JobSpec spec;
  spec.problem.env.name = "mountain-car";
  spec.problem.horizon = 40;
  spec.problem.discount = 0.95;
  spec.problem.seed = 17;
  spec.method = method;
  spec.samples = 10;
  spec.iterations = 20;
  spec.test_episodes = 20;
  return spec;
}

std::vector<IterationRecord> RunAll(const JobSpec& spec, int threads, TrainingResult* result) {
  InProcessBackend backend(threads);
  auto trainer = Trainer::Create(spec, &backend);
  EXPECT_TRUE(trainer.ok()) << trainer.status();
  TrainerState state = (*trainer)->InitialState();
  std::vector<IterationRecord> records;
  auto r = (*trainer)->Run(&state, [&](const IterationRecord& record, const TrainerState&) {
    records.push_back(record);
    return absl::OkStatus();
  });
  EXPECT_TRUE(r.ok()) << r.status();
  if (r.ok() && result != nullptr) *result = *r;
  return records;
}

void ExpectSameRecords(const std::vector<IterationRecord>& a,
                       const std::vector<IterationRecord>& b) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t k = 0; k < a.size(); ++k) {
    SCOPED_TRACE(k);
    EXPECT_EQ(a[k].iteration, b[k].iteration);
    EXPECT_EQ(a[k].returns, b[k].returns);
    EXPECT_EQ(a[k].before.eta, b[k].before.eta);
    EXPECT_EQ(a[k].before.tau, b[k].before.tau);
    EXPECT_EQ(a[k].after.eta, b[k].after.eta);
    EXPECT_EQ(a[k].after.tau, b[k].after.tau);
    EXPECT_EQ(a[k].direction, b[k].direction);
    EXPECT_EQ(a[k].lambda, b[k].lambda);
    EXPECT_EQ(a[k].baseline, b[k].baseline);
    EXPECT_EQ(a[k].mean_return, b[k].mean_return);
    EXPECT_EQ(a[k].total_steps, b[k].total_steps);
  }
}

TEST(Trainer, SameSeedSameRecordsBitForBitForOneAndTwoThreads) {
  for (Method method : {Method::kPgpe, Method::kPgpeOb, Method::kRPgpe, Method::kRPgpeOb}) {
    SCOPED_TRACE(MethodName(method));
    TrainingResult one, two;
    const auto a = RunAll(MountainCarSpec(method), 1, &one);
    const auto b = RunAll(MountainCarSpec(method), 2, &two);
    ExpectSameRecords(a, b);
    EXPECT_EQ(one.test_return, two.test_return);
    EXPECT_EQ(one.dist.eta, two.dist.eta);
  }
}

TEST(Trainer, DifferentSeedsDiffer) {
  JobSpec other = MountainCarSpec();
  other.problem.seed = 18;
  const auto a = RunAll(MountainCarSpec(), 1, nullptr);
  const auto b = RunAll(other, 1, nullptr);
  EXPECT_NE(a[0].before.eta, b[0].before.eta);
}

TEST(Trainer, ResumingFromACheckpointGivesTheSameRecords) {
  for (StepKind kind : {StepKind::kNormalized, StepKind::kAdam}) {
    JobSpec spec = MountainCarSpec();
    spec.step.kind = kind;
    const auto uninterrupted = RunAll(spec, 1, nullptr);
    InProcessBackend backend(1);
    auto trainer = Trainer::Create(spec, &backend);
    ASSERT_TRUE(trainer.ok());
    TrainerState state = (*trainer)->InitialState();
    std::vector<IterationRecord> records;
    for (int k = 0; k < 7; ++k) records.push_back(*(*trainer)->RunIteration(&state));
    // A fresh trainer (a restarted coordinator) continues from the state copy.
    TrainerState checkpoint = state;
    auto resumed = Trainer::Create(spec, &backend);
    ASSERT_TRUE(resumed.ok());
    auto r = (*resumed)->Run(&checkpoint, [&](const IterationRecord& record, const TrainerState&) {
      records.push_back(record);
      return absl::OkStatus();
    });
    ASSERT_TRUE(r.ok()) << r.status();
    ExpectSameRecords(records, uninterrupted);
  }
}

TEST(Trainer, AdaptiveLambdaFollowsProgressOfTheBatchMean) {
  const auto records = RunAll(MountainCarSpec(Method::kRPgpeOb), 1, nullptr);
  const LambdaSchedule schedule;  // the defaults the spec uses
  EXPECT_EQ(records[0].lambda, schedule.lambda0);
  for (size_t k = 1; k < records.size(); ++k) {
    const bool progress = records[k].mean_return > records[k - 1].mean_return;
    EXPECT_EQ(records[k].lambda, NextLambda(schedule, records[k - 1].lambda, progress)) << k;
  }
}

TEST(Trainer, UnregularizedMethodsRecordZeroLambda) {
  for (const IterationRecord& r : RunAll(MountainCarSpec(Method::kPgpeOb), 1, nullptr)) {
    EXPECT_EQ(r.lambda, 0.0);
  }
}

TEST(Trainer, NormalizedStepMovesRhoByAlphaUnlessTheTauFloorBinds) {
  for (const IterationRecord& r : RunAll(MountainCarSpec(), 1, nullptr)) {
    if (r.direction_norm == 0.0) {
      EXPECT_EQ(r.after.eta, r.before.eta);
      continue;
    }
    if ((r.after.tau.array() <= JobSpec().step.tau_floor).any()) continue;
    Eigen::VectorXd delta(2 * r.before.dim());
    delta << r.after.eta - r.before.eta, r.after.tau - r.before.tau;
    // |rho' - rho| = alpha = 1 up to rounding: 2d additions of O(1) values.
    EXPECT_NEAR(delta.norm(), 1.0, 1e-12);
  }
}

TEST(Trainer, EtaInitialisation) {
  JobSpec spec = MountainCarSpec();
  spec.eta_init = EtaInit::kZero;
  spec.initial_tau = 0.5;
  InProcessBackend backend(1);
  auto trainer = Trainer::Create(spec, &backend);
  ASSERT_TRUE(trainer.ok());
  const TrainerState state = (*trainer)->InitialState();
  EXPECT_EQ(state.dist.eta, Eigen::VectorXd::Zero(12));
  EXPECT_EQ(state.dist.tau, Eigen::VectorXd::Constant(12, 0.5));
  spec.initial_eta = Eigen::VectorXd::LinSpaced(12, -1, 1);
  auto given = Trainer::Create(spec, &backend);
  ASSERT_TRUE(given.ok());
  EXPECT_EQ((*given)->InitialState().dist.eta, spec.initial_eta);
}

TEST(Trainer, NonFiniteEnvironmentFailsWithAClearMessage) {
  JobSpec spec;
  spec.problem.env.name = "lq";
  spec.samples = 4;
  spec.iterations = 3;
  spec.initial_eta = Eigen::VectorXd::Constant(1, -1e300);
  spec.initial_tau = 1e-300;
  InProcessBackend backend(1);
  auto trainer = Trainer::Create(spec, &backend);
  ASSERT_TRUE(trainer.ok());
  TrainerState state = (*trainer)->InitialState();
  auto result = (*trainer)->Run(&state, nullptr);
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(result.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(result.status().message(), HasSubstr("non-finite"));
}

TEST(Trainer, InvalidSpecIsRejected) {
  JobSpec spec = MountainCarSpec();
  spec.samples = 0;
  InProcessBackend backend(1);
  auto trainer = Trainer::Create(spec, &backend);
  ASSERT_FALSE(trainer.ok());
  EXPECT_EQ(trainer.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(trainer.status().message(), HasSubstr("samples"));
}

TEST(Trainer, ObserverErrorStopsTraining) {
  InProcessBackend backend(1);
  auto trainer = Trainer::Create(MountainCarSpec(), &backend);
  ASSERT_TRUE(trainer.ok());
  TrainerState state = (*trainer)->InitialState();
  int calls = 0;
  auto result = (*trainer)->Run(&state, [&](const IterationRecord&, const TrainerState&) {
    return ++calls == 3 ? absl::CancelledError("stop") : absl::OkStatus();
  });
  EXPECT_EQ(result.status().code(), absl::StatusCode::kCancelled);
  EXPECT_EQ(calls, 3);
  EXPECT_EQ(state.iteration, 3);
}

TEST(Trainer, TestIntervalMeasuresTheDistributionSampledFrom) {
  JobSpec spec = MountainCarSpec();
  spec.test_interval = 5;
  InProcessBackend backend(1);
  auto trainer = Trainer::Create(spec, &backend);
  ASSERT_TRUE(trainer.ok());
  TrainerState state = (*trainer)->InitialState();
  std::vector<IterationRecord> records;
  ASSERT_TRUE((*trainer)
                  ->Run(&state,
                        [&](const IterationRecord& r, const TrainerState&) {
                          records.push_back(r);
                          return absl::OkStatus();
                        })
                  .ok());
  for (const IterationRecord& r : records) {
    EXPECT_EQ(r.test_return.has_value(), r.iteration % 5 == 0) << r.iteration;
    if (r.test_return.has_value()) {
      auto again = (*trainer)->TestReturn(r.before, r.iteration, spec.test_episodes);
      ASSERT_TRUE(again.ok());
      EXPECT_EQ(*r.test_return, *again);
    }
  }
}

// Best-so-far (issue 32): the first of the highest test returns, among every
// record's test and the final one, with the distribution it measured
// (record k's `before`, or the final distribution) and the observation
// totals its episodes were normalized with (the state's before iteration k);
// the same after a resume from a state copy; none without test episodes.
TEST(Trainer, TheBestTestIsTheFirstHighestWithItsDistributionAndTotals) {
  JobSpec spec = MountainCarSpec();
  spec.test_interval = 3;
  spec.problem.obs_norm = ObsNorm::kRunning;
  InProcessBackend backend(1);
  auto trainer = Trainer::Create(spec, &backend);
  ASSERT_TRUE(trainer.ok()) << trainer.status();
  TrainerState state = (*trainer)->InitialState();
  std::vector<IterationRecord> records;
  std::vector<ObservationSums> totals_before = {state.obs_totals};
  auto result = (*trainer)->Run(&state, [&](const IterationRecord& r, const TrainerState& next) {
    records.push_back(r);
    totals_before.push_back(next.obs_totals);
    return absl::OkStatus();
  });
  ASSERT_TRUE(result.ok()) << result.status();
  // The expected best, by hand: tests at 0, 3, ..., 18 and the final one at 20.
  int64_t best_iteration = -1;
  double best_return = 0.0;
  int tests = 0;
  for (const IterationRecord& r : records) {
    if (!r.test_return.has_value()) continue;
    ++tests;
    if (best_iteration < 0 || *r.test_return > best_return) {
      best_iteration = r.iteration;
      best_return = *r.test_return;
    }
  }
  EXPECT_EQ(tests, 7);
  ASSERT_TRUE(state.best.has_value());  // the records' best, before the final test
  EXPECT_EQ(state.best->iteration, best_iteration);
  EXPECT_EQ(state.best->test_return, best_return);
  if (result->test_return > best_return) {
    best_iteration = spec.iterations;
    best_return = result->test_return;
  }
  ASSERT_TRUE(result->best.has_value());
  const BestIterate& best = *result->best;
  EXPECT_EQ(best.iteration, best_iteration);
  EXPECT_EQ(best.test_return, best_return);
  const SearchDistribution& measured =
      best_iteration == spec.iterations ? result->dist : records[best_iteration].before;
  EXPECT_EQ(best.dist.eta, measured.eta);
  EXPECT_EQ(best.dist.tau, measured.tau);
  EXPECT_TRUE(best.obs_totals.SameAs(totals_before[best_iteration]));
  // Its test, run again from what it holds, gives its return to the bit.
  absl::StatusOr<double> again =
      (*trainer)->TestReturn(best.dist, best.iteration, spec.test_episodes, best.obs_totals);
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(*again, best.test_return);

  // Resumed from a state copy after 8 iterations (a restarted coordinator):
  // the same best.
  auto first = Trainer::Create(spec, &backend);
  ASSERT_TRUE(first.ok());
  TrainerState partial = (*first)->InitialState();
  for (int k = 0; k < 8; ++k) ASSERT_TRUE((*first)->RunIteration(&partial).ok());
  TrainerState copy = partial;
  auto resumed = Trainer::Create(spec, &backend);
  ASSERT_TRUE(resumed.ok());
  auto second = (*resumed)->Run(&copy, nullptr);
  ASSERT_TRUE(second.ok()) << second.status();
  ASSERT_TRUE(second->best.has_value());
  EXPECT_EQ(second->best->iteration, best.iteration);
  EXPECT_EQ(second->best->test_return, best.test_return);
  EXPECT_EQ(second->best->dist.eta, best.dist.eta);

  // No test episodes: no best.
  JobSpec untested = MountainCarSpec();
  untested.iterations = 3;
  untested.test_episodes = 0;
  TrainingResult none;
  RunAll(untested, 1, &none);
  EXPECT_FALSE(none.best.has_value());
}

}  // namespace
}  // namespace rpgpe

namespace rpgpe {
namespace {

// Answers every training batch with absurd (finite) returns for half of its
// samples, as a lying worker would, and answers Recheck honestly (or, with
// `lie_again`, with the same lie).
class LyingBackend : public RolloutBackend {
 public:
  explicit LyingBackend(bool lie_again) : lie_again_(lie_again), honest_(1) {}
  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) override {
    absl::StatusOr<std::vector<RolloutResult>> results = honest_.Evaluate(batch);
    if (!results.ok() || batch.kind != SampleKind::kTrain) return results;
    // Half of the batch, as one worker's chunk would be: returns beside
    // 1e308 make the estimate overflow (all-equal returns would not).
    for (size_t i = 0; i < results->size() / 2; ++i) (*results)[i].ret = 1e308;
    return results;
  }
  absl::StatusOr<std::vector<RolloutResult>> Recheck(
      const RolloutBatch& batch, const std::vector<RolloutResult>& suspect) override {
    ++rechecks;
    if (lie_again_) return suspect;
    return honest_.Evaluate(batch);
  }
  int rechecks = 0;

 private:
  const bool lie_again_;
  InProcessBackend honest_;
};

JobSpec LqSpec() {
  JobSpec spec;
  spec.problem.env.name = "lq";
  spec.samples = 6;
  spec.iterations = 4;
  spec.test_episodes = 4;
  return spec;
}

TEST(Trainer, AStepThatOverflowsFailsBeforeAnythingIsObservedOrChanged) {
  JobSpec spec = LqSpec();
  spec.step.kind = StepKind::kConstant;
  spec.step.learning_rate = 1e308;  // valid, and eta + 1e308 * direction overflows
  InProcessBackend backend(1);
  auto trainer = Trainer::Create(spec, &backend);
  ASSERT_TRUE(trainer.ok()) << trainer.status();
  TrainerState state = (*trainer)->InitialState();
  const TrainerState initial = state;
  int observed = 0;
  auto result = (*trainer)->Run(&state, [&](const IterationRecord&, const TrainerState&) {
    ++observed;
    return absl::OkStatus();
  });
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(result.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(result.status().message(), HasSubstr("non-finite"));
  EXPECT_EQ(observed, 0) << "a non-finite step reached the observer (and so the store)";
  EXPECT_EQ(state.iteration, initial.iteration);
  EXPECT_EQ(state.dist.eta, initial.dist.eta);
  EXPECT_EQ(state.dist.tau, initial.dist.tau);
}

TEST(Trainer, AbsurdReturnsAreEvaluatedAgainAndTheHonestStepIsTaken) {
  const JobSpec spec = LqSpec();
  LyingBackend lying(/*lie_again=*/false);
  auto trainer = Trainer::Create(spec, &lying);
  ASSERT_TRUE(trainer.ok());
  TrainerState state = (*trainer)->InitialState();
  std::vector<IterationRecord> records;
  auto result = (*trainer)->Run(&state, [&](const IterationRecord& r, const TrainerState&) {
    records.push_back(r);
    return absl::OkStatus();
  });
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(lying.rechecks, spec.iterations);  // every step came out non-finite first
  ExpectSameRecords(records, RunAll(spec, 1, nullptr));
}

TEST(Trainer, ReturnsThatStayAbsurdOnRecheckFailTheJob) {
  LyingBackend lying(/*lie_again=*/true);
  auto trainer = Trainer::Create(LqSpec(), &lying);
  ASSERT_TRUE(trainer.ok());
  TrainerState state = (*trainer)->InitialState();
  auto result = (*trainer)->Run(&state, nullptr);
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(result.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(result.status().message(), HasSubstr("non-finite"));
  EXPECT_EQ(lying.rechecks, 1);
  EXPECT_EQ(state.iteration, 0);
}

// Runs `spec`'s iterations staged (BeginIteration, Advance, FinishIteration),
// each evaluation and the Advance after it on a thread of its own, as the
// coordinator's completions do; `needs` gets each iteration's sequence of
// what it asked for ('T'rain, 't'est, 'R'echeck).
std::vector<IterationRecord> RunStaged(const JobSpec& spec, RolloutBackend* backend,
                                       std::vector<std::string>* needs) {
  auto trainer = Trainer::Create(spec, backend);
  EXPECT_TRUE(trainer.ok()) << trainer.status();
  TrainerState state = (*trainer)->InitialState();
  std::vector<IterationRecord> records;
  while (state.iteration < spec.iterations) {
    std::unique_ptr<IterationInProgress> it = (*trainer)->BeginIteration(state);
    EXPECT_EQ(it->iteration(), state.iteration);
    std::string asked;
    while (it->need() != IterationInProgress::Need::kNothing) {
      const bool recheck = it->need() == IterationInProgress::Need::kRecheck;
      asked += recheck ? 'R' : it->batch().kind == SampleKind::kTest ? 't' : 'T';
      std::thread completion([&] {
        (*trainer)->Advance(it.get(), recheck ? backend->Recheck(it->batch(), it->suspect())
                                              : backend->Evaluate(it->batch()));
      });
      completion.join();
    }
    needs->push_back(asked);
    absl::StatusOr<IterationRecord> record = (*trainer)->FinishIteration(it.get(), &state);
    EXPECT_TRUE(record.ok()) << record.status();
    if (!record.ok()) break;
    records.push_back(*std::move(record));
  }
  return records;
}

TEST(Trainer, AStagedIterationOnOtherThreadsGivesRunIterationsRecordsBitForBit) {
  JobSpec spec = MountainCarSpec();
  spec.iterations = 6;
  spec.test_interval = 2;
  InProcessBackend backend(2);
  std::vector<std::string> needs;
  const std::vector<IterationRecord> staged = RunStaged(spec, &backend, &needs);
  const std::vector<IterationRecord> whole = RunAll(spec, 1, nullptr);
  ExpectSameRecords(staged, whole);
  ASSERT_EQ(staged.size(), whole.size());
  for (size_t k = 0; k < staged.size(); ++k) {
    EXPECT_EQ(staged[k].test_return, whole[k].test_return) << k;  // on the interval only
  }
  // The training batch, then the test episodes on the interval; no recheck.
  EXPECT_THAT(needs, ::testing::ElementsAre("Tt", "T", "Tt", "T", "Tt", "T"));
}

TEST(Trainer, AStagedIterationAsksForTheRecheckOfANonFiniteStepAndTakesTheHonestOne) {
  JobSpec spec = LqSpec();
  spec.test_interval = 3;
  LyingBackend lying(/*lie_again=*/false);
  std::vector<std::string> needs;
  const std::vector<IterationRecord> staged = RunStaged(spec, &lying, &needs);
  EXPECT_EQ(lying.rechecks, spec.iterations);
  EXPECT_THAT(needs, ::testing::ElementsAre("TtR", "TR", "TR", "TtR"));
  ExpectSameRecords(staged, RunAll(spec, 1, nullptr));
}

TEST(Trainer, TheStagedFinalTestIsFinalResult) {
  JobSpec spec = MountainCarSpec();
  spec.iterations = 3;
  TrainingResult whole;
  RunAll(spec, 1, &whole);
  InProcessBackend backend(1);
  auto trainer = Trainer::Create(spec, &backend);
  ASSERT_TRUE(trainer.ok());
  TrainerState state = (*trainer)->InitialState();
  for (int k = 0; k < spec.iterations; ++k) ASSERT_TRUE((*trainer)->RunIteration(&state).ok());
  std::unique_ptr<IterationInProgress> final = (*trainer)->BeginFinalTest(state);
  EXPECT_TRUE(final->final_test());
  ASSERT_EQ(final->need(), IterationInProgress::Need::kEvaluate);
  EXPECT_EQ(final->batch().kind, SampleKind::kTest);
  EXPECT_EQ(final->batch().iteration, spec.iterations);
  EXPECT_EQ(final->batch().end - final->batch().begin, spec.test_episodes);
  std::thread completion(
      [&] { (*trainer)->Advance(final.get(), backend.Evaluate(final->batch())); });
  completion.join();
  EXPECT_EQ(final->need(), IterationInProgress::Need::kNothing);
  absl::StatusOr<TrainingResult> staged = (*trainer)->FinishFinalTest(final.get(), state);
  ASSERT_TRUE(staged.ok()) << staged.status();
  EXPECT_EQ(staged->test_return, whole.test_return);
  EXPECT_EQ(staged->dist.eta, whole.dist.eta);
  EXPECT_EQ(staged->iterations, whole.iterations);
  ASSERT_TRUE(staged->best.has_value());
  EXPECT_EQ(staged->best->iteration, whole.best->iteration);
  EXPECT_EQ(staged->best->test_return, whole.best->test_return);
  // Without test episodes there is nothing to evaluate.
  spec.test_episodes = 0;
  auto untested = Trainer::Create(spec, &backend);
  ASSERT_TRUE(untested.ok());
  std::unique_ptr<IterationInProgress> none = (*untested)->BeginFinalTest(state);
  EXPECT_EQ(none->need(), IterationInProgress::Need::kNothing);
  absl::StatusOr<TrainingResult> r = (*untested)->FinishFinalTest(none.get(), state);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->test_return, 0.0);
}

TEST(Trainer, AStagedIterationEndsAtItsFirstFailedEvaluationAndLeavesTheStateAlone) {
  InProcessBackend backend(1);
  auto trainer = Trainer::Create(LqSpec(), &backend);
  ASSERT_TRUE(trainer.ok());
  TrainerState state = (*trainer)->InitialState();
  const TrainerState initial = state;
  std::unique_ptr<IterationInProgress> it = (*trainer)->BeginIteration(state);
  ASSERT_EQ(it->need(), IterationInProgress::Need::kEvaluate);
  EXPECT_EQ(it->batch().kind, SampleKind::kTrain);
  EXPECT_EQ(it->batch().end - it->batch().begin, LqSpec().samples);
  (*trainer)->Advance(it.get(), absl::CancelledError("job cancelled"));
  EXPECT_EQ(it->need(), IterationInProgress::Need::kNothing);
  absl::StatusOr<IterationRecord> record = (*trainer)->FinishIteration(it.get(), &state);
  EXPECT_TRUE(absl::IsCancelled(record.status())) << record.status();
  EXPECT_EQ(state.iteration, initial.iteration);
  EXPECT_EQ(state.dist.eta, initial.dist.eta);
  // A batch of the wrong size is the backend's bug, not a step.
  it = (*trainer)->BeginIteration(state);
  (*trainer)->Advance(it.get(), std::vector<RolloutResult>(2));
  record = (*trainer)->FinishIteration(it.get(), &state);
  EXPECT_EQ(record.status().code(), absl::StatusCode::kInternal);
  EXPECT_THAT(record.status().message(), HasSubstr("returned 2 results for 6 samples"));
}

}  // namespace
}  // namespace rpgpe
