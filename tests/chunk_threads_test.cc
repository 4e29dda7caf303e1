// ChunkThreads (worker/chunk_threads.h): every chunk starts at once, however
// many are in flight, and threads are kept for the chunks after them.
#include "worker/chunk_threads.h"

#include <atomic>

#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "gtest/gtest.h"

namespace rpgpe {
namespace {

// Runs `n` tasks that each wait until all n have started: they can only all
// finish when none waited for a thread. True when every one saw all n.
bool AllStartAtOnce(ChunkThreads& threads, int n) {
  absl::Mutex mu;
  int started = 0, finished = 0, saw_all = 0;
  for (int i = 0; i < n; ++i) {
    threads.Run([&] {
      absl::MutexLock lock(&mu);
      ++started;
      auto everyone = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) { return started == n; };
      // Bounded, so that a regression fails instead of hanging the suite.
      if (mu.AwaitWithTimeout(absl::Condition(&everyone), absl::Seconds(30))) ++saw_all;
      ++finished;
    });
  }
  absl::MutexLock lock(&mu);
  auto done = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) { return finished == n; };
  mu.Await(absl::Condition(&done));
  return saw_all == n;
}

// Waits until every thread waits for a task again (a worker's next chunk
// comes a network round trip after its answer).
void AwaitIdle(const ChunkThreads& threads) {
  while (threads.idle() < threads.threads()) absl::SleepFor(absl::Milliseconds(1));
}

TEST(ChunkThreads, EveryChunkStartsAtOnceAndThreadsAreKeptForTheNextOnes) {
  ChunkThreads threads;
  EXPECT_EQ(threads.threads(), 0);
  EXPECT_TRUE(AllStartAtOnce(threads, 3));
  EXPECT_EQ(threads.threads(), 3);
  // As many at once again: the same threads serve them.
  for (int round = 0; round < 20; ++round) {
    AwaitIdle(threads);
    EXPECT_TRUE(AllStartAtOnce(threads, 3));
    AwaitIdle(threads);
    EXPECT_TRUE(AllStartAtOnce(threads, 2));
  }
  EXPECT_EQ(threads.threads(), 3);
  AwaitIdle(threads);
  EXPECT_TRUE(AllStartAtOnce(threads, 5));  // more than ever: two new threads
  EXPECT_EQ(threads.threads(), 5);
}

TEST(ChunkThreads, TheDestructorRunsEveryTaskGivenFirst) {
  std::atomic<int> ran{0};
  {
    ChunkThreads threads;
    for (int i = 0; i < 50; ++i) threads.Run([&ran] { ran.fetch_add(1); });
  }
  EXPECT_EQ(ran.load(), 50);
}

}  // namespace
}  // namespace rpgpe
