// The coordinator assembled: the job store, the worker registry, the
// dispatcher and its worker client, the job manager and the gRPC service,
// wired together from CoordinatorOptions. rpgpe-coordinator's main creates
// one and serves its services; tests can do the same in-process.
//
// Example:
//   absl::StatusOr<std::unique_ptr<Coordinator>> c = Coordinator::Create(options, transport);
//   ...StartServers(daemon, (*c)->services())...
//   (*c)->Start();            // resume unfinished jobs
//   ...
//   (*c)->Shutdown();         // running jobs keep their state and resume on restart
//
// Thread safety: Create, Start and Shutdown are called by one thread; the
// services are called by gRPC's threads.
#ifndef RPGPE_SERVER_COORDINATOR_H_
#define RPGPE_SERVER_COORDINATOR_H_

#include <grpcpp/grpcpp.h>

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "net/transport.h"
#include "server/dispatcher.h"
#include "server/job_manager.h"

namespace rpgpe {

struct CoordinatorOptions {
  std::string db = "rpgpe.db";           // SQLite job store
  int64_t heartbeat_interval_ms = 1000;  // how often workers are told to heartbeat
  int64_t heartbeat_timeout_ms = 5000;   // a worker silent this long is dropped
  DispatcherOptions dispatch;
  JobManagerOptions jobs;

  // InvalidArgument naming the flag when the options do not fit together.
  absl::Status Validate() const;
};

class Coordinator {
 public:
  // Opens the job store (Unavailable/DataLoss/FailedPrecondition from
  // OpenSqliteJobStore) and builds every component. `transport` (resolved)
  // secures the calls to workers.
  static absl::StatusOr<std::unique_ptr<Coordinator>> Create(const CoordinatorOptions& options,
                                                             const TransportOptions& transport);
  ~Coordinator();  // Shutdown()

  // The gRPC services to serve (rpgpe.v1.Coordinator).
  std::vector<grpc::Service*> services();

  // Resumes every unfinished job from its last committed iteration and
  // starts expiring silent workers.
  absl::Status Start();

  // Ends open watches, stops every job at its next iteration boundary
  // (their state stays non-final, so they resume on restart) and stops the
  // registry. Idempotent.
  void Shutdown();

 private:
  struct Parts;
  explicit Coordinator(std::unique_ptr<Parts> parts);
  std::unique_ptr<Parts> parts_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_COORDINATOR_H_
