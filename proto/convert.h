// Conversion between rpgpe.v1 protobuf messages and the core's domain types.
// This is the only place that knows both; services and the CLI call it at
// their edges and compute on domain types only.
//
// Spec conversion resolves defaults (unset optional fields take the
// documented defaults, horizon and discount the environment's) and then
// validates the whole spec with ValidateJobSpec: a field that is set but out
// of range is an InvalidArgument naming it, never clamped.
#ifndef RPGPE_PROTO_CONVERT_H_
#define RPGPE_PROTO_CONVERT_H_

#include <string>

#include "absl/status/statusor.h"
#include "common/job_spec.h"
#include "common/rollout.h"
#include "common/search_distribution.h"
#include "common/trainer.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe {

std::string SamplingName(Sampling sampling);  // "iid", "symmetric"
absl::StatusOr<Sampling> ParseSampling(const std::string& name);

// Proto -> domain with defaults resolved and the result validated.
absl::StatusOr<JobSpec> JobSpecFromProto(const v1::JobSpec& proto);
// Domain -> proto with every field set explicitly (a resolved spec).
v1::JobSpec JobSpecToProto(const JobSpec& spec, const std::string& name = "");
// JSON (protobuf JSON mapping) -> proto; InvalidArgument naming the problem.
absl::StatusOr<v1::JobSpec> JobSpecProtoFromJson(const std::string& json);
std::string ToJson(const google::protobuf::Message& message, bool multiline = false);

absl::StatusOr<RolloutProblem> RolloutProblemFromProto(const v1::RolloutProblem& proto);
v1::RolloutProblem RolloutProblemToProto(const RolloutProblem& problem);

v1::IterationRecord IterationRecordToProto(const IterationRecord& record);
IterationRecord IterationRecordFromProto(const v1::IterationRecord& proto);

v1::TrainerState TrainerStateToProto(const TrainerState& state);
// InvalidArgument when eta/tau are inconsistent or Adam moments mis-sized.
absl::StatusOr<TrainerState> TrainerStateFromProto(const v1::TrainerState& proto);

Eigen::VectorXd ToVector(const google::protobuf::RepeatedField<double>& values);
void FromVector(const Eigen::VectorXd& v, google::protobuf::RepeatedField<double>* out);

}  // namespace rpgpe

#endif  // RPGPE_PROTO_CONVERT_H_
