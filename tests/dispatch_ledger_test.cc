// DispatchLedger (server/dispatcher.h): how many chunks a batch is cut into,
// from what the job's workers report spending per sample, in closed form.
#include <gtest/gtest.h>

#include <cstdint>
#include <limits>

#include "server/dispatcher.h"

namespace rpgpe {
namespace {

// The defaults, spelled out: 2 chunks per worker, 20 ms chunks, a floor of
// max(8, sqrt(work / 0.1 ms)).
DispatcherOptions LedgerOptions() {
  DispatcherOptions options;
  options.chunks_per_worker = 2;
  options.min_chunk_ms = 20;
  options.min_chunks = 8;
  options.chunk_cost_us = 100;
  return options;
}

TEST(DispatchLedger, TheWorkersReportedTimeNotTheRoundTripSetsHowFineABatchIsCut) {
  DispatcherOptions options = LedgerOptions();
  DispatchLedger ledger(options);
  // The floor is min(workers, max(8, ceil(sqrt(work / 0.1 ms)))); the sizes
  // below keep work / 0.1 ms away from perfect squares, so that rounding in
  // the last bit cannot move a ceiling.
  // job-1: 10 samples came back after 1 s (a loaded coordinator, a slow
  // network), of which the worker spent 100 us: 0.01 ms of work a sample.
  ledger.RecordAnswer("job-1", /*took_ms=*/1000, /*samples=*/10, /*worker_micros=*/100);
  EXPECT_DOUBLE_EQ(*ledger.RolloutCostMs("job-1"), 100.0);
  EXPECT_DOUBLE_EQ(*ledger.WorkCostMs("job-1"), 0.01);
  // 200 samples x 0.01 ms = 2 ms of work, below one 20 ms chunk: sqrt(20)
  // = 4.5 is under min_chunks, so min(workers, 8).
  EXPECT_EQ(ledger.ChunkCount("job-1", 200, 4), 4);
  EXPECT_EQ(ledger.ChunkCount("job-1", 200, 100), 8);
  // 2,000 samples: 20 ms of work is one 20 ms chunk, but sqrt(200) = 14.1:
  // 15 chunks on a cluster that has them.
  EXPECT_EQ(ledger.ChunkCount("job-1", 2000, 100), 15);
  EXPECT_EQ(ledger.ChunkCount("job-1", 2000, 12), 12);
  // job-2's worker says nothing: the round trip is all there is, 100 ms a
  // sample, 100 s of work for 1,000 samples: the balance (2 per worker).
  ledger.RecordAnswer("job-2", /*took_ms=*/1000, /*samples=*/10);
  EXPECT_DOUBLE_EQ(*ledger.WorkCostMs("job-2"), 100.0);
  EXPECT_EQ(ledger.ChunkCount("job-2", 1000, 4), 8);
  EXPECT_EQ(ledger.ChunkCount("job-2", 1000, 100), 200);
  // Between the two, 1 ms a sample: 1,200 samples are 1.2 s of work, 60
  // chunks of 20 ms, but sqrt(12,000) = 109.5: 110 chunks of 200 workers.
  ledger.RecordAnswer("job-3", /*took_ms=*/50, /*samples=*/10, /*worker_micros=*/10'000);
  EXPECT_EQ(ledger.ChunkCount("job-3", 1200, 200), 110);
  // 100 samples (100 ms) on 64 workers: 5 chunks of 20 ms would leave the
  // batch 20 ms long; sqrt(1,000) = 31.6: a count of 32 (Split then cuts
  // chunks of ceil(100 / 32) = 4 samples: 25 of them, about 4 ms each).
  EXPECT_EQ(ledger.ChunkCount("job-3", 100, 64), 32);
  EXPECT_EQ(ledger.ChunkCount("job-3", 1200, 10), 20);  // capped at the balance
  // Smoothed: a second answer moves the cost 30% of the way.
  ledger.RecordAnswer("job-3", /*took_ms=*/50, /*samples=*/10, /*worker_micros=*/20'000);
  EXPECT_DOUBLE_EQ(*ledger.WorkCostMs("job-3"), 0.7 * 1.0 + 0.3 * 2.0);
  ledger.ForgetJob("job-3");
  EXPECT_FALSE(ledger.WorkCostMs("job-3").has_value());
  EXPECT_EQ(ledger.ChunkCount("job-3", 1000, 10), 20);  // unknown again: the balance
  // Without the square-root term: only min(workers, min_chunks).
  options.chunk_cost_us = 0;
  DispatchLedger without(options);
  without.RecordAnswer("job-3", /*took_ms=*/50, /*samples=*/10, /*worker_micros=*/10'000);
  EXPECT_EQ(without.ChunkCount("job-3", 100, 64), 8);
  EXPECT_EQ(without.ChunkCount("job-3", 1200, 200), 60);  // 60 chunks of 20 ms
}

TEST(DispatchLedger, AWorkersWordIsCappedAtTheRoundTripAndHugeCostsDoNotOverflow) {
  DispatcherOptions options = LedgerOptions();
  DispatchLedger ledger(options);
  // A worker claiming 10 s for a chunk that came back in 50 ms: counted as
  // 51 ms (took_ms is whole milliseconds), 5.1 ms a sample.
  ledger.RecordAnswer("job-1", /*took_ms=*/50, /*samples=*/10, /*worker_micros=*/10'000'000);
  EXPECT_DOUBLE_EQ(*ledger.WorkCostMs("job-1"), 5.1);
  // The largest claim a worker can send, on a round trip of days, for
  // the largest batch: the counts saturate at the balance, no overflow.
  ledger.RecordAnswer("job-2", /*took_ms=*/int64_t{1} << 40, /*samples=*/1,
                      /*worker_micros=*/std::numeric_limits<int64_t>::max());
  EXPECT_EQ(ledger.ChunkCount("job-2", 1'000'000, 1000), 2000);
  EXPECT_EQ(ledger.ChunkCount("job-2", 1'000'000, 1), 2);
}

}  // namespace
}  // namespace rpgpe
