// JobExecutor (server/job_executor.h) with a real scheduler, committer and
// watch hub around it (no JobManager): binding a job stored unbound once its
// environment is offered, parking when no worker takes its chunks and going
// on when they come back, backpressure against the store, and failing a job
// after committing what it published.
#include "server/job_executor.h"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "tests/support/job_manager_testing.h"

namespace rpgpe {
namespace {

using Phase = JobScheduler::Phase;

// Holds every job's training batch of iteration 0 until `size` of them are
// in flight at once (at most 30 s), and counts the most it saw.
struct BatchGate {
  absl::Mutex mu;
  int size ABSL_GUARDED_BY(mu) = 0;  // 0: the backend evaluates in place
  int arrived ABSL_GUARDED_BY(mu) = 0;
  bool timed_out ABSL_GUARDED_BY(mu) = false;  // a batch gave up waiting for the others

  void Enter(const RolloutBatch& batch) {
    if (batch.kind != SampleKind::kTrain || batch.iteration != 0) return;
    absl::MutexLock lock(&mu);
    ++arrived;
    auto full = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) { return arrived >= size; };
    if (!mu.AwaitWithTimeout(absl::Condition(&full), absl::Seconds(30))) timed_out = true;
  }
};

// A backend that says "no worker can take this" (on_waiting(true), then
// Cancelled once the job is interrupted) while `no_workers` is set, and
// fails the training batch of iteration `fail_at` (-1: none).
class WorkerlessBackend : public RolloutBackend {
 public:
  WorkerlessBackend(const JobRunContext& context, std::atomic<bool>* no_workers,
                    std::atomic<int64_t>* fail_at, BatchGate* gate)
      : context_(context), no_workers_(no_workers), fail_at_(fail_at), gate_(gate), inner_(1) {}
  // With the gate set, as the dispatcher: the outcome comes later, from
  // another thread.
  void EvaluateAsync(const RolloutBatch& batch, EvaluationDone done) override {
    bool in_place;
    {
      absl::MutexLock lock(&gate_->mu);
      in_place = gate_->size == 0;
    }
    if (in_place) {
      done(Evaluate(batch));
      return;
    }
    std::thread([this, batch, done = std::move(done)] {
      gate_->Enter(batch);
      done(Evaluate(batch));
    }).detach();
  }
  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) override {
    if (batch.kind == SampleKind::kTrain && batch.iteration == fail_at_->load()) {
      return absl::InternalError("the worker's environment crashed");
    }
    if (no_workers_->load()) {
      context_.on_waiting(true);
      while (!context_.stop->load()) std::this_thread::sleep_for(std::chrono::milliseconds(1));
      return absl::CancelledError("no worker");
    }
    return inner_.Evaluate(batch);
  }

 private:
  JobRunContext context_;
  std::atomic<bool>* const no_workers_;
  std::atomic<int64_t>* const fail_at_;
  BatchGate* const gate_;
  InProcessBackend inner_;
};

class JobExecutorTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(":memory:");
    ASSERT_TRUE(store.ok()) << store.status();
    store_ = *std::move(store);
  }
  void TearDown() override {
    if (scheduler_ != nullptr) scheduler_->Shutdown();
    if (committer_ != nullptr) committer_->Stop();
    if (hub_ != nullptr) hub_->Stop();
  }

  // The parts wired as JobManager wires them; without `committer_thread`
  // the committer commits only when a test asks (CommitRound) or starts it.
  void Wire(int max_uncommitted = 1000, bool committer_thread = true) {
    hub_ = std::make_unique<WatchHub>(
        store_.get(), [this](const std::string& id) { return scheduler_->Find(id); },
        [](const LiveJob& job) ABSL_EXCLUSIVE_LOCKS_REQUIRED(job.mu) { return job.reason; });
    committer_ = std::make_unique<JobCommitter>(
        store_.get(), &clock_, JobCommitterOptions{20}, [this] { return scheduler_->LiveJobs(); },
        [this](const std::shared_ptr<LiveJob>& job, const absl::Status& why) {
          executor_->CommitRefused(job, why);
        },
        [](const absl::Status&) {});
    JobSchedulerOptions scheduler_options;
    scheduler_options.trainer_threads = 1;
    scheduler_ = std::make_unique<JobScheduler>(
        scheduler_options,
        [this](const std::shared_ptr<LiveJob>& job, Phase phase) { executor_->Work(job, phase); });
    JobExecutorOptions options;
    options.environments = [this](const std::string& name, const std::string& version,
                                  const std::string& fingerprint) {
      if (!offered_) return absl::StatusOr<EnvironmentInfo>(absl::NotFoundError("not offered"));
      return LocalEnvironmentLookup()(name, version, fingerprint);
    };
    options.max_uncommitted_iterations = max_uncommitted;
    executor_ = std::make_unique<JobExecutor>(
        store_.get(), &clock_, options,
        [this](const JobRunContext& context) -> std::unique_ptr<RolloutBackend> {
          return std::make_unique<WorkerlessBackend>(context, &no_workers_, &fail_at_, &gate_);
        },
        /*estimator_pool=*/nullptr, scheduler_.get(), committer_.get(), hub_.get(), &published_);
    if (committer_thread) committer_->Start();
  }

  // A job of `request` stored (bound unless `unbound`) and scheduled.
  std::shared_ptr<LiveJob> Start(const JobRequest& request, bool unbound = false) {
    absl::StatusOr<JobSpec> spec =
        unbound ? ResolveJobSpec(request, nullptr) : ResolveJobSpec(request);
    EXPECT_TRUE(spec.ok()) << spec.status();
    absl::StatusOr<std::string> id = store_->CreateJob(*spec, "", clock_.NowUnixMs());
    EXPECT_TRUE(id.ok()) << id.status();
    std::shared_ptr<LiveJob> job = NewLiveJob(*store_->GetJob(*id));
    EXPECT_TRUE(scheduler_->Add(job, unbound ? Phase::kUnbound : Phase::kQueued, 0));
    return job;
  }

  // Waits (30 s at most) until `done` holds for the job.
  static bool Await(LiveJob& job, const std::function<bool(const LiveJob&)>& done) {
    absl::MutexLock lock(&job.mu);
    auto ready = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(job.mu) { return done(job); };
    return job.mu.AwaitWithTimeout(absl::Condition(&ready), absl::Seconds(30));
  }
  static bool AwaitState(LiveJob& job, JobState state) {
    return Await(
        job, [state](const LiveJob& j) ABSL_NO_THREAD_SAFETY_ANALYSIS { return j.state == state; });
  }

  FakeClock clock_;
  std::unique_ptr<JobStore> store_;
  std::atomic<bool> offered_{true};
  std::atomic<bool> no_workers_{false};
  std::atomic<int64_t> fail_at_{-1};
  BatchGate gate_;
  metrics::Counter published_;
  std::unique_ptr<WatchHub> hub_;
  std::unique_ptr<JobCommitter> committer_;
  std::unique_ptr<JobScheduler> scheduler_;
  std::unique_ptr<JobExecutor> executor_;
};

TEST_F(JobExecutorTest, AnUnboundJobWaitsWithTheReasonAndBindsOnceItsEnvironmentIsOffered) {
  offered_ = false;
  Wire();
  std::shared_ptr<LiveJob> job = Start(LqRequest(3), /*unbound=*/true);
  ASSERT_TRUE(Await(
      *job, [](const LiveJob& j) ABSL_NO_THREAD_SAFETY_ANALYSIS { return !j.reason.empty(); }));
  {
    absl::MutexLock lock(&job->mu);
    EXPECT_EQ(job->reason, "waiting for its environment: not offered");
    EXPECT_EQ(job->state, JobState::kPending);
  }
  offered_ = true;
  scheduler_->EnvironmentsChanged();
  ASSERT_TRUE(AwaitState(*job, JobState::kSucceeded));
  // The bound spec is what the store holds, and the job trained as local.
  EXPECT_FALSE(store_->GetJob(job->id)->spec.environment.name.empty());
  ExpectSameRecords(*store_->History(job->id), LocalRecords(LqRequest(3)));
  EXPECT_EQ(published_.Value(), 3);
}

TEST_F(JobExecutorTest, AJobWithoutWorkersIsParkedAndGoesOnWhenTheyComeBack) {
  no_workers_ = true;
  Wire();
  std::shared_ptr<LiveJob> job = Start(LqRequest(4));
  ASSERT_TRUE(AwaitState(*job, JobState::kWaitingForWorkers));
  {
    absl::MutexLock lock(&job->mu);
    EXPECT_EQ(job->reason.rfind("waiting for workers: none is connected", 0), 0u) << job->reason;
    EXPECT_EQ(job->published, 0);
  }
  EXPECT_EQ(store_->GetJob(job->id)->state, JobState::kWaitingForWorkers);
  no_workers_ = false;
  scheduler_->EnvironmentsChanged();
  ASSERT_TRUE(AwaitState(*job, JobState::kSucceeded));
  ExpectSameRecords(*store_->History(job->id), LocalRecords(LqRequest(4)));
}

TEST_F(JobExecutorTest, AJobWaitsWhenItIsTooFarAheadOfTheStore) {
  Wire(/*max_uncommitted=*/2, /*committer_thread=*/false);
  std::shared_ptr<LiveJob> job = Start(LqRequest(6));
  ASSERT_TRUE(Await(
      *job, [](const LiveJob& j) ABSL_NO_THREAD_SAFETY_ANALYSIS { return j.published == 2; }));
  // Nothing commits: it stays at 2 (its thread waits in Publish).
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  {
    absl::MutexLock lock(&job->mu);
    EXPECT_EQ(job->published, 2);
    EXPECT_EQ(job->committed, 0);
  }
  // Each round lets it run on until it is 2 ahead again.
  ASSERT_TRUE(committer_->CommitRound().ok());
  ASSERT_TRUE(Await(
      *job, [](const LiveJob& j) ABSL_NO_THREAD_SAFETY_ANALYSIS { return j.published == 4; }));
  committer_->Start();  // and with the thread, it ends
  ASSERT_TRUE(AwaitState(*job, JobState::kSucceeded));
  ExpectSameRecords(*store_->History(job->id), LocalRecords(LqRequest(6)));
}

TEST_F(JobExecutorTest, ATrainingErrorFailsTheJobAfterCommittingWhatItPublished) {
  fail_at_ = 2;
  Wire();
  std::shared_ptr<LiveJob> job = Start(LqRequest(5));
  ASSERT_TRUE(AwaitState(*job, JobState::kFailed));
  absl::StatusOr<StoredJob> stored = store_->GetJob(job->id);
  EXPECT_EQ(stored->state, JobState::kFailed);
  EXPECT_EQ(stored->error, "the worker's environment crashed");
  // Iterations 0 and 1 were published: committed before the failure.
  EXPECT_EQ(stored->iterations_done, 2);
  std::vector<IterationRecord> local = LocalRecords(LqRequest(5));
  local.resize(2);
  ExpectSameRecords(*store_->History(job->id), local);
  {
    absl::MutexLock lock(&job->mu);
    EXPECT_EQ(job->error, stored->error);
  }
  // Retired: the scheduler drops it just after the state is published, so
  // wait for that (up to 10 s) rather than race it.
  for (int i = 0; i < 1000 && scheduler_->Find(job->id) != nullptr; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_EQ(scheduler_->Find(job->id), nullptr);  // retired
}

TEST_F(JobExecutorTest, JobsAwaitTheirBatchesWithNoThreadSoMoreAreInFlightThanThreads) {
  // One trainer thread, four jobs, and a backend that answers nobody's first
  // batch until all four are in flight: a thread that waited for its batch
  // would hold the others back until the gate's 30 s ran out.
  constexpr int kJobs = 4;
  {
    absl::MutexLock lock(&gate_.mu);
    gate_.size = kJobs;
  }
  Wire();
  std::vector<std::shared_ptr<LiveJob>> jobs;
  for (int i = 0; i < kJobs; ++i) jobs.push_back(Start(LqRequest(3)));
  for (const std::shared_ptr<LiveJob>& job : jobs) {
    ASSERT_TRUE(AwaitState(*job, JobState::kSucceeded));
  }
  {
    absl::MutexLock lock(&gate_.mu);
    EXPECT_EQ(gate_.arrived, kJobs);
    EXPECT_FALSE(gate_.timed_out) << "the first batches were not all in flight at once";
  }
  for (const std::shared_ptr<LiveJob>& job : jobs) {
    ExpectSameRecords(*store_->History(job->id), LocalRecords(LqRequest(3)));
  }
}

}  // namespace
}  // namespace rpgpe
