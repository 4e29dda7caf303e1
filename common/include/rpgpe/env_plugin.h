/* rpgpe environment plugins: the stable C ABI (version 2).
 *
 * A plugin is a shared library (built from this header alone: no rpgpe
 * source, no Eigen, no C++ needed) that exports one function,
 *
 *     const rpgpe_env_plugin* rpgpe_env_plugin_v1(void);
 *
 * returning a table that lives as long as the library (a static const
 * object). The entry point keeps its name in every ABI version: the table's
 * abi_version says which fields the plugin's structs have. rpgpe loads it
 * with `rpgpe-worker --plugin PATH.so`, `rpgpe local --plugin PATH.so` or
 * `rpgpe envs --local --plugin PATH.so` and never unloads it. One plugin
 * provides one environment.
 *
 * Contract of the table:
 *   - abi_version must equal RPGPE_ENV_PLUGIN_ABI_VERSION of the header the
 *     plugin was built with. rpgpe loads every version from 1 to its own:
 *     a plugin built with an older header (version 1: no action space) loads
 *     and behaves as it always did. It refuses any other version (the error
 *     names both), so an older rpgpe refuses a version-2 plugin instead of
 *     running its actions undeclared.
 *   - Versions: 1, the first; 2 adds the descriptor's action space
 *     (action_low, action_high, discrete_actions), read only from a table
 *     whose abi_version is at least 2.
 *   - describe() returns a descriptor valid for the library's lifetime. rpgpe
 *     checks it (names, dimensions, ranges; see docs/environments.md) before
 *     registering the environment.
 *   - create() receives every parameter of the schema (the job's values over
 *     the defaults, each already checked against its range), as parallel
 *     arrays of names and values in any order. It returns RPGPE_ENV_OK and
 *     sets *out, or an error code and a NUL-terminated message in `error`
 *     (at most error_size bytes, the terminator included).
 *   - reset() writes state_dim doubles into `state` (the first state of an
 *     episode); step() applies action_dim doubles of `action` (already
 *     clipped to the descriptor's action bounds, when it declares them; for
 *     discrete_actions = n, action[0] is the chosen index, a whole number
 *     in [0, n)), writes the
 *     next state, the reward and whether the episode ended (done != 0 ends
 *     it after this step). rpgpe stops calling step() after done, and starts
 *     every episode with reset(). A non-finite state or reward fails the job
 *     (rpgpe reports the environment and the step); so does an error code,
 *     whose message rpgpe reports.
 *   - destroy() frees an instance; rpgpe calls it exactly once per created
 *     instance.
 *   - Errors are codes and messages only: a C++ plugin must not let an
 *     exception escape through these functions.
 *
 * Reward range (optional, since ABI version 1): a plugin may also export
 *
 *     const rpgpe_env_reward_range* rpgpe_env_plugin_reward_range_v1(void);
 *
 * returning a static table {min, max}: every reward step() can write lies in
 * [min, max], for every accepted parameter value (-HUGE_VAL / HUGE_VAL: no
 * bound on that side). A TRUE bound, never a typical one: the coordinator
 * rejects an answer whose return no rewards in the range can sum to (and
 * blames the worker that sent it). rpgpe looks the symbol up with dlsym
 * after the entry point; a plugin without it has no range, as before, so
 * plugins built with an older header load unchanged, and an older rpgpe
 * ignores the symbol. NaN bounds or min > max refuse the plugin (the error
 * names reward_min or reward_max). Returning NULL refuses it too.
 *
 * Randomness: every random number an environment draws must come from the
 * `rng` passed to reset() and step(). It is bound to the rollout's counter
 * based stream (a pure function of the job seed, the iteration, the sample
 * index and whether it is a test episode), so episodes are reproducible on
 * any worker, and its normals are the same portable bits on every platform.
 * The rng and its context are valid only during the call that receives
 * them: do not keep them.
 *
 * Threading: an instance is used by one thread at a time (rpgpe never calls
 * two functions on one instance concurrently, but successive calls may come
 * from different threads). create(), destroy() and describe() may be called
 * concurrently from several threads, for different instances: a plugin must
 * not keep unsynchronized mutable global state.
 *
 * Crashes: rpgpe-worker runs plugin code only in sandboxed child processes
 * (plugin hosts), so a plugin that crashes fails the chunk it was
 * evaluating, not the worker, and one that crashes or hangs while loading
 * (its constructors, describe(), the fingerprint's probe rollouts) is
 * refused by that worker, which serves the rest. What a plugin forks dies
 * with its host; each host has a memory limit; what a plugin writes to
 * stdout and stderr reaches the worker's log line by line, escaped and
 * rate-limited. `rpgpe local` runs plugins in its own process.
 */
#ifndef RPGPE_ENV_PLUGIN_H_
#define RPGPE_ENV_PLUGIN_H_

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define RPGPE_ENV_PLUGIN_ABI_VERSION 2u

/* The name of the exported entry point, as a string for dlsym. */
#define RPGPE_ENV_PLUGIN_ENTRY_NAME "rpgpe_env_plugin_v1"
/* The optional reward range's entry point (see "Reward range" above). */
#define RPGPE_ENV_PLUGIN_REWARD_RANGE_NAME "rpgpe_env_plugin_reward_range_v1"

/* Return codes. */
#define RPGPE_ENV_OK 0
#define RPGPE_ENV_ERROR 1         /* anything else; the message says what */
#define RPGPE_ENV_BAD_PARAMETER 2 /* create(): parameters it cannot use */

/* The rollout's random stream. Each function takes `context`. */
typedef struct rpgpe_rng {
  void* context;
  uint64_t (*next_u64)(void* context); /* uniform on [0, 2^64) */
  double (*uniform)(void* context);    /* uniform on (0, 1), never 0 or 1 */
  double (*normal)(void* context);     /* standard normal */
} rpgpe_rng;

/* One numeric parameter: its default, its range and a one-line doc. Bounds
 * are inclusive unless marked exclusive; -HUGE_VAL / HUGE_VAL (infinities)
 * mean unbounded. The default must be finite and within the range. */
typedef struct rpgpe_param_spec {
  const char* name; /* 1 to 128 bytes, distinct within the schema */
  double default_value;
  double min;
  double max;
  int32_t min_exclusive; /* nonzero: the bound itself is excluded */
  int32_t max_exclusive;
  const char* doc; /* what it means, its unit */
} rpgpe_param_spec;

typedef struct rpgpe_env_descriptor {
  const char* name;        /* the environment's name in jobs, 1 to 128 bytes */
  const char* version;     /* change it whenever the dynamics change meaning */
  const char* description; /* one line */
  int32_t state_dim;       /* in [1, 1000000] */
  int32_t action_dim;      /* in [1, 1000000] */
  int32_t default_horizon; /* in [1, 1000000] */
  double default_discount; /* in (0, 1] */
  int32_t num_params;      /* entries of `params`, at most 256 */
  const rpgpe_param_spec* params;
  /* NULL, or state_dim entries each: the range the observations usually
   * take (rpgpe sizes RBF grids from it; -HUGE_VAL / HUGE_VAL: unbounded,
   * no grid covers that dimension). Both or neither. */
  const double* observation_low;
  const double* observation_high;
  /* ABI version 2: the action space (docs/environments.md). Zero-initialized
   * (a descriptor written for version 1 and rebuilt with this header), it
   * declares nothing: actions reach step() as the policy computed them. */
  /* NULL, or action_dim entries each: every action is clipped to
   * [action_low[i], action_high[i]] before step() (-HUGE_VAL / HUGE_VAL: no
   * bound on that side). Both or neither; not with discrete_actions. */
  const double* action_low;
  const double* action_high;
  /* 0: continuous actions. n in [2, 65536]: a discrete space of n actions
   * (Gymnasium's Discrete(n)): action_dim must be 1, the policy has n
   * outputs, and step() receives the index of the largest (the first of
   * equals) in action[0]. */
  int32_t discrete_actions;
} rpgpe_env_descriptor;

/* The per-step reward range: min <= reward <= max for every step. */
typedef struct rpgpe_env_reward_range {
  double min; /* -HUGE_VAL: no lower bound */
  double max; /* HUGE_VAL: no upper bound */
} rpgpe_env_reward_range;

typedef struct rpgpe_env_instance rpgpe_env_instance; /* the plugin's own */

typedef struct rpgpe_env_plugin {
  uint32_t abi_version; /* RPGPE_ENV_PLUGIN_ABI_VERSION */
  const rpgpe_env_descriptor* (*describe)(void);
  int (*create)(int32_t num_params, const char* const* names, const double* values,
                rpgpe_env_instance** out, char* error, size_t error_size);
  int (*reset)(rpgpe_env_instance* instance, const rpgpe_rng* rng, double* state, char* error,
               size_t error_size);
  int (*step)(rpgpe_env_instance* instance, const double* action, const rpgpe_rng* rng,
              double* state, double* reward, int32_t* done, char* error, size_t error_size);
  void (*destroy)(rpgpe_env_instance* instance);
} rpgpe_env_plugin;

/* What a plugin exports (define it with this exact signature). */
#if defined(__GNUC__)
__attribute__((visibility("default")))
#endif
const rpgpe_env_plugin*
rpgpe_env_plugin_v1(void);

/* Optional: what a plugin with a reward range exports as well. */
#if defined(__GNUC__)
__attribute__((visibility("default")))
#endif
const rpgpe_env_reward_range*
rpgpe_env_plugin_reward_range_v1(void);

#ifdef __cplusplus
} /* extern "C" */
#endif

#endif /* RPGPE_ENV_PLUGIN_H_ */
