// How the coordinator reaches one live worker: its session (WorkerHub's
// SessionChannel, worker_hub.h), or a fake in tests. The registry keeps one
// per worker; the dispatcher sends chunks through them (SessionWorkerClient).
#ifndef RPGPE_SERVER_WORKER_CHANNEL_H_
#define RPGPE_SERVER_WORKER_CHANNEL_H_

#include <cstdint>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/rollout.h"
#include "common/rollout_backend.h"

namespace rpgpe {

// A worker's answer for a chunk: its results for the chunk's indices, in
// index order (unchecked: the dispatcher validates them), and the time the
// worker says it spent on the chunk (ChunkResult.worker_micros: reading the
// request to writing the answer; 0 when not reported). Implicit from the
// results alone, as fakes give them.
struct ChunkReply {
  ChunkReply(std::vector<RolloutResult> results, int64_t worker_micros = 0)  // NOLINT
      : results(std::move(results)), worker_micros(worker_micros) {}
  std::vector<RolloutResult> results;
  int64_t worker_micros = 0;
};

// The worker's reply for a chunk, or the reason there is none.
using ChunkDone = std::function<void(absl::StatusOr<ChunkReply>)>;

// Failures the coordinator caused itself (a chunk message over the size
// limit, a shutdown) carry this payload, so that nobody blames the worker.
inline constexpr absl::string_view kCoordinatorFailurePayload = "rpgpe.dev/coordinator-failure";
inline absl::Status CoordinatorFailure(absl::Status status) {
  status.SetPayload(kCoordinatorFailurePayload, absl::Cord("1"));
  return status;
}
inline bool IsCoordinatorFailure(const absl::Status& status) {
  return status.GetPayload(kCoordinatorFailurePayload).has_value();
}

class WorkerChannel {
 public:
  virtual ~WorkerChannel() = default;

  // Sends samples [chunk.begin, chunk.end) of job `job_id` to the worker.
  // `done` runs exactly once, on any thread (possibly before SendChunk
  // returns): with the worker's results, its error, Cancelled after
  // CancelChunk, DeadlineExceeded after `timeout_ms`, or Unavailable when
  // the session ends first. Returns the chunk's id within the session. The
  // chunk's pointers are only used during the call.
  virtual uint64_t SendChunk(const std::string& job_id, const RolloutBatch& chunk,
                             int64_t timeout_ms, ChunkDone done) = 0;
  // Tells the worker to stop the chunk and runs its `done` with Cancelled
  // (unless it already ran). No-op for an unknown or finished chunk.
  virtual void CancelChunk(uint64_t chunk_id) = 0;
  // Ends the session; the worker may reconnect (as a new worker).
  virtual void Close(const std::string& reason) = 0;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_WORKER_CHANNEL_H_
