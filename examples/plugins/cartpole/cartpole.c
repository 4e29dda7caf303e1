/* Cart-pole as an rpgpe environment plugin (C, built from
 * rpgpe/env_plugin.h alone).
 *
 * Dynamics: Barto, Sutton & Anderson, "Neuronlike adaptive elements that can
 * solve difficult learning control problems", IEEE Trans. SMC 13(5), 1983,
 * with the equations and constants of Gymnasium's CartPole-v1
 * (gymnasium/envs/classic_control/cartpole.py, explicit Euler integration),
 * except that the action is a continuous force F = clip(a, -force_max,
 * force_max) instead of +-force_mag:
 *
 *   temp   = (F + m_p l w^2 sin(th)) / (m_c + m_p)
 *   th''   = (g sin(th) - cos(th) temp) / (l (4/3 - m_p cos(th)^2 / (m_c + m_p)))
 *   x''    = temp - m_p l th'' cos(th) / (m_c + m_p)
 *   x  += dt x',  x' += dt x'',  th += dt w,  w += dt th''     (w = th')
 *
 * with l the half-length of the pole. State (x, x', th, w); reward 1 per
 * step, the step that ends the episode included; the episode ends when
 * |x| > x_threshold or |th| > theta_threshold. Reset draws each state
 * component uniform on (-0.05, 0.05) from the rollout's stream.
 *
 * Built with -DRPGPE_CARTPOLE_DISCRETE (cartpole_discrete.so), it has
 * Gymnasium's CartPole-v1 action space as well: "cartpole-discrete" declares
 * Discrete(2) (plugin ABI version 2), the policy has two outputs, and step()
 * receives the index of the larger: F = +force_max for 1, -force_max for 0.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rpgpe/env_plugin.h"

enum {
  kGravity,
  kMassCart,
  kMassPole,
  kLength,
  kForceMax,
  kDt,
  kXThreshold,
  kThetaThreshold,
  kNumParams
};

static const rpgpe_param_spec kParams[kNumParams] = {
    {"gravity", 9.8, 0.0, HUGE_VAL, 1, 0, "gravitational acceleration g (m/s^2)"},
    {"masscart", 1.0, 0.0, HUGE_VAL, 1, 0, "mass of the cart m_c (kg)"},
    {"masspole", 0.1, 0.0, HUGE_VAL, 1, 0, "mass of the pole m_p (kg)"},
    {"length", 0.5, 0.0, HUGE_VAL, 1, 0, "half the pole's length l (m)"},
    {"force_max", 10.0, 0.0, HUGE_VAL, 1, 0,
     "largest force magnitude (N): the action is clipped to [-force_max, force_max]"},
    {"dt", 0.02, 0.0, 1.0, 1, 0, "Euler time step (s)"},
    {"x_threshold", 2.4, 0.0, HUGE_VAL, 1, 0, "the episode ends when |x| exceeds it (m)"},
    {"theta_threshold", 0.20943951023931953, 0.0, 3.141592653589793, 1, 0,
     "the episode ends when |theta| exceeds it (rad; default 12 degrees)"},
};

static const double kObservationLow[4] = {-2.4, -3.0, -0.21, -3.5};
static const double kObservationHigh[4] = {2.4, 3.0, 0.21, 3.5};

#ifdef RPGPE_CARTPOLE_DISCRETE
static const rpgpe_env_descriptor kDescriptor = {
    .name = "cartpole-discrete",
    .version = "1",
    .description = "Cart-pole (Barto, Sutton & Anderson 1983) as Gymnasium's CartPole-v1: "
                   "Discrete(2), a force of -force_max (0) or +force_max (1); reward 1 per step",
    .state_dim = 4,
    .action_dim = 1,
    .default_horizon = 500,
    .default_discount = 0.99,
    .num_params = kNumParams,
    .params = kParams,
    .observation_low = kObservationLow,
    .observation_high = kObservationHigh,
    .discrete_actions = 2,
};
#else
/* Designated, so that it builds with the plugin ABI's version-1 header too
 * (tests/CMakeLists.txt's cartpole_abi_v1): the version-2 fields it leaves
 * out (action_low, action_high, discrete_actions) are zero, declaring no
 * action space. */
static const rpgpe_env_descriptor kDescriptor = {
    .name = "cartpole",
    .version = "1",
    .description = "Cart-pole (Barto, Sutton & Anderson 1983; Gymnasium CartPole-v1 dynamics) "
                   "with a continuous force clipped to [-force_max, force_max]; reward 1 per step",
    .state_dim = 4,
    .action_dim = 1,
    .default_horizon = 500,
    .default_discount = 0.99,
    .num_params = kNumParams,
    .params = kParams,
    .observation_low = kObservationLow,
    .observation_high = kObservationHigh,
};
#endif

struct rpgpe_env_instance {
  double p[kNumParams];
};

static const rpgpe_env_descriptor* Describe(void) { return &kDescriptor; }

static int Create(int32_t num_params, const char* const* names, const double* values,
                  rpgpe_env_instance** out, char* error, size_t error_size) {
  rpgpe_env_instance* env = (rpgpe_env_instance*)malloc(sizeof(rpgpe_env_instance));
  if (env == NULL) {
    snprintf(error, error_size, "out of memory");
    return RPGPE_ENV_ERROR;
  }
  for (int i = 0; i < kNumParams; ++i) env->p[i] = kParams[i].default_value;
  for (int32_t j = 0; j < num_params; ++j) {
    int found = 0;
    for (int i = 0; i < kNumParams; ++i) {
      if (strcmp(names[j], kParams[i].name) == 0) {
        env->p[i] = values[j];
        found = 1;
      }
    }
    if (!found) {
      snprintf(error, error_size, "unknown parameter '%s'", names[j]);
      free(env);
      return RPGPE_ENV_BAD_PARAMETER;
    }
  }
  *out = env;
  return RPGPE_ENV_OK;
}

static int Reset(rpgpe_env_instance* env, const rpgpe_rng* rng, double* state, char* error,
                 size_t error_size) {
  (void)env;
  (void)error;
  (void)error_size;
  for (int i = 0; i < 4; ++i) state[i] = -0.05 + 0.1 * rng->uniform(rng->context);
  return RPGPE_ENV_OK;
}

static int Step(rpgpe_env_instance* env, const double* action, const rpgpe_rng* rng, double* state,
                double* reward, int32_t* done, char* error, size_t error_size) {
  (void)rng;
  (void)error;
  (void)error_size;
  const double* p = env->p;
  const double force_max = p[kForceMax];
#ifdef RPGPE_CARTPOLE_DISCRETE
  const double force = action[0] == 1.0 ? force_max : -force_max;
#else
  double force = action[0];
  if (force > force_max) force = force_max;
  if (force < -force_max) force = -force_max;
#endif
  const double x = state[0], x_dot = state[1], theta = state[2], theta_dot = state[3];
  const double total_mass = p[kMassPole] + p[kMassCart];
  const double polemass_length = p[kMassPole] * p[kLength];
  const double costheta = cos(theta), sintheta = sin(theta);
  const double temp = (force + polemass_length * theta_dot * theta_dot * sintheta) / total_mass;
  const double thetaacc =
      (p[kGravity] * sintheta - costheta * temp) /
      (p[kLength] * (4.0 / 3.0 - p[kMassPole] * costheta * costheta / total_mass));
  const double xacc = temp - polemass_length * thetaacc * costheta / total_mass;
  const double dt = p[kDt];
  state[0] = x + dt * x_dot;
  state[1] = x_dot + dt * xacc;
  state[2] = theta + dt * theta_dot;
  state[3] = theta_dot + dt * thetaacc;
  *reward = 1.0;
  *done = state[0] < -p[kXThreshold] || state[0] > p[kXThreshold] ||
          state[2] < -p[kThetaThreshold] || state[2] > p[kThetaThreshold];
  return RPGPE_ENV_OK;
}

static void Destroy(rpgpe_env_instance* env) { free(env); }

static const rpgpe_env_plugin kPlugin = {
    RPGPE_ENV_PLUGIN_ABI_VERSION, Describe, Create, Reset, Step, Destroy,
};

const rpgpe_env_plugin* rpgpe_env_plugin_v1(void) { return &kPlugin; }

/* Every step rewards exactly 1 (env_plugin.h's optional reward range). */
static const rpgpe_env_reward_range kRewardRange = {1.0, 1.0};

const rpgpe_env_reward_range* rpgpe_env_plugin_reward_range_v1(void) { return &kRewardRange; }
