/* A test plugin that crashes on purpose (tests/plugin_test.cc and
 * plugin_e2e_test.cc). Environment "crashy": state_dim 1, action_dim 1.
 *
 * The state is the constant 1, so with the default linear policy (identity
 * features, no bias) the action is theta_0: the parameter
 * crash_when_action_above makes exactly the samples whose theta_0 exceeds
 * it crash, at step crash_step, the way crash_mode says (0: abort(), i.e.
 * SIGABRT; 1: _exit(3); 2: an error code with a message, which is no
 * crash). Reward r_t = -(a - 0.5)^2 + 0.01 z_t, z_t a normal of the
 * rollout's stream.
 *
 * When the environment variable RPGPE_TEST_CRASH_ONCE_FILE names a file
 * that exists, the first step of any rollout removes it and aborts: one
 * crash in the whole test, whichever process gets it.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "rpgpe/env_plugin.h"

enum { kCrashMode, kCrashStep, kCrashWhenActionAbove, kNumParams };

static const rpgpe_param_spec kParams[kNumParams] = {
    {"crash_mode", 0.0, 0.0, 2.0, 0, 0, "0: abort(); 1: _exit(3); 2: return an error code"},
    {"crash_step", 2.0, 1.0, 1000.0, 0, 0, "the step at which a crashing sample crashes"},
    {"crash_when_action_above", 1e300, -HUGE_VAL, HUGE_VAL, 0, 0,
     "samples whose action (theta_0) exceeds this crash"},
};

static const rpgpe_env_descriptor kDescriptor = {
    "crashy", "1",        "A test environment that crashes on chosen samples",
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
  ++env->step;
  const char* once = getenv("RPGPE_TEST_CRASH_ONCE_FILE");
  if (env->step == 1 && once != NULL && once[0] != '\0' && unlink(once) == 0) abort();
  if (env->step == (int)env->p[kCrashStep] && action[0] > env->p[kCrashWhenActionAbove]) {
    const int mode = (int)env->p[kCrashMode];
    if (mode == 0) abort();
    if (mode == 1) _exit(3);
    snprintf(error, error_size, "action %g is above crash_when_action_above", action[0]);
    return RPGPE_ENV_ERROR;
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
