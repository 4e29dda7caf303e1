// The policy file (docs/policy-file.md): ExportedPolicy to and from
// rpgpe.v1.PolicyFile and its proto3 JSON mapping, the form `rpgpe export`
// writes and `rpgpe evaluate --policy-file`, rpgpe.Policy.load read.
#ifndef RPGPE_PROTO_POLICY_FILE_H_
#define RPGPE_PROTO_POLICY_FILE_H_

#include <cstddef>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/exported_policy.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe {

// The largest policy file read (1 GiB: a file of d = 10^6 is about 50 MB).
inline constexpr size_t kMaxPolicyFileBytes = size_t{1} << 30;

// format "rpgpe.policy", format_version kPolicyFileVersion, everything else
// as in `policy`.
v1::PolicyFile ExportedPolicyToProto(const ExportedPolicy& policy);
// InvalidArgument naming the field: format not "rpgpe.policy",
// format_version not kPolicyFileVersion ("this rpgpe reads version 1"), an
// unknown source or obs_norm, or what ValidateExportedPolicy refuses.
absl::StatusOr<ExportedPolicy> ExportedPolicyFromProto(const v1::PolicyFile& proto);

// Multi-line JSON, field names as in the proto, ending in a newline.
std::string PolicyFileJson(const ExportedPolicy& policy);
// InvalidArgument for a document that is not a PolicyFile (unknown fields
// are ignored: a later rpgpe may add some to version 1), or as above.
absl::StatusOr<ExportedPolicy> PolicyFileFromJson(absl::string_view json);

}  // namespace rpgpe

#endif  // RPGPE_PROTO_POLICY_FILE_H_
