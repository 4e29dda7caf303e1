#include "server/iteration_phases.h"

#include <algorithm>

namespace rpgpe {

const char* IterationPhaseName(IterationPhase phase) {
  switch (phase) {
    case IterationPhase::kPrepare:
      return "prepare";
    case IterationPhase::kDispatch:
      return "dispatch";
    case IterationPhase::kWire:
      return "wire";
    case IterationPhase::kWorker:
      return "worker";
    case IterationPhase::kWake:
      return "wake";
    case IterationPhase::kResume:
      return "resume";
    case IterationPhase::kTest:
      return "test";
    case IterationPhase::kEstimate:
      return "estimate";
    case IterationPhase::kStep:
      return "step";
    case IterationPhase::kPublish:
      return "publish";
    case IterationPhase::kSchedule:
      return "schedule";
  }
  return "unknown";
}

IterationPhases::IterationPhases() {
  for (auto& h : histograms_) {
    // 5 us, 10 us, ... 5 us x 2^22 (about 21 s); beyond: +Inf.
    h = std::make_unique<metrics::Histogram>(metrics::Histogram::ExponentialBounds(5e-6, 2, 23));
  }
}

void IterationPhases::Observe(IterationPhase phase, double seconds) {
  histograms_[static_cast<int>(phase)]->Observe(std::max(0.0, seconds));
}

void IterationPhases::Register(metrics::Registry* registry) const {
  for (int i = 0; i < kIterationPhaseCount; ++i) {
    const auto phase = static_cast<IterationPhase>(i);
    registry->Add("rpgpe_iteration_phase_seconds",
                  "Wall time of one training iteration in each phase on the coordinator "
                  "(docs/observability.md: the phases add up to an iteration's time).",
                  histograms_[i].get(), {{"phase", IterationPhaseName(phase)}});
  }
}

}  // namespace rpgpe
