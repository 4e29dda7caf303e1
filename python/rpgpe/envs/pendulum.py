"""Pendulum swing-up, an example Python environment (not in the C++ tree).

The dynamics, cost and limits are those of Gymnasium's Pendulum-v1
(gymnasium/envs/classic_control/pendulum.py, Farama Foundation; after OpenAI
Gym's Pendulum-v0): with g = 10, m = l = 1, dt = 0.05,
    u      = clip(a, -2, 2)
    cost   = normalize(th)^2 + 0.1 thdot^2 + 0.001 u^2,  reward = -cost
    thdot' = clip(thdot + (3 g / (2 l) sin th + 3 / (m l^2) u) dt, -8, 8)
    th'    = th + thdot' dt
observation (cos th, sin th, thdot), start th ~ U[-pi, pi], thdot ~ U[-1, 1],
episodes of 200 steps (Gymnasium's TimeLimit; here the job's horizon,
default 200). A return of about -1200 is a random policy's; good swing-up
controllers reach about -150.

The start state is drawn from the rollout's RandomStream
(options["rpgpe_stream"], two uniforms), so episodes are reproducible.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np

from rpgpe._environment import Box, Environment, Parameter
from rpgpe._random import RandomStream, StreamId

MAX_SPEED = 8.0
MAX_TORQUE = 2.0
DT = 0.05


def _angle_normalize(x: float) -> float:
    return ((x + math.pi) % (2.0 * math.pi)) - math.pi


class Pendulum:
    """Gymnasium-API pendulum swing-up (Pendulum-v1's dynamics)."""

    def __init__(self, g: float = 10.0, m: float = 1.0, l: float = 1.0) -> None:
        self.g, self.m, self.l = float(g), float(m), float(l)
        high = np.array([1.0, 1.0, MAX_SPEED])
        self.observation_space = Box(-high, high)
        self.action_space = Box(-MAX_TORQUE, MAX_TORQUE, shape=(1,))
        self._th = 0.0
        self._thdot = 0.0

    def _obs(self) -> np.ndarray:
        return np.array([math.cos(self._th), math.sin(self._th), self._thdot])

    def reset(self, *, seed: Optional[int] = None,
              options: Optional[dict[str, Any]] = None) -> tuple[np.ndarray, dict[str, Any]]:
        rng = (options or {}).get("rpgpe_stream")
        if rng is None:
            rng = RandomStream(seed or 0, 0, 0, StreamId.ROLLOUT)
        self._th = math.pi * (2.0 * rng.uniform() - 1.0)
        self._thdot = 2.0 * rng.uniform() - 1.0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        u = min(max(float(np.asarray(action).ravel()[0]), -MAX_TORQUE), MAX_TORQUE)
        th, thdot = self._th, self._thdot
        g, m, l = self.g, self.m, self.l
        cost = _angle_normalize(th) ** 2 + 0.1 * thdot ** 2 + 0.001 * u ** 2
        thdot = thdot + (3.0 * g / (2.0 * l) * math.sin(th) + 3.0 / (m * l ** 2) * u) * DT
        thdot = min(max(thdot, -MAX_SPEED), MAX_SPEED)
        self._th = th + thdot * DT
        self._thdot = thdot
        return self._obs(), -cost, False, False, {}


PENDULUM = Environment(
    "pendulum", factory=Pendulum, version="1",
    description="Pendulum swing-up (Gymnasium Pendulum-v1 dynamics): obs (cos, sin, thdot), "
                "torque in [-2, 2], reward -(th^2 + 0.1 thdot^2 + 0.001 u^2)",
    params=[Parameter("g", 10.0, min=0.0, min_exclusive=True, doc="gravity (m/s^2)"),
            Parameter("l", 1.0, min=0.0, min_exclusive=True, doc="length (m)"),
            Parameter("m", 1.0, min=0.0, min_exclusive=True, doc="mass (kg)")],
    horizon=200, discount=1.0, features="identity", bias=True,
    # cost <= pi^2 + 0.1 * 8^2 + 0.001 * 2^2 = 16.2736...: normalize(th) is in
    # [-pi, pi), |thdot| <= 8 (U[-1, 1] at reset, clipped after), |u| <= 2.
    reward_range=(-16.3, 0.0),
    # For features "rbf": a grid over (cos th, sin th, thdot).
    rbf_centers=[[-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], [-6.0, -3.0, 0.0, 3.0, 6.0]])
