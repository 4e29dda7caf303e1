"""Issue 32: the trained policy back out of a job (docs/policy-file.md).

Against a real coordinator and Python worker: client.policy() and `rpgpe export` give one
file; a user's own loop of policy(obs) and env.step on the job's test streams gives the job's
test return to the last bit (normalized states, an RBF grid, clipped actions; and a
Discrete(2) space's argmax); rpgpe.evaluate(test=True) does the same; the best and a recorded
iteration's exports are what the history recorded; files round-trip for every policy kind.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import rpgpe
from conftest import BUILD_DIR, Cluster
from rpgpe.envs.cartpole import CARTPOLE_DISCRETE, CartPoleDiscrete
from rpgpe.envs.mountain_car_continuous import MOUNTAIN_CAR_CONTINUOUS, MountainCarContinuous


def start_python_worker(cluster: Cluster, env_spec: str, name: str) -> None:
    argv = [sys.executable, "-m", "rpgpe.worker", "--coordinator", cluster.address,
            "--processes", "1", "--name", name, "--env", env_spec]
    cluster.start_process(argv, f"{name}.log", env=dict(os.environ))


def run_job(client: rpgpe.Client, **kwargs: Any) -> str:
    job_id = client.submit(**kwargs)
    job = client.wait(job_id, max_seconds=300)
    assert job.state == "succeeded", job
    return job_id


def own_loop(policy: rpgpe.Policy, env: Any) -> float:
    """The job's test episodes, written as a user writes a Gymnasium loop."""
    thetas = policy.test_thetas()
    total = 0.0
    for e in range(policy.test_episodes):
        obs, _ = env.reset(**policy.reset_args(e))
        ret, weight = 0.0, 1.0
        for _ in range(policy.horizon):
            action = policy(obs, theta=thetas[e])
            obs, reward, terminated, truncated, _ = env.step(action)
            ret += weight * reward
            weight *= policy.discount
            if terminated or truncated:
                break
        total += ret
    return total / policy.test_episodes


@pytest.fixture
def mcc_client(cluster: Cluster) -> rpgpe.Client:
    start_python_worker(cluster, "rpgpe.envs.mountain_car_continuous:MOUNTAIN_CAR_CONTINUOUS",
                        "py")
    cluster.wait_for_workers(1)
    return cluster.client()


def test_a_users_own_loop_gives_the_jobs_test_return_to_the_last_bit(
        cluster: Cluster, mcc_client: rpgpe.Client, tmp_path: Path) -> None:
    # The field preset: normalized states, a 7 x 7 RBF grid over them, a bias; the
    # environment clips actions to [-1, 1]. Tests every 3 iterations, so the best moves.
    job_id = run_job(mcc_client, env="mountain-car-continuous", preset="field", samples=10,
                     iterations=9, horizon=150, test_episodes=5, test_interval=3, seed=4)
    job = mcc_client.status(job_id)
    assert job.spec["policy"]["features"] == "rbf"
    assert len(job.spec["policy"]["rbf_centers"]) == 2  # the grid, written out
    assert job.obs_count > 0 and job.obs_std.shape == (2,)

    final = mcc_client.policy(job_id)
    assert final.source == "final" and final.iteration == 9
    assert final.test_return == job.result.test_return
    assert own_loop(final, MountainCarContinuous()) == final.test_return
    assert rpgpe.evaluate(final, MOUNTAIN_CAR_CONTINUOUS, test=True) == final.test_return
    np.testing.assert_array_equal(final.obs_mean, job.obs_mean)  # the final test's normalizer

    history = mcc_client.records(job_id)
    for k in (0, 3, 6):
        at_k = mcc_client.policy(job_id, iteration=k)
        # What the history recorded for iteration k: its distribution, normalizer and test.
        np.testing.assert_array_equal(at_k.eta, history[k].eta)
        np.testing.assert_array_equal(at_k.tau, history[k].tau)
        np.testing.assert_array_equal(at_k.obs_mean, history[k].obs_mean)
        np.testing.assert_array_equal(at_k.obs_std, history[k].obs_std)
        assert at_k.test_return == history[k].test_return
        assert own_loop(at_k, MountainCarContinuous()) == at_k.test_return

    best = mcc_client.policy(job_id, best=True)
    assert (best.iteration, best.test_return) == (job.best.iteration, job.best.test_return)
    if best.iteration < 9:
        np.testing.assert_array_equal(best.eta, history[best.iteration].eta)

    # `rpgpe export` writes the same file; Policy.load reads it back.
    path = tmp_path / "final.json"
    cluster.run_cli("export", job_id, "--out", path, "--coordinator", cluster.address)
    assert path.read_text() == final.to_json()
    loaded = rpgpe.Policy.load(path)
    # The C++ evaluate on the plugin build and rpgpe.evaluate on the Python port agree, also
    # on other streams and a shorter horizon (then no longer the job's test).
    plugin = str(BUILD_DIR / "plugins" / "mountain_car_continuous.so")
    for extra, kwargs in [([], {}), (["--seed", "9", "--horizon", "60"], dict(seed=9, horizon=60)),
                          (["--test"], dict(test=True))]:
        cli = cluster.run_cli("evaluate", "--policy-file", path, "--plugin", plugin, "--output",
                              "json", *extra)
        mean = json.loads(cli.stdout)["mean_return"]
        assert mean == rpgpe.evaluate(loaded, MOUNTAIN_CAR_CONTINUOUS, **kwargs), extra
    assert rpgpe.evaluate(loaded, MOUNTAIN_CAR_CONTINUOUS, test=True, seed=9) != final.test_return
    obs = np.array([[-0.5, 0.0], [-1.1, 0.05], [0.3, -0.06]])
    np.testing.assert_array_equal(loaded(obs), final(obs))
    assert np.all(np.abs(loaded(obs)) <= 1.0)  # clipped as the environment declares
    assert loaded(obs).shape == (3, 1) and loaded(obs[0]).shape == (1,)


def test_a_discrete_policy_acts_with_the_index_of_its_largest_output(
        cluster: Cluster, tmp_path: Path) -> None:
    start_python_worker(cluster, "rpgpe.envs.cartpole:CARTPOLE_DISCRETE", "py")
    cluster.wait_for_workers(1)
    client = cluster.client()
    job_id = run_job(client, env="cartpole-discrete", samples=10, iterations=4, seed=7,
                     horizon=100, test_episodes=4, method="pgpe-ob", bias=True)
    policy = client.policy(job_id)
    assert policy.discrete and policy.action_dim == 1 and policy.num_params == 10
    obs = np.array([[0.0, 0.1, 0.02, -0.3], [0.1, -0.2, -0.05, 0.4]])
    outputs = policy.output(obs)
    assert outputs.shape == (2, 2)
    assert policy(obs).tolist() == np.argmax(outputs, axis=1).tolist()
    assert isinstance(policy(obs[0]), int)
    assert rpgpe.evaluate(policy, CARTPOLE_DISCRETE, test=True) == policy.test_return
    assert own_loop(policy, CartPoleDiscrete()) == policy.test_return


def test_files_round_trip_for_every_policy_kind(cluster: Cluster, mcc_client: rpgpe.Client,
                                                tmp_path: Path) -> None:
    kinds = [dict(policy="linear", features="identity", bias=False),
             dict(policy="linear", features="rbf", rbf_grid=3, bias=True),
             dict(policy="mlp", hidden=[4], features="identity", obs_norm="running")]
    obs = np.random.default_rng(0).normal(size=(5, 2)) * [0.5, 0.05] + [-0.5, 0.0]
    for kind in kinds:
        job_id = run_job(mcc_client, env="mountain-car-continuous", samples=6, iterations=2,
                         horizon=50, test_episodes=2, seed=3, **kind)
        policy = mcc_client.policy(job_id)
        path = tmp_path / f"{job_id}.json"
        policy.save(path)
        loaded = rpgpe.Policy.load(path)
        assert loaded.to_json() == policy.to_json(), kind
        np.testing.assert_array_equal(loaded.eta, policy.eta)
        np.testing.assert_array_equal(loaded.output(obs), policy.output(obs))
        assert rpgpe.evaluate(loaded, MOUNTAIN_CAR_CONTINUOUS, test=True) == policy.test_return
        assert (loaded.obs_mean is None) == ("obs_norm" not in kind)


def test_bad_files_and_impossible_exports_name_what_is_wrong(
        cluster: Cluster, mcc_client: rpgpe.Client, tmp_path: Path) -> None:
    job_id = run_job(mcc_client, env="mountain-car-continuous", samples=6, iterations=2,
                     horizon=50, test_episodes=0, seed=3)
    with pytest.raises(rpgpe.FailedPreconditionError, match="no best"):
        mcc_client.policy(job_id, best=True)
    with pytest.raises(rpgpe.InvalidArgumentError, match=r"iteration: must be in \[0, 2\]"):
        mcc_client.policy(job_id, iteration=5)
    text = json.loads(mcc_client.policy(job_id).to_json())
    for field, value, message in [("format_version", 2, "this rpgpe reads version 1"),
                                  ("format", "other", "format: must be"),
                                  ("eta", [0.0], "num_params: 2 is not the number of eta's"),
                                  ("tau", [0.0, 1.0], r"tau\[0\]: must be finite and > 0")]:
        bad = dict(text, **{field: value})
        with pytest.raises(rpgpe.InvalidArgumentError, match=message):
            rpgpe.Policy.from_json(json.dumps(bad))
    with pytest.raises(rpgpe.InvalidArgumentError, match="obs:"):
        mcc_client.policy(job_id)(np.zeros(3))
    policy = mcc_client.policy(job_id)
    with pytest.raises(rpgpe.InvalidArgumentError, match="trained on 'mountain-car-continuous'"):
        rpgpe.evaluate(policy, CARTPOLE_DISCRETE)
    with pytest.raises(rpgpe.InvalidArgumentError, match="episodes: must be in"):
        rpgpe.evaluate(policy, MOUNTAIN_CAR_CONTINUOUS, episodes=0)
    # A bound job's spec reused with another grid: rbf_grid replaces the written-out centres.
    spec = mcc_client.status(run_job(mcc_client, env="mountain-car-continuous", samples=6,
                                     iterations=1, horizon=20, features="rbf",
                                     rbf_grid=3)).spec
    assert len(spec["policy"]["rbf_centers"][0]["values"]) == 3
    again = mcc_client.status(run_job(mcc_client, spec=spec, rbf_grid=4))
    assert len(again.spec["policy"]["rbf_centers"][0]["values"]) == 4


def test_an_in_process_run_gives_its_policy_too() -> None:
    """rpgpe.train's TrainingRun.policy(): the same rules, job id "local"; its test reruns."""
    run = rpgpe.train(MOUNTAIN_CAR_CONTINUOUS, processes=1, progress=False, samples=6,
                      iterations=4, horizon=60, test_episodes=3, test_interval=2, seed=2,
                      obs_norm="running", bias=True)
    final = run.policy()
    assert final.job_id == "local" and final.iteration == 4
    assert rpgpe.evaluate(final, MOUNTAIN_CAR_CONTINUOUS, test=True) == run.result.test_return
    at_2 = run.policy(iteration=2)
    np.testing.assert_array_equal(at_2.eta, run.records[2].eta)
    np.testing.assert_array_equal(at_2.obs_mean, run.records[2].obs_mean)
    assert own_loop(at_2, MountainCarContinuous()) == run.records[2].test_return
    best = run.policy(best=True)
    assert best.test_return == run.result.best.test_return
