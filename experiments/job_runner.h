// JobRunner: runs a set of job specs to completion and hands back each job's
// per-iteration records and result. The experiments (experiment.h) are
// written against this interface, so the same experiment runs in-process
// (`--local`) or through a coordinator and its workers, with the same
// numbers either way (the trainer is deterministic in the spec and seed).
#ifndef RPGPE_EXPERIMENTS_JOB_RUNNER_H_
#define RPGPE_EXPERIMENTS_JOB_RUNNER_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/job_spec.h"
#include "common/trainer.h"
#include "service/job_service.h"

namespace rpgpe {

struct JobOutcome {
  absl::Status status;                   // OK when the job succeeded
  std::vector<IterationRecord> records;  // one per iteration, in order
  TrainingResult result;                 // valid when status is OK
};

// Called (from one thread at a time) as jobs finish: `done` of `total`.
using ProgressCallback = std::function<void(int done, int total)>;

class JobRunner {
 public:
  virtual ~JobRunner() = default;
  // Runs every spec; outcome i belongs to spec i. A job that fails has its
  // error in its outcome; the call itself fails only when the runner cannot
  // work at all (e.g. the coordinator is unreachable).
  virtual absl::StatusOr<std::vector<JobOutcome>> RunAll(const std::vector<JobSpec>& specs,
                                                         const std::string& label,
                                                         const ProgressCallback& progress) = 0;
  // "in-process (2 threads)", "coordinator 127.0.0.1:50051".
  virtual std::string Describe() const = 0;
};

// Runs up to `parallel_jobs` jobs at a time in this process, each with a
// one-thread in-process backend (0: one per hardware thread).
std::unique_ptr<JobRunner> NewLocalJobRunner(int parallel_jobs);

// Submits the jobs through `jobs` (a coordinator's JobService, e.g. a
// CoordinatorClient; at most `max_in_flight` unfinished at a time), follows
// them to the end and fetches history and result. `where` names the
// coordinator in Describe() ("127.0.0.1:50051").
std::unique_ptr<JobRunner> NewCoordinatorJobRunner(std::unique_ptr<JobService> jobs,
                                                   std::string where, int max_in_flight);

}  // namespace rpgpe

#endif  // RPGPE_EXPERIMENTS_JOB_RUNNER_H_
