// `rpgpe export` and the SDK's client.export_policy: a job's trained policy
// as an ExportedPolicy (common/exported_policy.h), read through the
// JobService interface, so the same rules hold in-process and over gRPC.
#ifndef RPGPE_SERVICE_POLICY_EXPORT_H_
#define RPGPE_SERVICE_POLICY_EXPORT_H_

#include <cstdint>
#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "common/exported_policy.h"
#include "common/trainer.h"
#include "service/job.h"
#include "service/job_service.h"

namespace rpgpe {

struct ExportRequest {
  // Unset: kFinal for a succeeded job, kCurrent for any other.
  std::optional<ExportSource> source;
  // For kIteration: the iteration whose distribution (the one it sampled
  // from, with its normalizer) is exported; the job's own iteration count
  // means what it has now (kFinal or kCurrent).
  int64_t iteration = 0;
};

// What the export of `job` reads besides the job itself: its result, and
// the record of one iteration (-1: none). The errors of ExportPolicy that
// the job alone decides.
struct ExportInputs {
  ExportSource source = ExportSource::kFinal;
  bool result = false;
  int64_t record = -1;
};
absl::StatusOr<ExportInputs> ExportInputsFor(const Job& job, const ExportRequest& request);

// The export from the job, its result (when inputs.result) and the record
// (when inputs.record >= 0), as ExportInputsFor asked. FailedPrecondition
// when what it needs was not kept (an iteration recorded without its
// vectors; a result stored before results kept their normalizer).
absl::StatusOr<ExportedPolicy> AssembleExport(const Job& job, const ExportInputs& inputs,
                                              const TrainingResult* result,
                                              const IterationRecord* record);

// Both steps against `jobs`. NotFound for an unknown job; InvalidArgument
// for an iteration outside the job's history; FailedPrecondition (naming
// what is missing) for a job not bound to an environment yet, one that never
// started, kBest before any test (or a fork's best still its parent's),
// kFinal before success; as AssembleExport otherwise.
absl::StatusOr<ExportedPolicy> ExportPolicy(JobService& jobs, const std::string& id,
                                            const ExportRequest& request);

}  // namespace rpgpe

#endif  // RPGPE_SERVICE_POLICY_EXPORT_H_
