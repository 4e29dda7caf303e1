// ThreadPool::ParallelFor: coverage, chunking, concurrent callers, empty
// ranges.
#include "common/thread_pool.h"

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <mutex>
#include <thread>
#include <utility>
#include <vector>

#include "gtest/gtest.h"

namespace rpgpe {
namespace {

TEST(ThreadPool, SizeDefaultsToHardwareConcurrency) {
  EXPECT_EQ(ThreadPool(3).size(), 3);
  EXPECT_GE(ThreadPool(0).size(), 1);
  EXPECT_GE(ThreadPool(-2).size(), 1);
}

TEST(ThreadPool, CoversEveryIndexExactlyOnceInAtMostSizeContiguousChunks) {
  ThreadPool pool(4);
  for (int64_t begin : {0, 17}) {
    for (int64_t n : {1, 2, 3, 4, 5, 7, 64, 1001}) {
      std::vector<std::atomic<int>> hits(n);
      std::mutex mutex;
      std::vector<std::pair<int64_t, int64_t>> chunks;
      pool.ParallelFor(begin, begin + n, [&](int64_t lo, int64_t hi) {
        {
          std::lock_guard<std::mutex> lock(mutex);
          chunks.emplace_back(lo, hi);
        }
        for (int64_t i = lo; i < hi; ++i) hits[i - begin].fetch_add(1);
      });
      for (int64_t i = 0; i < n; ++i) EXPECT_EQ(hits[i].load(), 1) << "n " << n << " i " << i;
      EXPECT_LE(chunks.size(), 4u);
      EXPECT_EQ(static_cast<int64_t>(chunks.size()), std::min<int64_t>(4, n));
      for (const auto& [lo, hi] : chunks) EXPECT_LT(lo, hi);
    }
  }
}

TEST(ThreadPool, EmptyRangeReturnsWithoutCalling) {
  ThreadPool pool(2);
  int calls = 0;
  pool.ParallelFor(5, 5, [&](int64_t, int64_t) { ++calls; });
  pool.ParallelFor(5, 2, [&](int64_t, int64_t) { ++calls; });
  EXPECT_EQ(calls, 0);
}

TEST(ThreadPool, ServesConcurrentCallers) {
  ThreadPool pool(3);
  constexpr int kCallers = 8;
  constexpr int kRounds = 50;
  constexpr int64_t kN = 257;
  std::vector<int64_t> sums(kCallers, 0);
  std::vector<std::thread> callers;
  for (int c = 0; c < kCallers; ++c) {
    callers.emplace_back([&pool, &sums, c] {
      for (int round = 0; round < kRounds; ++round) {
        std::atomic<int64_t> sum{0};
        pool.ParallelFor(0, kN, [&sum](int64_t lo, int64_t hi) {
          for (int64_t i = lo; i < hi; ++i) sum.fetch_add(i);
        });
        sums[c] += sum.load();
      }
    });
  }
  for (std::thread& caller : callers) caller.join();
  for (int c = 0; c < kCallers; ++c) EXPECT_EQ(sums[c], kRounds * kN * (kN - 1) / 2) << c;
}

// Calls of fn running at once, at most, when `callers` threads each call
// ParallelFor `rounds` times on `pool`; every call also checks the thread it
// runs on against `on_caller` (true: must be the caller's, false: must not).
int MostAtOnce(ThreadPool& pool, int callers, int rounds, bool on_caller) {
  std::atomic<int> running{0}, most{0}, wrong_thread{0};
  std::vector<std::thread> threads;
  for (int c = 0; c < callers; ++c) {
    threads.emplace_back([&] {
      const std::thread::id caller = std::this_thread::get_id();
      for (int round = 0; round < rounds; ++round) {
        pool.ParallelFor(0, 64, [&](int64_t, int64_t) {
          if ((std::this_thread::get_id() == caller) != on_caller) wrong_thread.fetch_add(1);
          const int now = running.fetch_add(1) + 1;
          int seen = most.load();
          while (now > seen && !most.compare_exchange_weak(seen, now)) {
          }
          std::this_thread::yield();  // a window for another call to overlap
          running.fetch_sub(1);
        });
      }
    });
  }
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(wrong_thread.load(), 0);
  return most.load();
}

TEST(ThreadPool, APoolOfOneRunsOnTheCallerOneCallAtATime) {
  ThreadPool pool(1);
  EXPECT_EQ(pool.size(), 1);
  std::vector<std::pair<int64_t, int64_t>> chunks;
  pool.ParallelFor(3, 10, [&](int64_t lo, int64_t hi) { chunks.emplace_back(lo, hi); });
  EXPECT_EQ(chunks, (std::vector<std::pair<int64_t, int64_t>>{{3, 10}}));
  EXPECT_EQ(MostAtOnce(pool, /*callers=*/6, /*rounds=*/200, /*on_caller=*/true), 1);
}

TEST(ThreadPool, APoolOfOneThatMustNotRunOnItsCallersHasAThreadOfItsOwn) {
  ThreadPool pool(1, /*single_runs_on_caller=*/false);
  EXPECT_EQ(pool.size(), 1);
  EXPECT_EQ(MostAtOnce(pool, /*callers=*/4, /*rounds=*/100, /*on_caller=*/false), 1);
}

TEST(ThreadPool, NoMoreThanSizeCallsRunAtOnceOverAllCallers) {
  ThreadPool pool(3);
  EXPECT_LE(MostAtOnce(pool, /*callers=*/6, /*rounds=*/200, /*on_caller=*/false), 3);
}

}  // namespace
}  // namespace rpgpe
