"""The SDK's numerics equal the C++ core's bit for bit (rpgpe-dump-numerics).

tests/support/dump_numerics.cc prints the bits of RandomStream draws,
SampleNoise (iid and symmetric), Policy::Act of linear/rbf/mlp policies of
many shapes, lq rollouts and lq's fingerprint; each test recomputes them with
rpgpe._random, rpgpe._policy, rpgpe.envs.lq and rpgpe._fingerprint and
compares the 64-bit patterns (==, never a tolerance: the lambda rule compares
batch means, so only identity keeps histories identical).
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
from typing import Any, Dict, List

import numpy as np
import pytest

from conftest import BIN_DIR
from rpgpe import _core
from rpgpe._environment import Environment, Rollout, _policy_for
from rpgpe._fingerprint import environment_fingerprint, fingerprint_of, probe_results
from rpgpe._policy import PolicySpec, make_policy
from rpgpe._random import (RandomStream, Sampling, noise_block, normals,
                           portable_cos_sin_two_pi, portable_log, sample_noise)
from rpgpe._worker import _Problem, evaluate_range
from rpgpe.envs.lq import LQ, LQ_NUMPY_EXP


def bits(x: float) -> str:
    return struct.pack(">d", x).hex()


def from_hex(h: str) -> float:
    return struct.unpack(">d", bytes.fromhex(h))[0]


def hexes(values: Any) -> List[str]:
    return [bits(float(v)) for v in values]


@pytest.fixture(scope="module")
def dump() -> Dict[str, Any]:
    tool = BIN_DIR / "rpgpe-dump-numerics"
    out = subprocess.run([str(tool)], capture_output=True, text=True, check=True, timeout=600)
    return json.loads(out.stdout)


# The two implementations of every number: the extension rpgpe._core (common/'s own code,
# what the worker and rpgpe.train run) and the pure-Python ports (rpgpe._random,
# rpgpe._policy: the independent reference). Both must equal the C++ dump.
IMPLEMENTATIONS = ["core", "port"]


def make_stream(cell: Dict[str, Any], impl: str = "port") -> Any:
    kind = _core.RandomStream if impl == "core" else RandomStream
    return kind(int(cell["seed"], 16), int(cell["iteration"], 16), int(cell["index"], 16),
                int(cell["stream"]))


def make_any_policy(impl: str, spec: PolicySpec, state_dim: int, action_dim: int, features: str,
                    bias: bool, centers: List[List[float]]) -> Any:
    if impl == "port":
        return make_policy(spec, state_dim, action_dim, features, bias, centers)
    env = Environment("dump", function=lambda theta: 0.0, dim=1)
    env.state_dim, env.action_dim, env.features, env.bias, env.rbf_centers = (
        state_dim, action_dim, features, bias, centers)
    return _policy_for(env, spec)


@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
def test_stream_draws(dump: Dict[str, Any], impl: str) -> None:
    count = 0
    for cell in dump["streams"]:
        rng = make_stream(cell, impl)
        assert [f"{rng.next_u64():016x}" for _ in cell["u64"]] == cell["u64"]
        rng = make_stream(cell, impl)
        assert [bits(rng.uniform()) for _ in cell["uniform"]] == cell["uniform"]
        rng = make_stream(cell, impl)
        assert [bits(rng.normal()) for _ in cell["normal"]] == cell["normal"]
        copy = rng.copy()  # an independent stream at the same position
        assert bits(copy.normal()) == bits(rng.normal()) and bits(copy.uniform()) == \
            bits(rng.uniform())
        rng = make_stream(cell, impl)
        mixed = []
        for _ in range(20):
            for k in cell["mixed_pattern"]:
                if k == "n":
                    mixed.append(bits(rng.normal()))
                elif k == "u":
                    mixed.append(bits(rng.uniform()))
                else:
                    mixed.append(f"{rng.next_u64():016x}")
        assert mixed == cell["mixed"]
        count += len(cell["u64"]) + len(cell["uniform"]) + len(cell["normal"]) + len(mixed)
    assert count > 10000  # thousands of draws, as the issue asks


def test_vectorised_normals_equal_the_stream(dump: Dict[str, Any]) -> None:
    for cell in dump["streams"]:
        z = normals(int(cell["seed"], 16), int(cell["iteration"], 16), [int(cell["index"], 16)],
                    cell["stream"], len(cell["normal"]))
        assert hexes(z[0]) == cell["normal"]


def test_sample_noise_both_modes(dump: Dict[str, Any]) -> None:
    by_mode = {0: 0, 1: 0}
    for case in dump["noise"]:
        seed = int(case["seed"], 16)
        z = sample_noise(seed, case["iteration"], case["index"], case["sampling"], case["stream"],
                         case["d"])
        assert hexes(z) == case["z"], case
        block = noise_block(seed, case["iteration"], [case["index"]], case["sampling"],
                            case["stream"], case["d"])
        assert hexes(block[0]) == case["z"], case
        by_mode[case["sampling"]] += 1
    assert by_mode[0] > 100 and by_mode[1] > 100


def test_noise_block_of_an_iteration(dump: Dict[str, Any]) -> None:
    """The N x d block of one call equals the per-sample rows (incl. mirrored pairs)."""
    cases = [c for c in dump["noise"] if c["d"] == 7 and c["stream"] == 0]
    for sampling in (0, 1):
        rows = sorted((c for c in cases if c["sampling"] == sampling and c["seed"] == cases[0]["seed"]
                       and c["iteration"] == 5), key=lambda c: c["index"])
        block = noise_block(int(rows[0]["seed"], 16), 5, range(len(rows)), sampling, 0, 7)
        assert [hexes(r) for r in block] == [c["z"] for c in rows]
        if sampling == 1:
            assert [hexes(-block[0])] == [rows[1]["z"]]


def test_core_sample_thetas(dump: Dict[str, Any]) -> None:
    """rpgpe._core.sample_thetas (SampleTheta) at eta = 0, tau = 1 is the dump's z, row by
    row, in both sampling modes; and eta + tau .* z as numpy computes it elsewhere."""
    by_mode = {0: 0, 1: 0}
    for case in dump["noise"]:
        d = case["d"]
        thetas = _core.sample_thetas(np.zeros(d), np.ones(d), int(case["seed"], 16),
                                     case["iteration"], case["index"], case["index"] + 1,
                                     case["sampling"], case["stream"])
        assert thetas.shape == (1, d)
        assert hexes(thetas[0]) == hexes(0.0 + 1.0 * np.array([from_hex(h) for h in case["z"]]))
        eta, tau = np.linspace(-1.0, 1.0, d), np.linspace(0.5, 2.0, d)
        z = np.array([from_hex(h) for h in case["z"]])
        shifted = _core.sample_thetas(eta, tau, int(case["seed"], 16), case["iteration"],
                                      case["index"], case["index"] + 1, case["sampling"],
                                      case["stream"])
        assert hexes(shifted[0]) == hexes(eta + tau * z)
        by_mode[case["sampling"]] += 1
    assert by_mode[0] > 100 and by_mode[1] > 100
    with pytest.raises(ValueError, match="tau: length"):
        _core.sample_thetas(np.zeros(3), np.ones(2), 1, 0, 0, 1, 0, 0)
    with pytest.raises(ValueError, match="samples"):
        _core.sample_thetas(np.zeros(3), np.ones(3), 1, 0, 2, 1, 0, 0)


@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
def test_policies(dump: Dict[str, Any], impl: str) -> None:
    kinds = set()
    for case in dump["policies"]:
        spec = PolicySpec(kind=case["kind"], hidden=case["hidden"],
                          output_tanh_scale=case["output_tanh_scale"],
                          rbf_width=case["rbf_width"])
        policy = make_any_policy(impl, spec, case["state_dim"], case["action_dim"],
                                 case["features"], case["bias"], case["rbf_centers"])
        assert policy.num_params == case["num_params"], case
        for e in case["evals"]:
            theta = np.array([from_hex(h) for h in e["theta"]])
            state = np.array([from_hex(h) for h in e["state"]])
            assert hexes(policy.act(theta, state)) == e["action"], (
                case["kind"], case["features"], case["state_dim"], case["action_dim"],
                case["bias"], case["hidden"])
        kinds.add((case["kind"], case["features"]))
    assert kinds == {("linear", "identity"), ("linear", "rbf"), ("mlp", "identity"),
                     ("mlp", "rbf")}


def test_lq_rollouts(dump: Dict[str, Any]) -> None:
    for case in dump["lq"]:
        spec = PolicySpec(kind=case["kind"], hidden=case["hidden"])
        problem = _Problem(env="lq", params=(("initial_std", case["initial_std"]),
                                             ("noise", case["noise"])),
                           policy=spec, horizon=case["horizon"], discount=case["discount"],
                           seed=case["seed"])
        eta = np.array([from_hex(h) for h in case["eta"]])
        tau = np.array([from_hex(h) for h in case["tau"]])
        for r in case["results"]:
            results, failure = evaluate_range({"lq": LQ}, problem, eta, tau,
                                              Sampling(r["sampling"]), r["kind"] == 1,
                                              r["iteration"], r["index"], r["index"] + 1)
            assert failure is None
            assert [(bits(x), s, c) for x, s, c in results] == [(r["ret"], r["steps"], None)], (
                case, r)


def test_lq_fingerprint(dump: Dict[str, Any]) -> None:
    fp = dump["fingerprint"]
    ours = probe_results(LQ)
    assert [(bits(r), s) for r, s in ours] == [(p["ret"], p["steps"]) for p in fp["probes"]]
    assert environment_fingerprint(LQ) == fp["fingerprint"]
    # The FNV-1a over the C++ results gives the C++ text, too.
    assert fingerprint_of([(from_hex(p["ret"]), p["steps"]) for p in fp["probes"]]) == \
        fp["fingerprint"]


def test_numpy_exp_port_has_another_fingerprint(dump: Dict[str, Any]) -> None:
    ours = probe_results(LQ_NUMPY_EXP)
    theirs = [(from_hex(p["ret"]), p["steps"]) for p in dump["fingerprint"]["probes"]]
    differing = [i for i, (a, b) in enumerate(zip(ours, theirs)) if bits(a[0]) != bits(b[0])]
    assert differing, "numpy's exp agreed with glibc's on every probe reward"
    # Last-bit differences only: each return within a few ulp of the C++ one.
    for i in differing:
        a, b = ours[i][0], theirs[i][0]
        assert abs(a - b) <= 64 * math.ulp(b), (i, a, b)
    assert environment_fingerprint(LQ_NUMPY_EXP) != dump["fingerprint"]["fingerprint"]


def test_portable_math_accuracy() -> None:
    """The port is the C++ transform, so the C++ accuracy bounds hold (portable_math.h):
    log within 1 ulp, cos/sin within 2 ulp of 1 absolute (checked here against math's,
    themselves within 1 ulp: so 2 ulp and 3 ulp of 1)."""
    rng = RandomStream(5, 0, 0, 0)
    for _ in range(20000):
        u = rng.uniform()
        assert abs(portable_log(u) - math.log(u)) <= 2 * math.ulp(math.log(u))
        c, s = portable_cos_sin_two_pi(u)
        assert abs(c - math.cos(2 * math.pi * u)) <= 3 * 2.0 ** -52 + 4 * math.ulp(2 * math.pi)
        assert abs(s - math.sin(2 * math.pi * u)) <= 3 * 2.0 ** -52 + 4 * math.ulp(2 * math.pi)


def test_rollout_errors_name_env_and_step() -> None:
    from rpgpe._environment import Environment, RolloutError

    class Exploding:
        def __init__(self) -> None:
            from rpgpe._environment import Box
            self.observation_space = Box(-1.0, 1.0, shape=(1,))
            self.action_space = Box(-1.0, 1.0, shape=(1,))

        def reset(self, *, seed=None, options=None):
            return np.array([0.5]), {}

        def step(self, action):
            return np.array([0.5]), math.inf, False, False, {}

    env = Environment("boom", factory=Exploding, horizon=5)
    runner = Rollout(env, {}, PolicySpec(), 5, 0.9)
    with pytest.raises(RolloutError) as e:
        runner.run(np.array([1.0]), RandomStream(1, 0, 0, 1))
    assert e.value.code == 9
    assert e.value.message == ("environment 'boom' produced a non-finite reward at step 1 "
                               "(theta may be too large)")
