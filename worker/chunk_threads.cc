#include "worker/chunk_threads.h"

#include <utility>

namespace rpgpe {

ChunkThreads::~ChunkThreads() {
  std::vector<std::thread> threads;
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
    threads.swap(threads_);
  }
  for (std::thread& t : threads) t.join();
}

void ChunkThreads::Run(std::function<void()> task) {
  absl::MutexLock lock(&mu_);
  queue_.push_back(std::move(task));
  // Each idle thread takes one task: more tasks waiting than idle threads
  // means this one would wait, so it gets a thread of its own.
  if (static_cast<int>(queue_.size()) > idle_) threads_.emplace_back([this] { Loop(); });
}

int ChunkThreads::threads() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(threads_.size());
}

int ChunkThreads::idle() const {
  absl::MutexLock lock(&mu_);
  return idle_;
}

void ChunkThreads::Loop() {
  while (true) {
    std::function<void()> task;
    {
      absl::MutexLock lock(&mu_);
      ++idle_;
      auto ready = [this]()
                       ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stopping_ || !queue_.empty(); };
      mu_.Await(absl::Condition(&ready));
      --idle_;
      if (queue_.empty()) return;  // stopping, and every task given has run
      task = std::move(queue_.front());
      queue_.pop_front();
    }
    task();
  }
}

}  // namespace rpgpe
