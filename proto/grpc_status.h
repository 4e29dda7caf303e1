// absl::Status <-> grpc::Status. The canonical codes map one to one;
// messages longer than 4 KiB are truncated on the way out.
#ifndef RPGPE_PROTO_GRPC_STATUS_H_
#define RPGPE_PROTO_GRPC_STATUS_H_

#include <grpcpp/support/status.h>

#include "absl/status/status.h"

namespace rpgpe {

grpc::Status ToGrpcStatus(const absl::Status& status);

// UNAVAILABLE means two things to a client: the server cannot be reached
// (gRPC's own status, no server involved) or the server was reached and
// cannot serve the call now (its job store cannot take writes, it is
// shutting down or stepped down). A server's own UNAVAILABLE message starts
// with this prefix, so that clients tell them apart
// (client/coordinator_client.h, python/rpgpe/errors.py).
inline constexpr char kServerUnavailablePrefix[] = "the coordinator cannot serve this now: ";

// ToGrpcStatus, with kServerUnavailablePrefix before an UNAVAILABLE message.
grpc::Status ToServerGrpcStatus(const absl::Status& status);
absl::Status FromGrpcStatus(const grpc::Status& status);

}  // namespace rpgpe

#endif  // RPGPE_PROTO_GRPC_STATUS_H_
