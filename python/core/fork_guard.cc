// Copyright 2026 The rpgpe Authors.

#include "python/core/fork_guard.h"

#if defined(RPGPE_SANITIZED)
#include <dirent.h>
#include <fcntl.h>
#include <pthread.h>
#include <time.h>
#include <unistd.h>

#include <cstdio>
#include <cstring>
#endif

namespace rpgpe::python {

#if defined(RPGPE_SANITIZED)
namespace {

// Threads of this process whose name (/proc/self/task/TID/comm) is one that gRPC's event
// engine gives the threads its fork handler stops.
int CountGrpcForkManagedThreads() {
  DIR* tasks = opendir("/proc/self/task");
  if (tasks == nullptr) return 0;
  int count = 0;
  while (const dirent* entry = readdir(tasks)) {
    if (entry->d_name[0] == '.') continue;
    char path[sizeof("/proc/self/task/") + sizeof(entry->d_name) + sizeof("/comm")];
    std::snprintf(path, sizeof(path), "/proc/self/task/%s/comm", entry->d_name);
    const int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0) continue;  // the thread is gone
    char name[32] = {};
    const ssize_t n = read(fd, name, sizeof(name) - 1);
    close(fd);
    if (n <= 0) continue;
    if (std::strncmp(name, "event_engine", 12) == 0 ||
        std::strncmp(name, "timer_manager", 13) == 0) {
      ++count;
    }
  }
  closedir(tasks);
  return count;
}

// Runs after gRPC's prepare handler (registered before it): waits until the threads that
// handler stopped have exited, polling every 100 us, for at most 2 s.
void WaitForStoppedGrpcThreads() {
  constexpr int kPolls = 20000;
  const timespec poll_interval{0, 100 * 1000};
  for (int i = 0; i < kPolls && CountGrpcForkManagedThreads() > 0; ++i) {
    nanosleep(&poll_interval, nullptr);
  }
}

bool installed = false;  // guarded by the GIL (called from the module's import)

}  // namespace

bool InstallSanitizerForkGuard() {
  if (installed) return true;
  if (CountGrpcForkManagedThreads() > 0) return false;
  installed = pthread_atfork(&WaitForStoppedGrpcThreads, nullptr, nullptr) == 0;
  return installed;
}

#else

bool InstallSanitizerForkGuard() { return false; }

#endif

}  // namespace rpgpe::python
