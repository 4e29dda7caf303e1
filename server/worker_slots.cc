#include "server/worker_slots.h"

#include <algorithm>
#include <limits>

#include "server/environment_catalog.h"

namespace rpgpe {

bool AnyEligibleOutside(const WorkerSlots& slots, const std::set<std::string>& avoid,
                        const EnvironmentInfo* environment) {
  for (const WorkerEntry& w : slots.Eligible(environment)) {
    if (avoid.count(w.id) == 0) return true;
  }
  return false;
}

std::vector<WorkerEntry> RegistrySlots::Eligible(const EnvironmentInfo* environment) const {
  std::vector<WorkerEntry> workers = registry_->Available();
  if (environment == nullptr || environment->name.empty()) return workers;
  std::erase_if(workers, [environment](const WorkerEntry& w) {
    return std::none_of(
        w.offers->begin(), w.offers->end(),
        [environment](const EnvironmentInfo& o) { return OfferMatches(o, *environment); });
  });
  return workers;
}

std::optional<WorkerEntry> RegistrySlots::Reserve(const std::set<std::string>& avoid,
                                                  const EnvironmentInfo* environment) {
  std::vector<WorkerEntry> workers = Eligible(environment);
  absl::MutexLock lock(&mu_);
  const WorkerEntry* best = nullptr;
  int best_load = std::numeric_limits<int>::max();
  for (const WorkerEntry& w : workers) {
    if (avoid.count(w.id) > 0) continue;
    auto it = in_flight_.find(w.id);  // find: idle workers stay out of the map
    const int load = it == in_flight_.end() ? 0 : it->second;
    if (load >= max_in_flight_) continue;
    if (load < best_load) {
      best = &w;
      best_load = load;
      if (load == 0) break;  // nothing beats an idle worker
    }
  }
  if (best == nullptr) return std::nullopt;
  ++in_flight_[best->id];
  return *best;
}

void RegistrySlots::Release(const std::string& worker_id) {
  absl::MutexLock lock(&mu_);
  auto it = in_flight_.find(worker_id);
  if (it == in_flight_.end()) return;
  if (--it->second <= 0) in_flight_.erase(it);
}

bool RegistrySlots::Usable(const std::string& worker_id) const {
  return registry_->Contains(worker_id) && !registry_->IsQuarantined(worker_id);
}

void RegistrySlots::Credit(const std::string& worker_id, int64_t samples) {
  registry_->RecordChunk(worker_id, true, samples);
}

void RegistrySlots::Blame(const std::string& worker_id, const std::string& job_id,
                          const std::string& reason) {
  registry_->RecordChunk(worker_id, false, 0);
  registry_->RecordFailure(worker_id, job_id, reason);
}

void RegistrySlots::Quarantine(const std::string& worker_id, const std::string& reason) {
  registry_->Quarantine(worker_id, reason);
}

bool RegistrySlots::OnProbation(const std::string& worker_id) const {
  return registry_->OnProbation(worker_id);
}

void RegistrySlots::Verified(const std::string& worker_id, const std::string& verifier_id) {
  registry_->CreditVerified(worker_id, verifier_id);
}

}  // namespace rpgpe
