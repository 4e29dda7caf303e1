// Test support: BatchEvaluation alone, on fakes of everything it runs on
// (its EvaluationContext): a pool of workers it reserves slots on and hands
// its verdicts to (FakeSlots), a worker client whose attempts the test
// answers or fails by hand (ScriptedClient), a clock that moves only when
// told (StepClock), and the fixture that makes an evaluation of them
// (BatchEvaluationTest). For tests/batch_evaluation_test.cc and
// tests/batch_verification_test.cc.
#ifndef RPGPE_TESTS_SUPPORT_BATCH_EVALUATION_FAKES_H_
#define RPGPE_TESTS_SUPPORT_BATCH_EVALUATION_FAKES_H_

#include <chrono>
#include <cstdint>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/batch_evaluation.h"
#include "server/clock.h"
#include "server/dispatcher.h"
#include "server/worker_client.h"
#include "server/worker_slots.h"

namespace rpgpe::batch_evaluation_test {

// A pool of named workers, every one eligible for every environment, at
// most `limit` attempts each; records the verdicts.
class FakeSlots : public WorkerSlots {
 public:
  explicit FakeSlots(int limit = 1) : limit_(limit) {}

  void Add(const std::string& id) {
    usable_[id] = true;
    ++generation_;
  }
  // The worker left (or was quarantined): still listed for Usable, no
  // longer eligible.
  void MakeUnusable(const std::string& id) {
    usable_[id] = false;
    ++generation_;
  }
  int load(const std::string& id) const {
    auto it = load_.find(id);
    return it == load_.end() ? 0 : it->second;
  }
  int total_load() const {
    int total = 0;
    for (const auto& [id, n] : load_) total += n;
    return total;
  }

  std::shared_ptr<const std::vector<WorkerEntry>> Eligible(const EnvironmentInfo*) const override {
    auto out = std::make_shared<std::vector<WorkerEntry>>();
    for (const auto& [id, usable] : usable_) {
      if (!usable) continue;
      WorkerEntry entry;
      entry.id = id;
      entry.name = id;
      if (auto a = address_of.find(id); a != address_of.end()) entry.address = a->second;
      out->push_back(entry);
    }
    return out;
  }
  std::optional<WorkerEntry> Reserve(const std::set<std::string>& avoid,
                                     const EnvironmentInfo* environment) override {
    const std::shared_ptr<const std::vector<WorkerEntry>> eligible = Eligible(environment);
    for (const WorkerEntry& w : *eligible) {
      if (avoid.count(w.id) > 0 || load(w.id) >= limit_) continue;
      ++load_[w.id];
      return w;
    }
    return std::nullopt;
  }
  void Release(const std::string& worker_id) override { --load_[worker_id]; }
  int64_t generation() const override { return generation_; }
  bool Usable(const std::string& worker_id) const override {
    auto it = usable_.find(worker_id);
    return it != usable_.end() && it->second;
  }
  void Credit(const std::string& worker_id, int64_t samples) override {
    credited[worker_id] += samples;
  }
  void Blame(const std::string& worker_id, const std::string& job_id,
             const std::string& reason) override {
    blamed.emplace_back(worker_id, reason);
    blamed_jobs.push_back(job_id);
  }
  void Quarantine(const std::string& worker_id, const std::string& reason) override {
    quarantined.emplace_back(worker_id, reason);
    MakeUnusable(worker_id);
  }
  bool OnProbation(const std::string& worker_id) const override {
    return on_probation.count(worker_id) > 0;
  }
  void Verified(const std::string& worker_id, const std::string& verifier_id) override {
    verified.emplace_back(worker_id, verifier_id);
  }
  // Any worker ever added (live, gone or quarantined: the registry's
  // memory) and not `forgotten`, on another host than `host` and not in
  // `except`; every worker offers everything.
  bool OtherHostOffers(const std::string& host, const EnvironmentInfo*,
                       const std::set<std::string>& except) const override {
    for (const auto& [id, usable] : usable_) {
      if (except.count(id) > 0 || forgotten.count(id) > 0) continue;
      auto a = address_of.find(id);
      if (a != address_of.end() && PeerHost(a->second) != host) return true;
    }
    return false;
  }

  std::set<std::string> on_probation;
  std::set<std::string> forgotten;                // no longer remembered by OtherHostOffers
  std::map<std::string, std::string> address_of;  // peer address by worker ("": none)
  std::vector<std::pair<std::string, std::string>> verified;  // (worker, verifier)

  std::map<std::string, int64_t> credited;
  std::vector<std::pair<std::string, std::string>> blamed;
  std::vector<std::string> blamed_jobs;  // the job of each blame
  std::vector<std::pair<std::string, std::string>> quarantined;

 private:
  const int limit_;
  std::map<std::string, bool> usable_;
  std::map<std::string, int> load_;
  int64_t generation_ = 0;
};

// Keeps every attempt until the test answers or fails it.
class ScriptedClient : public WorkerClient {
 public:
  struct Sent {
    std::string worker_id;
    int64_t begin = 0, end = 0;
    int64_t timeout_ms = 0;
    ChunkDone done;
    std::shared_ptr<bool> cancelled = std::make_shared<bool>(false);
  };

  std::unique_ptr<PendingChunk> Send(const WorkerEntry& worker, const std::string&,
                                     const RolloutBatch& chunk, int64_t timeout_ms,
                                     ChunkDone done) override {
    Sent sent;
    sent.worker_id = worker.id;
    sent.begin = chunk.begin;
    sent.end = chunk.end;
    sent.timeout_ms = timeout_ms;
    sent.done = std::move(done);
    sends.push_back(sent);
    return std::make_unique<Pending>(sent.cancelled);
  }

  // The correct answer for samples [begin, end) (`off`: a plausible wrong one).
  static std::vector<RolloutResult> Results(int64_t begin, int64_t end, double off = 0.0) {
    std::vector<RolloutResult> results;
    for (int64_t i = begin; i < end; ++i) results.push_back({static_cast<double>(i) + off, 3, {}});
    return results;
  }
  void Answer(size_t i, double off = 0.0) {
    sends[i].done(Results(sends[i].begin, sends[i].end, off));
  }
  void Finish(size_t i, absl::StatusOr<std::vector<RolloutResult>> answer) {
    sends[i].done(std::move(answer));
  }

  std::vector<Sent> sends;

 private:
  class Pending : public PendingChunk {
   public:
    explicit Pending(std::shared_ptr<bool> cancelled) : cancelled_(std::move(cancelled)) {}
    void Cancel() override { *cancelled_ = true; }

   private:
    std::shared_ptr<bool> cancelled_;
  };
};

class StepClock : public Clock {
 public:
  int64_t NowUnixMs() override { return now_ms_; }
  int64_t MonotonicMs() override { return now_ms_; }
  void Advance(int64_t ms) { now_ms_ += ms; }

 private:
  int64_t now_ms_ = 1'000;
};

class BatchEvaluationTest : public ::testing::Test {
 protected:
  BatchEvaluationTest() {
    options_.hedge = false;
    options_.chunks_per_worker = 1;
    options_.min_chunk_ms = 0;
    options_.lone_failure_wait_ms = 500;
    options_.deadline_slack_ms = 7'000;  // the batches have no rollout budget
  }

  // An evaluation of samples [0, 10) of iteration 4 on the fakes (the
  // scripted client unless `client` is given).
  std::unique_ptr<BatchEvaluation> Make(EvaluateOptions evaluate = {},
                                        WorkerClient* client = nullptr) {
    ledger_ = std::make_unique<DispatchLedger>(options_);
    RolloutBatch batch;
    batch.problem = &problem_;
    batch.iteration = 4;
    batch.begin = 0;
    batch.end = 10;
    return std::make_unique<BatchEvaluation>(
        EvaluationContext{&slots_, client != nullptr ? client : &client_, &clock_, ledger_.get(),
                          options_},
        batch, "job-1", evaluate);
  }

  DispatcherOptions options_;
  RolloutProblem problem_;  // no rollout budget unless a test sets one
  FakeSlots slots_;
  ScriptedClient client_;
  StepClock clock_;
  std::unique_ptr<DispatchLedger> ledger_;
};

}  // namespace rpgpe::batch_evaluation_test

#endif  // RPGPE_TESTS_SUPPORT_BATCH_EVALUATION_FAKES_H_
