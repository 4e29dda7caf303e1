// "synthetic": an environment whose cost per step is configurable, for
// benchmarks (the dispatch overhead per rollout can be read off by varying
// step_us) and load tests. Not a learning task of the paper.
//
// State: 4 values, s_1 ~ N(0, 1) each; action: 1-D;
//   s' = 0.9 s + 0.1 a (every component), r = -(a - mean(s))^2.
// Each Step busy-waits step_us microseconds of wall time (0: free), so a
// rollout of T steps costs about T * step_us. Parameter (default): step_us
// (0) in [0, 1e6]. Job defaults: T = 10, gamma = 0.99, identity features,
// no bias (d = 4; an "mlp" policy makes d as large as wanted).
#ifndef RPGPE_COMMON_ENVIRONMENTS_SYNTHETIC_H_
#define RPGPE_COMMON_ENVIRONMENTS_SYNTHETIC_H_

#include "common/environment.h"

namespace rpgpe {

void RegisterSynthetic(EnvironmentRegistry* registry);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ENVIRONMENTS_SYNTHETIC_H_
