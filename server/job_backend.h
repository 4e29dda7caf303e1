// How a job's trainer reaches rollout workers: the job manager asks a
// RolloutBackendFactory for a backend each time it starts (or resumes) a
// job. The coordinator's factory returns backends that go through the
// dispatcher (NewDispatcherBackendFactory in dispatcher.h); tests pass an
// in-process one, so the job manager runs without processes or sockets.
#ifndef RPGPE_SERVER_JOB_BACKEND_H_
#define RPGPE_SERVER_JOB_BACKEND_H_

#include <atomic>
#include <functional>
#include <memory>
#include <string>

#include "common/environment.h"
#include "common/rollout_backend.h"

namespace rpgpe {

// What a backend learns about the job it serves.
struct JobRunContext {
  std::string job_id;
  // Becomes true when the job is cancelled or the coordinator shuts down;
  // the backend then gives up (Cancelled) as soon as it can.
  const std::atomic<bool>* stop = nullptr;
  // The descriptor the job is bound to: its chunks go only to workers whose
  // offer matches (environment_catalog.h's OfferMatches).
  EnvironmentInfo environment;
  // Called with true when the job's chunks cannot run for want of workers,
  // with false when they can again.
  std::function<void(bool waiting)> on_waiting;
  // Called with why the job's batch is held for a decision (EvaluateOptions
  // ::on_held), and with "" when it goes on.
  std::function<void(const std::string& reason)> on_held;
};

// Called once per run of a job; the backend lives until that run ends.
using RolloutBackendFactory =
    std::function<std::unique_ptr<RolloutBackend>(const JobRunContext& context)>;

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_BACKEND_H_
