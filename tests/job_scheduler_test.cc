// JobScheduler (server/job_scheduler.h): round-robin by units of work,
// admission by slots and first-fit memory, parking and the catalog,
// retiring a job a thread still works on. The work here is a probe that
// records what it was given; no trainer runs.
#include "server/job_scheduler.h"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/synchronization/notification.h"

namespace rpgpe {
namespace {

using Phase = JobScheduler::Phase;
constexpr int64_t kSchedulerMiB = 1 << 20;

std::shared_ptr<LiveJob> SchedulerTestJob(const std::string& id) {
  auto job = std::make_shared<LiveJob>();
  job->id = id;
  return job;
}

// What the work function was given, in order.
class WorkLog {
 public:
  void Add(const std::string& id, Phase phase) {
    absl::MutexLock lock(&mu_);
    units_.push_back(id);
    phases_[id].push_back(phase);
  }
  std::vector<std::string> units() {
    absl::MutexLock lock(&mu_);
    return units_;
  }
  std::vector<Phase> phases(const std::string& id) {
    absl::MutexLock lock(&mu_);
    return phases_[id];
  }
  // Waits until job `id` had `n` units.
  void AwaitUnits(const std::string& id, size_t n) {
    absl::MutexLock lock(&mu_);
    auto done = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return phases_[id].size() >= n; };
    mu_.Await(absl::Condition(&done));
  }

 private:
  absl::Mutex mu_;
  std::vector<std::string> units_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, std::vector<Phase>> phases_ ABSL_GUARDED_BY(mu_);
};

JobSchedulerOptions OneThread() {
  JobSchedulerOptions options;
  options.trainer_threads = 1;
  options.backstop_ms = 3600 * 1000;  // only what a test does moves a parked job
  return options;
}

TEST(JobSchedulerTest, RunnableJobsTakeTurnsOneUnitEach) {
  WorkLog log;
  absl::Notification all_added;
  JobScheduler* self = nullptr;
  JobScheduler scheduler(OneThread(), [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    if (job->id == "a" && log.phases("a").size() == 1) all_added.WaitForNotification();
    if (log.phases(job->id).size() == 3) self->Retire(*job);
  });
  self = &scheduler;
  ASSERT_TRUE(scheduler.Add(SchedulerTestJob("a"), Phase::kQueued, 0));
  ASSERT_TRUE(scheduler.Add(SchedulerTestJob("b"), Phase::kQueued, 0));
  ASSERT_TRUE(scheduler.Add(SchedulerTestJob("c"), Phase::kQueued, 0));
  all_added.Notify();
  log.AwaitUnits("c", 3);
  scheduler.Shutdown();
  EXPECT_EQ(log.units(), (std::vector<std::string>{"a", "b", "c", "a", "b", "c", "a", "b", "c"}));
  EXPECT_EQ(log.phases("b"), (std::vector<Phase>(3, Phase::kRunnable)));
  EXPECT_EQ(scheduler.Find("a"), nullptr);  // retired
}

TEST(JobSchedulerTest, AJobWaitsForASlotAndGetsTheOneARetiredJobFrees) {
  WorkLog log;
  JobSchedulerOptions options = OneThread();
  options.max_running_jobs = 1;
  JobScheduler* self = nullptr;
  JobScheduler scheduler(options, [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    self->Park(*job);  // idle until the test moves it
  });
  self = &scheduler;
  std::shared_ptr<LiveJob> a = SchedulerTestJob("a");
  std::shared_ptr<LiveJob> b = SchedulerTestJob("b");
  ASSERT_TRUE(scheduler.Add(a, Phase::kQueued, 0));
  ASSERT_TRUE(scheduler.Add(b, Phase::kQueued, 0));
  EXPECT_FALSE(scheduler.Add(SchedulerTestJob("a"), Phase::kQueued, 0));  // live already
  log.AwaitUnits("a", 1);
  EXPECT_EQ(scheduler.QueuedReason(*a), std::nullopt);
  EXPECT_EQ(scheduler.QueuedReason(*b),
            "waiting for a slot: 1 jobs run already (--max-running-jobs 1)");
  EXPECT_TRUE(log.phases("b").empty());
  // A job retired while it waits for admission was never on a thread.
  std::shared_ptr<LiveJob> c = SchedulerTestJob("c");
  ASSERT_TRUE(scheduler.Add(c, Phase::kQueued, 0));
  EXPECT_FALSE(scheduler.Retire(*c));
  scheduler.Retire(*a);
  log.AwaitUnits("b", 1);
  EXPECT_EQ(scheduler.QueuedReason(*b), std::nullopt);
  EXPECT_EQ(scheduler.LiveJobs(), (std::vector<std::shared_ptr<LiveJob>>{b}));
  EXPECT_TRUE(log.phases("c").empty());
}

TEST(JobSchedulerTest, MemoryIsAdmittedFirstFitInCreationOrder) {
  WorkLog log;
  JobSchedulerOptions options = OneThread();
  options.max_total_bytes = 100 * kSchedulerMiB;
  JobScheduler* self = nullptr;
  JobScheduler scheduler(options, [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    self->Park(*job);
  });
  self = &scheduler;
  std::shared_ptr<LiveJob> a = SchedulerTestJob("a");
  std::shared_ptr<LiveJob> b = SchedulerTestJob("b");
  std::shared_ptr<LiveJob> c = SchedulerTestJob("c");
  ASSERT_TRUE(scheduler.Add(a, Phase::kQueued, 60 * kSchedulerMiB));
  ASSERT_TRUE(scheduler.Add(b, Phase::kQueued, 60 * kSchedulerMiB));  // 120 > 100: waits
  ASSERT_TRUE(scheduler.Add(c, Phase::kQueued, 30 * kSchedulerMiB));  // 90 fits: admitted past b
  log.AwaitUnits("c", 1);
  EXPECT_EQ(scheduler.QueuedReason(*b),
            "waiting for coordinator memory: needs 60.0 MiB, 90.0 MiB of 100.0 MiB are held by "
            "running jobs (--max-total-memory)");
  scheduler.Retire(*a);  // 30 held: b's 60 fits
  log.AwaitUnits("b", 1);
  EXPECT_EQ(scheduler.QueuedReason(*b), std::nullopt);
}

TEST(JobSchedulerTest, AloneAJobIsAdmittedWhateverItsSize) {
  WorkLog log;
  JobSchedulerOptions options = OneThread();
  options.max_total_bytes = 10 * kSchedulerMiB;
  JobScheduler* self = nullptr;
  JobScheduler scheduler(options, [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    self->Park(*job);
  });
  self = &scheduler;
  ASSERT_TRUE(scheduler.Add(SchedulerTestJob("a"), Phase::kQueued, 50 * kSchedulerMiB));
  log.AwaitUnits("a", 1);
}

TEST(JobSchedulerTest, AnUnboundJobTriesToBindThenRunsOnceBound) {
  WorkLog log;
  JobScheduler* self = nullptr;
  JobScheduler scheduler(OneThread(), [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    if (phase == Phase::kUnbound) {
      EXPECT_TRUE(self->Bind(*job, 0));
    } else {
      self->Retire(*job);
    }
  });
  self = &scheduler;
  std::shared_ptr<LiveJob> a = SchedulerTestJob("a");
  ASSERT_TRUE(scheduler.Add(a, Phase::kUnbound, 0));
  log.AwaitUnits("a", 2);
  EXPECT_EQ(log.phases("a"), (std::vector<Phase>{Phase::kUnbound, Phase::kRunnable}));
  scheduler.Shutdown();
  EXPECT_FALSE(scheduler.Bind(*a, 0));  // retired: no longer unbound
}

TEST(JobSchedulerTest, ParkedAndUnboundJobsRunAgainWhenTheCatalogChanges) {
  WorkLog log;
  absl::Notification second_unit;
  JobScheduler* self = nullptr;
  JobScheduler scheduler(OneThread(), [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    if (phase == Phase::kRunnable) self->Park(*job);
    if (log.phases(job->id).size() == 2 && job->id == "parked") second_unit.Notify();
  });
  self = &scheduler;
  ASSERT_TRUE(scheduler.Add(SchedulerTestJob("parked"), Phase::kQueued, 0));
  ASSERT_TRUE(scheduler.Add(SchedulerTestJob("unbound"), Phase::kUnbound, 0));
  log.AwaitUnits("parked", 1);
  log.AwaitUnits("unbound", 1);
  scheduler.EnvironmentsChanged();
  second_unit.WaitForNotification();
  log.AwaitUnits("unbound", 2);
  EXPECT_EQ(log.phases("parked"), (std::vector<Phase>{Phase::kRunnable, Phase::kRunnable}));
  EXPECT_EQ(log.phases("unbound"), (std::vector<Phase>{Phase::kUnbound, Phase::kUnbound}));
}

TEST(JobSchedulerTest, ACatalogChangeDuringAnUnboundJobsTryRetriesItAtOnce) {
  WorkLog log;
  JobScheduler* self = nullptr;
  JobScheduler scheduler(OneThread(), [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    // The environment appears while this try found nothing.
    if (log.phases(job->id).size() == 1) self->EnvironmentsChanged();
  });
  self = &scheduler;
  ASSERT_TRUE(scheduler.Add(SchedulerTestJob("a"), Phase::kUnbound, 0));
  log.AwaitUnits("a", 2);  // no further change: only the one during its try
}

TEST(JobSchedulerTest, TheBackstopRetriesParkedJobsWithoutACatalogChange) {
  WorkLog log;
  JobSchedulerOptions options = OneThread();
  options.backstop_ms = 10;
  JobScheduler* self = nullptr;
  JobScheduler scheduler(options, [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    self->Park(*job);
  });
  self = &scheduler;
  ASSERT_TRUE(scheduler.Add(SchedulerTestJob("a"), Phase::kQueued, 0));
  log.AwaitUnits("a", 3);
}

TEST(JobSchedulerTest, RetiringAJobOnAThreadDrainsWhenItsUnitEnds) {
  WorkLog log;
  absl::Notification in_unit, release;
  JobScheduler scheduler(OneThread(), [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    if (in_unit.HasBeenNotified()) return;  // the resumed job at the end
    in_unit.Notify();
    release.WaitForNotification();
  });
  std::shared_ptr<LiveJob> a = SchedulerTestJob("a");
  ASSERT_TRUE(scheduler.Add(a, Phase::kQueued, 0));
  in_unit.WaitForNotification();
  EXPECT_TRUE(scheduler.Retire(*a));  // its thread still works on it
  EXPECT_EQ(scheduler.Find("a"), nullptr);
  std::atomic<bool> drained{false};
  std::thread waiter([&] {
    scheduler.AwaitDrained("a");
    drained = true;
  });
  EXPECT_FALSE(drained);
  release.Notify();
  waiter.join();
  EXPECT_TRUE(drained);
  EXPECT_EQ(log.units().size(), 1u);  // retired: never taken again
  // Its id may be live again (a resumed job is a new LiveJob).
  EXPECT_TRUE(scheduler.Add(SchedulerTestJob("a"), Phase::kQueued, 0));
}

TEST(JobSchedulerTest, AfterShutdownNothingIsAddedAndLiveJobsStayLive) {
  JobScheduler scheduler(OneThread(), [](const std::shared_ptr<LiveJob>&, Phase) {});
  std::shared_ptr<LiveJob> a = SchedulerTestJob("a");
  ASSERT_TRUE(scheduler.Add(a, Phase::kUnbound, 0));
  EXPECT_EQ(scheduler.BeginShutdown(), (std::vector<std::shared_ptr<LiveJob>>{a}));
  scheduler.Shutdown();
  scheduler.Shutdown();  // idempotent
  EXPECT_FALSE(scheduler.Add(SchedulerTestJob("b"), Phase::kQueued, 0));
  EXPECT_EQ(scheduler.Find("a"), a);
  scheduler.AwaitDrained("a");  // returns at once once shut down
}

// Waits (20 s at most) until `flag` is set: a retired job's trainer and
// backend are dropped by whoever lets go of it last, just after its lock.
bool EventuallySet(const std::atomic<bool>& flag) {
  for (int i = 0; i < 20'000 && !flag; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  return flag;
}

// A backend that only says when it is destroyed.
class DroppedBackend : public RolloutBackend {
 public:
  explicit DroppedBackend(std::atomic<bool>* dropped) : dropped_(dropped) {}
  ~DroppedBackend() override { *dropped_ = true; }
  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch&) override {
    return absl::UnimplementedError("not here");
  }

 private:
  std::atomic<bool>* const dropped_;
};

TEST(JobSchedulerTest, JobsAwaitingABatchHoldNoThreadAndComeBackOnlyWhenResumed) {
  // One thread, three jobs whose first unit starts a batch and gives the
  // thread back: all three batches are in flight at once, and a job runs
  // again only after its completion.
  WorkLog log;
  JobScheduler* self = nullptr;
  std::atomic<int> awaiting{0};
  JobScheduler scheduler(OneThread(), [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    if (log.phases(job->id).size() == 1) {
      self->AwaitCompletion(*job);
      EXPECT_TRUE(self->Awaiting(*job));
      ++awaiting;
      return;
    }
    self->Retire(*job);
  });
  self = &scheduler;
  std::map<std::string, std::shared_ptr<LiveJob>> jobs;
  for (const char* id : {"a", "b", "c"}) {
    jobs[id] = SchedulerTestJob(id);
    ASSERT_TRUE(scheduler.Add(jobs[id], Phase::kQueued, 0));
  }
  for (const char* id : {"a", "b", "c"}) log.AwaitUnits(id, 1);
  // (The log has a unit at its start; the unit marks its job awaiting after.)
  for (int i = 0; i < 20'000 && awaiting < 3; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  EXPECT_EQ(awaiting, 3);  // three batches in flight on one thread
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_EQ(log.units().size(), 3u) << "a job awaiting its batch was run again";
  scheduler.EnvironmentsChanged();  // no catalog change brings one back either
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_EQ(log.units().size(), 3u);
  scheduler.Resume(jobs["b"]);
  log.AwaitUnits("b", 2);
  EXPECT_EQ(log.units(), (std::vector<std::string>{"a", "b", "c", "b"}));
  scheduler.Resume(jobs["c"]);
  scheduler.Resume(jobs["a"]);
  log.AwaitUnits("a", 2);
  log.AwaitUnits("c", 2);
  EXPECT_EQ(log.phases("a"), (std::vector<Phase>{Phase::kRunnable, Phase::kRunnable}));
  scheduler.Shutdown();
  EXPECT_EQ(scheduler.LiveJobs().size(), 0u);
}

TEST(JobSchedulerTest, ACompletionBeforeTheUnitEndsLeavesTheJobToItsThread) {
  // A backend that evaluates in place completes inside the unit: the
  // thread may go on at once, and the job is back in the queue after.
  WorkLog log;
  JobScheduler* self = nullptr;
  JobScheduler scheduler(OneThread(), [&](const std::shared_ptr<LiveJob>& job, Phase phase) {
    log.Add(job->id, phase);
    if (log.phases(job->id).size() == 1) {
      self->AwaitCompletion(*job);
      self->Resume(job);
      EXPECT_FALSE(self->Awaiting(*job));
      return;
    }
    self->Retire(*job);
  });
  self = &scheduler;
  ASSERT_TRUE(scheduler.Add(SchedulerTestJob("a"), Phase::kQueued, 0));
  log.AwaitUnits("a", 2);
  scheduler.Shutdown();
}

TEST(JobSchedulerTest, AJobRetiredWhileItAwaitsABatchIsDroppedWithTheCompletion) {
  JobScheduler* self = nullptr;
  absl::Notification started;
  JobScheduler scheduler(OneThread(), [&](const std::shared_ptr<LiveJob>& job, Phase) {
    self->AwaitCompletion(*job);
    started.Notify();
  });
  self = &scheduler;
  std::atomic<bool> dropped{false};
  std::shared_ptr<LiveJob> a = SchedulerTestJob("a");
  a->backend = std::make_unique<DroppedBackend>(&dropped);
  ASSERT_TRUE(scheduler.Add(a, Phase::kQueued, 0));
  started.WaitForNotification();
  // Its thread lets go (Placed) while the evaluation still holds it.
  std::this_thread::sleep_for(std::chrono::milliseconds(10));
  EXPECT_TRUE(scheduler.Retire(*a)) << "the evaluation in flight holds it";
  std::atomic<bool> drained{false};
  std::thread waiter([&] {
    scheduler.AwaitDrained("a");
    drained = true;
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_FALSE(drained);
  EXPECT_FALSE(dropped) << "dropped while its evaluation still used it";
  scheduler.Resume(a);
  waiter.join();
  EXPECT_TRUE(EventuallySet(dropped));
}

TEST(JobSchedulerTest, ARetiredJobsThreadAndItsEvaluationBothLetGoBeforeItIsDropped) {
  // Retired while its thread is still in the unit that started the batch:
  // neither the thread's end nor the completion alone drops it.
  JobScheduler* self = nullptr;
  absl::Notification awaiting, retired, checked;
  JobScheduler scheduler(OneThread(), [&](const std::shared_ptr<LiveJob>& job, Phase) {
    self->AwaitCompletion(*job);
    awaiting.Notify();
    retired.WaitForNotification();
    EXPECT_TRUE(self->Awaiting(*job)) << "retired, but its evaluation still holds it";
    checked.Notify();
  });
  self = &scheduler;
  std::atomic<bool> dropped{false};
  std::shared_ptr<LiveJob> a = SchedulerTestJob("a");
  a->backend = std::make_unique<DroppedBackend>(&dropped);
  ASSERT_TRUE(scheduler.Add(a, Phase::kQueued, 0));
  awaiting.WaitForNotification();
  EXPECT_TRUE(scheduler.Retire(*a));
  retired.Notify();
  checked.WaitForNotification();
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_FALSE(dropped) << "dropped while its evaluation still held it";
  scheduler.Resume(a);
  scheduler.AwaitDrained("a");
  EXPECT_TRUE(EventuallySet(dropped));
}

TEST(JobSchedulerTest, ShutdownWaitsForEveryEvaluationThatHoldsAJobRetiredOrNot) {
  JobScheduler* self = nullptr;
  std::atomic<int> awaiting{0};
  JobScheduler scheduler(OneThread(), [&](const std::shared_ptr<LiveJob>& job, Phase) {
    self->AwaitCompletion(*job);
    ++awaiting;
  });
  self = &scheduler;
  std::shared_ptr<LiveJob> a = SchedulerTestJob("a");
  std::shared_ptr<LiveJob> b = SchedulerTestJob("b");
  ASSERT_TRUE(scheduler.Add(a, Phase::kQueued, 0));
  ASSERT_TRUE(scheduler.Add(b, Phase::kQueued, 0));
  for (int i = 0; i < 20'000 && awaiting < 2; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  ASSERT_EQ(awaiting, 2);
  EXPECT_TRUE(scheduler.Retire(*b));  // cancelled: its evaluation still runs
  std::atomic<bool> shut{false};
  std::thread stopper([&] {
    scheduler.Shutdown();
    shut = true;
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_FALSE(shut) << "shut down while evaluations still used jobs";
  scheduler.Resume(a);  // its evaluation ends (interrupted)
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_FALSE(shut) << "shut down while a retired job's evaluation still ran";
  scheduler.Resume(b);
  stopper.join();
  EXPECT_TRUE(shut);
  EXPECT_EQ(scheduler.Find("a"), a);  // it stays live, as every job at shutdown
}

}  // namespace
}  // namespace rpgpe
