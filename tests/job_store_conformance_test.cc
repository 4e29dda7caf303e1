// The JobStore conformance suite (tests/job_store_conformance.h): the
// contract of server/job_store.h, run against the SQLite store (in memory
// and on a file), and against the wrappers over it (ForwardingJobStore,
// and FaultInjectingJobStore without faults), which must be transparent.
// Ids, CreateJob / CreateFork, the preconditions of CommitIteration(s) and
// the all-or-nothing group commit, the finality of SetState / Finish,
// DeleteJob / Reopen / BindSpec, History / HistoryRange with RecordFields,
// FirstIteration, UnfinishedJobIds, NotFound for unknown ids, the error
// codes.
#include "tests/job_store_conformance.h"

#include <atomic>
#include <cstdint>
#include <memory>
#include <set>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/job_store.h"
#include "server/job_store_wrapper.h"
#include "service/job.h"
#include "tests/support/fault_injecting_job_store.h"
#include "tests/support/job_store_testing.h"

namespace rpgpe {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;
using ::testing::SizeIs;

// A wrapper that owns the store it wraps (the factories hand out one
// object).
template <typename Wrapper>
class Owning : public Wrapper {
 public:
  explicit Owning(std::unique_ptr<JobStore> target)
      : Wrapper(target.get()), owned_(std::move(target)) {}

 private:
  std::unique_ptr<JobStore> owned_;
};

absl::StatusOr<std::unique_ptr<JobStore>> OpenSqliteFile(const std::string& dir) {
  return OpenSqliteJobStore(dir + "/jobs.db");
}

template <typename Wrapper>
absl::StatusOr<std::unique_ptr<JobStore>> OpenWrappedSqliteFile(const std::string& dir) {
  absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteFile(dir);
  if (!store.ok()) return store.status();
  return std::unique_ptr<JobStore>(std::make_unique<Owning<Wrapper>>(*std::move(store)));
}

INSTANTIATE_TEST_SUITE_P(
    Stores, JobStoreConformanceTest,
    ::testing::Values(
        JobStoreFactory{"SqliteInMemory",
                        [](const std::string&) { return OpenSqliteJobStore(":memory:"); },
                        /*persistent=*/false},
        JobStoreFactory{"SqliteFile", OpenSqliteFile},
        JobStoreFactory{"ForwardingOverSqlite", OpenWrappedSqliteFile<ForwardingJobStore>},
        JobStoreFactory{"FaultInjectingWithoutFaultsOverSqlite",
                        OpenWrappedSqliteFile<FaultInjectingJobStore>}),
    JobStoreFactoryName);

TEST_P(JobStoreConformanceTest, CreateGetAndList) {
  std::vector<std::string> ids;
  for (int k = 0; k < 3; ++k) {
    absl::StatusOr<std::string> id =
        store_->CreateJob(Spec(absl::StrCat("job", k)), absl::StrCat("job", k), 100 + k);
    ASSERT_TRUE(id.ok()) << id.status();
    ids.push_back(*id);
  }
  EXPECT_THAT(ids, ElementsAre(Id(1), Id(2), Id(3)));

  absl::StatusOr<StoredJob> job = store_->GetJob(Id(2));
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->id, Id(2));
  EXPECT_EQ(job->name, "job1");
  EXPECT_THAT(job->spec, Equals(Spec("job1")));
  EXPECT_EQ(job->state, JobState::kPending);
  EXPECT_EQ(job->error, "");
  EXPECT_EQ(job->iterations_done, 0);
  EXPECT_FALSE(job->checkpoint.has_value());
  EXPECT_FALSE(job->latest.has_value());
  EXPECT_FALSE(job->result.has_value());
  EXPECT_EQ(job->created_unix_ms, 101);
  EXPECT_EQ(job->updated_unix_ms, 101);

  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  ASSERT_THAT(*jobs, SizeIs(3));
  for (int k = 0; k < 3; ++k) {
    EXPECT_EQ((*jobs)[k].id, ids[k]);
    EXPECT_THAT((*jobs)[k].spec, Equals(Spec(absl::StrCat("job", k))));
    EXPECT_EQ((*jobs)[k].created_unix_ms, 100 + k);
  }
  absl::StatusOr<std::vector<IterationRecord>> history = store_->History(Id(1));
  ASSERT_TRUE(history.ok()) << history.status();
  EXPECT_THAT(*history, SizeIs(0));
}

TEST_P(JobStoreConformanceTest, JobSummariesAreListJobsSummarizedForEveryKindOfJob) {
  // 0: no iterations. 1: iterations, a best so far in its checkpoint, the
  // latest record a test iteration (5). 2: failed, with an error. 3:
  // succeeded with test episodes, its result's best and test return. 4:
  // succeeded without test episodes (its result's test return is not
  // shown), no best. 5: a fork of 1.
  JobSpec tested = Spec("tested");
  tested.test_episodes = 4;
  JobSpec untested = Spec("e");
  untested.test_episodes = 0;
  const std::vector<JobSpec> specs = {Spec("a"), Spec("bb"), Spec("ccc"), tested, untested};
  std::vector<std::string> ids;
  for (size_t k = 0; k < specs.size(); ++k) {
    absl::StatusOr<std::string> id = store_->CreateJob(specs[k], absl::StrCat("job", k), 10);
    ASSERT_TRUE(id.ok()) << id.status();
    ids.push_back(*id);
  }
  TrainerState with_best = State(5);
  with_best.best = BestIterate{5, -85.0, with_best.dist, {}};
  for (int64_t i = 0; i <= 5; ++i) {
    ASSERT_TRUE(store_->CommitIteration(ids[1], Record(i), i == 5 ? with_best : State(i), 20).ok());
  }
  ASSERT_TRUE(store_->CommitIteration(ids[2], Record(0), State(0), 20).ok());
  ASSERT_TRUE(store_->SetState(ids[2], JobState::kFailed, "diverged at 1", 30).ok());
  for (const int k : {3, 4}) {
    ASSERT_TRUE(store_->CommitIteration(ids[k], Record(0), State(0), 20).ok());
    TrainingResult result = Result({1.5, -2.0}, {0.5, 0.25}, -7.25, 1);
    if (k == 3) result.best = BestIterate{1, -6.5, result.dist, {}};
    ASSERT_TRUE(store_->Finish(ids[k], result, 40).ok());
  }
  absl::StatusOr<std::string> fork = store_->CreateFork(specs[1], "fork", ids[1], with_best, 50);
  ASSERT_TRUE(fork.ok()) << fork.status();

  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  absl::StatusOr<std::vector<JobSummary>> summaries = store_->ListJobSummaries();
  ASSERT_TRUE(summaries.ok()) << summaries.status();
  ASSERT_THAT(*summaries, SizeIs(6));
  ASSERT_THAT(*jobs, SizeIs(6));
  for (size_t k = 0; k < jobs->size(); ++k) {
    SCOPED_TRACE(k);
    ExpectSameSummary((*summaries)[k], SummarizeStoredJob((*jobs)[k]));
  }
  // What SummarizeStoredJob makes of them, spelled out.
  const std::vector<JobSummary>& s = *summaries;
  EXPECT_EQ(s[0].iteration, 0);
  EXPECT_FALSE(s[0].mean_return.has_value());
  EXPECT_EQ(s[1].iteration, 6);
  EXPECT_EQ(s[1].mean_return, -95.0);
  EXPECT_EQ(s[1].test_return, -85.0);  // Record(5) is a test iteration
  EXPECT_EQ(s[1].best_test_return, -85.0);
  EXPECT_EQ(s[1].best_iteration, 5);
  EXPECT_EQ(s[1].env, "lq");
  EXPECT_EQ(s[1].method, "r-pgpe-ob");
  EXPECT_EQ(s[1].iterations, 50);
  EXPECT_EQ(s[2].state, JobState::kFailed);
  EXPECT_EQ(s[2].error, "diverged at 1");
  EXPECT_EQ(s[3].state, JobState::kSucceeded);
  EXPECT_EQ(s[3].test_return, -7.25);  // the result's
  EXPECT_EQ(s[3].best_test_return, -6.5);
  EXPECT_EQ(s[3].best_iteration, 1);
  EXPECT_EQ(s[4].test_return, -90.0);  // no test episodes: the latest record's
  EXPECT_FALSE(s[4].best_test_return.has_value());
  EXPECT_EQ(s[5].id, *fork);
  EXPECT_EQ(s[5].iteration, 6);
  EXPECT_EQ(s[5].best_test_return, -85.0);  // the parent's state it starts from
}

TEST_P(JobStoreConformanceTest, EmptyStoreListsNothing) {
  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  EXPECT_THAT(*jobs, SizeIs(0));
}

TEST_P(JobStoreConformanceTest, IdsAreUniqueAndMonotonicAcrossReopen) {
  std::vector<std::string> ids;
  for (int session = 0; session < 3; ++session) {
    if (session > 0) {
      ASSERT_NO_FATAL_FAILURE(Reopen());
    }
    for (int k = 0; k < 2; ++k) {
      absl::StatusOr<std::string> id = store_->CreateJob(Spec("x"), "x", session);
      ASSERT_TRUE(id.ok()) << id.status();
      ids.push_back(*id);
    }
  }
  ASSERT_THAT(ids, SizeIs(6));
  for (size_t k = 0; k < ids.size(); ++k) {
    EXPECT_EQ(IdNumber(ids[k]), static_cast<int64_t>(k) + 1) << ids[k];
  }
  EXPECT_EQ(std::set<std::string>(ids.begin(), ids.end()).size(), ids.size());
}

TEST_P(JobStoreConformanceTest, CommitsInOrder) {
  absl::StatusOr<std::string> id = store_->CreateJob(Spec("a"), "a", 10);
  ASSERT_TRUE(id.ok()) << id.status();
  absl::StatusOr<std::string> other = store_->CreateJob(Spec("b"), "b", 11);
  ASSERT_TRUE(other.ok()) << other.status();
  CommitRange(*store_, *id, 0, 5);

  absl::StatusOr<StoredJob> job = store_->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->iterations_done, 5);
  ASSERT_TRUE(job->checkpoint.has_value());
  EXPECT_THAT(*job->checkpoint, Equals(State(4)));
  ASSERT_TRUE(job->latest.has_value());
  EXPECT_THAT(*job->latest, Equals(Record(4)));
  EXPECT_EQ(job->created_unix_ms, 10);
  EXPECT_EQ(job->updated_unix_ms, 1004);

  absl::StatusOr<std::vector<IterationRecord>> history = store_->History(*id);
  ASSERT_TRUE(history.ok()) << history.status();
  ASSERT_THAT(*history, SizeIs(5));
  for (int i = 0; i < 5; ++i) EXPECT_THAT((*history)[i], Equals(Record(i)));

  // The other job is untouched.
  absl::StatusOr<StoredJob> untouched = store_->GetJob(*other);
  ASSERT_TRUE(untouched.ok()) << untouched.status();
  EXPECT_EQ(untouched->iterations_done, 0);
  EXPECT_FALSE(untouched->latest.has_value());

  // ListJobs carries the latest record too.
  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  ASSERT_THAT(*jobs, SizeIs(2));
  ExpectSameStoredJob((*jobs)[0], *job);
}

TEST_P(JobStoreConformanceTest, OutOfOrderAndDuplicateCommitsAreRejected) {
  absl::StatusOr<std::string> id = store_->CreateJob(Spec("a"), "a", 10);
  ASSERT_TRUE(id.ok()) << id.status();

  absl::Status gap = store_->CommitIteration(*id, Record(1), State(1), 50);
  EXPECT_THAT(gap, StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(gap.message(), HasSubstr("iteration 1 committed out of order, expected 0"));

  CommitRange(*store_, *id, 0, 2);
  absl::StatusOr<StoredJob> before = store_->GetJob(*id);
  ASSERT_TRUE(before.ok()) << before.status();

  absl::Status skip = store_->CommitIteration(*id, Record(3), State(3), 60);
  EXPECT_THAT(skip, StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_EQ(skip.message(),
            absl::StrCat("job ", *id, ": iteration 3 committed out of order, expected 2"));
  for (int64_t i : {1, 0, -1}) {
    absl::Status dup = store_->CommitIteration(*id, Record(i), State(i), 70);
    EXPECT_THAT(dup, StatusIs(absl::StatusCode::kFailedPrecondition)) << i;
    EXPECT_THAT(dup.message(), HasSubstr("expected 2"));
  }

  absl::StatusOr<StoredJob> after = store_->GetJob(*id);
  ASSERT_TRUE(after.ok()) << after.status();
  ExpectSameStoredJob(*after, *before);
  absl::StatusOr<std::vector<IterationRecord>> history = store_->History(*id);
  ASSERT_TRUE(history.ok()) << history.status();
  EXPECT_THAT(*history, ElementsAre(Equals(Record(0)), Equals(Record(1))));

  // The next one in order still commits.
  CommitRange(*store_, *id, 2, 3);
}

TEST_P(JobStoreConformanceTest, CheckpointMustContinueAtTheNextIteration) {
  absl::StatusOr<std::string> id = store_->CreateJob(Spec("a"), "a", 10);
  ASSERT_TRUE(id.ok()) << id.status();
  absl::Status s = store_->CommitIteration(*id, Record(0), State(3), 20);
  EXPECT_THAT(s, StatusIs(absl::StatusCode::kInvalidArgument));
  absl::StatusOr<StoredJob> job = store_->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->iterations_done, 0);
  EXPECT_EQ(job->updated_unix_ms, 10);
}

TEST_P(JobStoreConformanceTest, StateTransitionsAndFinalStates) {
  absl::StatusOr<std::string> id = store_->CreateJob(Spec("a"), "a", 10);
  ASSERT_TRUE(id.ok()) << id.status();

  int64_t now = 20;
  for (JobState state : {JobState::kWaitingForWorkers, JobState::kRunning, JobState::kPending,
                         JobState::kRunning, JobState::kRunning}) {
    ASSERT_TRUE(store_->SetState(*id, state, "", ++now).ok()) << JobStateName(state);
    absl::StatusOr<StoredJob> job = store_->GetJob(*id);
    ASSERT_TRUE(job.ok()) << job.status();
    EXPECT_EQ(job->state, state);
    EXPECT_EQ(job->updated_unix_ms, now);
  }
  CommitRange(*store_, *id, 0, 2);

  // SUCCEEDED only through Finish; invalid values never.
  EXPECT_THAT(store_->SetState(*id, JobState::kSucceeded, "", 40),
              StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(store_->SetState(*id, static_cast<JobState>(0), "", 40),
              StatusIs(absl::StatusCode::kInvalidArgument));
  EXPECT_THAT(store_->SetState(*id, static_cast<JobState>(99), "", 40),
              StatusIs(absl::StatusCode::kInvalidArgument));

  ASSERT_TRUE(store_->SetState(*id, JobState::kFailed, "worker pool gone", 50).ok());
  absl::StatusOr<StoredJob> failed = store_->GetJob(*id);
  ASSERT_TRUE(failed.ok()) << failed.status();
  EXPECT_EQ(failed->state, JobState::kFailed);
  EXPECT_EQ(failed->error, "worker pool gone");
  EXPECT_EQ(failed->iterations_done, 2);

  // A final state is final: no state change, no commit, no finish.
  for (JobState state :
       {JobState::kRunning, JobState::kPending, JobState::kCancelled, JobState::kFailed}) {
    absl::Status s = store_->SetState(*id, state, "again", 60);
    EXPECT_THAT(s, StatusIs(absl::StatusCode::kFailedPrecondition)) << JobStateName(state);
    EXPECT_THAT(s.message(), HasSubstr("already failed"));
  }
  EXPECT_THAT(store_->CommitIteration(*id, Record(2), State(2), 60),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(store_->Finish(*id, TrainingResult(), 60),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  absl::StatusOr<StoredJob> still = store_->GetJob(*id);
  ASSERT_TRUE(still.ok()) << still.status();
  ExpectSameStoredJob(*still, *failed);

  // CANCELLED is final as well.
  absl::StatusOr<std::string> other = store_->CreateJob(Spec("b"), "b", 10);
  ASSERT_TRUE(other.ok()) << other.status();
  ASSERT_TRUE(store_->SetState(*other, JobState::kCancelled, "", 70).ok());
  EXPECT_THAT(store_->SetState(*other, JobState::kRunning, "", 80),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(store_->CommitIteration(*other, Record(0), State(0), 80),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  absl::StatusOr<StoredJob> cancelled = store_->GetJob(*other);
  ASSERT_TRUE(cancelled.ok()) << cancelled.status();
  EXPECT_EQ(cancelled->state, JobState::kCancelled);
  EXPECT_EQ(cancelled->iterations_done, 0);
  EXPECT_EQ(cancelled->updated_unix_ms, 70);
}

TEST_P(JobStoreConformanceTest, FinishStoresResult) {
  absl::StatusOr<std::string> id = store_->CreateJob(Spec("a"), "a", 10);
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(store_->SetState(*id, JobState::kRunning, "", 11).ok());
  CommitRange(*store_, *id, 0, 3);

  const TrainingResult result = Result({1.5}, {0.25}, -12.5, 3);
  ASSERT_TRUE(store_->Finish(*id, result, 2000).ok());

  absl::StatusOr<StoredJob> job = store_->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->state, JobState::kSucceeded);
  EXPECT_EQ(job->error, "");
  ASSERT_TRUE(job->result.has_value());
  EXPECT_THAT(*job->result, Equals(result));
  EXPECT_EQ(job->updated_unix_ms, 2000);
  EXPECT_EQ(job->iterations_done, 3);

  const TrainingResult other_result = Result({}, {}, 1.0, 0);
  EXPECT_THAT(store_->Finish(*id, other_result, 3000),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(store_->SetState(*id, JobState::kCancelled, "", 3000),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  absl::StatusOr<StoredJob> again = store_->GetJob(*id);
  ASSERT_TRUE(again.ok()) << again.status();
  ExpectSameStoredJob(*again, *job);
}

// Empty messages serialize to zero bytes; they must come back as present
// (an empty BLOB), not as missing (NULL).
TEST_P(JobStoreConformanceTest, EmptyMessagesRoundTrip) {
  absl::StatusOr<std::string> id = store_->CreateJob(JobSpec(), "", 0);
  ASSERT_TRUE(id.ok()) << id.status();
  TrainerState next;
  next.iteration = 1;
  ASSERT_TRUE(store_->CommitIteration(*id, IterationRecord(), next, 0).ok());
  ASSERT_TRUE(store_->Finish(*id, TrainingResult(), 0).ok());

  ASSERT_NO_FATAL_FAILURE(Reopen());
  absl::StatusOr<StoredJob> job = store_->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_THAT(job->spec, Equals(JobSpec()));
  ASSERT_TRUE(job->latest.has_value());
  EXPECT_THAT(*job->latest, Equals(IterationRecord()));
  ASSERT_TRUE(job->checkpoint.has_value());
  EXPECT_THAT(*job->checkpoint, Equals(next));
  ASSERT_TRUE(job->result.has_value());
  EXPECT_THAT(*job->result, Equals(TrainingResult()));
}

TEST_P(JobStoreConformanceTest, ReopenKeepsEverything) {
  std::vector<StoredJob> before;
  std::vector<std::vector<IterationRecord>> histories;
  {
    for (int k = 0; k < 4; ++k) {
      absl::StatusOr<std::string> id =
          store_->CreateJob(Spec(absl::StrCat("job", k)), absl::StrCat("job", k), 10 * k);
      ASSERT_TRUE(id.ok()) << id.status();
      CommitRange(*store_, *id, 0, 3 * k);
    }
    ASSERT_TRUE(store_->SetState(Id(2), JobState::kRunning, "", 500).ok());
    ASSERT_TRUE(store_->SetState(Id(3), JobState::kFailed, "diverged", 600).ok());
    ASSERT_TRUE(store_->Finish(Id(4), Result({3.0}, {}, 0.0, 9), 700).ok());

    absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
    ASSERT_TRUE(jobs.ok()) << jobs.status();
    before = *jobs;
    for (const StoredJob& job : before) {
      absl::StatusOr<std::vector<IterationRecord>> history = store_->History(job.id);
      ASSERT_TRUE(history.ok()) << history.status();
      histories.push_back(*history);
    }
  }
  ASSERT_NO_FATAL_FAILURE(Reopen());  // the store closes and opens again

  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  ASSERT_EQ(jobs->size(), before.size());
  for (size_t k = 0; k < before.size(); ++k) {
    ExpectSameStoredJob((*jobs)[k], before[k]);
    absl::StatusOr<StoredJob> job = store_->GetJob(before[k].id);
    ASSERT_TRUE(job.ok()) << job.status();
    ExpectSameStoredJob(*job, before[k]);
    absl::StatusOr<std::vector<IterationRecord>> history = store_->History(before[k].id);
    ASSERT_TRUE(history.ok()) << history.status();
    ASSERT_EQ(history->size(), histories[k].size());
    for (size_t i = 0; i < histories[k].size(); ++i) {
      EXPECT_THAT((*history)[i], Equals(histories[k][i]));
    }
  }
  EXPECT_EQ(before[3].state, JobState::kSucceeded);
  EXPECT_EQ(before[2].error, "diverged");
  EXPECT_EQ(before[3].iterations_done, 9);
  // Commits continue where they stopped.
  CommitRange(*store_, Id(2), 3, 4);
}

TEST_P(JobStoreConformanceTest, ConcurrentCommitsToDifferentJobs) {
  constexpr int kThreads = 8;
  constexpr int64_t kIterations = 20;
  std::vector<std::string> ids(kThreads);
  std::atomic<int> failures{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      absl::StatusOr<std::string> id =
          store_->CreateJob(Spec(absl::StrCat("t", t)), absl::StrCat("t", t), t);
      if (!id.ok()) {
        ++failures;
        return;
      }
      ids[t] = *id;
      for (int64_t i = 0; i < kIterations; ++i) {
        if (!store_->CommitIteration(*id, Record(i), State(i), i).ok()) ++failures;
        // Readers interleave with the writers.
        absl::StatusOr<StoredJob> job = store_->GetJob(*id);
        if (!job.ok() || job->iterations_done != i + 1) ++failures;
        if (i % 5 == 0 && !store_->ListJobs().ok()) ++failures;
        if (i % 7 == 0) {
          absl::StatusOr<std::vector<IterationRecord>> history = store_->History(*id);
          if (!history.ok() || static_cast<int64_t>(history->size()) != i + 1) ++failures;
        }
      }
    });
  }
  for (std::thread& thread : threads) thread.join();
  EXPECT_EQ(failures.load(), 0);
  EXPECT_EQ(std::set<std::string>(ids.begin(), ids.end()).size(), static_cast<size_t>(kThreads));
  for (const std::string& id : ids) ExpectCommitted(*store_, id, kIterations);
  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  ASSERT_THAT(*jobs, SizeIs(kThreads));
  for (int k = 0; k < kThreads; ++k) EXPECT_EQ((*jobs)[k].id, Id(k + 1));
}

// Concurrent commits of the same iteration of one job: exactly one wins.
TEST_P(JobStoreConformanceTest, ConcurrentDuplicateCommitsOneWins) {
  constexpr int kThreads = 6;
  absl::StatusOr<std::string> id = store_->CreateJob(Spec("a"), "a", 0);
  ASSERT_TRUE(id.ok()) << id.status();
  for (int64_t i = 0; i < 5; ++i) {
    std::atomic<int> ok{0};
    std::atomic<int> rejected{0};
    std::vector<std::thread> threads;
    for (int t = 0; t < kThreads; ++t) {
      threads.emplace_back([&] {
        absl::Status s = store_->CommitIteration(*id, Record(i), State(i), i);
        if (s.ok()) {
          ++ok;
        } else if (s.code() == absl::StatusCode::kFailedPrecondition) {
          ++rejected;
        }
      });
    }
    for (std::thread& thread : threads) thread.join();
    EXPECT_EQ(ok.load(), 1);
    EXPECT_EQ(rejected.load(), kThreads - 1);
  }
  ExpectCommitted(*store_, *id, 5);
}

TEST_P(JobStoreConformanceTest, UnknownIdsAreNotFound) {
  ASSERT_TRUE(store_->CreateJob(Spec("a"), "a", 0).ok());
  const std::string id = "j-42";
  absl::StatusOr<StoredJob> job = store_->GetJob(id);
  EXPECT_THAT(job.status(), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_EQ(job.status().message(), "job 'j-42' not found");
  EXPECT_THAT(store_->History(id).status(), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store_->CommitIteration(id, Record(0), State(0), 0),
              StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store_->SetState(id, JobState::kRunning, "", 0),
              StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store_->Finish(id, TrainingResult(), 0), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store_->GetJob("").status(), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store_->GetJob("j-1' OR '1'='1").status(), StatusIs(absl::StatusCode::kNotFound));
}

TEST_P(JobStoreConformanceTest, GroupCommitAcrossJobsCommitsAll) {
  for (int k = 0; k < 3; ++k) ASSERT_TRUE(store_->CreateJob(Spec("a"), "a", 0).ok());
  CommitRange(*store_, Id(2), 0, 2);
  ASSERT_TRUE(store_->CommitIterations({}, 5).ok());  // empty: nothing written
  ASSERT_TRUE(
      store_->CommitIterations({Batch(Id(1), 0, 3), Batch(Id(2), 2, 4), Batch(Id(3), 0, 1)}, 77)
          .ok());
  ExpectCommitted(*store_, Id(1), 3);
  ExpectCommitted(*store_, Id(2), 4);
  ExpectCommitted(*store_, Id(3), 1);
  for (const std::string& id : {Id(1), Id(2), Id(3)}) {
    absl::StatusOr<StoredJob> job = store_->GetJob(id);
    ASSERT_TRUE(job.ok()) << job.status();
    EXPECT_EQ(job->updated_unix_ms, 77) << id;
  }
  // Two batches of one job apply in order.
  ASSERT_TRUE(store_->CommitIterations({Batch(Id(3), 1, 2), Batch(Id(3), 2, 5)}, 78).ok());
  ExpectCommitted(*store_, Id(3), 5);
}

TEST_P(JobStoreConformanceTest, GroupCommitWithOneBadBatchWritesNothing) {
  const std::vector<BadGroupCommit> cases =
      SetUpBadGroupCommits(*store_, [this](int n) { return Id(n); });
  absl::StatusOr<std::vector<StoredJob>> before = store_->ListJobs();
  ASSERT_TRUE(before.ok()) << before.status();
  for (const BadGroupCommit& c : cases) {
    absl::Status s = store_->CommitIterations(c.batches, 99);
    EXPECT_THAT(s, StatusIs(c.code)) << c.message;
    EXPECT_EQ(s.message(), c.message);
    absl::StatusOr<std::vector<StoredJob>> after = store_->ListJobs();
    ASSERT_TRUE(after.ok()) << after.status();
    ASSERT_EQ(after->size(), before->size());
    for (size_t k = 0; k < before->size(); ++k) ExpectSameStoredJob((*after)[k], (*before)[k]);
  }
  ExpectCommitted(*store_, Id(1), 0);
  ExpectCommitted(*store_, Id(2), 2);
}

// A record without vectors comes back without them, one with them with
// them; kScalars reads return every record without its vectors.
TEST_P(JobStoreConformanceTest, RecordsKeepTheirVectorsOnlyWhereRecorded) {
  absl::StatusOr<std::string> id = store_->CreateJob(Spec("a"), "a", 0);
  ASSERT_TRUE(id.ok()) << id.status();
  // Iterations 0 and 2 recorded with every vector, 1 and 3 without.
  for (int64_t i = 0; i < 4; ++i) {
    const IterationRecord record = i % 2 == 0 ? RecordWithDirection(i) : Scalars(i);
    ASSERT_TRUE(store_->CommitIteration(*id, record, State(i), i).ok()) << i;
  }
  absl::StatusOr<std::vector<IterationRecord>> all = store_->History(*id);
  ASSERT_TRUE(all.ok()) << all.status();
  EXPECT_THAT(*all, ElementsAre(Equals(RecordWithDirection(0)), Equals(Scalars(1)),
                                Equals(RecordWithDirection(2)), Equals(Scalars(3))));
  absl::StatusOr<std::vector<IterationRecord>> range =
      store_->HistoryRange(*id, 1, 3, RecordFields::kAll);
  ASSERT_TRUE(range.ok()) << range.status();
  EXPECT_THAT(*range, ElementsAre(Equals(Scalars(1)), Equals(RecordWithDirection(2))));
  absl::StatusOr<std::vector<IterationRecord>> scalars =
      store_->HistoryRange(*id, 0, 10, RecordFields::kScalars);
  ASSERT_TRUE(scalars.ok()) << scalars.status();
  EXPECT_THAT(*scalars, ElementsAre(Equals(Scalars(0)), Equals(Scalars(1)), Equals(Scalars(2)),
                                    Equals(Scalars(3))));
  // The latest record of GetJob carries its vectors.
  absl::StatusOr<StoredJob> job = store_->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  ASSERT_TRUE(job->latest.has_value());
  EXPECT_THAT(*job->latest, Equals(Scalars(3)));
}

TEST_P(JobStoreConformanceTest, IdsCarryTheStoresPrefix) {
  const std::string prefix = store_->id_prefix();
  ASSERT_EQ(prefix.size(), 5u);
  absl::StatusOr<std::string> id = store_->CreateJob(Spec("a"), "a", 1);
  ASSERT_TRUE(id.ok()) << id.status();
  EXPECT_EQ(*id, absl::StrCat("j-", prefix, "-1"));
  EXPECT_EQ(IdNumber(*id), 1);
  // Kept in the store: a reopen has the same prefix.
  ASSERT_NO_FATAL_FAILURE(Reopen());
  EXPECT_EQ(store_->id_prefix(), prefix);
}

TEST_P(JobStoreConformanceTest, DeleteRemovesAFinishedJobAndNothingElse) {
  for (int k = 0; k < 3; ++k) ASSERT_TRUE(store_->CreateJob(Spec("a"), "a", 1).ok());
  CommitRange(*store_, Id(1), 0, 3);
  CommitRange(*store_, Id(2), 0, 2);
  CommitRange(*store_, Id(3), 0, 1);
  absl::StatusOr<StoredJob> kept_before = store_->GetJob(Id(2));
  ASSERT_TRUE(kept_before.ok()) << kept_before.status();

  // Unfinished: refused, nothing removed.
  absl::Status running = store_->DeleteJob(Id(1));
  EXPECT_THAT(running, StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(running.message(), HasSubstr("cancel it first"));
  ExpectCommitted(*store_, Id(1), 3);

  for (int k : {1, 3}) {
    ASSERT_TRUE(
        store_->SetState(Id(k), k == 1 ? JobState::kCancelled : JobState::kFailed, "", 5).ok());
    ASSERT_TRUE(store_->DeleteJob(Id(k)).ok()) << k;
    EXPECT_THAT(store_->GetJob(Id(k)).status(), StatusIs(absl::StatusCode::kNotFound));
    EXPECT_THAT(store_->History(Id(k)).status(), StatusIs(absl::StatusCode::kNotFound));
    // Twice: NotFound the second time.
    EXPECT_THAT(store_->DeleteJob(Id(k)), StatusIs(absl::StatusCode::kNotFound));
  }
  absl::StatusOr<StoredJob> kept = store_->GetJob(Id(2));
  ASSERT_TRUE(kept.ok()) << kept.status();
  ExpectSameStoredJob(*kept, *kept_before);
  ExpectCommitted(*store_, Id(2), 2);
  // A deleted id is never handed out again.
  absl::StatusOr<std::string> next = store_->CreateJob(Spec("a"), "a", 9);
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_EQ(*next, Id(4));
  EXPECT_THAT(store_->DeleteJob(Id(99)), StatusIs(absl::StatusCode::kNotFound));
}

TEST_P(JobStoreConformanceTest, ReopenMakesOnlyACancelledJobPendingAndKeepsItsIterations) {
  for (int k = 0; k < 2; ++k) ASSERT_TRUE(store_->CreateJob(Spec("a"), "a", 1).ok());
  CommitRange(*store_, Id(1), 0, 3);
  EXPECT_THAT(store_->Reopen(Id(1), 2), StatusIs(absl::StatusCode::kFailedPrecondition));
  ASSERT_TRUE(store_->SetState(Id(1), JobState::kCancelled, "", 3).ok());
  ASSERT_TRUE(store_->Reopen(Id(1), 4).ok());
  absl::StatusOr<StoredJob> job = store_->GetJob(Id(1));
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->state, JobState::kPending);
  EXPECT_EQ(job->updated_unix_ms, 4);
  ASSERT_TRUE(job->checkpoint.has_value());
  EXPECT_THAT(*job->checkpoint, Equals(State(2)));
  CommitRange(*store_, Id(1), 3, 5);  // it continues where it was
  ExpectCommitted(*store_, Id(1), 5);
  // Failed and succeeded jobs are not cancelled ones.
  ASSERT_TRUE(store_->SetState(Id(2), JobState::kFailed, "x", 5).ok());
  absl::Status failed = store_->Reopen(Id(2), 6);
  EXPECT_THAT(failed, StatusIs(absl::StatusCode::kFailedPrecondition));
  EXPECT_THAT(failed.message(), HasSubstr("only cancelled jobs"));
  EXPECT_THAT(store_->Reopen(Id(9), 6), StatusIs(absl::StatusCode::kNotFound));
}

TEST_P(JobStoreConformanceTest, AForkContinuesItsParentsIterationNumbers) {
  ASSERT_TRUE(store_->CreateJob(Spec("a"), "parent", 1).ok());
  CommitRange(*store_, Id(1), 0, 3);
  JobSpec spec = Spec("a");
  spec.iterations = 5;
  EXPECT_THAT(store_->CreateFork(spec, "f", Id(1), State(-1), 2).status(),
              StatusIs(absl::StatusCode::kInvalidArgument));  // starts at 0
  EXPECT_THAT(store_->CreateFork(spec, "f", Id(1), State(5), 2).status(),
              StatusIs(absl::StatusCode::kInvalidArgument));  // past iterations
  absl::StatusOr<std::string> fork = store_->CreateFork(spec, "fork", Id(1), State(2), 7);
  ASSERT_TRUE(fork.ok()) << fork.status();
  EXPECT_EQ(*fork, Id(2));
  for (int reopen = 0; reopen < 2; ++reopen) {
    absl::StatusOr<StoredJob> job = store_->GetJob(*fork);
    ASSERT_TRUE(job.ok()) << job.status();
    EXPECT_EQ(job->state, JobState::kPending);
    EXPECT_EQ(job->name, "fork");
    EXPECT_EQ(job->forked_from, Id(1));
    EXPECT_EQ(job->first_iteration, 3);
    EXPECT_EQ(job->iterations_done, 3);
    EXPECT_FALSE(job->latest.has_value());
    ASSERT_TRUE(job->checkpoint.has_value());
    EXPECT_THAT(*job->checkpoint, Equals(State(2)));
    absl::StatusOr<std::vector<IterationRecord>> history = store_->History(*fork);
    ASSERT_TRUE(history.ok()) << history.status();
    EXPECT_THAT(*history, SizeIs(0));
    EXPECT_EQ(store_->FirstIteration(*fork).value_or(-1), 3);
    ASSERT_NO_FATAL_FAILURE(Reopen());
  }
  // Its first commit is its parent's next iteration; 0 is out of order.
  EXPECT_THAT(store_->CommitIteration(*fork, Record(0), State(0), 8),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  CommitRange(*store_, *fork, 3, 5);
  ExpectCommitted(*store_, Id(1), 3);  // the parent is untouched
  absl::StatusOr<std::vector<IterationRecord>> history = store_->History(*fork);
  ASSERT_TRUE(history.ok()) << history.status();
  EXPECT_THAT(*history, ElementsAre(Equals(Record(3)), Equals(Record(4))));
  absl::StatusOr<std::vector<IterationRecord>> range =
      store_->HistoryRange(*fork, 0, 4, RecordFields::kAll);
  ASSERT_TRUE(range.ok()) << range.status();
  EXPECT_THAT(*range, ElementsAre(Equals(Record(3))));
  absl::StatusOr<StoredJob> job = store_->GetJob(*fork);
  ASSERT_TRUE(job.ok()) << job.status();
  ASSERT_TRUE(job->latest.has_value());
  EXPECT_THAT(*job->latest, Equals(Record(4)));
  EXPECT_EQ(store_->FirstIteration(Id(1)).value_or(-1), 0);
  EXPECT_THAT(store_->FirstIteration(Id(9)).status(), StatusIs(absl::StatusCode::kNotFound));
  // Deleting the parent leaves the fork whole.
  ASSERT_TRUE(store_->SetState(Id(1), JobState::kCancelled, "", 9).ok());
  ASSERT_TRUE(store_->DeleteJob(Id(1)).ok());
  history = store_->History(*fork);
  ASSERT_TRUE(history.ok()) << history.status();
  EXPECT_THAT(*history, ElementsAre(Equals(Record(3)), Equals(Record(4))));
}

// ---------------------------------------------------------------- beyond the SQLite store's tests

TEST_P(JobStoreConformanceTest, UnfinishedJobIdsAreTheUnfinishedJobsInCreationOrder) {
  absl::StatusOr<std::vector<std::string>> none = store_->UnfinishedJobIds();
  ASSERT_TRUE(none.ok()) << none.status();
  EXPECT_THAT(*none, IsEmpty());
  for (int k = 0; k < 6; ++k) ASSERT_TRUE(store_->CreateJob(Spec("a"), "a", 1).ok());
  ASSERT_TRUE(store_->SetState(Id(2), JobState::kRunning, "", 2).ok());
  ASSERT_TRUE(store_->SetState(Id(3), JobState::kFailed, "x", 2).ok());
  ASSERT_TRUE(store_->SetState(Id(4), JobState::kCancelled, "", 2).ok());
  ASSERT_TRUE(store_->Finish(Id(5), Result({1.0}, {1.0}, 0.0, 0), 2).ok());
  ASSERT_TRUE(store_->SetState(Id(6), JobState::kWaitingForWorkers, "", 2).ok());
  absl::StatusOr<std::vector<std::string>> ids = store_->UnfinishedJobIds();
  ASSERT_TRUE(ids.ok()) << ids.status();
  EXPECT_THAT(*ids, ElementsAre(Id(1), Id(2), Id(6)));
  // A reopened cancelled job is unfinished again.
  ASSERT_TRUE(store_->Reopen(Id(4), 3).ok());
  ids = store_->UnfinishedJobIds();
  ASSERT_TRUE(ids.ok()) << ids.status();
  EXPECT_THAT(*ids, ElementsAre(Id(1), Id(2), Id(4), Id(6)));
}

TEST_P(JobStoreConformanceTest, BindSpecReplacesTheSpecOfAJobWithoutIterationsOnly) {
  JobSpec unbound = Spec("a");
  unbound.environment = {};
  ASSERT_TRUE(store_->CreateJob(unbound, "label", 1).ok());
  ASSERT_TRUE(store_->CreateJob(unbound, "other", 1).ok());
  const JobSpec bound = Spec("longer name");
  ASSERT_TRUE(store_->BindSpec(Id(1), bound, "label", 5).ok());
  absl::StatusOr<StoredJob> job = store_->GetJob(Id(1));
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_THAT(job->spec, Equals(bound));
  EXPECT_EQ(job->name, "label");
  EXPECT_EQ(job->updated_unix_ms, 5);
  EXPECT_EQ(job->created_unix_ms, 1);
  // Once it has committed iterations, or is final, its spec stays.
  CommitRange(*store_, Id(1), 0, 1);
  EXPECT_THAT(store_->BindSpec(Id(1), Spec("b"), "label", 6),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  ASSERT_TRUE(store_->SetState(Id(2), JobState::kCancelled, "", 6).ok());
  EXPECT_THAT(store_->BindSpec(Id(2), bound, "other", 7),
              StatusIs(absl::StatusCode::kFailedPrecondition));
  job = store_->GetJob(Id(2));
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_THAT(job->spec, Equals(unbound));
  EXPECT_THAT(store_->BindSpec(Id(9), bound, "x", 7), StatusIs(absl::StatusCode::kNotFound));
}

TEST_P(JobStoreConformanceTest, HistoryRangeReturnsTheCommittedPartOfTheRange) {
  ASSERT_TRUE(store_->CreateJob(Spec("a"), "a", 1).ok());
  CommitRange(*store_, Id(1), 0, 4);
  for (RecordFields fields : {RecordFields::kAll, RecordFields::kScalars}) {
    absl::StatusOr<std::vector<IterationRecord>> range = store_->HistoryRange(Id(1), 2, 9, fields);
    ASSERT_TRUE(range.ok()) << range.status();
    ASSERT_THAT(*range, SizeIs(2));
    EXPECT_EQ((*range)[0].iteration, 2);
    EXPECT_EQ((*range)[1].iteration, 3);
    range = store_->HistoryRange(Id(1), -5, 1, fields);
    ASSERT_TRUE(range.ok()) << range.status();
    ASSERT_THAT(*range, SizeIs(1));
    EXPECT_EQ((*range)[0].iteration, 0);
    const std::vector<std::pair<int64_t, int64_t>> empty_ranges = {{4, 10}, {3, 3}, {3, 1}};
    for (auto [from, to] : empty_ranges) {
      range = store_->HistoryRange(Id(1), from, to, fields);
      ASSERT_TRUE(range.ok()) << range.status();
      EXPECT_THAT(*range, IsEmpty()) << from << " " << to;
    }
  }
  absl::StatusOr<std::vector<IterationRecord>> all =
      store_->HistoryRange(Id(1), 0, 4, RecordFields::kAll);
  ASSERT_TRUE(all.ok()) << all.status();
  EXPECT_THAT(*all, ElementsAre(Equals(Record(0)), Equals(Record(1)), Equals(Record(2)),
                                Equals(Record(3))));
}

TEST_P(JobStoreConformanceTest, EveryOperationOnAnUnknownIdIsNotFound) {
  const std::string id = "j-42";
  EXPECT_THAT(store_->DeleteJob(id), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store_->Reopen(id, 1), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store_->BindSpec(id, Spec("a"), "a", 1), StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store_->CommitIterations({Batch(id, 0, 1)}, 1),
              StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store_->HistoryRange(id, 0, 10, RecordFields::kScalars).status(),
              StatusIs(absl::StatusCode::kNotFound));
  EXPECT_THAT(store_->FirstIteration(id).status(), StatusIs(absl::StatusCode::kNotFound));
  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  EXPECT_THAT(*jobs, IsEmpty());
}

TEST_P(JobStoreConformanceTest, AForkNeedsAParentAndAStartInsideTheJob) {
  ASSERT_TRUE(store_->CreateJob(Spec("a"), "parent", 1).ok());
  JobSpec spec = Spec("a");
  spec.iterations = 5;
  EXPECT_THAT(store_->CreateFork(spec, "f", "", State(1), 2).status(),
              StatusIs(absl::StatusCode::kInvalidArgument));
  absl::StatusOr<std::string> last = store_->CreateFork(spec, "f", Id(1), State(4), 2);
  ASSERT_TRUE(last.ok()) << last.status();  // starts at iteration 5 = iterations: nothing to do
  absl::StatusOr<StoredJob> job = store_->GetJob(*last);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->first_iteration, 5);
  absl::StatusOr<std::vector<StoredJob>> jobs = store_->ListJobs();
  ASSERT_TRUE(jobs.ok()) << jobs.status();
  EXPECT_THAT(*jobs, SizeIs(2));  // the refused forks wrote nothing
}

}  // namespace
}  // namespace rpgpe
