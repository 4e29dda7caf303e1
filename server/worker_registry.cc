#include "server/worker_registry.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <limits>
#include <random>
#include <tuple>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/text.h"

namespace rpgpe {

std::string PeerHost(const std::string& address) {
  const size_t colon = address.rfind(':');
  if (colon == std::string::npos || colon == 0 || colon + 1 == address.size()) return address;
  for (size_t i = colon + 1; i < address.size(); ++i) {
    if (address[i] < '0' || address[i] > '9') return address;
  }
  return address.substr(0, colon);
}

WorkerRegistry::WorkerRegistry(Clock* clock, WorkerRegistryOptions options, std::string id_prefix)
    : clock_(clock), options_(options), id_prefix_(std::move(id_prefix)) {}

WorkerRegistry::~WorkerRegistry() { StopExpiry(); }

void WorkerRegistry::StartExpiry() {
  if (expiry_thread_.joinable()) return;
  {
    absl::MutexLock lock(&expiry_mu_);
    expiry_stopping_ = false;
  }
  expiry_thread_ = std::thread([this] {
    const absl::Duration period =
        absl::Milliseconds(std::max<int64_t>(5, options_.heartbeat_timeout_ms / 5));
    absl::MutexLock lock(&expiry_mu_);
    while (!expiry_mu_.AwaitWithTimeout(absl::Condition(&expiry_stopping_), period)) {
      expiry_mu_.Unlock();
      ExpireStale();
      expiry_mu_.Lock();
    }
  });
}

void WorkerRegistry::StopExpiry() {
  if (!expiry_thread_.joinable()) return;
  {
    absl::MutexLock lock(&expiry_mu_);
    expiry_stopping_ = true;
  }
  expiry_thread_.join();
}

std::string WorkerRegistry::NewIncarnationPrefix() {
  std::random_device device;
  return absl::StrFormat("w-%08x-", static_cast<uint32_t>(device()));
}

std::string WorkerRegistry::Add(const WorkerHello& hello, const std::string& peer_address,
                                const std::string& identity,
                                std::shared_ptr<WorkerChannel> channel) {
  std::string id;
  bool quarantined = false;
  {
    absl::MutexLock lock(&mu_);
    id = absl::StrCat(id_prefix_, next_id_++);
    WorkerEntry entry;
    entry.id = id;
    entry.address = peer_address;
    entry.threads = std::max(1, hello.threads);
    entry.name = hello.name;
    entry.version = hello.version;
    entry.identity = identity;
    entry.offers = std::make_shared<const std::vector<EnvironmentInfo>>(hello.environments);
    for (const EnvironmentInfo& e : hello.environments) {
      entry.environments.push_back(absl::StrCat(e.name, "@", e.version));
    }
    entry.registered_ms = clock_->MonotonicMs();
    entry.last_heartbeat_ms = entry.registered_ms;
    entry.last_heartbeat_unix_ms = clock_->NowUnixMs();
    entry.channel = std::move(channel);
    CountHostLocked(entry, +1);
    workers_[id] = std::move(entry);
    quarantined = QuarantinedLocked(identity);
    ++generation_;
  }
  spdlog::info("worker {} joined: {} from {} ({} threads, rpgpe {}){}", id, hello.name,
               peer_address, hello.threads, hello.version,
               quarantined ? " [its identity is quarantined: it gets no chunks]" : "");
  NotifyChange();
  return id;
}

absl::Status WorkerRegistry::Touch(const std::string& id) {
  absl::MutexLock lock(&mu_);
  auto it = workers_.find(id);
  if (it == workers_.end()) {
    return absl::NotFoundError(absl::StrCat("worker '", id, "' is not registered"));
  }
  it->second.last_heartbeat_ms = clock_->MonotonicMs();
  it->second.last_heartbeat_unix_ms = clock_->NowUnixMs();
  return absl::OkStatus();
}

void WorkerRegistry::Remove(const std::string& id, const std::string& reason) {
  std::string name;
  {
    absl::MutexLock lock(&mu_);
    auto it = workers_.find(id);
    if (it == workers_.end()) return;
    name = it->second.name;
    RememberDepartedLocked(it->second);
    CountHostLocked(it->second, -1);
    workers_.erase(it);
    ++generation_;
  }
  spdlog::warn("worker {} ({}) left: {}", id, name, reason);
  NotifyChange();
}

void WorkerRegistry::CountHostLocked(const WorkerEntry& entry, int delta) {
  const std::string host = PeerHost(entry.address);
  auto it = live_hosts_.emplace(host, 0).first;
  it->second += delta;
  if (it->second <= 0) live_hosts_.erase(it);
}

void WorkerRegistry::RememberDepartedLocked(const WorkerEntry& entry) {
  const int64_t now = clock_->MonotonicMs();
  ForgetOldDeparturesLocked(now);
  departed_.push_back({entry.id, entry.identity, PeerHost(entry.address), entry.offers, now});
}

void WorkerRegistry::ForgetOldDeparturesLocked(int64_t now) const {
  while (!departed_.empty() && now - departed_.front().left_ms >= options_.host_memory_ms) {
    departed_.pop_front();
  }
}

bool WorkerRegistry::QuarantinedBeyondMemoryLocked(const std::string& identity, int64_t now) const {
  auto q = quarantined_.find(identity);
  return q != quarantined_.end() && q->second.until_monotonic_ms - now >= options_.host_memory_ms;
}

bool WorkerRegistry::OtherHostOffers(
    const std::string& host, const std::set<std::string>& except,
    const std::function<bool(const std::vector<EnvironmentInfo>&)>& offers_wanted) const {
  absl::MutexLock lock(&mu_);
  const int64_t now = clock_->MonotonicMs();
  ForgetOldDeparturesLocked(now);
  const bool live_elsewhere =
      live_hosts_.size() > 1 || (live_hosts_.size() == 1 && live_hosts_.begin()->first != host);
  if (live_elsewhere) {
    for (const auto& [id, entry] : workers_) {
      if (except.count(id) > 0 || PeerHost(entry.address) == host ||
          !offers_wanted(*entry.offers)) {
        continue;
      }
      // Quarantined for longer than the memory (caught lying, say): not a
      // verifier to wait for.
      if (QuarantinedBeyondMemoryLocked(entry.identity, now)) continue;
      return true;
    }
  }
  for (const Departed& d : departed_) {
    if (d.host == host || except.count(d.id) > 0 || !offers_wanted(*d.offers)) continue;
    if (QuarantinedBeyondMemoryLocked(d.identity, now)) continue;
    return true;
  }
  return false;
}

std::vector<std::string> WorkerRegistry::ExpireStale() {
  std::vector<WorkerEntry> dropped;
  bool released = false;
  {
    absl::MutexLock lock(&mu_);
    const int64_t now = clock_->MonotonicMs();
    for (auto it = workers_.begin(); it != workers_.end();) {
      if (now - it->second.last_heartbeat_ms > options_.heartbeat_timeout_ms) {
        RememberDepartedLocked(it->second);
        CountHostLocked(it->second, -1);
        dropped.push_back(std::move(it->second));
        it = workers_.erase(it);
      } else {
        ++it;
      }
    }
    released = ExpireQuarantines();
    if (!dropped.empty() || released) ++generation_;
  }
  std::vector<std::string> ids;
  for (WorkerEntry& w : dropped) {
    const std::string reason =
        absl::StrCat("no message for more than ", options_.heartbeat_timeout_ms, " ms");
    spdlog::warn("worker {} ({}) left: {}", w.id, w.name, reason);
    if (w.channel) w.channel->Close(reason);
    ids.push_back(w.id);
  }
  if (!ids.empty() || released) NotifyChange();
  return ids;
}

bool WorkerRegistry::ExpireQuarantines() {
  const int64_t now = clock_->MonotonicMs();
  bool any = false;
  for (auto it = quarantined_.begin(); it != quarantined_.end();) {
    if (it->second.until_monotonic_ms <= now) {
      spdlog::info("quarantine of {} ended", it->first);
      consecutive_failures_.erase(it->first);
      it = quarantined_.erase(it);
      any = true;
    } else {
      ++it;
    }
  }
  return any;
}

bool WorkerRegistry::QuarantinedLocked(const std::string& identity) const {
  auto it = quarantined_.find(identity);
  return it != quarantined_.end() && it->second.until_monotonic_ms > clock_->MonotonicMs();
}

WorkerEntry WorkerRegistry::Report(const WorkerEntry& entry) const {
  WorkerEntry out = entry;
  auto f = consecutive_failures_.find(entry.identity);
  out.consecutive_failures = f == consecutive_failures_.end() ? 0 : f->second.count;
  out.quarantined = QuarantinedLocked(entry.identity);
  out.probation_remaining = ProbationRemainingLocked(entry.identity);
  if (out.quarantined) {
    const Quarantined_& q = quarantined_.at(entry.identity);
    out.quarantine_reason = q.reason;
    out.quarantined_until_unix_ms = q.until_unix_ms;
  }
  return out;
}

std::vector<EnvironmentOffer> WorkerRegistry::Catalog(bool include_quarantined) const {
  return *CatalogShared(include_quarantined);
}

int64_t WorkerRegistry::FirstQuarantineEndLocked(int64_t now) const {
  int64_t until = std::numeric_limits<int64_t>::max();
  for (const auto& [identity, q] : quarantined_) {
    if (q.until_monotonic_ms > now) until = std::min(until, q.until_monotonic_ms);
  }
  return until;
}

std::shared_ptr<const std::vector<EnvironmentOffer>> WorkerRegistry::CatalogShared(
    bool include_quarantined) const {
  absl::MutexLock lock(&mu_);
  const int64_t now = clock_->MonotonicMs();
  CachedCatalog& cached = catalogs_[include_quarantined ? 1 : 0];
  if (cached.offers != nullptr && cached.generation == generation_ && now < cached.until_ms) {
    return cached.offers;
  }
  using Build = std::tuple<std::string, std::string, std::string, std::string>;
  std::map<Build, EnvironmentOffer> offers;
  std::map<Build, std::set<std::string>> identities;
  for (const auto& [id, entry] : workers_) {
    if (!include_quarantined && QuarantinedLocked(entry.identity)) continue;
    for (const EnvironmentInfo& e : *entry.offers) {
      const Build build{e.name, e.version, e.fingerprint, e.digest};
      EnvironmentOffer& offer = offers[build];
      if (offer.worker_ids.empty()) offer.descriptor = e;
      offer.worker_ids.push_back(id);
      offer.worker_names.push_back(entry.name);
      identities[build].insert(entry.identity);
    }
  }
  auto out = std::make_shared<std::vector<EnvironmentOffer>>();
  out->reserve(offers.size());
  for (auto& [build, offer] : offers) {
    for (const std::string& identity : identities[build]) {
      offer.identities.push_back(identity);
      if (ProbationRemainingLocked(identity) == 0) ++offer.identities_in_good_standing;
    }
    out->push_back(std::move(offer));
  }
  // Probation and membership change with the generation; a quarantine's end
  // does not bump it at once (ExpireStale does, later).
  cached = CachedCatalog{std::move(out), generation_, FirstQuarantineEndLocked(now)};
  return cached.offers;
}

bool WorkerRegistry::Contains(const std::string& id) const {
  absl::MutexLock lock(&mu_);
  return workers_.count(id) > 0;
}

std::optional<WorkerEntry> WorkerRegistry::Get(const std::string& id) const {
  absl::MutexLock lock(&mu_);
  auto it = workers_.find(id);
  if (it == workers_.end()) return std::nullopt;
  return Report(it->second);
}

std::vector<WorkerEntry> WorkerRegistry::List() const {
  absl::MutexLock lock(&mu_);
  std::vector<WorkerEntry> out;
  out.reserve(workers_.size());
  for (const auto& [id, entry] : workers_) out.push_back(Report(entry));
  return out;
}

std::vector<WorkerEntry> WorkerRegistry::Available() const { return *AvailableShared(); }

std::shared_ptr<const std::vector<WorkerEntry>> WorkerRegistry::AvailableShared() const {
  absl::MutexLock lock(&mu_);
  const int64_t now = clock_->MonotonicMs();
  if (available_ != nullptr && available_generation_ == generation_ && now < available_until_ms_) {
    return available_;
  }
  auto out = std::make_shared<std::vector<WorkerEntry>>();
  out->reserve(workers_.size());
  for (const auto& [id, entry] : workers_) {
    if (!QuarantinedLocked(entry.identity)) out->push_back(entry);
  }
  // A quarantine that ends makes its workers available without a new
  // generation (ExpireStale bumps it later): the list is good until then.
  available_ = std::move(out);
  available_generation_ = generation_;
  available_until_ms_ = FirstQuarantineEndLocked(now);
  return available_;
}

int64_t WorkerRegistry::generation() const {
  absl::MutexLock lock(&mu_);
  return generation_;
}

void WorkerRegistry::RecordChunk(const std::string& id, bool ok, int64_t rollouts) {
  absl::MutexLock lock(&mu_);
  auto it = workers_.find(id);
  if (it == workers_.end()) return;
  if (ok) {
    ++it->second.chunks_done;
    it->second.rollouts_done += rollouts;
    consecutive_failures_.erase(it->second.identity);
  } else {
    ++it->second.chunks_failed;
  }
}

bool WorkerRegistry::RecordFailure(const std::string& id, const std::string& job_id,
                                   const std::string& reason) {
  bool quarantined = false;
  {
    absl::MutexLock lock(&mu_);
    auto it = workers_.find(id);
    if (it == workers_.end()) return false;
    const std::string& identity = it->second.identity;
    FailureRun& run = consecutive_failures_[identity];
    ++run.count;
    run.jobs.insert(job_id);
    if (run.count >= options_.quarantine_after && !QuarantinedLocked(identity)) {
      const std::string sole_job = run.jobs.size() == 1 ? job_id : "";
      if (!sole_job.empty() && SoleCauseOfQuarantineLocked(sole_job)) {
        spdlog::warn(
            "worker identity {} not quarantined after {} consecutive failures: they all come "
            "from job {}, which already has a worker quarantined (a failure in another job "
            "would quarantine it); last: {}",
            identity, run.count, sole_job, reason);
      } else {
        QuarantineLocked(identity,
                         absl::StrCat(run.count, " consecutive failures; last: ", reason));
        quarantined_[identity].sole_job = sole_job;
        quarantined = true;
        ++generation_;
      }
    }
  }
  if (quarantined) NotifyChange();
  return quarantined;
}

bool WorkerRegistry::SoleCauseOfQuarantineLocked(const std::string& job_id) const {
  for (const auto& [identity, q] : quarantined_) {
    if (q.sole_job == job_id && q.until_monotonic_ms > clock_->MonotonicMs()) return true;
  }
  return false;
}

int64_t WorkerRegistry::quarantines_total() const {
  absl::MutexLock lock(&mu_);
  return quarantines_total_;
}

void WorkerRegistry::QuarantineLocked(const std::string& identity, const std::string& reason,
                                      int64_t duration_ms) {
  if (duration_ms <= 0) duration_ms = options_.quarantine_ms;
  ++quarantines_total_;
  Quarantined_& q = quarantined_[identity];
  q.reason = reason;
  q.sole_job.clear();
  q.until_monotonic_ms = clock_->MonotonicMs() + duration_ms;
  q.until_unix_ms = clock_->NowUnixMs() + duration_ms;
  // A quarantined identity starts its probation again.
  verified_chunks_.erase(identity);
  spdlog::warn("worker identity {} quarantined for {} ms: {}", identity, duration_ms, reason);
}

int WorkerRegistry::ProbationRemainingLocked(const std::string& identity) const {
  auto it = verified_chunks_.find(identity);
  const int verified = it == verified_chunks_.end() ? 0 : it->second;
  return std::max(0, options_.probation_chunks - verified);
}

bool WorkerRegistry::OnProbation(const std::string& id) const {
  absl::MutexLock lock(&mu_);
  auto it = workers_.find(id);
  return it != workers_.end() && ProbationRemainingLocked(it->second.identity) > 0;
}

void WorkerRegistry::CreditVerified(const std::string& id, const std::string& verifier_id) {
  bool standing = false;
  std::string identity;
  {
    absl::MutexLock lock(&mu_);
    auto it = workers_.find(id);
    auto verifier = workers_.find(verifier_id);
    if (it == workers_.end() || verifier == workers_.end() ||
        verifier->second.identity == it->second.identity) {
      return;
    }
    identity = it->second.identity;
    if (ProbationRemainingLocked(identity) == 0) return;
    standing = ++verified_chunks_[identity] >= options_.probation_chunks;
    if (standing) ++generation_;
  }
  if (standing) {
    spdlog::info("worker identity {} is in good standing: {} of its chunks were verified", identity,
                 options_.probation_chunks);
    NotifyChange();
  }
}

absl::StatusOr<std::string> WorkerRegistry::QuarantineIdentity(const std::string& identity_or_id,
                                                               const std::string& reason,
                                                               int64_t duration_ms) {
  if (identity_or_id.empty()) {
    return absl::InvalidArgumentError("worker: a worker id or an identity (rpgpe workers)");
  }
  constexpr int64_t kMaxQuarantineMs = 366LL * 24 * 3600 * 1000;
  if (duration_ms < 0 || duration_ms > kMaxQuarantineMs) {
    return absl::InvalidArgumentError(absl::StrCat("duration_ms: in [0, ", kMaxQuarantineMs,
                                                   "] (0: the coordinator's quarantine time), got ",
                                                   duration_ms));
  }
  std::string identity = identity_or_id;
  {
    absl::MutexLock lock(&mu_);
    if (auto it = workers_.find(identity_or_id); it != workers_.end()) {
      identity = it->second.identity;
    }
    QuarantineLocked(identity, reason, duration_ms);
    ++generation_;
  }
  NotifyChange();
  return identity;
}

absl::StatusOr<std::string> WorkerRegistry::Evict(const std::string& id, const std::string& reason,
                                                  int64_t duration_ms) {
  std::shared_ptr<WorkerChannel> channel;
  {
    absl::MutexLock lock(&mu_);
    auto it = workers_.find(id);
    if (it == workers_.end()) {
      return absl::NotFoundError(absl::StrCat("worker: no live worker has the id ",
                                              QuoteForMessage(id), " (rpgpe workers lists them)"));
    }
    channel = it->second.channel;
  }
  absl::StatusOr<std::string> identity = QuarantineIdentity(id, reason, duration_ms);
  if (!identity.ok()) return identity.status();
  Remove(id, absl::StrCat("evicted: ", reason));
  if (channel) channel->Close(absl::StrCat("evicted by an operator: ", reason));
  return identity;
}

void WorkerRegistry::Quarantine(const std::string& id, const std::string& reason) {
  {
    absl::MutexLock lock(&mu_);
    auto it = workers_.find(id);
    if (it == workers_.end()) return;
    QuarantineLocked(it->second.identity, reason);
    ++generation_;
  }
  NotifyChange();
}

bool WorkerRegistry::IsQuarantined(const std::string& id) const {
  absl::MutexLock lock(&mu_);
  auto it = workers_.find(id);
  return it != workers_.end() && QuarantinedLocked(it->second.identity);
}

std::vector<std::string> WorkerRegistry::Release(const std::string& identity_or_id) {
  std::vector<std::string> released;
  {
    absl::MutexLock lock(&mu_);
    std::string identity = identity_or_id;
    if (auto it = workers_.find(identity_or_id); it != workers_.end()) {
      identity = it->second.identity;
    }
    if (quarantined_.erase(identity) > 0) {
      consecutive_failures_.erase(identity);
      released.push_back(identity);
      ++generation_;
    }
  }
  for (const std::string& identity : released) spdlog::info("quarantine of {} lifted", identity);
  if (!released.empty()) NotifyChange();
  return released;
}

std::vector<QuarantineInfo> WorkerRegistry::Quarantined() const {
  absl::MutexLock lock(&mu_);
  std::vector<QuarantineInfo> out;
  for (const auto& [identity, q] : quarantined_) {
    if (QuarantinedLocked(identity)) out.push_back({identity, q.reason, q.until_unix_ms});
  }
  return out;
}

void WorkerRegistry::SetChangeListener(std::function<void()> listener) {
  absl::MutexLock lock(&mu_);
  listener_ = std::move(listener);
}

void WorkerRegistry::NotifyChange() {
  std::function<void()> listener;
  {
    absl::MutexLock lock(&mu_);
    listener = listener_;
  }
  if (listener) listener();
}

}  // namespace rpgpe
