// Where a control-plane call's time goes, as seen from its handler: a
// diagnostic for rpgpe-loadtest (bench/load_test.cc; the split is in
// bench/load_latency.h), which splits each call's client-side latency into
// the way to the handler, the handler and the way back.
//
// A client that sends the request metadata `kRpcTimingRequestKey` (any
// value) gets the trailer `kRpcTimingTrailerKey` = "<start>,<end>": when
// the handler started and ended, in nanoseconds of std::chrono::steady_clock
// (CLOCK_MONOTONIC on Linux: one clock for every process of a machine, so
// the figures only mean something to a client on the same machine). A call
// without the key costs one metadata lookup and gets no trailer.
//
//   grpc::Status CoordinatorService::GetJob(grpc::ServerContext* context, ...) {
//     RpcTimingTrailer timing(context);  // the trailer is added on return
//     ...
//   }
#ifndef RPGPE_SERVER_RPC_TIMING_H_
#define RPGPE_SERVER_RPC_TIMING_H_

#include <grpcpp/server_context.h>

#include <chrono>
#include <cstdint>
#include <optional>

namespace rpgpe {

inline constexpr char kRpcTimingRequestKey[] = "rpgpe-timing";
inline constexpr char kRpcTimingTrailerKey[] = "rpgpe-server-timing-ns";

// Adds the trailer when it is destroyed (before the handler's status is
// sent), if the client asked for it. Not copyable; one per handler call.
class RpcTimingTrailer {
 public:
  explicit RpcTimingTrailer(grpc::ServerContext* context);
  ~RpcTimingTrailer();
  RpcTimingTrailer(const RpcTimingTrailer&) = delete;
  RpcTimingTrailer& operator=(const RpcTimingTrailer&) = delete;

 private:
  grpc::ServerContext* const context_;
  std::optional<std::chrono::steady_clock::time_point> start_;  // set when asked
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_RPC_TIMING_H_
