"""Environment descriptors for Python environments, and rpgpe's rollout loop.

A Python environment is offered to a coordinator with a descriptor,
``rpgpe.Environment``: what the coordinator needs to check a job and size its
policy (name, version, dimensions, default horizon/discount/features, a
parameter schema, observation bounds) and how to build the environment:

* ``factory``: a Gymnasium-API class or callable; ``factory(**params)``
  returns an object with ``reset(seed=..., options=...) -> (obs, info)``,
  ``step(action) -> (obs, reward, terminated, truncated, info)`` and
  ``observation_space`` / ``action_space`` (``shape``, ``low``, ``high``).
  rpgpe's policy (linear, RBF, MLP; ``rpgpe._policy``) maps observations to
  actions, as the C++ worker does.
* ``function``: a plain ``theta -> return`` of a d-dimensional theta
  (``dim=d``); the job's policy must then be the default linear one (identity
  features, no bias, one action: d parameters) and an episode is one step.

``rpgpe.serve`` also takes a bare Gymnasium-API class or factory: its
descriptor is then built from its spaces with the defaults below, or from a
class attribute ``rpgpe_environment = {"horizon": 200, "discount": 1.0,
"params": [...], ...}`` (the keyword arguments of ``Environment``).

Randomness. ``reset`` receives ``seed``, a 63-bit integer derived from the
rollout's cell (the first NextU64 of a copy of its stream), and
``options={"rpgpe_stream": stream}``, the rollout's own ``RandomStream``
(job seed, iteration, index, kRollout or kTestRollout) that a C++ environment
draws from. An environment that wants to compute what a C++ environment
computes draws from the stream (see ``rpgpe.envs.lq``); any other may seed
its own generator from ``seed``. Either way a rollout is a pure function of
(parameters, theta, cell), which is what makes histories independent of the
workers.
"""

from __future__ import annotations

import inspect
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np

from rpgpe import _core
from rpgpe._policy import PolicySpec
from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as pb

__all__ = ["Parameter", "Environment", "Box", "Discrete", "RolloutError", "Rollout", "as_environment",
           "resolve_params", "MAX_HORIZON"]

MAX_HORIZON = 1_000_000

# One training episode's counted states (count, sum, sum of squares), as
# rpgpe._core.run_episode returns them (common/observation_norm.h).
ObsSums = tuple[int, np.ndarray, np.ndarray]


class RolloutError(Exception):
    """A rollout failed; ``code`` is the google.rpc status code it maps to."""

    INVALID_ARGUMENT = 3
    FAILED_PRECONDITION = 9
    INTERNAL = 13
    CANCELLED = 1
    RESOURCE_EXHAUSTED = 8  # past the rollout budget (Rollout.run's deadline)

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


class Box:
    """A duck-typed stand-in for gymnasium.spaces.Box (shape, low, high, dtype)."""

    def __init__(self, low: Union[float, Sequence[float], np.ndarray],
                 high: Union[float, Sequence[float], np.ndarray],
                 shape: Optional[tuple[int, ...]] = None, dtype: Any = np.float64) -> None:
        if shape is None:
            shape = np.asarray(low).shape if np.ndim(low) else np.asarray(high).shape
        self.shape = tuple(shape)
        self.dtype = np.dtype(dtype)
        self.low = np.broadcast_to(np.asarray(low, dtype=np.float64), self.shape).copy()
        self.high = np.broadcast_to(np.asarray(high, dtype=np.float64), self.shape).copy()

    def sample(self, rng: Optional[np.random.Generator] = None) -> np.ndarray:
        rng = rng or np.random.default_rng()
        low = np.where(np.isfinite(self.low), self.low, -1.0)
        high = np.where(np.isfinite(self.high), self.high, 1.0)
        return rng.uniform(low, high).astype(self.dtype)

    def __repr__(self) -> str:
        return f"Box({self.low.tolist()}, {self.high.tolist()}, {self.shape})"


class Discrete:
    """A duck-typed stand-in for gymnasium.spaces.Discrete (n, start, shape ())."""

    def __init__(self, n: int, start: int = 0) -> None:
        self.n, self.start = int(n), int(start)
        self.shape: tuple[int, ...] = ()

    def __repr__(self) -> str:
        return f"Discrete({self.n})" if self.start == 0 else f"Discrete({self.n}, {self.start})"


@dataclass
class Parameter:
    """One numeric environment parameter; bounds inclusive unless marked exclusive."""

    name: str
    default: float
    min: float = -math.inf
    max: float = math.inf
    min_exclusive: bool = False
    max_exclusive: bool = False
    doc: str = ""

    def describe_range(self) -> str:
        """As DescribeRange in common/environment.cc, e.g. ">= 0", "in (0, 100]"."""
        has_min, has_max = math.isfinite(self.min), math.isfinite(self.max)
        if has_min and has_max:
            return (f"in {'(' if self.min_exclusive else '['}{_num(self.min)}, {_num(self.max)}"
                    f"{')' if self.max_exclusive else ']'}")
        if has_min:
            return f"{'> ' if self.min_exclusive else '>= '}{_num(self.min)}"
        if has_max:
            return f"{'< ' if self.max_exclusive else '<= '}{_num(self.max)}"
        return "any"


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(float(x))


def resolve_params(env_name: str, schema: Sequence[Parameter],
                   given: Mapping[str, float]) -> dict[str, float]:
    """Every parameter, the given ones over the defaults (ResolveEnvParams)."""
    resolved = {p.name: float(p.default) for p in schema}
    by_name = {p.name: p for p in schema}
    for name, value in sorted(given.items()):
        param = by_name.get(name)
        if param is None:
            accepted = ", ".join(p.name for p in schema) or "none"
            raise RolloutError(RolloutError.INVALID_ARGUMENT,
                               f"env.params: unknown parameter '{name}' for {env_name}; "
                               f"accepted: {accepted}")
        value = float(value)
        if not math.isfinite(value):
            raise RolloutError(RolloutError.INVALID_ARGUMENT,
                               f"env.params.{name}: must be a finite number, got {value}")
        above = value > param.min if param.min_exclusive else value >= param.min
        below = value < param.max if param.max_exclusive else value <= param.max
        if not (above and below):
            raise RolloutError(RolloutError.INVALID_ARGUMENT,
                               f"env.params.{name}: must be finite and {param.describe_range()}, "
                               f"got {value}")
        resolved[name] = value
    return resolved


@dataclass
class Environment:
    """The descriptor of a Python environment (proto EnvironmentDescriptor).

    Give ``factory`` (Gymnasium API) or ``function`` (theta -> return, with
    ``dim``). ``state_dim``/``action_dim`` and ``observation_low``/``high``
    default to the spaces of ``factory(**defaults)``; infinite bounds are not
    announced then (given explicitly, an infinite side is: "unbounded").
    The action space is declared, never guessed (a descriptor that declares
    nothing behaves as it always did): ``action_low``/``action_high`` (one
    per action dimension; an infinite side is no bound) clip every action
    before ``step``; ``discrete_actions=n`` (n >= 2, with ``action_dim`` 1)
    gives the policy n outputs and passes ``step`` the index of the largest
    (a Python int; the first of equals). ``rpgpe.gymnasium_env`` declares
    both from a Gymnasium environment's spaces. ``params`` is the schema the factory's keyword arguments obey.
    ``reward_range=(lo, hi)`` declares that every per-step reward (a function
    environment's return) lies in [lo, hi] for every accepted parameter
    value; ``-math.inf`` / ``math.inf`` is no bound on that side, ``None``
    (the default) no range. It must be TRUE, never typical: the coordinator
    rejects a return that rewards in the range cannot sum to and blames the
    worker that sent it (EnvironmentInfo::reward_min/max in C++).
    Example::

        rpgpe.Environment("pendulum", factory=Pendulum, horizon=200, discount=1.0,
                          params=[rpgpe.Parameter("g", 10.0, min=0.0, doc="gravity")])
    """

    name: str
    factory: Optional[Callable[..., Any]] = None
    function: Optional[Callable[[np.ndarray], float]] = None
    dim: Optional[int] = None
    version: str = "1"
    description: str = ""
    params: list[Parameter] = field(default_factory=list)
    horizon: int = 100
    discount: float = 0.99
    features: str = "identity"
    bias: bool = False
    rbf_centers: list[list[float]] = field(default_factory=list)
    state_dim: Optional[int] = None
    action_dim: Optional[int] = None
    observation_low: Optional[list[float]] = None
    observation_high: Optional[list[float]] = None
    reward_range: Optional[tuple[float, float]] = None
    action_low: Optional[list[float]] = None
    action_high: Optional[list[float]] = None
    discrete_actions: int = 0

    def __post_init__(self) -> None:
        if (self.factory is None) == (self.function is None):
            raise ValueError(f"environment '{self.name}': give exactly one of factory "
                             "(a Gymnasium-API environment) or function (theta -> return)")
        if not self.name or len(self.name.encode()) > 128:
            raise ValueError("environment name: must be 1 to 128 bytes")
        if not (1 <= int(self.horizon) <= MAX_HORIZON):
            raise ValueError(f"environment '{self.name}': horizon: must be in [1, {MAX_HORIZON}], "
                             f"got {self.horizon}")
        if not (0.0 < float(self.discount) <= 1.0):
            raise ValueError(f"environment '{self.name}': discount: must be in (0, 1], "
                             f"got {self.discount}")
        self.params = sorted(self.params, key=lambda p: p.name)
        self.reward_range = _check_reward_range(self.name, self.reward_range)
        if self.function is not None:
            if self.dim is None or int(self.dim) < 1:
                raise ValueError(f"environment '{self.name}': dim: a function environment needs "
                                 f"dim >= 1 (the length of theta), got {self.dim}")
            self.state_dim, self.action_dim = int(self.dim), 1
            self.features, self.bias, self.horizon = "identity", False, 1
            return
        if self.state_dim is None or self.action_dim is None or self.observation_low is None:
            env = self.factory(**{p.name: p.default for p in self.params})  # type: ignore[misc]
            obs_space, act_space = env.observation_space, env.action_space
            if self.state_dim is None:
                self.state_dim = int(np.prod(obs_space.shape))
            if self.action_dim is None:
                self.action_dim = int(np.prod(act_space.shape))
            if self.observation_low is None and self.observation_high is None:
                low = np.asarray(obs_space.low, dtype=np.float64).ravel()
                high = np.asarray(obs_space.high, dtype=np.float64).ravel()
                if np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and low.size == self.state_dim:
                    self.observation_low, self.observation_high = low.tolist(), high.tolist()
            close = getattr(env, "close", None)
            if callable(close):
                close()
        self._check_actions()

    def _check_actions(self) -> None:
        """ValueError naming the field, as ValidateEnvironmentInfo."""
        where = f"environment '{self.name}'"
        self.discrete_actions = int(self.discrete_actions)
        if self.discrete_actions != 0:
            if not 2 <= self.discrete_actions <= 65536:
                raise ValueError(f"{where}: discrete_actions: must be 0 (continuous actions) or "
                                 f"in [2, 65536], got {self.discrete_actions}")
            if int(self.action_dim or 0) != 1:
                raise ValueError(f"{where}: action_dim: must be 1 with discrete_actions (one "
                                 f"index), got {self.action_dim}")
            if self.action_low is not None or self.action_high is not None:
                raise ValueError(f"{where}: action bounds: must be empty with discrete_actions")
        if (self.action_low is None) != (self.action_high is None):
            raise ValueError(f"{where}: action bounds: action_low and action_high must both be "
                             "given, or neither")
        if self.action_low is not None and self.action_high is not None:
            low = [float(x) for x in self.action_low]
            high = [float(x) for x in self.action_high]
            if len(low) != int(self.action_dim or 0) or len(high) != len(low):
                raise ValueError(f"{where}: action bounds: one per action dimension "
                                 f"({self.action_dim}), got {len(low)} and {len(high)}")
            for i, (lo, hi) in enumerate(zip(low, high)):
                if math.isnan(lo) or math.isnan(hi) or lo > hi:
                    raise ValueError(f"{where}: action bounds[{i}]: need low <= high, no NaN "
                                     f"(an infinity is no bound), got [{lo}, {hi}]")
            self.action_low, self.action_high = low, high

    @property
    def is_function(self) -> bool:
        return self.function is not None

    def to_proto(self, pb2: Any, fingerprint: str = "") -> Any:
        """An rpgpe.v1.EnvironmentDescriptor (``pb2`` is the generated module)."""
        d = pb2.EnvironmentDescriptor(
            name=self.name, version=self.version, description=self.description,
            state_dim=int(self.state_dim or 0), action_dim=int(self.action_dim or 0),
            default_horizon=int(self.horizon), default_discount=float(self.discount),
            default_features=self.features, default_bias=bool(self.bias),
            observation_low=list(self.observation_low or []),
            observation_high=list(self.observation_high or []), fingerprint=fingerprint)
        if self.reward_range is not None:
            low, high = self.reward_range
            if math.isfinite(low):  # an infinite bound is no bound: left unset
                d.reward_min = low
            if math.isfinite(high):
                d.reward_max = high
        for p in self.params:
            d.params.add(name=p.name, default_value=float(p.default), min=float(p.min),
                         max=float(p.max), min_exclusive=p.min_exclusive,
                         max_exclusive=p.max_exclusive, doc=p.doc)
        for grid in self.rbf_centers:
            d.default_rbf_centers.add(values=list(grid))
        if self.action_low is not None and self.action_high is not None:
            d.action_low.extend(self.action_low)
            d.action_high.extend(self.action_high)
        d.discrete_actions = int(self.discrete_actions)
        return d


def _check_reward_range(name: str, value: Any) -> Optional[tuple[float, float]]:
    """``reward_range`` as (lo, hi) floats, or None; ValueError naming the field
    (as ValidateEnvironmentInfo: no NaN, lo < inf, hi > -inf, lo <= hi)."""
    if value is None:
        return None
    where = f"environment '{name}': reward_range"
    try:
        low, high = value
        low, high = float(low), float(high)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: must be None or a pair (lo, hi) of numbers, "
                         f"got {value!r}") from None
    if math.isnan(low) or low == math.inf:
        raise ValueError(f"{where}: lo (reward_min) must be a number in [-inf, hi] "
                         f"(-inf: no lower bound), got {low}")
    if math.isnan(high) or high == -math.inf:
        raise ValueError(f"{where}: hi (reward_max) must be a number in [lo, inf] "
                         f"(inf: no upper bound), got {high}")
    if low > high:
        raise ValueError(f"{where}: hi (reward_max) must be >= lo (reward_min, {low}), "
                         f"got {high}")
    return (low, high)


def as_environment(name: str, value: Any) -> Environment:
    """``serve``'s envs values: an Environment, or a Gymnasium-API class/factory."""
    if isinstance(value, Environment):
        if value.name != name:
            raise ValueError(f"envs['{name}']: the descriptor is named '{value.name}'")
        return value
    if not callable(value):
        raise ValueError(f"envs['{name}']: need an rpgpe.Environment, a Gymnasium-API "
                         f"environment class or factory, got {type(value).__name__}")
    meta = getattr(value, "rpgpe_environment", None)  # a descriptor as an attribute
    if isinstance(meta, dict):
        return Environment(name=name, factory=value, **meta)
    if inspect.isclass(value):
        return Environment(name=name, factory=value)
    try:
        probe = value()
    except TypeError as e:
        raise ValueError(f"envs['{name}']: a plain function theta -> return needs a descriptor "
                         f"with its dimension: rpgpe.Environment('{name}', function=fn, dim=d) "
                         f"({e})") from None
    if not (hasattr(probe, "reset") and hasattr(probe, "step")):
        raise ValueError(f"envs['{name}']: the factory returned {type(probe).__name__}, which has "
                         "no reset/step (Gymnasium API)")
    return Environment(name=name, factory=value)


def _policy_for(env: Environment, spec: PolicySpec) -> "_core.Policy":
    """The C++ policy (common/policy.h) of ``spec`` on ``env``'s descriptor, with its action
    map (common/action_space.h); ValueError naming the field (the C++ message) for a bad spec
    or descriptor."""
    return _core.Policy(env.to_proto(pb).SerializeToString(),
                        spec.to_proto(pb).SerializeToString())


def _derived_seed(rng: "_core.RandomStream") -> int:
    """The first NextU64 of a copy of ``rng`` (63 bits), for environments' own generators."""
    return rng.copy().next_u64() >> 1


# How rpgpe._core.run_episode says an episode ended early.
_FAILED_INITIAL_STATE, _FAILED_REWARD, _FAILED_STATE, _PAST_DEADLINE, _WRONG_STATE_SIZE = 1, 2, 3, 4, 5
_OBSERVATION_OVERFLOW = 6


class Rollout:
    """One environment and policy, ready to run many episodes in one process
    (RolloutRunner). ``run`` raises RolloutError like RolloutRunner::Run.

    The episode loop is C++ (rpgpe._core.run_episode: the policy's step and the
    bookkeeping of RolloutRunner::Run around the environment's Python reset and
    step), so what Python costs per step is the environment's own step."""

    def __init__(self, env: Environment, params: Mapping[str, float], policy: PolicySpec,
                 horizon: int, discount: float) -> None:
        if horizon < 1 or horizon > MAX_HORIZON:
            raise RolloutError(RolloutError.INVALID_ARGUMENT,
                               f"horizon: must be in [1, {MAX_HORIZON}], got {horizon}")
        if not math.isfinite(discount) or discount <= 0.0 or discount > 1.0:
            raise RolloutError(RolloutError.INVALID_ARGUMENT,
                               f"discount: must be in (0, 1], got {discount}")
        self.env = env
        self.params = resolve_params(env.name, env.params, params)
        self.horizon = horizon
        self.discount = discount
        try:
            self.policy = _policy_for(env, policy)
        except ValueError as e:
            raise RolloutError(RolloutError.INVALID_ARGUMENT, str(e)) from None
        if env.is_function:
            if policy.kind != "linear" or self.policy.num_params != env.dim:
                raise RolloutError(RolloutError.INVALID_ARGUMENT,
                                   f"policy: environment '{env.name}' is a function of theta "
                                   f"(d = {env.dim}): only the default linear policy applies")
            self.instance = None
        else:
            self.instance = env.factory(**self.params)  # type: ignore[misc]

    @property
    def num_params(self) -> int:
        return self.policy.num_params

    def _non_finite(self, what: str, step: int) -> RolloutError:
        return RolloutError(RolloutError.FAILED_PRECONDITION,
                            f"environment '{self.env.name}' produced a non-finite {what} at step "
                            f"{step} (theta may be too large)")

    def _past_budget(self) -> RolloutError:
        return RolloutError(RolloutError.RESOURCE_EXHAUSTED,
                            f"environment '{self.env.name}': the rollout ran past its "
                            "rollout budget (rollout_budget_ms)")

    def run(self, theta: np.ndarray, rng: "_core.RandomStream",
            deadline: Optional[float] = None) -> tuple[float, int]:
        """(return, steps) of one episode of the deterministic policy theta.

        ``deadline`` (a time.monotonic() value, None: none) is the rollout budget's
        end: the clock is read after reset and after each step (after the function
        of a function environment), and an episode still running past it raises
        RolloutError(RESOURCE_EXHAUSTED), as RolloutRunner::Run; a step that never
        returns is the caller's to stop (the worker kills its rollout process)."""
        ret, steps, _ = self.run_normalized(theta, rng, deadline)
        return ret, steps

    def run_normalized(self, theta: np.ndarray, rng: "_core.RandomStream",
                       deadline: Optional[float] = None,
                       normalizer: Optional["_core.ObservationNormalizer"] = None,
                       count_states: bool = False) -> tuple[float, int, Optional[ObsSums]]:
        """``run`` with running observation normalization (docs/observation-normalization.md):
        the policy sees each state through ``normalizer`` (None: as it is), and with
        ``count_states`` the third element is the states it acted on, (count, sum,
        sum of squares) as ObservationSums::Add makes them; None otherwise."""
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != (self.num_params,):
            raise RolloutError(RolloutError.INVALID_ARGUMENT,
                               f"theta: length must be {self.num_params}, got {theta.size}")
        if self.instance is None:
            if normalizer is not None or count_states:
                raise RolloutError(RolloutError.INVALID_ARGUMENT,
                                   f"obs_norm: environment '{self.env.name}' is a function of "
                                   "theta: it has no states to normalize (accepted: none)")
            ret = float(self.env.function(theta.copy()))  # type: ignore[misc]
            if deadline is not None and time.monotonic() > deadline:
                raise self._past_budget()
            if not math.isfinite(ret):
                raise self._non_finite("reward", 1)
            return 0.0 + 1.0 * ret, 1, None
        ret, steps, failure, at, seen, counted = _core.run_episode(
            self.policy, self.instance, theta, rng, _derived_seed(rng), self.horizon,
            self.discount, -1.0 if deadline is None else deadline, normalizer, count_states)
        if failure == 0:
            return ret, steps, counted
        if failure == _PAST_DEADLINE:
            raise self._past_budget()
        if failure == _FAILED_INITIAL_STATE:
            raise self._non_finite("initial state", 0)
        if failure == _FAILED_REWARD:
            raise self._non_finite("reward", at)
        if failure == _FAILED_STATE:
            raise self._non_finite("state", at)
        if failure == _OBSERVATION_OVERFLOW:  # common/observation_norm.h's message
            raise RolloutError(RolloutError.FAILED_PRECONDITION,
                               f"environment '{self.env.name}' produced a state too large to "
                               f"normalize at step {at} (its sums of squares overflow; obs_norm "
                               "running)")
        raise RolloutError(RolloutError.FAILED_PRECONDITION,
                           f"environment '{self.env.name}' returned an observation of {seen} "
                           f"values at step {at}; its descriptor declares state_dim "
                           f"{self.policy.state_dim}")
