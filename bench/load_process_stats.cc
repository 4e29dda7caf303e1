// What rpgpe-loadtest reads about processes (bench/load_process_stats.h).
#include "bench/load_process_stats.h"

#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iterator>
#include <optional>
#include <sstream>
#include <string>

namespace rpgpe::loadtest {

ProcSample ReadProcStatus(pid_t pid) {
  ProcSample sample;
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line)) {
    auto value = [&line](const char* key) -> std::optional<int64_t> {
      const size_t n = std::strlen(key);
      if (line.compare(0, n, key) != 0) return std::nullopt;
      return std::strtoll(line.c_str() + n, nullptr, 10);
    };
    if (auto v = value("VmRSS:")) {
      sample.rss_kib = *v;
      sample.ok = true;
    } else if (auto h = value("VmHWM:")) {
      sample.hwm_kib = *h;
    } else if (auto t = value("Threads:")) {
      sample.threads = *t;
    }
  }
  return sample;
}

// User + system CPU seconds of a process (from /proc/<pid>/stat); -1 if unreadable.
double ProcessCpuSeconds(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const size_t paren = text.rfind(')');
  if (paren == std::string::npos) return -1;
  std::istringstream fields(text.substr(paren + 2));
  std::string field;
  // Fields after the command: state(3) ... utime(14) stime(15).
  long long utime = 0, stime = 0;
  for (int index = 3; index <= 15 && fields >> field; ++index) {
    if (index == 14) utime = std::atoll(field.c_str());
    if (index == 15) stime = std::atoll(field.c_str());
  }
  return static_cast<double>(utime + stime) / static_cast<double>(sysconf(_SC_CLK_TCK));
}

double OwnCpuSeconds() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  auto seconds = [](const timeval& t) {
    return static_cast<double>(t.tv_sec) + static_cast<double>(t.tv_usec) / 1e6;
  };
  return seconds(usage.ru_utime) + seconds(usage.ru_stime);
}

MemorySampler::MemorySampler(pid_t pid, std::chrono::milliseconds period)
    : pid_(pid), period_(period) {
  thread_ = std::thread([this] { Run(); });
}

void MemorySampler::Stop() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stopping_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void MemorySampler::Run() {
  std::unique_lock<std::mutex> lock(mu_);
  while (!stopping_) {
    lock.unlock();
    const ProcSample s = ReadProcStatus(pid_);
    if (s.ok) {
      ++samples_;
      peak_rss_kib_ = std::max(peak_rss_kib_.load(), s.rss_kib);
      hwm_kib_ = std::max(hwm_kib_.load(), s.hwm_kib);
      peak_threads_ = std::max(peak_threads_.load(), s.threads);
    }
    lock.lock();
    cv_.wait_for(lock, period_, [this] { return stopping_; });
  }
}

// Raises RLIMIT_NOFILE's soft limit to the hard limit (children inherit it).
FdLimit RaiseFdLimit() {
  rlimit limit{};
  getrlimit(RLIMIT_NOFILE, &limit);
  rlim_t target = limit.rlim_max;
  if (target == RLIM_INFINITY) {
    // The kernel refuses an infinite NOFILE limit; fs.nr_open is the ceiling.
    int64_t nr_open = 1 << 20;
    std::ifstream("/proc/sys/fs/nr_open") >> nr_open;
    target = static_cast<rlim_t>(nr_open);
  }
  if (limit.rlim_cur < target) {
    rlimit raised = limit;
    raised.rlim_cur = target;
    if (setrlimit(RLIMIT_NOFILE, &raised) != 0) {
      std::fprintf(stderr, "loadtest: cannot raise the fd limit to %llu: %s\n",
                   static_cast<unsigned long long>(target), std::strerror(errno));
    }
  }
  getrlimit(RLIMIT_NOFILE, &limit);
  auto value = [](rlim_t v) { return v == RLIM_INFINITY ? int64_t{-1} : static_cast<int64_t>(v); };
  return {value(limit.rlim_cur), value(limit.rlim_max)};
}

}  // namespace rpgpe::loadtest
