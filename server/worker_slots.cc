#include "server/worker_slots.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "server/environment_catalog.h"

namespace rpgpe {

bool AnyEligibleOutside(const WorkerSlots& slots, const std::set<std::string>& avoid,
                        const EnvironmentInfo* environment) {
  const std::shared_ptr<const std::vector<WorkerEntry>> eligible = slots.Eligible(environment);
  for (const WorkerEntry& w : *eligible) {
    if (avoid.count(w.id) == 0) return true;
  }
  return false;
}

namespace {

// What OfferMatches reads of the wanted environment, each field
// length-prefixed (no field's text can pass for another's).
std::string EnvironmentKey(const EnvironmentInfo& e) {
  return absl::StrCat(e.name.size(), ":", e.name, e.version.size(), ":", e.version,
                      e.fingerprint.size(), ":", e.fingerprint, e.digest.size(), ":", e.digest);
}

}  // namespace

void RegistrySlots::RefreshLocked() const {
  std::shared_ptr<const std::vector<WorkerEntry>> available = registry_->AvailableShared();
  if (available == index_.available) return;
  Index index;
  index.available = std::move(available);
  for (int i = 0; i < static_cast<int>(index.available->size()); ++i) {
    const std::string& id = (*index.available)[i].id;
    index.position[id] = i;
    auto load = in_flight_.find(id);
    index.by_load.insert({load == in_flight_.end() ? 0 : load->second, i});
  }
  index_ = std::move(index);
}

const std::vector<bool>& RegistrySlots::OffersLocked(const std::string& key,
                                                     const EnvironmentInfo& environment) const {
  auto it = index_.offers.find(key);
  if (it != index_.offers.end()) return it->second;
  std::vector<bool> offers(index_.available->size());
  for (size_t i = 0; i < offers.size(); ++i) {
    const std::vector<EnvironmentInfo>& offered = *(*index_.available)[i].offers;
    offers[i] = std::any_of(offered.begin(), offered.end(),
                            [&](const EnvironmentInfo& o) { return OfferMatches(o, environment); });
  }
  return index_.offers.emplace(key, std::move(offers)).first->second;
}

std::shared_ptr<const std::vector<WorkerEntry>> RegistrySlots::Eligible(
    const EnvironmentInfo* environment) const {
  absl::MutexLock lock(&mu_);
  RefreshLocked();
  if (environment == nullptr || environment->name.empty()) return index_.available;
  const std::string key = EnvironmentKey(*environment);
  if (auto it = index_.eligible.find(key); it != index_.eligible.end()) return it->second;
  const std::vector<bool>& offers = OffersLocked(key, *environment);
  auto workers = std::make_shared<std::vector<WorkerEntry>>();
  for (size_t i = 0; i < offers.size(); ++i) {
    if (offers[i]) workers->push_back((*index_.available)[i]);
  }
  return index_.eligible.emplace(key, std::move(workers)).first->second;
}

std::optional<WorkerEntry> RegistrySlots::Reserve(const std::set<std::string>& avoid,
                                                  const EnvironmentInfo* environment) {
  absl::MutexLock lock(&mu_);
  RefreshLocked();
  const std::vector<bool>* offers = environment == nullptr || environment->name.empty()
                                        ? nullptr
                                        : &OffersLocked(EnvironmentKey(*environment), *environment);
  // The least loaded first (an idle worker when there is one), then the
  // registry's order: the first fit is the choice.
  for (auto it = index_.by_load.begin(); it != index_.by_load.end(); ++it) {
    const auto [load, i] = *it;
    if (load >= max_in_flight_) break;  // every worker after it is as full
    if (offers != nullptr && !(*offers)[i]) continue;
    const WorkerEntry& worker = (*index_.available)[i];
    if (avoid.count(worker.id) > 0) continue;
    index_.by_load.erase(it);
    index_.by_load.insert({load + 1, i});
    ++in_flight_[worker.id];
    return worker;
  }
  return std::nullopt;
}

bool RegistrySlots::OtherHostOffers(const std::string& host, const EnvironmentInfo* environment,
                                    const std::set<std::string>& except) const {
  const bool any = environment == nullptr || environment->name.empty();
  return registry_->OtherHostOffers(host, except, [&](const std::vector<EnvironmentInfo>& offered) {
    return any || std::any_of(offered.begin(), offered.end(), [&](const EnvironmentInfo& o) {
             return OfferMatches(o, *environment);
           });
  });
}

void RegistrySlots::Release(const std::string& worker_id) {
  absl::MutexLock lock(&mu_);
  auto it = in_flight_.find(worker_id);
  if (it == in_flight_.end()) return;
  const int load = it->second;
  if (load <= 1) {
    in_flight_.erase(it);
  } else {
    --it->second;
  }
  if (auto p = index_.position.find(worker_id); p != index_.position.end()) {
    index_.by_load.erase({load, p->second});
    index_.by_load.insert({load - 1, p->second});
  }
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
