"""MountainCarContinuous-v0, a faithful stand-in for Gymnasium's (which is not installable here).

The dynamics, reward and limits of gymnasium/envs/classic_control/continuous_mountain_car.py
(Farama Foundation; after OpenAI Gym's MountainCarContinuous-v0), transcribed from its
documentation:
    force = clip(a, -1, 1)
    v'    = clip(v + 0.0015 force - 0.0025 cos(3 x), -0.07, 0.07)
    x'    = clip(x + v', -1.2, 0.6);  v' = 0 when x' = -1.2 and v' < 0 (the left wall)
    terminated when x' >= 0.45 and v' >= 0
    reward = (100 if terminated else 0) - 0.1 a^2   (a: the action passed to step, unclipped)
observation (x, v) in [-1.2, 0.6] x [-0.07, 0.07], action in [-1, 1], start x ~ U(-0.6, -0.4),
v = 0, episodes of at most 999 steps (its TimeLimit: ``spec.max_episode_steps``). Solved is an
average return of 90 over 100 episodes.

The reward penalizes the raw action: a policy whose outputs leave [-1, 1] pays for it unless
the actions are clipped before ``step`` (rpgpe.gymnasium_env does, from the action space). The
start state is drawn from the rollout's RandomStream (``options["rpgpe_stream"]``, one uniform),
so episodes are reproducible.

``MOUNTAIN_CAR_CONTINUOUS`` is its descriptor as ``rpgpe.gymnasium_env`` builds it (actions
clipped to the declared [-1, 1], 999 steps, discount 1), named as the C plugin
examples/plugins/mountain_car_continuous, which computes the same operations in the same
order: the two are one build (one fingerprint) and serve the same jobs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from rpgpe._environment import Box
from rpgpe._random import RandomStream, StreamId

MIN_POSITION, MAX_POSITION = -1.2, 0.6
MAX_SPEED = 0.07
GOAL_POSITION, GOAL_VELOCITY = 0.45, 0.0
POWER = 0.0015
MAX_EPISODE_STEPS = 999


@dataclass(frozen=True)
class StandInSpec:
    """What rpgpe reads of a Gymnasium EnvSpec: its id and its TimeLimit."""

    id: str
    max_episode_steps: Optional[int]


class MountainCarContinuous:
    """Gymnasium-API MountainCarContinuous-v0 (see the module's doc)."""

    spec = StandInSpec("MountainCarContinuous-v0", MAX_EPISODE_STEPS)

    def __init__(self) -> None:
        self.observation_space = Box(np.array([MIN_POSITION, -MAX_SPEED]),
                                     np.array([MAX_POSITION, MAX_SPEED]))
        self.action_space = Box(-1.0, 1.0, shape=(1,))
        self._x = 0.0
        self._v = 0.0

    def _obs(self) -> np.ndarray:
        return np.array([self._x, self._v])

    def reset(self, *, seed: Optional[int] = None,
              options: Optional[dict[str, Any]] = None) -> tuple[np.ndarray, dict[str, Any]]:
        rng = (options or {}).get("rpgpe_stream")
        if rng is None:
            rng = RandomStream(seed or 0, 0, 0, StreamId.ROLLOUT)
        self._x = -0.6 + 0.2 * rng.uniform()
        self._v = 0.0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        force = min(max(a, -1.0), 1.0)
        v = self._v + force * POWER - 0.0025 * math.cos(3.0 * self._x)
        v = min(max(v, -MAX_SPEED), MAX_SPEED)
        x = min(max(self._x + v, MIN_POSITION), MAX_POSITION)
        if x == MIN_POSITION and v < 0.0:
            v = 0.0
        self._x, self._v = x, v
        terminated = bool(x >= GOAL_POSITION and v >= GOAL_VELOCITY)
        reward = (100.0 if terminated else 0.0) - 0.1 * a * a
        return self._obs(), reward, terminated, False, {}


def _descriptor() -> "object":
    from rpgpe._gymnasium import gymnasium_env  # not at import: _gymnasium imports Environment

    return gymnasium_env(MountainCarContinuous, name="mountain-car-continuous",
                         description="MountainCarContinuous-v0 (Gymnasium's dynamics and "
                                     "reward), actions clipped to [-1, 1]; 999 steps")


MOUNTAIN_CAR_CONTINUOUS = _descriptor()
