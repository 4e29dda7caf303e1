"""rpgpe.gymnasium_env (issue 30, its Python adapter) on stand-ins written to Gymnasium's API.

Gymnasium is not installable here: tests/python/standins/gymnasium is a stand-in package
(make, spaces.Box/Discrete, spec.max_episode_steps, the five-tuple step) serving the SDK's
Pendulum port, its faithful MountainCarContinuous-v0 and a Gymnasium-style discrete
CartPole-v1. What is checked:
* the descriptor comes from the environment: horizon from its episode limit, discount 1,
  observation bounds (infinite sides included), the action space declared (Box bounds,
  Discrete(n)), the version naming Gymnasium's version and the id;
* gymnasium is imported only when given an id (a factory, or importing rpgpe, does not);
* Box actions are clipped before step by the rollout loop, as the descriptor declares
  (MountainCarContinuous charges the raw action), the policy's raw output is what the
  estimator sees; Discrete(n) actions are the argmax of n outputs, passed as an int;
* features="rbf" without centres lays a grid over finite observation bounds, with
  per-dimension widths, and names the unbounded dimensions otherwise;
* rpgpe.train solves MountainCarContinuous from the adapter with the defaults of its own
  docstring, and `python -m rpgpe.worker --gym` serves it to a coordinator.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rpgpe
from conftest import Cluster
from rpgpe._environment import Rollout, RolloutError
from rpgpe._policy import PolicySpec
from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as pb
from rpgpe._random import RandomStream, StreamId
from rpgpe.envs.mountain_car_continuous import MountainCarContinuous

STANDINS = Path(__file__).parent / "standins"


@pytest.fixture
def gymnasium(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.syspath_prepend(str(STANDINS))
    sys.modules.pop("gymnasium", None)
    sys.modules.pop("gymnasium.spaces", None)
    import gymnasium as module

    yield module
    sys.modules.pop("gymnasium", None)
    sys.modules.pop("gymnasium.spaces", None)


def test_descriptors_come_from_the_environment(gymnasium) -> None:
    pendulum = rpgpe.gymnasium_env("Pendulum-v1")
    assert (pendulum.name, pendulum.horizon, pendulum.discount) == ("Pendulum-v1", 200, 1.0)
    assert (pendulum.state_dim, pendulum.action_dim) == (3, 1)
    assert pendulum.observation_low == [-1.0, -1.0, -8.0]
    assert pendulum.observation_high == [1.0, 1.0, 8.0]
    assert pendulum.version == "gymnasium 1.0.0-standin Pendulum-v1"
    assert (pendulum.action_low, pendulum.action_high) == ([-2.0], [2.0])
    car = rpgpe.gymnasium_env("MountainCarContinuous-v0", name="mcc")
    assert (car.name, car.horizon, car.state_dim, car.action_dim) == ("mcc", 999, 2, 1)
    assert car.observation_low == [-1.2, -0.07] and car.observation_high == [0.6, 0.07]
    assert (car.action_low, car.action_high, car.discrete_actions) == ([-1.0], [1.0], 0)
    cart = rpgpe.gymnasium_env("CartPole-v1")
    assert (cart.horizon, cart.state_dim, cart.action_dim) == (500, 4, 1)
    assert (cart.discrete_actions, cart.action_low, cart.action_high) == (2, None, None)
    assert cart.observation_low[1] == -math.inf and cart.observation_high[3] == math.inf
    descriptor = cart.to_proto(pb)
    assert descriptor.discrete_actions == 2 and list(descriptor.action_low) == []
    # A shorter TimeLimit is the horizon; the version follows Gymnasium's.
    assert rpgpe.gymnasium_env("Pendulum-v1", max_episode_steps=50).horizon == 50
    gymnasium.__version__ = "1.1.0-standin"
    assert rpgpe.gymnasium_env("Pendulum-v1").version == "gymnasium 1.1.0-standin Pendulum-v1"


def test_errors_name_what_is_missing(gymnasium) -> None:
    with pytest.raises(ValueError, match="doesn't exist"):
        rpgpe.gymnasium_env("Nope-v0")

    class NoLimit(MountainCarContinuous):
        spec = None

    with pytest.raises(ValueError, match="no episode limit .* give horizon="):
        rpgpe.gymnasium_env(NoLimit)
    assert rpgpe.gymnasium_env(NoLimit, horizon=30).horizon == 30
    with pytest.raises(ValueError, match="horizon: must be in"):
        rpgpe.gymnasium_env(NoLimit, horizon=0)

    class Weird(MountainCarContinuous):
        def __init__(self) -> None:
            super().__init__()
            self.action_space = object()

    with pytest.raises(ValueError, match="action space object is not supported"):
        rpgpe.gymnasium_env(Weird)


def test_gymnasium_is_imported_only_for_an_id() -> None:
    code = ("import sys, rpgpe\n"
            "from rpgpe.envs.mountain_car_continuous import MountainCarContinuous\n"
            "env = rpgpe.gymnasium_env(MountainCarContinuous)\n"
            "assert env.horizon == 999 and env.version == '1', env\n"
            "assert 'gymnasium' not in sys.modules\n"
            "try:\n"
            "    rpgpe.gymnasium_env('Pendulum-v1')\n"
            "except ImportError as e:\n"
            "    print('refused:', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    assert out.returncode == 0, out.stderr
    assert "refused: rpgpe.gymnasium_env('Pendulum-v1'): gymnasium is not installed" in out.stdout


def episode(env: rpgpe.Environment, theta: np.ndarray, spec: PolicySpec = PolicySpec()):
    runner = Rollout(env, {}, spec, env.horizon, env.discount)
    return runner.run(theta, RandomStream(5, 0, 0, StreamId.ROLLOUT))


def test_descriptors_that_declare_a_bad_action_space_name_the_field() -> None:
    def make(**kw):
        return rpgpe.Environment("bad", factory=MountainCarContinuous, horizon=10, **kw)

    with pytest.raises(ValueError, match=r"discrete_actions: must be 0 .* or in \[2, 65536\]"):
        make(discrete_actions=1)
    with pytest.raises(ValueError, match="action_dim: must be 1 with discrete_actions"):
        make(discrete_actions=3, action_dim=2, state_dim=2, observation_low=[],
             observation_high=[])
    with pytest.raises(ValueError, match=r"action bounds: one per action dimension \(1\)"):
        make(action_low=[-1.0, -1.0], action_high=[1.0, 1.0])
    with pytest.raises(ValueError, match=r"action bounds\[0\]: need low <= high"):
        make(action_low=[1.0], action_high=[-1.0])
    with pytest.raises(ValueError, match="both be given, or neither"):
        make(action_low=[1.0])


def test_rbf_grids_come_from_the_observation_bounds(gymnasium) -> None:
    """features="rbf" and no centres: K = 5 centres per dimension over the bounds (Pendulum:
    5^3 = 125 kernels, a linear policy of 125 weights per output), or K from rbf_grid; a
    CartPole grid is refused naming its unbounded dimensions."""
    pendulum = rpgpe.gymnasium_env("Pendulum-v1")
    assert Rollout(pendulum, {}, PolicySpec(features="rbf"), 200, 1.0).num_params == 125
    assert Rollout(pendulum, {}, PolicySpec(features="rbf", bias=True, rbf_grid=3),
                   200, 1.0).num_params == 28
    cart = rpgpe.gymnasium_env("CartPole-v1")
    with pytest.raises(RolloutError, match="infinite in state dimensions 1, 3"):
        Rollout(cart, {}, PolicySpec(features="rbf"), 500, 1.0)
    # Explicit centres still work on unbounded dimensions.
    grids = [[-1.0, 1.0], [-1.0, 1.0], [-0.1, 0.1], [-1.0, 1.0]]
    assert Rollout(cart, {}, PolicySpec(features="rbf", rbf_centers=grids), 500,
                   1.0).num_params == 2 * 16
    # The same grid as the C++ core lays it: the coordinator sizes the job from the descriptor.
    run = rpgpe.train(pendulum, samples=4, iterations=1, test_episodes=1, features="rbf",
                      rbf_grid=3, seed=1, progress=False, processes=1)
    assert run.result.eta.shape == (27,)


def test_box_actions_are_clipped_before_step(gymnasium) -> None:
    """theta = [0, 0, 5]: the policy outputs 5 at every step (a bias-only linear policy on
    identity features plus bias). Unclipped, MountainCarContinuous charges 0.1 * 25 per step;
    clipped to 1, 0.1 per step; the force, hence the trajectory, is the same either way."""
    spec = PolicySpec(features="identity", bias=True)
    theta = np.array([0.0, 0.0, 5.0])
    raw = rpgpe.Environment("raw", factory=MountainCarContinuous, horizon=999, discount=1.0)
    clipped = rpgpe.gymnasium_env("MountainCarContinuous-v0")
    raw_return, raw_steps = episode(raw, theta, spec)
    ret, steps = episode(clipped, theta, spec)
    assert steps == raw_steps
    bonus = 100.0 if steps < 999 else 0.0  # the goal ends the episode early
    assert math.isclose(raw_return, bonus - 2.5 * raw_steps, rel_tol=1e-9)
    assert math.isclose(ret, bonus - 0.1 * steps, rel_tol=1e-9)


def test_discrete_actions_are_the_argmax(gymnasium) -> None:
    """CartPole-v1's two outputs: a constant preference for action 1 (push right) or 0 gives
    episodes that fall one way or the other; the stand-in asserts every action is the int 0
    or 1 (what the rollout loop passes for a Discrete(2) descriptor, with no wrapper)."""
    env = rpgpe.gymnasium_env("CartPole-v1")
    spec = PolicySpec(features="identity", bias=True)  # 2 x 5 weights
    right = np.zeros(10)
    right[9] = 1.0  # row 1's bias: output 1 is the larger
    left = np.zeros(10)
    left[4] = 1.0
    (r_right, s_right), (r_left, s_left) = episode(env, right, spec), episode(env, left, spec)
    assert s_right == r_right and s_left == r_left  # reward 1 per step
    assert 5 < s_right < 100 and 5 < s_left < 100  # a constant push falls over soon


def test_clipping_is_what_makes_a_good_policy_solve_mountain_car_continuous(gymnasium) -> None:
    """Full throttle in the direction of the velocity (a = 100 v, bang-bang once clipped) swings
    the car up in 77-116 steps. Through the adapter its mean return over ten test episodes
    is above 90 (Gymnasium's "solved"); on the bare environment, which charges the raw action,
    the same trajectories return less than 0."""
    spec = PolicySpec(features="identity", bias=True)
    theta = np.array([0.0, 100.0, 0.0])
    adapted = rpgpe.gymnasium_env("MountainCarContinuous-v0")
    bare = rpgpe.Environment("bare", factory=MountainCarContinuous, horizon=999, discount=1.0)
    results = {}
    for env in (adapted, bare):
        runner = Rollout(env, {}, spec, env.horizon, env.discount)
        results[env.name] = [runner.run(theta, RandomStream(5, 0, k, StreamId.TEST_ROLLOUT))
                             for k in range(10)]
    ours, theirs = results["MountainCarContinuous-v0"], results["bare"]
    assert [s for _, s in ours] == [s for _, s in theirs]
    assert all(s < 999 for _, s in ours)  # every episode reached the goal
    assert np.mean([r for r, _ in ours]) > 90.0
    assert np.mean([r for r, _ in theirs]) < 0.0
    # rpgpe.train on the adapter: its episodes are the environment's, at most 999 steps.
    run = rpgpe.train(adapted, samples=6, iterations=3, seed=2, features="identity", bias=True,
                      test_episodes=2, progress=False, processes=2)
    assert all(0 < r.total_steps <= 6 * 999 for r in run.records)
    assert run.spec["horizon"] == 999 and run.spec["discount"] == 1.0


def test_the_worker_serves_a_gym_id(cluster: Cluster, gymnasium) -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(STANDINS)] + [p for p in env.get(
        "PYTHONPATH", "").split(os.pathsep) if p])
    argv = [sys.executable, "-m", "rpgpe.worker", "--coordinator", cluster.address,
            "--processes", "1", "--name", "gym", "--gym", "mcc=MountainCarContinuous-v0"]
    cluster.start_process(argv, "gym.log", env=env)
    cluster.wait_for_workers(1)
    client = cluster.client()
    [offer] = client.envs()
    assert offer.environment.name == "mcc"
    assert offer.environment.version == "gymnasium 1.0.0-standin MountainCarContinuous-v0"
    job = client.submit(env="mcc", samples=4, iterations=2, test_episodes=2, features="identity",
                        bias=True, seed=1)
    final = client.wait(job)
    assert final.state == "succeeded", final.error
    assert final.spec["horizon"] == 999 and final.spec["discount"] == 1.0
    local = rpgpe.train(rpgpe.gymnasium_env("MountainCarContinuous-v0", name="mcc"), samples=4,
                        iterations=2, test_episodes=2, features="identity", bias=True, seed=1,
                        progress=False, processes=1)
    assert local.history.mean_return.tolist() == client.history(job).mean_return.tolist()
