// The paper's experiments (section 4) as runnable, reproducible commands.
//
// Each experiment builds its jobs (one per method, start and run), runs them
// through a JobRunner (in-process or through a coordinator: same numbers),
// and writes into options.out_dir/NAME/:
//   NAME.csv          one row per job and iteration (see kCsvHeader)
//   NAME-*.dat        the aggregated series gnuplot draws
//   NAME.gp           the gnuplot script (rerun: `gnuplot NAME.gp` there)
//   NAME*.png         the figures
//   summary.md        final returns per method (mean +- standard error) and
//                     each of the paper's claims with a verdict
// Per-job seeds derive from (options.seed, experiment, start, run) only, so a
// rerun gives the same numbers, and all methods of one run share a seed
// (their comparison is paired: same initial eta, same first batch noise).
#ifndef RPGPE_CLIENT_EXPERIMENT_H_
#define RPGPE_CLIENT_EXPERIMENT_H_

#include <cstdint>
#include <iosfwd>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "client/job_runner.h"

namespace rpgpe {

struct ExperimentOptions {
  int runs = 0;  // runs per method and start; 0: the paper's count for that experiment
  std::string out_dir = "experiments";
  uint64_t seed = 2015;
  bool plot = true;  // run gnuplot (the .gp scripts are written either way)
  std::string gnuplot = "gnuplot";
  double lambda0 = 0;    // > 0: overrides every job's lambda0 (a sensitivity study)
  int grid_threads = 0;  // threads for the J(eta, tau) contour grid (0: all cores)
};

// Statistics of one set of numbers.
struct MeanSe {
  double mean = 0.0;
  double se = 0.0;  // standard error of the mean: sample sd / sqrt(n) (0 when n < 2)
  int n = 0;
};
MeanSe Summarize(const std::vector<double>& values);

// The verdict on a claim "a > b" from paired samples (a[i], b[i] from the
// same seed): with d = a - b, "reproduced" when mean(d) > 2 se(d),
// "not reproduced" when mean(d) < -2 se(d) (the opposite holds) or when every
// d is exactly 0, otherwise "inconclusive at n runs". 2 se is a two-sided
// normal 95% interval for the mean difference.
std::string PairedVerdict(const std::vector<double>& a, const std::vector<double>& b);

struct ClaimResult {
  std::string claim;     // "R-PGPE_OB > PGPE_OB (final test return)"
  std::string measured;  // "+1.23 +- 0.40 (20 paired runs)"
  std::string verdict;
};

struct ExperimentReport {
  std::string name;
  std::string title;     // "Fig. 5: mountain car"
  std::string markdown;  // the summary section (tables, claims, figures)
  std::vector<ClaimResult> claims;
  std::vector<std::string> files;  // everything written, relative to out_dir
  double seconds = 0.0;
};

inline constexpr char kCsvHeader[] =
    "experiment,variant,method,variance_gradient,start,run,seed,iteration,mean_return,"
    "test_return,lambda,v_hat,baseline,eta_0,tau_0";

// "trajectories", "one-step", "lq", "mountain-car", "brush", in the order
// `all` runs them.
std::vector<std::string> ExperimentNames();

// Runs one experiment. Progress lines go to `log`. InvalidArgument for an
// unknown name or bad options; the first failed job fails the experiment
// (its error names the job).
absl::StatusOr<ExperimentReport> RunExperiment(const std::string& name, JobRunner& runner,
                                               const ExperimentOptions& options, std::ostream& log);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_EXPERIMENT_H_
