// The coordinator's view of its rollout workers.
//
// Workers register their address and then heartbeat. A worker whose last
// heartbeat is older than the timeout, or that failed a call, is dropped;
// it registers again (and gets a new id) when it comes back. Every change
// bumps a generation counter and runs the change listener, which is how the
// dispatcher learns that batches in flight on a dropped worker must be sent
// elsewhere.
//
// Thread safety: all methods may be called concurrently.
#ifndef RPGPE_SERVER_WORKER_REGISTRY_H_
#define RPGPE_SERVER_WORKER_REGISTRY_H_

#include <cstdint>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "server/clock.h"

namespace rpgpe {

struct WorkerEntry {
  std::string id;
  std::string address;
  int threads = 1;
  std::string name;
  int64_t registered_ms = 0;      // monotonic
  int64_t last_heartbeat_ms = 0;  // monotonic
  int64_t last_heartbeat_unix_ms = 0;
  int64_t batches_done = 0;
  int64_t batches_failed = 0;
  int64_t rollouts_done = 0;
};

class WorkerRegistry {
 public:
  // REQUIRES: heartbeat_timeout_ms > 0; clock outlives the registry.
  // Ids are id_prefix + a counter. A coordinator passes a prefix unique to
  // its process (see NewIncarnationPrefix) so that an id handed out before a
  // restart can never name a different worker after it.
  WorkerRegistry(Clock* clock, int64_t heartbeat_timeout_ms, std::string id_prefix = "w-");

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

  void RecordBatch(const std::string& id, bool ok, int64_t rollouts);

  // Called (outside the registry's lock) after every registration or drop.
  void SetChangeListener(std::function<void()> listener);

 private:
  void NotifyChange();

  Clock* const clock_;
  const int64_t heartbeat_timeout_ms_;
  const std::string id_prefix_;
  mutable std::mutex mu_;
  std::map<std::string, WorkerEntry> workers_;  // GUARDED_BY(mu_)
  int64_t next_id_ = 1;                         // GUARDED_BY(mu_)
  int64_t generation_ = 0;                      // GUARDED_BY(mu_)
  std::function<void()> listener_;              // GUARDED_BY(mu_)
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_WORKER_REGISTRY_H_
