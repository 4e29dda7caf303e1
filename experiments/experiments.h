// The paper's experiments (section 4), one function each, registered by
// name in experiments/experiment.cc.
#ifndef RPGPE_EXPERIMENTS_EXPERIMENTS_H_
#define RPGPE_EXPERIMENTS_EXPERIMENTS_H_

#include <ostream>

#include "absl/status/statusor.h"
#include "experiments/experiment.h"
#include "experiments/job_runner.h"

namespace rpgpe {

// What every experiment is: it runs its jobs on `runner` (options.runs,
// seed, output directory: ExperimentOptions), writes its CSVs, figures and
// markdown, logs progress to `log` and returns the report (its claims'
// verdicts).
using Experiment = absl::StatusOr<ExperimentReport>(JobRunner& runner,
                                                    const ExperimentOptions& options,
                                                    std::ostream& log);

Experiment RunTrajectories;       // Fig. 1 (trajectories.cc)
Experiment RunOneStep;            // Figs. 2 and 3 (one_step.cc)
Experiment RunLqCurves;           // Fig. 4 (learning_curves.cc)
Experiment RunMountainCarCurves;  // Fig. 5 (learning_curves.cc)
Experiment RunBrushCurves;        // Fig. 7 (brush.cc)
Experiment RunHeadToHead;         // the field's PGPE against the paper's (head_to_head.cc)

}  // namespace rpgpe

#endif  // RPGPE_EXPERIMENTS_EXPERIMENTS_H_
