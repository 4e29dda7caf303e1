// Figs. 4 and 5: learning curves on the illustrative task and mountain car.
#include <utility>

#include "experiments/curves.h"
#include "experiments/experiments.h"

namespace rpgpe {

JobRequest LqCurvesRequest() { return CurvesRequest("lq", /*samples=*/2, /*lambda0=*/1e-5); }

JobRequest MountainCarCurvesRequest() {
  JobRequest r = CurvesRequest("mountain-car", /*samples=*/10, /*lambda0=*/1e-6);
  r.horizon = 40;
  r.eta_init = "normal";
  r.initial_tau = 1.0;
  return r;
}

namespace {

// A figure of learning curves: its experiment's name, its title and what
// the paper claims of it (under the figure).
struct Figure {
  const char* name;
  const char* title;
  const char* paper_claims_note;
};

constexpr Figure kFig4 = {
    "lq", "Fig. 4: illustrative task",
    "Paper (Fig. 4): R-PGPE outperforms PGPE, R-PGPE_OB outperforms PGPE_OB, PGPE_OB outperforms "
    "PGPE, and R-PGPE_OB is best. eta_0 ~ N(0, 1), tau_0 = 1 (the paper does not give the "
    "starting point of this experiment).\n"};

constexpr Figure kFig5 = {
    "mountain-car", "Fig. 5: mountain car",
    "Paper (Fig. 5): the regularized methods consistently outperform their counterparts and "
    "R-PGPE_OB performs best. A car that never reaches the goal scores -17.4 "
    "(-sum_{t<40} 0.95^t).\n"};

// Figs. 4 and 5: every method in both grad V forms on `base`, checked
// against the claims both figures make.
CurvesConfig PaperCurves(const Figure& figure, JobRequest base) {
  CurvesConfig c;
  c.name = figure.name;
  c.title = figure.title;
  c.variants = VariantsWithExact();
  c.base = std::move(base);
  c.claims = PaperLearningCurveClaims();
  c.paper_claims_note = figure.paper_claims_note;
  return c;
}

}  // namespace

absl::StatusOr<ExperimentReport> RunLqCurves(JobRunner& runner, const ExperimentOptions& options,
                                             std::ostream& log) {
  return RunCurves(PaperCurves(kFig4, LqCurvesRequest()), runner, options, log);
}

absl::StatusOr<ExperimentReport> RunMountainCarCurves(JobRunner& runner,
                                                      const ExperimentOptions& options,
                                                      std::ostream& log) {
  return RunCurves(PaperCurves(kFig5, MountainCarCurvesRequest()), runner, options, log);
}

}  // namespace rpgpe
