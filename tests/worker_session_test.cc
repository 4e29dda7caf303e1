// The real rpgpe-worker's session (worker/worker_session.h) against a hub of
// the test's own (tests/support/session.h): whichever thread answers a chunk
// (the one that read it, while chunks are short, which first gives the
// session's reading to another; another, after a long chunk), the messages
// after it are read and handled while it runs; and a session that ends while
// a chunk runs cancels it at once.
#include <gtest/gtest.h>

#include <chrono>
#include <map>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "common/rollout.h"
#include "common/search_distribution.h"
#include "proto/convert.h"
#include "tests/support/process.h"
#include "tests/support/session.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::ChildProcess;
using ::rpgpe::testing::FakeHub;
using ::rpgpe::testing::MakeTempDir;

// A chunk of samples [0, samples) of "synthetic" on the linear policy
// (d = 4), each rollout horizon x step_us of busy-waiting.
v1::CoordinatorMessage SyntheticChunk(uint64_t id, double step_us, int64_t samples) {
  static const SearchDistribution dist{Eigen::VectorXd::Zero(4), Eigen::VectorXd::Ones(4)};
  RolloutProblem problem;
  problem.env = {"synthetic", {{"step_us", step_us}}};
  problem.horizon = 5;
  problem.discount = 1.0;
  problem.seed = 7;
  problem.policy.kind = "linear";
  RolloutBatch batch{&problem, &dist, Sampling::kIid, SampleKind::kTrain, 0, 0, samples};
  v1::CoordinatorMessage m;
  *m.mutable_chunk() = ChunkRequestToProto(id, "job-session", batch);
  return m;
}

class WorkerSessionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = MakeTempDir("rpgpe-worker-session");
    worker_ = ChildProcess::Start(
        {BinDir() + "/rpgpe-worker", "--coordinator", hub_.address(), "--threads", "1"},
        dir_ + "/worker.log");
    ASSERT_TRUE(hub_.WaitForHello(std::chrono::seconds(30)));
  }

  FakeHub hub_;
  std::string dir_;
  std::unique_ptr<ChildProcess> worker_;

  // Chunk `id` busy-waits 40 s (40 rollouts of 5 x 0.2 s on the worker's
  // one rollout thread); chunk id + 1, sent after it on the same stream, has
  // no problem and is answered with an error at once, without a rollout: the
  // message after a chunk is read and handled while that chunk runs, and its
  // answer says chunk `id` was read (one stream, in order). The hub then ends
  // the session: chunk `id` is cancelled before its next rollout (nobody
  // answers it) and the worker says Hello again within its reconnect backoff
  // (100 ms, then 200 ms), not after the 40 s the chunk would have taken.
  void ExpectAMalformedChunkAnsweredBesideALongOneThenTheEndCancelsIt(uint64_t id,
                                                                      int hellos_before) {
    ASSERT_TRUE(hub_.Send(SyntheticChunk(id, 200'000, 40)));
    v1::CoordinatorMessage malformed = SyntheticChunk(id + 1, 0, 3);
    malformed.mutable_chunk()->clear_problem();
    ASSERT_TRUE(hub_.Send(malformed));
    const std::optional<v1::ChunkResult> next = hub_.ResultFor(id + 1, std::chrono::seconds(20));
    ASSERT_TRUE(next.has_value()) << "chunk " << id + 1 << " was not read while chunk " << id
                                  << " ran";
    EXPECT_EQ(next->error_code(), static_cast<int>(absl::StatusCode::kInvalidArgument));
    EXPECT_EQ(next->error_message(), "problem: required");

    hub_.EndSession();
    // One rollout of the long chunk (1 s) may finish before it sees the
    // cancel; its remaining 39 s may not.
    EXPECT_TRUE(hub_.WaitForHellos(hellos_before + 1, std::chrono::seconds(15)))
        << "the worker did not come back within 15 s of its session's end";
    EXPECT_FALSE(hub_.ResultFor(id, std::chrono::milliseconds(0)).has_value());
  }
};

// A session's first chunk (answered on the thread that read it: no chunk
// was long yet). A version that answered it on the thread that ends the
// session failed here: the session ended only once that chunk was done.
TEST_F(WorkerSessionTest, AChunkIsReadBesideAShortOnesSuccessorAndAnEndedSessionCancelsIt) {
  ExpectAMalformedChunkAnsweredBesideALongOneThenTheEndCancelsIt(1, 1);
}

// After a long chunk (3 s: 2 rollouts of 5 x 0.3 s), the next is answered on
// another thread while the reader reads on: the same promises.
TEST_F(WorkerSessionTest, AChunkIsReadBesideALongOnesSuccessorAndAnEndedSessionCancelsIt) {
  ASSERT_TRUE(hub_.Send(SyntheticChunk(1, 300'000, 2)));
  const std::optional<v1::ChunkResult> first = hub_.ResultFor(1, std::chrono::seconds(30));
  ASSERT_TRUE(first.has_value());
  EXPECT_EQ(first->error_code(), 0) << first->error_message();
  EXPECT_EQ(first->results_size(), 2);
  ExpectAMalformedChunkAnsweredBesideALongOneThenTheEndCancelsIt(2, 1);
}

}  // namespace
}  // namespace rpgpe
