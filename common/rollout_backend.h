// Where rollouts run. The trainer asks a RolloutBackend for the returns of a
// contiguous range of sample indices; the backend regenerates each theta
// from (seed, iteration, index) itself (RolloutRunner::EvaluateSample), so
// only the distribution and the indices travel. Implementations: the
// in-process thread pool (InProcessBackend, below), the coordinator's gRPC
// dispatcher (server/), and fault-injecting fakes in tests.
#ifndef RPGPE_COMMON_ROLLOUT_BACKEND_H_
#define RPGPE_COMMON_ROLLOUT_BACKEND_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/rollout.h"
#include "common/search_distribution.h"
#include "common/thread_pool.h"

namespace rpgpe {

// Samples [begin, end) of one iteration. Pointers are borrowed for the call.
struct RolloutBatch {
  const RolloutProblem* problem = nullptr;
  const SearchDistribution* dist = nullptr;
  Sampling sampling = Sampling::kIid;
  SampleKind kind = SampleKind::kTrain;
  int64_t iteration = 0;
  int64_t begin = 0;
  int64_t end = 0;
  // Set by a caller that may give up: when it becomes true, evaluation stops
  // before the next rollout and returns Cancelled. May be null.
  const std::atomic<bool>* cancel = nullptr;
  // With problem->obs_norm kRunning: the iteration's frozen normalizer (null:
  // the identity); every sample of the batch sees states through it.
  const ObservationNormalizer* normalizer = nullptr;
};

// What identifies a chunk of a batch: a worker echoes it with its result,
// and the coordinator accepts the result only for the chunk it sent.
struct ChunkBinding {
  std::string job_id;
  int64_t iteration = 0;
  int64_t begin = 0;
  int64_t end = 0;
  SampleKind kind = SampleKind::kTrain;

  friend bool operator==(const ChunkBinding&, const ChunkBinding&) = default;
};

// A batch that owns what it points to: how a chunk arrives at a worker.
struct OwnedRolloutBatch {
  RolloutProblem problem;
  SearchDistribution dist;
  Sampling sampling = Sampling::kIid;
  SampleKind kind = SampleKind::kTrain;
  int64_t iteration = 0;
  int64_t begin = 0;
  int64_t end = 0;
  std::string job_id;  // for logs
  // With problem.obs_norm kRunning: the iteration's frozen normalizer (unset:
  // the identity).
  std::optional<ObservationNormalizer> normalizer;

  // A view of this batch; valid while this object lives unchanged.
  RolloutBatch view() const {
    return RolloutBatch{&problem, &dist,     sampling,
                        kind,     iteration, begin,
                        end,      nullptr,   normalizer.has_value() ? &*normalizer : nullptr};
  }
  ChunkBinding binding() const { return ChunkBinding{job_id, iteration, begin, end, kind}; }
};

// Receives the outcome of an asynchronous evaluation (what Evaluate or
// Recheck would have returned), exactly once.
using EvaluationDone = std::function<void(absl::StatusOr<std::vector<RolloutResult>>)>;

class RolloutBackend {
 public:
  virtual ~RolloutBackend() = default;

  // Returns end - begin results, result i for index begin + i, each exactly
  // what RolloutRunner::EvaluateSample gives for that index.
  // FailedPrecondition when the environment yields a non-finite value (the
  // job should fail); Cancelled/Unavailable/DeadlineExceeded when the backend
  // gave up (e.g. shutdown).
  virtual absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) = 0;

  // Evaluates `batch` again, trusting nothing of the previous answer
  // `suspect` (the trainer asks when a step came out non-finite: a worker
  // may have returned absurd values). A backend whose results cannot differ
  // from run to run (in-process) returns `suspect` unchanged.
  virtual absl::StatusOr<std::vector<RolloutResult>> Recheck(
      const RolloutBatch& batch, const std::vector<RolloutResult>& suspect) {
    (void)batch;
    return suspect;
  }

  // Evaluate and Recheck without holding the caller's thread: `done` gets
  // their outcome exactly once, on any thread, possibly before the call
  // returns. `batch`'s pointees (and `suspect`) must stay valid and
  // unchanged until `done` has run. The defaults run Evaluate and Recheck
  // on the calling thread; a backend whose evaluation waits on others (the
  // coordinator's dispatcher) overrides them so that no thread waits for a
  // batch.
  virtual void EvaluateAsync(const RolloutBatch& batch, EvaluationDone done) {
    done(Evaluate(batch));
  }
  virtual void RecheckAsync(const RolloutBatch& batch, const std::vector<RolloutResult>& suspect,
                            EvaluationDone done) {
    done(Recheck(batch, suspect));
  }
};

// Runs `start` (which begins an asynchronous evaluation and hands it the
// EvaluationDone it is given) and waits for the outcome on this thread: a
// synchronous Evaluate or Recheck for backends that implement the
// asynchronous ones.
absl::StatusOr<std::vector<RolloutResult>> AwaitEvaluation(
    const std::function<void(EvaluationDone)>& start);

// Runs rollouts on a thread pool in this process. Results do not depend on
// the number of threads.
class InProcessBackend : public RolloutBackend {
 public:
  // threads <= 0: one per hardware thread.
  explicit InProcessBackend(int threads);
  absl::StatusOr<std::vector<RolloutResult>> Evaluate(const RolloutBatch& batch) override;

 private:
  ThreadPool pool_;
};

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ROLLOUT_BACKEND_H_
