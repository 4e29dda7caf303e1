"""Environments for test_worker_session.py, served by `python -m rpgpe.worker`."""

from __future__ import annotations

import math
import time

import numpy as np

from rpgpe._environment import Box, Environment, Parameter


class Exploding:
    """Reward 1 until step `at`, then inf (a non-finite reward at that step); the default
    is past the horizon, so that the fingerprint probes succeed."""

    def __init__(self, at: float = 100.0) -> None:
        self.at = int(at)
        self.observation_space = Box(-1.0, 1.0, shape=(2,))
        self.action_space = Box(-1.0, 1.0, shape=(1,))
        self.t = 0

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(2), {}

    def step(self, action):
        self.t += 1
        return np.zeros(2), (math.inf if self.t >= self.at else 1.0), False, False, {}


class Slow:
    """Each step sleeps `seconds`: chunks that are still running when cancelled."""

    def __init__(self, seconds: float = 0.0) -> None:
        self.seconds = seconds
        self.observation_space = Box(-1.0, 1.0, shape=(1,))
        self.action_space = Box(-1.0, 1.0, shape=(1,))

    def reset(self, *, seed=None, options=None):
        return np.zeros(1), {}

    def step(self, action):
        time.sleep(self.seconds)
        return np.zeros(1), 1.0, False, False, {}


EXPLODING = Environment("exploding", factory=Exploding, horizon=10,
                        params=[Parameter("at", 100.0, min=1.0, doc="the step whose reward is inf")])
SLOW = Environment("slow", factory=Slow, horizon=50,
                   params=[Parameter("seconds", 0.0, min=0.0, doc="sleep per step (0 by default, so the fingerprint probes are quick)")])


class Growing:
    """States 1e100, 1e150, 1e200, ... (each finite; 1e200's square is not), as
    tests/observation_norm_test.cc's GrowingEnv; the episode ends after step 4."""

    def __init__(self) -> None:
        self.observation_space = Box(-np.inf, np.inf, shape=(1,))
        self.action_space = Box(-1.0, 1.0, shape=(1,))
        self.state = 0.0
        self.t = 0

    def reset(self, *, seed=None, options=None):
        self.state, self.t = 1e100, 0
        return np.array([self.state]), {}

    def step(self, action):
        self.state *= 1e50
        self.t += 1
        return np.array([self.state]), 0.0, self.t == 4, False, {}


GROWING = Environment("growing", factory=Growing, horizon=10)


def sphere(theta: np.ndarray) -> float:
    return -float(np.dot(theta, theta))


SPHERE = Environment("sphere", function=sphere, dim=3)


class Hanging:
    """With hang = 1, step never returns (a sleep of 10**9 s): a rollout only the
    worker's budget watchdog stops; hang = 0 (the default, for the fingerprint probes)
    steps at once."""

    def __init__(self, hang: float = 0.0) -> None:
        self.hang = hang
        self.observation_space = Box(-1.0, 1.0, shape=(1,))
        self.action_space = Box(-1.0, 1.0, shape=(1,))

    def reset(self, *, seed=None, options=None):
        return np.zeros(1), {}

    def step(self, action):
        if self.hang:
            time.sleep(10**9)
        return np.zeros(1), 1.0, False, False, {}


HANGING = Environment("hanging", factory=Hanging, horizon=5,
                      params=[Parameter("hang", 0.0, min=0.0, max=1.0,
                                        doc="1: step sleeps forever")])


class Raising:
    """Raises at step `at` with a message that tries to forge log lines (a newline, an ANSI
    escape, a fake JSON object); the default is past the horizon (the fingerprint probes pass)."""

    def __init__(self, at: float = 100.0) -> None:
        self.at = int(at)
        self.observation_space = Box(-1.0, 1.0, shape=(1,))
        self.action_space = Box(-1.0, 1.0, shape=(1,))
        self.t = 0

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(1), {}

    def step(self, action):
        self.t += 1
        if self.t >= self.at:
            raise RuntimeError('boom\nFORGED LINE \x1b[31mred\x1b[0m\n{"level":"error","message":"forged"}')
        return np.zeros(1), 1.0, False, False, {}


RAISING = Environment("raising", factory=Raising, horizon=5,
                      params=[Parameter("at", 100.0, min=1.0, doc="the step that raises")])
