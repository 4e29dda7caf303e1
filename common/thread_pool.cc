#include "common/thread_pool.h"

#include <algorithm>
#include <utility>

namespace rpgpe {

namespace {

int ThreadCount(int threads) {
  return threads > 0 ? threads : std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
}

}  // namespace

ThreadPool::ThreadPool(int threads, bool single_runs_on_caller)
    : size_(ThreadCount(threads)), inline_(size_ == 1 && single_runs_on_caller) {
  if (inline_) return;  // ParallelFor runs on its callers
  threads_.reserve(size_);
  for (int i = 0; i < size_; ++i) threads_.emplace_back([this] { WorkerLoop(); });
}

ThreadPool::~ThreadPool() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
  }
  for (std::thread& thread : threads_) thread.join();
}

void ThreadPool::WorkerLoop() {
  while (true) {
    std::function<void()> task;
    {
      absl::MutexLock lock(&mu_);
      auto ready = [this]()
                       ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stopping_ || !queue_.empty(); };
      mu_.Await(absl::Condition(&ready));
      if (queue_.empty()) return;  // stopping, and all queued work is done
      task = std::move(queue_.front());
      queue_.pop_front();
    }
    task();
  }
}

void ThreadPool::ParallelFor(int64_t begin, int64_t end,
                             const std::function<void(int64_t, int64_t)>& fn) {
  if (end <= begin) return;
  if (inline_) {
    absl::MutexLock serial(&serial_mu_);
    fn(begin, end);
    return;
  }
  const int64_t n = end - begin;
  const int64_t chunks = std::min<int64_t>(size(), n);

  // This call's completion count; lives on the caller's stack until every
  // chunk has signalled (each decrements under the lock, and the caller
  // waits on the same lock, so `done` outlives every use).
  struct Completion {
    absl::Mutex mu;
    int64_t remaining ABSL_GUARDED_BY(mu) = 0;
  } done;
  {
    absl::MutexLock lock(&done.mu);
    done.remaining = chunks;
  }
  {
    absl::MutexLock lock(&mu_);
    // Chunk sizes differ by at most one: the first n % chunks get one more.
    const int64_t base = n / chunks;
    const int64_t extra = n % chunks;
    int64_t lo = begin;
    for (int64_t c = 0; c < chunks; ++c) {
      const int64_t hi = lo + base + (c < extra ? 1 : 0);
      queue_.push_back([&fn, &done, lo, hi] {
        fn(lo, hi);
        absl::MutexLock done_lock(&done.mu);
        --done.remaining;
      });
      lo = hi;
    }
  }
  absl::MutexLock lock(&done.mu);
  auto finished = [&done]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(done.mu) { return done.remaining == 0; };
  done.mu.Await(absl::Condition(&finished));
}

}  // namespace rpgpe
