// Membership: keeps one worker registered with its coordinator.
//
// A background thread registers the worker's address, then heartbeats at the
// interval the coordinator asks for. When the coordinator answers NOT_FOUND
// (it restarted, or dropped this worker) the worker registers again. After
// `kRebuildAfterFailures` consecutive failed calls the channel is rebuilt, so
// a coordinator that comes back at the same address is found within about one
// heartbeat interval however long it was away (a channel's reconnect backoff
// state is not carried over).
#ifndef RPGPE_WORKER_MEMBERSHIP_H_
#define RPGPE_WORKER_MEMBERSHIP_H_

#include <grpcpp/grpcpp.h>

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <thread>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "net/transport.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"

namespace rpgpe {

struct MembershipOptions {
  std::string coordinator;  // HOST:PORT
  std::string advertise;    // the address the coordinator calls back
  std::string name;         // shown by `rpgpe workers`
  int threads = 1;
  int64_t call_timeout_ms = 2000;   // deadline of each register/heartbeat call
  int64_t retry_interval_ms = 200;  // between attempts while unregistered
  TransportOptions transport;       // TLS and token of the calls to the coordinator
};

class Membership {
 public:
  static constexpr int kRebuildAfterFailures = 3;

  // Starts the background thread.
  explicit Membership(MembershipOptions options);
  // Stops the thread (at most one call_timeout_ms later).
  ~Membership();

  Membership(const Membership&) = delete;
  Membership& operator=(const Membership&) = delete;

 private:
  void Run();
  void RebuildChannel();

  const MembershipOptions options_;
  std::unique_ptr<v1::Coordinator::Stub> stub_;
  absl::Mutex mu_;
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::thread thread_;
};

}  // namespace rpgpe

#endif  // RPGPE_WORKER_MEMBERSHIP_H_
