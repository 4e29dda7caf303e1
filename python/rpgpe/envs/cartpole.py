"""Cart-pole, a Python port of the C++ example plugin (examples/plugins/cartpole).

It computes what cartpole.c computes (the same operations in the same order,
Python's `math` for cos and sin, which call the same libm; the plugin is built
without floating-point contraction), so it gets the plugin's fingerprint and
the two serve the same jobs. Dynamics: Barto, Sutton & Anderson, "Neuronlike
adaptive elements that can solve difficult learning control problems", IEEE
SMC 13(5), 1983, with Gymnasium CartPole-v1's constants and explicit Euler
step, and a continuous force clipped to [-force_max, force_max]; reward 1 per
step; the episode ends past |x| = x_threshold or |theta| = theta_threshold.
Reset draws each state variable uniform on (-0.05, 0.05) from the rollout's
random stream (options["rpgpe_stream"]).

``CARTPOLE_DISCRETE`` is the port of cartpole_discrete.so (the same source built with
RPGPE_CARTPOLE_DISCRETE): Gymnasium CartPole-v1's Discrete(2) action space, declared in the
descriptor (``discrete_actions=2``), a force of -force_max for 0 and +force_max for 1.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np

from rpgpe._environment import Box, Discrete, Environment, Parameter
from rpgpe._random import RandomStream, StreamId


class CartPole:
    """Gymnasium-API cart-pole with a continuous force (the plugin's dynamics)."""

    def __init__(self, gravity: float = 9.8, masscart: float = 1.0, masspole: float = 0.1,
                 length: float = 0.5, force_max: float = 10.0, dt: float = 0.02,
                 x_threshold: float = 2.4,
                 theta_threshold: float = 0.20943951023931953) -> None:
        self.gravity, self.masscart, self.masspole = float(gravity), float(masscart), float(masspole)
        self.length, self.force_max, self.dt = float(length), float(force_max), float(dt)
        self.x_threshold, self.theta_threshold = float(x_threshold), float(theta_threshold)
        self.observation_space = Box(np.array([-2.4, -3.0, -0.21, -3.5]),
                                     np.array([2.4, 3.0, 0.21, 3.5]))
        self.action_space = Box(-self.force_max, self.force_max, shape=(1,))
        self._s = [0.0, 0.0, 0.0, 0.0]

    def reset(self, *, seed: Optional[int] = None,
              options: Optional[dict[str, Any]] = None) -> tuple[np.ndarray, dict[str, Any]]:
        rng = (options or {}).get("rpgpe_stream")
        if rng is None:
            rng = RandomStream(seed or 0, 0, 0, StreamId.ROLLOUT)
        self._s = [-0.05 + 0.1 * rng.uniform() for _ in range(4)]
        return np.array(self._s), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        force = float(np.asarray(action).ravel()[0])
        if force > self.force_max:
            force = self.force_max
        if force < -self.force_max:
            force = -self.force_max
        return self._advance(force)

    def _advance(self, force: float) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        x, x_dot, theta, theta_dot = self._s
        total_mass = self.masspole + self.masscart
        polemass_length = self.masspole * self.length
        costheta, sintheta = math.cos(theta), math.sin(theta)
        temp = (force + polemass_length * theta_dot * theta_dot * sintheta) / total_mass
        thetaacc = ((self.gravity * sintheta - costheta * temp) /
                    (self.length * (4.0 / 3.0 - self.masspole * costheta * costheta / total_mass)))
        xacc = temp - polemass_length * thetaacc * costheta / total_mass
        dt = self.dt
        self._s = [x + dt * x_dot, x_dot + dt * xacc, theta + dt * theta_dot,
                   theta_dot + dt * thetaacc]
        s = self._s
        done = (s[0] < -self.x_threshold or s[0] > self.x_threshold or
                s[2] < -self.theta_threshold or s[2] > self.theta_threshold)
        return np.array(s), 1.0, bool(done), False, {}


class CartPoleDiscrete(CartPole):
    """Gymnasium-API cart-pole with CartPole-v1's Discrete(2) actions (the plugin's)."""

    def __init__(self, **params: float) -> None:
        super().__init__(**params)
        self.action_space = Discrete(2)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self._advance(self.force_max if int(action) == 1 else -self.force_max)


CARTPOLE = Environment(
    "cartpole", factory=CartPole, version="1",
    description="Cart-pole (Barto, Sutton & Anderson 1983; Gymnasium CartPole-v1 dynamics) with "
                "a continuous force clipped to [-force_max, force_max]; reward 1 per step",
    params=[Parameter("dt", 0.02, min=0.0, max=1.0, min_exclusive=True, doc="Euler time step (s)"),
            Parameter("force_max", 10.0, min=0.0, min_exclusive=True,
                      doc="largest force magnitude (N)"),
            Parameter("gravity", 9.8, min=0.0, min_exclusive=True,
                      doc="gravitational acceleration g (m/s^2)"),
            Parameter("length", 0.5, min=0.0, min_exclusive=True, doc="half the pole's length (m)"),
            Parameter("masscart", 1.0, min=0.0, min_exclusive=True, doc="cart mass (kg)"),
            Parameter("masspole", 0.1, min=0.0, min_exclusive=True, doc="pole mass (kg)"),
            Parameter("theta_threshold", 0.20943951023931953, min=0.0,
                      max=3.141592653589793, min_exclusive=True,
                      doc="the episode ends when |theta| exceeds it (rad)"),
            Parameter("x_threshold", 2.4, min=0.0, min_exclusive=True,
                      doc="the episode ends when |x| exceeds it (m)")],
    horizon=500, discount=0.99, features="identity", bias=False,
    reward_range=(1.0, 1.0))  # reward 1 per step, as the plugin declares

CARTPOLE_DISCRETE = Environment(
    "cartpole-discrete", factory=CartPoleDiscrete, version="1",
    description="Cart-pole (Barto, Sutton & Anderson 1983) as Gymnasium's CartPole-v1: "
                "Discrete(2), a force of -force_max (0) or +force_max (1); reward 1 per step",
    params=list(CARTPOLE.params), horizon=500, discount=0.99, features="identity", bias=False,
    state_dim=4, action_dim=1, observation_low=list(CARTPOLE.observation_low or []),
    observation_high=list(CARTPOLE.observation_high or []), discrete_actions=2,
    reward_range=(1.0, 1.0))
