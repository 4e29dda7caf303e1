// What the job manager's tests share (tests/job_manager_test.cc,
// tests/job_manager_store_test.cc): a fake clock, an in-process backend a
// test can hold or fail, the lq request they run, and the records
// `rpgpe local` gives for it.
#ifndef RPGPE_TESTS_SUPPORT_JOB_MANAGER_TESTING_H_
#define RPGPE_TESTS_SUPPORT_JOB_MANAGER_TESTING_H_

#include <gtest/gtest.h>

#include <atomic>
#include <memory>
#include <new>
#include <string>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "common/job_spec.h"
#include "common/rollout_backend.h"
#include "common/trainer.h"
#include "server/clock.h"

namespace rpgpe {

// Wall time moves only when a test says so; monotonic time follows it.
class FakeClock : public Clock {
 public:
  int64_t NowUnixMs() override { return now_.load(); }
  int64_t MonotonicMs() override { return now_.load(); }
  void Set(int64_t ms) { now_ = ms; }

 private:
  std::atomic<int64_t> now_{1'700'000'000'000};
};

// An in-process backend that can hold the training batch of one iteration
// until released (or until its job is stopped: then Cancelled), and can be
// told to fail.
class ControlledBackend : public RolloutBackend {
 public:
  struct Control {
    absl::Mutex mu;
    int64_t hold_iteration ABSL_GUARDED_BY(mu) = -1;  // -1: hold nothing
    bool held ABSL_GUARDED_BY(mu) = false;            // a batch is being held
    bool release ABSL_GUARDED_BY(mu) = false;
    absl::Status failure ABSL_GUARDED_BY(mu);          // returned for every batch when set
    bool throw_bad_alloc ABSL_GUARDED_BY(mu) = false;  // as an allocation that failed
    // Every training batch evaluated, in order: (job id, iteration).
    std::vector<std::pair<std::string, int64_t>> log ABSL_GUARDED_BY(mu);

    // Waits until a batch is held; false after 30 s.
    bool WaitHeld() {
      absl::MutexLock lock(&mu);
      return mu.AwaitWithTimeout(absl::Condition(&held), absl::Seconds(30));
    }
  };

  ControlledBackend(Control* control, const std::atomic<bool>* stop, std::string job_id = "")
      : control_(control), stop_(stop), job_id_(std::move(job_id)), inner_(1) {}

  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) override {
    {
      absl::MutexLock lock(&control_->mu);
      if (!control_->failure.ok()) return control_->failure;
      if (control_->throw_bad_alloc) throw std::bad_alloc();
      if (batch.kind == SampleKind::kTrain) control_->log.emplace_back(job_id_, batch.iteration);
      if (batch.kind == SampleKind::kTrain && batch.iteration == control_->hold_iteration) {
        control_->held = true;
        auto released = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(control_->mu) {
          return control_->release || stop_->load();
        };
        while (!released())
          control_->mu.AwaitWithTimeout(absl::Condition(&released), absl::Milliseconds(10));
        if (!control_->release) return absl::CancelledError("job stopped");
      }
    }
    return inner_.Evaluate(batch);
  }

 private:
  Control* const control_;
  const std::atomic<bool>* const stop_;
  const std::string job_id_;
  InProcessBackend inner_;
};

inline JobRequest LqRequest(int iterations = 6) {
  JobRequest request;
  request.name = "lq job";
  request.env.name = "lq";
  request.method = "r-pgpe-ob";
  request.samples = 6;
  request.iterations = iterations;
  request.seed = 11;
  request.test_episodes = 5;
  return request;
}

// The records `rpgpe local` gives for the same request.
inline std::vector<IterationRecord> LocalRecords(const JobRequest& request,
                                                 TrainingResult* result = nullptr) {
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request);
  EXPECT_TRUE(spec.ok()) << spec.status();
  InProcessBackend backend(1);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(*spec, &backend);
  EXPECT_TRUE(trainer.ok()) << trainer.status();
  TrainerState state = (*trainer)->InitialState();
  std::vector<IterationRecord> records;
  absl::StatusOr<TrainingResult> r =
      (*trainer)->Run(&state, [&](const IterationRecord& record, const TrainerState&) {
        records.push_back(record);
        return absl::OkStatus();
      });
  EXPECT_TRUE(r.ok()) << r.status();
  if (result != nullptr && r.ok()) *result = *r;
  return records;
}

inline void ExpectSameRecords(const std::vector<IterationRecord>& a,
                              const std::vector<IterationRecord>& b) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    SCOPED_TRACE(i);
    EXPECT_EQ(a[i].iteration, b[i].iteration);
    EXPECT_EQ(a[i].before.eta, b[i].before.eta);
    EXPECT_EQ(a[i].before.tau, b[i].before.tau);
    EXPECT_EQ(a[i].after.eta, b[i].after.eta);
    EXPECT_EQ(a[i].after.tau, b[i].after.tau);
    EXPECT_EQ(a[i].returns, b[i].returns);
    EXPECT_EQ(a[i].mean_return, b[i].mean_return);
    EXPECT_EQ(a[i].lambda, b[i].lambda);
    EXPECT_EQ(a[i].baseline, b[i].baseline);
    EXPECT_EQ(a[i].direction, b[i].direction);
    EXPECT_EQ(a[i].test_return, b[i].test_return);
  }
}

}  // namespace rpgpe

#endif  // RPGPE_TESTS_SUPPORT_JOB_MANAGER_TESTING_H_
