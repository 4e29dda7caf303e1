// Figs. 4 and 5: learning curves on the illustrative task and mountain car.
#include "experiments/curves.h"
#include "experiments/experiments.h"

namespace rpgpe {

JobRequest LqCurvesRequest() {
  JobRequest r;
  r.env.name = "lq";
  r.samples = 2;
  r.iterations = 50;
  r.lambda.lambda0 = 1e-5;
  r.test_episodes = 100;
  r.test_interval = 1;
  return r;
}

JobRequest MountainCarCurvesRequest() {
  JobRequest r;
  r.env.name = "mountain-car";
  r.samples = 10;
  r.horizon = 40;
  r.iterations = 50;
  r.lambda.lambda0 = 1e-6;
  r.eta_init = "normal";
  r.initial_tau = 1.0;
  r.test_episodes = 100;
  r.test_interval = 1;
  return r;
}

namespace {

CurvesConfig LqCurves() {
  CurvesConfig c;
  c.name = "lq";
  c.title = "Fig. 4: illustrative task";
  c.variants = VariantsWithExact();
  c.base = LqCurvesRequest();
  c.claims = PaperLearningCurveClaims();
  c.paper_claims_note =
      "Paper (Fig. 4): R-PGPE outperforms PGPE, R-PGPE_OB outperforms PGPE_OB, PGPE_OB "
      "outperforms PGPE, and R-PGPE_OB is best. eta_0 ~ N(0, 1), tau_0 = 1 (the paper does not "
      "give the starting point of this experiment).\n";
  return c;
}

CurvesConfig MountainCarCurves() {
  CurvesConfig c;
  c.name = "mountain-car";
  c.title = "Fig. 5: mountain car";
  c.variants = VariantsWithExact();
  c.base = MountainCarCurvesRequest();
  c.claims = PaperLearningCurveClaims();
  c.paper_claims_note =
      "Paper (Fig. 5): the regularized methods consistently outperform their counterparts and "
      "R-PGPE_OB performs best. A car that never reaches the goal scores -17.4 "
      "(-sum_{t<40} 0.95^t).\n";
  return c;
}

}  // namespace

absl::StatusOr<ExperimentReport> RunLqCurves(JobRunner& runner, const ExperimentOptions& options,
                                             std::ostream& log) {
  return RunCurves(LqCurves(), runner, options, log);
}

absl::StatusOr<ExperimentReport> RunMountainCarCurves(JobRunner& runner,
                                                      const ExperimentOptions& options,
                                                      std::ostream& log) {
  return RunCurves(MountainCarCurves(), runner, options, log);
}

}  // namespace rpgpe
