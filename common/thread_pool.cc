#include "common/thread_pool.h"

#include <algorithm>
#include <utility>

namespace rpgpe {

ThreadPool::ThreadPool(int threads) {
  if (threads <= 0) threads = std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  threads_.reserve(threads);
  for (int i = 0; i < threads; ++i) threads_.emplace_back([this] { WorkerLoop(); });
}

ThreadPool::~ThreadPool() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stopping_ = true;
  }
  cv_.notify_all();
  for (std::thread& thread : threads_) thread.join();
}

void ThreadPool::WorkerLoop() {
  while (true) {
    std::function<void()> task;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      cv_.wait(lock, [this] { return stopping_ || !queue_.empty(); });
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
  const int64_t n = end - begin;
  const int64_t chunks = std::min<int64_t>(size(), n);

  // This call's completion count; lives on the caller's stack until every
  // chunk has signalled.
  struct Completion {
    std::mutex mutex;
    std::condition_variable cv;
    int64_t remaining;  // GUARDED_BY(mutex)
  } done;
  done.remaining = chunks;

  {
    std::lock_guard<std::mutex> lock(mutex_);
    // Chunk sizes differ by at most one: the first n % chunks get one more.
    const int64_t base = n / chunks;
    const int64_t extra = n % chunks;
    int64_t lo = begin;
    for (int64_t c = 0; c < chunks; ++c) {
      const int64_t hi = lo + base + (c < extra ? 1 : 0);
      queue_.push_back([&fn, &done, lo, hi] {
        fn(lo, hi);
        // Notify while holding the lock so `done` outlives the notification.
        std::lock_guard<std::mutex> done_lock(done.mutex);
        if (--done.remaining == 0) done.cv.notify_one();
      });
      lo = hi;
    }
  }
  cv_.notify_all();

  std::unique_lock<std::mutex> lock(done.mutex);
  done.cv.wait(lock, [&done] { return done.remaining == 0; });
}

}  // namespace rpgpe
