// HubSession alone: one worker session of the coordinator's WorkerHub, on a
// fake stream (it records what the session writes and completes each write
// when the test says) and a fake host, with a real WorkerRegistry. Hello
// first, the Welcome's timing, results accepted only for the chunk they are
// bound to, deadlines, the end of a session, and the hub refusing workers
// once it shuts down.
#include "server/hub_session.h"

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/rollout.h"
#include "common/search_distribution.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "proto/convert.h"
#include "server/clock.h"
#include "server/worker_registry.h"

namespace rpgpe {
namespace hub_session_test {
namespace {

using ::testing::HasSubstr;

class FakeStream : public SessionStream {
 public:
  void WriteMessage(const v1::CoordinatorMessage* message) override {
    EXPECT_FALSE(writing) << "a second write started before the first completed";
    EXPECT_FALSE(finished.has_value()) << "a write after Finish";
    written.push_back(*message);
    writing = true;
  }
  void FinishStream(const grpc::Status& status) override {
    EXPECT_FALSE(writing) << "Finish while a write is in flight";
    EXPECT_FALSE(finished.has_value()) << "Finish twice";
    finished = status;
  }

  std::vector<v1::CoordinatorMessage> written;
  bool writing = false;
  std::optional<grpc::Status> finished;
};

class FakeHost : public SessionHost {
 public:
  bool accepting() const override { return accepting_; }
  void Forget(const std::shared_ptr<HubSession>&) override { ++forgotten; }

  bool accepting_ = true;
  int forgotten = 0;
};

class TickClock : public Clock {
 public:
  int64_t NowUnixMs() override { return now_ms; }
  int64_t MonotonicMs() override { return now_ms; }
  int64_t now_ms = 10'000;
};

// What a chunk's done callback was given.
struct Outcome {
  bool called = false;
  absl::StatusOr<ChunkReply> results = absl::UnknownError("not yet");
};

class HubSessionTest : public ::testing::Test {
 protected:
  HubSessionTest() : registry_(&clock_, WorkerRegistryOptions{}) {
    options_.heartbeat_interval_ms = 250;
    options_.heartbeat_timeout_ms = 1'500;
    session_ = std::make_shared<HubSession>(&host_, &registry_, &clock_, options_, "10.0.0.7:4100",
                                            "", clock_.MonotonicMs());
    session_->Attach(&stream_);
  }
  ~HubSessionTest() override { session_->End(grpc::Status::OK, "the test ended"); }

  // Completes writes until none is in flight.
  void Flush() {
    while (stream_.writing) {
      stream_.writing = false;
      session_->OnWriteDone(true);
    }
  }

  bool Hello(const std::string& name = "w", int threads = 2) {
    v1::WorkerMessage message;
    message.mutable_hello()->set_name(name);
    message.mutable_hello()->set_threads(threads);
    message.mutable_hello()->set_version("test");
    const bool ok = session_->OnMessage(message);
    Flush();
    return ok;
  }

  RolloutBatch Chunk(int64_t begin, int64_t end) const {
    RolloutBatch chunk;
    chunk.problem = &problem_;
    chunk.dist = &dist_;
    chunk.iteration = 5;
    chunk.begin = begin;
    chunk.end = end;
    return chunk;
  }

  // Sends samples [begin, end) of job-1 with `timeout_ms`; its outcome
  // lands in *outcome.
  uint64_t Send(int64_t begin, int64_t end, Outcome* outcome, int64_t timeout_ms = 1'000) {
    const uint64_t id = session_->SendChunk("job-1", Chunk(begin, end), timeout_ms,
                                            [outcome](absl::StatusOr<ChunkReply> results) {
                                              outcome->called = true;
                                              outcome->results = std::move(results);
                                            });
    Flush();
    return id;
  }

  // The worker's result for chunk `id`, bound to `binding`.
  void Answer(uint64_t id, const ChunkBinding& binding, int64_t samples,
              int64_t worker_micros = 0) {
    v1::WorkerMessage message;
    *message.mutable_result() = ChunkResultToProto(
        ChunkAnswer{id, binding, std::vector<RolloutResult>(samples, RolloutResult{1.5, 4, {}}),
                    worker_micros});
    EXPECT_TRUE(session_->OnMessage(message));
    Flush();
  }

  TickClock clock_;
  WorkerRegistry registry_;
  WorkerHubOptions options_;
  FakeHost host_;
  FakeStream stream_;
  RolloutProblem problem_;
  SearchDistribution dist_;
  std::shared_ptr<HubSession> session_;
};

TEST_F(HubSessionTest, HelloJoinsTheRegistryAndTheWelcomeCarriesTheHeartbeatTiming) {
  ASSERT_TRUE(Hello("box-1"));
  const std::string id = session_->worker_id();
  ASSERT_FALSE(id.empty());
  EXPECT_TRUE(registry_.Contains(id));
  EXPECT_EQ(registry_.Get(id)->identity, "box-1@10.0.0.7");
  ASSERT_EQ(stream_.written.size(), 1u);
  ASSERT_TRUE(stream_.written[0].has_welcome());
  EXPECT_EQ(stream_.written[0].welcome().worker_id(), id);
  EXPECT_EQ(stream_.written[0].welcome().heartbeat_interval_ms(), 250);
  EXPECT_EQ(stream_.written[0].welcome().heartbeat_timeout_ms(), 1'500);
  EXPECT_FALSE(stream_.finished.has_value());
}

TEST_F(HubSessionTest, AMessageBeforeHelloEndsTheSession) {
  v1::WorkerMessage heartbeat;
  heartbeat.mutable_heartbeat();
  EXPECT_FALSE(session_->OnMessage(heartbeat));
  ASSERT_TRUE(stream_.finished.has_value());
  EXPECT_EQ(stream_.finished->error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_EQ(stream_.finished->error_message(), "the first message of a session must be hello");
}

TEST_F(HubSessionTest, AnInvalidHelloIsRefusedNamingTheField) {
  EXPECT_FALSE(Hello("w", /*threads=*/0));
  ASSERT_TRUE(stream_.finished.has_value());
  EXPECT_EQ(stream_.finished->error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(stream_.finished->error_message(), HasSubstr("hello.threads: must be in [1, "));
  EXPECT_TRUE(registry_.List().empty());
}

TEST_F(HubSessionTest, HelloIsRefusedOnceTheHostStopsAccepting) {
  host_.accepting_ = false;
  EXPECT_FALSE(Hello());
  ASSERT_TRUE(stream_.finished.has_value());
  EXPECT_EQ(stream_.finished->error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(stream_.finished->error_message(), "the coordinator is shutting down");
  EXPECT_TRUE(registry_.List().empty());
}

TEST_F(HubSessionTest, TheWorkersOwnTimeReachesTheDispatcherAndANegativeOneIsMalformed) {
  ASSERT_TRUE(Hello());
  Outcome timed, negative;
  const uint64_t a = Send(0, 3, &timed);
  const uint64_t b = Send(3, 6, &negative);
  Answer(a, ChunkBinding{"job-1", 5, 0, 3, SampleKind::kTrain}, 3, /*worker_micros=*/1234);
  ASSERT_TRUE(timed.results.ok()) << timed.results.status();
  EXPECT_EQ(timed.results->worker_micros, 1234);
  EXPECT_EQ(timed.results->results.size(), 3u);
  Answer(b, ChunkBinding{"job-1", 5, 3, 6, SampleKind::kTrain}, 3, /*worker_micros=*/-1);
  ASSERT_TRUE(negative.called);
  EXPECT_EQ(negative.results.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(negative.results.status().message(),
              HasSubstr("malformed result: worker_micros: must be >= 0, got -1"));
}

TEST_F(HubSessionTest, AResultIsAcceptedOnlyForTheChunkItsBindingEchoes) {
  ASSERT_TRUE(Hello());
  Outcome first, second;
  const uint64_t a = Send(0, 3, &first);
  const uint64_t b = Send(3, 6, &second);
  ASSERT_EQ(stream_.written.size(), 3u);  // welcome, two chunks
  EXPECT_EQ(stream_.written[1].chunk().chunk_id(), a);
  Answer(a, ChunkBinding{"job-1", 5, 0, 3, SampleKind::kTrain}, 3);
  ASSERT_TRUE(first.called);
  ASSERT_TRUE(first.results.ok()) << first.results.status();
  EXPECT_EQ(first.results->results.size(), 3u);
  Answer(b, ChunkBinding{"job-1", 5, 0, 3, SampleKind::kTrain}, 3);  // a's binding again
  ASSERT_TRUE(second.called);
  EXPECT_EQ(second.results.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(second.results.status().message(), HasSubstr("bound to another request"));
}

TEST_F(HubSessionTest, SweepFailsAChunkPastItsDeadlineAndCancelsItOnTheWorker) {
  ASSERT_TRUE(Hello());
  Outcome outcome;
  const uint64_t id = Send(0, 4, &outcome, /*timeout_ms=*/1'000);
  clock_.now_ms += 999;
  session_->Sweep(clock_.MonotonicMs(), options_.heartbeat_timeout_ms);
  EXPECT_FALSE(outcome.called);
  clock_.now_ms += 1;
  session_->Sweep(clock_.MonotonicMs(), options_.heartbeat_timeout_ms);
  Flush();
  ASSERT_TRUE(outcome.called);
  EXPECT_EQ(outcome.results.status().code(), absl::StatusCode::kDeadlineExceeded);
  ASSERT_TRUE(stream_.written.back().has_cancel());
  EXPECT_EQ(stream_.written.back().cancel().chunk_id(), id);
  EXPECT_FALSE(stream_.finished.has_value());  // the session goes on
}

TEST_F(HubSessionTest, ASessionWithoutHelloIsClosedAfterTheTimeout) {
  clock_.now_ms += 1'501;
  session_->Sweep(clock_.MonotonicMs(), options_.heartbeat_timeout_ms);
  ASSERT_TRUE(stream_.finished.has_value());
  EXPECT_EQ(stream_.finished->error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
}

TEST_F(HubSessionTest, EndFailsEveryChunkInFlightAndTheWorkerLeavesTheRegistry) {
  ASSERT_TRUE(Hello());
  const std::string id = session_->worker_id();
  Outcome outcome;
  session_->SendChunk("job-1", Chunk(0, 2), 1'000, [&outcome](absl::StatusOr<ChunkReply> results) {
    outcome.called = true;
    outcome.results = std::move(results);
  });
  ASSERT_TRUE(stream_.writing);  // the chunk's write is in flight
  session_->End(grpc::Status(grpc::StatusCode::UNAVAILABLE, "gone"), "the link broke");
  ASSERT_TRUE(outcome.called);
  EXPECT_EQ(outcome.results.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(outcome.results.status().message(), HasSubstr("ended: the link broke"));
  EXPECT_FALSE(registry_.Contains(id));
  EXPECT_FALSE(stream_.finished.has_value());  // not while the write is in flight
  Flush();
  ASSERT_TRUE(stream_.finished.has_value());
  EXPECT_EQ(stream_.finished->error_code(), grpc::StatusCode::UNAVAILABLE);
  Outcome late;
  Send(2, 4, &late);  // a chunk for a session that ended
  ASSERT_TRUE(late.called);
  EXPECT_EQ(late.results.status().code(), absl::StatusCode::kUnavailable);
}

TEST_F(HubSessionTest, OnDoneHasTheHostForgetTheSession) {
  ASSERT_TRUE(Hello());
  session_->OnDone();
  EXPECT_EQ(host_.forgotten, 1);
  EXPECT_TRUE(registry_.List().empty());
}

TEST_F(HubSessionTest, AChunkOverTheMessageLimitIsTheCoordinatorsFailure) {
  options_.max_message_bytes = 16;
  session_ = std::make_shared<HubSession>(&host_, &registry_, &clock_, options_, "10.0.0.7:4100",
                                          "", clock_.MonotonicMs());
  FakeStream stream;
  session_->Attach(&stream);
  Outcome outcome;
  session_->SendChunk("job-1", Chunk(0, 2), 1'000, [&outcome](absl::StatusOr<ChunkReply> results) {
    outcome.called = true;
    outcome.results = std::move(results);
  });
  ASSERT_TRUE(outcome.called);
  EXPECT_EQ(outcome.results.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_TRUE(IsCoordinatorFailure(outcome.results.status()));
  EXPECT_TRUE(stream.written.empty());
  session_->End(grpc::Status::OK, "done");
  session_->Attach(&stream_);
}

}  // namespace
}  // namespace hub_session_test
}  // namespace rpgpe
