// MLP policies end to end in process: a small MLP learns on lq through the
// Trainer, and a d ~ 1e6 MLP can be built, sampled and run without training.
#include <Eigen/Core>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>

#include "common/job_spec.h"
#include "common/policy.h"
#include "common/rollout.h"
#include "common/rollout_backend.h"
#include "common/search_distribution.h"
#include "common/trainer.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

JobSpec LqMlpSpec() {
  JobSpec spec;
  spec.problem.env.name = "lq";
  spec.problem.policy.kind = "mlp";
  spec.problem.policy.hidden = {8};  // 1 -> 8 -> 1: d = 16 + 9 = 25
  // |a| <= 1: eta0 ~ N(0, I) otherwise gives actions of a few units, where
  // the reward exp(-a^2/2) + 1 is flat and the gradient signal weak. (Seeds
  // 1, 2, 3 improve by 2.7, 3.0, 1.9 over 30 iterations; linear output
  // layers by only 0.6 to 1.4.)
  spec.problem.policy.output_tanh_scale = 1.0;
  spec.problem.horizon = 10;
  spec.problem.discount = 0.99;
  spec.problem.seed = 1;
  spec.method = Method::kRPgpeOb;
  spec.samples = 20;
  spec.iterations = 30;
  spec.test_episodes = 0;  // measured below
  return spec;
}

TEST(MlpTraining, SmallMlpImprovesOnLq) {
  InProcessBackend backend(2);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(LqMlpSpec(), &backend);
  ASSERT_TRUE(trainer.ok()) << trainer.status();
  ASSERT_EQ((*trainer)->num_params(), 25);
  TrainerState state = (*trainer)->InitialState();
  const SearchDistribution initial = state.dist;
  absl::StatusOr<TrainingResult> result = (*trainer)->Run(
      &state, [](const IterationRecord&, const TrainerState&) { return absl::OkStatus(); });
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->iterations, 30);

  // Is the improvement real or test-episode noise? On lq every reward is
  // exp(-s^2/2 - a^2/2) + 1 in (1, 2], so a return lies in [S, 2S] with
  // S = sum_{t<10} 0.99^t = 9.562: a range of width S whatever the policy.
  // Test episodes are i.i.d. (theta, rollout) draws, so by Hoeffding the mean
  // of n of them is within eps = S sqrt(ln(2 / delta) / (2n)) of J(rho) with
  // probability >= 1 - delta. n = 5000, delta = 1e-6: eps = 0.364. Requiring
  // the two estimates to differ by more than 2 eps = 0.73 (we ask for 1.0)
  // makes "J did not improve" have probability < 2e-6 given what we observe.
  constexpr int kEpisodes = 5000;
  absl::StatusOr<double> before = (*trainer)->TestReturn(initial, 0, kEpisodes);
  absl::StatusOr<double> after = (*trainer)->TestReturn(result->dist, 30, kEpisodes);
  ASSERT_TRUE(before.ok()) << before.status();
  ASSERT_TRUE(after.ok()) << after.status();
  std::printf("lq mlp {8}: test return %.4f -> %.4f (%d episodes each)\n", *before, *after,
              kEpisodes);
  EXPECT_GT(*after, *before + 1.0);
}

// hidden {1000, 1000} on mountain-car's 12 RBF features: d = 1'015'001.
TEST(MlpScale, MillionParameterMlpBuildsSamplesAndActs) {
  JobSpec spec;
  spec.problem.env.name = "mountain-car";
  spec.problem.policy.kind = "mlp";
  spec.problem.policy.hidden = {1000, 1000};
  spec.problem.horizon = 40;
  spec.problem.discount = 0.95;
  spec.problem.seed = 3;
  spec.iterations = 0;
  InProcessBackend backend(1);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(spec, &backend);
  ASSERT_TRUE(trainer.ok()) << trainer.status();
  constexpr int kD = (12 * 1000 + 1000) + (1000 * 1000 + 1000) + (1000 * 1 + 1);
  ASSERT_EQ((*trainer)->num_params(), kD);
  const TrainerState state = (*trainer)->InitialState();
  ASSERT_EQ(state.dist.dim(), kD);

  // One theta the way the rollout workers draw it.
  Eigen::VectorXd theta(kD);
  SampleTheta(state.dist, spec.problem.seed, 0, 0, Sampling::kIid, StreamId::kParameterNoise,
              theta);
  EXPECT_TRUE(theta.allFinite());
  EXPECT_NE(theta, state.dist.eta);

  absl::StatusOr<std::unique_ptr<Policy>> policy = MakePolicy(spec.problem.policy, "mountain-car");
  ASSERT_TRUE(policy.ok()) << policy.status();
  ASSERT_EQ((*policy)->num_params(), kD);
  Eigen::VectorXd action(1);
  const Eigen::Vector2d s(-0.5, 0.1);
  (*policy)->Act(theta, s, &action);  // warms the thread's scratch
  constexpr int kActs = 20;
  const auto start = std::chrono::steady_clock::now();
  for (int i = 0; i < kActs; ++i) (*policy)->Act(theta, s, &action);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::printf("d = %d: Act %.3f ms\n", kD, 1e3 * seconds / kActs);
  EXPECT_TRUE(action.allFinite());

  // A whole episode through the rollout path (not training).
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(spec.problem);
  ASSERT_TRUE(runner.ok()) << runner.status();
  absl::StatusOr<RolloutResult> rollout =
      (*runner)->EvaluateSample(state.dist, Sampling::kIid, SampleKind::kTrain, 0, 0);
  ASSERT_TRUE(rollout.ok()) << rollout.status();
  EXPECT_GE(rollout->steps, 1);
  EXPECT_TRUE(std::isfinite(rollout->ret));
}

}  // namespace
}  // namespace rpgpe
