// The real rpgpe-worker's session (worker/worker_session.h) against a hub of
// the test's own (tests/support/session.h): a chunk is answered on the thread
// that read it, which first gives the session's reading to another thread, so
// messages after a long chunk are still read and handled; and a session that
// ends while a chunk runs cancels it at once, whichever chunk it is.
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
};

// Chunk 1 busy-waits 40 s (40 rollouts of 5 x 0.2 s on the worker's one
// rollout thread); chunk 2, sent after it on the same stream, has no problem
// and is answered with an error at once, without a rollout: the message after
// a chunk is read and answered while that chunk runs, and its answer says
// chunk 1 was read (one stream, in order). The hub then ends the session:
// chunk 1 is cancelled before its next rollout (nobody answers it) and the
// worker says Hello again within its reconnect backoff (100 ms, then 200 ms),
// not after the 40 s chunk 1 would have taken. (A version that answered a
// session's first chunk on the thread that ends the session failed here.)
TEST_F(WorkerSessionTest, AChunkIsReadBesideALongOneAndAnEndedSessionCancelsItAtOnce) {
  ASSERT_TRUE(hub_.Send(SyntheticChunk(1, 200'000, 40)));
  v1::CoordinatorMessage malformed = SyntheticChunk(2, 0, 3);
  malformed.mutable_chunk()->clear_problem();
  ASSERT_TRUE(hub_.Send(malformed));
  const std::optional<v1::ChunkResult> second = hub_.ResultFor(2, std::chrono::seconds(20));
  ASSERT_TRUE(second.has_value()) << "chunk 2 was not read while chunk 1 ran";
  EXPECT_EQ(second->error_code(), static_cast<int>(absl::StatusCode::kInvalidArgument));
  EXPECT_EQ(second->error_message(), "problem: required");

  hub_.EndSession();
  // One rollout of chunk 1 (1 s) may finish before it sees the cancel; its
  // remaining 39 s may not.
  EXPECT_TRUE(hub_.WaitForHellos(2, std::chrono::seconds(15)))
      << "the worker did not come back within 15 s of its session's end";
  EXPECT_FALSE(hub_.ResultFor(1, std::chrono::milliseconds(0)).has_value());
}

}  // namespace
}  // namespace rpgpe
