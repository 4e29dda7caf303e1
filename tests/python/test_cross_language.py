"""Cross-language runs: Python workers (rpgpe.serve) in a real coordinator's pool.

* Python workers serving the Python port of lq (rpgpe.envs.lq.LQ) give a
  history bit-identical to `rpgpe local` on the C++ lq with the same spec;
  a mixed pool (one C++ rpgpe-worker, one Python worker) gives it again.
* A port whose reward uses numpy's exp (LQ_NUMPY_EXP: last-bit
  differences, another fingerprint) is kept out of an lq job: the job's
  history is the local one and that worker serves no chunk; beside the C++
  build, a new job is refused at submit (two builds on offer).
* The pendulum example (not in the C++ tree) trains through a coordinator
  with Python workers well past a random policy's return: the coordinator
  resolves it against the descriptor the Python workers announce.

Histories are compared as `rpgpe history --output json` against `rpgpe local
--output json` (every field but the wall time; doubles printed losslessly).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any, Dict, List, Sequence

import numpy as np
import pytest

import rpgpe
from conftest import (BIN_DIR, SLOWDOWN, Cluster, alive, children_of, rollout_processes,
                      wait_for)

LQ_FLAGS = ["--env", "lq", "--samples", "24", "--iterations", "5", "--seed", "11",
            "--test-episodes", "6", "--test-interval", "2", "--method", "r-pgpe-ob"]
LQ_KWARGS: Dict[str, Any] = dict(env="lq", samples=24, iterations=5, seed=11, test_episodes=6,
                                 test_interval=2, method="r-pgpe-ob")
# Running observation normalization (docs/observation-normalization.md): the states of each
# iteration's training rollouts, merged in sample-index order whatever worker ran them.
LQ_NORMALIZED_FLAGS = ["--env", "lq", "--samples", "24", "--iterations", "6", "--seed", "11",
                       "--test-episodes", "6", "--test-interval", "2", "--method", "r-pgpe-ob",
                       "--obs-norm", "running"]
LQ_NORMALIZED_KWARGS: Dict[str, Any] = dict(LQ_KWARGS, obs_norm="running", iterations=6)
LQ_SYMMETRIC_FLAGS = ["--env", "lq", "--samples", "16", "--iterations", "4", "--seed", "5",
                      "--sampling", "symmetric", "--policy", "mlp", "--hidden", "3",
                      "--test-episodes", "3"]
LQ_SYMMETRIC_KWARGS: Dict[str, Any] = dict(env="lq", samples=16, iterations=4, seed=5,
                                           sampling="symmetric", policy="mlp", hidden=[3],
                                           test_episodes=3)


def json_lines(text: str) -> List[Dict[str, Any]]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


def deterministic(line: Dict[str, Any]) -> Dict[str, Any]:
    return {k: v for k, v in line.items() if k != "seconds"}


def start_python_worker(cluster: Cluster, env_spec: str, name: str, processes: int = 1):
    argv = [sys.executable, "-m", "rpgpe.worker", "--coordinator", cluster.address,
            "--processes", str(processes), "--name", name, "--env", env_spec]
    return cluster.start_process(argv, f"{name}.log", env=dict(os.environ))


def run_to_end(client: rpgpe.Client, **kwargs: Any) -> str:
    job_id = client.submit(**kwargs)
    final = None
    watch = client.watch(job_id)
    while True:
        try:
            next(watch)
        except StopIteration as stop:
            final = stop.value
            break
    assert final is not None and final.state == "succeeded", final
    return job_id


def assert_history_is_local(cluster: Cluster, job_id: str, local_flags: Sequence[str]) -> None:
    remote = cluster.run_cli("history", job_id, "--output", "json", "--coordinator",
                             cluster.address)
    local = cluster.run_cli("local", *local_flags, "--output", "json")
    remote_records = [deterministic(r) for r in json_lines(remote.stdout)
                      if r["type"] == "iteration"]
    local_records = [deterministic(r) for r in json_lines(local.stdout)
                     if r["type"] == "iteration"]
    assert remote_records, remote.stdout
    assert len(remote_records) == len(local_records)
    for a, b in zip(remote_records, local_records):
        assert a == b


def chunks_by_name(client: rpgpe.Client) -> Dict[str, int]:
    return {w.name: w.chunks_done for w in client.workers()}


def plugin_beside_port(cluster: Cluster, plugin_name: str, port: str,
                       env_name: str) -> tuple[rpgpe.Client, str, Any]:
    """A C++ worker ("plugin") loading build/plugins/PLUGIN_NAME.so and a Python worker ("py")
    serving PORT (MODULE:ATTR); asserts that they are one offer of ENV_NAME (the same version,
    digest and fingerprint). Returns the client, the plugin's path and the offer."""
    plugin = str(BIN_DIR.parent / "plugins" / f"{plugin_name}.so")
    cluster.start_worker(threads=1, name="plugin", extra_flags=["--plugin", plugin])
    start_python_worker(cluster, port, "py", processes=1)
    cluster.wait_for_workers(2)
    client = cluster.client()
    offers = [e for e in client.envs() if e.environment.name == env_name]
    assert len(offers) == 1, offers  # one build
    assert sorted(offers[0].worker_names) == ["plugin", "py"]
    return client, plugin, offers[0]


def run_until_both_served(cluster: Cluster, client: rpgpe.Client, kwargs: Dict[str, Any],
                          local_flags: Sequence[str]) -> str:
    """Runs the job until the "plugin" and "py" workers have both served chunks, asserting
    every run's history equals `rpgpe local LOCAL_FLAGS`'s. Which worker takes which chunk is
    a race: a job of 20 chunks can go to one worker alone (it did once under ASan, where the
    C++ worker is slow), hence the same job again, up to 5 times. Returns the last job's id."""
    for _ in range(5):
        job_id = run_to_end(client, **kwargs)
        assert_history_is_local(cluster, job_id, local_flags)
        done = chunks_by_name(client)
        if done["plugin"] > 0 and done["py"] > 0:
            return job_id
    raise AssertionError(f"one worker served every chunk: {done}")


def test_python_workers_give_the_local_history(cluster: Cluster) -> None:
    start_python_worker(cluster, "rpgpe.envs.lq:LQ", "py-a", processes=2)
    start_python_worker(cluster, "rpgpe.envs.lq:LQ", "py-b", processes=1)
    cluster.wait_for_workers(2)
    client = cluster.client()
    offers = {w.name: w.environments for w in client.workers()}
    assert offers == {"py-a": ("lq@1",), "py-b": ("lq@1",)}
    job_id = run_to_end(client, **LQ_KWARGS)
    assert_history_is_local(cluster, job_id, LQ_FLAGS)
    job_id = run_to_end(client, **LQ_SYMMETRIC_KWARGS)
    assert_history_is_local(cluster, job_id, LQ_SYMMETRIC_FLAGS)
    done = chunks_by_name(client)
    assert done["py-a"] > 0 and done["py-b"] > 0, done


def test_killed_rollout_processes_cost_nothing_but_retries(cluster: Cluster) -> None:
    """Issue 28: a rollout process killed mid-job is replaced; its samples are evaluated
    again elsewhere and the history is still `rpgpe local`'s."""
    import signal
    import time

    flags = ["--env", "lq", "--samples", "20", "--iterations", "400", "--seed", "13",
             "--test-episodes", "4"]
    victim = start_python_worker(cluster, "rpgpe.envs.lq:LQ", "py-victim", processes=2)
    start_python_worker(cluster, "rpgpe.envs.lq:LQ", "py-other", processes=1)
    cluster.wait_for_workers(2)
    client = cluster.client()
    job_id = client.submit(env="lq", samples=20, iterations=400, seed=13, test_episodes=4)
    killed = 0
    while_running = 0
    for at in (20, 60):
        wait_for(lambda: client.status(job_id).iteration >= at or
                 client.status(job_id).state in ("succeeded", "failed", "cancelled"),
                 60 * SLOWDOWN, f"iteration {at}")
        running = client.status(job_id).state == "running"
        for pid in rollout_processes(victim.pid):
            os.kill(pid, signal.SIGKILL)
            killed += 1
            while_running += running
        time.sleep(0.2)
    final = client.wait(job_id)
    assert final.state == "succeeded", final
    assert killed >= 2 and while_running >= 2, (killed, while_running)
    assert victim.running(), victim.log_text()
    assert "a new process takes its place" in victim.log_text()
    assert len(rollout_processes(victim.pid)) == 2
    assert_history_is_local(cluster, job_id, flags)


def test_a_worker_whose_process_group_is_sigtermed_mid_job_leaves_within_seconds(
        cluster: Cluster) -> None:
    """Issue 28: a SIGTERM to the Python worker's process group (timeout(1), systemd,
    `kill -- -PGID`) left its main process waiting forever. Mid-job, every process of one
    worker is SIGTERMed at once (it shares the test's group, so each gets it in turn): it
    exits within seconds leaving nothing, and the job ends on the other worker with
    `rpgpe local`'s history."""
    import signal
    import time

    flags = ["--env", "lq", "--samples", "20", "--iterations", "400", "--seed", "17",
             "--test-episodes", "4"]
    doomed = start_python_worker(cluster, "rpgpe.envs.lq:LQ", "py-doomed", processes=2)
    start_python_worker(cluster, "rpgpe.envs.lq:LQ", "py-other", processes=1)
    cluster.wait_for_workers(2)
    client = cluster.client()
    job_id = client.submit(env="lq", samples=20, iterations=400, seed=17, test_episodes=4)
    wait_for(lambda: client.status(job_id).iteration >= 20, 60 * SLOWDOWN, "iteration 20")
    assert client.status(job_id).state == "running"
    family = [doomed.pid] + children_of(doomed.pid) + rollout_processes(doomed.pid)
    assert len(family) == 4, family  # main, zygote, two rollout processes
    started = time.monotonic()
    for pid in family:
        os.kill(pid, signal.SIGTERM)
    doomed.popen.wait(timeout=10 * SLOWDOWN)
    assert time.monotonic() - started < 10 * SLOWDOWN
    wait_for(lambda: not any(alive(pid) for pid in family), 5 * SLOWDOWN, "its processes gone")
    final = client.wait(job_id)
    assert final.state == "succeeded", final
    assert_history_is_local(cluster, job_id, flags)


def test_an_environment_that_raises_fails_its_job_in_one_log_line_and_blames_nobody(
        cluster: Cluster) -> None:
    """Issue 28: exception text went raw into the worker's log ("boom\\nFORGED LINE" as two
    lines). Through a real coordinator: the job on the raising environment fails with the
    environment's words, the worker is not blamed, its log has no forged line, and an lq job
    through the same worker still gives `rpgpe local`'s history."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parent)] +
                                        env.get("PYTHONPATH", "").split(os.pathsep))
    argv = [sys.executable, "-m", "rpgpe.worker", "--coordinator", cluster.address,
            "--processes", "1", "--name", "py-raising", "--env", "rpgpe.envs.lq:LQ",
            "--env", "worker_test_envs:RAISING"]
    worker = cluster.start_process(argv, "py-raising.log", env=env)
    cluster.wait_for_workers(1)
    client = cluster.client()
    job_id = client.submit(env="raising", env_params={"at": 2.0}, samples=4, iterations=2,
                           test_episodes=1)
    final = client.wait(job_id)
    assert final.state == "failed", final
    assert "environment 'raising' raised RuntimeError at sample" in final.error, final.error
    [info] = client.workers()
    assert not info.quarantined, info
    job_id = run_to_end(client, **LQ_KWARGS)
    assert_history_is_local(cluster, job_id, LQ_FLAGS)
    lines = worker.log_text().splitlines()
    assert any("boom" in line for line in lines), lines
    assert not any(line.startswith(("FORGED", '{"level"')) or "\x1b" in line for line in lines), \
        lines


def test_mixed_pool_gives_the_local_history(cluster: Cluster) -> None:
    cluster.start_worker(threads=1, name="cpp")
    start_python_worker(cluster, "rpgpe.envs.lq:LQ", "py", processes=1)
    cluster.wait_for_workers(2)
    client = cluster.client()
    envs = {e.environment.name: e for e in client.envs()}
    lq = envs["lq"]
    # One offer: the C++ lq and its Python port share version and fingerprint.
    assert sorted(lq.worker_names) == ["cpp", "py"], lq
    job_id = run_to_end(client, **LQ_KWARGS)
    assert_history_is_local(cluster, job_id, LQ_FLAGS)
    job_id = run_to_end(client, **LQ_SYMMETRIC_KWARGS)
    assert_history_is_local(cluster, job_id, LQ_SYMMETRIC_FLAGS)
    done = chunks_by_name(client)
    assert done["cpp"] > 0 and done["py"] > 0, done
    # Normalized: the C++ and the Python worker count and normalize states alike (the
    # coordinator verifies nothing here; any difference in a sample's counted states would
    # change the next iteration's normalizer and so the history).
    before = done
    job_id = run_to_end(client, **LQ_NORMALIZED_KWARGS)
    assert client.status(job_id).spec["obs_norm"] == "running"
    assert_history_is_local(cluster, job_id, LQ_NORMALIZED_FLAGS)
    done = chunks_by_name(client)
    assert done["cpp"] > before["cpp"] and done["py"] > before["py"], (before, done)


CARTPOLE_FLAGS = ["--env", "cartpole", "--samples", "10", "--iterations", "4", "--seed", "7",
                  "--horizon", "100", "--test-episodes", "4", "--method", "pgpe-ob"]
CARTPOLE_KWARGS: Dict[str, Any] = dict(env="cartpole", samples=10, iterations=4, seed=7,
                                       horizon=100, test_episodes=4, method="pgpe-ob")


def test_cartpole_port_and_the_cpp_plugin_are_one_build(cluster: Cluster) -> None:
    """The Python port of the example plugin gets the plugin's fingerprint; a pool of one
    plugin-loading C++ worker and one Python worker gives `rpgpe local --plugin`'s history."""
    client, plugin, _ = plugin_beside_port(cluster, "cartpole", "rpgpe.envs.cartpole:CARTPOLE",
                                           "cartpole")
    run_until_both_served(cluster, client, CARTPOLE_KWARGS, ["--plugin", plugin] + CARTPOLE_FLAGS)


CARTPOLE_DISCRETE_FLAGS = ["--env", "cartpole-discrete", "--samples", "10", "--iterations", "4",
                           "--seed", "7", "--horizon", "100", "--test-episodes", "4",
                           "--method", "pgpe-ob", "--bias", "true"]
CARTPOLE_DISCRETE_KWARGS: Dict[str, Any] = dict(env="cartpole-discrete", samples=10, iterations=4,
                                                seed=7, horizon=100, test_episodes=4,
                                                method="pgpe-ob", bias=True)


def test_discrete_cartpole_is_one_build_in_cpp_and_python(cluster: Cluster) -> None:
    """Issue 30's discrete actions, bit-identical between C++ and Python workers: the ABI-2
    plugin cartpole_discrete.so and its Python port (rpgpe.envs.cartpole:CARTPOLE_DISCRETE)
    declare Discrete(2); both get one descriptor digest and fingerprint (one offer), the
    policy has 2 x 5 parameters, and a pool of both gives `rpgpe local --plugin`'s history."""
    client, plugin, offer = plugin_beside_port(cluster, "cartpole_discrete",
                                               "rpgpe.envs.cartpole:CARTPOLE_DISCRETE",
                                               "cartpole-discrete")
    assert offer.environment.discrete_actions == 2
    job_id = run_until_both_served(cluster, client, CARTPOLE_DISCRETE_KWARGS,
                                   ["--plugin", plugin] + CARTPOLE_DISCRETE_FLAGS)
    assert client.status(job_id).eta.shape == (10,)


MCC_FLAGS = ["--env", "mountain-car-continuous", "--samples", "8", "--iterations", "3",
             "--seed", "5", "--horizon", "300", "--test-episodes", "3", "--bias", "true",
             "--initial-tau", "2"]
MCC_KWARGS: Dict[str, Any] = dict(env="mountain-car-continuous", samples=8, iterations=3, seed=5,
                                  horizon=300, test_episodes=3, bias=True, initial_tau=2.0)


def test_clipped_actions_are_one_build_in_cpp_and_python(cluster: Cluster) -> None:
    """Issue 30's action bounds, bit-identical between C++ and Python workers: the plugin
    mountain_car_continuous.so declares [-1, 1] (plugin ABI version 2) and the Gymnasium
    adapter declares the same from the stand-in's Box; one offer, and a pool of both gives
    `rpgpe local --plugin`'s history. With tau 2 most outputs leave [-1, 1], and the reward
    charges the action step() receives: unclipped, the returns would differ."""
    client, plugin, offer = plugin_beside_port(
        cluster, "mountain_car_continuous",
        "rpgpe.envs.mountain_car_continuous:MOUNTAIN_CAR_CONTINUOUS", "mountain-car-continuous")
    assert offer.environment.action_low.tolist() == [-1.0]
    assert offer.environment.action_high.tolist() == [1.0]
    job_id = run_until_both_served(cluster, client, MCC_KWARGS, ["--plugin", plugin] + MCC_FLAGS)
    # Every step charges at most 0.1 (|a| <= 1 once clipped): no return is below -0.1 T.
    returns = client.history(job_id).returns
    assert returns.min() >= -0.1 * 300 - 1e-9, returns.min()
    # An RBF grid over the declared observation bounds (3 x 3 kernels and a bias), laid out
    # alike by the coordinator, both workers and `rpgpe local`.
    rbf_kwargs = dict(MCC_KWARGS, features="rbf", rbf_grid=3, iterations=2)
    rbf_flags = MCC_FLAGS + ["--features", "rbf", "--rbf-grid", "3", "--iterations", "2"]
    job_id = run_to_end(client, **rbf_kwargs)
    assert client.status(job_id).eta.shape == (10,)
    assert_history_is_local(cluster, job_id, ["--plugin", plugin] + rbf_flags)


def test_numpy_exp_port_is_refused_beside_and_kept_out_of_the_job(cluster: Cluster) -> None:
    """Two builds of lq on offer: a job is refused at submit, naming both. With the job
    bound to the C++ build, the numpy-exp port joins mid-job and serves no chunk."""
    cluster.start_worker(threads=1, name="cpp")
    numpy_worker = start_python_worker(cluster, "rpgpe.envs.lq:LQ_NUMPY_EXP", "numpy-exp",
                                       processes=1)
    cluster.wait_for_workers(2)
    client = cluster.client()
    fingerprints = {e.environment.fingerprint for e in client.envs()
                    if e.environment.name == "lq"}
    assert len(fingerprints) == 2  # two offers of lq@1 that differ in the last bit
    with pytest.raises(rpgpe.InvalidArgumentError) as refused:
        client.submit(**LQ_KWARGS)
    assert "builds of 'lq' that the coordinator's rule cannot choose between" in str(refused.value)
    assert "on worker numpy-exp" in str(refused.value)
    assert "on worker cpp" in str(refused.value)

    numpy_worker.stop()
    cluster.wait_for_workers(1)
    # Long enough (seconds) for the other build to join while it runs.
    long_kwargs = dict(LQ_KWARGS, iterations=2000, test_interval=0)
    long_flags = list(LQ_FLAGS)
    long_flags[long_flags.index("--iterations") + 1] = "2000"
    long_flags[long_flags.index("--test-interval") + 1] = "0"
    job_id = client.submit(**long_kwargs)
    start_python_worker(cluster, "rpgpe.envs.lq:LQ_NUMPY_EXP", "numpy-exp", processes=1)
    cluster.wait_for_workers(2)
    assert client.status(job_id).state not in ("succeeded", "failed", "cancelled"), \
        "the job ended before the other build joined"
    final = client.wait(job_id)
    assert final.state == "succeeded", final
    assert_history_is_local(cluster, job_id, long_flags)
    workers = {w.name: w for w in client.workers()}
    assert workers["numpy-exp"].chunks_done == 0
    assert workers["numpy-exp"].rollouts_done == 0
    assert workers["cpp"].chunks_done > 0


# ---------------------------------------------------------------- pendulum

# A linear policy on the descriptor's RBF grid over (cos th, sin th, thdot) (45 kernels and a
# bias: d = 46), Adam steps. Measured on this machine through a coordinator and Python workers
# (measured before the coordinator resolved jobs against the catalog, with the same
# arithmetic served under a built-in name): test return -780 after 300 iterations.
PENDULUM_JOB: Dict[str, Any] = dict(env="pendulum", samples=20, iterations=300, seed=3,
                                    method="pgpe-ob", sampling="symmetric", features="rbf",
                                    rbf_width=0.8, step={"kind": "adam", "learning_rate": 0.3},
                                    test_episodes=20, eta_init="zero")
BASELINE_EPISODES = 200


def random_policy_returns() -> tuple[np.ndarray, np.ndarray]:
    """Single-episode returns of random policies through the SDK's own rollout code:
    (theta ~ N(0, I) on the job's features, i.e. its initial search distribution;
    torques uniform on [-2, 2] at every step)."""
    from rpgpe._environment import Rollout
    from rpgpe._policy import PolicySpec
    from rpgpe._random import RandomStream, StreamId
    from rpgpe.envs.pendulum import PENDULUM, Pendulum

    runner = Rollout(PENDULUM, {}, PolicySpec(features="rbf", rbf_width=0.8), 200, 1.0)
    thetas, torques = [], []
    for k in range(BASELINE_EPISODES):
        z = RandomStream(99, 0, k, StreamId.PARAMETER_NOISE)
        theta = np.array([z.normal() for _ in range(runner.num_params)])
        thetas.append(runner.run(theta, RandomStream(99, 0, k, StreamId.TEST_ROLLOUT))[0])
        env, rng = Pendulum(), RandomStream(99, 1, k, StreamId.TEST_ROLLOUT)
        env.reset(options={"rpgpe_stream": rng})
        torques.append(sum(env.step([4.0 * rng.uniform() - 2.0])[1] for _ in range(200)))
    return np.array(thetas), np.array(torques)


def test_pendulum_trains_well_past_random_policies(cluster: Cluster) -> None:
    """Pendulum is not in the C++ tree: the coordinator resolves the job against the
    descriptor the Python workers announce."""
    thetas, torques = random_policy_returns()
    # "Well past": the trained policy's mean over its 20 test episodes beats the 95th
    # percentile of single episodes of either kind of random policy (measured here: means
    # -1383 and -1216, 95th percentiles -1019 and -856).
    threshold = max(float(np.percentile(thetas, 95)), float(np.percentile(torques, 95)))
    start_python_worker(cluster, "rpgpe.envs.pendulum:PENDULUM", "py-a", processes=1)
    start_python_worker(cluster, "rpgpe.envs.pendulum:PENDULUM", "py-b", processes=1)
    cluster.wait_for_workers(2)
    client = cluster.client()
    job_id = run_to_end(client, **PENDULUM_JOB)
    result = client.result(job_id)
    print(f"pendulum: random thetas mean {thetas.mean():.1f} (95th percentile "
          f"{np.percentile(thetas, 95):.1f}), uniform torques mean {torques.mean():.1f} (95th "
          f"percentile {np.percentile(torques, 95):.1f}); trained test return "
          f"{result.test_return:.1f}")
    assert result.test_return > threshold
