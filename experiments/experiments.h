// The paper's experiments (section 4), one function each, registered by
// name in experiments/experiment.cc.
#ifndef RPGPE_EXPERIMENTS_EXPERIMENTS_H_
#define RPGPE_EXPERIMENTS_EXPERIMENTS_H_

#include <ostream>

#include "absl/status/statusor.h"
#include "experiments/experiment.h"
#include "experiments/job_runner.h"

namespace rpgpe {

// Fig. 1 (trajectories.cc).
absl::StatusOr<ExperimentReport> RunTrajectories(JobRunner& runner,
                                                 const ExperimentOptions& options,
                                                 std::ostream& log);
// Figs. 2 and 3 (one_step.cc).
absl::StatusOr<ExperimentReport> RunOneStep(JobRunner& runner, const ExperimentOptions& options,
                                            std::ostream& log);
// Figs. 4 and 5 (learning_curves.cc).
absl::StatusOr<ExperimentReport> RunLqCurves(JobRunner& runner, const ExperimentOptions& options,
                                             std::ostream& log);
absl::StatusOr<ExperimentReport> RunMountainCarCurves(JobRunner& runner,
                                                      const ExperimentOptions& options,
                                                      std::ostream& log);
// Fig. 7 (brush.cc).
absl::StatusOr<ExperimentReport> RunBrushCurves(JobRunner& runner, const ExperimentOptions& options,
                                                std::ostream& log);

// The field's PGPE against the paper's (head_to_head.cc).
absl::StatusOr<ExperimentReport> RunHeadToHead(JobRunner& runner, const ExperimentOptions& options,
                                               std::ostream& log);

}  // namespace rpgpe

#endif  // RPGPE_EXPERIMENTS_EXPERIMENTS_H_
