"""The rollout budget (rollout_budget_ms) on Python workers, through a real coordinator.

Two Python workers (`python -m rpgpe.worker`, one rollout process each) offer
worker_test_envs' HANGING and SLOW and the lq port:

* a job whose step never returns (hanging, hang = 1) fails with the budget
  error (RESOURCE_EXHAUSTED, the C++ worker's message) reproduced on both
  workers, nobody blamed: each worker killed its stuck rollout process
  (budget + 1 s grace) and goes on serving on the process its pool forked in
  its place, in the same session (same worker ids), not quarantined, and an
  lq job submitted meanwhile succeeds with `rpgpe local`'s history;
* a job whose steps sleep 0.2 s against a 300 ms budget (T = 5) fails the
  same way from the cooperative check after the second step.

Only sleeps: a hung rollout costs no CPU.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path
from typing import Any, Dict, Tuple

import rpgpe
from conftest import SLOWDOWN, Cluster
from test_cross_language import LQ_FLAGS, LQ_KWARGS, assert_history_is_local

HERE = Path(__file__).resolve().parent
WAIT = 60.0 * SLOWDOWN
NAMES = ("py-a", "py-b")


def start_python_workers(cluster: Cluster) -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE)] + env.get("PYTHONPATH", "").split(os.pathsep))
    for name in NAMES:
        argv = [sys.executable, "-m", "rpgpe.worker", "--coordinator", cluster.address,
                "--processes", "1", "--name", name, "--env", "worker_test_envs:HANGING",
                "--env", "worker_test_envs:SLOW", "--env", "rpgpe.envs.lq:LQ"]
        cluster.start_process(argv, f"{name}.log", env=env)
    cluster.wait_for_workers(len(NAMES))


def workers_by_name(client: rpgpe.Client) -> Dict[str, rpgpe.WorkerInfo]:
    return {w.name: w for w in client.workers()}


def budget_error(env: str) -> "re.Pattern[str]":
    return re.compile(rf"environment '{env}': sample \d+ \(train, iteration 0\) ran past its "
                      r"rollout budget of 300 ms \(rollout_budget_ms\)")


def run_failing(client: rpgpe.Client, **spec: Any) -> Tuple[rpgpe.Job, float]:
    import time

    started = time.monotonic()
    job = client.wait(client.submit(**spec), max_seconds=WAIT)
    return job, time.monotonic() - started


def test_a_step_that_never_returns_fails_the_job_and_the_workers_serve_on(
        cluster: Cluster) -> None:
    start_python_workers(cluster)
    client = cluster.client()
    before = workers_by_name(client)
    import time

    started = time.monotonic()
    hanging = client.submit(env="hanging", env_params={"hang": 1.0}, samples=4, iterations=1,
                            horizon=3, test_episodes=2, rollout_budget_ms=300)
    # An unrelated job meanwhile, on the same workers: it runs as if alone.
    lq = client.submit(**LQ_KWARGS)
    job = client.wait(hanging, max_seconds=WAIT)
    seconds = time.monotonic() - started
    lq_job = client.wait(lq, max_seconds=WAIT)
    assert lq_job.state == "succeeded", lq_job
    assert_history_is_local(cluster, lq, LQ_FLAGS)
    assert job.state == "failed", job
    assert "ran past its rollout budget of 300 ms" in job.error, job.error
    assert budget_error("hanging").search(job.error), job.error
    assert seconds < 30 * SLOWDOWN, seconds
    # Still the same sessions (a worker that dialled again would have a new id), nobody
    # quarantined, and each worker killed a rollout process and kept serving.
    after = workers_by_name(client)
    assert sorted(after) == sorted(NAMES), after
    for name in NAMES:
        assert after[name].worker_id == before[name].worker_id, (before[name], after[name])
        assert not after[name].quarantined, after[name]
    assert client.quarantined() == []
    job = client.wait(client.submit(env="lq", samples=8, iterations=2, test_episodes=2, seed=3),
                      max_seconds=WAIT)
    assert job.state == "succeeded", job
    assert sorted(workers_by_name(client)) == sorted(NAMES)
    for process in cluster.processes[1:]:
        assert process.running(), process.log_text()
        assert "ran past its rollout budget by more than 1.0 s; killed" in process.log_text()


def test_a_slow_rollout_fails_cooperatively_with_the_same_message(cluster: Cluster) -> None:
    start_python_workers(cluster)
    client = cluster.client()
    job, _ = run_failing(client, env="slow", env_params={"seconds": 0.2}, samples=2,
                         iterations=1, horizon=5, test_episodes=2, rollout_budget_ms=300)
    assert job.state == "failed", job
    assert "ran past its rollout budget of 300 ms" in job.error, job.error
    assert budget_error("slow").search(job.error), job.error
    assert all(not w.quarantined for w in client.workers())
    for process in cluster.processes[1:]:
        assert "killed" not in process.log_text()  # the step returned: no process killed
