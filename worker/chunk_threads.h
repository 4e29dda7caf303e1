// The threads a worker runs its chunks on, and its session's reader
// (worker_session.h: the thread that reads a chunk answers it and gives the
// reading to one of these). Every task starts at once: on an idle thread, or
// on a new one when every thread is busy (a chunk never waits behind another,
// as with a thread of its own); a thread stays for the tasks after it, so
// once as many threads exist as tasks ever ran at once (the reader, the
// coordinator's max_in_flight_per_worker chunks, 2 by default, and chunks it
// cancelled that have not reached their next rollout yet), no thread is
// created per chunk.
//
//   ChunkThreads threads;
//   threads.Run([] { ... evaluate and answer one chunk ... });
//
// Thread safety: Run may be called from any thread, a task's own included
// (the task then runs on another thread, never on its caller), but not once
// the destructor has begun, by a task neither. The destructor waits for the
// tasks given so far, then joins the threads. Threads are never given back
// before it: at most as many as tasks ever ran at once, counting a thread
// that has just finished one and is not waiting yet.
#ifndef RPGPE_WORKER_CHUNK_THREADS_H_
#define RPGPE_WORKER_CHUNK_THREADS_H_

#include <deque>
#include <functional>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"

namespace rpgpe {

class ChunkThreads {
 public:
  ChunkThreads() = default;
  ~ChunkThreads();
  ChunkThreads(const ChunkThreads&) = delete;
  ChunkThreads& operator=(const ChunkThreads&) = delete;

  // Runs `task` on an idle thread, else on a new one.
  void Run(std::function<void()> task);

  // Threads created so far, and those of them waiting for a task. (A
  // thread that just finished a task is not idle until it waits again: a
  // task given in that instant gets a new thread.)
  int threads() const;
  int idle() const;

 private:
  void Loop();

  mutable absl::Mutex mu_;
  std::deque<std::function<void()>> queue_ ABSL_GUARDED_BY(mu_);
  int idle_ ABSL_GUARDED_BY(mu_) = 0;  // threads waiting for a task
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<std::thread> threads_ ABSL_GUARDED_BY(mu_);
};

}  // namespace rpgpe

#endif  // RPGPE_WORKER_CHUNK_THREADS_H_
