// Where one iteration's wall time goes on the coordinator: a histogram per
// phase (rpgpe_iteration_phase_seconds{phase="..."}, 5 us to about 21 s).
// The phases of one training iteration, in order, add up to the time from
// one iteration's start to the next one's:
//
//   prepare   the trainer's own work outside the phases below (copies of
//             the distribution into the record, the frozen normalizer)
//   dispatch  the batch's start until the chunk that completed it last was
//             handed to gRPC (splitting, choosing workers, every chunk
//             before it serialized and queued on its session)
//   wire      that chunk's round trip minus the worker's own time: gRPC and
//             the kernel on both ends, and the hand-offs between their threads
//   worker    that chunk's time on its worker (ChunkResult.worker_micros:
//             reading the request to writing the answer; 0 from workers that
//             do not report it, whose time is then all wire; never more than
//             the round trip it is part of)
//   wake      the last answer's arrival until the batch is complete (the
//             evaluation's last turn, on the thread that delivered the
//             answer; late hedges cancelled)
//   resume    the batch's completion until a pool thread takes the job up
//             again (the scheduler's hand-off: the job awaited the batch
//             with no thread; a recheck's too)
//   test      the iteration's test episodes (0 off its test_interval)
//   estimate  the gradient estimate (EstimateGradient)
//   step      the step, the record's norms and the state's update
//   publish   the record into the job's ring, the watchers woken, the
//             commit requested (with a strict store: committed)
//   schedule  the publish until the next iteration starts on a pool thread
//             (the scheduler's hand-off; not observed for a job's first)
//
// The batch's four phases are observed for every successful training batch
// whose last chunk was completed by an answer (not when a verified chunk
// was accepted on one worker's word after a wait: then its time is all in
// prepare), so a recheck of a non-finite step adds a second observation.
//
// Thread safety: Observe may race with reads; everything is thread-safe.
#ifndef RPGPE_SERVER_ITERATION_PHASES_H_
#define RPGPE_SERVER_ITERATION_PHASES_H_

#include <array>
#include <memory>

#include "daemon/metrics.h"

namespace rpgpe {

enum class IterationPhase {
  kPrepare,
  kDispatch,
  kWire,
  kWorker,
  kWake,
  kResume,
  kTest,
  kEstimate,
  kStep,
  kPublish,
  kSchedule,
};
inline constexpr int kIterationPhaseCount = 11;

// "prepare", "dispatch", ...: the phase label's value.
const char* IterationPhaseName(IterationPhase phase);

class IterationPhases {
 public:
  IterationPhases();

  // Seconds spent in `phase` by one iteration. A negative value (a clock
  // read out of order) counts as 0.
  void Observe(IterationPhase phase, double seconds);

  const metrics::Histogram& histogram(IterationPhase phase) const {
    return *histograms_[static_cast<int>(phase)];
  }

  // Adds the family rpgpe_iteration_phase_seconds, a series per phase.
  // `this` must outlive `registry`'s reads.
  void Register(metrics::Registry* registry) const;

 private:
  std::array<std::unique_ptr<metrics::Histogram>, kIterationPhaseCount> histograms_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_ITERATION_PHASES_H_
