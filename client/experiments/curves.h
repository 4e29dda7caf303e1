// The learning-curve experiments (Figs. 4, 5 and 7): every variant trained
// for K iterations over R runs, the test return measured at every
// iteration, curves with standard errors and the paper's claims on the
// final test return.
#ifndef RPGPE_CLIENT_EXPERIMENTS_CURVES_H_
#define RPGPE_CLIENT_EXPERIMENTS_CURVES_H_

#include <functional>
#include <ostream>
#include <string>
#include <utility>
#include <vector>

#include "client/experiments/support.h"

namespace rpgpe {

struct CurvesConfig {
  std::string name;
  std::string title;
  std::vector<Variant> variants;
  JobRequest base;  // everything but method, variance_gradient and seed
  int default_runs = 20;
  std::string paper_claims_note;
  // Paper claims as (better, worse) variant labels; every pair must be in
  // `variants`.
  std::vector<std::pair<std::string, std::string>> claims;
  // Runs after the curves with every job and outcome; appends to the
  // markdown (e.g. the brush experiment's renderings).
  std::function<absl::Status(const std::vector<ExperimentJob>&, const std::vector<JobOutcome>&,
                             ExperimentOutput&, std::string*)>
      extra;
};

// The claims of Figs. 4 and 5: R-PGPE > PGPE, R-PGPE_OB > PGPE_OB,
// PGPE_OB > PGPE, R-PGPE_OB > PGPE, R-PGPE_OB > R-PGPE.
std::vector<std::pair<std::string, std::string>> PaperLearningCurveClaims();

// Final test return per variant and run, the curve data and the figure.
absl::StatusOr<ExperimentReport> RunCurves(const CurvesConfig& config, JobRunner& runner,
                                           const ExperimentOptions& options, std::ostream& log);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_EXPERIMENTS_CURVES_H_
