/* A test plugin built for another ABI version (99): rpgpe must refuse it
 * before calling anything else of its table. */
#include <stddef.h>

#include "rpgpe/env_plugin.h"

static const rpgpe_env_plugin kPlugin = {99u, NULL, NULL, NULL, NULL, NULL};

const rpgpe_env_plugin* rpgpe_env_plugin_v1(void) { return &kPlugin; }
