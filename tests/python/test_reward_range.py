"""The per-step reward range of Python environment descriptors (issue 27, point 4).

* ``rpgpe.Environment(..., reward_range=(lo, hi))`` is validated with errors
  naming the field (as ValidateEnvironmentInfo in C++) and sent in the
  descriptor proto, each bound only where finite.
* The Python ports describe the same environments as the C++: the lq port's
  range is the C++ lq's and the cart-pole port's the example plugin's, as
  `rpgpe envs --local` prints them.
* A Python worker's hello carries the range to the coordinator's catalog.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from typing import Any, Dict

import numpy as np
import pytest

import rpgpe
from conftest import BIN_DIR, SLOWDOWN, Cluster, wait_for
from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as pb
from rpgpe.envs import CARTPOLE, LQ, LQ_NUMPY_EXP, PENDULUM


def _fn(theta: Any) -> float:
    return -float(sum(x * x for x in theta))


def _env(reward_range: Any) -> rpgpe.Environment:
    return rpgpe.Environment("quadratic", function=_fn, dim=2, reward_range=reward_range)


def test_no_range_is_the_default_and_sends_neither_bound() -> None:
    d = rpgpe.Environment("quadratic", function=_fn, dim=2).to_proto(pb)
    assert not d.HasField("reward_min") and not d.HasField("reward_max")
    assert _env(None).reward_range is None


def test_a_range_is_sent_only_where_finite() -> None:
    d = _env((-math.inf, 0)).to_proto(pb)
    assert not d.HasField("reward_min")
    assert d.HasField("reward_max") and d.reward_max == 0.0
    d = _env((1, 2)).to_proto(pb)
    assert (d.reward_min, d.reward_max) == (1.0, 2.0)
    assert _env([0.5, 0.5]).reward_range == (0.5, 0.5)


@pytest.mark.parametrize("value, message", [
    ((math.nan, 1.0), "reward_range: lo (reward_min) must be a number in [-inf, hi]"),
    ((math.inf, math.inf), "reward_range: lo (reward_min) must be a number in [-inf, hi]"),
    ((0.0, math.nan), "reward_range: hi (reward_max) must be a number in [lo, inf]"),
    ((-math.inf, -math.inf), "reward_range: hi (reward_max) must be a number in [lo, inf]"),
    ((2.0, 1.0), "reward_range: hi (reward_max) must be >= lo (reward_min, 2.0), got 1.0"),
    ((1.0,), "reward_range: must be None or a pair (lo, hi) of numbers"),
    (("a", 1.0), "reward_range: must be None or a pair (lo, hi) of numbers"),
    (3.0, "reward_range: must be None or a pair (lo, hi) of numbers"),
])
def test_a_bad_range_is_refused_naming_the_field(value: Any, message: str) -> None:
    with pytest.raises(ValueError) as e:
        _env(value)
    assert "environment 'quadratic': " in str(e.value)
    assert message in str(e.value)


def _local_descriptors(*flags: str) -> Dict[str, Dict[str, Any]]:
    """`rpgpe envs --local --output json`: name -> the descriptor's JSON."""
    out = subprocess.run([str(BIN_DIR / "rpgpe"), "envs", "--local", "--output", "json", *flags],
                         check=True, capture_output=True, text=True).stdout
    found: Dict[str, Dict[str, Any]] = {}

    def walk(x: Any) -> None:
        if isinstance(x, dict):
            if "name" in x and "state_dim" in x:
                found[x["name"]] = x
            for v in x.values():
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    walk(json.loads(out))
    return found


def _json_range(d: Dict[str, Any]) -> tuple[float, float]:
    """(reward_min, reward_max) of a descriptor's JSON (null: no bound, an infinity)."""
    low, high = d.get("reward_min"), d.get("reward_max")
    return (-math.inf if low is None else float(low), math.inf if high is None else float(high))


def test_the_python_ports_declare_exactly_the_cpp_ranges() -> None:
    cpp = _local_descriptors()
    assert _json_range(cpp["lq"]) == (1.0, 2.0)
    assert _json_range(cpp["brush"]) == (0.0, math.inf)  # null above
    for port in (LQ, LQ_NUMPY_EXP):
        d = port.to_proto(pb)
        assert (d.reward_min, d.reward_max) == _json_range(cpp["lq"])
    plugin = str(BIN_DIR.parent / "plugins" / "cartpole.so")
    cpp = _local_descriptors("--plugin", plugin)
    assert _json_range(cpp["cartpole"]) == (1.0, 1.0)
    d = CARTPOLE.to_proto(pb)
    assert (d.reward_min, d.reward_max) == _json_range(cpp["cartpole"])


def test_pendulum_rewards_stay_within_its_range() -> None:
    lo, hi = PENDULUM.reward_range
    env = PENDULUM.factory()
    gen = np.random.default_rng(7)
    for episode in range(50):
        env.reset(seed=episode)
        scale = 10.0 ** gen.uniform(-2, 3)
        for _ in range(200):
            _, reward, *_ = env.step(np.array([scale * gen.normal()]))
            assert lo <= reward <= hi, (episode, reward)


def test_a_python_workers_hello_carries_the_range(cluster: Cluster) -> None:
    argv = [sys.executable, "-m", "rpgpe.worker", "--coordinator", cluster.address,
            "--processes", "1", "--name", "py", "--env", "rpgpe.envs.lq:LQ"]
    cluster.start_process(argv, "py.log", env=dict(os.environ))
    client = cluster.client()
    wait_for(lambda: any(o.environment.name == "lq" for o in client.envs()), 60.0 * SLOWDOWN,
             "the Python worker's lq offer")
    lq = next(o for o in client.envs() if o.environment.name == "lq")
    assert (lq.environment.reward_min, lq.environment.reward_max) == (1.0, 2.0)
