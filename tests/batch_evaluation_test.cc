// BatchEvaluation alone, on fakes of everything it runs on
// (tests/support/batch_evaluation_fakes.h). No thread and no registry: each
// test drives the steps and reads what the evaluation credited, blamed,
// quarantined and released. Splitting, answers, errors, hedges and
// deadlines here; verification in tests/batch_verification_test.cc.
#include "server/batch_evaluation.h"

#include <chrono>
#include <cstdint>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/support/batch_evaluation_fakes.h"

namespace rpgpe {
namespace batch_evaluation_test {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;
using ::testing::Pair;

TEST_F(BatchEvaluationTest, AnAnswerIsCreditedTimedAndItsSlotReleased) {
  slots_.Add("w1");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 1u);
  EXPECT_EQ(client_.sends[0].timeout_ms, 7'000);  // the slack alone (no budget)
  EXPECT_EQ(slots_.load("w1"), 1);
  clock_.Advance(250);
  client_.Answer(0);
  EXPECT_EQ(evaluation->DrainCompletions(), 1);
  EXPECT_TRUE(evaluation->complete());
  EXPECT_EQ(slots_.load("w1"), 0);
  EXPECT_THAT(slots_.credited, ElementsAre(Pair("w1", 10)));
  EXPECT_THAT(slots_.blamed, IsEmpty());
  EXPECT_EQ(ledger_->stats().attempts, 1);
  EXPECT_EQ(ledger_->attempt_seconds().Read().count, 1u);
}

// Answers every attempt at once, inside Send (as the WorkerChannel contract
// allows), claiming `worker_micros` of the worker's own time.
class InstantClient : public WorkerClient {
 public:
  explicit InstantClient(int64_t worker_micros) : worker_micros_(worker_micros) {}
  std::unique_ptr<PendingChunk> Send(const WorkerEntry&, const std::string&,
                                     const RolloutBatch& chunk, int64_t, ChunkDone done) override {
    done(ChunkReply(ScriptedClient::Results(chunk.begin, chunk.end), worker_micros_));
    return std::make_unique<Nothing>();
  }

 private:
  class Nothing : public PendingChunk {
   public:
    void Cancel() override {}
  };
  const int64_t worker_micros_;
};

TEST_F(BatchEvaluationTest, TheBatchsPhasesAddUpToItsTimeWhateverTheWorkerClaims) {
  slots_.Add("w1");
  slots_.Add("w2");
  // An absurd claim (about 146,000 years), answered before Send returns: the
  // round trip counts as 0, and the worker's time is never more than it.
  InstantClient client(std::numeric_limits<int64_t>::max() / 2);
  std::unique_ptr<BatchEvaluation> evaluation = Make({}, &client);
  EXPECT_FALSE(evaluation->timing().valid);  // nothing before Run succeeds
  const auto start = std::chrono::steady_clock::now();
  absl::StatusOr<std::vector<RolloutResult>> results = evaluation->Run(nullptr, nullptr);
  const double wall =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  ASSERT_TRUE(results.ok()) << results.status();
  const BatchEvaluation::Timing& t = evaluation->timing();
  ASSERT_TRUE(t.valid);
  EXPECT_EQ(t.worker, 0.0);
  EXPECT_EQ(t.wire, 0.0);
  EXPECT_GE(t.dispatch, 0.0);
  EXPECT_GE(t.wake, 0.0);
  EXPECT_LE(t.dispatch + t.wire + t.worker + t.wake, wall);
}

TEST_F(BatchEvaluationTest, AMalformedAnswerIsBlamedAndTheChunkGoesToAnotherWorker) {
  slots_.Add("w1");
  slots_.Add("w2");
  options_.chunks_per_worker = 1;
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_EQ(evaluation->chunks().size(), 2u);
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 2u);
  const std::string first = client_.sends[0].worker_id;
  client_.Finish(0, std::vector<RolloutResult>(1));  // one result for five samples
  evaluation->DrainCompletions();
  ASSERT_EQ(slots_.blamed.size(), 1u);
  EXPECT_EQ(slots_.blamed[0].first, first);
  EXPECT_THAT(slots_.blamed[0].second, HasSubstr("returned 1 results for 5 samples"));
  EXPECT_EQ(ledger_->stats().blamed, 1);
  client_.Answer(1);
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->SendChunks());  // chunk 0 again, not to the worker at fault
  ASSERT_EQ(client_.sends.size(), 3u);
  EXPECT_NE(client_.sends[2].worker_id, first);
  EXPECT_EQ(ledger_->stats().retries, 1);
  client_.Answer(2);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  EXPECT_EQ(slots_.total_load(), 0);
}

// The job's descriptor bounds every reward to [0, 1]; T = 10, gamma = 1: an
// honest return is in [0, 10] (ReturnBounds, plus a rounding slack).
TEST_F(BatchEvaluationTest, AReturnOutsideTheRewardRangesBoundsIsBlamedAndResent) {
  slots_.Add("w1");
  slots_.Add("w2");
  problem_.horizon = 10;
  problem_.discount = 1.0;
  EnvironmentInfo environment;
  environment.name = "ranged";
  environment.reward_min = 0.0;
  environment.reward_max = 1.0;
  EvaluateOptions evaluate;
  evaluate.environment = &environment;
  std::unique_ptr<BatchEvaluation> evaluation = Make(evaluate);
  ASSERT_TRUE(evaluation->Split());
  ASSERT_EQ(evaluation->chunks().size(), 2u);
  ASSERT_TRUE(evaluation->SendChunks());
  const std::string first = client_.sends[0].worker_id;
  // Samples [0, 5): one just past the bound (10 plus far more than the slack).
  std::vector<RolloutResult> huge = ScriptedClient::Results(0, 5);
  huge[3].ret = 10.001;
  client_.Finish(0, huge);
  evaluation->DrainCompletions();
  ASSERT_EQ(slots_.blamed.size(), 1u);
  EXPECT_EQ(slots_.blamed[0].first, first);
  EXPECT_THAT(slots_.blamed[0].second, HasSubstr("implausible return (10.001) for sample 3"));
  EXPECT_THAT(slots_.blamed[0].second, HasSubstr("[0, 10]"));
  // Samples [5, 10): 10 exactly (every reward at its bound) is plausible.
  std::vector<RolloutResult> at_bound = ScriptedClient::Results(5, 10);
  at_bound[4].ret = 10.0;
  client_.Finish(1, at_bound);
  evaluation->DrainCompletions();
  EXPECT_EQ(slots_.blamed.size(), 1u);
  ASSERT_TRUE(evaluation->SendChunks());  // chunk 0 again, not to the worker at fault
  ASSERT_EQ(client_.sends.size(), 3u);
  EXPECT_NE(client_.sends[2].worker_id, first);
  client_.Answer(2);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
}

TEST_F(BatchEvaluationTest, WithoutARewardRangeAHugeFiniteReturnIsWellFormed) {
  slots_.Add("w1");
  EnvironmentInfo environment;  // no range: -inf, +inf
  environment.name = "unranged";
  const std::vector<const EnvironmentInfo*> descriptors = {nullptr, &environment};
  for (const EnvironmentInfo* e : descriptors) {
    client_.sends.clear();
    slots_.blamed.clear();
    EvaluateOptions evaluate;
    evaluate.environment = e;
    std::unique_ptr<BatchEvaluation> evaluation = Make(evaluate);
    ASSERT_TRUE(evaluation->Split());
    ASSERT_TRUE(evaluation->SendChunks());
    std::vector<RolloutResult> huge = ScriptedClient::Results(0, 10);
    for (size_t i = 0; i < huge.size(); ++i) huge[i].ret = 1e150 * static_cast<double>(i + 1);
    client_.Finish(0, huge);
    evaluation->DrainCompletions();
    EXPECT_TRUE(evaluation->complete());
    EXPECT_THAT(slots_.blamed, IsEmpty());
  }
}

TEST_F(BatchEvaluationTest, AnErrorOneWorkerReportsIsBlamedOnItWhenAnotherAnswers) {
  slots_.Add("w1");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Finish(0, absl::FailedPreconditionError("env exploded"));
  evaluation->DrainCompletions();
  EXPECT_THAT(slots_.blamed, IsEmpty());  // not decided yet
  slots_.Add("w2");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 2u);
  EXPECT_EQ(client_.sends[1].worker_id, "w2");
  client_.Answer(1);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  ASSERT_EQ(slots_.blamed.size(), 1u);
  EXPECT_EQ(slots_.blamed[0].first, "w1");
  EXPECT_THAT(slots_.blamed[0].second, HasSubstr("that worker w2 answered"));
}

TEST_F(BatchEvaluationTest, AnErrorReproducedOnTwoWorkersFailsTheBatchAndBlamesNobody) {
  slots_.Add("w1");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Finish(0, absl::FailedPreconditionError("env exploded"));
  evaluation->DrainCompletions();
  slots_.Add("w2");
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Finish(1, absl::FailedPreconditionError("env exploded"));
  evaluation->DrainCompletions();
  EXPECT_EQ(evaluation->failure().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(evaluation->failure().message(), HasSubstr("reproduced on workers w1 and w2"));
  EXPECT_THAT(slots_.blamed, IsEmpty());
}

TEST_F(BatchEvaluationTest, ALoneWorkersErrorFailsTheBatchOnlyAfterTheLoneFailureWait) {
  slots_.Add("w1");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Finish(0, absl::FailedPreconditionError("env exploded"));
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->SendChunks());  // stuck: waits for another worker
  clock_.Advance(499);
  EXPECT_FALSE(evaluation->SendChunks());
  EXPECT_TRUE(evaluation->failure().ok());
  clock_.Advance(1);
  EXPECT_FALSE(evaluation->SendChunks());
  EXPECT_EQ(evaluation->failure().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(evaluation->failure().message(),
              HasSubstr("failed on every available worker, and no other worker came within 500 "
                        "ms"));
  EXPECT_EQ(client_.sends.size(), 1u);
}

TEST_F(BatchEvaluationTest, AttemptsOnAWorkerThatBecameUnusableAreAbandonedAndNotBlamed) {
  slots_.Add("w1");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  evaluation->AbandonGoneWorkers();  // nothing changed
  EXPECT_FALSE(*client_.sends[0].cancelled);
  slots_.MakeUnusable("w1");
  slots_.Add("w2");
  evaluation->AbandonGoneWorkers();
  EXPECT_TRUE(*client_.sends[0].cancelled);
  client_.Finish(0, absl::CancelledError("cancelled"));
  evaluation->DrainCompletions();
  EXPECT_EQ(evaluation->chunks()[0].failed_attempts, 0);
  EXPECT_THAT(slots_.blamed, IsEmpty());
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "w2");
}

TEST_F(BatchEvaluationTest, AStragglerIsHedgedOnAnotherWorkerOnceTheClockSaysSo) {
  options_.hedge = true;
  options_.outruns_per_blame = 1;  // blamed at its first outrun
  options_.min_hedge_ms = 100;
  options_.hedge_factor = 4.0;
  slots_.Add("w1");
  slots_.Add("w2");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 2u);
  clock_.Advance(10);
  client_.Answer(0);  // the median chunk time: 10 ms
  evaluation->DrainCompletions();
  clock_.Advance(89);  // chunk 1 has run 99 ms: under max(100, 4 x 10)
  EXPECT_EQ(evaluation->HedgeStragglers(), 0);
  clock_.Advance(1);
  EXPECT_EQ(evaluation->HedgeStragglers(), 1);
  ASSERT_EQ(client_.sends.size(), 3u);
  EXPECT_NE(client_.sends[2].worker_id, client_.sends[1].worker_id);
  EXPECT_EQ(ledger_->stats().hedges, 1);
  client_.Answer(2);  // the hedge wins; the straggler is cancelled
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  EXPECT_TRUE(*client_.sends[1].cancelled);
  client_.Finish(1, absl::CancelledError("cancelled"));
  evaluation->DrainCompletions();
  EXPECT_EQ(evaluation->running(), 0);
  EXPECT_EQ(slots_.total_load(), 0);
  // The straggler, outrun by its hedge while still silent, is blamed (every
  // outruns_per_blame outruns in a row; here every one).
  ASSERT_EQ(slots_.blamed.size(), 1u);
  EXPECT_EQ(slots_.blamed[0].first, client_.sends[1].worker_id);
  EXPECT_THAT(slots_.blamed[0].second, HasSubstr("(hedged; 1 outrun in a row)"));
  EXPECT_THAT(slots_.blamed_jobs, ElementsAre("job-1"));
}

TEST_F(BatchEvaluationTest, AHedgeThatLosesIsNotBlamed) {
  options_.hedge = true;
  options_.min_hedge_ms = 100;
  slots_.Add("w1");
  slots_.Add("w2");
  slots_.Add("w3");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 3u);
  clock_.Advance(10);
  client_.Answer(0);
  evaluation->DrainCompletions();
  clock_.Advance(100);
  ASSERT_GE(evaluation->HedgeStragglers(), 1);
  ASSERT_GE(client_.sends.size(), 4u);
  client_.Answer(1);  // the original answers first: the hedge on another worker loses
  evaluation->DrainCompletions();
  EXPECT_THAT(slots_.blamed, IsEmpty());
}

TEST_F(BatchEvaluationTest, BeforeTheFirstAnswerTheJobsKnownCostSetsTheHedgeTime) {
  options_.hedge = true;
  options_.min_hedge_ms = 100;
  options_.hedge_factor = 4.0;
  slots_.Add("w1");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ledger_->RecordAnswer("job-1", /*took_ms=*/50, /*samples=*/5);  // 10 ms a sample
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 1u);
  slots_.Add("w2");  // free to hedge on
  // One chunk of 10 samples: 100 ms expected, hedged after max(100, 4 x 100)
  // ms although no chunk of this batch has answered yet.
  clock_.Advance(399);
  EXPECT_EQ(evaluation->HedgeStragglers(), 0);
  clock_.Advance(1);
  EXPECT_EQ(evaluation->HedgeStragglers(), 1);
  ASSERT_EQ(client_.sends.size(), 2u);
  EXPECT_EQ(client_.sends[1].worker_id, "w2");
}

TEST_F(BatchEvaluationTest, AMissedDeadlineIsBlamedOnlyWhenAnotherWorkerAnswersTheChunk) {
  slots_.Add("w1");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Finish(0, absl::DeadlineExceededError("deadline"));
  evaluation->DrainCompletions();
  EXPECT_THAT(slots_.blamed, IsEmpty());  // the job may be at fault (slow rollouts)
  slots_.Add("w2");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 2u);
  EXPECT_EQ(client_.sends[1].worker_id, "w2");
  client_.Answer(1);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  ASSERT_EQ(slots_.blamed.size(), 1u);
  EXPECT_EQ(slots_.blamed[0].first, "w1");
  EXPECT_THAT(slots_.blamed[0].second, HasSubstr("no answer within the attempt's deadline"));
}

TEST_F(BatchEvaluationTest, TwoMissedDeadlinesFailTheBatchNamingTheBudgetAndBlameNobody) {
  problem_.rollout_budget_ms = 300;
  slots_.Add("w1");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 1u);
  // One chunk of 10 samples on a worker of 1 thread holding up to 2
  // attempts: the slack plus 20 rounds of the budget.
  EXPECT_EQ(client_.sends[0].timeout_ms, 7'000 + 20 * 300);
  client_.Finish(0, absl::DeadlineExceededError("deadline"));
  evaluation->DrainCompletions();
  slots_.Add("w2");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 2u);
  client_.Finish(1, absl::DeadlineExceededError("deadline"));
  evaluation->DrainCompletions();
  EXPECT_EQ(evaluation->failure().code(), absl::StatusCode::kDeadlineExceeded);
  EXPECT_THAT(evaluation->failure().message(), HasSubstr("rollout budget of 300 ms"));
  EXPECT_THAT(evaluation->failure().message(), HasSubstr("reproduced on workers w1 and w2"));
  EXPECT_THAT(slots_.blamed, IsEmpty());
}

TEST(AttemptDeadline, IsTheSlackPlusTheBudgetPerRoundAndSaturates) {
  DispatcherOptions options;
  options.deadline_slack_ms = 1'000;
  options.max_in_flight_per_worker = 2;
  EXPECT_EQ(AttemptDeadlineMs(options, 0, 10, 4), 1'000);              // no budget: the slack
  EXPECT_EQ(AttemptDeadlineMs(options, 500, 10, 4), 1'000 + 5 * 500);  // ceil(20 / 4) rounds
  EXPECT_EQ(AttemptDeadlineMs(options, 500, 1, 0), 1'000 + 2 * 500);   // threads < 1 as 1
  const int64_t huge = AttemptDeadlineMs(options, kMaxRolloutBudgetMs, int64_t{1} << 40, 1);
  EXPECT_GT(huge, 0);
  EXPECT_EQ(huge, std::numeric_limits<int64_t>::max() / 2);
}

}  // namespace
}  // namespace batch_evaluation_test
}  // namespace rpgpe
