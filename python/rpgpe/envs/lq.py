"""The lq environment of common/environments/lq.cc, in Python, bit for bit.

Paper 4.1: s' = s + a + N(0, noise^2), r = exp(-s^2/2 - a^2/2) + 1,
s1 ~ N(0, initial_std^2). ``Lq`` draws from the rollout's RandomStream
(``options["rpgpe_stream"]``) exactly what the C++ environment draws (one
normal at reset, one per step), evaluates the reward with the same operations
in the same order, and calls ``math.exp`` (glibc's exp, as std::exp), so it
gets the C++ fingerprint and serves C++ jobs. ``LqNumpyExp`` is the same
except that the reward's exp is numpy's (its own SIMD exp on AVX-512
machines), so it differs from the C++ in the last bit of some rewards and has
another fingerprint.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import numpy as np

from rpgpe._environment import Box, Environment, Parameter
from rpgpe._random import RandomStream, StreamId


class Lq:
    """Gymnasium-API lq. Parameters as the C++: noise >= 0, initial_std >= 0."""

    def __init__(self, noise: float = 0.3, initial_std: float = 1.0) -> None:
        self.noise = float(noise)
        self.initial_std = float(initial_std)
        self.observation_space = Box(-math.inf, math.inf, shape=(1,))
        self.action_space = Box(-math.inf, math.inf, shape=(1,))
        self._rng: Optional[RandomStream] = None
        self._s = 0.0

    def reset(self, *, seed: Optional[int] = None,
              options: Optional[dict[str, Any]] = None) -> tuple[np.ndarray, dict[str, Any]]:
        rng = (options or {}).get("rpgpe_stream")
        if rng is None:  # outside rpgpe: a stream of its own from the seed
            rng = RandomStream(seed or 0, 0, 0, StreamId.ROLLOUT)
        self._rng = rng
        self._s = self.initial_std * rng.normal()
        return np.array([self._s]), {}

    def _exp(self, x: float) -> float:
        return math.exp(x)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        assert self._rng is not None, "reset first"
        s = self._s
        a = float(action[0])
        eps = self.noise * self._rng.normal()
        self._s = s + a + eps
        reward = self._exp(-0.5 * s * s - 0.5 * a * a) + 1.0
        return np.array([self._s]), reward, False, False, {}


class LqNumpyExp(Lq):
    """lq with numpy's vectorised exp in the reward: last-bit differences."""

    def _exp(self, x: float) -> float:
        # A block of 16 lanes so that numpy takes its SIMD loop.
        return float(np.exp(np.full(16, x))[0])


_PARAMS = [
    Parameter("initial_std", 1.0, min=0.0, doc="std of the start state s1"),
    Parameter("noise", 0.3, min=0.0, doc="std of the transition noise"),
]
_DESCRIPTION = ("Illustrative 1-D task (paper 4.1): s' = s + a + N(0, noise^2), "
                "r = exp(-s^2/2 - a^2/2) + 1, s1 ~ N(0, initial_std^2)")
# r = exp(x) + 1 with x <= 0: in [1, 2], as the C++ lq declares (lq.cc).
_REWARD_RANGE = (1.0, 2.0)

# The descriptors, as the C++ lq's (common/environments/lq.cc).
LQ = Environment("lq", factory=Lq, version="1", description=_DESCRIPTION, params=_PARAMS,
                 horizon=10, discount=0.99, features="identity", bias=False,
                 state_dim=1, action_dim=1, observation_low=[], observation_high=[],
                 reward_range=_REWARD_RANGE)
LQ_NUMPY_EXP = Environment("lq", factory=LqNumpyExp, version="1", description=_DESCRIPTION,
                           params=_PARAMS, horizon=10, discount=0.99, features="identity",
                           bias=False, state_dim=1, action_dim=1, observation_low=[],
                           observation_high=[], reward_range=_REWARD_RANGE)
