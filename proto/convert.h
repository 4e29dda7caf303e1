// Conversion between rpgpe.v1 protobuf messages and the domain types of the
// core (common/). This is the only place that knows both: services and the
// CLI call it at their edges and compute on domain types only. Every
// mapping round-trips (domain -> proto -> domain is the identity; tested in
// tests/convert_test.cc).
//
// Job specs come in two kinds:
//   * a request (JobRequest) maps one to one onto v1::JobSpec, unset
//     optional fields included; ResolveJobSpec (common/job_spec.h) then
//     applies the defaults once;
//   * a resolved JobSpec is encoded with every field set (JobSpecToProto)
//     and decoded by DecodeJobSpec, which applies no default: a field that
//     is missing is an error.
#ifndef RPGPE_PROTO_CONVERT_H_
#define RPGPE_PROTO_CONVERT_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/job_spec.h"
#include "common/rollout.h"
#include "common/rollout_backend.h"
#include "common/search_distribution.h"
#include "common/trainer.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "service/job.h"
#include "service/worker_info.h"

namespace rpgpe {

// ---------------------------------------------------------------- job specs

JobRequest JobRequestFromProto(const v1::JobSpec& proto);
v1::JobSpec JobRequestToProto(const JobRequest& request);

// A resolved spec with every field set (and `name` as the label).
v1::JobSpec JobSpecToProto(const JobSpec& spec, const std::string& name = "");
// The inverse of JobSpecToProto: InvalidArgument naming the field when one
// is missing or a name is unknown. Does not validate ranges (the spec was
// validated when it was resolved).
absl::StatusOr<JobSpec> DecodeJobSpec(const v1::JobSpec& proto);

// JSON (protobuf JSON mapping) -> proto; InvalidArgument naming the problem.
absl::StatusOr<v1::JobSpec> JobSpecProtoFromJson(const std::string& json);
std::string ToJson(const google::protobuf::Message& message, bool multiline = false);

// ---------------------------------------------------------------- records and state

v1::IterationRecord IterationRecordToProto(const IterationRecord& record);
IterationRecord IterationRecordFromProto(const v1::IterationRecord& proto);

v1::ObservationSums ObservationSumsToProto(const ObservationSums& sums);
// InvalidArgument naming `field` (e.g. "results[3].obs") when the count is
// negative, sum and sum_squares differ in size, a count of 0 has sums, or a
// value is not finite (or a sum of squares negative).
absl::StatusOr<ObservationSums> ObservationSumsFromProto(const v1::ObservationSums& proto,
                                                         absl::string_view field);

// A best test (common/trainer.h); without its d-sized vectors and totals
// when `with_vectors` is false (Job.best). FromProto: InvalidArgument naming
// `field` for a negative iteration, a non-finite return, an invalid
// distribution or bad totals.
v1::BestIterate BestIterateToProto(const BestIterate& best, bool with_vectors);
absl::StatusOr<BestIterate> BestIterateFromProto(const v1::BestIterate& proto,
                                                 absl::string_view field);
v1::TrainerState TrainerStateToProto(const TrainerState& state);
// InvalidArgument when eta/tau are inconsistent, Adam moments mis-sized or
// the observation totals malformed.
absl::StatusOr<TrainerState> TrainerStateFromProto(const v1::TrainerState& proto);

// `best_vectors` false leaves the best test's eta, tau and totals out (the
// result inside a Job: its status).
v1::JobResult TrainingResultToProto(const TrainingResult& result, bool best_vectors = true);
TrainingResult TrainingResultFromProto(const v1::JobResult& proto);

// ---------------------------------------------------------------- jobs

v1::JobState JobStateToProto(JobState state);
// InvalidArgument for JOB_STATE_UNSPECIFIED and unknown values.
absl::StatusOr<JobState> JobStateFromProto(v1::JobState proto);

v1::Job JobToProto(const Job& job);
absl::StatusOr<Job> JobFromProto(const v1::Job& proto);

v1::JobSummary JobSummaryToProto(const JobSummary& summary);
absl::StatusOr<JobSummary> JobSummaryFromProto(const v1::JobSummary& proto);

v1::WatchJobEvent JobEventToProto(const JobEvent& event);
absl::StatusOr<JobEvent> JobEventFromProto(const v1::WatchJobEvent& proto);

// ---------------------------------------------------------------- workers
// (convert_workers.cc; the rollout problem is in convert.cc with the job specs)

v1::WorkerInfo WorkerInfoToProto(const WorkerInfo& info);
WorkerInfo WorkerInfoFromProto(const v1::WorkerInfo& proto);

v1::RolloutProblem RolloutProblemToProto(const RolloutProblem& problem);
// InvalidArgument naming obs_norm for an unknown normalization.
absl::StatusOr<RolloutProblem> RolloutProblemFromProto(const v1::RolloutProblem& proto);
// A resolved policy (RolloutProblem.policy); unset optional fields take
// PolicySpec's defaults.
PolicySpec PolicySpecFromProto(const v1::PolicySpec& proto);

QuarantineInfo QuarantineInfoFromProto(const v1::QuarantineInfo& proto);
v1::QuarantineInfo QuarantineInfoToProto(const QuarantineInfo& info);

v1::EnvironmentDescriptor EnvironmentInfoToProto(const EnvironmentInfo& info);
// No checks: a worker's descriptor is checked by ValidateEnvironmentInfo.
EnvironmentInfo EnvironmentInfoFromProto(const v1::EnvironmentDescriptor& proto);
v1::EnvironmentOffer EnvironmentOfferToProto(const EnvironmentOffer& offer);
EnvironmentOffer EnvironmentOfferFromProto(const v1::EnvironmentOffer& proto);

v1::WorkerHello WorkerHelloToProto(const WorkerHello& hello);
WorkerHello WorkerHelloFromProto(const v1::WorkerHello& proto);

v1::ChunkBinding ChunkBindingToProto(const ChunkBinding& binding);
// InvalidArgument naming `kind` for an unknown sample kind.
absl::StatusOr<ChunkBinding> ChunkBindingFromProto(const v1::ChunkBinding& proto);

// One chunk of a batch as a worker receives it.
v1::ChunkRequest ChunkRequestToProto(uint64_t chunk_id, const std::string& job_id,
                                     const RolloutBatch& chunk);
// InvalidArgument naming the field: `problem` missing, an unknown sampling
// or kind. Ranges (indices, dimensions) are the worker's to check.
absl::StatusOr<OwnedRolloutBatch> ChunkRequestFromProto(const v1::ChunkRequest& proto);

// A worker's answer for one chunk: its results, or the error it met.
struct ChunkAnswer {
  uint64_t chunk_id = 0;
  ChunkBinding binding;
  absl::StatusOr<std::vector<RolloutResult>> results;
  // The worker's time for the chunk, reading its request to writing the
  // answer (ChunkResult.worker_micros; 0: not reported).
  int64_t worker_micros = 0;
};
v1::ChunkResult ChunkResultToProto(const ChunkAnswer& answer);
// InvalidArgument for an unknown kind in the binding, an error code
// outside the canonical codes (the answer's results then say so) or a
// negative worker_micros.
absl::StatusOr<ChunkAnswer> ChunkResultFromProto(const v1::ChunkResult& proto);

// ---------------------------------------------------------------- vectors

Eigen::VectorXd ToVector(const google::protobuf::RepeatedField<double>& values);
void FromVector(const Eigen::VectorXd& v, google::protobuf::RepeatedField<double>* out);

}  // namespace rpgpe

#endif  // RPGPE_PROTO_CONVERT_H_
