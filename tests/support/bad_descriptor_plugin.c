/* A test plugin whose descriptor is invalid: the default of parameter
 * "gain" (5) is outside its own range [0, 1]. */
#include <stddef.h>

#include "rpgpe/env_plugin.h"

static const rpgpe_param_spec kParams[1] = {{"gain", 5.0, 0.0, 1.0, 0, 0, "a gain"}};
static const rpgpe_env_descriptor kDescriptor = {
    "bad-descriptor",
    "1",
    "invalid on purpose",
    1,
    1,
    10,
    0.9,
    1,
    kParams,
    NULL,
    NULL,
    NULL,
    NULL,
    0,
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
