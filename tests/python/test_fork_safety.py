"""Rollout pools forked from a process with live gRPC objects (python/core/fork_guard.h).

Debian's libgrpc 1.51 stops and restarts its event engine's threads around every fork of a
process with live gRPC objects, and they are still exiting as fork() copies the process. With
glibc's malloc that is harmless; under GCC 12's AddressSanitizer a child could start with an
allocator mutex copied held and hang (the sanitized suite hung in test_notebook.py that way).
In sanitized builds rpgpe._core installs a fork handler that waits for those threads to be
gone; these tests check that it is installed exactly there and that pools forked beside a live
Client keep working through many forks.
"""

from __future__ import annotations

import os
import signal
import threading

from conftest import SLOWDOWN, Cluster, wait_for
from rpgpe import _core
from rpgpe._pool import RolloutPool

# Rounds of the stress test: each forks a zygote and, from it, 2 rollout processes and 2
# replacements (8 forks beside live gRPC threads, 400 in all). Without the guard, a sanitized
# run hung a round in about 50 of these (measured: round 53 of a 200-round run with 3-process
# pools), so 100 rounds would have caught it most of the time; with it none hung in 900 rounds.
STRESS_ROUNDS = 100


def _no_setup() -> None:
    pass


def _echo(value: int) -> list[int]:
    return [value] * 64  # a reply that allocates in the rollout process


def test_the_fork_guard_is_installed_in_sanitized_builds_only() -> None:
    sanitized = os.environ.get("RPGPE_SANITIZED") == "1"
    assert _core.sanitizer_fork_guard is sanitized


def test_pools_forked_beside_a_live_client_keep_working(cluster: Cluster) -> None:
    client = cluster.client()
    assert client.list() == []  # the channel is connected and used
    deadline = 30.0 * SLOWDOWN  # a hang detector, not a speed bound: a round takes ~0.1 s
    for round_ in range(STRESS_ROUNDS):
        pool = RolloutPool(2, _no_setup)
        try:
            for phase in ("first processes", "replacements"):
                done = threading.Event()
                answers: list[object] = []

                def record(value: object) -> None:
                    answers.append(value)
                    if len(answers) == 4:
                        done.set()

                for i in range(4):
                    pool.submit(_echo, (i,), record, record)
                assert done.wait(deadline), (
                    f"round {round_}: the {phase} of a pool forked beside a live Client did not "
                    f"answer in {deadline:.0f} s (pids {pool.pids()}, zygote {pool.zygote_pid})")
                assert sorted(a[0] for a in answers) == [0, 1, 2, 3], answers  # type: ignore
                if phase == "first processes":
                    before = pool.replaced
                    for pid in pool.pids():
                        os.kill(pid, signal.SIGKILL)
                    # The pool replaces each dead process (by a fork of the zygote) before
                    # the tasks below run on it.
                    wait_for(lambda: pool.replaced >= before + 2, deadline,
                             f"round {round_}: the pool replacing its 2 killed processes")
        finally:
            pool.close()
    client.close()
