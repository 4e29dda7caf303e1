"""Probe set "p1" of common/environment_fingerprint.cc, for Python environments.

The fingerprint of an environment is FNV-1a 64 over the results of 18 fixed
rollouts through rpgpe's own rollout code (policy included): for p = 0 (the
environment's default linear policy) and p = 1 (an MLP with one hidden layer
of 4 tanh units on the default features, linear output), at the default
parameters, horizon min(default horizon, 50), default discount, seed
FINGERPRINT_SEED, and k = 0..8: theta_j = 0.5 z_j with z drawn from
(FINGERPRINT_SEED, p, k, kParameterNoise), the rollout drawing from
(FINGERPRINT_SEED, p, k, kRollout) for k < 8 and kTestRollout for k = 8. The
hash takes, per rollout in order, the 8 little-endian bytes of the return's
bits and the 4 of its step count; the text is "p1:%016x". A Python port that
computes what the C++ environment computes gets the C++ fingerprint.

A function environment (theta -> return) has no policy: both rows of probes
evaluate the d-dimensional thetas of their streams directly (its fingerprint
is only ever compared with other workers' of the same function).
"""

from __future__ import annotations

import numpy as np

from rpgpe._environment import Environment, Rollout
from rpgpe._policy import PolicySpec
from rpgpe import _core
from rpgpe._random import StreamId

__all__ = ["FINGERPRINT_SEED", "SAMPLES_PER_POLICY", "probe_results", "fingerprint_of",
           "environment_fingerprint"]

FINGERPRINT_SEED = 0x7270677065  # "rpgpe"
SAMPLES_PER_POLICY = 9



def probe_results(env: Environment) -> list[tuple[float, int]]:
    """The 2 x 9 probe (return, steps), policy 0 first."""
    results: list[tuple[float, int]] = []
    for p in range(2):
        spec = PolicySpec()
        if p == 1 and not env.is_function:
            spec = PolicySpec(kind="mlp", hidden=[4])
        runner = Rollout(env, {}, spec, min(int(env.horizon), 50), float(env.discount))
        d = runner.num_params
        for k in range(SAMPLES_PER_POLICY):
            noise = _core.RandomStream(FINGERPRINT_SEED, p, k, int(StreamId.PARAMETER_NOISE))
            theta = np.array([0.5 * noise.normal() for _ in range(d)], dtype=np.float64)
            stream = StreamId.ROLLOUT if k + 1 < SAMPLES_PER_POLICY else StreamId.TEST_ROLLOUT
            results.append(runner.run(theta, _core.RandomStream(FINGERPRINT_SEED, p, k, int(stream))))
    return results


def fingerprint_of(results: list[tuple[float, int]]) -> str:
    """FingerprintOf (common/environment_fingerprint.cc) of the probe results."""
    return _core.fingerprint_of([(float(r), int(n)) for r, n in results])


def environment_fingerprint(env: Environment) -> str:
    return fingerprint_of(probe_results(env))
