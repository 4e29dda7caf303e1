"""A stand-in for the gymnasium package, to its documented API, for tests/python/test_gymnasium.py.

Gymnasium is not installable on this machine (no PyPI): this package answers what
rpgpe.gymnasium_env reads of the real one, `gymnasium.make(id, **kwargs)` returning an
environment with `spec.id` and `spec.max_episode_steps`, `observation_space` and
`action_space` (spaces.Box with low/high/shape, spaces.Discrete with n/start), the five-tuple
`step` and `reset(seed=, options=)`, and `__version__`. Registered ids:
  * Pendulum-v1: the SDK's Pendulum port (Gymnasium's dynamics), 200 steps;
  * MountainCarContinuous-v0: the SDK's faithful stand-in, 999 steps;
  * CartPole-v1: Gymnasium's discrete cart-pole (two actions, push left or right with force
    10), reward 1 per step, ending when |theta| > 12 degrees or |x| > 2.4, 500 steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Dict, Optional

import numpy as np

from gymnasium import spaces

__version__ = "1.0.0-standin"


@dataclass(frozen=True)
class EnvSpec:
    id: str
    max_episode_steps: Optional[int]


class _Registered:
    """An environment made by make(): the wrapped one with its spec and a TimeLimit."""

    def __init__(self, env: Any, spec: EnvSpec) -> None:
        self.env, self.spec = env, spec
        self.observation_space = _box(env.observation_space)
        self.action_space = env.action_space if isinstance(env.action_space, spaces.Discrete) \
            else _box(env.action_space)
        self._t = 0

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> Any:
        self._t = 0
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        if self.spec.max_episode_steps is not None and self._t >= self.spec.max_episode_steps:
            truncated = True
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        pass


def _box(space: Any) -> spaces.Box:
    return spaces.Box(np.asarray(space.low, dtype=np.float64),
                      np.asarray(space.high, dtype=np.float64))


class CartPoleV1:
    """Gymnasium's CartPole-v1 (classic_control/cartpole.py): Euler steps of 0.02 s."""

    gravity, masscart, masspole, length, force_mag, tau = 9.8, 1.0, 0.1, 0.5, 10.0, 0.02

    def __init__(self) -> None:
        high = np.array([4.8, np.inf, 12 * 2 * math.pi / 360 * 2, np.inf])
        self.observation_space = spaces.Box(-high, high)
        self.action_space = spaces.Discrete(2)
        self.state = np.zeros(4)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> Any:
        rng = (options or {}).get("rpgpe_stream")
        self.state = np.array([-0.05 + 0.1 * (rng.uniform() if rng else 0.5) for _ in range(4)])
        return self.state.copy(), {}

    def step(self, action: Any) -> Any:
        assert isinstance(action, int) and action in (0, 1), action
        x, x_dot, theta, theta_dot = self.state
        force = self.force_mag if action == 1 else -self.force_mag
        total_mass = self.masspole + self.masscart
        polemass_length = self.masspole * self.length
        costheta, sintheta = math.cos(theta), math.sin(theta)
        temp = (force + polemass_length * theta_dot ** 2 * sintheta) / total_mass
        thetaacc = (self.gravity * sintheta - costheta * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * costheta ** 2 / total_mass))
        xacc = temp - polemass_length * thetaacc * costheta / total_mass
        x, x_dot = x + self.tau * x_dot, x_dot + self.tau * xacc
        theta, theta_dot = theta + self.tau * theta_dot, theta_dot + self.tau * thetaacc
        self.state = np.array([x, x_dot, theta, theta_dot])
        terminated = bool(x < -2.4 or x > 2.4 or theta < -12 * 2 * math.pi / 360
                          or theta > 12 * 2 * math.pi / 360)
        return self.state.copy(), 1.0, terminated, False, {}


def _registry() -> Dict[str, tuple[Callable[..., Any], Optional[int]]]:
    from rpgpe.envs.mountain_car_continuous import MountainCarContinuous
    from rpgpe.envs.pendulum import Pendulum

    return {"Pendulum-v1": (Pendulum, 200),
            "MountainCarContinuous-v0": (MountainCarContinuous, 999),
            "CartPole-v1": (CartPoleV1, 500)}


def make(id: str, **kwargs: Any) -> Any:
    registry = _registry()
    if id not in registry:
        raise ValueError(f"Environment {id} doesn't exist (stand-in registry: "
                         f"{', '.join(sorted(registry))})")
    factory, steps = registry[id]
    steps = kwargs.pop("max_episode_steps", steps)
    return _Registered(factory(**kwargs), EnvSpec(id, steps))
