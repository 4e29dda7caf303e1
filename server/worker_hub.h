// The rpgpe.v1.WorkerHub service: the coordinator's end of worker sessions.
//
// A worker dials out and opens one Session stream (gRPC's callback API: no
// thread is held per session). Its first message must be Hello (name,
// threads, version; checked and sanitised); the hub answers Welcome with
// the worker's id and heartbeat timing and adds it to the registry, with
// the session as its WorkerChannel. From then on the hub writes chunks and
// cancellations, and reads results and heartbeats (any message counts as
// liveness; a heartbeat is acknowledged so the worker can tell a dead
// coordinator too). A result is accepted only for a chunk in flight whose
// binding (job, iteration, range, kind) it echoes exactly; anything else is
// a DataLoss failure of that chunk, blamed on the worker.
//
// When the stream ends (the worker went away, the link broke, the registry
// expired it, the coordinator stops) every chunk in flight on it fails at
// once with Unavailable and the worker leaves the registry. A session that
// does not say Hello within the heartbeat timeout is closed.
//
// Identity (what quarantine is keyed on): the client certificate's subject
// when the transport has one (mTLS), else "<name>@<peer host>".
//
// Each session is a HubSession (hub_session.h), driven by a gRPC
// reactor here; it reaches the hub only as its SessionHost.
//
// Thread safety: called by gRPC's threads; Shutdown from any thread.
#ifndef RPGPE_SERVER_WORKER_HUB_H_
#define RPGPE_SERVER_WORKER_HUB_H_

#include <grpcpp/grpcpp.h>

#include <cstdint>
#include <memory>
#include <set>
#include <thread>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "server/clock.h"
#include "server/hub_session.h"
#include "server/worker_registry.h"

namespace rpgpe {

class WorkerHub final : public v1::WorkerHub::CallbackService, public SessionHost {
 public:
  // `registry` and `clock` outlive the hub.
  WorkerHub(WorkerRegistry* registry, Clock* clock, WorkerHubOptions options);
  ~WorkerHub() override;  // Shutdown()

  grpc::ServerBidiReactor<v1::WorkerMessage, v1::CoordinatorMessage>* Session(
      grpc::CallbackServerContext* context) override;

  // Ends every session (their chunks fail with Unavailable) and refuses new
  // ones. Idempotent.
  void Shutdown();

  // Open sessions (for tests and metrics).
  int sessions() const;

  // ---- SessionHost (what each session may ask of the hub)
  // False once Shutdown began.
  bool accepting() const override;
  // Drops the hub's reference to a session gRPC is done with.
  void Forget(const std::shared_ptr<HubSession>& session) override;

 private:
  void Sweep();  // chunk deadlines, sessions without Hello

  WorkerRegistry* const registry_;
  Clock* const clock_;
  const WorkerHubOptions options_;
  mutable absl::Mutex mu_;
  std::set<std::shared_ptr<HubSession>> sessions_ ABSL_GUARDED_BY(mu_);
  bool shutting_down_ ABSL_GUARDED_BY(mu_) = false;
  std::thread sweeper_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_WORKER_HUB_H_
