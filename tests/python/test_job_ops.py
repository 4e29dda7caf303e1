"""Client.delete, Client.resume and Client.fork against the real coordinator and C++ workers.

A fork of a finished P-iteration job for N more iterations is compared with a
job of P + N iterations run from scratch on the same cluster: its records are
exactly that job's records P.. (bit for bit on doubles).
"""

from __future__ import annotations

import re
from typing import Any, Dict

import grpc
import pytest

import rpgpe
from conftest import SLOWDOWN, Cluster, different_fields

LQ: Dict[str, Any] = dict(env="lq", samples=6, seed=5, test_episodes=3, method="r-pgpe-ob")
ID = re.compile(r"j-[0-9a-hjkmnp-tv-z]{5}-[1-9][0-9]*")


def test_resume_and_delete_follow_the_job_states(cluster: Cluster) -> None:
    client = cluster.client()
    # No worker: the job waits for its environment, unfinished.
    job_id = client.submit(iterations=3, wait_for_env=True, **LQ)
    assert ID.fullmatch(job_id), job_id
    with pytest.raises(rpgpe.FailedPreconditionError) as e:
        client.delete(job_id)
    assert "cancel it first" in e.value.message
    with pytest.raises(rpgpe.FailedPreconditionError) as e:
        client.resume(job_id)
    assert "only cancelled jobs can be resumed" in e.value.message
    assert client.cancel(job_id).state == "cancelled"
    resumed = client.resume(job_id)
    assert resumed.id == job_id and not resumed.done, resumed
    assert client.status(job_id).state == "pending"
    client.cancel(job_id)
    client.delete(job_id)
    with pytest.raises(rpgpe.NotFoundError):
        client.status(job_id)
    with pytest.raises(rpgpe.NotFoundError) as e:
        client.delete(job_id)  # twice
    assert e.value.code == grpc.StatusCode.NOT_FOUND
    assert client.list() == []
    # A deleted id is not handed out again.
    assert client.submit(iterations=3, wait_for_env=True, **LQ) != job_id


def test_fork_continues_the_parent_as_one_longer_run(cluster: Cluster) -> None:
    cluster.start_worker(threads=2)
    cluster.wait_for_workers(1)
    client = cluster.client()
    parent = client.submit(iterations=4, **LQ)
    assert client.wait(parent).state == "succeeded"
    with pytest.raises(rpgpe.InvalidArgumentError):
        client.fork(parent, 0)
    with pytest.raises(rpgpe.NotFoundError):
        client.fork("j-zzzzz-99", 2)
    fork = client.fork(parent, 3, name="more")
    assert fork.forked_from == parent and fork.first_iteration == 4
    assert fork.iterations == 7 and fork.name == "more"
    parent_job = client.status(parent)
    assert fork.eta.tolist() == parent_job.eta.tolist()
    assert fork.tau.tolist() == parent_job.tau.tolist()
    assert fork.lambda_ == parent_job.lambda_
    done = client.wait(fork.id)
    assert done.state == "succeeded", done
    forked = client.records(fork.id)
    assert [r.iteration for r in forked] == [4, 5, 6]

    whole = client.submit(iterations=7, **LQ)
    assert client.wait(whole).state == "succeeded"
    reference = client.records(whole)
    assert len(reference) == 7
    assert all(not different_fields(a, b) for a, b in zip(forked, reference[4:]))
    assert client.result(fork.id).test_return == client.result(whole).test_return
    assert client.result(fork.id).eta.tolist() == client.result(whole).eta.tolist()


def test_watch_rides_out_a_graceful_coordinator_restart(make_cluster) -> None:
    # Issue 28: client.watch died with CANCELLED on a SIGTERM restart (gRPC cancels calls
    # arriving while a server shuts down gracefully); it rides out a crash. Both alike now.
    cluster = make_cluster()
    cluster.start_worker(threads=1)
    cluster.wait_for_workers(1)
    client = cluster.client()
    iterations = 3000 // SLOWDOWN  # long enough to be running through both restarts
    job_id = client.submit(env="mountain-car", samples=10, iterations=iterations, seed=9,
                           test_episodes=2)
    seen = []
    restarts = 0
    watch = client.watch(job_id, 0, reconnect_seconds=60)
    for record in watch:
        seen.append(record.iteration)
        if restarts < 2 and record.iteration == 100 * (restarts + 1):
            assert cluster.coordinator.stop() == 0  # SIGTERM: a graceful stop
            cluster.start_coordinator()  # the same port and store
            restarts += 1
    assert restarts == 2
    assert seen == list(range(iterations)), "every iteration once, in order"
    assert client.status(job_id).state == "succeeded"
