// BatchEvaluation's verification (server/batch_verification.cc) on the
// fakes of tests/support/batch_evaluation_fakes.h: a verified chunk waits
// for a second worker, majorities decide and quarantine the minority,
// probation and standing, and the host rules (a worker renamed on its host
// does not verify itself; two new identities of one host do not verify
// each other while another host could). The rules: docs/reliability.md,
// "Answers: probation, verification and majorities".
#include <memory>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/batch_evaluation.h"
#include "tests/support/batch_evaluation_fakes.h"

namespace rpgpe {
namespace batch_evaluation_test {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;
using ::testing::Pair;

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

// a1 and a2, new identities of one host, and b1 of another: a1 answers,
// b1 is asked to verify and ends with `failure`, then a2 answers as a1 did.
class OneHostPairTest : public BatchEvaluationTest {
 protected:
  std::unique_ptr<BatchEvaluation> PairAfterTheOtherHostFails(absl::Status failure) {
    slots_.address_of = {
        {"a1", "10.0.0.7:40001"}, {"a2", "10.0.0.7:40002"}, {"b1", "10.0.0.1:50000"}};
    slots_.on_probation = {"a1", "a2"};
    slots_.Add("a1");
    options_.verify_fraction = 1.0;
    std::unique_ptr<BatchEvaluation> evaluation = Make();
    EXPECT_TRUE(evaluation->Split());  // one chunk
    EXPECT_TRUE(evaluation->SendChunks());
    client_.Answer(0);
    evaluation->DrainCompletions();
    slots_.Add("b1");
    EXPECT_TRUE(evaluation->SendChunks());
    EXPECT_EQ(client_.sends.back().worker_id, "b1");
    client_.Finish(client_.sends.size() - 1, std::move(failure));
    evaluation->DrainCompletions();
    slots_.Add("a2");
    EXPECT_TRUE(evaluation->SendChunks());
    EXPECT_EQ(client_.sends.back().worker_id, "a2");
    client_.Answer(client_.sends.size() - 1);
    evaluation->DrainCompletions();
    return evaluation;
  }
};

TEST_F(OneHostPairTest, AnAgreeingAnswerOfOneHostIsNotInTheMinority) {
  // b1 lost its link: a1 and a2 wait for another host; b1, asked again,
  // agrees too: accepted on a1 and b1, and nobody, a2 least of all, is
  // quarantined as a minority.
  std::unique_ptr<BatchEvaluation> evaluation =
      PairAfterTheOtherHostFails(absl::UnavailableError("link cut"));
  ASSERT_EQ(client_.sends.size(), 3u);
  EXPECT_FALSE(evaluation->complete());
  ASSERT_TRUE(evaluation->SendChunks());
  EXPECT_EQ(client_.sends.back().worker_id, "b1") << "its link is back";
  client_.Answer(client_.sends.size() - 1);
  evaluation->DrainCompletions();
  ASSERT_TRUE(evaluation->complete());
  EXPECT_THAT(evaluation->chunks()[0].answered_by, ElementsAre("a1", "b1"));
  EXPECT_THAT(slots_.quarantined, IsEmpty());
}

TEST_F(OneHostPairTest, AWorkerOfAnotherHostThatReportedAnErrorIsNotWaitedFor) {
  // b1 fails the chunk with an error of its own (it had its chance): a1
  // and a2 verify each other at once, and b1 is blamed.
  std::unique_ptr<BatchEvaluation> evaluation =
      PairAfterTheOtherHostFails(absl::FailedPreconditionError("env exploded"));
  ASSERT_EQ(client_.sends.size(), 3u);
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

}  // namespace
}  // namespace batch_evaluation_test
}  // namespace rpgpe
