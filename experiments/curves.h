// The learning-curve experiments (Figs. 4, 5 and 7): every variant trained
// for K iterations over R runs, the test return measured at every
// iteration, curves with standard errors and the paper's claims on the
// final test return.
#ifndef RPGPE_EXPERIMENTS_CURVES_H_
#define RPGPE_EXPERIMENTS_CURVES_H_

#include <functional>
#include <ostream>
#include <string>
#include <utility>
#include <vector>

#include "experiments/support.h"

namespace rpgpe {

struct CurvesConfig {
  std::string name;
  std::string title;
  std::vector<Variant> variants;
  JobRequest base;  // everything but method, variance_gradient and seed
  int default_runs = 20;
  int runs = 0;  // > 0: exactly this many runs, whatever options.runs says
  std::string paper_claims_note;
  // Paper claims as (better, worse) variant labels; every pair must be in
  // `variants`.
  std::vector<std::pair<std::string, std::string>> claims;
  // Head-to-head claims as (a, b) variant labels: "a vs b", either may win
  // (HeadToHead). Tested in the same Holm family as `claims`.
  std::vector<std::pair<std::string, std::string>> comparisons;
  // Adds the exact-vs-paper grad V comparisons when both forms are run.
  bool exact_vs_paper = true;
  // The seed stream: run r's seed is RunSeed(seed, name, seed_stream, r, 0).
  // A pilot uses another stream than the reported runs, so their seeds are
  // disjoint.
  int seed_stream = 0;
  // The seed's experiment name ("" = name): a pilot written to another
  // directory can keep the seeds of its experiment's stream.
  std::string seed_name;
  // A sentence under the figure's title (e.g. the configuration).
  std::string table_note;
  // Runs after the curves with every job and outcome; appends to the
  // markdown (e.g. the brush experiment's renderings).
  std::function<absl::Status(const std::vector<ExperimentJob>&, const std::vector<JobOutcome>&,
                             ExperimentOutput&, std::string*)>
      extra;
};

// What every learning-curve job shares: `env`, N = `samples`, lambda_0 =
// `lambda0`, 50 iterations, a test return (100 episodes) at every
// iteration; the rest at the environment's and the spec's defaults.
JobRequest CurvesRequest(std::string env, int samples, double lambda0);

// The job configurations of Figs. 4, 5 and 7 (everything but method,
// variance gradient and seed): what `experiment lq`, `mountain-car` and
// `brush` run, and what head-to-head starts from.
JobRequest LqCurvesRequest();           // learning_curves.cc
JobRequest MountainCarCurvesRequest();  // learning_curves.cc
JobRequest BrushCurvesRequest();        // brush.cc

// The claims of Figs. 4 and 5: R-PGPE > PGPE, R-PGPE_OB > PGPE_OB,
// PGPE_OB > PGPE, R-PGPE_OB > PGPE, R-PGPE_OB > R-PGPE.
std::vector<std::pair<std::string, std::string>> PaperLearningCurveClaims();

// Final test return per variant and run, the curve data and the figure.
// config.runs overrides options.runs when > 0.
absl::StatusOr<ExperimentReport> RunCurves(const CurvesConfig& config, JobRunner& runner,
                                           const ExperimentOptions& options, std::ostream& log);

}  // namespace rpgpe

#endif  // RPGPE_EXPERIMENTS_CURVES_H_
