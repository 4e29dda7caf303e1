// Running observation normalization (common/observation_norm.h), in
// process: the sums and the frozen normalizer against closed forms, what a
// rollout counts and what its policy sees, and the trainer's histories
// independent of the thread count and different from unnormalized ones.
#include "common/observation_norm.h"

#include <Eigen/Core>
#include <cmath>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "common/environment.h"
#include "common/job_spec.h"
#include "common/random.h"
#include "common/rollout.h"
#include "common/rollout_backend.h"
#include "common/trainer.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

Eigen::VectorXd TwoValues(double a, double b) {
  Eigen::VectorXd v(2);
  v << a, b;
  return v;
}

TEST(ObservationSums, CountAndSumTheStatesInOrder) {
  ObservationSums sums;
  EXPECT_EQ(sums.dim(), 0);
  ASSERT_TRUE(sums.Add(TwoValues(1.0, -2.0)));
  ASSERT_TRUE(sums.Add(TwoValues(3.0, 0.5)));
  EXPECT_EQ(sums.count, 2);
  EXPECT_EQ(sums.sum[0], 4.0);
  EXPECT_EQ(sums.sum[1], -1.5);
  EXPECT_EQ(sums.sum_squares[0], 10.0);
  EXPECT_EQ(sums.sum_squares[1], 4.25);
  // Merge adds element by element; an empty one changes nothing.
  ObservationSums other;
  ASSERT_TRUE(other.Add(TwoValues(0.0, 1.0)));
  ObservationSums merged = sums;
  merged.Merge(other);
  merged.Merge(ObservationSums());
  EXPECT_EQ(merged.count, 3);
  EXPECT_EQ(merged.sum[1], -0.5);
  EXPECT_EQ(merged.sum_squares[1], 5.25);
  ObservationSums from_empty;
  from_empty.Merge(sums);
  EXPECT_TRUE(from_empty.SameAs(sums));
  // SameAs is bitwise: one ulp, or one more state, is another answer.
  ObservationSums one, next;
  ASSERT_TRUE(one.Add(TwoValues(1.0, 0.0)));
  ASSERT_TRUE(next.Add(TwoValues(std::nextafter(1.0, 2.0), 0.0)));
  EXPECT_TRUE(one.SameAs(one));
  EXPECT_FALSE(one.SameAs(next));
  ObservationSums twice = one;
  ASSERT_TRUE(twice.Add(TwoValues(0.0, 0.0)));
  EXPECT_FALSE(one.SameAs(twice));
}

TEST(ObservationSums, AddSaysWhenASumOrSumOfSquaresOverflows) {
  // 1e155^2 = 1e310 overflows the sum of squares (max double ~1.8e308) but
  // not the sum; 1.7e308 twice overflows the sum; a NaN state is not finite.
  ObservationSums squares;
  EXPECT_FALSE(squares.Add(TwoValues(1e155, 0.0)));
  EXPECT_TRUE(std::isfinite(squares.sum[0]));
  ObservationSums sum;
  EXPECT_FALSE(sum.Add(TwoValues(0.0, 1.7e308)));  // its square overflows already
  ObservationSums within;
  EXPECT_TRUE(within.Add(TwoValues(1e154, -1e154)));  // 1e308 < max double
  EXPECT_FALSE(within.Add(TwoValues(1e154, 0.0)));    // Q_0 = 2e308 overflows
  ObservationSums nan;
  EXPECT_FALSE(nan.Add(TwoValues(std::nan(""), 0.0)));
}

TEST(ObservationNormalizer, MeanAndStdOfTheTotalsWithTheFloorAndTheClip) {
  ObservationSums totals;
  for (double x : {1.0, 3.0, 5.0, 7.0}) ASSERT_TRUE(totals.Add(TwoValues(x, 2.0)));
  const ObservationNormalizer n = ObservationNormalizer::FromSums(totals, 2);
  // Dimension 0: mean 4, var = (1 + 9 + 25 + 49) / 4 - 16 = 5.
  EXPECT_EQ(n.mean()[0], 4.0);
  EXPECT_EQ(n.std()[0], std::sqrt(5.0));
  // Dimension 1: constant, var 0: the floor.
  EXPECT_EQ(n.mean()[1], 2.0);
  EXPECT_EQ(n.std()[1], kObservationStdFloor);
  Eigen::VectorXd out(2);
  n.Apply(TwoValues(4.0 + std::sqrt(5.0), 2.0), &out);
  EXPECT_EQ(out[0], 1.0);
  EXPECT_EQ(out[1], 0.0);
  n.Apply(TwoValues(-1e9, 2.0 + 1.0), &out);  // clipped both ways
  EXPECT_EQ(out[0], -kObservationClip);
  EXPECT_EQ(out[1], kObservationClip);
  // No states yet (iteration 0), or totals of another dimension: the identity.
  const ObservationNormalizer identity = ObservationNormalizer::FromSums(ObservationSums(), 2);
  identity.Apply(TwoValues(3.5, -0.25), &out);
  EXPECT_EQ(out[0], 3.5);
  EXPECT_EQ(out[1], -0.25);
  EXPECT_EQ(ObservationNormalizer::FromSums(totals, 3).mean(), Eigen::VectorXd::Zero(3));
}

TEST(ObsNormNames, ParseAndNameRoundTripAndUnknownNamesAreRefused) {
  for (ObsNorm kind : {ObsNorm::kNone, ObsNorm::kRunning}) {
    absl::StatusOr<ObsNorm> parsed = ParseObsNorm(ObsNormName(kind));
    ASSERT_TRUE(parsed.ok());
    EXPECT_EQ(*parsed, kind);
  }
  EXPECT_THAT(ParseObsNorm("welford").status().message(),
              HasSubstr("obs_norm: unknown 'welford'; accepted: none, running"));
}

// The state counts the steps, 0, 1, 2, ...; the episode ends after step 3;
// the reward is the action.
class StepCountingEnv : public Environment {
 public:
  int state_dim() const override { return 1; }
  int action_dim() const override { return 1; }
  void Reset(RandomStream&, Eigen::VectorXd* state) override { (*state)[0] = t_ = 0; }
  StepOutcome Step(const Eigen::VectorXd& action, RandomStream&, Eigen::VectorXd* state) override {
    (*state)[0] = ++t_;
    return {.reward = action[0], .done = t_ == 3};
  }

 private:
  int t_ = 0;
};

// Registers environment `name` (1 state, 1 action) of class Env, once per
// process (per Env).
template <typename Env>
void RegisterOnce(const char* name) {
  static const bool registered = [name] {
    EnvironmentInfo info;
    info.name = name;
    info.state_dim = 1;
    info.action_dim = 1;
    EnvironmentRegistry::Global().Register(
        info, [](const EnvSpec&) -> absl::StatusOr<std::unique_ptr<Environment>> {
          return std::make_unique<Env>();
        });
    return true;
  }();
  (void)registered;
}

void RegisterCounter() { RegisterOnce<StepCountingEnv>("obs-norm-counter"); }

// States 1e100, 1e150, 1e200, ... (finite, but 1e200's square is not); the
// episode ends after step 4.
class GrowingEnv : public Environment {
 public:
  int state_dim() const override { return 1; }
  int action_dim() const override { return 1; }
  void Reset(RandomStream&, Eigen::VectorXd* state) override {
    (*state)[0] = 1e100;
    t_ = 0;
  }
  StepOutcome Step(const Eigen::VectorXd&, RandomStream&, Eigen::VectorXd* state) override {
    (*state)[0] *= 1e50;
    return {.reward = 0.0, .done = ++t_ == 4};
  }

 private:
  int t_ = 0;
};

TEST(ObservationNormRollout, AStateWhoseSquareOverflowsFailsTheEpisodeNamingTheStep) {
  RegisterOnce<GrowingEnv>("obs-norm-growing");
  RolloutProblem problem;
  problem.env = {"obs-norm-growing", {}};
  problem.horizon = 10;
  problem.discount = 1.0;
  problem.obs_norm = ObsNorm::kRunning;
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  ASSERT_TRUE(runner.ok()) << runner.status();
  const Eigen::VectorXd theta = Eigen::VectorXd::Zero(1);
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  // Uncounted, the episode is fine (every state is finite).
  absl::StatusOr<RolloutResult> uncounted = (*runner)->Run(theta, rng, nullptr, nullptr);
  ASSERT_TRUE(uncounted.ok()) << uncounted.status();
  EXPECT_EQ(uncounted->steps, 4);
  // Counted: 1e100^2 + 1e150^2 is finite, 1e200^2 (the state after step 2)
  // is not; FailedPrecondition, the environment's doing, not the worker's.
  ObservationSums sums;
  absl::StatusOr<RolloutResult> counted = (*runner)->Run(theta, rng, nullptr, &sums);
  ASSERT_FALSE(counted.ok());
  EXPECT_EQ(counted.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(counted.status().message(),
            "environment 'obs-norm-growing' produced a state too large to normalize at step 2 "
            "(its sums of squares overflow; obs_norm running)");
  EXPECT_EQ(counted.status().message(), ObservationOverflowMessage("obs-norm-growing", 2));
}

TEST(ObservationNormRollout, CountsWhatThePolicyActsOnAndFeedsItTheNormalizedState) {
  RegisterCounter();
  RolloutProblem problem;
  problem.env = {"obs-norm-counter", {}};
  problem.horizon = 10;
  problem.discount = 1.0;
  problem.obs_norm = ObsNorm::kRunning;
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  ASSERT_TRUE(runner.ok()) << runner.status();
  // The identity policy a = theta * input, theta = 1: the return is the sum
  // of the inputs the policy saw, 0 + 1 + 2 unnormalized.
  const Eigen::VectorXd theta = Eigen::VectorXd::Ones(1);
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  ObservationSums sums;
  absl::StatusOr<RolloutResult> raw = (*runner)->Run(theta, rng, nullptr, &sums);
  ASSERT_TRUE(raw.ok());
  EXPECT_EQ(raw->ret, 3.0);
  EXPECT_EQ(raw->steps, 3);
  EXPECT_EQ(sums.count, 3);  // states 0, 1, 2: the last state (3) ends the episode
  EXPECT_EQ(sums.sum[0], 3.0);
  EXPECT_EQ(sums.sum_squares[0], 5.0);
  // Normalized by mean 1, std 2: inputs -0.5, 0, 0.5.
  ObservationSums totals;
  totals.count = 1;
  totals.sum = Eigen::VectorXd::Constant(1, 1.0);
  totals.sum_squares = Eigen::VectorXd::Constant(1, 5.0);  // var = 5 - 1 = 4
  const ObservationNormalizer normalizer = ObservationNormalizer::FromSums(totals, 1);
  ASSERT_EQ(normalizer.std()[0], 2.0);
  ObservationSums counted;
  absl::StatusOr<RolloutResult> normalized = (*runner)->Run(theta, rng, &normalizer, &counted);
  ASSERT_TRUE(normalized.ok());
  EXPECT_EQ(normalized->ret, 0.0);
  EXPECT_TRUE(counted.SameAs(sums));  // the states as the environment returned them
  // EvaluateSample: train samples carry their sums, test samples none.
  SearchDistribution dist{Eigen::VectorXd::Ones(1), Eigen::VectorXd::Constant(1, 0.1)};
  absl::StatusOr<RolloutResult> train =
      (*runner)->EvaluateSample(dist, Sampling::kIid, SampleKind::kTrain, 0, 0, &normalizer);
  absl::StatusOr<RolloutResult> test =
      (*runner)->EvaluateSample(dist, Sampling::kIid, SampleKind::kTest, 0, 0, &normalizer);
  ASSERT_TRUE(train.ok() && test.ok());
  EXPECT_TRUE(train->obs.SameAs(sums));
  EXPECT_EQ(test->obs.count, 0);
  // A normalizer of another dimension is refused, naming the field.
  const ObservationNormalizer wrong = ObservationNormalizer::Identity(2);
  EXPECT_THAT((*runner)
                  ->EvaluateSample(dist, Sampling::kIid, SampleKind::kTrain, 0, 0, &wrong)
                  .status()
                  .message(),
              HasSubstr("obs_norm: the normalizer has 2 dimensions, the environment's state 1"));
  // Without obs_norm, nothing is counted and no normalizer applies.
  problem.obs_norm = ObsNorm::kNone;
  runner = RolloutRunner::Create(problem);
  ASSERT_TRUE(runner.ok());
  train = (*runner)->EvaluateSample(dist, Sampling::kIid, SampleKind::kTrain, 0, 0, &normalizer);
  ASSERT_TRUE(train.ok());
  EXPECT_EQ(train->obs.count, 0);
}

// lq: its returns depend on every action (mountain car's on whether the
// goal is reached only), so a different input shows in them.
JobSpec NormLqSpec(const std::string& obs_norm) {
  JobRequest request;
  request.env = {"lq", {}};
  request.samples = 12;
  request.iterations = 4;
  request.test_episodes = 5;
  request.test_interval = 2;
  request.seed = 17;
  request.policy.bias = true;
  request.obs_norm = obs_norm;
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request);
  EXPECT_TRUE(spec.ok()) << spec.status();
  return *spec;
}

struct NormTrained {
  std::vector<IterationRecord> records;
  TrainingResult result;
  ObservationSums totals;
};

NormTrained TrainNorm(const JobSpec& spec, int threads) {
  InProcessBackend backend(threads);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(spec, &backend);
  EXPECT_TRUE(trainer.ok()) << trainer.status();
  NormTrained out;
  TrainerState state = (*trainer)->InitialState();
  absl::StatusOr<TrainingResult> result =
      (*trainer)->Run(&state, [&](const IterationRecord& r, const TrainerState&) {
        out.records.push_back(r);
        return absl::OkStatus();
      });
  EXPECT_TRUE(result.ok()) << result.status();
  out.result = *result;
  out.totals = state.obs_totals;
  return out;
}

TEST(ObservationNormTrainer, HistoriesAreTheSameForAnyThreadCountAndDifferFromUnnormalized) {
  const JobSpec spec = NormLqSpec("running");
  ASSERT_EQ(spec.problem.obs_norm, ObsNorm::kRunning);
  const NormTrained one = TrainNorm(spec, 1), four = TrainNorm(spec, 4);
  ASSERT_EQ(one.records.size(), 4u);
  for (size_t k = 0; k < one.records.size(); ++k) {
    for (Eigen::Index n = 0; n < one.records[k].returns.size(); ++n) {
      EXPECT_EQ(one.records[k].returns[n], four.records[k].returns[n]) << k << " " << n;
    }
    EXPECT_EQ(one.records[k].after.eta, four.records[k].after.eta) << k;
    EXPECT_EQ(one.records[k].test_return.has_value(), k % 2 == 0);
    EXPECT_EQ(one.records[k].test_return, four.records[k].test_return) << k;
  }
  EXPECT_EQ(one.result.test_return, four.result.test_return);
  EXPECT_TRUE(one.totals.SameAs(four.totals));
  // Every training state is counted: the environment's steps less the last
  // of each episode that ended early, i.e. at most N T per iteration.
  int64_t steps = 0;
  for (const IterationRecord& r : one.records) steps += r.total_steps;
  EXPECT_GT(one.totals.count, 0);
  EXPECT_LE(one.totals.count, steps);
  EXPECT_GE(one.totals.count, steps - 4 * 12);

  // Iteration 0 normalizes with the identity: its returns are the
  // unnormalized job's; iteration 1 sees other inputs.
  const NormTrained plain = TrainNorm(NormLqSpec("none"), 2);
  EXPECT_EQ(plain.totals.count, 0);
  EXPECT_EQ(one.records[0].returns, plain.records[0].returns);
  EXPECT_NE(one.records[1].returns, plain.records[1].returns);
}

TEST(ObservationNormTrainer, TheResolvedSpecRecordsItAndUnknownNamesAreRefused) {
  EXPECT_EQ(NormLqSpec("").problem.obs_norm, ObsNorm::kNone);
  EXPECT_EQ(RequestFor(NormLqSpec("running")).obs_norm, "running");
  JobRequest request;
  request.env = {"lq", {}};
  request.obs_norm = "batch";
  EXPECT_THAT(ResolveJobSpec(request).status().message(),
              HasSubstr("obs_norm: unknown 'batch'; accepted: none, running"));
  // With normalization an RBF grid without centres is NormalizedRbfGrid,
  // written into the spec (the environment's raw-unit grid and bounds do not
  // apply): 7 centres one standard deviation apart over +-3, widths the
  // spacing times rbf_width.
  request.env = {"mountain-car", {}};
  request.obs_norm = "running";
  request.policy.features = "rbf";
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request);
  ASSERT_TRUE(spec.ok()) << spec.status();
  const std::vector<double> sevens = {-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0};
  EXPECT_EQ(spec->problem.policy.rbf_centers, (std::vector<std::vector<double>>{sevens, sevens}));
  EXPECT_EQ(spec->problem.policy.rbf_widths, (std::vector<double>{1.0, 1.0}));
  EXPECT_EQ(spec->problem.policy.rbf_grid, 0);
  absl::StatusOr<int> dim = ParameterDimension(*spec);
  ASSERT_TRUE(dim.ok()) << dim.status();
  EXPECT_EQ(*dim,
            49 + (spec->problem.policy.bias.value_or(spec->environment.defaults.bias) ? 1 : 0));
  // Binding again (a restart, a resume) keeps the centres.
  JobSpec again = *spec;
  ASSERT_TRUE(BindEnvironment(spec->environment, &again).ok());
  EXPECT_EQ(again.problem.policy.rbf_centers, spec->problem.policy.rbf_centers);
  EXPECT_EQ(again.problem.policy.rbf_widths, spec->problem.policy.rbf_widths);
  // rbf_grid K: K centres over +-3; rbf_width scales the spacing; rbf_widths
  // given are kept.
  request.policy.rbf_grid = 4;
  request.policy.rbf_width = 0.5;
  spec = ResolveJobSpec(request);
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->problem.policy.rbf_centers[1], (std::vector<double>{-3.0, -1.0, 1.0, 3.0}));
  EXPECT_EQ(spec->problem.policy.rbf_widths, (std::vector<double>{1.0, 1.0}));
  request.policy.rbf_widths = {0.25, 4.0};
  spec = ResolveJobSpec(request);
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->problem.policy.rbf_widths, (std::vector<double>{0.25, 4.0}));
  request.policy.rbf_widths.clear();
  request.policy.rbf_width.reset();
  // Its limits are RbfGridFromBounds': 4096^2 kernels are too many.
  request.policy.rbf_grid = 4096;
  EXPECT_THAT(ResolveJobSpec(request).status().message(),
              HasSubstr("policy.rbf_grid: 4096 centres in each of 2 dimensions is more than"));
  // Centres given (in normalized units) are the user's.
  request.policy.rbf_grid.reset();
  request.policy.rbf_centers = {{-1.0, 1.0}, {-1.0, 1.0}};
  spec = ResolveJobSpec(request);
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->problem.policy.rbf_centers, request.policy.rbf_centers);
  EXPECT_TRUE(spec->problem.policy.rbf_widths.empty());
}

// features "auto" (--preset field's): resolved at binding into the
// normalized grid when it has at most kAutoRbfMaxKernels kernels, else the
// identity; for an MLP the identity; without normalization the grid over the
// bounds when there is one.
TEST(ObservationNormJobSpec, AutoFeaturesAreASmallGridOrTheState) {
  const auto bounded = [](int state_dim, double bound) {
    EnvironmentInfo info;
    info.name = "auto-features";
    info.state_dim = state_dim;
    info.action_dim = 1;
    info.observation_low.assign(state_dim, -bound);
    info.observation_high.assign(state_dim, bound);
    return info;
  };
  const auto resolve = [](const EnvironmentInfo& info, const std::string& obs_norm,
                          const std::string& kind = "linear") {
    JobRequest request;
    request.env = {info.name, {}};
    request.obs_norm = obs_norm;
    request.policy.kind = kind;
    if (kind == "mlp") request.policy.hidden = {4};
    request.policy.features = kAutoFeatures;
    request.policy.bias = true;
    absl::StatusOr<JobSpec> spec = ResolveJobSpec(request, &info);
    EXPECT_TRUE(spec.ok()) << spec.status();
    return spec.ok() ? spec->problem.policy : PolicySpec();
  };
  const EnvironmentInfo three = bounded(3, 2.0);
  // 3 dimensions: 7^3 = 343 <= 512 kernels, over +-3 normalized units.
  const PolicySpec grid = resolve(three, "running");
  EXPECT_EQ(grid.features, "rbf");
  ASSERT_EQ(grid.rbf_centers.size(), 3u);
  EXPECT_EQ(grid.rbf_centers[2].size(), 7u);
  EXPECT_EQ(grid.rbf_centers[2].front(), -3.0);
  absl::StatusOr<int> d = PolicyDimension(grid, three);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(*d, 343 + 1);
  // 4 dimensions: 2,401 kernels are too many; the state itself (and bias).
  const EnvironmentInfo four = bounded(4, std::numeric_limits<double>::infinity());
  const PolicySpec identity = resolve(four, "running");
  EXPECT_EQ(identity.features, "identity");
  EXPECT_TRUE(identity.rbf_centers.empty());
  d = PolicyDimension(identity, four);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(*d, 4 + 1);
  // An MLP makes its own features.
  EXPECT_EQ(resolve(three, "running", "mlp").features, "identity");
  // Without normalization: the grid over finite bounds (5^3 = 125 kernels,
  // in raw units, written out as the bound spec's centres and widths), the
  // identity over infinite ones.
  const PolicySpec raw = resolve(three, "none");
  EXPECT_EQ(raw.features, "rbf");
  ASSERT_EQ(raw.rbf_centers.size(), 3u);
  for (const std::vector<double>& grid : raw.rbf_centers) EXPECT_EQ(grid.size(), 5u);
  EXPECT_EQ(raw.rbf_widths.size(), 3u);
  d = PolicyDimension(raw, three);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(*d, 125 + 1);
  EXPECT_EQ(resolve(four, "none").features, "identity");
}

}  // namespace
}  // namespace rpgpe
