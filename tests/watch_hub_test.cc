// WatchHub (server/watch_hub.h): a cursor returns a job's records in order
// (from its ring, or from the store when older or not live), then its state
// changes, then kDone; wakes reach registered cursors only; shutting down
// makes every cursor Unavailable.
#include "server/watch_hub.h"

#include <gtest/gtest.h>

#include <map>
#include <memory>
#include <string>
#include <thread>

namespace rpgpe {
namespace {

class WatchHubTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(":memory:");
    ASSERT_TRUE(store.ok()) << store.status();
    store_ = *std::move(store);
    hub_ = std::make_unique<WatchHub>(
        store_.get(),
        [this](const std::string& id) -> std::shared_ptr<LiveJob> {
          absl::MutexLock lock(&live_mu_);
          auto it = live_.find(id);
          return it == live_.end() ? nullptr : it->second;
        },
        [](const LiveJob& job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(job.mu) { return job.reason; });
  }

  static JobSpec Spec() {
    JobSpec spec;
    spec.problem.env = {"lq", {}};
    spec.samples = 2;
    spec.iterations = 10;
    return spec;
  }
  static IterationRecord Record(int64_t i) {
    IterationRecord r;
    r.iteration = i;
    r.before.eta = Eigen::VectorXd::Constant(1, i);
    r.before.tau = Eigen::VectorXd::Ones(1);
    r.after = r.before;
    r.returns = Eigen::VectorXd::Constant(2, i);
    r.mean_return = i;
    return r;
  }
  static TrainerState After(int64_t i) {
    TrainerState next;
    next.iteration = i + 1;
    next.dist.eta = Eigen::VectorXd::Constant(1, i);
    next.dist.tau = Eigen::VectorXd::Ones(1);
    return next;
  }

  // A stored job with iterations 0..committed-1 in the store.
  std::string StoredWith(int64_t committed) {
    absl::StatusOr<std::string> id = store_->CreateJob(Spec(), "w", 1);
    EXPECT_TRUE(id.ok()) << id.status();
    for (int64_t i = 0; i < committed; ++i) {
      EXPECT_TRUE(store_->CommitIteration(*id, Record(i), After(i), 2).ok());
    }
    EXPECT_TRUE(store_->SetState(*id, JobState::kRunning, "", 3).ok());
    return *id;
  }
  // The stored job made live (as the manager does) with `published` more
  // records published, not committed.
  std::shared_ptr<LiveJob> Live(const std::string& id, int64_t published) {
    absl::StatusOr<StoredJob> stored = store_->GetJob(id);
    EXPECT_TRUE(stored.ok());
    std::shared_ptr<LiveJob> job = NewLiveJob(*stored);
    absl::MutexLock lock(&job->mu);
    for (int64_t i = 0; i < published; ++i) {
      PublishRecord(job.get(), Record(job->published), After(job->published));
    }
    absl::MutexLock live(&live_mu_);
    live_[id] = job;
    return job;
  }
  std::unique_ptr<WatchCursor> Open(const std::string& id, WatchStart start = {}) {
    absl::StatusOr<std::unique_ptr<WatchCursor>> cursor =
        hub_->Open(id, start, [this] { wakes_.fetch_add(1); });
    EXPECT_TRUE(cursor.ok()) << cursor.status();
    return cursor.ok() ? *std::move(cursor) : nullptr;
  }
  static WatchCursor::Step Next(WatchCursor* cursor) {
    absl::StatusOr<WatchCursor::Step> step = cursor->Next();
    EXPECT_TRUE(step.ok()) << step.status();
    return step.ok() ? *step : WatchCursor::Step{};
  }
  static int64_t RecordOf(const WatchCursor::Step& step) {
    EXPECT_EQ(step.kind, WatchCursor::Kind::kEvent);
    EXPECT_TRUE(step.event.record.has_value());
    return step.event.record.has_value() ? step.event.record->iteration : -1;
  }

  std::unique_ptr<JobStore> store_;
  absl::Mutex live_mu_;
  std::map<std::string, std::shared_ptr<LiveJob>> live_ ABSL_GUARDED_BY(live_mu_);
  std::unique_ptr<WatchHub> hub_;
  std::atomic<int> wakes_{0};
};

TEST_F(WatchHubTest, ALiveJobsRecordsComeInOrderThenItsStateThenDone) {
  const std::string id = StoredWith(0);
  std::shared_ptr<LiveJob> job = Live(id, 2);
  std::unique_ptr<WatchCursor> cursor = Open(id);
  WatchCursor::Step first = Next(cursor.get());
  EXPECT_EQ(RecordOf(first), 0);
  EXPECT_TRUE(first.more);
  EXPECT_FALSE(first.event.job_is_summary);  // the whole job comes first
  EXPECT_EQ(first.event.job.spec.iterations, 10);
  EXPECT_EQ(first.event.job.dist.eta.size(), 1);
  WatchCursor::Step second = Next(cursor.get());
  EXPECT_EQ(RecordOf(second), 1);
  EXPECT_FALSE(second.more);
  EXPECT_TRUE(second.event.job_is_summary);
  EXPECT_EQ(second.event.job.iteration, 2);
  EXPECT_EQ(second.event.job.dist.eta.size(), 0);  // a summary: nothing O(d)
  EXPECT_EQ(second.event.job.spec.iterations, JobSpec().iterations);
  WatchCursor::Step state = Next(cursor.get());
  ASSERT_EQ(state.kind, WatchCursor::Kind::kEvent);
  EXPECT_EQ(state.event.state, JobState::kRunning);
  EXPECT_EQ(state.event.job.iteration, 2);
  EXPECT_FALSE(state.event.job.latest.has_value());
  EXPECT_EQ(Next(cursor.get()).kind, WatchCursor::Kind::kNothingYet);

  // A new record and a wake (no notifier started: on this thread).
  {
    absl::MutexLock lock(&job->mu);
    PublishRecord(job.get(), Record(2), After(2));
  }
  hub_->Wake(*job);
  EXPECT_EQ(wakes_.load(), 1);
  EXPECT_EQ(RecordOf(Next(cursor.get())), 2);
  {
    absl::MutexLock lock(&job->mu);
    job->state = JobState::kSucceeded;
    ++job->state_version;
  }
  hub_->Wake(*job);
  EXPECT_EQ(wakes_.load(), 2);
  WatchCursor::Step final_state = Next(cursor.get());
  EXPECT_EQ(final_state.event.state, JobState::kSucceeded);
  EXPECT_EQ(Next(cursor.get()).kind, WatchCursor::Kind::kDone);
}

TEST_F(WatchHubTest, RecordsOlderThanTheRingAreReadFromTheStore) {
  const std::string id = StoredWith(3);  // the live ring holds only iteration 2
  std::shared_ptr<LiveJob> job = Live(id, 2);
  {
    absl::MutexLock lock(&job->mu);
    ASSERT_EQ(job->ring_first, 2);
  }
  std::unique_ptr<WatchCursor> cursor = Open(id);
  for (int64_t i = 0; i < 5; ++i) {
    WatchCursor::Step step = Next(cursor.get());
    EXPECT_EQ(RecordOf(step), i);
    EXPECT_EQ(step.event.record->returns, Record(i).returns);
  }
  EXPECT_EQ(Next(cursor.get()).event.state, JobState::kRunning);
}

TEST_F(WatchHubTest, ATailStartsAtTheLastPublishedIterations) {
  const std::string id = StoredWith(0);
  Live(id, 5);
  WatchStart start;
  start.from_iteration = 1;
  start.tail = 2;
  std::unique_ptr<WatchCursor> cursor = Open(id, start);
  EXPECT_EQ(RecordOf(Next(cursor.get())), 3);
  start.tail = 99;  // the larger of the two starts
  cursor = Open(id, start);
  EXPECT_EQ(RecordOf(Next(cursor.get())), 1);
}

TEST_F(WatchHubTest, AFinishedJobThatIsNotLiveIsReadFromTheStore) {
  const std::string id = StoredWith(3);
  TrainingResult result;
  result.iterations = 3;
  result.dist = After(2).dist;
  ASSERT_TRUE(store_->Finish(id, result, 4).ok());
  std::unique_ptr<WatchCursor> cursor = Open(id);
  for (int64_t i = 0; i < 3; ++i) {
    WatchCursor::Step step = Next(cursor.get());
    EXPECT_EQ(RecordOf(step), i);
    EXPECT_EQ(step.event.job_is_summary, i > 0);
  }
  EXPECT_EQ(Next(cursor.get()).event.state, JobState::kSucceeded);
  EXPECT_EQ(Next(cursor.get()).kind, WatchCursor::Kind::kDone);
}

TEST_F(WatchHubTest, AnUnfinishedJobThatIsNotLiveEndsUnavailable) {
  const std::string id = StoredWith(1);
  std::unique_ptr<WatchCursor> cursor = Open(id);
  EXPECT_EQ(RecordOf(Next(cursor.get())), 0);
  EXPECT_EQ(Next(cursor.get()).event.state, JobState::kRunning);
  absl::StatusOr<WatchCursor::Step> end = cursor->Next();
  EXPECT_TRUE(absl::IsUnavailable(end.status())) << end.status();
  EXPECT_TRUE(absl::IsNotFound(hub_->Open("j-none", {}, [] {}).status()));
}

TEST_F(WatchHubTest, OnlyRegisteredCursorsAreWoken) {
  const std::string id = StoredWith(0);
  std::shared_ptr<LiveJob> job = Live(id, 0);
  std::unique_ptr<WatchCursor> one = Open(id);
  std::unique_ptr<WatchCursor> two = Open(id);
  hub_->Wake(*job);
  EXPECT_EQ(wakes_.load(), 2);
  two.reset();
  hub_->Wake(*job);
  EXPECT_EQ(wakes_.load(), 3);
}

TEST_F(WatchHubTest, WakesRunOnTheNotifierThreadAndAreAllDeliveredAtStop) {
  const std::string id = StoredWith(0);
  std::shared_ptr<LiveJob> job = Live(id, 0);
  std::atomic<int> off_thread{0};
  const std::thread::id self = std::this_thread::get_id();
  absl::StatusOr<std::unique_ptr<WatchCursor>> cursor = hub_->Open(id, {}, [&] {
    if (std::this_thread::get_id() != self) off_thread.fetch_add(1);
  });
  ASSERT_TRUE(cursor.ok());
  hub_->Start();
  for (int i = 0; i < 100; ++i) hub_->Wake(*job);
  hub_->Stop();
  EXPECT_EQ(off_thread.load(), 100);
}

TEST_F(WatchHubTest, ShuttingDownWakesEveryCursorAndMakesItUnavailable) {
  const std::string id = StoredWith(0);
  Live(id, 1);
  std::unique_ptr<WatchCursor> cursor = Open(id);
  hub_->BeginShutdown();
  EXPECT_EQ(wakes_.load(), 1);
  EXPECT_TRUE(absl::IsUnavailable(cursor->Next().status()));
  EXPECT_TRUE(absl::IsUnavailable(hub_->Open(id, {}, [] {}).status()));
}

}  // namespace
}  // namespace rpgpe
