"""The baseline of issue 29: PGPE as a user would write it by hand, without rpgpe's service.

    build/python-venv/bin/python bench/hand_written_pgpe.py --env pendulum [--samples 20] [--iterations 20]
        [--processes 2] [--horizon 200] [--seed 1]

What a researcher writes instead of using rpgpe: numpy, a ``multiprocessing.Pool`` of
``--processes`` processes, the environment built once per process (the pool's initializer),
``Pool.map`` over the batch's parameter vectors in chunks, vectorized features, and the PGPE
update of Sehnke et al. (2010) with the mean return as baseline and a normalized step. It uses
the SDK's Gymnasium-API ports (rpgpe.envs: Pendulum-v1's dynamics, cart-pole) and the policy
the rpgpe job gets by default for them:
  * pendulum: linear in 45 Gaussian RBF features (the 3 x 3 x 5 grid of the descriptor's
    rbf_centers, width 1) plus a bias, d = 46, T = 200;
  * cartpole: linear in the state (identity features, no bias), d = 4, T = 500.
Its episodes are its own (numpy's generator), so its returns are not rpgpe's; what it gives is
the rate a user gets, rollouts per second of wall time over the whole loop (sampling, rollouts,
update), printed as one JSON line.

Fixed on purpose (issue 29): this file is the baseline the Python worker is measured against;
it is committed before any optimization and not changed afterwards.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time

import numpy as np

from rpgpe.envs.cartpole import CartPole  # the SDK's ports, Gymnasium's API
from rpgpe.envs.pendulum import Pendulum

_ENV = None
_CENTRES = None
_KIND = ""
_HORIZON = 0


def _features(obs: np.ndarray) -> np.ndarray:
    if _KIND == "pendulum":
        sq = ((_CENTRES - obs) ** 2).sum(axis=1)
        return np.append(np.exp(-0.5 * sq), 1.0)  # width 1: exp(-|c - s|^2 / 2), then a bias
    return obs


def _init(kind: str, horizon: int) -> None:
    global _ENV, _CENTRES, _KIND, _HORIZON
    _KIND, _HORIZON = kind, horizon
    _ENV = Pendulum() if kind == "pendulum" else CartPole()
    grid = np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0], [-6.0, -3.0, 0.0, 3.0, 6.0],
                       indexing="ij")
    _CENTRES = np.stack([g.ravel() for g in grid], axis=1)  # 45 x 3


def _rollout(job: tuple[np.ndarray, int]) -> float:
    theta, seed = job
    obs, _ = _ENV.reset(seed=seed)
    total = 0.0
    for _ in range(_HORIZON):
        action = np.array([theta @ _features(obs)])
        obs, reward, terminated, truncated, _ = _ENV.step(action)
        total += reward
        if terminated or truncated:
            break
    return total


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=("pendulum", "cartpole"), default="pendulum")
    parser.add_argument("--samples", type=int, default=20)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--horizon", type=int, default=0, help="0: 200 (pendulum), 500 (cartpole)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--alpha", type=float, default=0.2, help="normalized step length")
    args = parser.parse_args()
    horizon = args.horizon or (200 if args.env == "pendulum" else 500)
    d = 46 if args.env == "pendulum" else 4
    rng = np.random.default_rng(args.seed)
    eta, tau = np.zeros(d), np.ones(d)
    ctx = multiprocessing.get_context("fork")
    chunk = max(1, args.samples // (2 * args.processes))
    rollouts = 0
    last_mean = float("nan")
    with ctx.Pool(args.processes, initializer=_init, initargs=(args.env, horizon)) as pool:
        start = time.perf_counter()
        for _ in range(args.iterations):
            z = rng.standard_normal((args.samples, d))
            thetas = eta + tau * z
            seeds = rng.integers(0, 2**31 - 1, size=args.samples)
            returns = np.array(pool.map(_rollout, zip(thetas, seeds.tolist()), chunksize=chunk))
            rollouts += args.samples
            advantage = returns - returns.mean()
            grad_eta = (advantage[:, None] * (thetas - eta)).mean(axis=0) / tau ** 2
            grad_tau = (advantage[:, None] * ((thetas - eta) ** 2 - tau ** 2)).mean(axis=0) / tau ** 3
            direction = np.concatenate([grad_eta, grad_tau])
            norm = np.linalg.norm(direction)
            if norm > 0:
                eta = eta + args.alpha * grad_eta / norm
                tau = np.maximum(tau + args.alpha * grad_tau / norm, 0.01)
            last_mean = float(returns.mean())
        seconds = time.perf_counter() - start
    print(json.dumps({"bench": "hand_written_pgpe", "env": args.env, "samples": args.samples,
                      "iterations": args.iterations, "processes": args.processes,
                      "horizon": horizon, "d": d, "seconds": round(seconds, 4),
                      "rollouts_per_second": round(rollouts / seconds, 2),
                      "last_mean_return": round(last_mean, 4)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
