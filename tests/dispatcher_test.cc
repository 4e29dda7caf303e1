// Dispatcher: splitting a batch over workers, retrying chunks whose worker
// fails, corrupts its answer or leaves the registry, hedging stragglers,
// failing fast on environment errors, giving up after max_attempts, waiting
// for workers, cancellation, and concurrent Evaluate calls.
//
// The workers are a FakeWorkerClient that evaluates chunks for real with
// RolloutRunner::EvaluateSample on its own threads (one per call), so every
// correct answer must equal InProcessBackend's bit for bit, whatever the
// dispatcher did on the way.
#include "server/dispatcher.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <mutex>
#include <new>
#include <set>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/notification.h"
#include "common/rollout.h"
#include "common/rollout_backend.h"
#include "common/search_distribution.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/batch_evaluation.h"
#include "server/clock.h"
#include "server/worker_client.h"
#include "server/worker_registry.h"

namespace rpgpe {
namespace {

using std::chrono::milliseconds;
using std::chrono::steady_clock;
using ::testing::ElementsAre;
using ::testing::HasSubstr;

// Every wait on another thread is bounded by this; it only matters when a
// test is failing, so it is far beyond what a loaded machine needs.
constexpr milliseconds kGenerousWait{20'000};

// ------------------------------------------------------------ fake workers

enum class Behaviour {
  kOk,                // evaluates the chunk and answers
  kFail,              // Unavailable (the worker is unreachable)
  kStall,             // answers only when cancelled (Cancelled) or at the deadline
  kWrongCount,        // answers one result too few
  kNan,               // answers a NaN return for one sample
  kEnvFailure,        // FailedPrecondition (the environment failed)
  kSlow,              // evaluates, but answers after `delay` (Cancelled if cancelled first)
  kWrongValue,        // evaluates, then changes one return in its last bit (plausible but wrong)
  kAbsurd,            // answers a finite but absurd return (1e308) for every sample
  kLocalSendFailure,  // the coordinator could not send it (a message over its limit)
  kNegativeSteps,     // answers a negative step count for one sample
  kSendOutOfMemory,   // Send throws std::bad_alloc (the chunk's message could not be made)
  kAnswerThenOutOfMemory,  // Send answers inline (a result), then throws std::bad_alloc
};

struct CallRecord {
  std::string address;
  int64_t begin = 0;
  int64_t end = 0;
  bool cancelled = false;  // Cancel() was called
  bool finished = false;   // done has been called
};

class FakeWorkerClient : public WorkerClient {
 public:
  ~FakeWorkerClient() override {
    std::vector<std::thread> threads;
    {
      std::lock_guard<std::mutex> lock(mu_);
      // Unblocks stalled calls if a failing test left any behind.
      for (const auto& call : calls_) call->Cancel();
      threads.swap(threads_);
    }
    for (std::thread& t : threads) t.join();
  }

  void Set(const std::string& address, Behaviour behaviour, milliseconds delay = milliseconds(0)) {
    std::lock_guard<std::mutex> lock(mu_);
    behaviours_[address] = {behaviour, delay};
  }

  std::unique_ptr<PendingChunk> Send(const WorkerEntry& worker, const std::string& /*job_id*/,
                                     const RolloutBatch& batch, int64_t timeout_ms,
                                     ChunkDone done) override {
    const std::string& address = worker.address;
    auto call = std::make_shared<Call>();
    call->address = address;
    call->problem = *batch.problem;  // the batch's pointers are only valid now
    call->dist = *batch.dist;
    call->sampling = batch.sampling;
    call->kind = batch.kind;
    call->iteration = batch.iteration;
    call->begin = batch.begin;
    call->end = batch.end;
    call->deadline = steady_clock::now() + milliseconds(timeout_ms);
    std::unique_lock<std::mutex> lock(mu_);
    auto it = behaviours_.find(address);
    const std::pair<Behaviour, milliseconds> configured =
        it == behaviours_.end() ? std::make_pair(Behaviour::kOk, milliseconds(0)) : it->second;
    const Behaviour behaviour = configured.first;
    const milliseconds delay = configured.second;
    if (behaviour == Behaviour::kSendOutOfMemory) throw std::bad_alloc();
    if (behaviour == Behaviour::kAnswerThenOutOfMemory) {
      lock.unlock();
      done(Answer(*call, Behaviour::kOk, milliseconds(0)));
      throw std::bad_alloc();
    }
    calls_.push_back(call);
    const int load = ++in_flight_[address];
    max_in_flight_[address] = std::max(max_in_flight_[address], load);
    calls_cv_.notify_all();
    threads_.emplace_back([this, call, behaviour, delay, done = std::move(done)] {
      absl::StatusOr<std::vector<RolloutResult>> answer = Answer(*call, behaviour, delay);
      {
        std::lock_guard<std::mutex> lock(mu_);
        --in_flight_[call->address];
        std::lock_guard<std::mutex> call_lock(call->mu);
        call->finished = true;
      }
      done(std::move(answer));
    });
    return std::make_unique<Pending>(call);
  }

  std::vector<CallRecord> Calls() const {
    std::lock_guard<std::mutex> lock(mu_);
    std::vector<CallRecord> records;
    for (const auto& call : calls_) {
      std::lock_guard<std::mutex> call_lock(call->mu);
      records.push_back({call->address, call->begin, call->end, call->cancelled, call->finished});
    }
    return records;
  }

  std::vector<CallRecord> CallsTo(const std::string& address) const {
    std::vector<CallRecord> records;
    for (const CallRecord& r : Calls()) {
      if (r.address == address) records.push_back(r);
    }
    return records;
  }

  // Waits until `address` has received a call; false after kGenerousWait.
  bool WaitForCallTo(const std::string& address) const {
    std::unique_lock<std::mutex> lock(mu_);
    return calls_cv_.wait_for(lock, kGenerousWait, [&] {
      return std::any_of(calls_.begin(), calls_.end(),
                         [&](const auto& call) { return call->address == address; });
    });
  }

  // The most calls that were ever in flight at once on `address`.
  int MaxInFlight(const std::string& address) const {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = max_in_flight_.find(address);
    return it == max_in_flight_.end() ? 0 : it->second;
  }

 private:
  struct Call {
    std::string address;
    RolloutProblem problem;
    SearchDistribution dist;
    Sampling sampling = Sampling::kIid;
    SampleKind kind = SampleKind::kTrain;
    int64_t iteration = 0, begin = 0, end = 0;
    steady_clock::time_point deadline;

    std::mutex mu;
    std::condition_variable cv;
    bool cancelled = false;  // GUARDED_BY(mu)
    bool finished = false;   // GUARDED_BY(mu)

    void Cancel() {
      std::lock_guard<std::mutex> lock(mu);
      cancelled = true;
      cv.notify_all();
    }
    // Waits until cancelled or `until`; true when cancelled.
    bool WaitForCancel(steady_clock::time_point until) {
      std::unique_lock<std::mutex> lock(mu);
      return cv.wait_until(lock, until, [&] { return cancelled; });
    }
  };

  class Pending : public PendingChunk {
   public:
    explicit Pending(std::shared_ptr<Call> call) : call_(std::move(call)) {}
    void Cancel() override { call_->Cancel(); }

   private:
    std::shared_ptr<Call> call_;
  };

  static absl::StatusOr<std::vector<RolloutResult>> Evaluate(const Call& call) {
    absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(call.problem);
    if (!runner.ok()) return runner.status();
    std::vector<RolloutResult> results;
    for (int64_t i = call.begin; i < call.end; ++i) {
      absl::StatusOr<RolloutResult> r =
          (*runner)->EvaluateSample(call.dist, call.sampling, call.kind, call.iteration, i);
      if (!r.ok()) return r.status();
      results.push_back(*r);
    }
    return results;
  }

  static absl::StatusOr<std::vector<RolloutResult>> Answer(Call& call, Behaviour behaviour,
                                                           milliseconds delay) {
    switch (behaviour) {
      case Behaviour::kOk:
        return Evaluate(call);
      case Behaviour::kFail:
        return absl::UnavailableError("failed to connect to all addresses");
      case Behaviour::kStall:
        if (call.WaitForCancel(call.deadline)) return absl::CancelledError("Cancelled");
        return absl::DeadlineExceededError("Deadline Exceeded");
      case Behaviour::kWrongCount: {
        absl::StatusOr<std::vector<RolloutResult>> r = Evaluate(call);
        if (r.ok() && !r->empty()) r->pop_back();
        return r;
      }
      case Behaviour::kNan: {
        absl::StatusOr<std::vector<RolloutResult>> r = Evaluate(call);
        if (r.ok() && !r->empty()) (*r)[r->size() / 2].ret = std::nan("");
        return r;
      }
      case Behaviour::kEnvFailure:
        return EnvFailure();
      case Behaviour::kSlow:
        if (call.WaitForCancel(steady_clock::now() + delay)) {
          return absl::CancelledError("Cancelled");
        }
        return Evaluate(call);
      case Behaviour::kWrongValue: {
        absl::StatusOr<std::vector<RolloutResult>> r = Evaluate(call);
        if (r.ok() && !r->empty()) {
          double& x = (*r)[r->size() / 2].ret;
          x = std::nextafter(x, std::numeric_limits<double>::infinity());
        }
        return r;
      }
      case Behaviour::kAbsurd: {
        absl::StatusOr<std::vector<RolloutResult>> r = Evaluate(call);
        if (r.ok()) {
          for (RolloutResult& x : *r) x.ret = 1e308;
        }
        return r;
      }
      case Behaviour::kNegativeSteps: {
        absl::StatusOr<std::vector<RolloutResult>> r = Evaluate(call);
        if (r.ok() && !r->empty()) (*r)[0].steps = -3;
        return r;
      }
      case Behaviour::kLocalSendFailure:
        return CoordinatorFailure(
            absl::ResourceExhaustedError("chunk message of 70 MiB is over the 64 MiB limit"));
      case Behaviour::kSendOutOfMemory:
      case Behaviour::kAnswerThenOutOfMemory:
        break;  // Send throws before any call runs (above)
    }
    return absl::InternalError("unknown behaviour");
  }

 public:
  static absl::Status EnvFailure() {
    return absl::FailedPreconditionError("mountain-car: non-finite reward at step 3");
  }

 private:
  mutable std::mutex mu_;
  mutable std::condition_variable calls_cv_;
  std::map<std::string, std::pair<Behaviour, milliseconds>> behaviours_;  // GUARDED_BY(mu_)
  std::vector<std::shared_ptr<Call>> calls_;                              // GUARDED_BY(mu_)
  std::map<std::string, int> in_flight_;                                  // GUARDED_BY(mu_)
  std::map<std::string, int> max_in_flight_;                              // GUARDED_BY(mu_)
  std::vector<std::thread> threads_;                                      // GUARDED_BY(mu_)
};

// ------------------------------------------------------------ helpers

// Sets *flag after `timeout` unless destroyed first, so that a dispatcher
// that never finishes makes its test fail instead of hang.
class Watchdog {
 public:
  explicit Watchdog(milliseconds timeout = kGenerousWait)
      : thread_([this, timeout] {
          std::unique_lock<std::mutex> lock(mu_);
          if (!cv_.wait_for(lock, timeout, [&] { return stop_; })) {
            fired_ = true;
            flag_ = true;
          }
        }) {}
  ~Watchdog() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
      cv_.notify_all();
    }
    thread_.join();
    EXPECT_FALSE(fired_) << "the watchdog cancelled an Evaluate that did not finish";
  }
  const std::atomic<bool>* flag() const { return &flag_; }

 private:
  std::atomic<bool> flag_{false};
  std::mutex mu_;
  std::condition_variable cv_;
  bool stop_ = false;   // GUARDED_BY(mu_)
  bool fired_ = false;  // GUARDED_BY(mu_)
  std::thread thread_;
};

// Records on_waiting calls and lets a test wait for them.
class WaitingLog {
 public:
  std::function<void(bool)> Callback() {
    return [this](bool waiting) {
      std::lock_guard<std::mutex> lock(mu_);
      events_.push_back(waiting);
      cv_.notify_all();
    };
  }
  bool WaitForWaiting() {
    std::unique_lock<std::mutex> lock(mu_);
    return cv_.wait_for(lock, kGenerousWait, [&] { return !events_.empty() && events_.back(); });
  }
  std::vector<bool> events() const {
    std::lock_guard<std::mutex> lock(mu_);
    return events_;
  }

 private:
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::vector<bool> events_;  // GUARDED_BY(mu_)
};

// The paper's illustrative task: noisy transitions and a continuous reward,
// so every sample has its own return (a misplaced result would show).
// (Mountain car would not do: its return is a function of the step count.)
RolloutProblem NoisyProblem() {
  RolloutProblem problem;
  problem.env = {"lq", {}};
  problem.horizon = 20;
  problem.discount = 0.95;
  problem.seed = 21;
  return problem;
}

SearchDistribution NoisyDistribution(const RolloutProblem& problem) {
  absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
  EXPECT_TRUE(runner.ok()) << runner.status();
  const int d = runner.ok() ? (*runner)->num_params() : 1;
  SearchDistribution dist;
  dist.eta = Eigen::VectorXd::LinSpaced(d, -1.0, 2.0);
  dist.tau = Eigen::VectorXd::Constant(d, 3.0);
  return dist;
}

using Flat = std::vector<std::pair<double, int32_t>>;

Flat Flatten(const std::vector<RolloutResult>& results) {
  Flat flat;
  for (const RolloutResult& r : results) flat.emplace_back(r.ret, r.steps);
  return flat;
}

// Quarantine after one failure, so a test sees it at once.
WorkerRegistryOptions RegistryOptions() {
  WorkerRegistryOptions o;
  o.heartbeat_timeout_ms = 60'000;
  o.quarantine_after = 1;
  return o;
}

class DispatcherTest : public ::testing::Test {
 protected:
  static constexpr int kSamples = 37;

  DispatcherTest() : problem_(NoisyProblem()), dist_(NoisyDistribution(problem_)) {}

  ~DispatcherTest() override { registry_.SetChangeListener(nullptr); }

  void MakeDispatcher(DispatcherOptions options) {
    options_ = options;
    dispatcher_ = std::make_unique<Dispatcher>(&registry_, &client_, SystemClock::Get(), options);
    registry_.SetChangeListener([this] { dispatcher_->NotifyChange(); });
  }

  // Default options, except: no hedging unless a test asks, and a short
  // poll so waits end promptly.
  static DispatcherOptions Options() {
    DispatcherOptions options;
    options.hedge = false;
    options.poll_ms = 10;
    options.min_chunk_ms = 0;  // fixed chunking; AdaptiveBatching tests turn it on
    options.lone_failure_wait_ms = 200;
    return options;
  }

  std::string AddWorker(const std::string& address, Behaviour behaviour,
                        milliseconds delay = milliseconds(0)) {
    client_.Set(address, behaviour, delay);
    return registry_.Add(WorkerHello{address, 1, "test", {}}, address, address, nullptr);
  }

  RolloutBatch Batch(int64_t iteration = 3, int64_t begin = 0, int64_t end = kSamples,
                     SampleKind kind = SampleKind::kTrain) const {
    RolloutBatch batch;
    batch.problem = &problem_;
    batch.dist = &dist_;
    batch.sampling = Sampling::kIid;
    batch.kind = kind;
    batch.iteration = iteration;
    batch.begin = begin;
    batch.end = end;
    return batch;
  }

  static Flat Expected(const RolloutBatch& batch) {
    InProcessBackend local(2);
    absl::StatusOr<std::vector<RolloutResult>> results = local.Evaluate(batch);
    EXPECT_TRUE(results.ok()) << results.status();
    return results.ok() ? Flatten(*results) : Flat();
  }

  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch,
                                                      const std::atomic<bool>* cancelled,
                                                      std::function<void(bool)> on_waiting = {}) {
    return dispatcher_->Evaluate(batch, "job-1", cancelled, on_waiting);
  }

  // Evaluate under a watchdog.
  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) {
    Watchdog watchdog;
    return Evaluate(batch, watchdog.flag());
  }

  // Every call the dispatcher started has finished (Evaluate returns only
  // then).
  void ExpectAllCallsFinished() const {
    for (const CallRecord& r : client_.Calls()) {
      EXPECT_TRUE(r.finished) << "call to " << r.address << " for [" << r.begin << ", " << r.end
                              << ") still running";
    }
  }

  // Each range sent to `from` was sent to `to` as well.
  void ExpectResentTo(const std::string& from, const std::string& to) const {
    std::set<std::pair<int64_t, int64_t>> resent;
    for (const CallRecord& r : client_.CallsTo(to)) resent.insert({r.begin, r.end});
    for (const CallRecord& r : client_.CallsTo(from)) {
      EXPECT_TRUE(resent.count({r.begin, r.end}))
          << "[" << r.begin << ", " << r.end << ") of " << from << " was not re-sent to " << to;
    }
  }

  const RolloutProblem problem_;
  const SearchDistribution dist_;
  FakeWorkerClient client_;
  WorkerRegistry registry_{SystemClock::Get(), RegistryOptions()};
  DispatcherOptions options_;
  std::unique_ptr<Dispatcher> dispatcher_;
};

// ------------------------------------------------------------ tests

TEST_F(DispatcherTest, ReferenceResultsDifferFromSampleToSample) {
  // Guards the other tests: a dispatcher that put results in the wrong
  // place would go unnoticed if every sample had the same result.
  const Flat expected = Expected(Batch());
  ASSERT_EQ(expected.size(), static_cast<size_t>(kSamples));
  std::set<std::pair<double, int32_t>> distinct(expected.begin(), expected.end());
  EXPECT_GE(distinct.size(), 10u);
}

class DispatcherWorkers : public DispatcherTest, public ::testing::WithParamInterface<int> {};

TEST_P(DispatcherWorkers, ResultsEqualInProcessBackendWithEachIndexEvaluatedOnce) {
  const int workers = GetParam();
  MakeDispatcher(Options());
  std::vector<std::string> addresses;
  for (int i = 0; i < workers; ++i) {
    addresses.push_back("10.0.0." + std::to_string(i + 1) + ":7000");
    AddWorker(addresses.back(), Behaviour::kOk);
  }
  const RolloutBatch batch = Batch();

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(batch);

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
  // The calls partition [0, 37): every index was sent exactly once.
  std::vector<CallRecord> calls = client_.Calls();
  std::sort(calls.begin(), calls.end(),
            [](const CallRecord& a, const CallRecord& b) { return a.begin < b.begin; });
  int64_t next = 0;
  for (const CallRecord& call : calls) {
    EXPECT_EQ(call.begin, next);
    EXPECT_GT(call.end, call.begin);
    next = call.end;
  }
  EXPECT_EQ(next, kSamples);
  // Every worker got a share.
  for (const std::string& address : addresses) {
    EXPECT_FALSE(client_.CallsTo(address).empty()) << address << " got no chunk";
    EXPECT_LE(client_.MaxInFlight(address), options_.max_in_flight_per_worker);
  }
  ExpectAllCallsFinished();
  EXPECT_EQ(dispatcher_->stats().attempts, static_cast<int64_t>(calls.size()));
  EXPECT_EQ(dispatcher_->stats().retries, 0);
}

INSTANTIATE_TEST_SUITE_P(Counts, DispatcherWorkers, ::testing::Values(1, 2, 5));

TEST_F(DispatcherTest, BatchNotStartingAtZeroIsPlacedByIndex) {
  MakeDispatcher(Options());
  AddWorker("10.0.0.1:7000", Behaviour::kOk);
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const RolloutBatch batch = Batch(/*iteration=*/8, /*begin=*/100, /*end=*/123, SampleKind::kTest);

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(batch);

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
}

TEST_F(DispatcherTest, SuccessfulBatchesAreCreditedToTheirWorker) {
  MakeDispatcher(Options());
  const std::string id = AddWorker("10.0.0.1:7000", Behaviour::kOk);

  ASSERT_TRUE(Evaluate(Batch()).ok());

  const WorkerEntry entry = *registry_.Get(id);
  EXPECT_EQ(entry.chunks_done, static_cast<int64_t>(client_.Calls().size()));
  EXPECT_EQ(entry.rollouts_done, kSamples);
  EXPECT_EQ(entry.chunks_failed, 0);
}

TEST_F(DispatcherTest, EmptyBatchNeedsNoWorker) {
  MakeDispatcher(Options());

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(Batch(3, 5, 5));

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_TRUE(results->empty());
  EXPECT_TRUE(client_.Calls().empty());
}

TEST_F(DispatcherTest, InvertedRangeIsInvalidArgument) {
  MakeDispatcher(Options());
  AddWorker("10.0.0.1:7000", Behaviour::kOk);

  EXPECT_EQ(Evaluate(Batch(3, 5, 4)).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(DispatcherTest, ChunksOfAWorkerWhoseSessionEndsAreResentElsewhereWithoutBlame) {
  MakeDispatcher(Options());
  const std::string bad = AddWorker("10.0.0.1:7000", Behaviour::kFail);
  const std::string good = AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const RolloutBatch batch = Batch();

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(batch);

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
  ASSERT_FALSE(client_.CallsTo("10.0.0.1:7000").empty()) << "the failing worker got no chunk";
  ExpectResentTo("10.0.0.1:7000", "10.0.0.2:7000");
  // Unavailable is how a session that ended looks: the worker left, it did
  // nothing wrong (the hub removes it from the registry).
  EXPECT_FALSE(registry_.IsQuarantined(bad));
  EXPECT_EQ(dispatcher_->stats().blamed, 0);
  EXPECT_TRUE(registry_.Contains(good));
  EXPECT_GE(dispatcher_->stats().retries, 1);
  ExpectAllCallsFinished();
}

class CorruptWorker : public DispatcherTest, public ::testing::WithParamInterface<Behaviour> {};

TEST_P(CorruptWorker, ItsAnswersAreRejectedRetriedElsewhereAndTheWorkerIsQuarantined) {
  MakeDispatcher(Options());
  const std::string bad = AddWorker("10.0.0.1:7000", GetParam());
  const std::string good = AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const RolloutBatch batch = Batch();

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(batch);

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
  ASSERT_FALSE(client_.CallsTo("10.0.0.1:7000").empty()) << "the corrupt worker got no chunk";
  ExpectResentTo("10.0.0.1:7000", "10.0.0.2:7000");
  EXPECT_TRUE(registry_.IsQuarantined(bad));  // after its first fault (quarantine_after 1)
  EXPECT_FALSE(registry_.IsQuarantined(good));
  EXPECT_GE(dispatcher_->stats().blamed, 1);
  EXPECT_GE(dispatcher_->stats().retries, 1);
  ExpectAllCallsFinished();
}

INSTANTIATE_TEST_SUITE_P(Corruptions, CorruptWorker,
                         ::testing::Values(Behaviour::kWrongCount, Behaviour::kNan,
                                           Behaviour::kNegativeSteps),
                         [](const ::testing::TestParamInfo<Behaviour>& info) {
                           switch (info.param) {
                             case Behaviour::kWrongCount:
                               return "OneResultTooFew";
                             case Behaviour::kNan:
                               return "NanReturn";
                             default:
                               return "NegativeStepCount";
                           }
                         });

TEST_F(DispatcherTest, ChunkOfAWorkerThatLeavesTheRegistryMidCallIsResent) {
  MakeDispatcher(Options());
  const std::string stalled = AddWorker("10.0.0.1:7000", Behaviour::kStall);
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const RolloutBatch batch = Batch();
  // Heartbeat expiry, as the coordinator's expiry thread would do it, once
  // the stalled worker holds a chunk.
  std::thread expiry([&] {
    ASSERT_TRUE(client_.WaitForCallTo("10.0.0.1:7000"));
    registry_.Remove(stalled, "no heartbeat");
  });

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(batch);
  expiry.join();

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
  const std::vector<CallRecord> stalled_calls = client_.CallsTo("10.0.0.1:7000");
  ASSERT_FALSE(stalled_calls.empty());
  for (const CallRecord& r : stalled_calls) EXPECT_TRUE(r.cancelled);
  ExpectResentTo("10.0.0.1:7000", "10.0.0.2:7000");
  // Leaving is not a failed attempt.
  EXPECT_EQ(dispatcher_->stats().retries, 0);
  ExpectAllCallsFinished();
}

TEST_F(DispatcherTest, ChunkOfAWorkerThatMissesTheDeadlineIsRetriedElsewhere) {
  DispatcherOptions options = Options();
  options.deadline_slack_ms = 200;  // no rollout budget in these batches: the deadline
  MakeDispatcher(options);
  const std::string stalled = AddWorker("10.0.0.1:7000", Behaviour::kStall);
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const RolloutBatch batch = Batch();

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(batch);

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
  ASSERT_FALSE(client_.CallsTo("10.0.0.1:7000").empty());
  ExpectResentTo("10.0.0.1:7000", "10.0.0.2:7000");
  EXPECT_TRUE(registry_.IsQuarantined(stalled));  // missing the deadline is its fault
  ExpectAllCallsFinished();
}

TEST_F(DispatcherTest, StragglerIsHedgedAndTheFirstAnswerWins) {
  constexpr milliseconds kSlow{10'000};
  DispatcherOptions options = Options();
  options.hedge = true;
  options.min_hedge_ms = 50;
  options.outruns_per_blame = 1;  // every outrun is blamed
  MakeDispatcher(options);
  const std::string slow = AddWorker("10.0.0.1:7000", Behaviour::kSlow, kSlow);
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const RolloutBatch batch = Batch();

  const auto start = steady_clock::now();
  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(batch);
  const auto elapsed = steady_clock::now() - start;

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
  // Without hedging it would take kSlow; half of that is a generous bound.
  EXPECT_LT(elapsed, kSlow / 2);
  EXPECT_GE(dispatcher_->stats().hedges, 1);
  const std::vector<CallRecord> slow_calls = client_.CallsTo("10.0.0.1:7000");
  ASSERT_FALSE(slow_calls.empty());
  for (const CallRecord& r : slow_calls) EXPECT_TRUE(r.cancelled) << "the losing call runs on";
  ExpectResentTo("10.0.0.1:7000", "10.0.0.2:7000");
  // Outrun by its hedge while still silent, the slow worker is blamed, once
  // per chunk of it a hedge answered (one or both of its chunks, as the
  // timing goes; docs/reliability.md section 2: a worker that never answers
  // is quarantined after K such chunks; any answer of its resets the count).
  ASSERT_TRUE(registry_.Contains(slow));
  EXPECT_GE(registry_.Get(slow)->chunks_failed, 1);
  EXPECT_EQ(dispatcher_->stats().retries, 0);
  ExpectAllCallsFinished();
}

TEST_F(DispatcherTest, NoHedgingWhenDisabled) {
  constexpr milliseconds kSlow{300};
  DispatcherOptions options = Options();
  options.min_hedge_ms = 10;
  MakeDispatcher(options);  // hedge = false
  AddWorker("10.0.0.1:7000", Behaviour::kSlow, kSlow);
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const RolloutBatch batch = Batch();

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(batch);

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
  EXPECT_EQ(dispatcher_->stats().hedges, 0);
  for (const CallRecord& r : client_.CallsTo("10.0.0.1:7000")) EXPECT_FALSE(r.cancelled);
}

TEST_F(DispatcherTest, EnvironmentFailureOnTheOnlyWorkerFailsTheBatchWithoutBlame) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 1;
  MakeDispatcher(options);
  const std::string id = AddWorker("10.0.0.1:7000", Behaviour::kEnvFailure);

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(Batch());

  EXPECT_EQ(results.status().code(), FakeWorkerClient::EnvFailure().code());
  EXPECT_THAT(results.status().message(), HasSubstr(FakeWorkerClient::EnvFailure().message()));
  EXPECT_THAT(results.status().message(), HasSubstr("every available worker"));
  EXPECT_THAT(results.status().message(), HasSubstr("no other worker came within 200 ms"));
  EXPECT_EQ(client_.Calls().size(), 1u);
  EXPECT_EQ(dispatcher_->stats().retries, 0);
  // Not the worker's fault: it stays, unblamed.
  EXPECT_TRUE(registry_.Contains(id));
  EXPECT_FALSE(registry_.IsQuarantined(id));
  EXPECT_EQ(dispatcher_->stats().blamed, 0);
}

TEST_F(DispatcherTest, EnvironmentFailureReproducedOnASecondWorkerFailsTheBatch) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 1;
  MakeDispatcher(options);
  const std::string a = AddWorker("10.0.0.1:7000", Behaviour::kEnvFailure);
  const std::string b = AddWorker("10.0.0.2:7000", Behaviour::kEnvFailure);

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(Batch(3, 0, 2));

  // Two chunks, one per worker: each fails on one worker and is tried on the
  // other, which reproduces the error. The environment is at fault, not the
  // workers: the batch fails and neither is blamed.
  ASSERT_FALSE(results.ok());
  EXPECT_EQ(results.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(results.status().message(), HasSubstr("reproduced on workers"));
  EXPECT_FALSE(registry_.IsQuarantined(a));
  EXPECT_FALSE(registry_.IsQuarantined(b));
  EXPECT_EQ(dispatcher_->stats().blamed, 0);
}

TEST_F(DispatcherTest, ACoordinatorSideFailureFailsTheBatchAndBlamesNoWorker) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 1;
  MakeDispatcher(options);
  const std::string a = AddWorker("10.0.0.1:7000", Behaviour::kLocalSendFailure);
  const std::string b = AddWorker("10.0.0.2:7000", Behaviour::kLocalSendFailure);

  for (int round = 0; round < 5; ++round) {  // more than any quarantine threshold
    absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(Batch());
    EXPECT_EQ(results.status().code(), absl::StatusCode::kResourceExhausted);
    EXPECT_THAT(results.status().message(), HasSubstr("over the 64 MiB limit"));
  }
  // Not the workers' doing: both stay, unblamed and available.
  EXPECT_EQ(dispatcher_->stats().blamed, 0);
  for (const std::string& id : {a, b}) {
    EXPECT_TRUE(registry_.Contains(id));
    EXPECT_FALSE(registry_.IsQuarantined(id));
  }
}

TEST_F(DispatcherTest, AnErrorOnOneWorkerAndALostSessionOnTheOtherDoNotFailTheBatch) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 1;
  MakeDispatcher(options);
  AddWorker("10.0.0.1:7000", Behaviour::kEnvFailure);
  AddWorker("10.0.0.2:7000", Behaviour::kFail);  // its session breaks, then it is back
  std::thread recover([&] {
    ASSERT_TRUE(client_.WaitForCallTo("10.0.0.2:7000"));
    client_.Set("10.0.0.2:7000", Behaviour::kOk);
  });

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(Batch());
  recover.join();

  // One worker's error and the other's lost session are no reproduction:
  // the chunk waits for a worker that can answer it (chaos found this).
  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(Batch()));
}

TEST_F(DispatcherTest, AWorkerReportingAnErrorOthersDoNotGetIsBlamedAndTheJobGoesOn) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 1;
  MakeDispatcher(options);
  const std::string bad = AddWorker("10.0.0.1:7000", Behaviour::kEnvFailure);
  const std::string good = AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const RolloutBatch batch = Batch();

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(batch);

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
  EXPECT_TRUE(registry_.IsQuarantined(bad));
  EXPECT_FALSE(registry_.IsQuarantined(good));
  EXPECT_GE(dispatcher_->stats().blamed, 1);
}

TEST_F(DispatcherTest, EnvironmentFailureCancelsTheOtherCallsInFlight) {
  MakeDispatcher(Options());
  AddWorker("10.0.0.1:7000", Behaviour::kEnvFailure);
  AddWorker("10.0.0.2:7000", Behaviour::kEnvFailure);
  AddWorker("10.0.0.3:7000", Behaviour::kStall);

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(Batch());

  EXPECT_EQ(results.status().code(), FakeWorkerClient::EnvFailure().code());
  EXPECT_THAT(results.status().message(), HasSubstr("reproduced"));
  const std::vector<CallRecord> stalled = client_.CallsTo("10.0.0.3:7000");
  ASSERT_FALSE(stalled.empty());
  for (const CallRecord& r : stalled) EXPECT_TRUE(r.cancelled);
  ExpectAllCallsFinished();
}

TEST_F(DispatcherTest, GivesUpWithUnavailableAfterMaxAttempts) {
  DispatcherOptions options = Options();
  options.max_attempts = 3;
  options.chunks_per_worker = 1;  // one chunk: every call is an attempt of it
  MakeDispatcher(options);
  const std::string address = "10.0.0.1:7000";
  client_.Set(address, Behaviour::kFail);
  // The only worker: every attempt goes to it (a worker whose session ends
  // is not blamed, so it is never quarantined).
  AddWorker(address, Behaviour::kFail);

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(Batch());

  EXPECT_EQ(results.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(results.status().message(), HasSubstr("3 attempts"));
  EXPECT_THAT(results.status().message(), HasSubstr(address));
  EXPECT_EQ(client_.CallsTo(address).size(), 3u);
  ExpectAllCallsFinished();
}

TEST_F(DispatcherTest, WaitsForAWorkerAndSaysSo) {
  MakeDispatcher(Options());
  WaitingLog waiting;
  Watchdog watchdog;
  const RolloutBatch batch = Batch();
  absl::StatusOr<std::vector<RolloutResult>> results;
  std::thread evaluate([&] { results = Evaluate(batch, watchdog.flag(), waiting.Callback()); });

  ASSERT_TRUE(waiting.WaitForWaiting());
  EXPECT_TRUE(client_.Calls().empty());
  AddWorker("10.0.0.1:7000", Behaviour::kOk);
  evaluate.join();

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
  EXPECT_THAT(waiting.events(), ElementsAre(true, false));
}

TEST_F(DispatcherTest, WorkersAreNotWaitedForWhenPresent) {
  MakeDispatcher(Options());
  AddWorker("10.0.0.1:7000", Behaviour::kOk);
  WaitingLog waiting;
  Watchdog watchdog;

  ASSERT_TRUE(Evaluate(Batch(), watchdog.flag(), waiting.Callback()).ok());

  EXPECT_THAT(waiting.events(), ::testing::Each(false));
}

TEST_F(DispatcherTest, CancellationWhileWaitingForWorkersReturnsCancelledPromptly) {
  MakeDispatcher(Options());
  WaitingLog waiting;
  std::atomic<bool> cancelled{false};
  absl::StatusOr<std::vector<RolloutResult>> results;
  steady_clock::time_point returned;
  std::thread evaluate([&] {
    results = Evaluate(Batch(), &cancelled, waiting.Callback());
    returned = steady_clock::now();
  });
  ASSERT_TRUE(waiting.WaitForWaiting());

  const auto cancelled_at = steady_clock::now();
  cancelled = true;
  evaluate.join();

  EXPECT_EQ(results.status().code(), absl::StatusCode::kCancelled);
  EXPECT_LT(returned - cancelled_at, milliseconds(5'000));  // poll_ms is 10
  EXPECT_THAT(waiting.events(), ElementsAre(true, false));
}

TEST_F(DispatcherTest, CancellationCancelsCallsInFlight) {
  MakeDispatcher(Options());
  AddWorker("10.0.0.1:7000", Behaviour::kStall);
  std::atomic<bool> cancelled{false};
  absl::StatusOr<std::vector<RolloutResult>> results;
  std::thread evaluate([&] { results = Evaluate(Batch(), &cancelled); });
  ASSERT_TRUE(client_.WaitForCallTo("10.0.0.1:7000"));

  cancelled = true;
  evaluate.join();

  EXPECT_EQ(results.status().code(), absl::StatusCode::kCancelled);
  for (const CallRecord& r : client_.Calls()) EXPECT_TRUE(r.cancelled);
  ExpectAllCallsFinished();
}

TEST_F(DispatcherTest, ConcurrentEvaluatesShareTheWorkersAndAllGetTheirResults) {
  DispatcherOptions options = Options();
  options.hedge = true;  // as in production
  MakeDispatcher(options);
  const std::vector<std::string> addresses = {"10.0.0.1:7000", "10.0.0.2:7000", "10.0.0.3:7000"};
  for (const std::string& a : addresses) AddWorker(a, Behaviour::kOk);
  constexpr int kJobs = 8;
  std::vector<absl::StatusOr<std::vector<RolloutResult>>> results(kJobs);
  Watchdog watchdog;
  std::vector<std::thread> jobs;
  for (int j = 0; j < kJobs; ++j) {
    jobs.emplace_back([&, j] {
      results[j] = dispatcher_->Evaluate(Batch(/*iteration=*/j), "job-" + std::to_string(j),
                                         watchdog.flag(), {});
    });
  }
  for (std::thread& t : jobs) t.join();

  for (int j = 0; j < kJobs; ++j) {
    SCOPED_TRACE("job " + std::to_string(j));
    ASSERT_TRUE(results[j].ok()) << results[j].status();
    EXPECT_EQ(Flatten(*results[j]), Expected(Batch(j)));
  }
  for (const std::string& a : addresses) {
    EXPECT_LE(client_.MaxInFlight(a), options.max_in_flight_per_worker) << a;
  }
  ExpectAllCallsFinished();
}

// EvaluateAsync holds no thread: one thread starts a dozen evaluations on
// workers that stall, none completes until the ticker sees them cancelled,
// and then each completes exactly once, with every attempt finished.
TEST_F(DispatcherTest, EvaluateAsyncHoldsNoThreadAndTheTickerEndsWhatIsCancelled) {
  DispatcherOptions options = Options();
  options.deadline_slack_ms = 600'000;  // the stalls end only by cancellation
  MakeDispatcher(options);
  AddWorker("10.0.0.1:7000", Behaviour::kStall);
  AddWorker("10.0.0.2:7000", Behaviour::kStall);
  constexpr int kEvaluations = 12;
  std::atomic<bool> cancelled{false};
  absl::Mutex mu;
  std::vector<int> completions(kEvaluations, 0);
  std::vector<absl::Status> outcomes(kEvaluations);
  for (int e = 0; e < kEvaluations; ++e) {
    dispatcher_->EvaluateAsync(Batch(/*iteration=*/e), "job-" + std::to_string(e), &cancelled, {},
                               {}, [&, e](absl::StatusOr<std::vector<RolloutResult>> result) {
                                 absl::MutexLock lock(&mu);
                                 ++completions[e];
                                 outcomes[e] = result.status();
                               });
  }
  {
    absl::MutexLock lock(&mu);
    EXPECT_EQ(std::count(completions.begin(), completions.end(), 0), kEvaluations)
        << "an evaluation on stalled workers completed";
  }
  cancelled = true;  // nothing but the ticker looks at it now
  {
    absl::MutexLock lock(&mu);
    auto all_done = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
      return std::count(completions.begin(), completions.end(), 0) == 0;
    };
    ASSERT_TRUE(mu.AwaitWithTimeout(absl::Condition(&all_done), absl::Milliseconds(20'000)));
  }
  std::this_thread::sleep_for(milliseconds(3 * options.poll_ms));  // no second completion
  absl::MutexLock lock(&mu);
  for (int e = 0; e < kEvaluations; ++e) {
    EXPECT_EQ(completions[e], 1) << e;
    EXPECT_TRUE(absl::IsCancelled(outcomes[e])) << e << ": " << outcomes[e];
  }
  ExpectAllCallsFinished();
}

TEST_F(DispatcherTest, EvaluateAsyncFromOneThreadGivesEveryBatchItsResultsOnce) {
  DispatcherOptions options = Options();
  options.hedge = true;  // as in production
  MakeDispatcher(options);
  for (const char* a : {"10.0.0.1:7000", "10.0.0.2:7000", "10.0.0.3:7000"}) {
    AddWorker(a, Behaviour::kOk);
  }
  constexpr int kEvaluations = 12;
  Watchdog watchdog;
  absl::Mutex mu;
  std::vector<std::vector<absl::StatusOr<std::vector<RolloutResult>>>> results(kEvaluations);
  for (int e = 0; e < kEvaluations; ++e) {
    dispatcher_->EvaluateAsync(Batch(/*iteration=*/e), "job-" + std::to_string(e), watchdog.flag(),
                               {}, {}, [&, e](absl::StatusOr<std::vector<RolloutResult>> result) {
                                 absl::MutexLock lock(&mu);
                                 results[e].push_back(std::move(result));
                               });
  }
  {
    absl::MutexLock lock(&mu);
    auto all_done = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
      return std::all_of(results.begin(), results.end(), [](const auto& r) { return !r.empty(); });
    };
    ASSERT_TRUE(mu.AwaitWithTimeout(absl::Condition(&all_done), absl::Milliseconds(20'000)));
  }
  absl::MutexLock lock(&mu);
  for (int e = 0; e < kEvaluations; ++e) {
    SCOPED_TRACE(e);
    ASSERT_EQ(results[e].size(), 1u);
    ASSERT_TRUE(results[e][0].ok()) << results[e][0].status();
    EXPECT_EQ(Flatten(*results[e][0]), Expected(Batch(e)));
  }
}

TEST_F(DispatcherTest, AdaptiveBatchingUsesOneChunkPerWorkerForCheapRollouts) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 4;
  // 1 s: a loaded machine cannot make 37 microsecond rollouts look that long.
  options.min_chunk_ms = 1000;
  MakeDispatcher(options);
  AddWorker("10.0.0.1:7000", Behaviour::kOk);
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  // Nothing known about job-1 yet: the balancing count, 4 per worker.
  EXPECT_EQ(dispatcher_->ChunkCount("job-1", kSamples, 2), 8);
  const RolloutBatch batch = Batch();
  ASSERT_TRUE(Evaluate(batch).ok());
  EXPECT_EQ(client_.Calls().size(), 8u);
  // Mountain-car rollouts take microseconds: 37 of them are far below
  // 1 s, so the next iteration goes out as one chunk per worker...
  EXPECT_EQ(dispatcher_->ChunkCount("job-1", kSamples, 2), 2);
  absl::StatusOr<std::vector<RolloutResult>> again = Evaluate(Batch(4));
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(Flatten(*again), Expected(Batch(4)));  // same results, whatever the chunking
  EXPECT_EQ(client_.Calls().size(), 8u + 2u);
  // ... while another job, and job-1 once forgotten, start from the balance.
  EXPECT_EQ(dispatcher_->ChunkCount("job-2", kSamples, 2), 8);
  dispatcher_->ForgetJob("job-1");
  EXPECT_EQ(dispatcher_->ChunkCount("job-1", kSamples, 2), 8);
}

TEST_F(DispatcherTest, AdaptiveBatchingKeepsBalancingChunksForExpensiveRollouts) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 4;
  options.min_chunk_ms = 20;
  MakeDispatcher(options);
  // Every call takes >= 100 ms: with chunks of ~5 samples that is >= 20 ms
  // per sample, 37 samples >= 740 ms of work, far above 8 chunks x 20 ms.
  AddWorker("10.0.0.1:7000", Behaviour::kSlow, milliseconds(100));
  AddWorker("10.0.0.2:7000", Behaviour::kSlow, milliseconds(100));
  ASSERT_TRUE(Evaluate(Batch()).ok());
  EXPECT_EQ(dispatcher_->ChunkCount("job-1", kSamples, 2), 8);
  // Never more chunks than samples, nor fewer than one.
  EXPECT_EQ(dispatcher_->ChunkCount("job-1", 3, 2), 3);
  EXPECT_EQ(dispatcher_->ChunkCount("job-9", 1, 5), 1);
}

TEST_F(DispatcherTest, AdaptiveBatchingCutsACheapBatchOnALargeClusterIntoMinChunks) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 2;
  options.min_chunk_ms = 1000;  // as above: 37 cheap rollouts are far below it
  options.min_chunks = 8;
  // The fakes report no worker time, so the cost is the round trip, which a
  // loaded machine stretches: no square-root floor here (the ledger's test
  // below has it, with known costs).
  options.chunk_cost_us = 0;
  MakeDispatcher(options);
  for (int i = 0; i < 20; ++i) {
    AddWorker("10.0.0." + std::to_string(i + 1) + ":7000", Behaviour::kOk);
  }
  // Nothing known yet: balance (2 x 20) capped at one chunk per sample.
  EXPECT_EQ(dispatcher_->ChunkCount("job-1", kSamples, 20), kSamples);
  ASSERT_TRUE(Evaluate(Batch()).ok());
  ASSERT_EQ(client_.Calls().size(), static_cast<size_t>(kSamples));
  // Cheap: min_chunks chunks, not one per worker (20)...
  EXPECT_EQ(dispatcher_->ChunkCount("job-1", kSamples, 20), 8);
  absl::StatusOr<std::vector<RolloutResult>> again = Evaluate(Batch(4));
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(Flatten(*again), Expected(Batch(4)));  // same results, whatever the chunking
  // ceil(37 / 8) = 5 samples a chunk: 8 chunks (the last of 2).
  EXPECT_EQ(client_.Calls().size(), static_cast<size_t>(kSamples) + 8u);
  // ... and with fewer workers than min_chunks, one chunk per worker.
  EXPECT_EQ(dispatcher_->ChunkCount("job-1", kSamples, 3), 3);
}

TEST_F(DispatcherTest, DispatcherBackendEvaluatesThroughTheDispatcher) {
  MakeDispatcher(Options());
  AddWorker("10.0.0.1:7000", Behaviour::kOk);
  std::atomic<bool> cancelled{false};
  DispatcherBackend backend(dispatcher_.get(), JobRunContext{"job-7", &cancelled, {}, {}, {}});
  const RolloutBatch batch = Batch();

  absl::StatusOr<std::vector<RolloutResult>> results = backend.Evaluate(batch);

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
}

// ------------------------------------------------------------ BatchEvaluation's steps alone

TEST_F(DispatcherTest, SplitWaitsForWorkersThenCutsTheBatchIntoContiguousChunks) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 3;
  MakeDispatcher(options);
  const RolloutBatch batch = Batch();
  BatchEvaluation evaluation(dispatcher_->evaluation_context(), batch, "job-1");
  EXPECT_FALSE(evaluation.Split());  // no worker yet
  EXPECT_TRUE(evaluation.chunks().empty());
  AddWorker("10.0.0.1:7000", Behaviour::kOk);
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  ASSERT_TRUE(evaluation.Split());
  ASSERT_EQ(evaluation.chunks().size(), 6u);  // 2 workers x 3
  int64_t next = batch.begin;
  for (const BatchEvaluation::Chunk& chunk : evaluation.chunks()) {
    EXPECT_EQ(chunk.begin, next);
    EXPECT_GT(chunk.end, chunk.begin);
    next = chunk.end;
  }
  EXPECT_EQ(next, batch.end);
  ASSERT_TRUE(evaluation.Split());  // splitting again changes nothing
  EXPECT_EQ(evaluation.chunks().size(), 6u);
}

TEST_F(DispatcherTest, SendChunksReportsStarvationWhenEveryWorkerSlotIsTaken) {
  DispatcherOptions options = Options();
  options.max_in_flight_per_worker = 1;
  options.chunks_per_worker = 2;
  MakeDispatcher(options);
  AddWorker("10.0.0.1:7000", Behaviour::kStall);
  BatchEvaluation evaluation(dispatcher_->evaluation_context(), Batch(), "job-1");
  ASSERT_TRUE(evaluation.Split());
  ASSERT_EQ(evaluation.chunks().size(), 2u);
  EXPECT_FALSE(evaluation.SendChunks());  // one slot, two chunks
  EXPECT_EQ(evaluation.running(), 1);
  EXPECT_EQ(evaluation.attempts().size(), 1u);
  EXPECT_FALSE(evaluation.SendChunks());  // the live attempt is not sent twice
  EXPECT_EQ(evaluation.attempts().size(), 1u);
  evaluation.CancelAll();
  while (evaluation.running() > 0) {
    evaluation.WaitForEvent();
    evaluation.DrainCompletions();
  }
  EXPECT_FALSE(evaluation.complete());
}

TEST_F(DispatcherTest, AbandonGoneWorkersCancelsTheirAttemptsAndTheChunkIsSentAgain) {
  MakeDispatcher(Options());
  const std::string gone = AddWorker("10.0.0.1:7000", Behaviour::kStall);
  BatchEvaluation evaluation(dispatcher_->evaluation_context(), Batch(), "job-1");
  ASSERT_TRUE(evaluation.Split());
  ASSERT_TRUE(evaluation.SendChunks());
  const size_t sent = evaluation.attempts().size();
  registry_.Remove(gone, "test");
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  evaluation.AbandonGoneWorkers();
  for (const BatchEvaluation::Attempt& a : evaluation.attempts()) EXPECT_TRUE(a.abandoned);
  ASSERT_TRUE(evaluation.SendChunks());
  EXPECT_EQ(evaluation.attempts().size(), 2 * sent);
  while (!evaluation.complete() || evaluation.running() > 0) {
    evaluation.WaitForEvent();
    evaluation.DrainCompletions();
  }
  EXPECT_TRUE(evaluation.failure().ok()) << evaluation.failure();
  for (const BatchEvaluation::Chunk& chunk : evaluation.chunks()) {
    EXPECT_TRUE(chunk.done);
    EXPECT_EQ(chunk.failed_attempts, 0);  // abandoned attempts are not the worker's failures
  }
}

TEST_F(DispatcherTest, DrainCompletionsCountsAWorkersFailureAgainstItsChunk) {
  MakeDispatcher(Options());
  AddWorker("10.0.0.1:7000", Behaviour::kFail);
  BatchEvaluation evaluation(dispatcher_->evaluation_context(), Batch(), "job-1");
  ASSERT_TRUE(evaluation.Split());
  ASSERT_TRUE(evaluation.SendChunks());
  int drained = 0;
  while (evaluation.running() > 0) {
    evaluation.WaitForEvent();
    drained += evaluation.DrainCompletions();
  }
  EXPECT_EQ(drained, static_cast<int>(evaluation.attempts().size()));
  for (const BatchEvaluation::Chunk& chunk : evaluation.chunks()) {
    EXPECT_EQ(chunk.failed_attempts, 1);
    EXPECT_THAT(chunk.last_error, HasSubstr("10.0.0.1:7000"));
    EXPECT_FALSE(chunk.done);
  }
}

// ------------------------------------------------------------ verification

TEST_F(DispatcherTest, VerificationCatchesAPlausibleButWrongWorkerAndQuarantinesIt) {
  DispatcherOptions options = Options();
  options.verify_fraction = 1.0;
  MakeDispatcher(options);
  const std::string liar = AddWorker("10.0.0.1:7000", Behaviour::kWrongValue);
  const std::string a = AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const std::string b = AddWorker("10.0.0.3:7000", Behaviour::kOk);
  const RolloutBatch batch = Batch();

  absl::StatusOr<std::vector<RolloutResult>> results = Evaluate(batch);

  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));  // bit for bit: the lie was outvoted
  EXPECT_TRUE(registry_.IsQuarantined(liar));
  EXPECT_FALSE(registry_.IsQuarantined(a));
  EXPECT_FALSE(registry_.IsQuarantined(b));
  EXPECT_GE(dispatcher_->stats().mismatches, 1);
  EXPECT_GE(dispatcher_->stats().verifications, 1);
  ExpectAllCallsFinished();
}

TEST_F(DispatcherTest, AVerifiedChunkIsNeverAcceptedOnOneWorkersWord) {
  DispatcherOptions options = Options();
  options.verify_fraction = 1.0;
  MakeDispatcher(options);
  AddWorker("10.0.0.1:7000", Behaviour::kWrongValue);  // a liar, alone at first
  const RolloutBatch batch = Batch();
  std::atomic<bool> done{false};
  absl::StatusOr<std::vector<RolloutResult>> results;
  std::thread evaluate([&] {
    results = Evaluate(batch);
    done = true;
  });
  std::this_thread::sleep_for(milliseconds(300));
  EXPECT_FALSE(done.load()) << "accepted an unverified answer (chaos found this)";
  // Two honest workers come: they outvote the liar.
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  AddWorker("10.0.0.3:7000", Behaviour::kOk);
  evaluate.join();
  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
}

TEST_F(DispatcherTest, WithoutVerificationEveryChunkIsAnsweredOnce) {
  MakeDispatcher(Options());
  AddWorker("10.0.0.1:7000", Behaviour::kOk);
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const RolloutBatch batch = Batch();
  ASSERT_TRUE(Evaluate(batch).ok());
  EXPECT_EQ(dispatcher_->stats().verifications, 0);
  int64_t samples = 0;
  for (const CallRecord& r : client_.Calls()) samples += r.end - r.begin;
  EXPECT_EQ(samples, batch.end - batch.begin);
}

TEST_F(DispatcherTest, TwoWorkersThatKeepDisagreeingWaitForAThirdWhichDecides) {
  DispatcherOptions options = Options();
  options.verify_fraction = 1.0;
  options.chunks_per_worker = 1;
  MakeDispatcher(options);
  const std::string liar = AddWorker("10.0.0.1:7000", Behaviour::kWrongValue);
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  absl::Mutex mu;
  std::string reason;  // GUARDED_BY(mu)
  EvaluateOptions evaluate;
  evaluate.on_held = [&](const std::string& r) {
    absl::MutexLock lock(&mu);
    reason = r;
  };
  const RolloutBatch batch = Batch();
  absl::StatusOr<std::vector<RolloutResult>> results;
  std::thread evaluating(
      [&] { results = dispatcher_->Evaluate(batch, "job-1", nullptr, nullptr, evaluate); });
  {
    absl::MutexLock lock(&mu);
    ASSERT_TRUE(mu.AwaitWithTimeout(absl::Condition(
                                        +[](std::string* r) { return !r->empty(); }, &reason),
                                    absl::Seconds(60)))
        << "the batch was never held";
    EXPECT_THAT(reason, HasSubstr("waiting for a third worker to decide"));
  }
  AddWorker("10.0.0.3:7000", Behaviour::kOk);
  evaluating.join();
  ASSERT_TRUE(results.ok()) << results.status();
  EXPECT_EQ(Flatten(*results), Expected(batch));
  EXPECT_TRUE(registry_.IsQuarantined(liar));
  {
    absl::MutexLock lock(&mu);
    EXPECT_EQ(reason, "");
  }
  ExpectAllCallsFinished();
}

// A chunk that cannot be sent (out of memory) fails its batch with
// ResourceExhausted, blames nobody and gives the worker's slot back; an
// answer delivered before the failure is not counted twice. The next batch
// on the same worker (one slot) goes through.
TEST_F(DispatcherTest, AChunkThatCannotBeSentFailsTheBatchAndGivesItsSlotBack) {
  for (const Behaviour behaviour :
       {Behaviour::kSendOutOfMemory, Behaviour::kAnswerThenOutOfMemory}) {
    SCOPED_TRACE(static_cast<int>(behaviour));
    DispatcherOptions options = Options();
    options.max_in_flight_per_worker = 1;
    options.chunks_per_worker = 1;
    MakeDispatcher(options);
    const std::string worker = AddWorker("10.0.0.1:7000", behaviour);
    absl::StatusOr<std::vector<RolloutResult>> failed = Evaluate(Batch());
    EXPECT_EQ(failed.status().code(), absl::StatusCode::kResourceExhausted) << failed.status();
    EXPECT_THAT(failed.status().message(), HasSubstr("out of memory"));
    EXPECT_FALSE(registry_.IsQuarantined(worker));
    client_.Set("10.0.0.1:7000", Behaviour::kOk);
    absl::StatusOr<std::vector<RolloutResult>> ok = Evaluate(Batch());
    ASSERT_TRUE(ok.ok()) << ok.status();
    EXPECT_EQ(Flatten(*ok), Expected(Batch()));
    registry_.Remove(worker, "next case");
  }
}

// The recheck compares with who answered the training batch, not with the
// test episodes evaluated in between (an iteration on its test interval:
// train, test, then the recheck): an honest worker that answered only the
// test episodes is never quarantined for the training batch's lie.
TEST_F(DispatcherTest, TheRecheckBlamesTheTrainingBatchsWorkersNotTheTestEpisodes) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 1;
  options.max_in_flight_per_worker = 1;
  MakeDispatcher(options);
  const std::string liar = AddWorker("10.0.0.1:7000", Behaviour::kAbsurd);
  std::atomic<bool> stop{false};
  DispatcherBackend backend(dispatcher_.get(), JobRunContext{"job-7", &stop, {}, {}, {}});
  const RolloutBatch batch = Batch(3, 0, 5);
  absl::StatusOr<std::vector<RolloutResult>> suspect = backend.Evaluate(batch);
  ASSERT_TRUE(suspect.ok()) << suspect.status();
  ASSERT_EQ((*suspect)[0].ret, 1e308);
  // Another job's chunk holds the liar's only slot, so the test episodes
  // go to the honest worker alone.
  client_.Set("10.0.0.1:7000", Behaviour::kStall);
  std::atomic<bool> other_cancelled{false};
  absl::Notification other_done;
  dispatcher_->EvaluateAsync(
      Batch(9, 0, 3), "job-9", &other_cancelled, {}, {},
      [&](absl::StatusOr<std::vector<RolloutResult>>) { other_done.Notify(); });
  client_.Set("10.0.0.1:7000", Behaviour::kAbsurd);
  const std::string honest = AddWorker("10.0.0.2:7000", Behaviour::kOk);
  const RolloutBatch tests = Batch(3, 0, 4, SampleKind::kTest);
  absl::StatusOr<std::vector<RolloutResult>> test_results = backend.Evaluate(tests);
  ASSERT_TRUE(test_results.ok()) << test_results.status();
  EXPECT_EQ(Flatten(*test_results), Expected(tests));
  other_cancelled = true;  // an abandoned attempt: nobody's fault
  ASSERT_TRUE(other_done.WaitForNotificationWithTimeout(absl::Seconds(20)));
  ASSERT_FALSE(registry_.IsQuarantined(liar));
  AddWorker("10.0.0.3:7000", Behaviour::kOk);

  absl::StatusOr<std::vector<RolloutResult>> rechecked = backend.Recheck(batch, *suspect);

  ASSERT_TRUE(rechecked.ok()) << rechecked.status();
  EXPECT_EQ(Flatten(*rechecked), Expected(batch));
  EXPECT_TRUE(registry_.IsQuarantined(liar));
  EXPECT_FALSE(registry_.IsQuarantined(honest))
      << "quarantined for a training batch it never answered";
}

TEST_F(DispatcherTest, RecheckReplacesAbsurdAnswersAndQuarantinesTheirWorker) {
  DispatcherOptions options = Options();
  options.chunks_per_worker = 1;
  MakeDispatcher(options);
  const std::string liar = AddWorker("10.0.0.1:7000", Behaviour::kAbsurd);
  std::atomic<bool> stop{false};
  DispatcherBackend backend(dispatcher_.get(), JobRunContext{"job-7", &stop, {}, {}, {}});
  const RolloutBatch batch = Batch(3, 0, 5);
  absl::StatusOr<std::vector<RolloutResult>> suspect = backend.Evaluate(batch);
  ASSERT_TRUE(suspect.ok()) << suspect.status();
  ASSERT_EQ((*suspect)[0].ret, 1e308);
  AddWorker("10.0.0.2:7000", Behaviour::kOk);
  AddWorker("10.0.0.3:7000", Behaviour::kOk);

  absl::StatusOr<std::vector<RolloutResult>> rechecked = backend.Recheck(batch, *suspect);

  ASSERT_TRUE(rechecked.ok()) << rechecked.status();
  EXPECT_EQ(Flatten(*rechecked), Expected(batch));
  EXPECT_TRUE(registry_.IsQuarantined(liar));
}

}  // namespace
}  // namespace rpgpe
