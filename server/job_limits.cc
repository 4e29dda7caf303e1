#include "server/job_limits.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/estimator.h"

namespace rpgpe {
namespace {

constexpr int64_t kVectorsPerJob = 60;  // d-sized double vectors (see job_limits.h)
// The best test's eta and tau (common/trainer.h, BestIterate) in the
// trainer's state, its checkpoint, their encodings and the result: 2 d each.
constexpr int64_t kBestVectors = 8;
constexpr int64_t kAttemptsInFlight = 64;    // chunk messages held at once, at most
constexpr int64_t kFixedBytes = 1 << 20;     // the job's bookkeeping
constexpr int64_t kProblemBytes = 64 << 10;  // the problem in a chunk message (RBF grids included)

std::string Mib(int64_t bytes) { return absl::StrFormat("%.1f MiB", bytes / 1048576.0); }

}  // namespace

int64_t ChunkMessageBytes(const JobSpec& spec, int64_t dim) {
  int64_t centres = 0;
  for (const auto& grid : spec.problem.policy.rbf_centers) centres += grid.size();
  return 2 * 9 * dim + 9 * centres + kProblemBytes;
}

// d-sized vectors of the step rule's state, held in the trainer and once
// more in its checkpoint: Adam's m and v (2d each), ClipUp's velocity (d).
int64_t StepStateVectors(const StepRule& step) {
  switch (step.kind) {
    case StepKind::kAdam:
      return 2 * (2 + 2);
    case StepKind::kClipUp:
      return 2 * 1;
    case StepKind::kNormalized:
    case StepKind::kConstant:
      return 0;
  }
  return 0;
}

int64_t EstimateJobMemory(const JobSpec& spec, int64_t dim) {
  const int64_t n = spec.samples;
  const int64_t chunks = (dim + kEstimatorChunk - 1) / kEstimatorChunk;
  const int64_t groups = std::min<int64_t>(chunks, kEstimatorGroups);
  const int64_t best = spec.test_episodes > 0 ? kBestVectors : 0;
  return 8 * n * groups + 8 * (kVectorsPerJob + best + StepStateVectors(spec.step)) * dim +
         std::min<int64_t>(n, kAttemptsInFlight) * ChunkMessageBytes(spec, dim) + 64 * n +
         kFixedBytes;
}

absl::Status CheckJobLimits(const JobSpec& spec, int64_t dim, const JobLimits& limits) {
  const int64_t message = ChunkMessageBytes(spec, dim);
  if (limits.max_message_bytes > 0 && message > limits.max_message_bytes) {
    return absl::InvalidArgumentError(absl::StrCat(
        "policy: d = ", dim, " parameters need chunk messages of ", Mib(message),
        " (eta and tau travel with every chunk), over the message limit of ",
        Mib(limits.max_message_bytes), " (--max-message-mb on the coordinator and workers)"));
  }
  const int64_t bytes = EstimateJobMemory(spec, dim);
  if (limits.max_job_bytes > 0 && bytes > limits.max_job_bytes) {
    return absl::InvalidArgumentError(absl::StrCat(
        "samples: N = ", spec.samples, " with d = ", dim, " parameters needs about ", Mib(bytes),
        " of coordinator memory, over its limit of ", Mib(limits.max_job_bytes),
        " per job (--max-job-memory); use fewer samples or a smaller policy"));
  }
  if (limits.max_total_bytes > 0 && bytes > limits.max_total_bytes) {
    return absl::InvalidArgumentError(
        absl::StrCat("samples: N = ", spec.samples, " with d = ", dim, " parameters needs about ",
                     Mib(bytes), " of coordinator memory, over its total limit of ",
                     Mib(limits.max_total_bytes), " (--max-total-memory)"));
  }
  return absl::OkStatus();
}

JobLimits DefaultJobLimits(int64_t memory_limit_bytes, int64_t max_message_bytes) {
  JobLimits limits;
  limits.max_total_bytes = memory_limit_bytes / 4 * 3;
  limits.max_job_bytes = limits.max_total_bytes;
  limits.max_message_bytes = max_message_bytes;
  return limits;
}

absl::StatusOr<int64_t> AdmissionBytes(const JobSpec& spec, const JobLimits& limits) {
  absl::StatusOr<int> dim = ParameterDimension(spec);
  if (!dim.ok()) return dim.status();
  if (absl::Status s = CheckJobLimits(spec, *dim, limits); !s.ok()) return s;
  return EstimateJobMemory(spec, *dim);
}

}  // namespace rpgpe
