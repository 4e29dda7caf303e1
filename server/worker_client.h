// The dispatcher's seam to rollout workers: send one chunk of a batch to
// one worker, asynchronously; cancel it; get its result exactly once.
//
// Implementations: ChannelWorkerClient (below: through the worker's
// session, WorkerEntry::channel), and fakes in tests that evaluate, fail,
// stall or corrupt results on demand (tests/dispatcher_test.cc).
#ifndef RPGPE_SERVER_WORKER_CLIENT_H_
#define RPGPE_SERVER_WORKER_CLIENT_H_

#include <cstdint>
#include <memory>
#include <string>

#include "common/rollout_backend.h"
#include "server/worker_channel.h"
#include "server/worker_registry.h"

namespace rpgpe {

// A chunk in flight on a worker. Cancel() asks for it to end early; the
// done callback still runs exactly once.
class PendingChunk {
 public:
  virtual ~PendingChunk() = default;
  virtual void Cancel() = 0;
};

class WorkerClient {
 public:
  virtual ~WorkerClient() = default;

  // Starts evaluating `chunk` (samples [chunk.begin, chunk.end) of one
  // iteration of job `job_id`) on `worker`, with a deadline of `timeout_ms`.
  // `done` runs exactly once, on any thread (possibly before Send returns).
  // The chunk's pointers are only used during this call.
  virtual std::unique_ptr<PendingChunk> Send(const WorkerEntry& worker, const std::string& job_id,
                                             const RolloutBatch& chunk, int64_t timeout_ms,
                                             ChunkDone done) = 0;
};

// Sends chunks through each worker's session (WorkerEntry::channel); a
// worker without one fails the chunk with Unavailable.
class ChannelWorkerClient : public WorkerClient {
 public:
  std::unique_ptr<PendingChunk> Send(const WorkerEntry& worker, const std::string& job_id,
                                     const RolloutBatch& chunk, int64_t timeout_ms,
                                     ChunkDone done) override;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_WORKER_CLIENT_H_
