// rpgpe-loadtest's simulated worker fleet: W workers in this process, each
// dialling the coordinator with a worker session of its own, as W
// rpgpe-worker processes would.
//
//   WorkerFleet fleet("127.0.0.1:" + std::to_string(port), /*workers=*/1000,
//                     /*eval_threads=*/2);
//   while (fleet.registered() < 1000) std::this_thread::sleep_for(20ms);
//   ... submit jobs; the fleet evaluates their chunks ...
//   fleet.Stop();  // before reading stats(): no shutdown noise in them
//   const WorkerFleet::Stats stats = fleet.stats();
//
// Each session has its own connection (gRPC's callback client API, so no
// thread is held per worker) and offers the `lq` environment. The chunks the
// workers are sent are evaluated for real (ChunkEvaluator over an in-process
// backend) on one shared pool of evaluator threads, and answered on the
// session that got them. A pacer thread heartbeats every session at the
// interval the coordinator asks for (its welcome), spread evenly, and times
// each acknowledgement; as rpgpe-worker does, a session that carried traffic
// both ways within the interval (an answer sent, a chunk received) skips its
// heartbeat. A session that ends is not started again: it counts as a
// registration failure (before its welcome) or a re-registration (after).
//
// Thread safety: every public method may be called from any thread.
#ifndef RPGPE_BENCH_LOAD_FLEET_H_
#define RPGPE_BENCH_LOAD_FLEET_H_

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "bench/load_latency.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"

namespace rpgpe::loadtest {

class WorkerFleet {
 public:
  struct Stats {
    int64_t registrations = 0;          // sessions welcomed
    int64_t registration_failures = 0;  // sessions that ended before their welcome
    int64_t reregistrations = 0;        // sessions that ended after it (none expected)
    int64_t heartbeats = 0;
    int64_t heartbeat_failures = 0;  // heartbeats never acknowledged
    int64_t skipped = 0;             // heartbeats not due: the session carried a chunk and
                                     // an answer within the interval (as rpgpe-worker)
    int64_t chunks = 0;              // chunks answered
    std::string first_error;
  };

  // Starts `workers` sessions to `coordinator` (host:port), `eval_threads`
  // evaluator threads (at least 1) and the pacer; returns without waiting
  // for the welcomes (registered() counts them).
  WorkerFleet(const std::string& coordinator, int workers, int eval_threads);
  ~WorkerFleet();

  // Stops heartbeating, ends every session and waits for them to close.
  // Idempotent; sessions ending now count as neither failures nor
  // re-registrations.
  void Stop();

  // Sessions welcomed and not ended.
  int registered() const { return registered_.load(); }
  // The heartbeat interval of the coordinator's welcome (0 before the first).
  int64_t interval_ms() const { return interval_ms_.load(); }
  // Heartbeat to acknowledgement.
  LatencySummary heartbeat_latency() const;
  // Hello to welcome.
  LatencySummary register_latency() const;
  Stats stats() const;

 private:
  class Session;  // one simulated worker's session (load_fleet.cc)

  struct Task {
    Session* session;
    v1::ChunkRequest chunk;
  };

  void Enqueue(Session* session, v1::ChunkRequest chunk);
  // An evaluator thread: answers tasks_ until stopping_ and none are left.
  void Evaluate();
  // Heartbeats every session once per interval, spread evenly over it.
  void Pace();

  const int eval_threads_;
  rpgpe::v1::EnvironmentDescriptor lq_descriptor_;  // what each simulated worker announces
  std::vector<std::unique_ptr<Session>> sessions_;
  std::vector<std::thread> evaluators_;
  std::thread pacer_;
  std::atomic<int> registered_{0};
  std::atomic<int64_t> interval_ms_{0};
  LatencyLog heartbeat_ms_;
  LatencyLog register_ms_;

  mutable std::mutex mu_;
  std::condition_variable cv_;
  bool stopping_ = false;   // guarded by mu_
  std::deque<Task> tasks_;  // guarded by mu_
  Stats stats_;             // guarded by mu_
};

}  // namespace rpgpe::loadtest

#endif  // RPGPE_BENCH_LOAD_FLEET_H_
