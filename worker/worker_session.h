// The worker's end of its session with the coordinator: the worker dials
// out (it listens on nothing but an optional health port), says Hello with
// its name, threads and version, then evaluates the chunks it is sent, each
// on its own thread over one shared rollout thread pool, and answers each
// with a result that echoes the chunk's binding. A cancellation stops a
// chunk before its next rollout. While idle it heartbeats; a coordinator
// that stays silent (no acknowledgement) past the heartbeat timeout, or a
// stream that breaks, ends the session, and the worker dials again with
// backoff (it is then a new worker to the coordinator).
//
// Example:
//   InProcessBackend backend(threads);
//   WorkerSession session({.coordinator = "10.0.0.1:50051", .hello = {...}}, &backend);
//   session.Start();
//   ...
//   session.Stop(std::chrono::seconds(5));  // finish chunks in flight, then leave
//
// Thread safety: Start and Stop from one thread; the rest is internal.
#ifndef RPGPE_WORKER_WORKER_SESSION_H_
#define RPGPE_WORKER_WORKER_SESSION_H_

#include <atomic>
#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "common/rollout_backend.h"
#include "daemon/metrics.h"
#include "service/worker_info.h"
#include "transport/transport.h"
#include "worker/chunk_threads.h"

namespace rpgpe {

namespace v1 {
class ChunkRequest;
class SessionWelcome;
}  // namespace v1

struct WorkerSessionOptions {
  std::string coordinator;     // HOST:PORT
  WorkerHello hello;           // name, threads, version
  TransportOptions transport;  // TLS and token of the session (resolved)
  int64_t reconnect_initial_ms = 100;
  int64_t reconnect_max_ms = 2000;
  // How long to wait for Welcome (and, before it, the heartbeat timeout).
  int64_t welcome_timeout_ms = 5000;
};

class WorkerSession {
 public:
  // `backend` evaluates every chunk and outlives the session.
  WorkerSession(WorkerSessionOptions options, RolloutBackend* backend);
  ~WorkerSession();  // Stop(0)

  WorkerSession(const WorkerSession&) = delete;
  WorkerSession& operator=(const WorkerSession&) = delete;

  void Start();
  // Takes no new chunk, waits up to `grace` for the chunks in flight to be
  // answered, cancels the rest, and ends the session. Idempotent.
  void Stop(std::chrono::milliseconds grace);

  int64_t chunks_served() const { return chunks_served_.load(); }

  // Adds this worker's metrics to `registry` (docs/observability.md):
  // chunks answered and failed, rollouts answered, the time to evaluate a
  // chunk, sessions joined and whether one is open. The session must
  // outlive the registry's scrapes.
  void RegisterMetrics(metrics::Registry* registry) const;
  // The id the coordinator gave this session ("" while not joined).
  std::string worker_id() const;

 private:
  struct Connection;
  void Run();
  // One session, from dialling to its end; returns why it ended.
  std::string ServeOnce();
  // Reads the coordinator's messages and handles them until the stream ends
  // (then Connection::EndReads) or until a short chunk: while chunks are
  // short (the last evaluation took under kAnswerOnReaderMicros), the thread
  // that read a chunk gives the reading to another of chunk_threads_ and
  // answers the chunk itself before it returns, so the chunk starts at once
  // on the thread that read it; a long chunk is answered on another of
  // chunk_threads_ and this thread reads on, so a chunk right behind it is
  // read at once. Either way every chunk runs beside any other in flight, and
  // one thread reads at a time (the next starts only after this one's last
  // Read). Runs on chunk_threads_ only.
  void ReadMessages(const std::shared_ptr<Connection>& connection);
  // ReadMessages's handlers. OnChunk refuses the chunk (Cancelled) once Stop
  // was called and returns false (this thread reads on); else it has the
  // chunk answered (AnswerChunk: the answer is sent unless the chunk was
  // cancelled) as above and returns true when this thread answered it and
  // another reads now. `received` is when the request was read: the answer
  // reports the time since then (ChunkResult.worker_micros).
  void OnWelcome(Connection* connection, const v1::SessionWelcome& welcome);
  bool OnChunk(const std::shared_ptr<Connection>& connection, v1::ChunkRequest request,
               std::chrono::steady_clock::time_point received);
  void AnswerChunk(Connection* connection, uint64_t id, const v1::ChunkRequest& request,
                   const std::atomic<bool>* cancel, std::chrono::steady_clock::time_point received);

  const WorkerSessionOptions options_;
  RolloutBackend* const backend_;
  std::atomic<int64_t> chunks_served_{0};
  metrics::Counter chunks_ok_, chunks_failed_, rollouts_, sessions_;
  metrics::Gauge connected_;
  // Evaluation of one chunk, 1 ms to 65 s.
  metrics::Histogram chunk_seconds_{metrics::Histogram::ExponentialBounds(0.001, 2, 17)};
  // A chunk is answered on the thread that read it while the last evaluation
  // took less than this (bench/e2e_ab.py, EXPERIMENTS.md: the reader's
  // hand-off gains 8-9% per iteration on chunks of well under a millisecond,
  // and loses up to 7% on 5 ms chunks sent two at a time to a worker on a
  // busy machine).
  static constexpr int64_t kAnswerOnReaderMicros = 2000;
  std::atomic<int64_t> last_evaluation_micros_{0};
  std::thread thread_;

  mutable absl::Mutex mu_;
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  bool draining_ ABSL_GUARDED_BY(mu_) = false;  // Stop called: no new chunks
  std::shared_ptr<Connection> connection_ ABSL_GUARDED_BY(mu_);
  std::string worker_id_ ABSL_GUARDED_BY(mu_);
  // Last: destroyed (joined) first, while what the chunks use is alive.
  ChunkThreads chunk_threads_;
};

}  // namespace rpgpe

#endif  // RPGPE_WORKER_WORKER_SESSION_H_
