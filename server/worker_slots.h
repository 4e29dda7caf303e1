// The workers a batch evaluation may send chunks to, as the evaluation sees
// them: who is eligible, attempt slots on them (attempts in flight per
// worker, bounded), and the verdicts on what they answered.
//
// WorkerSlots is the seam between a BatchEvaluation (batch_evaluation.h)
// and the worker registry: RegistrySlots (below) is the real one, shared by
// every evaluation of a Dispatcher; tests pass a fake to drive an
// evaluation against a pool of their making (tests/batch_evaluation_test.cc).
//
//   RegistrySlots slots(&registry, /*max_in_flight_per_worker=*/2);
//   if (std::optional<WorkerEntry> w = slots.Reserve(/*avoid=*/{}, nullptr)) {
//     ... send an attempt to *w; when it finished:
//     slots.Release(w->id);
//   }
//
// Thread safety: every implementation may be called concurrently (many
// evaluations share one).
#ifndef RPGPE_SERVER_WORKER_SLOTS_H_
#define RPGPE_SERVER_WORKER_SLOTS_H_

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "server/worker_registry.h"
#include "service/worker_info.h"

namespace rpgpe {

class WorkerSlots {
 public:
  virtual ~WorkerSlots() = default;

  // The available (live, not quarantined) workers that can run
  // `environment` (all of them when it is null or unnamed), as a shared,
  // immutable list. Hold the pointer while reading the list (a range-for
  // over `*slots.Eligible(e)` would read a list already freed).
  virtual std::shared_ptr<const std::vector<WorkerEntry>> Eligible(
      const EnvironmentInfo* environment) const = 0;
  // Reserves an attempt slot on an eligible worker not in `avoid`: the
  // first idle one, else the least loaded below the per-worker limit.
  // nullopt when every such worker is full (or there is none). Each
  // reservation is given back with exactly one Release.
  virtual std::optional<WorkerEntry> Reserve(const std::set<std::string>& avoid,
                                             const EnvironmentInfo* environment) = 0;
  virtual void Release(const std::string& worker_id) = 0;

  // Bumped whenever who is live or available changes.
  virtual int64_t generation() const = 0;
  // Whether attempts on `worker_id` may go on: it is live and not
  // quarantined (false: abandon them).
  virtual bool Usable(const std::string& worker_id) const = 0;

  // Verdicts. An answer accepted from the worker (`samples` of them); an
  // attempt of job `job_id` that failed by the worker's fault (counts
  // towards its quarantine, WorkerRegistry::RecordFailure); a worker caught
  // answering wrongly (quarantined at once). No-ops for a worker that left.
  virtual void Credit(const std::string& worker_id, int64_t samples) = 0;
  virtual void Blame(const std::string& worker_id, const std::string& job_id,
                     const std::string& reason) = 0;
  virtual void Quarantine(const std::string& worker_id, const std::string& reason) = 0;

  // Probation (worker_registry.h): whether `worker_id`'s answers need a
  // second worker's before they are accepted; and that its answer was
  // verified: `verifier_id` answered the same (counts when the two are of
  // different identities).
  virtual bool OnProbation(const std::string& /*worker_id*/) const { return false; }
  virtual void Verified(const std::string& /*worker_id*/, const std::string& /*verifier_id*/) {}

  // Whether a worker of another host than `host`, not in `except`, that
  // offers `environment` (any, when null or unnamed) is live (not
  // quarantined for long) or left a short while ago
  // (WorkerRegistry::OtherHostOffers): then two answers from `host` do not
  // verify each other. False on one machine.
  virtual bool OtherHostOffers(const std::string& /*host*/, const EnvironmentInfo* /*environment*/,
                               const std::set<std::string>& /*except*/) const {
    return false;
  }
};

// Whether an eligible worker outside `avoid` exists (busy or not).
bool AnyEligibleOutside(const WorkerSlots& slots, const std::set<std::string>& avoid,
                        const EnvironmentInfo* environment);

// The registry's workers, at most `max_in_flight_per_worker` attempts each.
// The registry's workers as slots. Nothing is copied per chunk: the
// registry's shared list of available workers (AvailableShared) is indexed
// once per change of it, by each worker's attempts in flight, so Reserve
// takes O(log W) (plus the workers it skips: avoided ones, and with
// workers of mixed environments those that do not offer the chunk's), and
// Eligible returns a list made once per environment and change.
class RegistrySlots final : public WorkerSlots {
 public:
  // `registry` outlives the slots.
  RegistrySlots(WorkerRegistry* registry, int max_in_flight_per_worker)
      : registry_(registry), max_in_flight_(max_in_flight_per_worker) {}

  std::shared_ptr<const std::vector<WorkerEntry>> Eligible(
      const EnvironmentInfo* environment) const override;
  std::optional<WorkerEntry> Reserve(const std::set<std::string>& avoid,
                                     const EnvironmentInfo* environment) override;
  void Release(const std::string& worker_id) override;
  int64_t generation() const override { return registry_->generation(); }
  bool Usable(const std::string& worker_id) const override;
  void Credit(const std::string& worker_id, int64_t samples) override;
  void Blame(const std::string& worker_id, const std::string& job_id,
             const std::string& reason) override;
  void Quarantine(const std::string& worker_id, const std::string& reason) override;
  bool OnProbation(const std::string& worker_id) const override;
  void Verified(const std::string& worker_id, const std::string& verifier_id) override;
  bool OtherHostOffers(const std::string& host, const EnvironmentInfo* environment,
                       const std::set<std::string>& except) const override;

 private:
  // What Reserve and Eligible read, for one list of the registry's.
  struct Index {
    std::shared_ptr<const std::vector<WorkerEntry>> available;  // never null once refreshed
    std::map<std::string, int> position;                        // worker id -> index in it
    std::set<std::pair<int, int>> by_load;  // (attempts in flight, index): every worker
    // By environment (EnvironmentKey): which indices offer it, and they.
    std::map<std::string, std::vector<bool>> offers;
    std::map<std::string, std::shared_ptr<const std::vector<WorkerEntry>>> eligible;
  };
  // index_ for the registry's current list (rebuilt when it changed).
  void RefreshLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // index_.offers for `environment` (named; `key` its EnvironmentKey), made
  // on first use.
  const std::vector<bool>& OffersLocked(const std::string& key,
                                        const EnvironmentInfo& environment) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  WorkerRegistry* const registry_;
  const int max_in_flight_;
  mutable absl::Mutex mu_;
  mutable Index index_ ABSL_GUARDED_BY(mu_);
  // Worker id -> attempts in flight (> 0); also of workers no longer listed,
  // until their attempts are released.
  std::map<std::string, int> in_flight_ ABSL_GUARDED_BY(mu_);
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_WORKER_SLOTS_H_
