// The coordinator's numerical engine per iteration, as ratios measured in one
// process (issue 14's targets; EXPERIMENTS.md "Numerical engine"):
//
//   floor     one single-threaded streaming pass over N x d doubles (a sum
//             of materialized doubles; measured on min(N d, 2e7) entries,
//             160 MB, far beyond any cache, and scaled per entry);
//   noise     generating the N x d normals once with the estimator's own
//             code and threads (CounterNoise::Fill, chunk by chunk);
//   iteration what the coordinator computes per iteration: the streaming
//             estimate (one grad V form) and the step, with K threads.
//
// and, with --rollouts, the cost of one rollout of each built-in environment
// (the point where the coordinator's cost crosses the rollouts').
//
//   build/bin/rpgpe-engine-bench [--samples N] [--dim D] [--threads 1,2]
//       [--form paper|exact|both] [--method NAME] [--repeats R] [--rollouts]
//
// Prints one markdown table row per (form, threads): seconds (best of R) and
// the ratios iteration / floor and iteration / noise, and the peak resident
// memory of the process.
#include <sys/resource.h>

#include <Eigen/Core>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "common/environment.h"
#include "common/estimator.h"
#include "common/job_spec.h"
#include "common/names.h"
#include "common/noise_source.h"
#include "common/optimizer.h"
#include "common/rollout_backend.h"
#include "common/thread_pool.h"

namespace rpgpe {
namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::time_point since) {
  return std::chrono::duration<double>(Clock::now() - since).count();
}

template <typename Fn>
double Best(int repeats, const Fn& fn) {
  double best = 1e300;
  for (int r = 0; r < repeats; ++r) {
    const Clock::time_point start = Clock::now();
    fn();
    best = std::min(best, Seconds(start));
  }
  return best;
}

double PeakRssMib() {
  struct rusage usage {};
  getrusage(RUSAGE_SELF, &usage);
  return usage.ru_maxrss / 1024.0;
}

volatile double g_sink = 0.0;

// Seconds for one single-threaded pass over n_entries doubles.
double FloorSeconds(int64_t n_entries, int repeats) {
  const int64_t measured = std::min<int64_t>(n_entries, 20'000'000);  // 160 MB >> any cache
  Eigen::VectorXd data = Eigen::VectorXd::LinSpaced(measured, -1.0, 1.0);
  const double seconds = Best(repeats, [&] { g_sink = g_sink + data.sum(); });
  return seconds * static_cast<double>(n_entries) / static_cast<double>(measured);
}

// Generating the batch's N x d normals once, chunk by chunk over the pool.
double NoiseSeconds(const CounterNoise& noise, ThreadPool* pool, int repeats) {
  const int chunks = (noise.dim() + kEstimatorChunk - 1) / kEstimatorChunk;
  return Best(repeats, [&] {
    std::vector<double> sums(chunks, 0.0);
    auto run = [&](int64_t lo, int64_t hi) {
      double z[kEstimatorChunk];
      for (int64_t c = lo; c < hi; ++c) {
        const int begin = static_cast<int>(c) * kEstimatorChunk;
        const int width = std::min(kEstimatorChunk, noise.dim() - begin);
        double sum = 0.0;
        for (int n = 0; n < noise.samples(); ++n) {
          noise.Fill(n, begin, width, z);
          sum += z[0] + z[width - 1];
        }
        sums[c] = sum;
      }
    };
    if (pool->size() <= 1) {
      run(0, chunks);
    } else {
      pool->ParallelFor(0, chunks, run);
    }
    for (double s : sums) g_sink = g_sink + s;
  });
}

int Usage(const std::string& message) {
  std::cerr << "rpgpe-engine-bench: " << message << "\n"
            << "usage: rpgpe-engine-bench [--samples N] [--dim D] [--threads 1,2] "
               "[--form paper|exact|both] [--method NAME] [--repeats R] [--rollouts]\n";
  return 2;
}

void Rollouts(int repeats) {
  std::cout << "\n| environment | d (default policy) | T | one rollout (us) |\n|---|---|---|---|\n";
  InProcessBackend backend(1);
  for (const std::string env : {"lq", "mountain-car", "brush"}) {
    JobRequest request;
    request.env.name = env;
    request.samples = 100;
    absl::StatusOr<JobSpec> spec = ResolveJobSpec(request);
    if (!spec.ok()) {
      std::cout << "| " << env << " | " << spec.status().message() << " | | |\n";
      continue;
    }
    absl::StatusOr<int> dim = ParameterDimension(*spec);
    SearchDistribution dist;
    dist.eta = Eigen::VectorXd::Zero(*dim);
    dist.tau = Eigen::VectorXd::Constant(*dim, spec->initial_tau);
    RolloutBatch batch;
    batch.problem = &spec->problem;
    batch.dist = &dist;
    batch.sampling = spec->sampling;
    batch.kind = SampleKind::kTrain;
    batch.iteration = 0;
    batch.begin = 0;
    batch.end = 100;
    const double seconds = Best(repeats, [&] { (void)backend.Evaluate(batch); });
    std::printf("| %s | %d | %d | %.2f |\n", env.c_str(), *dim, spec->problem.horizon,
                seconds / 100 * 1e6);
  }
}

int Main(int argc, char** argv) {
  int n = 1000, d = 100'000, repeats = 3;
  std::vector<int> threads = {1, 2};
  std::vector<VarianceGradient> forms = {VarianceGradient::kPaper};
  Method method = Method::kRPgpeOb;
  bool rollouts = false;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (flag == "--rollouts") {
      rollouts = true;
      continue;
    }
    if (i + 1 >= argc) return Usage(flag + ": needs a value");
    const std::string value = argv[++i];
    if (flag == "--samples") {
      if (!absl::SimpleAtoi(value, &n) || n < 1) return Usage("--samples: an integer >= 1");
    } else if (flag == "--dim") {
      if (!absl::SimpleAtoi(value, &d) || d < 1) return Usage("--dim: an integer >= 1");
    } else if (flag == "--repeats") {
      if (!absl::SimpleAtoi(value, &repeats) || repeats < 1) {
        return Usage("--repeats: an integer >= 1");
      }
    } else if (flag == "--threads") {
      threads.clear();
      for (absl::string_view part : absl::StrSplit(value, ',')) {
        int k = 0;
        if (!absl::SimpleAtoi(part, &k) || k < 1) return Usage("--threads: integers >= 1");
        threads.push_back(k);
      }
    } else if (flag == "--form") {
      if (value == "paper") {
        forms = {VarianceGradient::kPaper};
      } else if (value == "exact") {
        forms = {VarianceGradient::kExact};
      } else if (value == "both") {
        forms = {VarianceGradient::kPaper, VarianceGradient::kExact};
      } else {
        return Usage("--form: paper, exact or both");
      }
    } else if (flag == "--method") {
      absl::StatusOr<Method> parsed = ParseMethod(value);
      if (!parsed.ok()) return Usage(std::string(parsed.status().message()));
      method = *parsed;
    } else {
      return Usage("unknown flag " + flag);
    }
  }

  SearchDistribution dist;
  dist.eta = Eigen::VectorXd::LinSpaced(d, -1.0, 1.0);
  dist.tau = Eigen::VectorXd::Constant(d, 0.7);
  Eigen::VectorXd returns(n);
  for (int i = 0; i < n; ++i) returns[i] = -1.0 - 0.01 * (i % 17);
  const CounterNoise noise(7, 3, n, d, Sampling::kIid);
  const StepRule step;  // the default: normalized, alpha = 1

  struct Row {
    VarianceGradient form;
    int threads;
    double noise_s, iteration_s;
  };
  std::vector<Row> rows;
  for (VarianceGradient form : forms) {
    for (int k : threads) {
      ThreadPool pool(k);
      const double noise_s = NoiseSeconds(noise, &pool, repeats);
      EstimatorWorkspace workspace;  // as the trainer keeps one between iterations
      const double iteration_s = Best(repeats, [&] {
        absl::StatusOr<GradientEstimate> e = EstimateGradient(
            dist, noise, returns, OptionsFor(method, form, 0.1), std::nullopt, &pool, &workspace);
        if (!e.ok()) {
          std::cerr << e.status() << "\n";
          std::exit(1);
        }
        OptimizerState state;
        SearchDistribution next = dist;
        if (absl::Status s = ApplyStep(step, e->direction, &state, &next); !s.ok()) {
          std::cerr << s << "\n";
          std::exit(1);
        }
        g_sink = g_sink + next.eta[0];
      });
      rows.push_back({form, k, noise_s, iteration_s});
    }
  }
  // Before the floor's buffer exists: what the engine itself needed.
  const double engine_rss = PeakRssMib();
  const double floor = FloorSeconds(static_cast<int64_t>(n) * d, repeats);
  std::printf(
      "N = %d, d = %d, method %s, best of %d; floor (one 1-thread pass over N x d "
      "doubles): %.4f s = %.2f GB/s\n\n",
      n, d, std::string(MethodName(method)).c_str(), repeats, floor, 8.0 * n * d / floor / 1e9);
  std::cout << "| grad V form | threads | noise once (s) | normals/s | iteration (s) | "
               "iteration / floor | iteration / noise |\n|---|---|---|---|---|---|---|\n";
  for (const Row& row : rows) {
    std::printf("| %s | %d | %.4f | %.3g | %.4f | %.1f | %.2f |\n",
                std::string(VarianceGradientName(row.form)).c_str(), row.threads, row.noise_s,
                static_cast<double>(n) * d / row.noise_s, row.iteration_s, row.iteration_s / floor,
                row.iteration_s / row.noise_s);
  }
  std::printf("\npeak resident memory of the engine (before the floor's buffer): %.0f MiB\n",
              engine_rss);
  if (rollouts) Rollouts(repeats);
  return 0;
}

}  // namespace
}  // namespace rpgpe

int main(int argc, char** argv) { return rpgpe::Main(argc, argv); }
