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
#ifndef RPGPE_EXPERIMENTS_EXPERIMENT_H_
#define RPGPE_EXPERIMENTS_EXPERIMENT_H_

#include <cstdint>
#include <iosfwd>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/statistics.h"
#include "experiments/job_runner.h"

namespace rpgpe {

struct ExperimentOptions {
  int runs = 0;  // runs per method and start; 0: the paper's count for that experiment
  std::string out_dir = "experiments";
  uint64_t seed = 2015;
  bool plot = true;  // run gnuplot (the .gp scripts are written either way)
  std::string gnuplot = "gnuplot";
  double lambda0 = 0;    // > 0: overrides every job's lambda0 (a sensitivity study)
  int grid_threads = 0;  // threads for the J(eta, tau) contour grid (0: all cores)
  // The learning curves' x axis: "iterations", "episodes" (training rollouts
  // so far: N per iteration) or "seconds" (the jobs' own wall time so far,
  // from the records' timing field, averaged over runs: not reproducible).
  std::string x_axis = "iterations";
  // Formats of the gnuplot figures besides PNG (which is always drawn: the
  // summaries link to it): any of "png", "svg", "pdf". The brush renderings
  // (strokes, trajectory, composite) are PNG only.
  std::vector<std::string> figure_formats = {"png"};
  // head-to-head: the environments ("lq", "mountain-car", "brush",
  // "cartpole"; empty = all four), the pilot's runs per variant (0: no pilot;
  // then `runs` or 100 runs are reported) and the most runs the pilot may
  // choose.
  std::vector<std::string> envs;
  int pilot_runs = 30;
  int max_runs = 200;
};

// Statistics of one set of numbers.
struct MeanSe {
  double mean = 0.0;
  double se = 0.0;  // standard error of the mean: sample sd / sqrt(n) (0 when n < 2)
  int n = 0;
};
MeanSe Summarize(const std::vector<double>& values);

// ------------------------------------------------------------ claims and verdicts
//
// Every claim is tested on paired samples (a[i], b[i] from the same run
// seed) with a two-sided paired t-test of d = a - b (common/statistics.h):
// mean difference, 95% confidence interval mean -+ t_{0.975, n-1} se, and
// p-value P(|T_{n-1}| >= |t|). The claims of one experiment form one family:
// their p-values are Holm-adjusted together (DecideClaims), and the verdict
// is taken at the adjusted 5% level:
//   n < kMinRunsForVerdict         "too few runs (n = N < 5)", no verdict;
//   adjusted p < 0.05, mean > 0    "reproduced" (comparison: "exact form is better");
//   adjusted p < 0.05, mean < 0    "opposite" (comparison: "exact form is worse");
//   otherwise                      "not reproduced" (comparison: "no detectable change").
// A head-to-head claim reads "A is better", "B is better" or "no detectable
// difference" in the same three cases.
// A decision on the sign from a two-sided test at level alpha errs in
// direction with probability at most alpha / 2 per claim; Holm keeps the
// chance of any false "reproduced" or "opposite" in the family below 5%.
// The 95% interval is per claim (not adjusted): an interval that excludes 0
// can still be "not reproduced" after the adjustment.
inline constexpr int kMinRunsForVerdict = 5;
inline constexpr double kFamilyAlpha = 0.05;

enum class ClaimKind {
  kPaper,       // the paper's "a > b"
  kComparison,  // ours: does a differ from b at all (exact grad V vs the paper's form)
  kHeadToHead,  // configuration a against b, either may win: "A is better", "B is better",
                // "no detectable difference" (a_label and b_label name them)
};

struct ClaimResult {
  std::string claim;  // "R-PGPE_OB outperforms PGPE_OB"
  ClaimKind kind = ClaimKind::kPaper;
  int n = 0;            // paired runs
  double mean = 0.0;    // mean of a - b
  double se = 0.0;      // its standard error (NaN when n < 2)
  double ci_low = 0.0;  // 95% confidence interval of the mean (NaN when n < 2)
  double ci_high = 0.0;
  double p = 1.0;                // two-sided paired t-test p-value (NaN when n < 2)
  double p_holm = 1.0;           // Holm-adjusted within the experiment (NaN when n < 5)
  std::string a_label, b_label;  // kHeadToHead: the two configurations
  std::string verdict;           // set by DecideClaims
  // "mean +0.185, 95% CI [-0.85, +1.22], p = 0.41, Holm p = 1, n = 2"
  std::string Measured() const;
};

// The paired test of `claim` on a[i] - b[i] (sizes must match). Leaves
// p_holm and verdict to DecideClaims. HeadToHead: the claim "A vs B" of kind
// kHeadToHead.
ClaimResult TestClaim(std::string claim, const std::vector<double>& a, const std::vector<double>& b,
                      ClaimKind kind = ClaimKind::kPaper);

ClaimResult HeadToHead(const std::string& a_label, const std::vector<double>& a,
                       const std::string& b_label, const std::vector<double>& b);

// Holm-adjusts the p-values of the claims with n >= kMinRunsForVerdict
// together and sets every claim's p_holm and verdict (rules above).
void DecideClaims(std::vector<ClaimResult>* claims);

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

// "trajectories", "one-step", "lq", "mountain-car", "brush": the paper's,
// in the order `all` runs them.
std::vector<std::string> ExperimentNames();
// Those and the others ("head-to-head").
std::vector<std::string> AllExperimentNames();

// Runs one experiment. Progress lines go to `log`. InvalidArgument for an
// unknown name or bad options; the first failed job fails the experiment
// (its error names the job).
absl::StatusOr<ExperimentReport> RunExperiment(const std::string& name, JobRunner& runner,
                                               const ExperimentOptions& options, std::ostream& log);

}  // namespace rpgpe

#endif  // RPGPE_EXPERIMENTS_EXPERIMENT_H_
