#include "proto/policy_file.h"

#include <google/protobuf/util/json_util.h>

#include <utility>

#include "absl/strings/str_cat.h"
#include "common/text.h"
#include "proto/convert.h"

namespace rpgpe {
namespace {

void CopyTo(const Eigen::VectorXd& v, google::protobuf::RepeatedField<double>* out) {
  out->Reserve(static_cast<int>(v.size()));
  for (Eigen::Index i = 0; i < v.size(); ++i) out->Add(v[i]);
}

Eigen::VectorXd FromRepeated(const google::protobuf::RepeatedField<double>& values) {
  return Eigen::Map<const Eigen::VectorXd>(values.data(), values.size());
}

}  // namespace

v1::PolicyFile ExportedPolicyToProto(const ExportedPolicy& policy) {
  v1::PolicyFile p;
  p.set_format(kPolicyFileFormat);
  p.set_format_version(kPolicyFileVersion);
  p.set_rpgpe_version(policy.rpgpe_version);
  p.set_job_id(policy.job_id);
  p.set_job_name(policy.job_name);
  p.set_source(ExportSourceName(policy.source));
  p.set_iteration(policy.iteration);
  if (policy.test_return.has_value()) p.set_test_return(*policy.test_return);
  p.set_test_episodes(policy.test_episodes);
  *p.mutable_problem() = RolloutProblemToProto(policy.problem);
  *p.mutable_environment() = EnvironmentInfoToProto(policy.environment);
  p.set_num_params(static_cast<int32_t>(policy.dist.eta.size()));
  CopyTo(policy.dist.eta, p.mutable_eta());
  CopyTo(policy.dist.tau, p.mutable_tau());
  if (policy.normalizer.has_value()) {
    CopyTo(policy.normalizer->mean(), p.mutable_obs_mean());
    CopyTo(policy.normalizer->std(), p.mutable_obs_std());
  }
  return p;
}

absl::StatusOr<ExportedPolicy> ExportedPolicyFromProto(const v1::PolicyFile& p) {
  if (p.format() != kPolicyFileFormat) {
    return absl::InvalidArgumentError(absl::StrCat("format: must be \"", kPolicyFileFormat,
                                                   "\", got ", QuoteForMessage(p.format())));
  }
  if (p.format_version() != kPolicyFileVersion) {
    return absl::InvalidArgumentError(absl::StrCat("format_version: this rpgpe reads version ",
                                                   kPolicyFileVersion, ", got ",
                                                   p.format_version()));
  }
  ExportedPolicy policy;
  policy.rpgpe_version = p.rpgpe_version();
  policy.job_id = p.job_id();
  policy.job_name = p.job_name();
  absl::StatusOr<ExportSource> source = ParseExportSource(p.source());
  if (!source.ok()) return source.status();
  policy.source = *source;
  policy.iteration = p.iteration();
  if (p.has_test_return()) policy.test_return = p.test_return();
  policy.test_episodes = p.test_episodes();
  absl::StatusOr<RolloutProblem> problem = RolloutProblemFromProto(p.problem());
  if (!problem.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("problem.", problem.status().message()));
  }
  policy.problem = *std::move(problem);
  policy.environment = EnvironmentInfoFromProto(p.environment());
  policy.dist.eta = FromRepeated(p.eta());
  policy.dist.tau = FromRepeated(p.tau());
  if (p.num_params() != p.eta_size()) {
    return absl::InvalidArgumentError(absl::StrCat("num_params: ", p.num_params(),
                                                   " is not the number of eta's entries (",
                                                   p.eta_size(), ")"));
  }
  if (p.obs_mean_size() > 0 || p.obs_std_size() > 0) {
    absl::StatusOr<ObservationNormalizer> normalizer =
        ObservationNormalizer::FromMoments(FromRepeated(p.obs_mean()), FromRepeated(p.obs_std()));
    if (!normalizer.ok()) return normalizer.status();
    policy.normalizer = *std::move(normalizer);
  }
  if (absl::Status s = ValidateExportedPolicy(policy); !s.ok()) return s;
  return policy;
}

std::string PolicyFileJson(const ExportedPolicy& policy) {
  std::string out;
  google::protobuf::util::JsonPrintOptions options;
  options.add_whitespace = true;
  options.preserve_proto_field_names = true;
  (void)google::protobuf::util::MessageToJsonString(ExportedPolicyToProto(policy), &out, options);
  if (out.empty() || out.back() != '\n') out += '\n';
  return out;
}

absl::StatusOr<ExportedPolicy> PolicyFileFromJson(absl::string_view json) {
  v1::PolicyFile proto;
  google::protobuf::util::JsonParseOptions options;
  options.ignore_unknown_fields = true;
  const auto status =
      google::protobuf::util::JsonStringToMessage(std::string(json), &proto, options);
  if (!status.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("policy file: not a PolicyFile JSON document: ", status.ToString()));
  }
  return ExportedPolicyFromProto(proto);
}

}  // namespace rpgpe
