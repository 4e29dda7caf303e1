// BatchEvaluation alone, on fakes of everything it runs on (its
// EvaluationContext): a pool of workers it reserves slots on and hands its
// verdicts to (FakeSlots), a worker client whose attempts the test answers
// or fails by hand (ScriptedClient), and a clock that moves only when told
// (StepClock). No thread and no registry: each test drives the steps and
// reads what the evaluation credited, blamed, quarantined and released.
#include "server/batch_evaluation.h"

#include <chrono>
#include <cstdint>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/clock.h"
#include "server/dispatcher.h"
#include "server/worker_client.h"
#include "server/worker_slots.h"

namespace rpgpe {
namespace batch_evaluation_test {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;
using ::testing::Pair;

// A pool of named workers, every one eligible for every environment, at
// most `limit` attempts each; records the verdicts.
class FakeSlots : public WorkerSlots {
 public:
  explicit FakeSlots(int limit = 1) : limit_(limit) {}

  void Add(const std::string& id) {
    usable_[id] = true;
    ++generation_;
  }
  // The worker left (or was quarantined): still listed for Usable, no
  // longer eligible.
  void MakeUnusable(const std::string& id) {
    usable_[id] = false;
    ++generation_;
  }
  int load(const std::string& id) const {
    auto it = load_.find(id);
    return it == load_.end() ? 0 : it->second;
  }
  int total_load() const {
    int total = 0;
    for (const auto& [id, n] : load_) total += n;
    return total;
  }

  std::shared_ptr<const std::vector<WorkerEntry>> Eligible(const EnvironmentInfo*) const override {
    auto out = std::make_shared<std::vector<WorkerEntry>>();
    for (const auto& [id, usable] : usable_) {
      if (!usable) continue;
      WorkerEntry entry;
      entry.id = id;
      entry.name = id;
      if (auto a = address_of.find(id); a != address_of.end()) entry.address = a->second;
      out->push_back(entry);
    }
    return out;
  }
  std::optional<WorkerEntry> Reserve(const std::set<std::string>& avoid,
                                     const EnvironmentInfo* environment) override {
    const std::shared_ptr<const std::vector<WorkerEntry>> eligible = Eligible(environment);
    for (const WorkerEntry& w : *eligible) {
      if (avoid.count(w.id) > 0 || load(w.id) >= limit_) continue;
      ++load_[w.id];
      return w;
    }
    return std::nullopt;
  }
  void Release(const std::string& worker_id) override { --load_[worker_id]; }
  int64_t generation() const override { return generation_; }
  bool Usable(const std::string& worker_id) const override {
    auto it = usable_.find(worker_id);
    return it != usable_.end() && it->second;
  }
  void Credit(const std::string& worker_id, int64_t samples) override {
    credited[worker_id] += samples;
  }
  void Blame(const std::string& worker_id, const std::string& job_id,
             const std::string& reason) override {
    blamed.emplace_back(worker_id, reason);
    blamed_jobs.push_back(job_id);
  }
  void Quarantine(const std::string& worker_id, const std::string& reason) override {
    quarantined.emplace_back(worker_id, reason);
    MakeUnusable(worker_id);
  }
  bool OnProbation(const std::string& worker_id) const override {
    return on_probation.count(worker_id) > 0;
  }
  void Verified(const std::string& worker_id, const std::string& verifier_id) override {
    verified.emplace_back(worker_id, verifier_id);
  }
  // Any worker ever added (live, gone or quarantined: the registry's
  // memory) and not `forgotten`, on another host than `host` and not in
  // `except`; every worker offers everything.
  bool OtherHostOffers(const std::string& host, const EnvironmentInfo*,
                       const std::set<std::string>& except) const override {
    for (const auto& [id, usable] : usable_) {
      if (except.count(id) > 0 || forgotten.count(id) > 0) continue;
      auto a = address_of.find(id);
      if (a != address_of.end() && PeerHost(a->second) != host) return true;
    }
    return false;
  }

  std::set<std::string> on_probation;
  std::set<std::string> forgotten;                // no longer remembered by OtherHostOffers
  std::map<std::string, std::string> address_of;  // peer address by worker ("": none)
  std::vector<std::pair<std::string, std::string>> verified;  // (worker, verifier)

  std::map<std::string, int64_t> credited;
  std::vector<std::pair<std::string, std::string>> blamed;
  std::vector<std::string> blamed_jobs;  // the job of each blame
  std::vector<std::pair<std::string, std::string>> quarantined;

 private:
  const int limit_;
  std::map<std::string, bool> usable_;
  std::map<std::string, int> load_;
  int64_t generation_ = 0;
};

// Keeps every attempt until the test answers or fails it.
class ScriptedClient : public WorkerClient {
 public:
  struct Sent {
    std::string worker_id;
    int64_t begin = 0, end = 0;
    int64_t timeout_ms = 0;
    ChunkDone done;
    std::shared_ptr<bool> cancelled = std::make_shared<bool>(false);
  };

  std::unique_ptr<PendingChunk> Send(const WorkerEntry& worker, const std::string&,
                                     const RolloutBatch& chunk, int64_t timeout_ms,
                                     ChunkDone done) override {
    Sent sent;
    sent.worker_id = worker.id;
    sent.begin = chunk.begin;
    sent.end = chunk.end;
    sent.timeout_ms = timeout_ms;
    sent.done = std::move(done);
    sends.push_back(sent);
    return std::make_unique<Pending>(sent.cancelled);
  }

  // The correct answer for samples [begin, end) (`off`: a plausible wrong one).
  static std::vector<RolloutResult> Results(int64_t begin, int64_t end, double off = 0.0) {
    std::vector<RolloutResult> results;
    for (int64_t i = begin; i < end; ++i) results.push_back({static_cast<double>(i) + off, 3, {}});
    return results;
  }
  void Answer(size_t i, double off = 0.0) {
    sends[i].done(Results(sends[i].begin, sends[i].end, off));
  }
  void Finish(size_t i, absl::StatusOr<std::vector<RolloutResult>> answer) {
    sends[i].done(std::move(answer));
  }

  std::vector<Sent> sends;

 private:
  class Pending : public PendingChunk {
   public:
    explicit Pending(std::shared_ptr<bool> cancelled) : cancelled_(std::move(cancelled)) {}
    void Cancel() override { *cancelled_ = true; }

   private:
    std::shared_ptr<bool> cancelled_;
  };
};

class StepClock : public Clock {
 public:
  int64_t NowUnixMs() override { return now_ms_; }
  int64_t MonotonicMs() override { return now_ms_; }
  void Advance(int64_t ms) { now_ms_ += ms; }

 private:
  int64_t now_ms_ = 1'000;
};

class BatchEvaluationTest : public ::testing::Test {
 protected:
  BatchEvaluationTest() {
    options_.hedge = false;
    options_.chunks_per_worker = 1;
    options_.min_chunk_ms = 0;
    options_.lone_failure_wait_ms = 500;
    options_.deadline_slack_ms = 7'000;  // the batches have no rollout budget
  }

  // An evaluation of samples [0, 10) of iteration 4 on the fakes (the
  // scripted client unless `client` is given).
  std::unique_ptr<BatchEvaluation> Make(EvaluateOptions evaluate = {},
                                        WorkerClient* client = nullptr) {
    ledger_ = std::make_unique<DispatchLedger>(options_);
    RolloutBatch batch;
    batch.problem = &problem_;
    batch.iteration = 4;
    batch.begin = 0;
    batch.end = 10;
    return std::make_unique<BatchEvaluation>(
        EvaluationContext{&slots_, client != nullptr ? client : &client_, &clock_, ledger_.get(),
                          options_},
        batch, "job-1", evaluate);
  }

  DispatcherOptions options_;
  RolloutProblem problem_;  // no rollout budget unless a test sets one
  FakeSlots slots_;
  ScriptedClient client_;
  StepClock clock_;
  std::unique_ptr<DispatchLedger> ledger_;
};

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

TEST_F(BatchEvaluationTest, AVerifiedChunkWaitsForASecondWorkerAndIsAcceptedAloneOnlyWhenAllowed) {
  options_.verify_fraction = 1.0;
  slots_.Add("w1");
  EvaluateOptions evaluate;
  evaluate.accept_unverified_after_ms = 300;
  std::unique_ptr<BatchEvaluation> evaluation = Make(evaluate);
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0);
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->complete());
  EXPECT_FALSE(evaluation->SendChunks());  // one answer: waits
  clock_.Advance(300);
  EXPECT_TRUE(evaluation->SendChunks());
  EXPECT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("w1"));
  EXPECT_THAT(slots_.credited, ElementsAre(Pair("w1", 10)));
}

TEST_F(BatchEvaluationTest, TwoAgreeingWorkersOutvoteAThirdWhichIsQuarantined) {
  options_.verify_fraction = 1.0;
  slots_.Add("w1");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0, /*off=*/0.5);  // w1: plausible, but wrong
  evaluation->DrainCompletions();
  slots_.Add("w2");
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(1);
  evaluation->DrainCompletions();
  EXPECT_EQ(ledger_->stats().mismatches, 1);
  EXPECT_EQ(ledger_->stats().verifications, 1);
  slots_.Add("w3");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 3u);
  EXPECT_EQ(client_.sends[2].worker_id, "w3");
  client_.Answer(2);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("w2", "w3"));
  ASSERT_EQ(slots_.quarantined.size(), 1u);
  EXPECT_EQ(slots_.quarantined[0].first, "w1");
  EXPECT_THAT(slots_.quarantined[0].second, HasSubstr("differently from workers w2 and w3"));
}

TEST_F(BatchEvaluationTest, TwoWorkersThatKeepDisagreeingHoldTheBatchUntilAThirdDecides) {
  options_.verify_fraction = 1.0;
  std::vector<std::string> held;
  EvaluateOptions evaluate;
  evaluate.on_held = [&held](const std::string& reason) { held.push_back(reason); };
  slots_.Add("w1");
  std::unique_ptr<BatchEvaluation> evaluation = Make(evaluate);
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0, /*off=*/0.5);  // w1 lies
  evaluation->DrainCompletions();
  slots_.Add("w2");
  for (int round = 0; round < 2; ++round) {  // the first answers, then the rerun
    if (round == 1) {
      ASSERT_TRUE(evaluation->SendChunks());  // asks w1 again
      client_.Answer(client_.sends.size() - 1, /*off=*/0.5);
      evaluation->DrainCompletions();
    }
    ASSERT_TRUE(evaluation->SendChunks());  // w2
    EXPECT_EQ(client_.sends.back().worker_id, "w2");
    client_.Answer(client_.sends.size() - 1);
    evaluation->DrainCompletions();
    EXPECT_FALSE(evaluation->SendChunks());           // no third worker: waits
    clock_.Advance(500);                              // the lone-failure wait
    EXPECT_EQ(evaluation->SendChunks(), round == 0);  // round 0: both are asked again
  }
  // Still disagreeing: held, not failed, however long no third worker comes.
  clock_.Advance(3'600'000);
  EXPECT_FALSE(evaluation->SendChunks());
  EXPECT_TRUE(evaluation->failure().ok()) << evaluation->failure();
  EXPECT_THAT(held, ElementsAre("waiting for a third worker to decide: workers w1 and w2 "
                                "answered samples [0, 10) of iteration 4 differently, bit for "
                                "bit, twice"));
  EXPECT_THAT(slots_.quarantined, IsEmpty());
  slots_.Add("w3");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "w3");
  client_.Answer(client_.sends.size() - 1);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("w2", "w3"));
  ASSERT_EQ(slots_.quarantined.size(), 1u);
  EXPECT_EQ(slots_.quarantined[0].first, "w1");
  ASSERT_EQ(held.size(), 2u);
  EXPECT_EQ(held[1], "");  // released
}

TEST_F(BatchEvaluationTest, AProbationersAnswerIsVerifiedOnAWorkerInGoodStanding) {
  slots_.Add("w1");
  slots_.on_probation = {"w1", "w2"};
  std::unique_ptr<BatchEvaluation> evaluation = Make();  // verify_fraction 0
  ASSERT_TRUE(evaluation->Split());                      // one chunk
  slots_.Add("w2");
  slots_.Add("w3");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 1u);
  EXPECT_EQ(client_.sends[0].worker_id, "w1");
  client_.Answer(0);
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->complete()) << "not accepted on a probationer's word";
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 2u);
  EXPECT_EQ(client_.sends[1].worker_id, "w3") << "w2 is on probation too";
  client_.Answer(1);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("w1", "w3"));
  EXPECT_THAT(slots_.verified, ElementsAre(Pair("w1", "w3"), Pair("w3", "w1")));
  EXPECT_THAT(slots_.quarantined, IsEmpty());
}

TEST_F(BatchEvaluationTest, StandingOutvotesNobodyAndDecidersAreInGoodStandingWhenOneIsFree) {
  // w1, in good standing, lies (a patient liar earns standing); w2 and w4
  // are on probation, w3 is in good standing.
  slots_.Add("w1");
  slots_.on_probation = {"w2", "w4"};
  options_.verify_fraction = 1.0;
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());  // one chunk
  slots_.Add("w2");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends[0].worker_id, "w1");
  client_.Answer(0, /*off=*/0.5);  // w1 lies
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends[1].worker_id, "w2") << "no worker in good standing is free: w2 verifies";
  client_.Answer(1);
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->complete()) << "w1's standing does not outvote w2";
  EXPECT_THAT(slots_.quarantined, IsEmpty());
  slots_.Add("w4");
  slots_.Add("w3");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 3u);
  EXPECT_EQ(client_.sends[2].worker_id, "w3") << "the decider is the worker in good standing";
  client_.Answer(2);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("w2", "w3"));
  ASSERT_EQ(slots_.quarantined.size(), 1u);
  EXPECT_EQ(slots_.quarantined[0].first, "w1");
  EXPECT_THAT(slots_.verified, ElementsAre(Pair("w2", "w3"), Pair("w3", "w2")));
}

TEST_F(BatchEvaluationTest, AWorkerRenamedOnTheSameHostDoesNotVerifyItsOwnAnswer) {
  // The netns chaos test's renaming liar, just after a coordinator restart
  // (every identity on probation): "liar-a" answers, leaves, and comes back
  // as "liar-b" from the same address. It must not be the verifier while a
  // worker on another host can be.
  slots_.Add("liar-a");
  slots_.on_probation = {"liar-a", "liar-b", "x-honest"};
  slots_.address_of = {{"liar-a", "10.0.0.7:40001"},
                       {"liar-b", "10.0.0.7:40002"},
                       {"x-honest", "10.0.0.1:50000"},
                       {"y-honest", "10.0.0.2:50000"}};
  options_.verify_fraction = 1.0;
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());  // one chunk
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0, /*off=*/-0.5);  // a lie
  evaluation->DrainCompletions();
  slots_.MakeUnusable("liar-a");  // renamed: its session ended
  slots_.Add("liar-b");           // listed first: without the rule it would verify
  slots_.Add("x-honest");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 2u);
  EXPECT_EQ(client_.sends[1].worker_id, "x-honest") << "not liar-b, on the liar's host";
  client_.Answer(1);
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->complete());
  slots_.on_probation.insert("y-honest");
  slots_.Add("y-honest");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 3u);
  EXPECT_EQ(client_.sends[2].worker_id, "y-honest") << "the decider is on a third host";
  client_.Answer(2);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("x-honest", "y-honest"));
}

TEST_F(BatchEvaluationTest, TwoIdentitiesOfOneHostDoNotVerifyEachOtherWhileAnotherHostCould) {
  // The renaming liar when the worker of another host that was to check it
  // failed its try: "liar-a" lies, "x-honest" (another host) fails the
  // verification, and "liar-b" (liar-a renamed, on the same host), the only
  // worker left that has not tried the chunk, tells the same lie. That is
  // one machine's word: not accepted; x-honest is asked again, and two
  // hosts' agreement decides.
  slots_.address_of = {{"liar-a", "10.0.0.7:40001"},
                       {"liar-b", "10.0.0.7:40002"},
                       {"x-honest", "10.0.0.1:50000"},
                       {"y-honest", "10.0.0.2:50000"}};
  slots_.on_probation = {"liar-a", "liar-b"};  // new identities, as a renamer's are
  slots_.Add("liar-a");
  options_.verify_fraction = 1.0;
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());  // one chunk
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0, /*off=*/-0.5);  // a lie
  evaluation->DrainCompletions();
  slots_.MakeUnusable("liar-a");  // renamed: its session ended
  slots_.Add("x-honest");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 2u);
  EXPECT_EQ(client_.sends[1].worker_id, "x-honest");
  client_.Finish(1, absl::UnavailableError("link cut"));
  evaluation->DrainCompletions();
  slots_.Add("liar-b");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 3u);
  EXPECT_EQ(client_.sends[2].worker_id, "liar-b") << "the only worker that has not tried it";
  client_.Answer(2, /*off=*/-0.5);  // the same lie
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->complete()) << "two identities of one host verified each other";
  EXPECT_THAT(slots_.verified, IsEmpty());
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 4u);
  EXPECT_EQ(client_.sends[3].worker_id, "x-honest") << "the other host, given another try";
  client_.Answer(3);
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->complete()) << "one honest answer against one host's two";
  slots_.Add("y-honest");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 5u);
  EXPECT_EQ(client_.sends[4].worker_id, "y-honest");
  client_.Answer(4);
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("x-honest", "y-honest"));
  ASSERT_EQ(evaluation->chunks()[0].results.size(), 10u);
  for (int i = 0; i < 10; ++i) EXPECT_EQ(evaluation->chunks()[0].results[i].ret, i) << i;
  std::set<std::string> quarantined;
  for (const auto& [id, reason] : slots_.quarantined) quarantined.insert(id);
  EXPECT_EQ(quarantined, (std::set<std::string>{"liar-a", "liar-b"}));
}

TEST_F(BatchEvaluationTest, TwoIdentitiesOfOneHostAloneAreHeldUntilAnotherHostVerifies) {
  // The liar's two identities are all that is left, the worker of another
  // host gone a moment ago: they agree, twice, and the batch is held (not
  // accepted) until the other host is back to decide.
  slots_.address_of = {{"liar-a", "10.0.0.7:40001"},
                       {"liar-b", "10.0.0.7:40002"},
                       {"x-honest", "10.0.0.1:50000"},
                       {"y-honest", "10.0.0.2:50000"}};
  slots_.on_probation = {"liar-a", "liar-b"};
  slots_.Add("x-honest");
  slots_.MakeUnusable("x-honest");  // it was here a moment ago
  slots_.Add("liar-a");
  options_.verify_fraction = 1.0;
  std::vector<std::string> held;
  EvaluateOptions evaluate;
  evaluate.on_held = [&held](const std::string& reason) { held.push_back(reason); };
  std::unique_ptr<BatchEvaluation> evaluation = Make(evaluate);
  ASSERT_TRUE(evaluation->Split());  // one chunk
  slots_.Add("liar-b");
  for (int round = 0; round < 2; ++round) {  // the first answers, then the rerun
    for (int identity = 0; identity < 2; ++identity) {
      ASSERT_TRUE(evaluation->SendChunks());
      client_.Answer(client_.sends.size() - 1, /*off=*/-0.5);  // the same lie
      evaluation->DrainCompletions();
    }
    EXPECT_FALSE(evaluation->complete());
    EXPECT_FALSE(evaluation->SendChunks());           // nobody else: waits
    clock_.Advance(500);                              // the lone-failure wait
    EXPECT_EQ(evaluation->SendChunks(), round == 0);  // round 0: both are asked again
  }
  ASSERT_EQ(client_.sends.size(), 4u);
  for (const ScriptedClient::Sent& sent : client_.sends) {
    EXPECT_NE(sent.worker_id.find("liar-"), std::string::npos) << sent.worker_id;
  }
  EXPECT_TRUE(evaluation->failure().ok()) << evaluation->failure();
  EXPECT_FALSE(evaluation->complete());
  EXPECT_THAT(slots_.verified, IsEmpty());
  ASSERT_FALSE(held.empty());
  EXPECT_THAT(held.back(), HasSubstr("waiting for a worker of another host to verify samples "
                                     "[0, 10) of iteration 4"));
  EXPECT_THAT(held.back(), HasSubstr("only workers of host 10.0.0.7 agree"));
  // The other hosts come back: theirs is the verification.
  slots_.Add("x-honest");
  slots_.Add("y-honest");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "x-honest");
  client_.Answer(client_.sends.size() - 1);
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "y-honest");
  client_.Answer(client_.sends.size() - 1);
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("x-honest", "y-honest"));
}

TEST_F(BatchEvaluationTest, OnceNoOtherHostIsRememberedOneHostsWorkersVerifyEachOther) {
  // The price of the rule, bounded: once the other host is forgotten (gone
  // for the registry's memory), two workers of one host verify each other.
  slots_.address_of = {
      {"a1", "10.0.0.7:40001"}, {"a2", "10.0.0.7:40002"}, {"x-gone", "10.0.0.1:50000"}};
  slots_.on_probation = {"a1", "a2"};
  slots_.Add("x-gone");
  slots_.MakeUnusable("x-gone");
  slots_.Add("a1");
  options_.verify_fraction = 1.0;
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());  // one chunk
  slots_.Add("a2");
  for (int k = 0; k < 2; ++k) {
    ASSERT_TRUE(evaluation->SendChunks());
    client_.Answer(client_.sends.size() - 1);
    evaluation->DrainCompletions();
  }
  EXPECT_FALSE(evaluation->complete()) << "x-gone could still verify";
  slots_.forgotten.insert("x-gone");
  evaluation->SendChunks();  // the stuck chunk is decided again
  ASSERT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("a1", "a2"));
  EXPECT_THAT(slots_.quarantined, IsEmpty());
}

TEST_F(BatchEvaluationTest, AnAgreeingAnswerOfOneHostIsNotInTheMinority) {
  // a1 and a2 (one host) agree and wait for another host; b1, asked again
  // after losing its link, agrees too: accepted on a1 and b1, and nobody,
  // a2 least of all, is quarantined as a minority.
  slots_.address_of = {
      {"a1", "10.0.0.7:40001"}, {"a2", "10.0.0.7:40002"}, {"b1", "10.0.0.1:50000"}};
  slots_.on_probation = {"a1", "a2"};
  slots_.Add("a1");
  options_.verify_fraction = 1.0;
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());  // one chunk
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0);
  evaluation->DrainCompletions();
  slots_.Add("b1");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "b1");
  client_.Finish(client_.sends.size() - 1, absl::UnavailableError("link cut"));
  evaluation->DrainCompletions();
  slots_.Add("a2");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "a2");
  client_.Answer(client_.sends.size() - 1);
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->complete());
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "b1") << "its link is back";
  client_.Answer(client_.sends.size() - 1);
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("a1", "b1"));
  EXPECT_THAT(slots_.quarantined, IsEmpty());
}

TEST_F(BatchEvaluationTest, AWorkerOfAnotherHostThatReportedAnErrorIsNotWaitedFor) {
  // b1 fails the chunk with an error of its own (it had its chance): two
  // workers of one host verify each other at once, and b1 is blamed.
  slots_.address_of = {
      {"a1", "10.0.0.7:40001"}, {"a2", "10.0.0.7:40002"}, {"b1", "10.0.0.1:50000"}};
  slots_.on_probation = {"a1", "a2"};
  slots_.Add("a1");
  options_.verify_fraction = 1.0;
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());  // one chunk
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0);
  evaluation->DrainCompletions();
  slots_.Add("b1");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "b1");
  client_.Finish(client_.sends.size() - 1, absl::FailedPreconditionError("env exploded"));
  evaluation->DrainCompletions();
  slots_.Add("a2");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "a2");
  client_.Answer(client_.sends.size() - 1);
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("a1", "a2"));
  ASSERT_EQ(slots_.blamed.size(), 1u);
  EXPECT_EQ(slots_.blamed[0].first, "b1");
}

TEST_F(BatchEvaluationTest, AProbationersLoneAnswerWaitsWhileAnotherHostCouldVerifyIt) {
  // A probationer's answer is accepted alone when no other worker could
  // check it, but not while a worker of another host was here a moment
  // ago (the renamer's next name must not get its lie in alone).
  slots_.address_of = {{"new", "10.0.0.7:40001"}, {"x", "10.0.0.1:50000"}};
  slots_.on_probation = {"new"};
  slots_.Add("new");
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());  // one chunk
  slots_.Add("x");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "new");
  client_.Answer(0);
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->complete()) << "verified on x";
  slots_.MakeUnusable("x");  // x left before it was asked
  EXPECT_FALSE(evaluation->SendChunks());
  EXPECT_FALSE(evaluation->complete()) << "x could be back soon";
  slots_.forgotten.insert("x");
  evaluation->SendChunks();
  ASSERT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("new"));
}

TEST_F(BatchEvaluationTest, TwoWorkersInGoodStandingOfOneHostVerifyEachOther) {
  // The rule is for new identities: two of one host in good standing agree
  // as any two (a two-host cluster with one faulty worker still decides).
  slots_.address_of = {
      {"a1", "10.0.0.7:40001"}, {"a2", "10.0.0.7:40002"}, {"b1", "10.0.0.1:50000"}};
  slots_.Add("a1");
  options_.verify_fraction = 1.0;
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());  // one chunk
  slots_.Add("b1");
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0);
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "b1");
  client_.Answer(client_.sends.size() - 1, /*off=*/0.5);  // b1 is wrong
  evaluation->DrainCompletions();
  slots_.Add("a2");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "a2");
  client_.Answer(client_.sends.size() - 1);
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("a1", "a2"));
  ASSERT_EQ(slots_.quarantined.size(), 1u);
  EXPECT_EQ(slots_.quarantined[0].first, "b1");
}

TEST_F(BatchEvaluationTest, AOneHostPairAnotherHostContradictedIsNotAcceptedOnceItIsForgotten) {
  // liar-a and liar-b (new identities of one host) agree; x-honest, of
  // another host, answers otherwise and leaves. Forgetting x does not let
  // the pair verify itself: it waits for another host, whose agreement
  // with x decides.
  slots_.address_of = {{"liar-a", "10.0.0.7:40001"},
                       {"liar-b", "10.0.0.7:40002"},
                       {"x-honest", "10.0.0.1:50000"},
                       {"y-honest", "10.0.0.2:50000"}};
  slots_.on_probation = {"liar-a", "liar-b"};
  slots_.Add("liar-a");
  options_.verify_fraction = 1.0;
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());  // one chunk
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0, /*off=*/-0.5);
  evaluation->DrainCompletions();
  slots_.Add("x-honest");
  slots_.MakeUnusable("x-honest");  // here a moment ago
  slots_.Add("liar-b");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "liar-b");
  client_.Answer(client_.sends.size() - 1, /*off=*/-0.5);
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->complete());
  slots_.Add("x-honest");  // back
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "x-honest");
  client_.Answer(client_.sends.size() - 1);
  evaluation->DrainCompletions();
  EXPECT_FALSE(evaluation->complete());
  slots_.MakeUnusable("x-honest");
  slots_.forgotten.insert("x-honest");
  evaluation->SendChunks();
  EXPECT_FALSE(evaluation->complete()) << "x contradicted them";
  slots_.Add("y-honest");
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "y-honest");
  client_.Answer(client_.sends.size() - 1);
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("x-honest", "y-honest"));
}

TEST_F(BatchEvaluationTest, OnOneHostEveryWorkerMayVerify) {
  // Every worker on loopback (one machine): the host rule avoids nobody.
  slots_.Add("w1");
  slots_.address_of = {{"w1", "127.0.0.1:40001"}, {"w2", "127.0.0.1:40002"}};
  options_.verify_fraction = 1.0;
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0);
  evaluation->DrainCompletions();
  slots_.Add("w2");
  ASSERT_TRUE(evaluation->SendChunks());
  ASSERT_EQ(client_.sends.size(), 2u);
  EXPECT_EQ(client_.sends[1].worker_id, "w2");
  client_.Answer(1);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("w1", "w2"));
}

TEST_F(BatchEvaluationTest, AProbationerAloneIsAcceptedWhenNoOtherWorkerCouldVerify) {
  slots_.Add("w1");
  slots_.on_probation = {"w1"};
  std::unique_ptr<BatchEvaluation> evaluation = Make();
  ASSERT_TRUE(evaluation->Split());
  ASSERT_TRUE(evaluation->SendChunks());
  client_.Answer(0);
  evaluation->DrainCompletions();
  EXPECT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("w1"));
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
