// Benchmarks of the numerical hot paths (Google Benchmark):
//   - the full R-PGPE_OB step (baseline, grad J, grad V in the paper's and
//     the exact form, V-hat, normalized step) for N x d up to 1e8, with its
//     ratio to one streaming pass over the same N x d matrix (the
//     memory-bound floor, measured in the same process just before);
//   - regenerating thetas from (seed, iteration, index), in parameters per
//     second on one core (what a worker does per sample);
//   - bulk standard normals (FillNormals) in normals per second on one core
//     at every SIMD level the CPU has, against the scalar RandomStream::Normal
//     loop, with the Philox and the Box-Muller halves timed alone;
//   - the wire: bytes of one EvaluateBatch request and its response at
//     N = 1000, d = 1e5, against shipping every theta.
//
//   build/bin/rpgpe-bench [--benchmark_filter=...] [--benchmark_format=json]
// The counters x_floor (step time / floor time) and params_per_s carry the
// ratios; bench/README.md explains how to read them.
#include <benchmark/benchmark.h>

#include <Eigen/Core>
#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include "common/estimator.h"
#include "common/optimizer.h"
#include "common/random.h"
#include "common/search_distribution.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe {
namespace {

SearchDistribution Distribution(int d) {
  SearchDistribution dist;
  dist.eta = Eigen::VectorXd::LinSpaced(d, -1.0, 1.0);
  dist.tau = Eigen::VectorXd::Constant(d, 0.7);
  return dist;
}

// A batch: thetas from the real sampler, returns from a quadratic.
struct Batch {
  SearchDistribution dist;
  RowMatrix thetas;
  Eigen::VectorXd returns;
};

Batch MakeBatch(int n, int d) {
  Batch b;
  b.dist = Distribution(d);
  b.thetas = SampleThetas(b.dist, 7, 0, n, Sampling::kIid);
  b.returns.resize(n);
  for (int i = 0; i < n; ++i) b.returns[i] = -b.thetas.row(i).squaredNorm() / d;
  return b;
}

// One streaming pass over the N x d matrix: the least any estimator that
// reads every theta must spend. Returns seconds per pass (best of 3).
double FloorSeconds(const RowMatrix& thetas) {
  double best = 1e300;
  for (int rep = 0; rep < 3; ++rep) {
    const auto start = std::chrono::steady_clock::now();
    double sum = thetas.sum();
    benchmark::DoNotOptimize(sum);
    best = std::min(
        best, std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  return best;
}

// The full R-PGPE_OB step with grad V in both forms (paper and exact).
void BM_RPgpeObStep(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  const int d = static_cast<int>(state.range(1));
  const Batch batch = MakeBatch(n, d);
  const double floor = FloorSeconds(batch.thetas);
  StepRule rule;  // normalized, alpha = 1
  double seconds = 0;
  for (auto _ : state) {
    const auto start = std::chrono::steady_clock::now();
    for (VarianceGradient form : {VarianceGradient::kPaper, VarianceGradient::kExact}) {
      absl::StatusOr<GradientEstimate> e = EstimateGradient(
          batch.dist, batch.thetas, batch.returns, OptionsFor(Method::kRPgpeOb, form, 1e-6));
      SearchDistribution dist = batch.dist;
      OptimizerState opt;
      benchmark::DoNotOptimize(ApplyStep(rule, e->direction, &opt, &dist));
      benchmark::DoNotOptimize(dist.eta.data());
    }
    seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  }
  const double per_step = seconds / state.iterations();
  state.counters["floor_ms"] = floor * 1e3;
  state.counters["x_floor"] = per_step / floor;
  state.counters["GB_per_s_floor"] = 8.0 * n * d / floor / 1e9;
}

// One form at a time (what a job actually runs each iteration).
void BM_EstimateOneForm(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  const int d = static_cast<int>(state.range(1));
  const VarianceGradient form =
      state.range(2) == 0 ? VarianceGradient::kPaper : VarianceGradient::kExact;
  const Batch batch = MakeBatch(n, d);
  const double floor = FloorSeconds(batch.thetas);
  double seconds = 0;
  for (auto _ : state) {
    const auto start = std::chrono::steady_clock::now();
    absl::StatusOr<GradientEstimate> e = EstimateGradient(batch.dist, batch.thetas, batch.returns,
                                                          OptionsFor(Method::kRPgpeOb, form, 1e-6));
    benchmark::DoNotOptimize(e->direction.data());
    seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  }
  state.counters["x_floor"] = seconds / state.iterations() / floor;
  state.SetLabel(form == VarianceGradient::kPaper ? "paper" : "exact");
}

void StepArgs(benchmark::internal::Benchmark* b) {
  for (int64_t n : {10, 100, 1000, 10000}) {
    for (int64_t d : {12, 1000, 100000}) {
      if (n * d <= 100'000'000) b->Args({n, d});
    }
  }
  b->Unit(benchmark::kMillisecond);
  b->UseRealTime();
}

BENCHMARK(BM_RPgpeObStep)->Apply(StepArgs);
BENCHMARK(BM_EstimateOneForm)
    ->Args({1000, 100000, 0})
    ->Args({1000, 100000, 1})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

// Regenerating theta on a worker: parameters per second on one core.
void BM_SampleTheta(benchmark::State& state) {
  const int d = static_cast<int>(state.range(0));
  const SearchDistribution dist = Distribution(d);
  Eigen::VectorXd theta(d);
  int64_t index = 0;
  for (auto _ : state) {
    SampleTheta(dist, 7, 3, index++, Sampling::kIid, StreamId::kParameterNoise, theta);
    benchmark::DoNotOptimize(theta.data());
  }
  state.counters["params_per_s"] =
      benchmark::Counter(static_cast<double>(d) * state.iterations(), benchmark::Counter::kIsRate);
}
BENCHMARK(BM_SampleTheta)->Arg(12)->Arg(1000)->Arg(100000);

// Bulk normals, items/s = normals per second on one core. The baseline is the
// scalar RandomStream::Normal loop SampleNoise used before FillNormals; every
// case draws `count` normals of a fresh cell per iteration.
void BM_NormalLoop(benchmark::State& state) {
  const int64_t count = state.range(0);
  std::vector<double> out(count);
  uint64_t index = 0;
  for (auto _ : state) {
    RandomStream rng(7, 3, index++, StreamId::kParameterNoise);
    for (double& z : out) z = rng.Normal();
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(state.iterations() * count);
}
BENCHMARK(BM_NormalLoop)->Arg(100000);

// BM_FillNormals/<level>/<count>: FillNormalsWith at each available level.
// BM_PhiloxBlocks/<level>/<count> and BM_NormalTransform/<level>/<count>
// time the two halves of the same kernel alone (the Philox blocks for
// `count` normals written as words; the uniform -> log, sqrt, cos/sin ->
// normals transform of such words), still in normals per second.
void FillNormalsAt(benchmark::State& state, SimdLevel level) {
  const int64_t count = state.range(0);
  std::vector<double> out(count);
  uint64_t index = 0;
  for (auto _ : state) {
    const absl::Status status =
        FillNormalsWith(level, 7, 3, index++, StreamId::kParameterNoise, 0, count, out.data());
    if (!status.ok()) state.SkipWithError(std::string(status.message()).c_str());
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(state.iterations() * count);
}

void PhiloxBlocksAt(benchmark::State& state, SimdLevel level) {
  const int64_t count = state.range(0);
  std::vector<uint32_t> words(2 * count);
  uint64_t index = 0;
  for (auto _ : state) {
    const random_internal::PhiloxCell cell =
        random_internal::CellOf(7, 3, index++, StreamId::kParameterNoise);
    const absl::Status status =
        random_internal::PhiloxBlocksWith(level, cell, 0, count / 2, words.data());
    if (!status.ok()) state.SkipWithError(std::string(status.message()).c_str());
    benchmark::DoNotOptimize(words.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(state.iterations() * count);
}

void NormalTransformAt(benchmark::State& state, SimdLevel level) {
  const int64_t count = state.range(0);
  std::vector<uint32_t> words(2 * count);
  const random_internal::PhiloxCell cell =
      random_internal::CellOf(7, 3, 0, StreamId::kParameterNoise);
  if (!random_internal::PhiloxBlocksWith(SimdLevel::kScalar, cell, 0, count / 2, words.data())
           .ok()) {
    state.SkipWithError("PhiloxBlocksWith failed");
  }
  std::vector<double> out(count);
  for (auto _ : state) {
    const absl::Status status =
        random_internal::NormalPairsFromWordsWith(level, words.data(), count / 2, out.data());
    if (!status.ok()) state.SkipWithError(std::string(status.message()).c_str());
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  state.SetItemsProcessed(state.iterations() * count);
}

const bool kSimdBenchmarksRegistered = [] {
  for (const SimdLevel level : AvailableSimdLevels()) {
    const std::string name = SimdLevelName(level);
    benchmark::RegisterBenchmark(("BM_FillNormals/" + name).c_str(), FillNormalsAt, level)
        ->Arg(100000);
    benchmark::RegisterBenchmark(("BM_PhiloxBlocks/" + name).c_str(), PhiloxBlocksAt, level)
        ->Arg(100000);
    benchmark::RegisterBenchmark(("BM_NormalTransform/" + name).c_str(), NormalTransformAt, level)
        ->Arg(100000);
  }
  return true;
}();

// Wire bytes of one iteration's batch at N samples and d parameters: the
// request names the distribution and an index range (O(d)), the response
// one (return, steps) per sample; shipping thetas would cost N d doubles.
void BM_WireBytes(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  const int d = static_cast<int>(state.range(1));
  const SearchDistribution dist = Distribution(d);
  RolloutProblem problem;
  problem.env = {"mountain-car", {}};
  problem.horizon = 40;
  problem.discount = 0.95;
  problem.seed = 7;
  const RolloutBatch chunk{&problem, &dist, Sampling::kIid, SampleKind::kTrain, 3, 0, n};
  const v1::ChunkRequest request = ChunkRequestToProto(1, "j-1", chunk);
  ChunkAnswer answer;
  answer.chunk_id = 1;
  answer.binding = ChunkBinding{"j-1", 3, 0, n, SampleKind::kTrain};
  std::vector<RolloutResult> results;
  for (int i = 0; i < n; ++i) results.push_back({-17.4 + 0.01 * i, 40, {}});
  answer.results = results;
  const v1::ChunkResult response = ChunkResultToProto(answer);
  size_t bytes = 0;
  for (auto _ : state) {
    bytes = request.ByteSizeLong() + response.ByteSizeLong();
    benchmark::DoNotOptimize(bytes);
  }
  const double shipped = 8.0 * n * d + response.ByteSizeLong();
  state.counters["request_bytes"] = static_cast<double>(request.ByteSizeLong());
  state.counters["response_bytes"] = static_cast<double>(response.ByteSizeLong());
  state.counters["thetas_bytes"] = shipped;
  state.counters["x_smaller"] = shipped / static_cast<double>(bytes);
}
BENCHMARK(BM_WireBytes)->Args({1000, 100000})->Args({10, 12})->Iterations(1);

}  // namespace
}  // namespace rpgpe

BENCHMARK_MAIN();
