"""Rollouts per second of the Python SDK's rollout code against the C++ core's.

    build/venv/bin/python bench/python_worker_bench.py [BUILD_DIR]

Python: rpgpe._worker.evaluate_range (what one pool process of `rpgpe.serve`
runs per chunk part: thetas regenerated, policy, environment) on the Python
lq port and on the pendulum example, in this process. C++: `rpgpe local
--threads 1` on the built-in lq with many samples (training overhead is
negligible beside 10^5 rollouts). Both are timed in CPU seconds of one
thread (so a loaded machine changes the ratio little); the ratio is what to
read, not the absolute numbers.
"""

from __future__ import annotations

import os
import resource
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


def main() -> None:
    build_dir = sys.argv[1] if len(sys.argv) > 1 else "build"
    py_lq = python_rate(LQ, PolicySpec(), 10, 5000)
    cpp_lq = cpp_lq_rate(build_dir, 100000, 3)
    print(f"lq (T = 10, linear d = 1): Python {py_lq:,.0f} rollouts/s, C++ {cpp_lq:,.0f} "
          f"rollouts/s per thread: C++/Python = {cpp_lq / py_lq:.0f}")
    rbf = PolicySpec(features="rbf", rbf_width=0.8)
    py_pend = python_rate(PENDULUM, rbf, 200, 300)
    print(f"pendulum (T = 200, rbf d = 46): Python {py_pend:,.0f} rollouts/s "
          f"({py_pend * 200:,.0f} steps/s) per process")
    py_cart = python_rate(CARTPOLE, PolicySpec(), 100, 1000, CARTPOLE_NO_END)
    cpp_cart = cpp_plugin_cartpole_rate(build_dir, 100, 20000, 3)
    print(f"cartpole (T = 100, linear d = 4; the same environment, bit for bit): Python "
          f"{py_cart:,.0f} rollouts/s, C++ plugin {cpp_cart:,.0f} rollouts/s per thread: "
          f"plugin/Python = {cpp_cart / py_cart:.0f}")
    mlp = PolicySpec(kind="mlp", hidden=[64, 64])
    py_mlp = python_rate(PENDULUM, mlp, 200, 50)
    print(f"pendulum (T = 200, mlp 64,64 d = 4545): Python {py_mlp:,.0f} rollouts/s per process")


if __name__ == "__main__":
    main()
