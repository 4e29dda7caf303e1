"""rpgpe.gymnasium_env: an rpgpe.Environment descriptor built from a Gymnasium environment.

    env = rpgpe.gymnasium_env("MountainCarContinuous-v0")      # gymnasium.make, imported now
    env = rpgpe.gymnasium_env(MyEnv, size=3)                   # any Gymnasium-API factory
    rpgpe.train(env, samples=20, iterations=100)
    python -m rpgpe.worker --gym mcc=MountainCarContinuous-v0 ...

What every peer (EvoTorch's GymNE, ARS, OpenAI-ES) takes from the environment itself, and a
bare factory does not give:
  * horizon: ``env.spec.max_episode_steps`` (its TimeLimit), or ``horizon=`` when the
    environment has none; discount 1.0 (returns compare with published ones);
  * observation bounds from ``observation_space``, infinite sides included (an RBF grid is
    laid over finite ones: ``features="rbf"`` with no centres);
  * actions, declared in the descriptor (common/action_space.h, applied by the C++ rollout
    loop): a ``Box`` action space's bounds, every action clipped to them before ``step``
    (the policy's raw output is what the estimator sees); a ``Discrete(n)`` space as
    ``discrete_actions=n``: n policy outputs, ``step`` gets the index of the largest (the
    first, on a tie) as an int;
  * ``terminated`` and ``truncated`` both end the episode (rpgpe's rollout loop);
  * version: ``gymnasium X.Y.Z ID`` for an id (the fingerprint, from probe rollouts, changes
    with the dynamics anyway), ``version=`` or "1" for a factory.
gymnasium is imported only when given an id. Only two cases still wrap the environment in
Python: a Box of more than one axis (the flat action reshaped) and ``Discrete(n, start)``
with start != 0 (the index shifted).
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Optional, Union

import numpy as np

from rpgpe._environment import MAX_HORIZON, Environment

__all__ = ["gymnasium_env"]


class _ShapedActions:
    """``env`` whose Box action space has more than one axis: the flat action (rpgpe's
    policies output vectors) reshaped to the space's shape before ``step``."""

    def __init__(self, env: Any, shape: tuple[int, ...]) -> None:
        self.env, self.shape = env, shape
        self.observation_space = env.observation_space
        self.action_space = env.action_space
        self.spec = getattr(env, "spec", None)

    def reset(self, **kwargs: Any) -> Any:
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> Any:
        return self.env.step(np.asarray(action, dtype=np.float64).reshape(self.shape))

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if callable(close):
            close()


class _ShiftedActions(_ShapedActions):
    """``env`` with a ``Discrete(n, start)`` space, start != 0: rpgpe's index 0..n-1 plus
    start."""

    def __init__(self, env: Any, start: int) -> None:
        super().__init__(env, ())
        self.start = start

    def step(self, action: Any) -> Any:
        return self.env.step(self.start + int(action))


def _space_kind(space: Any) -> str:
    if hasattr(space, "n") and not hasattr(space, "low"):
        return "discrete"
    if hasattr(space, "low") and hasattr(space, "high") and hasattr(space, "shape"):
        return "box"
    return type(space).__name__


def gymnasium_env(id_or_factory: Union[str, Callable[..., Any]], *, name: Optional[str] = None,
                  horizon: Optional[int] = None, version: Optional[str] = None,
                  description: str = "", **make_kwargs: Any) -> Environment:
    """The rpgpe.Environment of a Gymnasium environment (see the module's doc).

    ``id_or_factory``: a registered id (``gymnasium.make(id, **make_kwargs)``) or a Gymnasium-
    API class or factory (``factory(**make_kwargs)``). ``name``: the environment's name in
    rpgpe (default: the id, or the factory's name). Raises ValueError naming what is missing
    (no episode limit and no ``horizon=``; an action space that is neither Box nor Discrete)
    and ImportError when an id is given and gymnasium is not installed."""
    if isinstance(id_or_factory, str):
        env_id = id_or_factory
        try:
            gymnasium = importlib.import_module("gymnasium")
        except ImportError as e:
            raise ImportError(f"rpgpe.gymnasium_env('{env_id}'): gymnasium is not installed "
                              f"({e}); pass a Gymnasium-API class or factory instead") from None

        def make() -> Any:
            return gymnasium.make(env_id, **make_kwargs)

        default_name = env_id
        default_version = f"gymnasium {getattr(gymnasium, '__version__', 'unknown')} {env_id}"
    elif callable(id_or_factory):
        factory = id_or_factory

        def make() -> Any:
            return factory(**make_kwargs)

        env_id = ""
        default_name = getattr(factory, "__name__", "") or "env"
        default_version = "1"
    else:
        raise TypeError(f"gymnasium_env: need a Gymnasium id or a factory, got "
                        f"{type(id_or_factory).__name__}")

    probe = make()
    try:
        spec = getattr(probe, "spec", None)
        limit = getattr(spec, "max_episode_steps", None) if spec is not None else None
        if horizon is None:
            if limit is None:
                raise ValueError(f"gymnasium_env('{env_id or default_name}'): the environment "
                                 "has no episode limit (spec.max_episode_steps); give horizon=")
            horizon = int(limit)
        if not 1 <= int(horizon) <= MAX_HORIZON:
            raise ValueError(f"gymnasium_env: horizon: must be in [1, {MAX_HORIZON}], got "
                             f"{horizon}")
        obs_space, act_space = probe.observation_space, probe.action_space
        state_dim = int(np.prod(obs_space.shape))
        low = np.asarray(obs_space.low, dtype=np.float64).ravel()
        high = np.asarray(obs_space.high, dtype=np.float64).ravel()
        # Announced as they are, infinite sides included: an RBF grid over them then fails
        # naming the unbounded dimensions, rather than for want of any bounds.
        bounds = low.size == state_dim and high.size == state_dim
        kind = _space_kind(act_space)
        action_low: Optional[list[float]] = None
        action_high: Optional[list[float]] = None
        discrete_actions = 0
        env_factory: Callable[[], Any] = make
        if kind == "box":
            shape = tuple(int(n) for n in act_space.shape)
            action_low = np.broadcast_to(np.asarray(act_space.low, dtype=np.float64),
                                         shape).ravel().tolist()
            action_high = np.broadcast_to(np.asarray(act_space.high, dtype=np.float64),
                                          shape).ravel().tolist()
            action_dim = int(np.prod(shape))
            if len(shape) > 1:
                def env_factory() -> Any:
                    return _ShapedActions(make(), shape)
        elif kind == "discrete":
            discrete_actions = int(act_space.n)
            start = int(getattr(act_space, "start", 0))
            action_dim = 1
            if start != 0:
                def env_factory() -> Any:
                    return _ShiftedActions(make(), start)
        else:
            raise ValueError(f"gymnasium_env('{env_id or default_name}'): action space {kind} "
                             "is not supported (accepted: Box, Discrete)")
    finally:
        close = getattr(probe, "close", None)
        if callable(close):
            close()
    described = description or (f"Gymnasium {env_id}" if env_id else default_name)
    return Environment(name=name or default_name, factory=env_factory,
                       version=version or default_version, description=described,
                       horizon=int(horizon), discount=1.0, state_dim=state_dim,
                       action_dim=action_dim,
                       observation_low=low.tolist() if bounds else [],
                       observation_high=high.tolist() if bounds else [],
                       action_low=action_low, action_high=action_high,
                       discrete_actions=discrete_actions)

