#include "proto/grpc_status.h"

#include <string>

#include "absl/strings/str_cat.h"

namespace rpgpe {

grpc::Status ToGrpcStatus(const absl::Status& status) {
  if (status.ok()) return grpc::Status::OK;
  // The message travels in the trailers, whose size gRPC bounds (8 KiB by
  // default): a longer one would turn the reply into "metadata size
  // exceeds limit" instead of the error it is.
  constexpr size_t kMaxMessage = 4096;
  std::string message(status.message());
  if (message.size() > kMaxMessage) {
    message.resize(kMaxMessage);
    message += "... (truncated)";
  }
  return grpc::Status(static_cast<grpc::StatusCode>(status.code()), message);
}

grpc::Status ToServerGrpcStatus(const absl::Status& status) {
  if (!absl::IsUnavailable(status)) return ToGrpcStatus(status);
  return ToGrpcStatus(
      absl::UnavailableError(absl::StrCat(kServerUnavailablePrefix, status.message())));
}

absl::Status FromGrpcStatus(const grpc::Status& status) {
  if (status.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()), status.error_message());
}

}  // namespace rpgpe
