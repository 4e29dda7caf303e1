// absl::Status <-> grpc::Status. The canonical codes map one to one;
// messages longer than 4 KiB are truncated on the way out.
#ifndef RPGPE_PROTO_GRPC_STATUS_H_
#define RPGPE_PROTO_GRPC_STATUS_H_

#include <grpcpp/support/status.h>

#include "absl/status/status.h"

namespace rpgpe {

grpc::Status ToGrpcStatus(const absl::Status& status);
absl::Status FromGrpcStatus(const grpc::Status& status);

}  // namespace rpgpe

#endif  // RPGPE_PROTO_GRPC_STATUS_H_
