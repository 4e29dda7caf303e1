/* A test plugin whose step() can loop forever (tests/plugin_test.cc and
 * plugin_e2e_test.cc: the worker's rollout budget for a step that never
 * returns). Environment "looper": state_dim 1, action_dim 1.
 *
 * The state is the constant 1, so with the default linear policy (identity
 * features, no bias) the action is theta_0. When loop_at_step is positive,
 * the samples whose theta_0 exceeds loop_when_action_above (by default
 * every sample) stall in the step() numbered loop_at_step: with stall_ms 0
 * (the default) it never returns, sleeping forever (no CPU) until the
 * process is killed; with stall_ms > 0 it sleeps that long and returns. With
 * loop_at_step 0 (the default) it is an ordinary cheap environment: reward
 * r_t = -(a - 0.5)^2 + 0.01 z_t, z_t a normal of the rollout's stream.
 */
#define _POSIX_C_SOURCE 200809L /* nanosleep */

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "rpgpe/env_plugin.h"

enum { kLoopAtStep, kLoopWhenActionAbove, kStallMs, kNumParams };

static const rpgpe_param_spec kParams[kNumParams] = {
    {"loop_at_step", 0.0, 0.0, 1000000.0, 0, 0,
     "the step at which looping samples stall (0: none; see stall_ms)"},
    {"loop_when_action_above", -1e300, -HUGE_VAL, HUGE_VAL, 0, 0,
     "only samples whose action (theta_0) exceeds this stall"},
    {"stall_ms", 0.0, 0.0, 1000000.0, 0, 0,
     "0: the looping step never returns; > 0: it sleeps this many ms and returns"},
};

static const rpgpe_env_descriptor kDescriptor = {
    "looper", "1",        "A test environment whose step() never returns on chosen samples",
    1,        1,          5,
    1.0,      kNumParams, kParams,
    NULL,     NULL,       NULL,
    NULL,     0,
};

struct rpgpe_env_instance {
  double p[kNumParams];
  int step;
};

static const rpgpe_env_descriptor* Describe(void) { return &kDescriptor; }

static int Create(int32_t num_params, const char* const* names, const double* values,
                  rpgpe_env_instance** out, char* error, size_t error_size) {
  rpgpe_env_instance* env = (rpgpe_env_instance*)calloc(1, sizeof(rpgpe_env_instance));
  if (env == NULL) {
    snprintf(error, error_size, "out of memory");
    return RPGPE_ENV_ERROR;
  }
  for (int i = 0; i < kNumParams; ++i) env->p[i] = kParams[i].default_value;
  for (int32_t j = 0; j < num_params; ++j) {
    for (int i = 0; i < kNumParams; ++i) {
      if (strcmp(names[j], kParams[i].name) == 0) env->p[i] = values[j];
    }
  }
  *out = env;
  return RPGPE_ENV_OK;
}

static int Reset(rpgpe_env_instance* env, const rpgpe_rng* rng, double* state, char* error,
                 size_t error_size) {
  (void)rng;
  (void)error;
  (void)error_size;
  env->step = 0;
  state[0] = 1.0;
  return RPGPE_ENV_OK;
}

static int Step(rpgpe_env_instance* env, const double* action, const rpgpe_rng* rng, double* state,
                double* reward, int32_t* done, char* error, size_t error_size) {
  (void)error;
  (void)error_size;
  ++env->step;
  const int loop_at = (int)env->p[kLoopAtStep];
  if (loop_at > 0 && env->step == loop_at && action[0] > env->p[kLoopWhenActionAbove]) {
    const long stall_ms = (long)env->p[kStallMs];
    if (stall_ms == 0) {
      for (;;) sleep(1); /* never returns; killing the process ends it */
    }
    struct timespec left = {stall_ms / 1000, (stall_ms % 1000) * 1000000L};
    while (nanosleep(&left, &left) != 0) {
    }
  }
  const double d = action[0] - 0.5;
  *reward = -d * d + 0.01 * rng->normal(rng->context);
  state[0] = 1.0;
  *done = 0;
  return RPGPE_ENV_OK;
}

static void Destroy(rpgpe_env_instance* env) { free(env); }

static const rpgpe_env_plugin kPlugin = {
    RPGPE_ENV_PLUGIN_ABI_VERSION, Describe, Create, Reset, Step, Destroy,
};

const rpgpe_env_plugin* rpgpe_env_plugin_v1(void) { return &kPlugin; }
