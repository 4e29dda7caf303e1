// JobManager when its store fails (tests/support/fault_injecting_job_store.h
// over an in-memory SQLite store): what the store contract (server/job_store.h)
// says the manager does with each answer. A refused commit fails that job and
// only it; UNAVAILABLE makes a job wait and it ends as an uninterrupted run
// would; a fenced answer makes the manager step down without writing again.
#include <gtest/gtest.h>

#include <chrono>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "server/job_manager.h"
#include "tests/support/fault_injecting_job_store.h"
#include "tests/support/job_manager_testing.h"

namespace rpgpe {
namespace {

class JobManagerStoreTest : public ::testing::TestWithParam<int> {
 protected:
  void SetUp() override {
    absl::StatusOr<std::unique_ptr<JobStore>> sqlite = OpenSqliteJobStore(":memory:");
    ASSERT_TRUE(sqlite.ok()) << sqlite.status();
    sqlite_ = *std::move(sqlite);
    store_ = std::make_unique<FaultInjectingJobStore>(sqlite_.get());
  }

  // commit_interval_ms = the test's parameter (20: group commits; 0: strict).
  std::unique_ptr<JobManager> NewManager() {
    JobManagerOptions options;
    options.commit_interval_ms = GetParam();
    return std::make_unique<JobManager>(
        store_.get(),
        [this](const JobRunContext& context) -> std::unique_ptr<RolloutBackend> {
          return std::make_unique<ControlledBackend>(&control_, context.stop, context.job_id);
        },
        &clock_, options);
  }

  // Polls until `id` is final in the manager (30 s at most); its state.
  static JobState AwaitFinal(JobManager& jobs, const std::string& id) {
    for (int i = 0; i < 3000; ++i) {
      absl::StatusOr<Job> job = jobs.GetJob(id);
      if (job.ok() && IsFinal(job->state)) return job->state;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return jobs.GetJob(id)->state;
  }

  int64_t Writes() const {
    int64_t n = 0;
    for (int op = 0; op < kStoreOpCount; ++op) {
      if (IsStoreWrite(static_cast<StoreOp>(op))) n += store_->calls(static_cast<StoreOp>(op));
    }
    return n;
  }

  FakeClock clock_;
  ControlledBackend::Control control_;
  std::unique_ptr<JobStore> sqlite_;
  std::unique_ptr<FaultInjectingJobStore> store_;
};

TEST_P(JobManagerStoreTest, AJobWhoseIterationsTheStoreRefusesFailsAndTheOtherEndsAsLocal) {
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> a = jobs->Submit(LqRequest(6));
  ASSERT_TRUE(a.ok()) << a.status();
  // The next job's id: ids are "j-<prefix>-<n>".
  const std::string b_id = absl::StrCat("j-", sqlite_->id_prefix(), "-2");
  store_->FailCommitsOfJob(b_id, absl::DataLossError("a damaged row"));
  absl::StatusOr<std::string> b = jobs->Submit(LqRequest(6));
  ASSERT_TRUE(b.ok()) << b.status();
  ASSERT_EQ(*b, b_id);
  EXPECT_EQ(AwaitFinal(*jobs, *a), JobState::kSucceeded);
  EXPECT_EQ(AwaitFinal(*jobs, *b), JobState::kFailed);
  EXPECT_EQ(jobs->GetJob(*b)->error, "committing its iterations: a damaged row");
  // Committed before it was reported: the store says so too.
  EXPECT_EQ(sqlite_->GetJob(*b)->state, JobState::kFailed);
  EXPECT_EQ(sqlite_->GetJob(*b)->iterations_done, 0);
  absl::StatusOr<std::vector<IterationRecord>> history = jobs->History(*a);
  ASSERT_TRUE(history.ok());
  ExpectSameRecords(*history, LocalRecords(LqRequest(6)));
  EXPECT_GT(
      store_->failures(GetParam() == 0 ? StoreOp::kCommitIteration : StoreOp::kCommitIterations),
      0);
}

TEST_P(JobManagerStoreTest, AnUnavailableStoreMakesTheJobWaitAndItEndsAsAnUninterruptedRun) {
  store_->FailCommits(absl::UnavailableError("database is locked"), 4);
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest(6));
  ASSERT_TRUE(id.ok()) << id.status();
  EXPECT_EQ(AwaitFinal(*jobs, *id), JobState::kSucceeded);
  EXPECT_EQ(
      store_->failures(StoreOp::kCommitIteration) + store_->failures(StoreOp::kCommitIterations),
      4);
  TrainingResult local_result;
  const std::vector<IterationRecord> local = LocalRecords(LqRequest(6), &local_result);
  absl::StatusOr<std::vector<IterationRecord>> stored = sqlite_->History(*id);
  ASSERT_TRUE(stored.ok());
  ExpectSameRecords(*stored, local);
  EXPECT_EQ(jobs->Result(*id)->test_return, local_result.test_return);
}

TEST_P(JobManagerStoreTest, WhileTheStoreCannotWriteTheJobSaysItIsPausedAndTheHealthSaysDegraded) {
  store_->FailCommits(absl::UnavailableError("database or disk is full"));
  std::unique_ptr<JobManager> jobs = NewManager();
  std::vector<StoreCondition> seen;  // what a health service would have been told
  absl::Mutex seen_mu;
  jobs->store_health().SetListener([&](const StoreHealthView& v) {
    absl::MutexLock lock(&seen_mu);
    seen.push_back(v.condition);
  });
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest(6));
  ASSERT_TRUE(id.ok()) << id.status();
  absl::StatusOr<Job> paused;
  for (int i = 0; i < 3000; ++i) {
    paused = jobs->GetJob(*id);
    if (paused.ok() && !paused->reason.empty()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ASSERT_TRUE(paused.ok()) << paused.status();
  EXPECT_EQ(paused->state, JobState::kRunning);
  EXPECT_EQ(paused->reason,
            "paused since 2023-11-14 22:13:20 UTC: the job store cannot take writes (database or "
            "disk is full); nothing committed is lost, and the job goes on when writes succeed "
            "again");
  const StoreHealthView degraded = jobs->store_health().Get();
  EXPECT_EQ(degraded.condition, StoreCondition::kDegraded);
  EXPECT_EQ(degraded.since_unix_ms, 1'700'000'000'000);
  // Space returns: the job ends as an uninterrupted run, its reason gone.
  store_->ClearFaults();
  EXPECT_EQ(AwaitFinal(*jobs, *id), JobState::kSucceeded);
  EXPECT_EQ(jobs->GetJob(*id)->reason, "");
  EXPECT_EQ(jobs->store_health().Get().condition, StoreCondition::kWritable);
  absl::StatusOr<std::vector<IterationRecord>> stored = sqlite_->History(*id);
  ASSERT_TRUE(stored.ok());
  ExpectSameRecords(*stored, LocalRecords(LqRequest(6), nullptr));
  absl::MutexLock lock(&seen_mu);
  EXPECT_EQ(seen, (std::vector<StoreCondition>{StoreCondition::kWritable, StoreCondition::kDegraded,
                                               StoreCondition::kWritable}));
}

TEST(StoreHealth, OnlyUnavailableAndFencedAnswersChangeItAndFencedIsSticky) {
  FakeClock clock;
  StoreHealth health(&clock);
  health.Observe(absl::InvalidArgumentError("no such job"));  // about the request
  health.Observe(absl::DataLossError("a damaged row"));
  EXPECT_EQ(health.Get().condition, StoreCondition::kWritable);
  EXPECT_EQ(StoreHealth::PauseReason(health.Get()), "");
  health.Observe(absl::UnavailableError("disk I/O error"));
  clock.Set(1'700'000'005'000);
  health.Observe(absl::UnavailableError("database or disk is full"));
  EXPECT_EQ(health.Get().condition, StoreCondition::kDegraded);
  EXPECT_EQ(health.Get().since_unix_ms, 1'700'000'000'000);             // the first failure
  EXPECT_EQ(health.Get().error.message(), "database or disk is full");  // the latest
  health.Observe(absl::OkStatus());
  EXPECT_EQ(health.Get().condition, StoreCondition::kWritable);
  health.Observe(StoreFencedError("the file was deleted"));
  health.Observe(absl::OkStatus());
  health.Observe(absl::UnavailableError("database is locked"));
  EXPECT_EQ(health.Get().condition, StoreCondition::kFenced);
  EXPECT_EQ(StoreHealth::PauseReason(health.Get()),
            "stopped since 2023-11-14 22:13:25 UTC: this coordinator stepped down, its job store "
            "refuses its writes (the file was deleted); a coordinator that owns the store "
            "continues the job");
}

TEST_P(JobManagerStoreTest, AFencedStoreMakesTheManagerStepDownWithoutWritingAgain) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 2;  // iterations 0 and 1 are published
  }
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest(6));
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(control_.WaitHeld());
  store_->FailCommits(StoreFencedError("the lease is another coordinator's"));
  {
    absl::MutexLock lock(&control_.mu);
    control_.release = true;  // iteration 2's commit (strict) or the next round is refused
  }
  // Stepped down: new work is refused, naming why.
  absl::StatusOr<std::string> refused;
  for (int i = 0; i < 3000; ++i) {
    refused = jobs->Submit(LqRequest(6));
    if (!refused.ok()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  ASSERT_FALSE(refused.ok());
  EXPECT_TRUE(absl::IsUnavailable(refused.status())) << refused.status();
  EXPECT_THAT(refused.status().message(), ::testing::HasSubstr("stepped down"));
  EXPECT_EQ(jobs->store_health().Get().condition, StoreCondition::kFenced);
  const int64_t writes = Writes();
  jobs->Shutdown();
  jobs.reset();
  // Nothing written after the fence, also not at shutdown; the job is not
  // failed: its state is the new owner's.
  EXPECT_EQ(Writes(), writes);
  absl::StatusOr<StoredJob> stored = sqlite_->GetJob(*id);
  ASSERT_TRUE(stored.ok());
  EXPECT_EQ(stored->state, JobState::kRunning);
  EXPECT_LE(stored->iterations_done, 2);
}

TEST_P(JobManagerStoreTest, AFinishTheStoreRefusesFailsTheJobWithTheStoresReason) {
  store_->FailNthWrite(1, absl::DataLossError("no room for the result"), StoreOp::kFinish);
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest(4));
  ASSERT_TRUE(id.ok()) << id.status();
  EXPECT_EQ(AwaitFinal(*jobs, *id), JobState::kFailed);
  EXPECT_EQ(jobs->GetJob(*id)->error, "no room for the result");
  // Every iteration it published was committed before it failed.
  EXPECT_EQ(sqlite_->GetJob(*id)->state, JobState::kFailed);
  EXPECT_EQ(sqlite_->GetJob(*id)->iterations_done, 4);
}

TEST_P(JobManagerStoreTest, ACancelWaitsForAnUnavailableStoreAndCommitsEveryPublishedIteration) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 3;  // iterations 0, 1, 2 are published
  }
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest(6));
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(control_.WaitHeld());
  store_->FailCommits(absl::UnavailableError("database is locked"), 2);
  absl::StatusOr<Job> cancelled = jobs->Cancel(*id);
  ASSERT_TRUE(cancelled.ok()) << cancelled.status();
  EXPECT_EQ(cancelled->state, JobState::kCancelled);
  EXPECT_EQ(cancelled->iteration, 3);
  EXPECT_EQ(sqlite_->GetJob(*id)->state, JobState::kCancelled);
  EXPECT_EQ(sqlite_->GetJob(*id)->iterations_done, 3);
}

TEST_P(JobManagerStoreTest, ACancelWhoseIterationsTheStoreRefusesEndsAtTheLastCommittedOne) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 3;
  }
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest(6));
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(control_.WaitHeld());
  store_->FailCommitsOfJob(*id, absl::DataLossError("a damaged row"));
  absl::StatusOr<Job> cancelled = jobs->Cancel(*id);
  ASSERT_TRUE(cancelled.ok()) << cancelled.status();
  EXPECT_EQ(cancelled->state, JobState::kCancelled);
  // What the manager shows is what the store holds (all 3 in strict mode,
  // where each was committed before it was published).
  const int64_t stored = sqlite_->GetJob(*id)->iterations_done;
  EXPECT_EQ(cancelled->iteration, stored);
  if (GetParam() == 0) {
    EXPECT_EQ(stored, 3);
  }
  EXPECT_EQ(sqlite_->GetJob(*id)->state, JobState::kCancelled);
  absl::StatusOr<std::vector<IterationRecord>> history = jobs->History(*id);
  ASSERT_TRUE(history.ok());
  EXPECT_EQ(static_cast<int64_t>(history->size()), stored);
}

INSTANTIATE_TEST_SUITE_P(CommitModes, JobManagerStoreTest, ::testing::Values(20, 0),
                         [](const ::testing::TestParamInfo<int>& info) {
                           return info.param == 0 ? std::string("Strict") : std::string("Group");
                         });

}  // namespace
}  // namespace rpgpe
