#include "server/worker_registry.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <random>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace rpgpe {

WorkerRegistry::WorkerRegistry(Clock* clock, int64_t heartbeat_timeout_ms, std::string id_prefix)
    : clock_(clock),
      heartbeat_timeout_ms_(heartbeat_timeout_ms),
      id_prefix_(std::move(id_prefix)) {}

WorkerRegistry::~WorkerRegistry() { StopExpiry(); }

void WorkerRegistry::StartExpiry() {
  if (expiry_thread_.joinable()) return;
  {
    absl::MutexLock lock(&expiry_mu_);
    expiry_stopping_ = false;
  }
  expiry_thread_ = std::thread([this] {
    const absl::Duration period =
        absl::Milliseconds(std::max<int64_t>(5, heartbeat_timeout_ms_ / 5));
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

std::string WorkerRegistry::Register(const std::string& address, int threads,
                                     const std::string& name) {
  std::string id;
  std::string replaced;
  {
    absl::MutexLock lock(&mu_);
    for (auto it = workers_.begin(); it != workers_.end(); ++it) {
      if (it->second.address == address) {
        replaced = it->first;
        workers_.erase(it);
        break;
      }
    }
    id = absl::StrCat(id_prefix_, next_id_++);
    WorkerEntry entry;
    entry.id = id;
    entry.address = address;
    entry.threads = threads < 1 ? 1 : threads;
    entry.name = name;
    entry.registered_ms = clock_->MonotonicMs();
    entry.last_heartbeat_ms = entry.registered_ms;
    entry.last_heartbeat_unix_ms = clock_->NowUnixMs();
    workers_[id] = entry;
    ++generation_;
  }
  if (!replaced.empty()) {
    spdlog::info("worker {} at {} re-registered (replaces {})", id, address, replaced);
  } else {
    spdlog::info("worker {} joined: {} ({} threads{}{})", id, address, threads,
                 name.empty() ? "" : ", ", name);
  }
  NotifyChange();
  return id;
}

absl::Status WorkerRegistry::Heartbeat(const std::string& id, const std::string& address) {
  absl::MutexLock lock(&mu_);
  auto it = workers_.find(id);
  if (it == workers_.end()) {
    return absl::NotFoundError(absl::StrCat("worker '", id, "' is not registered; register again"));
  }
  if (!address.empty() && it->second.address != address) {
    return absl::NotFoundError(absl::StrCat("worker '", id, "' is registered for ",
                                            it->second.address, ", not ", address,
                                            "; register again"));
  }
  it->second.last_heartbeat_ms = clock_->MonotonicMs();
  it->second.last_heartbeat_unix_ms = clock_->NowUnixMs();
  return absl::OkStatus();
}

void WorkerRegistry::Remove(const std::string& id, const std::string& reason) {
  std::string address;
  {
    absl::MutexLock lock(&mu_);
    auto it = workers_.find(id);
    if (it == workers_.end()) return;
    address = it->second.address;
    workers_.erase(it);
    ++generation_;
  }
  spdlog::warn("worker {} at {} left: {}", id, address, reason);
  NotifyChange();
}

std::vector<std::string> WorkerRegistry::ExpireStale() {
  std::vector<std::pair<std::string, std::string>> dropped;
  {
    absl::MutexLock lock(&mu_);
    const int64_t now = clock_->MonotonicMs();
    for (auto it = workers_.begin(); it != workers_.end();) {
      if (now - it->second.last_heartbeat_ms > heartbeat_timeout_ms_) {
        dropped.emplace_back(it->first, it->second.address);
        it = workers_.erase(it);
      } else {
        ++it;
      }
    }
    if (!dropped.empty()) ++generation_;
  }
  std::vector<std::string> ids;
  for (const auto& [id, address] : dropped) {
    spdlog::warn("worker {} at {} left: no heartbeat for more than {} ms", id, address,
                 heartbeat_timeout_ms_);
    ids.push_back(id);
  }
  if (!ids.empty()) NotifyChange();
  return ids;
}

bool WorkerRegistry::Contains(const std::string& id) const {
  absl::MutexLock lock(&mu_);
  return workers_.count(id) > 0;
}

std::optional<WorkerEntry> WorkerRegistry::Get(const std::string& id) const {
  absl::MutexLock lock(&mu_);
  auto it = workers_.find(id);
  if (it == workers_.end()) return std::nullopt;
  return it->second;
}

std::vector<WorkerEntry> WorkerRegistry::List() const {
  absl::MutexLock lock(&mu_);
  std::vector<WorkerEntry> out;
  out.reserve(workers_.size());
  for (const auto& [id, entry] : workers_) out.push_back(entry);
  return out;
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
  } else {
    ++it->second.chunks_failed;
  }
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
