// What rpgpe-loadtest reads about processes: a process's memory and thread
// count (/proc/<pid>/status), its CPU time (/proc/<pid>/stat, getrusage), a
// sampler that keeps the peaks while the coordinator runs, and the
// file-descriptor limit W simulated workers need.
//
//   MemorySampler memory(coordinator_pid, std::chrono::milliseconds(100));
//   const double cpu0 = ProcessCpuSeconds(coordinator_pid);
//   ... the measured phase ...
//   memory.Stop();
//   report(memory.peak_rss_kib(), ProcessCpuSeconds(coordinator_pid) - cpu0);
//
// Linux only. Reading a process that has exited is not an error: the
// sample says so (ProcSample::ok false, CPU seconds -1).
#ifndef RPGPE_BENCH_LOAD_PROCESS_STATS_H_
#define RPGPE_BENCH_LOAD_PROCESS_STATS_H_

#include <sys/types.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <thread>

namespace rpgpe::loadtest {

// ------------------------------------------------------------------ /proc

struct ProcSample {
  bool ok = false;  // VmRSS was read (the process exists)
  int64_t rss_kib = 0;
  int64_t hwm_kib = 0;
  int64_t threads = 0;
};

// VmRSS, VmHWM and Threads of /proc/<pid>/status.
ProcSample ReadProcStatus(pid_t pid);

// User + system CPU seconds of a process (from /proc/<pid>/stat); -1 if unreadable.
double ProcessCpuSeconds(pid_t pid);

// User + system CPU seconds of this process.
double OwnCpuSeconds();

// Samples a process's memory and thread count every period until stopped,
// from a thread of its own started by the constructor. The getters may be
// called from any thread at any time; Stop (also the destructor) joins the
// thread and may be called more than once.
class MemorySampler {
 public:
  MemorySampler(pid_t pid, std::chrono::milliseconds period);
  ~MemorySampler() { Stop(); }

  void Stop();

  int64_t peak_rss_kib() const { return peak_rss_kib_.load(); }
  int64_t hwm_kib() const { return hwm_kib_.load(); }
  int64_t peak_threads() const { return peak_threads_.load(); }
  int64_t samples() const { return samples_.load(); }

 private:
  void Run();

  const pid_t pid_;
  const std::chrono::milliseconds period_;
  std::mutex mu_;
  std::condition_variable cv_;
  bool stopping_ = false;  // guarded by mu_
  std::atomic<int64_t> peak_rss_kib_{0};
  std::atomic<int64_t> hwm_kib_{0};
  std::atomic<int64_t> peak_threads_{0};
  std::atomic<int64_t> samples_{0};
  std::thread thread_;
};

// ------------------------------------------------------------------ fd limit

// RLIMIT_NOFILE; -1 for unlimited.
struct FdLimit {
  int64_t soft = 0;
  int64_t hard = 0;
};

// Raises RLIMIT_NOFILE's soft limit to the hard limit (children inherit it)
// and returns the limit then in force. A refusal is reported on stderr, not
// returned: the caller compares the result with what it needs.
FdLimit RaiseFdLimit();

}  // namespace rpgpe::loadtest

#endif  // RPGPE_BENCH_LOAD_PROCESS_STATS_H_
