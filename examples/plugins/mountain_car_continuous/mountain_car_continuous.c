/* MountainCarContinuous-v0 as an rpgpe environment plugin (C, built from
 * rpgpe/env_plugin.h alone): the example of a plugin that declares its
 * action bounds (plugin ABI version 2).
 *
 * Dynamics, reward and limits of Gymnasium's MountainCarContinuous-v0
 * (gymnasium/envs/classic_control/continuous_mountain_car.py, after OpenAI
 * Gym's), as its documentation states them, the same operations in the same
 * order as the SDK's stand-in python/rpgpe/envs/mountain_car_continuous.py
 * (so the two are one build: the same fingerprint):
 *
 *   force = clip(a, -1, 1)
 *   v'    = clip(v + force 0.0015 - 0.0025 cos(3 x), -0.07, 0.07)
 *   x'    = clip(x + v', -1.2, 0.6);  v' = 0 when x' = -1.2 and v' < 0
 *   done when x' >= 0.45 and v' >= 0
 *   reward = (100 if done else 0) - 0.1 a^2
 *
 * with `a` the action step() receives. The descriptor declares the action
 * bounds [-1, 1], so rpgpe clips the policy's output before step(): the
 * reward's -0.1 a^2 then charges at most 0.1 per step, as in Gymnasium with
 * its action space respected. Reset: x ~ U(-0.6, -0.4) from the rollout's
 * stream, v = 0. 999 steps, discount 1 (returns compare with Gymnasium's:
 * solved is a mean of 90).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "rpgpe/env_plugin.h"

static const double kObservationLow[2] = {-1.2, -0.07};
static const double kObservationHigh[2] = {0.6, 0.07};
static const double kActionLow[1] = {-1.0};
static const double kActionHigh[1] = {1.0};

static const rpgpe_env_descriptor kDescriptor = {
    .name = "mountain-car-continuous",
    .version = "1",
    .description = "MountainCarContinuous-v0 (Gymnasium's dynamics and reward), actions clipped "
                   "to [-1, 1]; 999 steps",
    .state_dim = 2,
    .action_dim = 1,
    .default_horizon = 999,
    .default_discount = 1.0,
    .num_params = 0,
    .params = NULL,
    .observation_low = kObservationLow,
    .observation_high = kObservationHigh,
    .action_low = kActionLow,
    .action_high = kActionHigh,
    .discrete_actions = 0,
};

struct rpgpe_env_instance {
  double x, v;
};

static const rpgpe_env_descriptor* Describe(void) { return &kDescriptor; }

static int Create(int32_t num_params, const char* const* names, const double* values,
                  rpgpe_env_instance** out, char* error, size_t error_size) {
  (void)names;
  (void)values;
  if (num_params != 0) {
    snprintf(error, error_size, "takes no parameters, got %d", (int)num_params);
    return RPGPE_ENV_BAD_PARAMETER;
  }
  rpgpe_env_instance* env = (rpgpe_env_instance*)calloc(1, sizeof(rpgpe_env_instance));
  if (env == NULL) {
    snprintf(error, error_size, "out of memory");
    return RPGPE_ENV_ERROR;
  }
  *out = env;
  return RPGPE_ENV_OK;
}

static int Reset(rpgpe_env_instance* env, const rpgpe_rng* rng, double* state, char* error,
                 size_t error_size) {
  (void)error;
  (void)error_size;
  env->x = -0.6 + 0.2 * rng->uniform(rng->context);
  env->v = 0.0;
  state[0] = env->x;
  state[1] = env->v;
  return RPGPE_ENV_OK;
}

static double Clip(double value, double low, double high) {
  return value < low ? low : (value > high ? high : value);
}

static int Step(rpgpe_env_instance* env, const double* action, const rpgpe_rng* rng, double* state,
                double* reward, int32_t* done, char* error, size_t error_size) {
  (void)rng;
  (void)error;
  (void)error_size;
  const double a = action[0];
  const double force = Clip(a, -1.0, 1.0);
  double v = env->v + force * 0.0015 - 0.0025 * cos(3.0 * env->x);
  v = Clip(v, -0.07, 0.07);
  const double x = Clip(env->x + v, -1.2, 0.6);
  if (x == -1.2 && v < 0.0) v = 0.0;
  env->x = x;
  env->v = v;
  state[0] = x;
  state[1] = v;
  *done = x >= 0.45 && v >= 0.0;
  *reward = (*done ? 100.0 : 0.0) - 0.1 * a * a;
  return RPGPE_ENV_OK;
}

static void Destroy(rpgpe_env_instance* env) { free(env); }

static const rpgpe_env_plugin kPlugin = {
    RPGPE_ENV_PLUGIN_ABI_VERSION, Describe, Create, Reset, Step, Destroy,
};

const rpgpe_env_plugin* rpgpe_env_plugin_v1(void) { return &kPlugin; }
