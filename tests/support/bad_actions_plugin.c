/* A test plugin (ABI version 2) whose action space is invalid: Discrete(3)
 * with action_dim 2 (a discrete space takes one index). */
#include <stddef.h>

#include "rpgpe/env_plugin.h"

static const rpgpe_env_descriptor kDescriptor = {
    .name = "bad-actions",
    .version = "1",
    .description = "invalid on purpose",
    .state_dim = 1,
    .action_dim = 2,
    .default_horizon = 10,
    .default_discount = 0.9,
    .discrete_actions = 3,
};

static const rpgpe_env_descriptor* Describe(void) { return &kDescriptor; }
static int Create(int32_t n, const char* const* names, const double* values,
                  rpgpe_env_instance** out, char* error, size_t error_size) {
  (void)n, (void)names, (void)values, (void)out, (void)error, (void)error_size;
  return RPGPE_ENV_ERROR;
}
static int Reset(rpgpe_env_instance* e, const rpgpe_rng* r, double* s, char* error, size_t n) {
  (void)e, (void)r, (void)s, (void)error, (void)n;
  return RPGPE_ENV_ERROR;
}
static int Step(rpgpe_env_instance* e, const double* a, const rpgpe_rng* r, double* s, double* rw,
                int32_t* d, char* error, size_t n) {
  (void)e, (void)a, (void)r, (void)s, (void)rw, (void)d, (void)error, (void)n;
  return RPGPE_ENV_ERROR;
}
static void Destroy(rpgpe_env_instance* e) { (void)e; }

static const rpgpe_env_plugin kPlugin = {
    RPGPE_ENV_PLUGIN_ABI_VERSION, Describe, Create, Reset, Step, Destroy,
};

const rpgpe_env_plugin* rpgpe_env_plugin_v1(void) { return &kPlugin; }
