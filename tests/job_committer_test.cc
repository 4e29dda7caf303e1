// JobCommitter (server/job_committer.h) on an SQLite store behind the
// fault-injecting wrapper (tests/support/fault_injecting_job_store.h): a
// round commits every live job's published iterations in one transaction;
// a refused batch fails only its job (the one-by-one path); UNAVAILABLE
// keeps the iterations for the next round; fenced stops every write.
#include "server/job_committer.h"

#include <gtest/gtest.h>

#include <atomic>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/synchronization/mutex.h"
#include "tests/support/fault_injecting_job_store.h"

namespace rpgpe {
namespace {

class CommitterClock : public Clock {
 public:
  int64_t NowUnixMs() override { return 1'700'000'000'000; }
  int64_t MonotonicMs() override { return 0; }
};

class JobCommitterTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::unique_ptr<JobStore>> sqlite = OpenSqliteJobStore(":memory:");
    ASSERT_TRUE(sqlite.ok()) << sqlite.status();
    sqlite_ = *std::move(sqlite);
    store_ = std::make_unique<FaultInjectingJobStore>(sqlite_.get());
  }

  std::unique_ptr<JobCommitter> NewCommitter(int interval_ms = 20) {
    return std::make_unique<JobCommitter>(
        store_.get(), &clock_, JobCommitterOptions{interval_ms},
        [this] {
          absl::MutexLock lock(&mu_);
          return jobs_;
        },
        [this](const std::shared_ptr<LiveJob>& job, const absl::Status& why) {
          absl::MutexLock lock(&mu_);
          refused_[job->id] = why;
        },
        [this](const absl::Status& why) {
          absl::MutexLock lock(&mu_);
          fenced_.push_back(why);
        });
  }

  static IterationRecord Record(int64_t i) {
    IterationRecord r;
    r.iteration = i;
    r.before.eta = Eigen::VectorXd::Constant(2, i);
    r.before.tau = Eigen::VectorXd::Ones(2);
    r.after = r.before;
    r.returns = Eigen::VectorXd::Constant(3, i);
    return r;
  }
  static TrainerState After(int64_t i) {
    TrainerState next;
    next.iteration = i + 1;
    next.dist.eta = Eigen::VectorXd::Constant(2, i);
    next.dist.tau = Eigen::VectorXd::Ones(2);
    return next;
  }

  // A stored, running job made live with `published` iterations published.
  std::shared_ptr<LiveJob> LiveJobWith(int64_t published) {
    JobSpec spec;
    spec.problem.env = {"lq", {}};
    spec.iterations = 50;
    absl::StatusOr<std::string> id = sqlite_->CreateJob(spec, "", 1);
    EXPECT_TRUE(id.ok());
    EXPECT_TRUE(sqlite_->SetState(*id, JobState::kRunning, "", 1).ok());
    StoredJob stored = *sqlite_->GetJob(*id);
    std::shared_ptr<LiveJob> job = NewLiveJob(stored);
    Publish(job.get(), published);
    absl::MutexLock lock(&mu_);
    jobs_.push_back(job);
    return job;
  }
  static void Publish(LiveJob* job, int64_t n) {
    absl::MutexLock lock(&job->mu);
    for (int64_t k = 0; k < n; ++k) {
      PublishRecord(job, Record(job->published), After(job->published));
    }
  }
  static int64_t Committed(const LiveJob& job) {
    absl::MutexLock lock(&job.mu);
    return job.committed;
  }
  int64_t Stored(const std::string& id) { return sqlite_->GetJob(id)->iterations_done; }

  CommitterClock clock_;
  std::unique_ptr<JobStore> sqlite_;
  std::unique_ptr<FaultInjectingJobStore> store_;
  absl::Mutex mu_;
  std::vector<std::shared_ptr<LiveJob>> jobs_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, absl::Status> refused_ ABSL_GUARDED_BY(mu_);
  std::vector<absl::Status> fenced_ ABSL_GUARDED_BY(mu_);
};

TEST_F(JobCommitterTest, ARoundCommitsEveryJobsPublishedIterationsInOneTransaction) {
  std::shared_ptr<LiveJob> a = LiveJobWith(2);
  std::shared_ptr<LiveJob> b = LiveJobWith(3);
  std::unique_ptr<JobCommitter> committer = NewCommitter();
  ASSERT_TRUE(committer->CommitRound().ok());
  EXPECT_EQ(store_->calls(StoreOp::kCommitIterations), 1);
  EXPECT_EQ(Committed(*a), 2);
  EXPECT_EQ(Committed(*b), 3);
  EXPECT_EQ(Stored(a->id), 2);
  EXPECT_EQ(Stored(b->id), 3);
  // Nothing new: no write at all.
  ASSERT_TRUE(committer->CommitRound().ok());
  EXPECT_EQ(store_->calls(StoreOp::kCommitIterations), 1);
  EXPECT_EQ(committer->commit_seconds().Read().count, 1u);
}

TEST_F(JobCommitterTest, ABatchTheStoreRefusesFailsOnlyItsJobAndTheOthersAreCommittedOneByOne) {
  std::shared_ptr<LiveJob> a = LiveJobWith(2);
  std::shared_ptr<LiveJob> b = LiveJobWith(2);
  std::shared_ptr<LiveJob> c = LiveJobWith(1);
  store_->FailCommitsOfJob(b->id, absl::DataLossError("a damaged row"));
  std::unique_ptr<JobCommitter> committer = NewCommitter();
  const absl::Status round = committer->CommitRound();
  EXPECT_TRUE(absl::IsDataLoss(round)) << round;
  // The group, then each job's batch alone.
  EXPECT_EQ(store_->calls(StoreOp::kCommitIterations), 4);
  EXPECT_EQ(Committed(*a), 2);
  EXPECT_EQ(Committed(*b), 0);
  EXPECT_EQ(Committed(*c), 1);
  EXPECT_EQ(Stored(a->id), 2);
  EXPECT_EQ(Stored(b->id), 0);
  EXPECT_EQ(Stored(c->id), 1);
  absl::MutexLock lock(&mu_);
  ASSERT_EQ(refused_.size(), 1u);
  EXPECT_EQ(refused_.begin()->first, b->id);
  EXPECT_EQ(refused_.begin()->second.message(), "a damaged row");
  EXPECT_TRUE(fenced_.empty());
}

TEST_F(JobCommitterTest, AnUnavailableStoreKeepsTheIterationsForTheNextRound) {
  std::shared_ptr<LiveJob> a = LiveJobWith(2);
  std::shared_ptr<LiveJob> b = LiveJobWith(1);
  store_->FailCommits(absl::UnavailableError("database is locked"), 1);
  std::unique_ptr<JobCommitter> committer = NewCommitter();
  EXPECT_TRUE(absl::IsUnavailable(committer->CommitRound()));
  // Not retried one by one (it would fail the same way), nothing refused.
  EXPECT_EQ(store_->calls(StoreOp::kCommitIterations), 1);
  EXPECT_EQ(Committed(*a), 0);
  {
    absl::MutexLock lock(&a->mu);
    EXPECT_EQ(a->published, 2);  // kept, published
  }
  Publish(a.get(), 1);
  ASSERT_TRUE(committer->CommitRound().ok());
  EXPECT_EQ(Committed(*a), 3);
  EXPECT_EQ(Committed(*b), 1);
  EXPECT_EQ(Stored(a->id), 3);
  absl::MutexLock lock(&mu_);
  EXPECT_TRUE(refused_.empty());
}

TEST_F(JobCommitterTest, TheThreadRetriesAnUnavailableStoreUntilItCommits) {
  std::shared_ptr<LiveJob> a = LiveJobWith(4);
  store_->FailCommits(absl::UnavailableError("disk full"), 3);
  std::unique_ptr<JobCommitter> committer = NewCommitter(/*interval_ms=*/5);
  committer->Start();
  committer->RequestRound();
  {
    absl::MutexLock lock(&a->mu);
    auto committed = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(a->mu) { return a->committed == 4; };
    EXPECT_TRUE(a->mu.AwaitWithTimeout(absl::Condition(&committed), absl::Seconds(30)));
  }
  committer->Stop();
  EXPECT_EQ(store_->failures(StoreOp::kCommitIterations), 3);
  EXPECT_EQ(Stored(a->id), 4);
}

TEST_F(JobCommitterTest, AFencedStoreStopsEveryWriteAndSaysSoOnce) {
  std::shared_ptr<LiveJob> a = LiveJobWith(2);
  std::shared_ptr<LiveJob> b = LiveJobWith(2);
  store_->FailCommits(StoreFencedError("the lease is another coordinator's"), 1);
  std::unique_ptr<JobCommitter> committer = NewCommitter();
  EXPECT_TRUE(IsStoreFenced(committer->CommitRound()));
  EXPECT_TRUE(committer->fenced());
  // Not retried one by one: no write of this store object succeeds again.
  EXPECT_EQ(store_->calls(StoreOp::kCommitIterations), 1);
  // The fault is gone, yet nothing more is written.
  EXPECT_TRUE(IsStoreFenced(committer->CommitRound()));
  EXPECT_TRUE(IsStoreFenced(committer->Flush()));
  EXPECT_EQ(store_->calls(StoreOp::kCommitIterations), 1);
  EXPECT_EQ(Stored(a->id), 0);
  absl::MutexLock lock(&mu_);
  ASSERT_EQ(fenced_.size(), 1u);
  EXPECT_EQ(fenced_[0].message(), "the lease is another coordinator's");
  EXPECT_TRUE(refused_.empty());  // no job fails for it
}

TEST_F(JobCommitterTest, StrictCommitsRetryWhileUnavailableUntilTheJobIsInterrupted) {
  std::shared_ptr<LiveJob> a = LiveJobWith(0);
  std::unique_ptr<JobCommitter> committer = NewCommitter(/*interval_ms=*/0);
  ASSERT_TRUE(committer->strict());
  EXPECT_TRUE(committer->Flush().ok());  // nothing to do in strict mode
  store_->FailCommits(absl::UnavailableError("database is locked"), 2);
  ASSERT_TRUE(committer->CommitNow(*a, Record(0), After(0)).ok());
  EXPECT_EQ(store_->calls(StoreOp::kCommitIteration), 3);
  EXPECT_EQ(Stored(a->id), 1);
  // An interrupted job (cancelled, shutting down) stops retrying.
  store_->FailCommits(absl::UnavailableError("database is locked"));
  a->interrupt = true;
  EXPECT_TRUE(absl::IsUnavailable(committer->CommitNow(*a, Record(1), After(1))));
  EXPECT_EQ(store_->calls(StoreOp::kCommitIteration), 4);
  // A refused strict commit is returned to the caller (which fails the job).
  store_->ClearFaults();
  a->interrupt = false;
  const absl::Status gap = committer->CommitNow(*a, Record(5), After(5));
  EXPECT_TRUE(absl::IsFailedPrecondition(gap)) << gap;
  EXPECT_FALSE(IsStoreFenced(gap));
}

}  // namespace
}  // namespace rpgpe
