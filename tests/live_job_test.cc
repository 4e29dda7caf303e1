// LiveJob (server/live_job.h): the one conversion to a Job from its stored
// and its live form, and the ring of published records.
#include "server/live_job.h"

#include <gtest/gtest.h>

#include <memory>

#include "server/job_store.h"
#include "tests/support/job_store_testing.h"

namespace rpgpe {
namespace {

// A record of iteration `i` with d-sized vectors (d = 3) and N = 2 returns.
IterationRecord LiveJobTestRecord(int64_t i) {
  IterationRecord r;
  r.iteration = i;
  r.before.eta = Eigen::VectorXd::Constant(3, 0.5 * i);
  r.before.tau = Eigen::VectorXd::Ones(3);
  r.after = r.before;
  r.returns = Eigen::VectorXd::Constant(2, i);
  r.direction = Eigen::VectorXd::Ones(6);
  r.mean_return = i;
  r.test_return = i % 2 == 0 ? std::optional<double>(i) : std::nullopt;
  return r;
}

StoredJob LiveJobTestStored() {
  StoredJob stored;
  stored.id = "j-test-1";
  stored.name = "sweep-1";
  stored.spec.iterations = 9;
  stored.spec.lambda.lambda0 = 0.25;
  stored.state = JobState::kRunning;
  stored.error = "";
  stored.iterations_done = 4;
  stored.first_iteration = 2;
  stored.forked_from = "j-test-0";
  TrainerState checkpoint;
  checkpoint.iteration = 4;
  checkpoint.dist.eta = Eigen::VectorXd::Constant(3, 7.0);
  checkpoint.dist.tau = Eigen::VectorXd::Constant(3, 0.5);
  checkpoint.lambda = 0.125;
  stored.checkpoint = checkpoint;
  stored.latest = LiveJobTestRecord(3);
  stored.created_unix_ms = 1000;
  stored.updated_unix_ms = 2000;
  return stored;
}

void ExpectSameJob(const Job& a, const Job& b) {
  EXPECT_EQ(a.id, b.id);
  EXPECT_EQ(a.name, b.name);
  EXPECT_EQ(a.spec.iterations, b.spec.iterations);
  EXPECT_EQ(a.state, b.state);
  EXPECT_EQ(a.iteration, b.iteration);
  EXPECT_EQ(a.dist.eta, b.dist.eta);
  EXPECT_EQ(a.dist.tau, b.dist.tau);
  EXPECT_EQ(a.lambda, b.lambda);
  ASSERT_EQ(a.latest.has_value(), b.latest.has_value());
  if (a.latest.has_value()) {
    EXPECT_EQ(a.latest->iteration, b.latest->iteration);
    EXPECT_EQ(a.latest->returns, b.latest->returns);
    EXPECT_EQ(a.latest->test_return, b.latest->test_return);
  }
  EXPECT_EQ(a.error, b.error);
  EXPECT_EQ(a.reason, b.reason);
  EXPECT_EQ(a.created_unix_ms, b.created_unix_ms);
  EXPECT_EQ(a.updated_unix_ms, b.updated_unix_ms);
  EXPECT_EQ(a.forked_from, b.forked_from);
  EXPECT_EQ(a.first_iteration, b.first_iteration);
}

TEST(LiveJobTest, AStoredJobMadeLiveShowsAsItsStoredForm) {
  const StoredJob stored = LiveJobTestStored();
  std::shared_ptr<LiveJob> live = NewLiveJob(stored);
  absl::MutexLock lock(&live->mu);
  EXPECT_EQ(live->published, 4);
  EXPECT_EQ(live->committed, 4);
  ASSERT_EQ(live->ring.size(), 1u);
  EXPECT_EQ(live->ring_first, 3);
  ExpectSameJob(ToJob(*live, ""), ToJob(stored));
  const Job job = ToJob(stored);
  EXPECT_EQ(job.dist.eta, stored.checkpoint->dist.eta);
  EXPECT_EQ(job.lambda, 0.125);
  // Status carries the latest record without its d-sized vectors.
  ASSERT_TRUE(job.latest.has_value());
  EXPECT_EQ(job.latest->before.eta.size(), 0);
  EXPECT_EQ(job.latest->direction.size(), 0);
  EXPECT_EQ(job.latest->returns.size(), 2);
}

TEST(LiveJobTest, BeforeTheFirstIterationLambdaIsLambda0AndReasonOnlyWhileUnfinished) {
  StoredJob stored = LiveJobTestStored();
  stored.checkpoint.reset();
  stored.latest.reset();
  stored.iterations_done = 0;
  std::shared_ptr<LiveJob> live = NewLiveJob(stored);
  absl::MutexLock lock(&live->mu);
  Job job = ToJob(*live, "waiting for workers");
  EXPECT_EQ(job.lambda, 0.25);
  EXPECT_FALSE(job.latest.has_value());
  EXPECT_EQ(job.reason, "waiting for workers");
  live->state = JobState::kCancelled;
  EXPECT_EQ(ToJob(*live, "waiting for workers").reason, "");
}

// The summary fields of `whole` and nothing else, as ToJobSummary promises.
void ExpectSummaryOf(const Job& summary, const Job& whole) {
  EXPECT_EQ(summary.id, whole.id);
  EXPECT_EQ(summary.state, whole.state);
  EXPECT_EQ(summary.iteration, whole.iteration);
  EXPECT_EQ(summary.lambda, whole.lambda);
  EXPECT_EQ(summary.error, whole.error);
  EXPECT_EQ(summary.reason, whole.reason);
  EXPECT_EQ(summary.created_unix_ms, whole.created_unix_ms);
  EXPECT_EQ(summary.updated_unix_ms, whole.updated_unix_ms);
  // None of the O(d) or O(N) parts.
  EXPECT_EQ(summary.spec.iterations, JobSpec().iterations);
  EXPECT_EQ(summary.dist.eta.size(), 0);
  EXPECT_EQ(summary.dist.tau.size(), 0);
  EXPECT_FALSE(summary.latest.has_value());
  EXPECT_FALSE(summary.result.has_value());
  EXPECT_FALSE(summary.best.has_value());
  EXPECT_EQ(summary.obs_totals.count, 0);
  EXPECT_EQ(summary.name, "");
  EXPECT_EQ(summary.forked_from, "");
  EXPECT_EQ(summary.first_iteration, 0);
}

TEST(LiveJobTest, ASnapshotSharesTheStateAndLatestRecordAndIsUnmovedByLaterIterations) {
  const StoredJob stored = LiveJobTestStored();
  std::shared_ptr<LiveJob> live = NewLiveJob(stored);
  LiveJobSnapshot snapshot;
  Job under_lock;
  {
    absl::MutexLock lock(&live->mu);
    snapshot = SnapshotOf(*live, "a reason");
    under_lock = ToJob(*live, "a reason");
    // Shared, not copied: the lock is held for pointers, not for d doubles.
    EXPECT_EQ(snapshot.checkpoint.get(), live->checkpoint.get());
    EXPECT_EQ(snapshot.latest.get(), live->ring.back().get());
  }
  const Job before = ToJob(snapshot);
  ExpectSameJob(before, under_lock);
  Job stored_form = ToJob(stored);  // its stored form, with the reason
  stored_form.reason = "a reason";
  ExpectSameJob(before, stored_form);
  // The job moves on: the snapshot still shows the job as it was.
  TrainerState next = *snapshot.checkpoint;
  next.iteration = 5;
  next.dist.eta = Eigen::VectorXd::Constant(3, -1.0);
  {
    absl::MutexLock lock(&live->mu);
    PublishRecord(live.get(), LiveJobTestRecord(4), next);
    EXPECT_NE(live->checkpoint.get(), snapshot.checkpoint.get());
    EXPECT_EQ(ToJob(*live, "").dist.eta, next.dist.eta);
  }
  ExpectSameJob(ToJob(snapshot), before);
  // A finished job's snapshot has no reason, as ToJob.
  {
    absl::MutexLock lock(&live->mu);
    live->state = JobState::kSucceeded;
    EXPECT_EQ(ToJob(SnapshotOf(*live, "ignored")).reason, "");
  }
}

TEST(LiveJobTest, ASummaryHasToJobsSummaryFieldsAndNoVectors) {
  StoredJob stored = LiveJobTestStored();
  stored.error = "an error kept";
  // Everything the whole job has and the summary must not: a best so far,
  // counted states, and (below) a result.
  stored.checkpoint->best = BestIterate{2, -1.5, stored.checkpoint->dist, {}};
  stored.checkpoint->obs_totals.count = 3;
  stored.checkpoint->obs_totals.sum = Eigen::VectorXd::Ones(2);
  stored.checkpoint->obs_totals.sum_squares = Eigen::VectorXd::Ones(2);
  const Job whole = ToJob(stored);
  ASSERT_TRUE(whole.best.has_value());
  ASSERT_EQ(whole.obs_totals.count, 3);
  ASSERT_EQ(whole.forked_from, "j-test-0");
  ASSERT_EQ(whole.first_iteration, 2);
  ExpectSummaryOf(ToJobSummary(stored), whole);
  StoredJob finished = stored;
  finished.state = JobState::kSucceeded;
  finished.result = TrainingResult{stored.checkpoint->dist, -1.0, 4, std::nullopt, {}};
  ASSERT_TRUE(ToJob(finished).result.has_value());
  ExpectSummaryOf(ToJobSummary(finished), ToJob(finished));
  EXPECT_EQ(ToJobSummary(stored).lambda, 0.125);  // the checkpoint's
  std::shared_ptr<LiveJob> live = NewLiveJob(stored);
  absl::MutexLock lock(&live->mu);
  ExpectSummaryOf(ToJobSummary(*live, "queued"), ToJob(*live, "queued"));
  EXPECT_EQ(ToJobSummary(*live, "queued").reason, "queued");
  live->state = JobState::kFailed;  // final: no reason, as ToJob
  ExpectSummaryOf(ToJobSummary(*live, "queued"), ToJob(*live, "queued"));
  EXPECT_EQ(ToJobSummary(*live, "queued").reason, "");
  // Before the first iteration: lambda0, as ToJob.
  live->checkpoint.reset();
  EXPECT_EQ(ToJobSummary(*live, "").lambda, 0.25);
  ExpectSummaryOf(ToJobSummary(*live, ""), ToJob(*live, ""));
}

TEST(LiveJobTest, ALiveJobsListingIsItsStoredFormsUntilItMovesAhead) {
  StoredJob stored = LiveJobTestStored();
  stored.checkpoint->best = BestIterate{2, -1.5, stored.checkpoint->dist, {}};
  std::shared_ptr<LiveJob> live = NewLiveJob(stored);
  absl::MutexLock lock(&live->mu);
  ExpectSameSummary(SummarizeLiveJob(*live), SummarizeStoredJob(stored));
  EXPECT_EQ(SummarizeLiveJob(*live).best_test_return, -1.5);
  // Two iterations ahead of the store, the later without a test: its mean,
  // and the test return of the latest record in the ring that has one.
  TrainerState next = *live->checkpoint;
  next.iteration = 6;
  PublishRecord(live.get(), LiveJobTestRecord(4), next);
  PublishRecord(live.get(), LiveJobTestRecord(5), next);
  const JobSummary ahead = SummarizeLiveJob(*live);
  EXPECT_EQ(ahead.iteration, 6);
  EXPECT_EQ(ahead.mean_return, 5.0);
  EXPECT_EQ(ahead.test_return, 4.0);  // LiveJobTestRecord(5) has none
}

TEST(LiveJobTest, TheRingKeepsEveryUncommittedRecordAndTrimsCommittedOnesPastItsBudget) {
  StoredJob stored = LiveJobTestStored();
  stored.latest.reset();
  stored.iterations_done = 0;
  stored.first_iteration = 0;
  std::shared_ptr<LiveJob> live = NewLiveJob(stored);
  absl::MutexLock lock(&live->mu);
  // Records of about 1 MiB each: the 4 MiB budget holds about four.
  IterationRecord big = LiveJobTestRecord(0);
  big.returns = Eigen::VectorXd::Zero(1 << 17);  // 1 MiB of doubles
  const int64_t bytes = RecordBytes(big);
  ASSERT_GT(bytes, 1 << 20);
  for (int i = 0; i < 10; ++i) {
    big.iteration = i;
    TrainerState next;
    next.iteration = i + 1;
    PublishRecord(live.get(), big, next);
  }
  EXPECT_EQ(live->published, 10);
  EXPECT_EQ(live->checkpoint->iteration, 10);
  TrimRing(live.get());  // nothing committed: nothing goes
  EXPECT_EQ(live->ring.size(), 10u);
  EXPECT_EQ(live->ring_bytes, 10 * bytes);
  // Only committed records go: with 2 committed, 0 and 1 go and the
  // eight uncommitted ones stay, over budget as they are.
  live->committed = 2;
  TrimRing(live.get());
  EXPECT_EQ(live->ring_first, 2);
  EXPECT_EQ(live->ring.size(), 8u);
  // With 8 committed, committed records go from the front while the ring
  // holds more than kRingBytes = 4 MiB: four records are 4 MiB plus their
  // overhead, so three stay (7, 8, 9); the ring keeps at least one.
  live->committed = 8;
  TrimRing(live.get());
  EXPECT_EQ(live->ring_first, 7);
  EXPECT_EQ(live->ring.size(), 3u);
  EXPECT_EQ(live->ring_bytes, 3 * bytes);
  live->committed = 10;
  live->ring_bytes += kRingBytes;  // as if the last record were huge
  TrimRing(live.get());
  EXPECT_EQ(live->ring.size(), 1u);
  EXPECT_EQ(live->ring.back()->iteration, 9);
}

TEST(LiveJobTest, DroppingUncommittedRecordsLeavesWhatTheStoreHas) {
  StoredJob stored = LiveJobTestStored();
  std::shared_ptr<LiveJob> live = NewLiveJob(stored);  // published = committed = 4
  absl::MutexLock lock(&live->mu);
  for (int64_t i = 4; i < 7; ++i) {
    TrainerState next;
    next.iteration = i + 1;
    PublishRecord(live.get(), LiveJobTestRecord(i), next);
  }
  EXPECT_EQ(live->published, 7);
  DropUncommitted(live.get());
  EXPECT_EQ(live->published, 4);
  ASSERT_EQ(live->ring.size(), 1u);
  EXPECT_EQ(live->ring.back()->iteration, 3);
  EXPECT_EQ(live->ring_bytes, RecordBytes(LiveJobTestRecord(3)));
}

TEST(LiveJobTest, SharedPublishedRecordsAreWhatTheRingHoldsAndOutliveItsChanges) {
  StoredJob stored = LiveJobTestStored();
  std::shared_ptr<LiveJob> live = NewLiveJob(stored);  // the ring holds iteration 3
  std::vector<std::shared_ptr<const IterationRecord>> shared, one, before_ring;
  {
    absl::MutexLock lock(&live->mu);
    for (int64_t i = 4; i < 6; ++i) {
      TrainerState next;
      next.iteration = i + 1;
      PublishRecord(live.get(), LiveJobTestRecord(i), next);
    }
    shared = SharePublished(*live, 3, 100);
    one = SharePublished(*live, 4, 5);
    before_ring = SharePublished(*live, 2, 100);
    // What a restart would recompute goes from the ring; the shared records
    // stay as they were (a reader copies them after the lock).
    DropUncommitted(live.get());
    EXPECT_EQ(live->ring.size(), 1u);
  }
  ASSERT_EQ(shared.size(), 3u);
  std::vector<IterationRecord> all;
  AppendRecords(shared, RecordFields::kAll, &all);
  ASSERT_EQ(all.size(), 3u);
  EXPECT_EQ(all[0].iteration, 3);
  EXPECT_EQ(all[2].iteration, 5);
  EXPECT_EQ(all[2].direction.size(), 6);
  EXPECT_EQ(all[2].returns, LiveJobTestRecord(5).returns);
  std::vector<IterationRecord> scalars;
  AppendRecords(one, RecordFields::kScalars, &scalars);
  ASSERT_EQ(scalars.size(), 1u);
  EXPECT_EQ(scalars[0].iteration, 4);
  EXPECT_EQ(scalars[0].direction.size(), 0);
  EXPECT_EQ(scalars[0].before.eta.size(), 0);
  EXPECT_EQ(scalars[0].returns, LiveJobTestRecord(4).returns);
  // Before the ring: the caller reads the store; nothing is shared.
  EXPECT_TRUE(before_ring.empty());
}

}  // namespace
}  // namespace rpgpe
