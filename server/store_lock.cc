#include "server/store_lock.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"
#include "common/text.h"

namespace rpgpe {
namespace {

std::string ReadHolder(int fd) {
  char buffer[256] = {};
  const ssize_t n = pread(fd, buffer, sizeof(buffer) - 1, 0);
  if (n <= 0) return "an unknown process";
  return SanitizeForLog(absl::StripAsciiWhitespace(absl::string_view(buffer, n)), 200);
}

}  // namespace

absl::StatusOr<std::unique_ptr<StoreLock>> StoreLock::Acquire(const std::string& db_path) {
  if (db_path == ":memory:" || db_path.empty()) {
    return std::unique_ptr<StoreLock>(new StoreLock("", -1));
  }
  const std::string path = db_path + ".lock";
  const int fd = open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) {
    return absl::UnavailableError(
        absl::StrCat("cannot open the job store's lock file '", path, "': ", std::strerror(errno)));
  }
  if (flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int error = errno;
    std::string holder = ReadHolder(fd);
    close(fd);
    if (error == EWOULDBLOCK) {
      return absl::FailedPreconditionError(
          absl::StrCat("job store '", db_path, "' is in use by another coordinator (", holder,
                       "; lock file '", path, "'): only one coordinator may own a job store"));
    }
    return absl::UnavailableError(absl::StrCat("cannot lock '", path, "': ", std::strerror(error)));
  }
  char host[256] = {};
  gethostname(host, sizeof(host) - 1);
  const std::string holder = absl::StrCat("pid ", getpid(), " on host ", host, "\n");
  if (ftruncate(fd, 0) != 0 || pwrite(fd, holder.data(), holder.size(), 0) < 0) {
    // The lock holds regardless; only the message of a second coordinator suffers.
  }
  return std::unique_ptr<StoreLock>(new StoreLock(path, fd));
}

StoreLock::~StoreLock() {
  if (fd_ >= 0) close(fd_);  // releases the flock
}

}  // namespace rpgpe
