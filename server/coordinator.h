// The coordinator assembled: the job store (and its single-owner lock), the
// worker registry, the worker hub (worker sessions), the dispatcher, the
// job manager and the gRPC services, wired together from
// CoordinatorOptions. rpgpe-coordinator's main creates one and serves its
// services; tests can do the same in-process.
//
// Example:
//   absl::StatusOr<std::unique_ptr<Coordinator>> c = Coordinator::Create(options);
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
#include "daemon/metrics.h"
#include "server/dispatcher.h"
#include "server/job_manager.h"
#include "server/worker_registry.h"

namespace rpgpe {

struct CoordinatorOptions {
  std::string db = "rpgpe.db";           // SQLite job store
  int64_t heartbeat_interval_ms = 1000;  // how often workers are told to heartbeat
  int64_t heartbeat_timeout_ms = 5000;   // a worker silent this long is dropped
  int quarantine_after = 3;              // consecutive failures that quarantine a worker
  int64_t quarantine_ms = 600'000;       // how long a quarantine lasts
  // Verified chunks a new worker identity owes before it gets unverified
  // work (worker_registry.h); 0: none.
  int probation_chunks = 3;
  int max_message_bytes = 64 << 20;  // largest message sent or received
  DispatcherOptions dispatch;
  JobManagerOptions jobs;  // jobs.limits: filled from the machine unless set

  // InvalidArgument naming the flag when the options do not fit together.
  absl::Status Validate() const;
};

class Coordinator {
 public:
  // Takes the store's lock (FailedPrecondition naming the coordinator that
  // holds it), opens the job store (Unavailable, DataLoss or
  // FailedPrecondition from OpenSqliteJobStore) and builds every component.
  static absl::StatusOr<std::unique_ptr<Coordinator>> Create(const CoordinatorOptions& options);
  ~Coordinator();  // Shutdown()

  // The gRPC services to serve: rpgpe.v1.Coordinator and rpgpe.v1.WorkerHub.
  std::vector<grpc::Service*> services();

  // Resumes every unfinished job from its last committed iteration and
  // starts expiring silent workers.
  absl::Status Start();

  // Ends open watches and worker sessions, stops every job at its next
  // iteration boundary (their state stays non-final, so they resume on
  // restart) and stops the registry. Idempotent.
  void Shutdown();

  // What the job store's writes say about it (server/store_health.h), for
  // the health service: rpgpe-coordinator serves "" and
  // rpgpe.v1.Coordinator NOT_SERVING once fenced (it stepped down), and
  // rpgpe.v1.JobStore SERVING only while writable.
  StoreHealth& store_health();

  WorkerRegistry& registry();
  Dispatcher& dispatcher();
  // The coordinator's Prometheus metrics (docs/observability.md); valid as
  // long as the coordinator.
  const metrics::Registry& metrics() const;

 private:
  struct Parts;
  explicit Coordinator(std::unique_ptr<Parts> parts);
  std::unique_ptr<Parts> parts_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_COORDINATOR_H_
