// One worker session on the coordinator: the state of a Session stream of
// the rpgpe.v1.WorkerHub service (worker_hub.h) between its gRPC reactor,
// the worker registry (the session is the worker's WorkerChannel) and the
// hub (sweeps, shutdown).
//
// The session reads the worker's messages (OnMessage: Hello first, then
// results and heartbeats), writes chunks, cancellations, the Welcome and
// heartbeat acks one at a time through its SessionStream, and ends once
// (End: the stream is finished, every chunk in flight fails with
// Unavailable, the worker leaves the registry). It reaches the outside only
// through what its constructor is given:
//   * a SessionStream: the reactor's write side (WriteMessage, FinishStream);
//   * a SessionHost: whether the hub still admits workers, and Forget once
//     gRPC is done with the stream;
//   * the registry, the clock and the hub's options.
// Tests drive a HubSession with fakes of the first two
// (tests/hub_session_test.cc).
//
//   auto session = std::make_shared<HubSession>(&host, &registry, clock, options,
//                                                  peer, certificate_identity,
//                                                  clock->MonotonicMs());
//   session->Attach(&stream);
//   ... stream reads: if (!session->OnMessage(message)) stop reading;
//   ... stream writes done: session->OnWriteDone(ok);
//   ... stream done: session->OnDone();
//
// Thread safety: every method may be called from any thread (gRPC's, the
// dispatcher's through WorkerChannel, the hub's sweeper); the stream's
// callbacks come one at a time, as gRPC makes them.
#ifndef RPGPE_SERVER_HUB_SESSION_H_
#define RPGPE_SERVER_HUB_SESSION_H_

#include <grpcpp/grpcpp.h>

#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "server/clock.h"
#include "server/worker_channel.h"
#include "server/worker_registry.h"

namespace rpgpe {

struct WorkerHubOptions {
  int64_t heartbeat_interval_ms = 1000;
  int64_t heartbeat_timeout_ms = 5000;
  int max_message_bytes = 64 << 20;  // a chunk message larger than this is not sent
};

// The write side of a session's stream (a grpc::ServerBidiReactor's).
// The session starts one write at a time and finishes the stream once,
// after the last write completed (OnWriteDone).
class SessionStream {
 public:
  virtual ~SessionStream() = default;
  // Starts writing `message`, which stays alive until the session's
  // OnWriteDone.
  virtual void WriteMessage(const v1::CoordinatorMessage* message) = 0;
  virtual void FinishStream(const grpc::Status& status) = 0;
};

class HubSession;

// What a session needs of its hub.
class SessionHost {
 public:
  virtual ~SessionHost() = default;
  // False once the hub shuts down: a Hello is then refused.
  virtual bool accepting() const = 0;
  // gRPC is done with the session's stream: the host drops its reference.
  virtual void Forget(const std::shared_ptr<HubSession>& session) = 0;
};

class HubSession : public WorkerChannel, public std::enable_shared_from_this<HubSession> {
 public:
  // `host`, `registry` and `clock` outlive the session. `peer` is the
  // worker's address (sanitised), `certificate_identity` its client
  // certificate's subject ("" without mTLS), `opened_ms` monotonic.
  HubSession(SessionHost* host, WorkerRegistry* registry, Clock* clock, WorkerHubOptions options,
             std::string peer, std::string certificate_identity, int64_t opened_ms);

  // ---- WorkerChannel (the dispatcher's side, through the registry)
  // A chunk over options.max_message_bytes fails at once with a
  // coordinator failure (ResourceExhausted); on a session that ends, with
  // Unavailable.
  uint64_t SendChunk(const std::string& job_id, const RolloutBatch& chunk, int64_t timeout_ms,
                     ChunkDone done) override;
  void CancelChunk(uint64_t chunk_id) override;
  void Close(const std::string& reason) override;

  // ---- the stream's side
  // The stream to write to; writes queued before it wait for it.
  void Attach(SessionStream* stream);
  // Handles one message; false when the session must end (it is being
  // finished with the error already).
  bool OnMessage(const v1::WorkerMessage& message);
  void OnWriteDone(bool ok);
  // gRPC is done with the stream: ends the session, detaches the stream
  // and has the host forget the session.
  void OnDone();

  // Ends the session: Finish with `status` (once), every chunk in flight
  // fails, the worker leaves the registry. Idempotent.
  void End(const grpc::Status& status, const std::string& reason);

  // Fails chunks past their deadline (DeadlineExceeded, and a cancel to the
  // worker); closes a session without Hello after `hello_timeout_ms`.
  void Sweep(int64_t now_ms, int64_t hello_timeout_ms);

  // "" until Hello.
  std::string worker_id() const;

 private:
  struct Pending {
    ChunkBinding binding;
    ChunkDone done;
    int64_t deadline_ms = 0;
  };

  // Queues a message; true when the caller must start the write (none was
  // in progress).
  bool EnqueueLocked(v1::CoordinatorMessage message) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void StartNextWrite();
  void MaybeFinish();
  bool HandleHello(const v1::WorkerHello& hello);
  void HandleResult(const v1::ChunkResult& result);

  SessionHost* const host_;
  WorkerRegistry* const registry_;
  Clock* const clock_;
  const WorkerHubOptions options_;
  const std::string peer_;
  const std::string certificate_identity_;
  const int64_t opened_ms_;

  mutable absl::Mutex mu_;
  SessionStream* stream_ ABSL_GUARDED_BY(mu_) = nullptr;
  std::string worker_id_ ABSL_GUARDED_BY(mu_);
  std::string worker_name_ ABSL_GUARDED_BY(mu_);
  uint64_t next_chunk_id_ ABSL_GUARDED_BY(mu_) = 1;
  std::map<uint64_t, Pending> pending_ ABSL_GUARDED_BY(mu_);
  std::deque<v1::CoordinatorMessage> queue_ ABSL_GUARDED_BY(mu_);
  v1::CoordinatorMessage writing_message_ ABSL_GUARDED_BY(mu_);  // alive until OnWriteDone
  bool writing_ ABSL_GUARDED_BY(mu_) = false;
  bool finish_requested_ ABSL_GUARDED_BY(mu_) = false;
  bool finish_called_ ABSL_GUARDED_BY(mu_) = false;
  grpc::Status finish_status_ ABSL_GUARDED_BY(mu_);
  bool ended_ ABSL_GUARDED_BY(mu_) = false;  // chunks failed, registry told
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_HUB_SESSION_H_
