// Tests of the fault-injecting job store (tests/support/
// fault_injecting_job_store.h) over an in-memory SQLite store: each fault
// fails exactly the calls it names, with the status it was given, without
// writing; slow reads wait through the injected sleep; calls are counted.
#include "tests/support/fault_injecting_job_store.h"

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/job_store.h"
#include "tests/support/job_store_testing.h"

namespace rpgpe {
namespace {

using ::testing::ElementsAre;
using ::testing::IsEmpty;

class FaultInjectingJobStoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::unique_ptr<JobStore>> sqlite = OpenSqliteJobStore(":memory:");
    ASSERT_TRUE(sqlite.ok()) << sqlite.status();
    sqlite_ = *std::move(sqlite);
    store_ = std::make_unique<FaultInjectingJobStore>(sqlite_.get(), [this](absl::Duration d) {
      absl::MutexLock lock(&sleeps_mu_);
      sleeps_.push_back(d);
    });
  }

  // Creates `n` jobs through the wrapper; their ids.
  std::vector<std::string> CreateJobs(int n) {
    std::vector<std::string> ids;
    for (int k = 0; k < n; ++k) {
      absl::StatusOr<std::string> id = store_->CreateJob(Spec("a"), "a", 1);
      EXPECT_TRUE(id.ok()) << id.status();
      ids.push_back(id.value_or(""));
    }
    return ids;
  }

  std::vector<absl::Duration> sleeps() {
    absl::MutexLock lock(&sleeps_mu_);
    return sleeps_;
  }

  std::unique_ptr<JobStore> sqlite_;
  std::unique_ptr<FaultInjectingJobStore> store_;
  absl::Mutex sleeps_mu_;
  std::vector<absl::Duration> sleeps_ ABSL_GUARDED_BY(sleeps_mu_);
};

TEST_F(FaultInjectingJobStoreTest, WithoutFaultsPassesEverythingThroughAndCountsIt) {
  const std::vector<std::string> ids = CreateJobs(2);
  CommitRange(*store_, ids[0], 0, 3);
  ASSERT_TRUE(store_->CommitIterations({Batch(ids[1], 0, 2)}, 5).ok());
  ASSERT_TRUE(store_->SetState(ids[1], JobState::kCancelled, "", 6).ok());
  ExpectCommitted(*store_, ids[0], 3);  // GetJob, History
  ExpectCommitted(*sqlite_, ids[1], 2);
  EXPECT_EQ(store_->id_prefix(), sqlite_->id_prefix());
  EXPECT_EQ(store_->calls(StoreOp::kCreateJob), 2);
  EXPECT_EQ(store_->calls(StoreOp::kCommitIteration), 3);
  EXPECT_EQ(store_->calls(StoreOp::kCommitIterations), 1);
  EXPECT_EQ(store_->calls(StoreOp::kSetState), 1);
  EXPECT_EQ(store_->calls(StoreOp::kGetJob), 1);
  EXPECT_EQ(store_->calls(StoreOp::kHistory), 1);
  EXPECT_EQ(store_->calls(StoreOp::kListJobs), 0);
  for (int op = 0; op < kStoreOpCount; ++op) {
    EXPECT_EQ(store_->failures(static_cast<StoreOp>(op)), 0) << op;
  }
  EXPECT_THAT(sleeps(), IsEmpty());
}

TEST_F(FaultInjectingJobStoreTest, FailsTheNthWriteOfAnyKindWithoutWriting) {
  store_->FailNthWrite(3, absl::UnavailableError("busy"));
  const std::vector<std::string> ids = CreateJobs(1);                     // write 1
  ASSERT_TRUE(store_->SetState(ids[0], JobState::kRunning, "", 2).ok());  // write 2
  ASSERT_TRUE(store_->GetJob(ids[0]).ok());                               // a read: not counted
  absl::Status third = store_->CommitIteration(ids[0], Record(0), State(0), 3);
  EXPECT_THAT(third, StatusIs(absl::StatusCode::kUnavailable));
  EXPECT_EQ(third.message(), "busy");
  ExpectCommitted(*sqlite_, ids[0], 0);  // it never reached the store
  // Once: the next write passes.
  CommitRange(*store_, ids[0], 0, 1);
  ExpectCommitted(*sqlite_, ids[0], 1);
  EXPECT_EQ(store_->calls(StoreOp::kCommitIteration), 2);
  EXPECT_EQ(store_->failures(StoreOp::kCommitIteration), 1);
}

TEST_F(FaultInjectingJobStoreTest, FailsTheNthWriteOfAChosenOperation) {
  const std::vector<std::string> ids = CreateJobs(2);
  store_->FailNthWrite(2, absl::DataLossError("damaged"), StoreOp::kSetState);
  CommitRange(*store_, ids[0], 0, 2);  // other operations do not count
  ASSERT_TRUE(store_->SetState(ids[0], JobState::kRunning, "", 2).ok());
  CommitRange(*store_, ids[0], 2, 3);
  EXPECT_THAT(store_->SetState(ids[1], JobState::kRunning, "", 3),
              StatusIs(absl::StatusCode::kDataLoss));
  absl::StatusOr<StoredJob> job = sqlite_->GetJob(ids[1]);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->state, JobState::kPending);
  ASSERT_TRUE(store_->SetState(ids[1], JobState::kRunning, "", 4).ok());
  EXPECT_EQ(store_->failures(StoreOp::kSetState), 1);
  EXPECT_EQ(store_->failures(StoreOp::kCommitIteration), 0);
}

TEST_F(FaultInjectingJobStoreTest, PendingNthWriteFaultsCountOnTheirOwn) {
  const std::vector<std::string> ids = CreateJobs(1);
  store_->FailNthWrite(1, absl::UnavailableError("first"));
  store_->FailNthWrite(2, absl::UnavailableError("second"));
  EXPECT_EQ(store_->SetState(ids[0], JobState::kRunning, "", 2).message(), "first");
  EXPECT_EQ(store_->SetState(ids[0], JobState::kRunning, "", 2).message(), "second");
  EXPECT_TRUE(store_->SetState(ids[0], JobState::kRunning, "", 2).ok());
}

TEST_F(FaultInjectingJobStoreTest, FailsTheNextKCommitsOrEveryOne) {
  const std::vector<std::string> ids = CreateJobs(1);
  store_->FailCommits(absl::UnavailableError("disk busy"), 2);
  EXPECT_THAT(store_->CommitIteration(ids[0], Record(0), State(0), 1),
              StatusIs(absl::StatusCode::kUnavailable));
  EXPECT_THAT(store_->CommitIterations({Batch(ids[0], 0, 1)}, 1),
              StatusIs(absl::StatusCode::kUnavailable));
  ASSERT_TRUE(store_->SetState(ids[0], JobState::kRunning, "", 2).ok());  // not a commit
  CommitRange(*store_, ids[0], 0, 1);                                     // the third passes
  store_->FailCommits(StoreFencedError("lease lost"));                    // every one from now on
  for (int k = 0; k < 3; ++k) {
    absl::Status s = store_->CommitIterations({Batch(ids[0], 1, 2)}, 3);
    EXPECT_TRUE(IsStoreFenced(s)) << s;
  }
  ExpectCommitted(*sqlite_, ids[0], 1);
  store_->ClearFaults();
  CommitRange(*store_, ids[0], 1, 2);
  ExpectCommitted(*sqlite_, ids[0], 2);
  EXPECT_EQ(store_->failures(StoreOp::kCommitIteration), 1);
  EXPECT_EQ(store_->failures(StoreOp::kCommitIterations), 4);
}

TEST_F(FaultInjectingJobStoreTest, FailsEveryCommitThatIncludesAChosenJob) {
  const std::vector<std::string> ids = CreateJobs(3);
  store_->FailCommitsOfJob(ids[1], absl::DataLossError("row of job 2 damaged"));
  // A group commit with the job fails as a whole (nothing written).
  absl::Status group =
      store_->CommitIterations({Batch(ids[0], 0, 1), Batch(ids[1], 0, 1), Batch(ids[2], 0, 1)}, 1);
  EXPECT_THAT(group, StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_EQ(group.message(), "row of job 2 damaged");
  for (const std::string& id : ids) ExpectCommitted(*sqlite_, id, 0);
  // One by one, only the job's own commit fails.
  EXPECT_TRUE(store_->CommitIterations({Batch(ids[0], 0, 1)}, 2).ok());
  EXPECT_THAT(store_->CommitIterations({Batch(ids[1], 0, 1)}, 2),
              StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_THAT(store_->CommitIteration(ids[1], Record(0), State(0), 2),
              StatusIs(absl::StatusCode::kDataLoss));
  EXPECT_TRUE(store_->CommitIterations({Batch(ids[0], 1, 2), Batch(ids[2], 0, 1)}, 2).ok());
  ExpectCommitted(*sqlite_, ids[0], 2);
  ExpectCommitted(*sqlite_, ids[1], 0);
  ExpectCommitted(*sqlite_, ids[2], 1);
  // Its other writes pass.
  EXPECT_TRUE(store_->SetState(ids[1], JobState::kFailed, "x", 3).ok());
}

TEST_F(FaultInjectingJobStoreTest, SlowReadsWaitThroughTheInjectedSleepAndWritesDoNot) {
  const std::vector<std::string> ids = CreateJobs(1);
  store_->SlowReads(absl::Milliseconds(250));
  CommitRange(*store_, ids[0], 0, 2);
  EXPECT_THAT(sleeps(), IsEmpty());
  ASSERT_TRUE(store_->GetJob(ids[0]).ok());
  ASSERT_TRUE(store_->ListJobs().ok());
  ASSERT_TRUE(store_->History(ids[0]).ok());
  ASSERT_TRUE(store_->HistoryRange(ids[0], 0, 1, RecordFields::kScalars).ok());
  ASSERT_TRUE(store_->FirstIteration(ids[0]).ok());
  ASSERT_TRUE(store_->UnfinishedJobIds().ok());
  EXPECT_EQ(sleeps().size(), 6u);
  for (absl::Duration d : sleeps()) EXPECT_EQ(d, absl::Milliseconds(250));
  store_->SlowReads(absl::ZeroDuration());
  ASSERT_TRUE(store_->GetJob(ids[0]).ok());
  EXPECT_EQ(sleeps().size(), 6u);
  EXPECT_EQ(store_->calls(StoreOp::kGetJob), 2);
}

// Concurrent writers: the n-th write fails for exactly one of them.
TEST_F(FaultInjectingJobStoreTest, AFaultFiresForExactlyOneOfConcurrentWrites) {
  constexpr int kThreads = 8;
  const std::vector<std::string> ids = CreateJobs(kThreads);
  store_->FailNthWrite(5, absl::UnavailableError("once"), StoreOp::kCommitIteration);
  store_->FailCommits(absl::UnavailableError("twice"), 2);
  std::atomic<int> failed{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      for (int64_t i = 0; i < 4;) {
        if (store_->CommitIteration(ids[t], Record(i), State(i), i).ok()) {
          ++i;
        } else {
          ++failed;
        }
      }
    });
  }
  for (std::thread& thread : threads) thread.join();
  EXPECT_EQ(failed.load(), 3);
  EXPECT_EQ(store_->failures(StoreOp::kCommitIteration), 3);
  EXPECT_EQ(store_->calls(StoreOp::kCommitIteration), kThreads * 4 + 3);
  for (const std::string& id : ids) ExpectCommitted(*sqlite_, id, 4);
}

TEST(StoreOp, NamesAndKinds) {
  EXPECT_EQ(StoreOpName(StoreOp::kCommitIterations), "CommitIterations");
  EXPECT_EQ(StoreOpName(StoreOp::kUnfinishedJobIds), "UnfinishedJobIds");
  std::vector<std::string_view> writes;
  for (int op = 0; op < kStoreOpCount; ++op) {
    if (IsStoreWrite(static_cast<StoreOp>(op)))
      writes.push_back(StoreOpName(static_cast<StoreOp>(op)));
  }
  EXPECT_THAT(writes, ElementsAre("CreateJob", "CreateFork", "DeleteJob", "Reopen", "BindSpec",
                                  "CommitIteration", "CommitIterations", "SetState", "Finish"));
}

}  // namespace
}  // namespace rpgpe
