// One coordinator per job store. Two coordinators on one database would
// both resume the same jobs and corrupt each other's histories, so the
// coordinator holds an exclusive lock (flock) on "<db>.lock" for its
// lifetime; the file records the holder's pid and host for the error a
// second coordinator prints. The kernel drops the lock when the holder
// dies (SIGKILL included), so a restart after a crash just works. An
// in-memory store (":memory:") needs no lock.
#ifndef RPGPE_SERVER_STORE_LOCK_H_
#define RPGPE_SERVER_STORE_LOCK_H_

#include <memory>
#include <string>

#include "absl/status/statusor.h"

namespace rpgpe {

class StoreLock {
 public:
  // FailedPrecondition naming the holder ("in use by the coordinator with
  // pid P on host H") when another process holds the lock; Unavailable when
  // the lock file cannot be created or opened.
  static absl::StatusOr<std::unique_ptr<StoreLock>> Acquire(const std::string& db_path);
  ~StoreLock();

  StoreLock(const StoreLock&) = delete;
  StoreLock& operator=(const StoreLock&) = delete;

  const std::string& path() const { return path_; }

 private:
  StoreLock(std::string path, int fd) : path_(std::move(path)), fd_(fd) {}
  const std::string path_;
  const int fd_;  // -1 for ":memory:"
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_STORE_LOCK_H_
