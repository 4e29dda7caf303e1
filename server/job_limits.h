// What one job costs the coordinator, and the limits a job must fit in.
//
// A job's spec can ask for far more than a coordinator holds (N up to 1e6
// and d up to 1e7 are each valid), so every spec is sized at submit, when
// it is resumed after a restart, and before it starts running:
//   * memory for one job must fit --max-job-memory (else InvalidArgument at
//     submit, naming samples and d);
//   * the running jobs together must fit --max-total-memory (a job waits,
//     PENDING with the reason in its status, until the others leave room);
//   * a chunk message (eta and tau travel with every chunk: 16 d bytes)
//     must fit the message-size limit (else InvalidArgument at submit).
//
// The estimate (EstimateJobMemory) follows the coordinator's engine, which
// holds no N x d matrix (common/estimator.h): about 60 d-sized vectors (the
// estimator's at most 20 accumulators, its 6 d of outputs and 2 d of 1 / tau,
// the record, state and checkpoint and their encodings, the status copies),
// the best test's distribution when the job runs tests (8 d: state,
// checkpoint, encodings, result), the step rule's state twice (trainer and
// checkpoint: Adam 4 d, ClipUp d),
// the estimator's per-sample partial sums (N per group of chunks, at most
// kEstimatorGroups = 64 groups), and one chunk
// message per attempt in flight, at most min(N, 64).
#ifndef RPGPE_SERVER_JOB_LIMITS_H_
#define RPGPE_SERVER_JOB_LIMITS_H_

#include <cstdint>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/job_spec.h"

namespace rpgpe {

struct JobLimits {
  int64_t max_job_bytes = 0;    // 0: no limit
  int64_t max_total_bytes = 0;  // 0: no limit
  int64_t max_message_bytes = 64 << 20;
};

// Bytes of coordinator memory one running job of `spec` with d = `dim`
// parameters needs (see above).
int64_t EstimateJobMemory(const JobSpec& spec, int64_t dim);

// Bytes of one chunk message of `spec` with d = `dim` (an upper bound).
int64_t ChunkMessageBytes(const JobSpec& spec, int64_t dim);

// OK, or InvalidArgument naming what is too large (samples x d, or d) and
// the limit with its flag.
absl::Status CheckJobLimits(const JobSpec& spec, int64_t dim, const JobLimits& limits);

// What a job of `spec` reserves when admitted (EstimateJobMemory), once its
// d is known and it fits `limits` (CheckJobLimits' error otherwise).
absl::StatusOr<int64_t> AdmissionBytes(const JobSpec& spec, const JobLimits& limits);

// The defaults from a memory limit (physical or the cgroup's): total = 75%
// of it, one job = the total.
JobLimits DefaultJobLimits(int64_t memory_limit_bytes, int64_t max_message_bytes);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_JOB_LIMITS_H_
