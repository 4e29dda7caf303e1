"""Rollouts per second of the Python SDK's rollout code against the C++ core's, and of the
Python worker through the service against the loop a user would write by hand.

    build/python-venv/bin/python bench/python_worker_bench.py [BUILD_DIR] [--service-only]

--service-only: rpgpe's cost per step and the comparisons with the hand-written loop only.

Python: rpgpe._worker.evaluate_range (what one pool process of `rpgpe.serve`
runs per chunk part: thetas regenerated, policy, environment) on the Python
lq port and on the pendulum example, in this process. C++: `rpgpe local
--threads 1` on the built-in lq with many samples (training overhead is
negligible beside 10^5 rollouts). Both are timed in CPU seconds of one
thread (so a loaded machine changes the ratio little); the ratio is what to
read, not the absolute numbers.

The service and rpgpe.train against the hand-written loop (issue 29): a coordinator and one
`python -m rpgpe.worker --processes 2` on loopback, and rpgpe.train(..., processes=2) in a
fresh process, train Pendulum (a linear policy on the descriptor's 45 RBF features plus a
bias, T = 200) and cart-pole (linear in the state, T = 500), N = 20, 20 iterations, PGPE from
eta0 = 0 and tau0 = 1 with the normalized step 0.2 (the hand loop's algorithm), alternating
five times with bench/hand_written_pgpe.py on the same environment port, policy, N, T and
processes; rollouts per second of wall time (the service: submit to the final state; train:
the whole call, its start included; both with their test episode; the hand loop: its loop),
and the median of the five ratios.

rpgpe's own cost per environment step: the rollout loop on a no-op environment (the policy's
step in C++, the call of env.step, the checks) minus the no-op step called alone.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from rpgpe._policy import PolicySpec
from rpgpe._random import Sampling
from rpgpe._worker import _Problem, evaluate_range
from rpgpe.envs.cartpole import CARTPOLE
from rpgpe.envs.lq import LQ
from rpgpe.envs.pendulum import PENDULUM


def python_rate(env, spec: PolicySpec, horizon: int, n: int, params=()) -> float:
    problem = _Problem(env=env.name, params=tuple(params), policy=spec, horizon=horizon,
                       discount=0.99, seed=1)
    from rpgpe._environment import Rollout
    d = Rollout(env, dict(params), spec, horizon, 0.99).num_params
    start = time.process_time()
    results, failure = evaluate_range({env.name: env}, problem, np.zeros(d), np.full(d, 0.5),
                                      Sampling.IID, False, 0, 0, n)
    assert failure is None, failure
    return n / (time.process_time() - start)


def cpp_lq_rate(build_dir: str, samples: int, iterations: int) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([os.path.join(build_dir, "bin", "rpgpe"), "local", "--env", "lq", "--samples",
                    str(samples), "--iterations", str(iterations), "--threads", "1",
                    "--test-episodes", "1"], check=True, stdout=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return (samples * iterations + 1) / cpu


# Cart-pole with the termination thresholds out of reach, so that every rollout is exactly
# the horizon long in both implementations (their thetas differ; their step counts do not).
CARTPOLE_NO_END = (("theta_threshold", 3.141592653589793), ("x_threshold", 1e9))


def cpp_plugin_cartpole_rate(build_dir: str, horizon: int, samples: int, iterations: int) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    argv = [os.path.join(build_dir, "bin", "rpgpe"), "local", "--plugin",
            os.path.join(build_dir, "plugins", "cartpole.so"), "--env", "cartpole",
            "--horizon", str(horizon), "--samples", str(samples), "--iterations",
            str(iterations), "--threads", "1", "--test-episodes", "1"]
    for name, value in CARTPOLE_NO_END:
        argv += ["--env-param", f"{name}={value!r}"]
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return (samples * iterations + 1) / cpu


HERE = os.path.dirname(os.path.abspath(__file__))


def hand_loop_rate(env: str, samples: int, iterations: int, processes: int) -> float:
    out = subprocess.run([sys.executable, os.path.join(HERE, "hand_written_pgpe.py"), "--env", env,
                          "--samples", str(samples), "--iterations", str(iterations),
                          "--processes", str(processes)],
                         check=True, capture_output=True, text=True).stdout
    return float(json.loads(out.strip().splitlines()[-1])["rollouts_per_second"])


class Service:
    """A coordinator and one Python worker serving `env_spec`, on loopback ports."""

    def __init__(self, build_dir: str, env_spec: str, processes: int) -> None:
        import tempfile

        import rpgpe

        self.dir = tempfile.mkdtemp(prefix="rpgpe-pybench-")
        port_file = os.path.join(self.dir, "port")
        self.coordinator = subprocess.Popen(
            [os.path.join(build_dir, "bin", "rpgpe-coordinator"), "--listen", "127.0.0.1:0",
             "--port-file", port_file, "--db", os.path.join(self.dir, "jobs.db")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while not os.path.exists(port_file):
            time.sleep(0.02)
        self.address = f"127.0.0.1:{int(open(port_file).read())}"
        self.worker = subprocess.Popen(
            [sys.executable, "-m", "rpgpe.worker", "--coordinator", self.address, "--processes",
             str(processes), "--env", env_spec], stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        self.client = rpgpe.Client(self.address)
        while len(self.client.workers()) < 1:
            time.sleep(0.05)

    def rate(self, **job) -> float:
        start = time.perf_counter()
        final = self.client.wait(self.client.submit(**job))
        seconds = time.perf_counter() - start
        assert final.state == "succeeded", final
        return (job["samples"] * job["iterations"] + job["test_episodes"]) / seconds

    def close(self) -> None:
        self.client.close()
        for p in (self.worker, self.coordinator):
            p.terminate()
            p.wait(timeout=30)


# The job each comparison trains: the hand loop's algorithm as rpgpe spells it (PGPE, eta0 = 0,
# tau0 = 1, the normalized step of length 0.2), so that episodes are as long in both (cart-pole's
# end when the pole falls); on the descriptor's default features (pendulum: the 45 RBF
# features plus bias, d = 46; cart-pole: the state, d = 4).
HAND_LOOP_JOB = dict(method="pgpe", eta_init="zero", initial_tau=1.0,
                     step={"kind": "normalized", "alpha": 0.2}, test_episodes=1)
COMPARISONS = (("pendulum", "rpgpe.envs.pendulum:PENDULUM", dict(features="rbf"), 200),
               ("cartpole", "rpgpe.envs.cartpole:CARTPOLE", dict(horizon=500), 500))


def train_rates(env_spec: str, samples: int, iterations: int, processes: int,
                **job) -> tuple[float, float]:
    """Rollouts per second of wall time of one rpgpe.train call in a fresh process: (the
    whole call: the fingerprint's probes, the pool's start and end, the test episode; its
    iterations only, the hand loop's scope: the first iteration's start, as the first record's
    own seconds before it arrived, to the last record)."""
    module, attr = env_spec.split(":")
    code = (f"import json, time, rpgpe, {module} as m\n"
            f"seen = []\n"
            f"start = time.perf_counter()\n"
            f"rpgpe.train(m.{attr}, samples={samples}, iterations={iterations}, "
            f"processes={processes}, progress=False, "
            f"on_record=lambda r: seen.append((time.perf_counter(), r.seconds)), "
            f"**json.loads({json.dumps(json.dumps(job))}))\n"
            f"end = time.perf_counter()\n"
            f"print(end - start, seen[-1][0] - seen[0][0] + seen[0][1])\n")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True).stdout
    whole, loop = map(float, out.strip().splitlines()[-1].split())
    return (samples * iterations + job.get("test_episodes", 0)) / whole, samples * iterations / loop


def against_hand_loop(build_dir: str, runs: int = 5) -> None:
    """The service and rpgpe.train against bench/hand_written_pgpe.py, alternating `runs`
    times in this script; the median ratio of each."""
    samples, iterations, processes = 20, 20, 2
    for env, env_spec, extra, horizon in COMPARISONS:
        job = dict(HAND_LOOP_JOB, **extra)
        service = Service(build_dir, env_spec, processes)
        try:
            served, trained, looped = [], [], []
            for run in range(runs):
                hand = hand_loop_rate(env, samples, iterations, processes)
                ours = service.rate(env=env, samples=samples, iterations=iterations,
                                    seed=run + 1, **job)
                whole, loop = train_rates(env_spec, samples, iterations, processes,
                                          seed=run + 1, **job)
                served.append(ours / hand)
                trained.append(whole / hand)
                looped.append(loop / hand)
                print(f"  {env} run {run + 1}: service {ours:,.1f} rollouts/s, rpgpe.train "
                      f"{whole:,.1f} (its iterations {loop:,.1f}), hand-written loop "
                      f"{hand:,.1f}: {ours / hand:.2f}x, {whole / hand:.2f}x "
                      f"({loop / hand:.2f}x)")
        finally:
            service.close()
        print(f"{env} (T = {horizon}, N = {samples}, {processes} processes): through the service "
              f"median {statistics.median(served):.2f}x, rpgpe.train median "
              f"{statistics.median(trained):.2f}x (the whole call; its iterations "
              f"{statistics.median(looped):.2f}x) the hand-written loop "
              f"(bench/hand_written_pgpe.py)")


class NoOp:
    """A Gymnasium-API environment that does nothing (pendulum's shapes: 3 observations, 1
    action), for rpgpe's own cost per step."""

    def __init__(self) -> None:
        from rpgpe._environment import Box

        self.observation_space = Box(-1.0, 1.0, shape=(3,))
        self.action_space = Box(-2.0, 2.0, shape=(1,))
        self._obs = np.zeros(3)

    def reset(self, *, seed=None, options=None):
        return self._obs, {}

    def step(self, action):
        return self._obs, 0.0, False, False, {}


def per_step_overhead(runs: int = 5) -> None:
    """rpgpe's cost per environment step: evaluate_range's time per step on NoOp (policy,
    loop, checks, the call of step) minus the time of NoOp.step called alone as often, in
    this process; the median of `runs` of 200 rollouts of T = 200 each."""
    from rpgpe._environment import Environment

    env = Environment("noop", factory=NoOp, horizon=200, discount=1.0,
                      rbf_centers=[[-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0],
                                   [-6.0, -3.0, 0.0, 3.0, 6.0]], features="rbf", bias=True)
    for label, spec in (("rbf d = 46", PolicySpec()), ("linear on the state d = 3",
                                                      PolicySpec(features="identity",
                                                                 bias=False))):
        rollouts, horizon = 200, 200
        costs = []
        for _ in range(runs):
            start = time.perf_counter()
            python_rate(env, spec, horizon, rollouts)
            loop = (time.perf_counter() - start) / (rollouts * horizon)
            noop, action = NoOp(), np.zeros(1)
            start = time.perf_counter()
            for _ in range(rollouts * horizon):
                noop.step(action)
            alone = (time.perf_counter() - start) / (rollouts * horizon)
            costs.append((loop - alone) * 1e6)
        print(f"rpgpe's own cost per step ({label}, a no-op environment): median "
              f"{statistics.median(costs):.2f} us (runs: "
              f"{', '.join(f'{c:.2f}' for c in costs)})")


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    build_dir = args[0] if args else "build"
    per_step_overhead()
    against_hand_loop(build_dir)
    if "--service-only" in sys.argv:
        return
    py_lq = python_rate(LQ, PolicySpec(), 10, 5000)
    cpp_lq = cpp_lq_rate(build_dir, 100000, 3)
    print(f"lq (T = 10, linear d = 1): Python {py_lq:,.0f} rollouts/s, C++ {cpp_lq:,.0f} "
          f"rollouts/s per thread: C++/Python = {cpp_lq / py_lq:.1f}")
    rbf = PolicySpec(features="rbf", rbf_width=0.8)
    py_pend = python_rate(PENDULUM, rbf, 200, 300)
    print(f"pendulum (T = 200, rbf d = 46): Python {py_pend:,.0f} rollouts/s "
          f"({py_pend * 200:,.0f} steps/s) per process")
    py_cart = python_rate(CARTPOLE, PolicySpec(), 100, 1000, CARTPOLE_NO_END)
    cpp_cart = cpp_plugin_cartpole_rate(build_dir, 100, 20000, 3)
    print(f"cartpole (T = 100, linear d = 4; the same environment, bit for bit): Python "
          f"{py_cart:,.0f} rollouts/s, C++ plugin {cpp_cart:,.0f} rollouts/s per thread: "
          f"plugin/Python = {cpp_cart / py_cart:.1f}")
    mlp = PolicySpec(kind="mlp", hidden=[64, 64])
    py_mlp = python_rate(PENDULUM, mlp, 200, 50)
    print(f"pendulum (T = 200, mlp 64,64 d = 4545): Python {py_mlp:,.0f} rollouts/s per process")


if __name__ == "__main__":
    main()
