// The coordinator's view of its rollout workers.
//
// Workers register their address and then heartbeat. A worker whose last
// heartbeat is older than the timeout, or that failed a call, is dropped;
// it registers again (and gets a new id) when it comes back. Every change
// bumps a generation counter and runs the change listener, which is how the
// dispatcher learns that batches in flight on a dropped worker must be sent
// elsewhere.
//
// StartExpiry() runs ExpireStale() on a background thread, five times per
// heartbeat timeout, until StopExpiry() or destruction.
//
// Thread safety: all methods may be called concurrently.
#ifndef RPGPE_SERVER_WORKER_REGISTRY_H_
#define RPGPE_SERVER_WORKER_REGISTRY_H_

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "common/worker_info.h"
#include "server/clock.h"

namespace rpgpe {

// A registered worker: what is reported of it, and the registry's clocks.
struct WorkerEntry : WorkerInfo {
  int64_t registered_ms = 0;      // monotonic
  int64_t last_heartbeat_ms = 0;  // monotonic
};

class WorkerRegistry {
 public:
  // REQUIRES: heartbeat_timeout_ms > 0; clock outlives the registry.
  // Ids are id_prefix + a counter. A coordinator passes a prefix unique to
  // its process (see NewIncarnationPrefix) so that an id handed out before a
  // restart can never name a different worker after it.
  WorkerRegistry(Clock* clock, int64_t heartbeat_timeout_ms, std::string id_prefix = "w-");
  ~WorkerRegistry();  // StopExpiry()

  // Starts (once) and stops the background expiry of silent workers.
  void StartExpiry();
  void StopExpiry();

  // "w-XXXXXXXX-": 32 random bits in hex, fresh for each call.
  static std::string NewIncarnationPrefix();

  // Registers a worker and returns its new id (id_prefix + "1", ...). A worker already
  // registered at the same address is replaced (it restarted).
  std::string Register(const std::string& address, int threads, const std::string& name);

  // NotFound when the id is unknown (dropped, or the coordinator restarted)
  // or, when `address` is not empty, registered for another address.
  absl::Status Heartbeat(const std::string& id, const std::string& address = "");

  // Drops a worker (no-op when unknown) and logs why.
  void Remove(const std::string& id, const std::string& reason);

  // Drops every worker whose last heartbeat is older than the timeout.
  // Returns the ids dropped.
  std::vector<std::string> ExpireStale();

  bool Contains(const std::string& id) const;
  std::optional<WorkerEntry> Get(const std::string& id) const;
  std::vector<WorkerEntry> List() const;
  int64_t generation() const;

  // Credits a chunk answered by worker `id` (ok, with `rollouts` samples) or
  // an attempt that failed on it. No-op for an unknown id.
  void RecordChunk(const std::string& id, bool ok, int64_t rollouts);

  // Called (outside the registry's lock) after every registration or drop.
  void SetChangeListener(std::function<void()> listener);

 private:
  void NotifyChange();

  Clock* const clock_;
  const int64_t heartbeat_timeout_ms_;
  const std::string id_prefix_;
  mutable absl::Mutex mu_;
  std::map<std::string, WorkerEntry> workers_ ABSL_GUARDED_BY(mu_);
  int64_t next_id_ ABSL_GUARDED_BY(mu_) = 1;
  int64_t generation_ ABSL_GUARDED_BY(mu_) = 0;
  std::function<void()> listener_ ABSL_GUARDED_BY(mu_);

  absl::Mutex expiry_mu_;
  bool expiry_stopping_ ABSL_GUARDED_BY(expiry_mu_) = false;
  std::thread expiry_thread_;  // joinable while expiry runs
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_WORKER_REGISTRY_H_
