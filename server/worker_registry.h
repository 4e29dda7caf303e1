// The coordinator's view of its rollout workers: one entry per open worker
// session, and the quarantine of identities that kept failing.
//
// A worker joins when its session says Hello (Add) and leaves when the
// session ends (Remove) or stays silent longer than the heartbeat timeout
// (ExpireStale, which also closes the session). Every change bumps a
// generation counter and runs the change listener, which is how the
// dispatcher learns that chunks in flight on a departed worker must be sent
// elsewhere.
//
// Quarantine: each attempt a worker fails counts against its identity (its
// client certificate's subject under mTLS, else "name@host": a reconnect
// cannot shed it); `quarantine_after` consecutive failures, with no answered
// chunk in between, quarantine the identity for `quarantine_ms`. Its workers
// stay listed but get no chunks (Available() leaves them out) until the time
// passes or Release().
//
// One job alone quarantines at most one identity: when every failure of an
// identity's current run comes from one job, and that job already caused the
// quarantine (still in force) of another identity, the identity is not
// quarantined; its failures keep counting, and a failure from any other job
// quarantines it. So a job whose rollouts fail everywhere (a slow or broken
// environment) costs the cluster one worker at most, while a worker that
// fails the chunks of two jobs is quarantined as before.
//
// Probation: an identity the registry has not seen verified starts on
// probation; each chunk of its that another identity's worker answered the
// same, bit for bit, counts (CreditVerified), and after `probation_chunks`
// of them it is in good standing. Batch evaluations send a probationer's
// answers to a second worker before accepting them (batch_evaluation.h), and
// the catalog counts identities in good standing (environment_catalog.h).
// Standing is kept per identity, across reconnects, for the coordinator's
// lifetime; a quarantine resets it.
//
// Operators: Quarantine() by identity or worker id, Evict() (quarantine and
// close the session), Release().
//
// StartExpiry() runs ExpireStale() on a background thread, five times per
// heartbeat timeout, until StopExpiry() or destruction.
//
// Thread safety: all methods may be called concurrently.
#ifndef RPGPE_SERVER_WORKER_REGISTRY_H_
#define RPGPE_SERVER_WORKER_REGISTRY_H_

#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "server/clock.h"
#include "server/worker_channel.h"
#include "service/worker_info.h"

namespace rpgpe {

// A live worker: what is reported of it, the registry's clocks, and its
// session.
struct WorkerEntry : WorkerInfo {
  int64_t registered_ms = 0;      // monotonic
  int64_t last_heartbeat_ms = 0;  // monotonic: the last message on its session
  std::shared_ptr<WorkerChannel> channel;
  // The descriptors its hello announced; shared and never changed, so that
  // copying an entry (the dispatcher does, per chunk) copies no descriptor.
  std::shared_ptr<const std::vector<EnvironmentInfo>> offers =
      std::make_shared<const std::vector<EnvironmentInfo>>();
};

struct WorkerRegistryOptions {
  int64_t heartbeat_timeout_ms = 5000;  // > 0
  int quarantine_after = 3;             // consecutive failures; >= 1
  int64_t quarantine_ms = 600'000;      // how long a quarantine lasts; > 0
  // Verified chunks a new identity owes before unverified work; 0: none
  // (every identity in good standing). The coordinator's default is 3.
  int probation_chunks = 0;
  // How long a worker that left is remembered for OtherHostOffers (its
  // host, what it offered): long enough that a worker killed, cut off or
  // restarted for a while still counts as a verifier to wait for; short
  // enough that a host drained for good is forgotten. >= 0.
  int64_t host_memory_ms = 60'000;
};

// The host of a worker's peer address: "10.0.0.5:41234" -> "10.0.0.5",
// "[::1]:4000" -> "[::1]" (the address unchanged when it ends in no port).
std::string PeerHost(const std::string& address);

class WorkerRegistry {
 public:
  // `clock` outlives the registry. Ids are id_prefix + a counter; a
  // coordinator passes a prefix unique to its process (NewIncarnationPrefix)
  // so that an id handed out before a restart never names another worker.
  WorkerRegistry(Clock* clock, WorkerRegistryOptions options, std::string id_prefix = "w-");
  ~WorkerRegistry();  // StopExpiry()

  // "w-XXXXXXXX-": 32 random bits in hex, fresh for each call.
  static std::string NewIncarnationPrefix();

  void StartExpiry();
  void StopExpiry();

  // Adds the worker of a new session and returns its id. `hello`'s strings
  // must already be sanitised (the session does).
  std::string Add(const WorkerHello& hello, const std::string& peer_address,
                  const std::string& identity, std::shared_ptr<WorkerChannel> channel);
  // Records a message from the worker (its liveness). NotFound when unknown.
  absl::Status Touch(const std::string& id);
  // Drops a worker (no-op when unknown) and logs why. Does not close its
  // session (the caller does, or the session ended already).
  void Remove(const std::string& id, const std::string& reason);
  // Drops and closes every worker silent for longer than the timeout.
  // Returns the ids dropped.
  std::vector<std::string> ExpireStale();

  bool Contains(const std::string& id) const;
  std::optional<WorkerEntry> Get(const std::string& id) const;
  // Every live worker, quarantined ones included (with their quarantine).
  std::vector<WorkerEntry> List() const;
  // The live workers that may get chunks (not quarantined).
  std::vector<WorkerEntry> Available() const;
  // The same list, shared and immutable: the same object (nothing copied)
  // until who is live or available changes (generation() moves, or a
  // quarantine ends), so that dispatching a chunk copies no registry. Its
  // entries are as of the list's making (heartbeat times and counters
  // move on without it: Get and List have them).
  std::shared_ptr<const std::vector<WorkerEntry>> AvailableShared() const;
  int64_t generation() const;

  // The catalog: what live workers offer, one entry per (name, version,
  // fingerprint) with the workers that offer it, sorted by those three.
  // Quarantined workers count only with `include_quarantined`.
  std::vector<EnvironmentOffer> Catalog(bool include_quarantined = true) const;
  // The same catalog, shared: made once per registry change (and quarantine
  // end, as AvailableShared), so resolving a job against the offers copies
  // no registry and holds its lock only for a pointer.
  std::shared_ptr<const std::vector<EnvironmentOffer>> CatalogShared(
      bool include_quarantined = true) const;

  // Credits a chunk answered by worker `id` (`rollouts` samples), which also
  // resets its identity's consecutive failures; or counts an attempt that
  // failed on it (use RecordFailure for one that is its fault). No-op for an
  // unknown id.
  void RecordChunk(const std::string& id, bool ok, int64_t rollouts);
  // An attempt of job `job_id` that failed because of the worker: one more
  // consecutive failure of its identity (see the one-job rule above); true
  // when that quarantined it.
  bool RecordFailure(const std::string& id, const std::string& job_id, const std::string& reason);
  // Quarantines the identity of worker `id` at once (e.g. it disagreed with
  // two other workers on the same chunk). No-op for an unknown id.
  void Quarantine(const std::string& id, const std::string& reason);
  // An operator's quarantine of `identity_or_id` (a live worker's id, or an
  // identity, live or not) for `duration_ms` (0: quarantine_ms). Returns
  // the identity quarantined; InvalidArgument naming `worker` when it is
  // empty, `duration_ms` when negative.
  absl::StatusOr<std::string> QuarantineIdentity(const std::string& identity_or_id,
                                                 const std::string& reason, int64_t duration_ms);
  // Quarantines the identity of live worker `id` (as QuarantineIdentity) and
  // ends its session; its chunks in flight go elsewhere. A reconnect under
  // the same identity gets no chunks until the quarantine ends or is
  // released. NotFound naming `worker` for an unknown id.
  absl::StatusOr<std::string> Evict(const std::string& id, const std::string& reason,
                                    int64_t duration_ms);

  // Probation: whether worker `id`'s identity still owes verified chunks
  // (false for an unknown id); and one more chunk of worker `id` verified by
  // worker `verifier_id`, counted only when both are live and of different
  // identities.
  bool OnProbation(const std::string& id) const;
  void CreditVerified(const std::string& id, const std::string& verifier_id);
  // Whether a worker of another host than `host` (PeerHost of its address),
  // its id not in `except`, whose offers satisfy `offers_wanted` is live
  // (and available, or quarantined for less than host_memory_ms more) or
  // left less than host_memory_ms ago (and not quarantined for longer): a
  // verification of an answer from `host` could come from another machine,
  // now or soon, so two answers of `host` alone must not verify each other
  // (BatchEvaluation). O(1) while every worker live and remembered is of
  // `host` (one machine); else O(workers live and remembered) under the
  // lock, no copy.
  bool OtherHostOffers(
      const std::string& host, const std::set<std::string>& except,
      const std::function<bool(const std::vector<EnvironmentInfo>&)>& offers_wanted) const;
  bool IsQuarantined(const std::string& id) const;
  // Lifts the quarantine of `identity_or_id` (an identity, or a live
  // worker's id); returns the identities released (empty: none was).
  std::vector<std::string> Release(const std::string& identity_or_id);
  // Quarantined identities, whether or not a worker of theirs is live.
  std::vector<QuarantineInfo> Quarantined() const;

  // Called (outside the registry's lock) after every change of who is live
  // or available.
  void SetChangeListener(std::function<void()> listener);

  // For /metrics: quarantines begun since the registry started (one more
  // each time an identity is quarantined, or its quarantine renewed).
  int64_t quarantines_total() const;

 private:
  struct Quarantined_ {
    std::string reason;
    int64_t until_monotonic_ms = 0;
    int64_t until_unix_ms = 0;
    // The one job whose failures alone caused it ("" otherwise: several
    // jobs, a direct Quarantine, or a hello).
    std::string sole_job;
  };
  // An identity's current run of consecutive failures.
  struct FailureRun {
    int count = 0;
    std::set<std::string> jobs;  // the jobs whose attempts failed in it
  };

  void NotifyChange();
  // Drops quarantines whose time has passed; true when any was.
  bool ExpireQuarantines() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  bool QuarantinedLocked(const std::string& identity) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Whether job `job_id` alone caused a quarantine still in force.
  bool SoleCauseOfQuarantineLocked(const std::string& job_id) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void QuarantineLocked(const std::string& identity, const std::string& reason,
                        int64_t duration_ms = 0) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  int ProbationRemainingLocked(const std::string& identity) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  WorkerEntry Report(const WorkerEntry& entry) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  Clock* const clock_;
  const WorkerRegistryOptions options_;
  const std::string id_prefix_;
  mutable absl::Mutex mu_;
  std::map<std::string, WorkerEntry> workers_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, FailureRun> consecutive_failures_ ABSL_GUARDED_BY(mu_);  // by identity
  std::map<std::string, Quarantined_> quarantined_ ABSL_GUARDED_BY(mu_);         // by identity
  std::map<std::string, int> verified_chunks_ ABSL_GUARDED_BY(mu_);              // by identity
  // Workers that left, oldest first, for OtherHostOffers: dropped once
  // older than host_memory_ms (when one leaves, and when asked).
  struct Departed {
    std::string id, identity, host;
    std::shared_ptr<const std::vector<EnvironmentInfo>> offers;
    int64_t left_ms = 0;  // monotonic
  };
  mutable std::deque<Departed> departed_ ABSL_GUARDED_BY(mu_);
  // Live workers by host (PeerHost of their address): OtherHostOffers's
  // shortcut on one machine.
  std::map<std::string, int> live_hosts_ ABSL_GUARDED_BY(mu_);
  void CountHostLocked(const WorkerEntry& entry, int delta) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Whether `identity` is quarantined until host_memory_ms from `now` or
  // later.
  bool QuarantinedBeyondMemoryLocked(const std::string& identity, int64_t now) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void RememberDepartedLocked(const WorkerEntry& entry) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void ForgetOldDeparturesLocked(int64_t now) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  int64_t next_id_ ABSL_GUARDED_BY(mu_) = 1;
  int64_t generation_ ABSL_GUARDED_BY(mu_) = 0;
  // AvailableShared's list, of generation available_generation_, good until
  // the first quarantine ends (monotonic ms).
  mutable std::shared_ptr<const std::vector<WorkerEntry>> available_ ABSL_GUARDED_BY(mu_);
  mutable int64_t available_generation_ ABSL_GUARDED_BY(mu_) = -1;
  mutable int64_t available_until_ms_ ABSL_GUARDED_BY(mu_) = 0;
  // CatalogShared's catalogs ([include_quarantined]), as available_.
  struct CachedCatalog {
    std::shared_ptr<const std::vector<EnvironmentOffer>> offers;
    int64_t generation = -1;
    int64_t until_ms = 0;
  };
  mutable CachedCatalog catalogs_[2] ABSL_GUARDED_BY(mu_);
  // The monotonic time of the first quarantine to end after `now`.
  int64_t FirstQuarantineEndLocked(int64_t now) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  int64_t quarantines_total_ ABSL_GUARDED_BY(mu_) = 0;
  std::function<void()> listener_ ABSL_GUARDED_BY(mu_);

  absl::Mutex expiry_mu_;
  bool expiry_stopping_ ABSL_GUARDED_BY(expiry_mu_) = false;
  std::thread expiry_thread_;  // joinable while expiry runs
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_WORKER_REGISTRY_H_
