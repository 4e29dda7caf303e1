// A fixed-size thread pool with a blocking parallel-for.
//
// Thread safety: ParallelFor may be called from several threads at once;
// with more than one thread, calls are served in FIFO order by the same
// workers; a pool of one that runs on its callers (below) serves them in the
// order its mutex admits them (not FIFO).
#ifndef RPGPE_COMMON_THREAD_POOL_H_
#define RPGPE_COMMON_THREAD_POOL_H_

#include <cstdint>
#include <deque>
#include <functional>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"

namespace rpgpe {

class ThreadPool {
 public:
  // threads <= 0: std::thread::hardware_concurrency() (at least 1).
  // `single_runs_on_caller` (see ParallelFor) applies to a pool of one; a
  // pool whose fn must outlive its caller's thread passes false (e.g. one
  // that starts child processes with PR_SET_PDEATHSIG, which Linux ties to
  // the thread that created them).
  explicit ThreadPool(int threads, bool single_runs_on_caller = true);
  ~ThreadPool();  // finishes queued work, then joins
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int size() const { return size_; }

  // Calls fn(chunk_begin, chunk_end) over [begin, end) split into at most
  // size() contiguous chunks, and waits for all of them. At most size()
  // calls of fn run at once, over all callers. A pool of one thread runs fn
  // on the calling thread instead (one call at a time, the others wait):
  // the same work on as many threads, without two thread hand-offs per call
  // (such a pool starts no thread at all). So fn's thread is then the
  // caller's: what it binds to its thread lives as long as the caller's.
  void ParallelFor(int64_t begin, int64_t end, const std::function<void(int64_t, int64_t)>& fn);

 private:
  void WorkerLoop();

  const int size_;
  const bool inline_;      // size_ == 1 and single_runs_on_caller
  absl::Mutex serial_mu_;  // held by the one caller running fn when size_ == 1
  absl::Mutex mu_;
  std::deque<std::function<void()>> queue_ ABSL_GUARDED_BY(mu_);
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<std::thread> threads_;
};

}  // namespace rpgpe

#endif  // RPGPE_COMMON_THREAD_POOL_H_
