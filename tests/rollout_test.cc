// RolloutRunner and InProcessBackend: determinism of EvaluateSample, the
// streams it uses, thread-count independence, non-finite environments and
// problem validation.
#include "common/rollout.h"

#include <Eigen/Core>
#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "common/environment.h"
#include "common/random.h"
#include "common/rollout_backend.h"
#include "common/search_distribution.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

// State stays 1; with the identity policy the action is theta. The reward is
// 1 per step until step fail_step(a) = 1 + floor(10 a) mod 4 when a > 0.5,
// where it is NaN; episodes with a <= 0.5 never fail.
class FailsForLargeActions : public Environment {
 public:
  int state_dim() const override { return 1; }
  int action_dim() const override { return 1; }
  void Reset(RandomStream&, Eigen::VectorXd* state) override {
    (*state)[0] = 1.0;
    step_ = 0;
  }
  StepOutcome Step(const Eigen::VectorXd& action, RandomStream&, Eigen::VectorXd*) override {
    ++step_;
    const double a = action[0];
    if (a > 0.5 && step_ == FailStep(a)) return {.reward = NAN, .done = false};
    return {.reward = 1.0, .done = false};
  }
  static int FailStep(double a) { return 1 + static_cast<int>(std::floor(10.0 * a)) % 4; }

 private:
  int step_ = 0;
};

// Like FailsForLargeActions, but the state becomes infinite at step 2.
class StateBlowsUp : public Environment {
 public:
  int state_dim() const override { return 1; }
  int action_dim() const override { return 1; }
  void Reset(RandomStream&, Eigen::VectorXd* state) override {
    (*state)[0] = 1.0;
    step_ = 0;
  }
  StepOutcome Step(const Eigen::VectorXd&, RandomStream&, Eigen::VectorXd* state) override {
    if (++step_ == 2) (*state)[0] = INFINITY;
    return {.reward = 0.0, .done = false};
  }

 private:
  int step_ = 0;
};

template <typename Env>
void RegisterFake(const std::string& name) {
  EnvironmentInfo info;
  info.name = name;
  info.state_dim = 1;
  info.action_dim = 1;
  EnvironmentRegistry::Global().Register(
      info, [](const EnvSpec&) -> absl::StatusOr<std::unique_ptr<Environment>> {
        return std::make_unique<Env>();
      });
}

void RegisterFakes() {
  static const bool registered = [] {
    RegisterFake<FailsForLargeActions>("fails-for-large-actions");
    RegisterFake<StateBlowsUp>("state-blows-up");
    return true;
  }();
  (void)registered;
}

RolloutProblem LqProblem() {
  RolloutProblem problem;
  problem.env = {"lq", {}};
  problem.horizon = 10;
  problem.discount = 0.99;
  problem.seed = 12345;
  return problem;
}

RolloutProblem CarProblem() {
  RolloutProblem problem;
  problem.env = {"mountain-car", {}};
  problem.horizon = 40;
  problem.discount = 0.95;
  problem.seed = 99;
  return problem;
}

SearchDistribution Dist(int d, double eta, double tau) {
  return {Eigen::VectorXd::Constant(d, eta), Eigen::VectorXd::Constant(d, tau)};
}

std::unique_ptr<RolloutRunner> Runner(const RolloutProblem& problem) {
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  EXPECT_TRUE(runner.ok()) << runner.status();
  return runner.ok() ? *std::move(runner) : nullptr;
}

TEST(RolloutRunner, EvaluateSampleIsRunWithTheRegeneratedThetaAndStream) {
  const RolloutProblem problem = LqProblem();
  auto runner = Runner(problem);
  const SearchDistribution dist = Dist(1, -0.8, 0.5);
  struct Case {
    Sampling sampling;
    SampleKind kind;
    StreamId theta_stream;
    StreamId rollout_stream;
    Sampling effective_sampling;
  };
  const Case cases[] = {
      {Sampling::kIid, SampleKind::kTrain, StreamId::kParameterNoise, StreamId::kRollout,
       Sampling::kIid},
      {Sampling::kSymmetric, SampleKind::kTrain, StreamId::kParameterNoise, StreamId::kRollout,
       Sampling::kSymmetric},
      // Test episodes ignore the sampling scheme.
      {Sampling::kSymmetric, SampleKind::kTest, StreamId::kTestParameter, StreamId::kTestRollout,
       Sampling::kIid},
  };
  for (const Case& c : cases) {
    for (int64_t index : {0, 1, 2, 7}) {
      const int64_t iteration = 3;
      Eigen::VectorXd theta(1);
      SampleTheta(dist, problem.seed, iteration, index, c.effective_sampling, c.theta_stream,
                  theta);
      RandomStream rng(problem.seed, iteration, index, c.rollout_stream);
      absl::StatusOr<RolloutResult> manual = runner->Run(theta, rng);
      ASSERT_TRUE(manual.ok()) << manual.status();

      absl::StatusOr<RolloutResult> first =
          runner->EvaluateSample(dist, c.sampling, c.kind, iteration, index);
      absl::StatusOr<RolloutResult> again =
          Runner(problem)->EvaluateSample(dist, c.sampling, c.kind, iteration, index);
      ASSERT_TRUE(first.ok()) << first.status();
      ASSERT_TRUE(again.ok()) << again.status();
      EXPECT_EQ(first->ret, manual->ret) << index;
      EXPECT_EQ(first->steps, manual->steps);
      EXPECT_EQ(again->ret, first->ret);
      EXPECT_EQ(again->steps, first->steps);
    }
  }
  // Different cells give different returns (the lq task is stochastic).
  EXPECT_NE(runner->EvaluateSample(dist, Sampling::kIid, SampleKind::kTrain, 0, 0)->ret,
            runner->EvaluateSample(dist, Sampling::kIid, SampleKind::kTrain, 0, 1)->ret);
  EXPECT_NE(runner->EvaluateSample(dist, Sampling::kIid, SampleKind::kTrain, 0, 0)->ret,
            runner->EvaluateSample(dist, Sampling::kIid, SampleKind::kTest, 0, 0)->ret);
}

TEST(RolloutRunner, RejectsMismatchedDimensions) {
  auto runner = Runner(CarProblem());
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  EXPECT_EQ(runner->Run(Eigen::VectorXd::Zero(3), rng).status().code(),
            absl::StatusCode::kInvalidArgument);
  absl::Status status =
      runner->EvaluateSample(Dist(3, 0.0, 1.0), Sampling::kIid, SampleKind::kTrain, 0, 0).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("dist: "));
}

std::vector<RolloutResult> EvaluateOrDie(InProcessBackend& backend, const RolloutBatch& batch) {
  absl::StatusOr<std::vector<RolloutResult>> results = backend.Evaluate(batch);
  EXPECT_TRUE(results.ok()) << results.status();
  return results.ok() ? *std::move(results) : std::vector<RolloutResult>{};
}

TEST(InProcessBackend, ResultsAreBitIdenticalForAnyThreadCount) {
  for (const RolloutProblem& problem : {LqProblem(), CarProblem()}) {
    const int d = Runner(problem)->num_params();
    const SearchDistribution dist = Dist(d, 0.3, 2.0);
    for (SampleKind kind : {SampleKind::kTrain, SampleKind::kTest}) {
      RolloutBatch batch{.problem = &problem,
                         .dist = &dist,
                         .sampling = Sampling::kSymmetric,
                         .kind = kind,
                         .iteration = 4,
                         .begin = 5,
                         .end = 42};
      std::vector<std::vector<RolloutResult>> by_threads;
      for (int threads : {1, 2, 4}) {
        InProcessBackend backend(threads);
        by_threads.push_back(EvaluateOrDie(backend, batch));
      }
      auto runner = Runner(problem);
      for (const std::vector<RolloutResult>& results : by_threads) {
        ASSERT_EQ(results.size(), 37u);
        for (size_t i = 0; i < results.size(); ++i) {
          const RolloutResult expected =
              *runner->EvaluateSample(dist, batch.sampling, kind, batch.iteration, 5 + i);
          EXPECT_EQ(results[i].ret, expected.ret) << i;
          EXPECT_EQ(results[i].steps, expected.steps) << i;
          EXPECT_EQ(results[i].ret, by_threads[0][i].ret) << i;
        }
      }
    }
  }
}

TEST(InProcessBackend, NonFiniteRewardFailsWithTheLowestFailingSample) {
  RegisterFakes();
  RolloutProblem problem;
  problem.env = {"fails-for-large-actions", {}};
  problem.horizon = 10;
  problem.discount = 0.9;
  problem.seed = 5;
  const SearchDistribution dist = Dist(1, 0.0, 1.0);
  RolloutBatch batch{.problem = &problem, .dist = &dist, .iteration = 2, .begin = 0, .end = 64};

  // The lowest index whose theta > 0.5 fails, at step FailStep(theta).
  int expected_step = 0;
  for (int64_t i = batch.begin; i < batch.end && expected_step == 0; ++i) {
    Eigen::VectorXd theta(1);
    SampleTheta(dist, problem.seed, batch.iteration, i, Sampling::kIid, StreamId::kParameterNoise,
                theta);
    if (theta[0] > 0.5) expected_step = FailsForLargeActions::FailStep(theta[0]);
  }
  ASSERT_NE(expected_step, 0);
  const std::string expected =
      "environment 'fails-for-large-actions' produced a non-finite reward at step " +
      std::to_string(expected_step) + " (theta may be too large)";
  for (int threads : {1, 2, 4, 8}) {
    InProcessBackend backend(threads);
    absl::StatusOr<std::vector<RolloutResult>> results = backend.Evaluate(batch);
    EXPECT_EQ(results.status().code(), absl::StatusCode::kFailedPrecondition) << threads;
    EXPECT_EQ(results.status().message(), expected) << threads;
  }
}

TEST(RolloutRunner, NonFiniteStateFailsNamingTheStep) {
  RegisterFakes();
  RolloutProblem problem;
  problem.env = {"state-blows-up", {}};
  auto runner = Runner(problem);
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  absl::Status status = runner->Run(Eigen::VectorXd::Zero(1), rng).status();
  EXPECT_EQ(status.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(status.message(),
            "environment 'state-blows-up' produced a non-finite state at step 2 (theta may be too "
            "large)");
}

TEST(InProcessBackend, ValidatesTheBatch) {
  InProcessBackend backend(2);
  const RolloutProblem problem = LqProblem();
  const SearchDistribution dist = Dist(1, 0.0, 1.0);
  RolloutBatch batch{.problem = &problem, .dist = &dist, .begin = 3, .end = 3};
  absl::StatusOr<std::vector<RolloutResult>> empty = backend.Evaluate(batch);
  ASSERT_TRUE(empty.ok()) << empty.status();
  EXPECT_TRUE(empty->empty());

  batch.end = 2;
  EXPECT_EQ(backend.Evaluate(batch).status().code(), absl::StatusCode::kInvalidArgument);
  batch.end = 4;
  batch.problem = nullptr;
  EXPECT_EQ(backend.Evaluate(batch).status().code(), absl::StatusCode::kInvalidArgument);
  batch.problem = &problem;
  batch.dist = nullptr;
  EXPECT_EQ(backend.Evaluate(batch).status().code(), absl::StatusCode::kInvalidArgument);
  const SearchDistribution bad = Dist(1, 0.0, -1.0);
  batch.dist = &bad;
  EXPECT_THAT(backend.Evaluate(batch).status().message(), HasSubstr("tau[0]"));
  RolloutProblem bad_problem = problem;
  bad_problem.horizon = 0;
  batch.dist = &dist;
  batch.problem = &bad_problem;
  EXPECT_EQ(backend.Evaluate(batch).status().message(), "horizon: must be in [1, 1000000], got 0");
}

TEST(RolloutRunner, ValidatesHorizonAndDiscount) {
  RolloutProblem problem = LqProblem();
  const auto message = [&problem] {
    return std::string(RolloutRunner::Create(problem).status().message());
  };
  problem.horizon = 0;
  EXPECT_EQ(RolloutRunner::Create(problem).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(message(), "horizon: must be in [1, 1000000], got 0");
  problem.horizon = 1000001;
  EXPECT_EQ(message(), "horizon: must be in [1, 1000000], got 1000001");
  problem.horizon = 1000000;
  EXPECT_TRUE(RolloutRunner::Create(problem).ok());
  problem.horizon = 10;
  problem.discount = 1.5;
  EXPECT_EQ(message(), "discount: must be in (0, 1], got 1.5");
  problem.discount = 0.0;
  EXPECT_EQ(message(), "discount: must be in (0, 1], got 0");
  problem.discount = NAN;
  EXPECT_EQ(message(), "discount: must be in (0, 1], got nan");
  problem.discount = 1.0;
  EXPECT_TRUE(RolloutRunner::Create(problem).ok());
  problem.env.name = "nowhere";
  EXPECT_THAT(message(), HasSubstr("env.name: unknown 'nowhere'"));
  problem.env = {"lq", {}};
  problem.policy.kind = "mlp";
  EXPECT_THAT(message(), HasSubstr("policy.kind"));
}

TEST(RolloutRunner, DiscountedReturnOverTheFullHorizon) {
  // lq with noise 0 and theta = -1: s_2 = 0, so r_1 = exp(-s1^2) + 1 and
  // r_t = 2 for t >= 2.
  RolloutProblem problem = LqProblem();
  problem.env.params = {{"noise", 0.0}};
  problem.horizon = 5;
  problem.discount = 0.5;
  auto runner = Runner(problem);
  RandomStream probe(1, 0, 0, StreamId::kRollout);
  const double s1 = probe.Normal();
  RandomStream rng(1, 0, 0, StreamId::kRollout);
  absl::StatusOr<RolloutResult> result = runner->Run(Eigen::VectorXd::Constant(1, -1.0), rng);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->steps, 5);
  EXPECT_NEAR(result->ret, std::exp(-s1 * s1) + 1.0 + 2.0 * (0.5 + 0.25 + 0.125 + 0.0625), 1e-14);
}

}  // namespace
}  // namespace rpgpe
