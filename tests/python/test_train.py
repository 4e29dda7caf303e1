"""rpgpe.train (issue 29): the C++ trainer in this process, rollouts in a process pool.

* Its history equals `rpgpe local`'s on the C++ lq (the SDK's lq port is that environment
  bit for bit), in both sampling modes and for the linear and MLP policies, with 1 and 2
  rollout processes; and equals, record for record, the same job's through a coordinator and
  Python workers on an environment the C++ tree does not have (the pendulum port).
* A rollout process killed mid-job costs a retry, not a different history.
* Bad input names the field (InvalidArgumentError); an environment that raises fails the
  call as the job fails on a coordinator (FailedPreconditionError); SIGINT stops it with
  KeyboardInterrupt and leaves no rollout process behind.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Dict, List

import numpy as np
import pytest

import rpgpe
from conftest import SLOWDOWN, Cluster, alive, children_of, different_fields, wait_for
from rpgpe.envs.lq import LQ
from rpgpe.envs.pendulum import PENDULUM
from test_cross_language import (LQ_FLAGS, LQ_KWARGS, LQ_NORMALIZED_FLAGS, LQ_NORMALIZED_KWARGS,
                                 LQ_SYMMETRIC_FLAGS, LQ_SYMMETRIC_KWARGS,
                                 json_lines, run_to_end, start_python_worker)

HERE = Path(__file__).parent

# `rpgpe local --output json`'s name of each IterationRecord field.
_LOCAL_NAMES = {"lambda": "lambda_"}


def local_run(cluster: Cluster, flags: List[str]) -> tuple[List[Dict[str, Any]], Dict[str, Any]]:
    out = cluster.run_cli("local", *flags, "--output", "json").stdout
    lines = json_lines(out)
    records = [r for r in lines if r["type"] == "iteration"]
    [result] = [r for r in lines if r["type"] == "result"]
    return records, result


def assert_record_is_local(ours: rpgpe.IterationRecord, local: Dict[str, Any]) -> None:
    for key, value in local.items():
        if key in ("type", "seconds"):
            continue
        mine = getattr(ours, _LOCAL_NAMES.get(key, key))
        if isinstance(value, list):
            assert np.asarray(mine).tolist() == value, (ours.iteration, key)
        else:
            assert mine == value, (ours.iteration, key, mine, value)  # == on doubles: every bit


def assert_same_records(a: rpgpe.IterationRecord, b: rpgpe.IterationRecord) -> None:
    assert not different_fields(a, b), (a.iteration, different_fields(a, b))


def assert_same_results(a: Any, b: Any) -> None:
    assert a is not None and b is not None
    assert (a.test_return, a.iterations) == (b.test_return, b.iterations)
    assert a.eta.tobytes() == b.eta.tobytes() and a.tau.tobytes() == b.tau.tobytes()
    assert (a.best is None) == (b.best is None)
    if a.best is not None:
        assert (a.best.iteration, a.best.test_return) == (b.best.iteration, b.best.test_return)
        assert a.best.eta.tobytes() == b.best.eta.tobytes()
        assert a.best.tau.tobytes() == b.best.tau.tobytes()


@pytest.mark.parametrize("processes", [1, 2])
def test_train_gives_the_local_history(cluster: Cluster, processes: int) -> None:
    for kwargs, flags in ((LQ_KWARGS, LQ_FLAGS), (LQ_SYMMETRIC_KWARGS, LQ_SYMMETRIC_FLAGS),
                          (LQ_NORMALIZED_KWARGS, LQ_NORMALIZED_FLAGS)):
        run = rpgpe.train(LQ, processes=processes, progress=False, **kwargs)
        local, result = local_run(cluster, flags)
        assert len(run.records) == len(local) == kwargs["iterations"]
        for ours, theirs in zip(run.records, local):
            assert_record_is_local(ours, theirs)
        assert run.result is not None
        assert run.result.test_return == result["test_return"]
        assert run.result.eta.tolist() == result["eta"]
        assert run.result.tau.tolist() == result["tau"]
        assert run.result.iterations == result["iterations"]
        # The best test: the first highest of the records' tests and the final one.
        tests = [(r["iteration"], r["test_return"]) for r in local
                 if r["test_return"] is not None] + [(result["iterations"], result["test_return"])]
        best = max(tests, key=lambda t: (t[1], -t[0]))
        assert run.result.best is not None
        assert (run.result.best.iteration, run.result.best.test_return) == best
        assert run.result.best.eta.tolist() == result["best"]["eta"]
        assert run.result.best.tau.tolist() == result["best"]["tau"]
        # The History is the client's: the same arrays from the same records.
        assert run.history.mean_return.tolist() == [r["mean_return"] for r in local]
        assert run.spec["env"]["name"] == "lq" and run.spec["samples"] == kwargs["samples"]


def test_train_equals_the_service_with_python_workers(cluster: Cluster) -> None:
    """Pendulum is not in the C++ tree: both resolve the job against the descriptor (and
    fingerprint) the Python code computes, and every record is the same, bit for bit."""
    job = dict(env="pendulum", samples=12, iterations=6, seed=4, features="rbf",
               rbf_width=0.8, method="r-pgpe-ob", sampling="symmetric", test_episodes=4,
               test_interval=2, step={"kind": "adam", "learning_rate": 0.3})
    start_python_worker(cluster, "rpgpe.envs.pendulum:PENDULUM", "py-a", processes=2)
    cluster.wait_for_workers(1)
    client = cluster.client()
    job_id = run_to_end(client, **job)
    served = client.records(job_id)
    run = rpgpe.train(PENDULUM, processes=2, progress=False, **job)
    assert len(served) == len(run.records) == 6
    for a, b in zip(run.records, served):
        assert_same_records(a, b)
    assert_same_results(client.result(job_id), run.result)
    # The job as the coordinator resolved it, against the descriptor the worker announced.
    assert client.status(job_id).spec == run.spec
    assert run.spec["environment"]["fingerprint"].startswith("p1:")


def test_the_field_preset_resolves_its_inputs_alike_in_process_and_served(
        cluster: Cluster) -> None:
    """preset="field" with nothing but the environment: normalized states, a bias and
    features "auto", which binding turns into the 7 x 7 x 7 grid over +-3 standard deviations
    for Pendulum's 3 dimensions; the served job and rpgpe.train agree on it and on every record."""
    job = dict(env="pendulum", preset="field", samples=10, iterations=4, seed=3,
               test_episodes=4, test_interval=2)
    start_python_worker(cluster, "rpgpe.envs.pendulum:PENDULUM", "py-field", processes=2)
    cluster.wait_for_workers(1)
    client = cluster.client()
    job_id = run_to_end(client, **job)
    run = rpgpe.train(PENDULUM, processes=2, progress=False, **job)
    policy = run.spec["policy"]
    assert run.spec["obs_norm"] == "running"
    assert policy["features"] == "rbf" and policy["bias"] is True
    grid = [-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0]
    assert [c["values"] for c in policy["rbf_centers"]] == [grid] * 3
    assert policy["rbf_widths"] == [1.0] * 3
    assert run.result.eta.size == 7 ** 3 + 1
    assert client.status(job_id).spec == run.spec
    served = client.records(job_id)
    assert len(served) == len(run.records) == 4
    for a, b in zip(run.records, served):
        assert_same_records(a, b)
    assert_same_results(client.result(job_id), run.result)
    # The best test so far: in the status without its vectors, in list(), in the result with.
    best = run.result.best
    assert best is not None and best.eta.size == 7 ** 3 + 1
    status = client.status(job_id).best
    assert status is not None and status.eta.size == 0
    assert (status.iteration, status.test_return) == (best.iteration, best.test_return)
    [summary] = [s for s in client.list() if s.id == job_id]
    assert (summary.best_iteration, summary.best_test_return) == (best.iteration, best.test_return)


KILLER = '''
import os, signal, sys
import numpy as np
import rpgpe
from rpgpe.envs.lq import LQ, Lq

MARK = sys.argv[1]
PARENT = os.getpid()  # the fingerprint's probe rollouts run here, the job's in the pool

class KilledOnce(Lq):
    """The C++ lq, whose rollout process is SIGKILLed once, at its third step ever."""
    def step(self, action):
        self.steps = getattr(self, "steps", 0) + 1
        if self.steps == 3 and os.getpid() != PARENT and not os.path.exists(MARK):
            open(MARK, "w").close()
            os.kill(os.getpid(), signal.SIGKILL)
        return super().step(action)

env = rpgpe.Environment("lq", factory=KilledOnce, horizon=LQ.horizon, discount=LQ.discount,
                        params=LQ.params, version=LQ.version)
kwargs = dict(samples=24, iterations=5, seed=11, test_episodes=6, test_interval=2,
              method="r-pgpe-ob")
killed = rpgpe.train(env, processes=2, progress=False, **kwargs)
assert os.path.exists(MARK), "the rollout process was not killed"
clean = rpgpe.train(LQ, processes=2, progress=False, **kwargs)
for a, b in zip(killed.records, clean.records):
    assert a.mean_return == b.mean_return and a.eta_next.tolist() == b.eta_next.tolist()
assert (killed.result.test_return, killed.result.eta.tolist()) == \
    (clean.result.test_return, clean.result.eta.tolist())
print("same history")
'''


def test_a_killed_rollout_process_costs_a_retry_not_the_history(tmp_path: Path) -> None:
    script = tmp_path / "killer.py"
    script.write_text(KILLER)
    out = subprocess.run([sys.executable, str(script), str(tmp_path / "killed")],
                         capture_output=True, text=True, timeout=120 * SLOWDOWN)
    assert out.returncode == 0, out.stderr
    assert "same history" in out.stdout


def test_bad_input_names_the_field() -> None:
    with pytest.raises(rpgpe.InvalidArgumentError, match="samples"):
        rpgpe.train(LQ, samples=0, iterations=1, progress=False)
    with pytest.raises(rpgpe.InvalidArgumentError, match="policy.hidden"):
        rpgpe.train(LQ, policy="mlp", samples=4, iterations=1, progress=False)
    with pytest.raises(rpgpe.InvalidArgumentError, match="env: the job names 'mountain-car'"):
        rpgpe.train(LQ, env="mountain-car", progress=False)
    with pytest.raises(rpgpe.InvalidArgumentError, match="processes"):
        rpgpe.train(LQ, processes=0, progress=False)
    with pytest.raises(rpgpe.InvalidArgumentError,
                       match="obs_norm: unknown 'batch'; accepted: none, running"):
        rpgpe.train(LQ, obs_norm="batch", progress=False)
    with pytest.raises(TypeError, match="unexpected keyword argument 'sample'"):
        rpgpe.train(LQ, sample=3, progress=False)


def test_an_environment_that_raises_fails_the_call_as_it_fails_the_job() -> None:
    sys.path.insert(0, str(HERE))
    from worker_test_envs import EXPLODING, RAISING

    with pytest.raises(rpgpe.FailedPreconditionError,
                       match="environment 'raising' raised RuntimeError at sample"):
        rpgpe.train(RAISING, env_params={"at": 2.0}, samples=4, iterations=2, test_episodes=1,
                    progress=False, processes=1)
    with pytest.raises(rpgpe.FailedPreconditionError,
                       match="environment 'exploding' produced a non-finite reward at step 3"):
        rpgpe.train(EXPLODING, env_params={"at": 3.0}, samples=4, iterations=2,
                    test_episodes=1, progress=False, processes=2)
    # Normalized, a finite state whose square overflows fails the job (C++'s message,
    # common/observation_norm.h); unnormalized the same environment trains.
    from worker_test_envs import GROWING
    with pytest.raises(rpgpe.FailedPreconditionError) as e:
        rpgpe.train(GROWING, obs_norm="running", samples=4, iterations=2, test_episodes=1,
                    progress=False, processes=1)
    assert e.value.message == ("environment 'growing' produced a state too large to normalize "
                               "at step 2 (its sums of squares overflow; obs_norm running)")
    assert rpgpe.train(GROWING, samples=4, iterations=2, test_episodes=1, progress=False,
                       processes=1).result is not None


INTERRUPTED = '''
import sys
import rpgpe
from rpgpe.envs.pendulum import PENDULUM

print("starting", flush=True)
try:
    rpgpe.train(PENDULUM, features="rbf", samples=20, iterations=100000, processes=2,
                progress=True)
except KeyboardInterrupt as e:
    print(f"interrupted after {len(e.partial.records)} iterations", flush=True)
    sys.exit(3)
'''


def test_sigint_stops_training_and_leaves_no_process(tmp_path: Path) -> None:
    script = tmp_path / "interrupted.py"
    script.write_text(INTERRUPTED)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "starting"
        wait_for(lambda: len(children_of(proc.pid)) >= 1, 30 * SLOWDOWN, "the rollout pool")
        time.sleep(1.0 * SLOWDOWN)  # some iterations
        pool = children_of(proc.pid)
        grandchildren = [g for c in pool for g in children_of(c)]
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30 * SLOWDOWN)
    finally:
        if proc.poll() is None:
            proc.kill()
    if proc.returncode != 3:  # the whole of both streams, which an assertion's repr cuts
        pytest.fail(f"exit {proc.returncode}\nstdout:\n{out}\nstderr:\n{err[-6000:]}")
    assert "interrupted after" in out and "it/s" in err, (out, err)  # tqdm's bar on stderr
    iterations = int(out.split("interrupted after ")[1].split()[0])
    assert iterations >= 1, out
    for pid in pool + grandchildren:
        wait_for(lambda: not alive(pid), 10 * SLOWDOWN, f"process {pid} to end")
