#include "server/rpc_timing.h"

#include <string>

#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

int64_t Nanos(std::chrono::steady_clock::time_point t) {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count();
}

}  // namespace

RpcTimingTrailer::RpcTimingTrailer(grpc::ServerContext* context) : context_(context) {
  if (context_ != nullptr && context_->client_metadata().count(kRpcTimingRequestKey) > 0) {
    start_ = std::chrono::steady_clock::now();
  }
}

RpcTimingTrailer::~RpcTimingTrailer() {
  if (!start_.has_value()) return;
  const auto end = std::chrono::steady_clock::now();
  context_->AddTrailingMetadata(kRpcTimingTrailerKey,
                                absl::StrCat(Nanos(*start_), ",", Nanos(end)));
}

}  // namespace rpgpe
