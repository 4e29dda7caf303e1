// JobManager without processes or sockets: an in-memory SQLite job store, a
// fake clock and in-process rollout backends. Covers submission, watching,
// cancellation, recovery after a shutdown mid-job (bit-identical to an
// uninterrupted run) and the failure paths.
#include "server/job_manager.h"

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <filesystem>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/synchronization/mutex.h"
#include "common/rollout_backend.h"
#include "common/trainer.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/clock.h"
#include "server/job_store.h"
#include "server/job_store_wrapper.h"
#include "service/job.h"
#include "tests/support/job_manager_testing.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

constexpr auto kGenerous = std::chrono::seconds(30);

// A store that counts the records its history reads return, to check what
// watchers cost; everything else goes to the wrapped store.
class CountingStore : public ForwardingJobStore {
 public:
  using ForwardingJobStore::ForwardingJobStore;
  absl::StatusOr<std::vector<IterationRecord>> History(const std::string& id) override {
    return Count(ForwardingJobStore::History(id));
  }
  absl::StatusOr<std::vector<IterationRecord>> HistoryRange(const std::string& id, int64_t from,
                                                            int64_t to,
                                                            RecordFields fields) override {
    return Count(ForwardingJobStore::HistoryRange(id, from, to, fields));
  }
  int64_t records_read() const { return records_read_.load(); }

 private:
  absl::StatusOr<std::vector<IterationRecord>> Count(
      absl::StatusOr<std::vector<IterationRecord>> records) {
    if (records.ok()) records_read_ += static_cast<int64_t>(records->size());
    return records;
  }
  std::atomic<int64_t> records_read_{0};
};

class JobManagerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::unique_ptr<JobStore>> store = OpenSqliteJobStore(":memory:");
    ASSERT_TRUE(store.ok()) << store.status();
    store_ = *std::move(store);
  }

  std::unique_ptr<JobManager> NewManager(JobManagerOptions options = {},
                                         JobStore* store = nullptr) {
    return std::make_unique<JobManager>(
        store != nullptr ? store : store_.get(),
        [this](const JobRunContext& context) -> std::unique_ptr<RolloutBackend> {
          return std::make_unique<ControlledBackend>(&control_, context.stop, context.job_id);
        },
        &clock_, options);
  }

  // Watches `id` to its end; returns the events.
  static std::vector<JobEvent> WatchToEnd(JobManager& jobs, const std::string& id,
                                          int64_t from = 0) {
    std::vector<JobEvent> events;
    const auto deadline = std::chrono::steady_clock::now() + kGenerous;
    absl::Status s = jobs.Watch(
        id, from,
        [&](const JobEvent& e) {
          events.push_back(e);
          return true;
        },
        [&] { return std::chrono::steady_clock::now() > deadline; });
    EXPECT_TRUE(s.ok()) << s;
    return events;
  }

  FakeClock clock_;
  ControlledBackend::Control control_;
  std::unique_ptr<JobStore> store_;
};

// The job once it states why it waits: its thread sets the reason when it
// reaches admission, which may be a moment after another job took the slot
// (or the memory). Gives up after 10 s and returns the job as it is.
Job WaitForReason(JobManager& jobs, const std::string& id) {
  for (int i = 0; i < 1000; ++i) {
    absl::StatusOr<Job> job = jobs.GetJob(id);
    if (job.ok() && !job->reason.empty()) return *job;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return *jobs.GetJob(id);
}

TEST_F(JobManagerTest, SubmittedJobTrainsLikeLocalAndIsReportedDone) {
  std::unique_ptr<JobManager> jobs = NewManager();
  clock_.Set(5000);
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest());
  ASSERT_TRUE(id.ok()) << id.status();
  std::vector<JobEvent> events = WatchToEnd(*jobs, *id);

  TrainingResult local_result;
  const std::vector<IterationRecord> local = LocalRecords(LqRequest(), &local_result);
  std::vector<IterationRecord> watched;
  for (const JobEvent& e : events) {
    if (e.record.has_value()) watched.push_back(*e.record);
  }
  ExpectSameRecords(watched, local);
  ASSERT_FALSE(events.empty());
  EXPECT_EQ(events.back().state, JobState::kSucceeded);

  absl::StatusOr<std::vector<IterationRecord>> history = jobs->History(*id);
  ASSERT_TRUE(history.ok()) << history.status();
  ExpectSameRecords(*history, local);
  absl::StatusOr<TrainingResult> result = jobs->Result(*id);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->test_return, local_result.test_return);
  EXPECT_EQ(result->dist.eta, local_result.dist.eta);

  absl::StatusOr<Job> job = jobs->GetJob(*id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->name, "lq job");
  EXPECT_EQ(job->state, JobState::kSucceeded);
  EXPECT_EQ(job->iteration, 6);
  EXPECT_EQ(job->created_unix_ms, 5000);
  EXPECT_EQ(job->dist.eta, local.back().after.eta);
  ASSERT_TRUE(job->latest.has_value());
  EXPECT_EQ(job->latest->iteration, 5);
  EXPECT_EQ(job->latest->before.dim(), 0);  // status carries no d-sized vectors

  absl::StatusOr<std::vector<JobSummary>> list = jobs->ListJobs();
  ASSERT_TRUE(list.ok()) << list.status();
  ASSERT_EQ(list->size(), 1u);
  EXPECT_EQ((*list)[0].id, *id);
  EXPECT_EQ((*list)[0].env, "lq");
  EXPECT_EQ((*list)[0].method, "r-pgpe-ob");
  EXPECT_EQ((*list)[0].mean_return, local.back().mean_return);
}

TEST_F(JobManagerTest, WatchFromAnIterationReplaysOnlyTheRest) {
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest());
  ASSERT_TRUE(id.ok()) << id.status();
  WatchToEnd(*jobs, *id);
  std::vector<int64_t> iterations;
  for (const JobEvent& e : WatchToEnd(*jobs, *id, /*from=*/4)) {
    if (e.record.has_value()) iterations.push_back(e.record->iteration);
  }
  EXPECT_EQ(iterations, (std::vector<int64_t>{4, 5}));
}

TEST_F(JobManagerTest, ShutdownMidJobAndRecoverGiveTheUninterruptedHistory) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 3;
  }
  std::unique_ptr<JobManager> first = NewManager();
  absl::StatusOr<std::string> id = first->Submit(LqRequest());
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(control_.WaitHeld());
  first->Shutdown();  // the held batch returns Cancelled; the job stays unfinished
  absl::StatusOr<Job> stopped = first->GetJob(*id);
  ASSERT_TRUE(stopped.ok()) << stopped.status();
  EXPECT_FALSE(IsFinal(stopped->state)) << JobStateName(stopped->state);
  EXPECT_EQ(stopped->iteration, 3);
  EXPECT_EQ(first->Submit(LqRequest()).status().code(), absl::StatusCode::kUnavailable);
  first.reset();

  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = -1;
  }
  std::unique_ptr<JobManager> second = NewManager();
  ASSERT_TRUE(second->Recover().ok());
  WatchToEnd(*second, *id);
  absl::StatusOr<std::vector<IterationRecord>> history = second->History(*id);
  ASSERT_TRUE(history.ok()) << history.status();
  ExpectSameRecords(*history, LocalRecords(LqRequest(), nullptr));
  EXPECT_EQ(second->GetJob(*id)->state, JobState::kSucceeded);
}

TEST_F(JobManagerTest, CancelStopsARunningJobAndIsFinal) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 2;
  }
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest());
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(control_.WaitHeld());
  absl::StatusOr<Job> cancelled = jobs->Cancel(*id);
  ASSERT_TRUE(cancelled.ok()) << cancelled.status();
  EXPECT_EQ(cancelled->state, JobState::kCancelled);
  std::vector<JobEvent> events = WatchToEnd(*jobs, *id);
  EXPECT_EQ(events.back().state, JobState::kCancelled);
  EXPECT_EQ(jobs->GetJob(*id)->iteration, 2);

  absl::StatusOr<Job> again = jobs->Cancel(*id);
  EXPECT_EQ(again.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(again.status().message(), HasSubstr("cancelled"));
  EXPECT_EQ(jobs->Result(*id).status().code(), absl::StatusCode::kFailedPrecondition);
  // A recovering manager does not restart it.
  jobs.reset();
  std::unique_ptr<JobManager> next = NewManager();
  ASSERT_TRUE(next->Recover().ok());
  EXPECT_EQ(next->GetJob(*id)->state, JobState::kCancelled);
}

TEST_F(JobManagerTest, InvalidRequestIsRejectedNamingTheFieldAndStoresNothing) {
  std::unique_ptr<JobManager> jobs = NewManager();
  JobRequest request = LqRequest();
  request.samples = 0;
  absl::StatusOr<std::string> id = jobs->Submit(request);
  EXPECT_EQ(id.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(id.status().message(), HasSubstr("samples"));
  request = LqRequest();
  request.env.name = "no-such-env";
  EXPECT_THAT(jobs->Submit(request).status().message(), HasSubstr("env.name"));
  EXPECT_TRUE(jobs->ListJobs()->empty());
}

TEST_F(JobManagerTest, EnvironmentFailureFailsTheJobWithItsMessage) {
  std::unique_ptr<JobManager> jobs = NewManager();
  JobRequest request = LqRequest();
  request.initial_eta = {-1e300};  // lq diverges to a non-finite reward
  request.initial_tau = 1e-300;
  absl::StatusOr<std::string> id = jobs->Submit(request);
  ASSERT_TRUE(id.ok()) << id.status();
  std::vector<JobEvent> events = WatchToEnd(*jobs, *id);
  EXPECT_EQ(events.back().state, JobState::kFailed);
  absl::StatusOr<Job> job = jobs->GetJob(*id);
  EXPECT_EQ(job->state, JobState::kFailed);
  EXPECT_THAT(job->error, HasSubstr("non-finite"));
  EXPECT_THAT(jobs->Result(*id).status().message(), HasSubstr("non-finite"));
}

TEST_F(JobManagerTest, BackendFailureFailsTheJob) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.failure = absl::UnavailableError("every worker is gone");
  }
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest());
  ASSERT_TRUE(id.ok()) << id.status();
  WatchToEnd(*jobs, *id);
  absl::StatusOr<Job> job = jobs->GetJob(*id);
  EXPECT_EQ(job->state, JobState::kFailed);
  EXPECT_THAT(job->error, HasSubstr("every worker is gone"));
}

TEST_F(JobManagerTest, UnknownIdsAreNotFound) {
  std::unique_ptr<JobManager> jobs = NewManager();
  EXPECT_EQ(jobs->GetJob("j-9").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(jobs->Cancel("j-9").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(jobs->Result("j-9").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(jobs->History("j-9").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(jobs->Watch(
                    "j-9", 0, [](const JobEvent&) { return true; }, nullptr)
                .code(),
            absl::StatusCode::kNotFound);
}

TEST_F(JobManagerTest, JobsBeyondMaxRunningWaitPendingAndAllFinish) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 1;
  }
  JobManagerOptions options;
  options.max_running_jobs = 1;
  std::unique_ptr<JobManager> jobs = NewManager(options);
  absl::StatusOr<std::string> a = jobs->Submit(LqRequest(3));
  absl::StatusOr<std::string> b = jobs->Submit(LqRequest(3));
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_TRUE(control_.WaitHeld());
  // Whichever took the slot is held in its iteration 1; the other waits.
  const bool a_runs = jobs->GetJob(*a)->state == JobState::kRunning;
  const Job waiting = WaitForReason(*jobs, a_runs ? *b : *a);
  EXPECT_EQ(waiting.state, JobState::kPending);
  EXPECT_THAT(waiting.reason, HasSubstr("--max-running-jobs 1"));
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = -1;
    control_.release = true;
  }
  WatchToEnd(*jobs, *a);
  WatchToEnd(*jobs, *b);
  EXPECT_EQ(jobs->GetJob(*a)->state, JobState::kSucceeded);
  EXPECT_EQ(jobs->GetJob(*b)->state, JobState::kSucceeded);
}

}  // namespace
}  // namespace rpgpe

namespace rpgpe {
namespace {

int64_t MemoryOf(const JobRequest& request) {
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request);
  EXPECT_TRUE(spec.ok()) << spec.status();
  absl::StatusOr<int> d = ParameterDimension(spec->problem);
  EXPECT_TRUE(d.ok()) << d.status();
  return EstimateJobMemory(*spec, *d);
}

JobRequest LargeLqRequest() {
  JobRequest request = LqRequest(3);
  request.samples = 100000;  // 6.4 MB of bookkeeping beside the fixed 1 MiB
  return request;
}

TEST_F(JobManagerTest, AJobOverTheMemoryLimitIsRejectedAtSubmitAndNothingIsStored) {
  JobManagerOptions options;
  options.limits.max_job_bytes = MemoryOf(LqRequest()) + 1;
  std::unique_ptr<JobManager> jobs = NewManager(options);
  absl::StatusOr<std::string> id = jobs->Submit(LargeLqRequest());
  EXPECT_EQ(id.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(id.status().message(), HasSubstr("samples: N = 100000"));
  EXPECT_THAT(id.status().message(), HasSubstr("--max-job-memory"));
  EXPECT_TRUE(jobs->ListJobs()->empty());
  EXPECT_TRUE(jobs->Submit(LqRequest()).ok());
}

TEST_F(JobManagerTest, JobsBeyondTheTotalMemoryWaitPendingWithTheReasonAndAllFinish) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 1;
  }
  JobManagerOptions options;
  // Room for one job, not two.
  options.limits.max_total_bytes = MemoryOf(LqRequest(3)) * 3 / 2;
  std::unique_ptr<JobManager> jobs = NewManager(options);
  absl::StatusOr<std::string> a = jobs->Submit(LqRequest(3));
  absl::StatusOr<std::string> b = jobs->Submit(LqRequest(3));
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_TRUE(control_.WaitHeld());
  // Whichever was admitted first is held in its iteration 1; the other waits.
  const bool a_runs = jobs->GetJob(*a)->state == JobState::kRunning;
  const Job waiting = WaitForReason(*jobs, a_runs ? *b : *a);
  EXPECT_EQ(waiting.state, JobState::kPending);
  EXPECT_THAT(waiting.reason, HasSubstr("waiting for coordinator memory"));
  EXPECT_THAT(waiting.reason, HasSubstr("--max-total-memory"));
  EXPECT_EQ(jobs->GetJob(a_runs ? *a : *b)->reason, "");
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = -1;
    control_.release = true;
  }
  WatchToEnd(*jobs, *a);
  WatchToEnd(*jobs, *b);
  EXPECT_EQ(jobs->GetJob(*a)->state, JobState::kSucceeded);
  EXPECT_EQ(jobs->GetJob(*b)->state, JobState::kSucceeded);
  EXPECT_EQ(jobs->GetJob(*b)->reason, "");
}

TEST_F(JobManagerTest, AJobThatNoLongerFitsIsFailedOnRecoveryAndTheOthersResume) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 1;
  }
  std::string small, large;
  {
    std::unique_ptr<JobManager> jobs = NewManager();
    absl::StatusOr<std::string> a = jobs->Submit(LqRequest(3));
    absl::StatusOr<std::string> b = jobs->Submit(LargeLqRequest());
    ASSERT_TRUE(a.ok() && b.ok());
    small = *a;
    large = *b;
    ASSERT_TRUE(control_.WaitHeld());
    jobs->Shutdown();
  }
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = -1;
  }
  // A coordinator restarted with a lower limit: the large job cannot run
  // here any more. It fails with the reason, once; the small one resumes.
  JobManagerOptions options;
  options.limits.max_job_bytes = MemoryOf(LqRequest(3)) + 1;
  std::unique_ptr<JobManager> jobs = NewManager(options);
  ASSERT_TRUE(jobs->Recover().ok());
  WatchToEnd(*jobs, small);
  absl::StatusOr<Job> failed = jobs->GetJob(large);
  ASSERT_TRUE(failed.ok());
  EXPECT_EQ(failed->state, JobState::kFailed);
  EXPECT_THAT(failed->error, HasSubstr("cannot be resumed by this coordinator"));
  EXPECT_THAT(failed->error, HasSubstr("--max-job-memory"));
  EXPECT_EQ(jobs->GetJob(small)->state, JobState::kSucceeded);
  jobs->Shutdown();
  // And the next start has nothing left to trip over.
  std::unique_ptr<JobManager> again = NewManager(options);
  EXPECT_TRUE(again->Recover().ok());
  EXPECT_EQ(again->GetJob(large)->state, JobState::kFailed);
}

TEST_F(JobManagerTest, AnAllocationFailureFailsThatJobAndTheManagerGoesOn) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.throw_bad_alloc = true;
  }
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest());
  ASSERT_TRUE(id.ok());
  WatchToEnd(*jobs, *id);
  absl::StatusOr<Job> job = jobs->GetJob(*id);
  EXPECT_EQ(job->state, JobState::kFailed);
  EXPECT_THAT(job->error, HasSubstr("out of memory"));
  {
    absl::MutexLock lock(&control_.mu);
    control_.throw_bad_alloc = false;
  }
  absl::StatusOr<std::string> next = jobs->Submit(LqRequest());
  ASSERT_TRUE(next.ok());
  WatchToEnd(*jobs, *next);
  EXPECT_EQ(jobs->GetJob(*next)->state, JobState::kSucceeded);
}

TEST_F(JobManagerTest, WatchersReadEachRecordOnceNotTheWholeHistoryPerIteration) {
  CountingStore counting(store_.get());
  std::unique_ptr<JobManager> jobs = NewManager({}, &counting);
  constexpr int kIterations = 60;
  constexpr int kWatchers = 5;
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest(kIterations));
  ASSERT_TRUE(id.ok());
  std::vector<std::thread> watchers;
  std::atomic<int> records_seen{0};
  for (int w = 0; w < kWatchers; ++w) {
    watchers.emplace_back([&] {
      for (const JobEvent& e : WatchToEnd(*jobs, *id)) records_seen += e.record.has_value();
    });
  }
  for (std::thread& t : watchers) t.join();
  EXPECT_EQ(records_seen.load(), kWatchers * kIterations);
  // Re-reading the history on every wake-up would read about
  // kIterations^2 / 2 records per watcher; a watcher reads the store only
  // for records older than what the manager keeps in memory, each once.
  EXPECT_LE(counting.records_read(), kWatchers * kIterations);
}

// A catalog the test controls: lq is offered only once `offered` is set.
struct SwitchedCatalog {
  absl::Mutex mu;
  bool offered ABSL_GUARDED_BY(mu) = false;
  std::vector<EnvironmentOffer> extra ABSL_GUARDED_BY(mu);  // further builds on offer

  EnvironmentLookup Lookup() {
    return [this](const std::string& name, const std::string& version,
                  const std::string& fingerprint) {
      std::vector<EnvironmentOffer> catalog;
      {
        absl::MutexLock lock(&mu);
        if (offered) {
          EnvironmentOffer offer;
          offer.descriptor = *EnvironmentRegistry::Global().Info("lq");
          offer.descriptor.fingerprint = "p1:aaaaaaaaaaaaaaaa";
          offer.worker_ids = {"w-1"};
          offer.worker_names = {"one"};
          catalog.push_back(offer);
        }
        catalog.insert(catalog.end(), extra.begin(), extra.end());
      }
      return ChooseOffer(catalog, name, version, fingerprint);
    };
  }
};

TEST_F(JobManagerTest, AnEnvironmentNobodyOffersIsRejectedNamingItUnlessTheJobMayWait) {
  SwitchedCatalog catalog;
  JobManagerOptions options;
  options.environments = catalog.Lookup();
  std::unique_ptr<JobManager> jobs = NewManager(options);
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest());
  EXPECT_EQ(id.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(id.status().message(), HasSubstr("env.name: no live worker offers 'lq'"));
  EXPECT_THAT(id.status().message(), HasSubstr("--wait-for-env"));
  EXPECT_TRUE(jobs->ListJobs()->empty());

  // Waiting: PENDING, with the reason, until lq is offered; then it trains
  // exactly as a job resolved at once would, against the offered descriptor.
  JobRequest request = LqRequest();
  request.wait_for_env = true;
  id = jobs->Submit(request);
  ASSERT_TRUE(id.ok()) << id.status();
  const Job waiting = WaitForReason(*jobs, *id);
  EXPECT_EQ(waiting.state, JobState::kPending);
  EXPECT_THAT(waiting.reason, HasSubstr("waiting for its environment"));
  EXPECT_THAT(waiting.reason, HasSubstr("no live worker offers 'lq'"));
  EXPECT_TRUE(waiting.spec.environment.name.empty());
  {
    absl::MutexLock lock(&catalog.mu);
    catalog.offered = true;
  }
  jobs->NotifyEnvironmentsChanged();
  WatchToEnd(*jobs, *id);
  absl::StatusOr<Job> done = jobs->GetJob(*id);
  ASSERT_TRUE(done.ok());
  EXPECT_EQ(done->state, JobState::kSucceeded) << done->error;
  EXPECT_EQ(done->spec.environment.fingerprint, "p1:aaaaaaaaaaaaaaaa");
  EXPECT_EQ(done->spec.problem.horizon, EnvironmentRegistry::Global().Info("lq")->defaults.horizon);
  ExpectSameRecords(*jobs->History(*id), LocalRecords(LqRequest()));
}

TEST_F(JobManagerTest, AWaitingJobWhoseSpecDoesNotFitTheOfferedEnvironmentFailsWithTheReason) {
  SwitchedCatalog catalog;
  JobManagerOptions options;
  options.environments = catalog.Lookup();
  std::unique_ptr<JobManager> jobs = NewManager(options);
  JobRequest request = LqRequest();
  request.wait_for_env = true;
  request.env.params["no_such_parameter"] = 1.0;  // only the descriptor can tell
  absl::StatusOr<std::string> id = jobs->Submit(request);
  ASSERT_TRUE(id.ok()) << id.status();
  WaitForReason(*jobs, *id);
  {
    absl::MutexLock lock(&catalog.mu);
    catalog.offered = true;
  }
  jobs->NotifyEnvironmentsChanged();
  WatchToEnd(*jobs, *id);
  absl::StatusOr<Job> failed = jobs->GetJob(*id);
  ASSERT_TRUE(failed.ok());
  EXPECT_EQ(failed->state, JobState::kFailed);
  EXPECT_THAT(failed->error, HasSubstr("env.params: unknown parameter 'no_such_parameter'"));
}

TEST_F(JobManagerTest, SeveralBuildsOnOfferAreRejectedAtSubmitListingThem) {
  SwitchedCatalog catalog;
  {
    absl::MutexLock lock(&catalog.mu);
    catalog.offered = true;
    EnvironmentOffer other;
    other.descriptor = *EnvironmentRegistry::Global().Info("lq");
    other.descriptor.fingerprint = "p1:bbbbbbbbbbbbbbbb";
    other.worker_ids = {"w-2"};
    other.worker_names = {"two"};
    catalog.extra.push_back(other);
  }
  JobManagerOptions options;
  options.environments = catalog.Lookup();
  std::unique_ptr<JobManager> jobs = NewManager(options);
  for (bool wait : {false, true}) {
    JobRequest request = LqRequest();
    request.wait_for_env = wait;
    absl::StatusOr<std::string> id = jobs->Submit(request);
    EXPECT_EQ(id.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(id.status().message(),
                HasSubstr("builds of 'lq' that the coordinator's rule cannot choose between"));
    EXPECT_THAT(id.status().message(), HasSubstr("(p1:aaaaaaaaaaaaaaaa) on worker one"));
    EXPECT_THAT(id.status().message(), HasSubstr("(p1:bbbbbbbbbbbbbbbb) on worker two"));
  }
  EXPECT_TRUE(jobs->ListJobs()->empty());
}

TEST_F(JobManagerTest, ARecoveredUnboundJobWaitsForItsEnvironmentAndIsNeverFailedForIt) {
  SwitchedCatalog catalog;
  JobManagerOptions options;
  options.environments = catalog.Lookup();
  std::string id;
  {
    std::unique_ptr<JobManager> first = NewManager(options);
    JobRequest request = LqRequest();
    request.wait_for_env = true;
    absl::StatusOr<std::string> submitted = first->Submit(request);
    ASSERT_TRUE(submitted.ok()) << submitted.status();
    id = *submitted;
    WaitForReason(*first, id);
    first->Shutdown();
  }
  std::unique_ptr<JobManager> second = NewManager(options);
  ASSERT_TRUE(second->Recover().ok());
  const Job waiting = WaitForReason(*second, id);
  EXPECT_EQ(waiting.state, JobState::kPending);
  EXPECT_THAT(waiting.reason, HasSubstr("waiting for its environment"));
  {
    absl::MutexLock lock(&catalog.mu);
    catalog.offered = true;
  }
  second->NotifyEnvironmentsChanged();
  WatchToEnd(*second, id);
  EXPECT_EQ(second->GetJob(id)->state, JobState::kSucceeded);
  ExpectSameRecords(*second->History(id), LocalRecords(LqRequest()));
}

// Fairness of the trainer pool, counted in iterations: with one trainer
// thread, a short job submitted while a long one runs alternates with it,
// one iteration each, so neither waits for the other to end.
TEST_F(JobManagerTest, TheTrainerPoolRunsJobsRoundRobinOneIterationAtATime) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 3;
  }
  JobManagerOptions options;
  options.trainer_threads = 1;
  std::unique_ptr<JobManager> jobs = NewManager(options);
  absl::StatusOr<std::string> long_job = jobs->Submit(LqRequest(40));
  ASSERT_TRUE(long_job.ok()) << long_job.status();
  ASSERT_TRUE(control_.WaitHeld());  // the long job holds the only thread in iteration 3
  constexpr int kShort = 5;
  absl::StatusOr<std::string> short_job = jobs->Submit(LqRequest(kShort));
  ASSERT_TRUE(short_job.ok()) << short_job.status();
  EXPECT_EQ(jobs->GetJob(*long_job)->iteration, 3);
  EXPECT_EQ(jobs->GetJob(*short_job)->iteration, 0);
  {
    absl::MutexLock lock(&control_.mu);
    control_.release = true;
  }
  WatchToEnd(*jobs, *short_job);
  ASSERT_EQ(jobs->GetJob(*short_job)->state, JobState::kSucceeded);
  WatchToEnd(*jobs, *long_job);
  EXPECT_EQ(jobs->GetJob(*long_job)->state, JobState::kSucceeded);
  // The run queue after the release is [short, long]: the long job
  // completes its held iteration 3, then short 0, long 4, short 1, ...:
  // the batches alternate while both run.
  std::vector<std::pair<std::string, int64_t>> log;
  {
    absl::MutexLock lock(&control_.mu);
    log = control_.log;
  }
  std::vector<std::pair<std::string, int64_t>> expected;
  for (int64_t i = 0; i < 3; ++i) expected.emplace_back(*long_job, i);
  expected.emplace_back(*long_job, 3);  // held, then released
  for (int64_t i = 0; i < kShort; ++i) {
    expected.emplace_back(*short_job, i);
    expected.emplace_back(*long_job, 4 + i);
  }
  for (int64_t i = 4 + kShort; i < 40; ++i) expected.emplace_back(*long_job, i);
  EXPECT_EQ(log, expected);
  ExpectSameRecords(*jobs->History(*long_job), LocalRecords(LqRequest(40)));
  ExpectSameRecords(*jobs->History(*short_job), LocalRecords(LqRequest(kShort)));
}

int ThreadCount() {
  int n = 0;
  for ([[maybe_unused]] const auto& entry :
       std::filesystem::directory_iterator("/proc/self/task")) {
    ++n;
  }
  return n;
}

// Pending jobs hold no thread: 300 queued jobs behind one running one add
// the pool and the committer, not 300 threads.
TEST_F(JobManagerTest, QueuedJobsHoldNoThread) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 0;
  }
  const int before = ThreadCount();
  JobManagerOptions options;
  options.max_running_jobs = 1;
  options.trainer_threads = 2;
  std::unique_ptr<JobManager> jobs = NewManager(options);
  std::vector<std::string> ids;
  for (int i = 0; i < 300; ++i) {
    absl::StatusOr<std::string> id = jobs->Submit(LqRequest(2));
    ASSERT_TRUE(id.ok()) << id.status();
    ids.push_back(*id);
  }
  ASSERT_TRUE(control_.WaitHeld());
  // The pool (2), the committer and the notifier (1 each), the estimator
  // pool (estimator_threads, 1 by default) and the running job's backend (an
  // InProcessBackend(1): one thread); nothing per queued job.
  EXPECT_LE(ThreadCount() - before, 2 + 1 + 1 + 1 + 1);
  const Job queued = *jobs->GetJob(ids.back());
  EXPECT_EQ(queued.state, JobState::kPending);
  EXPECT_THAT(queued.reason, HasSubstr("waiting for a slot"));
  absl::StatusOr<std::vector<JobSummary>> list = jobs->ListJobs();
  ASSERT_TRUE(list.ok());
  EXPECT_EQ(list->size(), 300u);
}

// Group commit: a published iteration is visible (status, watch) before it
// is in the store; Shutdown commits what was published; a restart resumes
// from there with the uninterrupted history. Strict mode commits first.
TEST_F(JobManagerTest, GroupCommitPublishesFirstAndCommitsByShutdown) {
  for (const int interval_ms : {60'000, 0}) {
    SCOPED_TRACE(interval_ms);
    SetUp();  // a fresh store
    {
      absl::MutexLock lock(&control_.mu);
      control_.hold_iteration = 4;
      control_.release = false;
      control_.held = false;
    }
    JobManagerOptions options;
    options.commit_interval_ms = interval_ms;
    std::unique_ptr<JobManager> first = NewManager(options);
    absl::StatusOr<std::string> id = first->Submit(LqRequest());
    ASSERT_TRUE(id.ok()) << id.status();
    ASSERT_TRUE(control_.WaitHeld());
    EXPECT_EQ(first->GetJob(*id)->iteration, 4);
    EXPECT_EQ(first->History(*id)->size(), 4u);
    // 60 s group interval: nothing is committed yet; strict: everything.
    EXPECT_EQ(store_->GetJob(*id)->iterations_done, interval_ms == 0 ? 4 : 0);
    first->Shutdown();
    EXPECT_EQ(store_->GetJob(*id)->iterations_done, 4);
    first.reset();
    {
      absl::MutexLock lock(&control_.mu);
      control_.hold_iteration = -1;
    }
    std::unique_ptr<JobManager> second = NewManager(options);
    ASSERT_TRUE(second->Recover().ok());
    WatchToEnd(*second, *id);
    EXPECT_EQ(second->GetJob(*id)->state, JobState::kSucceeded);
    ExpectSameRecords(*second->History(*id), LocalRecords(LqRequest()));
    ExpectSameRecords(*store_->History(*id), LocalRecords(LqRequest()));
  }
}

// Flush commits every published iteration (Cancel and the final states use
// it, so that what a client saw is in the store before the job is final).
TEST_F(JobManagerTest, FlushCommitsWhatWasPublished) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 3;
  }
  JobManagerOptions options;
  options.commit_interval_ms = 60'000;
  std::unique_ptr<JobManager> jobs = NewManager(options);
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest());
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(control_.WaitHeld());
  EXPECT_EQ(store_->GetJob(*id)->iterations_done, 0);
  ASSERT_TRUE(jobs->Flush().ok());
  EXPECT_EQ(store_->GetJob(*id)->iterations_done, 3);
  ASSERT_TRUE(jobs->Cancel(*id).ok());
  EXPECT_EQ(store_->GetJob(*id)->state, JobState::kCancelled);
  EXPECT_EQ(store_->GetJob(*id)->iterations_done, 3);
}

// A watch starts where it is asked: with tail K at the last K records
// published (of a running or a finished job), then follows.
TEST_F(JobManagerTest, WatchWithTailStartsAtTheLastRecords) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 3;
  }
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest());
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(control_.WaitHeld());
  auto records_of = [&](JobManager::WatchStart start, bool to_end) {
    std::vector<int64_t> iterations;
    absl::StatusOr<std::unique_ptr<JobManager::WatchCursor>> watch =
        jobs->OpenWatch(*id, start, [] {});
    EXPECT_TRUE(watch.ok()) << watch.status();
    const auto deadline = std::chrono::steady_clock::now() + kGenerous;
    while (std::chrono::steady_clock::now() < deadline) {
      absl::StatusOr<JobManager::WatchCursor::Step> step = (*watch)->Next();
      EXPECT_TRUE(step.ok()) << step.status();
      if (!step.ok() || step->kind == JobManager::WatchCursor::Kind::kDone) break;
      if (step->kind == JobManager::WatchCursor::Kind::kNothingYet) {
        if (!to_end) break;
        std::this_thread::sleep_for(std::chrono::milliseconds(5));
        continue;
      }
      if (step->event.record.has_value()) iterations.push_back(step->event.record->iteration);
    }
    return iterations;
  };
  JobManager::WatchStart tail1;
  tail1.tail = 1;
  EXPECT_EQ(records_of(tail1, false), (std::vector<int64_t>{2}));
  JobManager::WatchStart tail0;
  tail0.tail = 0;
  EXPECT_EQ(records_of(tail0, false), (std::vector<int64_t>{}));
  JobManager::WatchStart from1;
  from1.from_iteration = 1;
  EXPECT_EQ(records_of(from1, false), (std::vector<int64_t>{1, 2}));
  {
    absl::MutexLock lock(&control_.mu);
    control_.release = true;
  }
  WatchToEnd(*jobs, *id);
  JobManager::WatchStart tail2;
  tail2.tail = 2;
  EXPECT_EQ(records_of(tail2, true), (std::vector<int64_t>{4, 5}));
  JobManager::WatchStart tail99;
  tail99.tail = 99;
  EXPECT_EQ(records_of(tail99, true), (std::vector<int64_t>{0, 1, 2, 3, 4, 5}));
}

// The record-vector policy is applied before a record is published: the
// history and the watchers see the same records, with the d-sized vectors
// only where the policy keeps them, and every other field as `rpgpe local`.
TEST_F(JobManagerTest, RecordVectorsEveryKKeepsTheVectorsOfEveryKthAndTheLastIteration) {
  JobRequest request = LqRequest(6);
  request.record_vectors = "every:4";
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(request);
  ASSERT_TRUE(id.ok()) << id.status();
  std::vector<IterationRecord> watched;
  for (const JobEvent& e : WatchToEnd(*jobs, *id)) {
    if (e.record.has_value()) watched.push_back(*e.record);
  }
  absl::StatusOr<std::vector<IterationRecord>> history = jobs->History(*id);
  ASSERT_TRUE(history.ok()) << history.status();
  const std::vector<IterationRecord> local = LocalRecords(LqRequest(6));
  ASSERT_EQ(history->size(), local.size());
  ASSERT_EQ(watched.size(), local.size());
  for (size_t i = 0; i < local.size(); ++i) {
    SCOPED_TRACE(i);
    const bool kept = i == 0 || i == 4 || i == 5;  // every 4th, and the last
    for (const IterationRecord* r : {&(*history)[i], &watched[i]}) {
      EXPECT_EQ(r->before.eta.size(), kept ? local[i].before.eta.size() : 0);
      EXPECT_EQ(r->direction.size(), kept ? local[i].direction.size() : 0);
      if (kept) {
        EXPECT_EQ(r->before.eta, local[i].before.eta);
        EXPECT_EQ(r->after.tau, local[i].after.tau);
        EXPECT_EQ(r->direction, local[i].direction);
      }
      EXPECT_EQ(r->returns, local[i].returns);
      EXPECT_EQ(r->mean_return, local[i].mean_return);
      EXPECT_EQ(r->lambda, local[i].lambda);
    }
  }
  // The job still resumes and finishes as local does (its checkpoint is
  // kept whatever the policy).
  EXPECT_EQ(jobs->GetJob(*id)->state, JobState::kSucceeded);
  EXPECT_EQ(jobs->GetJob(*id)->dist.eta, local.back().after.eta);
}

// A watch sends the whole job with its first event and with every state
// event, and a summary (no spec) with the records in between.
TEST_F(JobManagerTest, WatchEventsCarryTheWholeJobFirstAndAtStateChanges) {
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest());
  ASSERT_TRUE(id.ok()) << id.status();
  WatchToEnd(*jobs, *id);
  const std::vector<JobEvent> events = WatchToEnd(*jobs, *id);
  ASSERT_EQ(events.size(), 7u);  // 6 records, then the final state
  for (size_t i = 0; i < events.size(); ++i) {
    SCOPED_TRACE(i);
    const bool whole = i == 0 || events[i].state.has_value();
    EXPECT_EQ(events[i].job_is_summary, !whole);
    EXPECT_EQ(events[i].job.id, *id);
    if (whole) {
      EXPECT_EQ(events[i].job.spec.iterations, 6);
    }
  }
  EXPECT_EQ(events.back().state, JobState::kSucceeded);
}

// ---------------------------------------------------------------- delete, resume, fork

// Resume continues a cancelled job from what the cancel committed; with group
// commit (20 ms) and strict commits (0) alike the history ends as the
// uninterrupted run's, bit for bit.
class ResumeTest : public JobManagerTest, public ::testing::WithParamInterface<int> {};

TEST_P(ResumeTest, ACancelledJobResumedEndsWithTheUninterruptedHistory) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 3;
  }
  JobManagerOptions options;
  options.commit_interval_ms = GetParam();
  std::unique_ptr<JobManager> jobs = NewManager(options);
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest(8));
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(control_.WaitHeld());
  // Not cancelled yet: resume is refused.
  absl::StatusOr<Job> early = jobs->Resume(*id);
  EXPECT_EQ(early.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(early.status().message(), HasSubstr("only cancelled jobs"));
  ASSERT_TRUE(jobs->Cancel(*id).ok());
  EXPECT_EQ(jobs->GetJob(*id)->iteration, 3);
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = -1;
    control_.held = false;
  }
  absl::StatusOr<Job> resumed = jobs->Resume(*id);
  ASSERT_TRUE(resumed.ok()) << resumed.status();
  EXPECT_FALSE(IsFinal(resumed->state)) << JobStateName(resumed->state);
  EXPECT_EQ(resumed->iteration, 3);
  std::vector<JobEvent> events = WatchToEnd(*jobs, *id);
  ASSERT_FALSE(events.empty());
  EXPECT_EQ(events.back().state, JobState::kSucceeded);
  TrainingResult local_result;
  const std::vector<IterationRecord> local = LocalRecords(LqRequest(8), &local_result);
  absl::StatusOr<std::vector<IterationRecord>> history = jobs->History(*id);
  ASSERT_TRUE(history.ok()) << history.status();
  ExpectSameRecords(*history, local);
  absl::StatusOr<TrainingResult> result = jobs->Result(*id);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->test_return, local_result.test_return);
  EXPECT_EQ(result->dist.eta, local_result.dist.eta);
  EXPECT_EQ(result->dist.tau, local_result.dist.tau);
  // Iteration 3 ran again (its first try was abandoned), nothing before it.
  {
    absl::MutexLock lock(&control_.mu);
    std::vector<int64_t> iterations;
    for (const auto& [job, iteration] : control_.log) iterations.push_back(iteration);
    EXPECT_EQ(iterations, (std::vector<int64_t>{0, 1, 2, 3, 3, 4, 5, 6, 7}));
  }
  // A succeeded job is not cancelled: no second resume.
  absl::StatusOr<Job> again = jobs->Resume(*id);
  EXPECT_EQ(again.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(again.status().message(), HasSubstr("succeeded"));
  EXPECT_EQ(jobs->Resume("j-nope-9").status().code(), absl::StatusCode::kNotFound);
}

INSTANTIATE_TEST_SUITE_P(CommitIntervals, ResumeTest, ::testing::Values(20, 0));

TEST_F(JobManagerTest, AResumedJobSurvivesARestartAndAStoredCancelledOneResumesInANewManager) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 2;
  }
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> id = jobs->Submit(LqRequest());
  ASSERT_TRUE(id.ok()) << id.status();
  ASSERT_TRUE(control_.WaitHeld());
  ASSERT_TRUE(jobs->Cancel(*id).ok());
  jobs.reset();
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = -1;
  }
  // Another manager on the same store (a coordinator restart) resumes it.
  jobs = NewManager();
  ASSERT_TRUE(jobs->Recover().ok());
  EXPECT_EQ(jobs->GetJob(*id)->state, JobState::kCancelled);
  ASSERT_TRUE(jobs->Resume(*id).ok());
  WatchToEnd(*jobs, *id);
  absl::StatusOr<std::vector<IterationRecord>> history = jobs->History(*id);
  ASSERT_TRUE(history.ok()) << history.status();
  ExpectSameRecords(*history, LocalRecords(LqRequest()));
}

TEST_F(JobManagerTest, DeleteRemovesOnlyAFinishedJobAndOnlyIt) {
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> done = jobs->Submit(LqRequest());
  ASSERT_TRUE(done.ok()) << done.status();
  WatchToEnd(*jobs, *done);
  absl::StatusOr<std::string> other = jobs->Submit(LqRequest(3));
  ASSERT_TRUE(other.ok()) << other.status();
  WatchToEnd(*jobs, *other);
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 1;
  }
  absl::StatusOr<std::string> running = jobs->Submit(LqRequest());
  ASSERT_TRUE(running.ok()) << running.status();
  ASSERT_TRUE(control_.WaitHeld());

  absl::Status refused = jobs->Delete(*running);
  EXPECT_EQ(refused.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(refused.message(), HasSubstr("cancel it first"));
  ASSERT_TRUE(jobs->Delete(*done).ok());
  EXPECT_EQ(jobs->GetJob(*done).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(jobs->History(*done).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(jobs->HistoryPage(*done, 0, 10, RecordFields::kAll).status().code(),
            absl::StatusCode::kNotFound);
  EXPECT_EQ(jobs->Delete(*done).code(), absl::StatusCode::kNotFound);  // twice

  // A cancelled job can be deleted once it is cancelled.
  ASSERT_TRUE(jobs->Cancel(*running).ok());
  ASSERT_TRUE(jobs->Delete(*running).ok());
  EXPECT_EQ(jobs->GetJob(*running).status().code(), absl::StatusCode::kNotFound);

  // The other job is whole.
  absl::StatusOr<std::vector<IterationRecord>> history = jobs->History(*other);
  ASSERT_TRUE(history.ok()) << history.status();
  ExpectSameRecords(*history, LocalRecords(LqRequest(3)));
  absl::StatusOr<std::vector<JobSummary>> list = jobs->ListJobs();
  ASSERT_TRUE(list.ok()) << list.status();
  ASSERT_EQ(list->size(), 1u);
  EXPECT_EQ((*list)[0].id, *other);
}

// The strongest statement of fork: a fork of a P-iteration job for N more
// iterations is, bit for bit, iterations [P, P + N) of one uninterrupted
// run of P + N iterations (records, final distribution, test return).
TEST_F(JobManagerTest, AForkIsTheContinuationOfItsParentAsOneLongerRun) {
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> parent = jobs->Submit(LqRequest(4));
  ASSERT_TRUE(parent.ok()) << parent.status();
  WatchToEnd(*jobs, *parent);

  absl::StatusOr<Job> fork = jobs->Fork(*parent, 3, "");
  ASSERT_TRUE(fork.ok()) << fork.status();
  EXPECT_NE(fork->id, *parent);
  EXPECT_EQ(fork->forked_from, *parent);
  EXPECT_EQ(fork->first_iteration, 4);
  EXPECT_EQ(fork->iteration, 4);
  EXPECT_EQ(fork->spec.iterations, 7);
  EXPECT_EQ(fork->name, "lq job");  // the parent's
  // It starts from the parent's final distribution and lambda.
  absl::StatusOr<Job> parent_job = jobs->GetJob(*parent);
  ASSERT_TRUE(parent_job.ok()) << parent_job.status();
  EXPECT_EQ(fork->dist.eta, parent_job->dist.eta);
  EXPECT_EQ(fork->dist.tau, parent_job->dist.tau);
  EXPECT_EQ(fork->lambda, parent_job->lambda);

  std::vector<JobEvent> events = WatchToEnd(*jobs, fork->id);
  std::vector<int64_t> watched;
  for (const JobEvent& e : events) {
    if (e.record.has_value()) watched.push_back(e.record->iteration);
  }
  EXPECT_EQ(watched, (std::vector<int64_t>{4, 5, 6}));
  ASSERT_FALSE(events.empty());
  EXPECT_EQ(events.back().state, JobState::kSucceeded);

  TrainingResult long_result;
  const std::vector<IterationRecord> long_run = LocalRecords(LqRequest(7), &long_result);
  absl::StatusOr<std::vector<IterationRecord>> history = jobs->History(fork->id);
  ASSERT_TRUE(history.ok()) << history.status();
  ExpectSameRecords(*history, std::vector<IterationRecord>(long_run.begin() + 4, long_run.end()));
  absl::StatusOr<TrainingResult> result = jobs->Result(fork->id);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->iterations, 7);
  EXPECT_EQ(result->test_return, long_result.test_return);
  EXPECT_EQ(result->dist.eta, long_result.dist.eta);
  EXPECT_EQ(result->dist.tau, long_result.dist.tau);
  // The parent's history is the long run's first part, untouched.
  absl::StatusOr<std::vector<IterationRecord>> parent_history = jobs->History(*parent);
  ASSERT_TRUE(parent_history.ok()) << parent_history.status();
  ExpectSameRecords(*parent_history,
                    std::vector<IterationRecord>(long_run.begin(), long_run.begin() + 4));
  // A page from iteration 0 starts at the fork's first iteration.
  absl::StatusOr<std::vector<IterationRecord>> page =
      jobs->HistoryPage(fork->id, 0, 2, RecordFields::kScalars);
  ASSERT_TRUE(page.ok()) << page.status();
  ASSERT_EQ(page->size(), 2u);
  EXPECT_EQ((*page)[0].iteration, 4);
  EXPECT_EQ((*page)[1].iteration, 5);
  // Watching a finished fork from 0 (from the store) replays its records.
  watched.clear();
  for (const JobEvent& e : WatchToEnd(*jobs, fork->id)) {
    if (e.record.has_value()) watched.push_back(e.record->iteration);
  }
  EXPECT_EQ(watched, (std::vector<int64_t>{4, 5, 6}));
  // A fork of the fork continues again, under its own name.
  absl::StatusOr<Job> second = jobs->Fork(fork->id, 1, "second");
  ASSERT_TRUE(second.ok()) << second.status();
  EXPECT_EQ(second->name, "second");
  WatchToEnd(*jobs, second->id);
  history = jobs->History(second->id);
  ASSERT_TRUE(history.ok()) << history.status();
  ExpectSameRecords(*history, {LocalRecords(LqRequest(8)).back()});
}

TEST_F(JobManagerTest, AForkOfACancelledJobContinuesFromItsLastCommittedIteration) {
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 2;
  }
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> parent = jobs->Submit(LqRequest(10));
  ASSERT_TRUE(parent.ok()) << parent.status();
  ASSERT_TRUE(control_.WaitHeld());
  ASSERT_TRUE(jobs->Cancel(*parent).ok());
  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = -1;
  }
  absl::StatusOr<Job> fork = jobs->Fork(*parent, 3, "f");
  ASSERT_TRUE(fork.ok()) << fork.status();
  EXPECT_EQ(fork->first_iteration, 2);
  EXPECT_EQ(fork->spec.iterations, 5);
  WatchToEnd(*jobs, fork->id);
  const std::vector<IterationRecord> run = LocalRecords(LqRequest(5));
  absl::StatusOr<std::vector<IterationRecord>> history = jobs->History(fork->id);
  ASSERT_TRUE(history.ok()) << history.status();
  ExpectSameRecords(*history, std::vector<IterationRecord>(run.begin() + 2, run.end()));
  EXPECT_EQ(jobs->GetJob(*parent)->state, JobState::kCancelled);  // the parent stays as it was
}

TEST_F(JobManagerTest, ForkRefusesUnfinishedOrEmptyParentsAndBadIterations) {
  std::unique_ptr<JobManager> jobs = NewManager();
  absl::StatusOr<std::string> done = jobs->Submit(LqRequest(2));
  ASSERT_TRUE(done.ok()) << done.status();
  WatchToEnd(*jobs, *done);
  for (int64_t bad : {int64_t{0}, int64_t{-3}}) {
    absl::StatusOr<Job> fork = jobs->Fork(*done, bad, "");
    EXPECT_EQ(fork.status().code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(fork.status().message(), HasSubstr("iterations"));
  }
  absl::StatusOr<Job> too_far = jobs->Fork(*done, kMaxIterations, "");
  EXPECT_EQ(too_far.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(too_far.status().message(), HasSubstr("iterations"));
  EXPECT_EQ(jobs->Fork("j-nope-1", 1, "").status().code(), absl::StatusCode::kNotFound);

  {
    absl::MutexLock lock(&control_.mu);
    control_.hold_iteration = 0;
  }
  absl::StatusOr<std::string> running = jobs->Submit(LqRequest());
  ASSERT_TRUE(running.ok()) << running.status();
  ASSERT_TRUE(control_.WaitHeld());
  absl::StatusOr<Job> unfinished = jobs->Fork(*running, 1, "");
  EXPECT_EQ(unfinished.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(unfinished.status().message(), HasSubstr("only finished jobs"));
  ASSERT_TRUE(jobs->Cancel(*running).ok());  // with no iteration
  absl::StatusOr<Job> empty = jobs->Fork(*running, 1, "");
  EXPECT_EQ(empty.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(empty.status().message(), HasSubstr("no iteration to continue from"));
  absl::StatusOr<std::vector<JobSummary>> list = jobs->ListJobs();
  ASSERT_TRUE(list.ok()) << list.status();
  EXPECT_EQ(list->size(), 2u);  // no fork was stored
}

}  // namespace
}  // namespace rpgpe
