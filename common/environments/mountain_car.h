// The mountain car task of the paper (section 4.2), registered as
// "mountain-car".
//
// State s = (x, v), x in [-1.2, 0.5], v in [-1.5, 1.5]; action a is a 1-D
// force. One step, with mass w, friction k and time step dt:
//   a  <- clip(a, -max_force, max_force)          (only when max_force > 0)
//   v' =  clip(v + (-9.8 w cos(3 x) + a / w - k v) dt, -1.5, 1.5)
//   x' =  x + v' dt
//   if x' <= -1.2: x' = -1.2, v' = 0               (inelastic left wall)
//   if x' >  0.5:  x' = 0.5
//   reward +1 and the episode ends when x' >= goal, else reward -1.
// Episodes start deterministically at the valley bottom x = -pi/6, v = 0
// (no random numbers are drawn). Parameters (defaults): mass (0.2) > 0,
// friction (0.3) >= 0, dt (0.1) > 0, goal (0.45) in (-1.2, 0.5],
// max_force (0, meaning unbounded) >= 0. Defaults for a job: T = 40,
// gamma = 0.95, features "rbf" with the paper's 12 unit-width kernels on
// {-1.2, -0.35, 0.5} x {-1.5, -0.5, 0.5, 1.5}, no bias (d = 12).
#ifndef RPGPE_COMMON_ENVIRONMENTS_MOUNTAIN_CAR_H_
#define RPGPE_COMMON_ENVIRONMENTS_MOUNTAIN_CAR_H_

#include "common/environment.h"

namespace rpgpe {

// Adds "mountain-car" to `registry`. Called by EnvironmentRegistry::Global().
void RegisterMountainCar(EnvironmentRegistry* registry);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ENVIRONMENTS_MOUNTAIN_CAR_H_
