// The illustrative task of the paper (section 4.1), registered as "lq".
//
// State and action are 1-D. s_1 ~ N(0, initial_std^2);
//   s_{t+1} = s_t + a_t + eps,  eps ~ N(0, noise^2);
//   r_t = exp(-s_t^2 / 2 - a_t^2 / 2) + 1  (on the state before the step).
// Episodes never end early. Parameters (defaults): noise (0.3) >= 0,
// initial_std (1) >= 0. Defaults for a job: T = 10, gamma = 0.99, features
// "identity" without bias, i.e. the paper's policy a = theta s (d = 1).
//
// Randomness: Reset draws one normal, every Step draws one normal (also when
// noise is 0), so a stream yields the same episode for any parameters.
#ifndef RPGPE_COMMON_ENVIRONMENTS_LQ_H_
#define RPGPE_COMMON_ENVIRONMENTS_LQ_H_

#include "common/environment.h"

namespace rpgpe {

// Adds "lq" to `registry`. Called by EnvironmentRegistry::Global().
void RegisterLq(EnvironmentRegistry* registry);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ENVIRONMENTS_LQ_H_
