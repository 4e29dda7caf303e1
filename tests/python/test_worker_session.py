"""The Python worker's session protocol, against a scripted WorkerHub in the test.

`python -m rpgpe.worker` dials a gRPC server on 127.0.0.1 that this test runs
(FakeHub): the test reads what the worker sends and answers as the coordinator
would (server/worker_hub.cc), so each rule of worker/worker_session.cc is
checked on its own: Hello with descriptors and fingerprints, heartbeats after
the Welcome, results that echo the binding and equal the SDK's own rollouts,
the C++ worker's error codes and messages, cancellations that are not
answered, and dialling again after the stream ends.
"""

from __future__ import annotations

import http.client
import os
import queue
import re
import sys
import threading
from concurrent import futures
from pathlib import Path
from typing import Any, Iterator, List, Optional, Sequence

import grpc
import numpy as np
import pytest

from conftest import SLOWDOWN, Process, alive, children_of, rollout_processes
from rpgpe._fingerprint import environment_fingerprint
from rpgpe._policy import PolicySpec
from rpgpe._random import Sampling
from rpgpe._proto.rpgpe.v1 import rpgpe_pb2 as pb
from rpgpe._proto.rpgpe.v1 import rpgpe_pb2_grpc as pb_grpc
from rpgpe._worker import _Problem, evaluate_range
from rpgpe.envs.lq import LQ

HERE = Path(__file__).resolve().parent
WAIT = 30.0 * SLOWDOWN


class Session:
    def __init__(self, requests: Iterator[Any], context: grpc.ServicerContext) -> None:
        self.inbox: "queue.Queue[Optional[Any]]" = queue.Queue()
        self.outbox: "queue.Queue[Optional[Any]]" = queue.Queue()
        self.context = context
        self.metadata = dict(context.invocation_metadata())
        threading.Thread(target=self._read, args=(requests,), daemon=True).start()

    def _read(self, requests: Iterator[Any]) -> None:
        try:
            for message in requests:
                self.inbox.put(message)
        except Exception:
            pass
        self.inbox.put(None)

    def next(self, kind: str, skip_heartbeats: bool = True) -> Any:
        """The next message of `kind` ("hello", "heartbeat", "result")."""
        while True:
            message = self.inbox.get(timeout=WAIT)
            assert message is not None, f"the stream ended while waiting for {kind}"
            body = message.WhichOneof("body")
            if body == "heartbeat" and skip_heartbeats and kind != "heartbeat":
                continue
            assert body == kind, message
            return getattr(message, body)

    def send(self, **body: Any) -> None:
        self.outbox.put(pb.CoordinatorMessage(**body))

    def end(self) -> None:
        self.outbox.put(None)


class FakeHub(pb_grpc.WorkerHubServicer):
    def __init__(self) -> None:
        self.sessions: "queue.Queue[Session]" = queue.Queue()
        self.opened: List[Session] = []  # every session, to end them at teardown

    def Session(self, request_iterator: Iterator[Any], context: grpc.ServicerContext):
        session = Session(request_iterator, context)
        self.opened.append(session)
        self.sessions.put(session)
        while True:
            message = session.outbox.get()
            if message is None:
                return
            yield message


@pytest.fixture
def hub(tmp_path: Path) -> Iterator[tuple[FakeHub, str, list]]:
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=8))
    fake = FakeHub()
    pb_grpc.add_WorkerHubServicer_to_server(fake, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    processes: list = []
    yield fake, f"127.0.0.1:{port}", processes
    for p in processes:
        p.stop()
    # A handler still waiting on its outbox would keep a server thread alive, and the
    # interpreter joins those threads at exit (a hang after the last test).
    for session in fake.opened:
        session.end()
    server.stop(0).wait()


def start_worker(address: str, processes: list, tmp_path: Path, *envs: str,
                 extra: Sequence[str] = ()) -> Process:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE)] + env.get("PYTHONPATH", "").split(os.pathsep))
    argv = [sys.executable, "-m", "rpgpe.worker", "--coordinator", address, "--processes", "2",
            "--name", "session-test"]
    for e in envs:
        argv += ["--env", e]
    argv += list(extra)
    p = Process(argv, tmp_path / "worker.log", env)
    processes.append(p)
    return p


def lq_chunk(chunk_id: int, begin: int, end: int, **overrides: Any) -> Any:
    request = pb.ChunkRequest(
        chunk_id=chunk_id,
        binding=pb.ChunkBinding(job_id="job-1", iteration=3, begin=begin, end=end,
                                kind=pb.SAMPLE_KIND_TRAIN),
        problem=pb.RolloutProblem(env=pb.EnvSpec(name="lq"), horizon=10, discount=0.99, seed=11),
        eta=[0.25], tau=[0.7], sampling="iid")
    for k, v in overrides.items():
        setattr(request, k, v) if not isinstance(v, list) else getattr(request, k).extend(v)
    return request


def test_session_protocol(hub, tmp_path: Path) -> None:
    fake, address, processes = hub
    worker = start_worker(address, processes, tmp_path, "rpgpe.envs.lq:LQ",
                          "worker_test_envs:EXPLODING", "worker_test_envs:SLOW",
                          "worker_test_envs:SPHERE")
    session = fake.sessions.get(timeout=WAIT)
    hello = session.next("hello")
    assert hello.name == "session-test" and hello.threads == 2
    assert hello.version.endswith("(python)")
    names = [e.name for e in hello.environments]
    assert names == ["exploding", "lq", "slow", "sphere"]
    lq = hello.environments[1]
    assert (lq.version, lq.state_dim, lq.action_dim, lq.default_horizon) == ("1", 1, 1, 10)
    assert lq.default_discount == 0.99 and lq.default_features == "identity"
    assert [(p.name, p.default_value, p.min) for p in lq.params] == [
        ("initial_std", 1.0, 0.0), ("noise", 0.3, 0.0)]
    assert lq.fingerprint == environment_fingerprint(LQ)
    assert "authorization" not in session.metadata

    session.send(welcome=pb.SessionWelcome(worker_id="w-1", heartbeat_interval_ms=50,
                                           heartbeat_timeout_ms=5000))
    session.next("heartbeat", skip_heartbeats=False)
    session.send(heartbeat_ack=pb.HeartbeatAck())

    # A chunk: the results echo the binding and are the SDK's own rollouts of lq.
    session.send(chunk=lq_chunk(7, 4, 13))
    result = session.next("result")
    assert result.chunk_id == 7 and result.error_code == 0
    assert result.binding == lq_chunk(7, 4, 13).binding
    problem = _Problem("lq", (), PolicySpec(), 10, 0.99, 11)
    expected, failure = evaluate_range({"lq": LQ}, problem, np.array([0.25]), np.array([0.7]),
                                       Sampling.IID, False, 3, 4, 13)
    assert failure is None
    assert [(r.ret, r.steps, None) for r in result.results] == expected

    # Bad requests: INVALID_ARGUMENT naming the field, as worker/chunk_evaluator.cc.
    bad = lq_chunk(8, 0, 4)
    del bad.eta[:]
    bad.eta.extend([0.1, 0.2])
    bad.tau.append(0.5)
    session.send(chunk=bad)
    result = session.next("result")
    assert (result.chunk_id, result.error_code) == (8, 3)
    assert result.error_message == "eta: must have d = 1 entries (the policy's parameters), got 2"
    session.send(chunk=lq_chunk(9, 0, 4, sampling="sobol"))
    result = session.next("result")
    assert result.error_code == 3
    assert result.error_message == "sampling: unknown 'sobol'; accepted: iid, symmetric"
    unknown = lq_chunk(10, 0, 2)
    unknown.problem.env.params["speed"] = 2.0
    session.send(chunk=unknown)
    result = session.next("result")
    assert result.error_code == 3
    assert result.error_message == ("env.params: unknown parameter 'speed' for lq; accepted: "
                                    "initial_std, noise")

    # Normalized chunks (docs/observation-normalization.md): a bad normalizer is refused as
    # proto/convert_workers.cc and RolloutRunner refuse it; a good one gives each training
    # sample its counted states, one state of state_dim (1) per step.
    normalized = lq_chunk(13, 0, 2)
    normalized.problem.obs_norm = "running"
    normalized.obs_mean.extend([0.5])
    normalized.obs_std.extend([0.0])
    session.send(chunk=normalized)
    result = session.next("result")
    assert (result.error_code, result.error_message) == (3, "obs_std[0]: must be finite and > 0, "
                                                            "got 0")
    normalized.obs_std[0] = 2.0
    normalized.obs_mean.append(0.0)
    normalized.obs_std.append(1.0)
    session.send(chunk=normalized)
    result = session.next("result")
    assert (result.error_code, result.error_message) == (
        3, "obs_norm: the normalizer has 2 dimensions, the environment's state 1")
    del normalized.obs_mean[1:], normalized.obs_std[1:]
    normalized.problem.obs_norm = "batch"
    session.send(chunk=normalized)
    result = session.next("result")
    assert (result.error_code, result.error_message) == (
        3, "obs_norm: unknown 'batch'; accepted: none, running")
    normalized.problem.obs_norm = "running"
    session.send(chunk=normalized)
    result = session.next("result")
    assert result.error_code == 0, result.error_message
    assert [r.obs.count for r in result.results] == [r.steps for r in result.results]
    assert all(len(r.obs.sum) == len(r.obs.sum_squares) == 1 for r in result.results)
    plain = lq_chunk(14, 0, 2)
    session.send(chunk=plain)
    unnormalized = session.next("result")
    assert [r.ret for r in unnormalized.results] != [r.ret for r in result.results]
    assert not any(r.HasField("obs") for r in unnormalized.results)

    # A non-finite reward: FAILED_PRECONDITION naming the environment and the step.
    explode = lq_chunk(11, 0, 6)
    explode.problem.env.name = "exploding"
    explode.problem.env.params["at"] = 4.0
    del explode.eta[:], explode.tau[:]
    explode.eta.extend([0.0, 0.0])
    explode.tau.extend([1.0, 1.0])
    session.send(chunk=explode)
    result = session.next("result")
    assert (result.chunk_id, result.error_code) == (11, 9)
    assert result.error_message == ("environment 'exploding' produced a non-finite reward at "
                                    "step 4 (theta may be too large)")
    assert result.binding.job_id == "job-1" and len(result.results) == 0

    # A function environment: the return is the function of theta.
    sphere = lq_chunk(12, 0, 3)
    sphere.problem.env.name = "sphere"
    del sphere.eta[:], sphere.tau[:]
    sphere.eta.extend([1.0, 2.0, 3.0])
    sphere.tau.extend([1e-300, 1e-300, 1e-300])
    session.send(chunk=sphere)
    result = session.next("result")
    assert result.error_code == 0
    assert [(r.ret, r.steps) for r in result.results] == [(-14.0, 1)] * 3

    # A cancelled chunk is not answered; the next one is.
    slow = lq_chunk(13, 0, 40)
    slow.problem.env.name = "slow"
    slow.problem.horizon = 50
    slow.problem.env.params["seconds"] = 0.01
    session.send(chunk=slow)
    session.send(cancel=pb.ChunkCancel(chunk_id=13))
    session.send(chunk=lq_chunk(14, 0, 2))
    result = session.next("result")
    assert result.chunk_id == 14

    # The stream ends: the worker dials again, as a new worker, with a new hello.
    session.end()
    second = fake.sessions.get(timeout=WAIT)
    assert second.next("hello").name == "session-test"
    # Chunk 13 was never answered on the first session.
    leftovers = []
    while True:
        message = session.inbox.get(timeout=WAIT)
        if message is None:
            break
        leftovers.append(message.WhichOneof("body"))
    assert "result" not in leftovers
    assert worker.running()
    second.end()


def test_token_travels_as_bearer_metadata(hub, tmp_path: Path) -> None:
    fake, address, processes = hub
    token_file = tmp_path / "token"
    token_file.write_text("s3cret-token\n")
    start_worker(address, processes, tmp_path, "rpgpe.envs.lq:LQ",
                 extra=["--auth-token-file", str(token_file)])
    session = fake.sessions.get(timeout=WAIT)
    session.next("hello")
    assert session.metadata["authorization"] == "Bearer s3cret-token"
    session.end()


def test_bad_flags_exit_2_with_a_message(tmp_path: Path) -> None:
    import subprocess

    for argv, message in [
        (["--env", "rpgpe.envs.lq"], "--env: need MODULE:ATTR or NAME=MODULE:ATTR"),
        (["--env", "rpgpe.envs.lq:LQ", "--processes", "0"], "processes: must be in [1, 4096]"),
        (["--env", "rpgpe.envs.lq:LQ", "--coordinator", "nowhere"],
         "address: must be HOST:PORT with a port in [1, 65535], got 'nowhere'"),
    ]:
        out = subprocess.run([sys.executable, "-m", "rpgpe.worker", *argv], capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 2, out
        assert message in out.stderr, out.stderr


def test_sigterm_stops_the_worker_cleanly(hub, tmp_path: Path) -> None:
    fake, address, processes = hub
    worker = start_worker(address, processes, tmp_path, "rpgpe.envs.lq:LQ")
    session = fake.sessions.get(timeout=WAIT)
    session.next("hello")
    session.send(welcome=pb.SessionWelcome(worker_id="w-1", heartbeat_interval_ms=50,
                                           heartbeat_timeout_ms=5000))
    assert len(children_of(worker.pid)) == 1  # the zygote
    assert len(rollout_processes(worker.pid)) == 2  # --processes 2
    assert worker.stop() == 0
    assert _family(address) == []


def _wait_for_new_processes(worker: Any, old: set, count: int = 2) -> set:
    import time

    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        now = set(rollout_processes(worker.pid))
        if len(now) == count and not now & old:
            return now
        time.sleep(0.05)
    raise AssertionError(f"rollout processes {old} not replaced: {now}\n{worker.log_text()}")


def test_a_dead_rollout_process_is_replaced_and_the_worker_serves_on(hub, tmp_path: Path) -> None:
    # Issue 28: killing one rollout process stopped the whole worker.
    import signal
    import time

    fake, address, processes = hub
    worker = start_worker(address, processes, tmp_path, "rpgpe.envs.lq:LQ",
                          "worker_test_envs:SLOW")
    session = fake.sessions.get(timeout=WAIT)
    session.next("hello")
    session.send(welcome=pb.SessionWelcome(worker_id="w-1", heartbeat_interval_ms=50,
                                           heartbeat_timeout_ms=5000))
    problem = _Problem("lq", (), PolicySpec(), 10, 0.99, 11)
    expected, _ = evaluate_range({"lq": LQ}, problem, np.array([0.25]), np.array([0.7]),
                                 Sampling.IID, False, 3, 0, 4)

    # An idle one killed: replaced, and the next chunk is answered as ever.
    first = set(rollout_processes(worker.pid))
    assert len(first) == 2
    victim = min(first)
    os.kill(victim, signal.SIGKILL)
    second = _wait_for_new_processes(worker, {victim})
    session.send(chunk=lq_chunk(41, 0, 4))
    result = session.next("result")
    assert (result.chunk_id, result.error_code) == (41, 0), result.error_message
    assert [(r.ret, r.steps, None) for r in result.results] == expected

    # Killed inside a sample: that chunk fails with INTERNAL (the coordinator sends it to
    # another worker), naming the process and the signal; the worker serves on.
    slow = lq_chunk(42, 0, 1)
    slow.problem.env.name = "slow"
    slow.problem.env.params["seconds"] = 1.0
    slow.problem.horizon = 5
    session.send(chunk=slow)
    time.sleep(0.5)
    for pid in second:
        os.kill(pid, signal.SIGKILL)
    result = session.next("result")
    assert (result.chunk_id, result.error_code) == (42, 13)
    assert re.fullmatch(r"samples \[0, 1\): rollout process \d+ died \(killed by signal 9 "
                        r"\(SIGKILL\)\); the worker goes on with a new process",
                        result.error_message), result.error_message
    _wait_for_new_processes(worker, second)
    session.send(chunk=lq_chunk(43, 0, 4))
    result = session.next("result")
    assert (result.chunk_id, result.error_code) == (43, 0), result.error_message
    assert [(r.ret, r.steps, None) for r in result.results] == expected
    assert worker.running(), worker.log_text()
    assert f"rollout process {victim} died (killed by signal 9 (SIGKILL)); its chunk fails and " \
           "a new process takes its place" in worker.log_text()
    session.end()
    assert worker.stop() == 0, worker.log_text()
    assert _family(address) == []


def budget_chunk(chunk_id: int, begin: int, end: int, env: str, **params: float) -> Any:
    request = lq_chunk(chunk_id, begin, end)
    request.problem.env.name = env
    for k, v in params.items():
        request.problem.env.params[k] = v
    request.problem.horizon = 5
    request.problem.rollout_budget_ms = 300
    return request


def test_a_rollout_past_its_budget_is_answered_and_its_process_replaced(hub,
                                                                        tmp_path: Path) -> None:
    import time

    fake, address, processes = hub
    worker = start_worker(address, processes, tmp_path, "rpgpe.envs.lq:LQ",
                          "worker_test_envs:HANGING", "worker_test_envs:SLOW")
    session = fake.sessions.get(timeout=WAIT)
    session.next("hello")
    session.send(welcome=pb.SessionWelcome(worker_id="w-1", heartbeat_interval_ms=50,
                                           heartbeat_timeout_ms=5000))
    first = set(rollout_processes(worker.pid))
    assert len(first) == 2

    # A step that never returns: both rollout processes hang (samples 0 and 1), are killed
    # 1 s past the budget, and the chunk is answered with the lowest sample's budget error.
    hang = budget_chunk(21, 0, 3, "hanging", hang=1.0)
    hang.binding.kind = pb.SAMPLE_KIND_TEST
    started = time.monotonic()
    session.send(chunk=hang)
    result = session.next("result")
    took = time.monotonic() - started
    assert (result.chunk_id, result.error_code) == (21, 8)
    assert result.error_message == ("environment 'hanging': sample 0 (test, iteration 3) ran "
                                    "past its rollout budget of 300 ms (rollout_budget_ms)")
    assert result.binding == hang.binding and len(result.results) == 0
    assert 1.3 <= took < 10 * SLOWDOWN, took

    # A step that returns late: the check after step 2 (0.4 s) stops it, no process killed.
    session.send(chunk=budget_chunk(22, 5, 7, "slow", seconds=0.2))
    result = session.next("result")
    assert (result.chunk_id, result.error_code) == (22, 8)
    assert result.error_message == ("environment 'slow': sample 5 (train, iteration 3) ran "
                                    "past its rollout budget of 300 ms (rollout_budget_ms)")

    # The worker serves on, on the processes its pool forked in place of the killed ones.
    ok = lq_chunk(23, 0, 4)
    ok.problem.rollout_budget_ms = 10_000
    session.send(chunk=ok)
    result = session.next("result")
    assert (result.chunk_id, result.error_code) == (23, 0)
    problem = _Problem("lq", (), PolicySpec(), 10, 0.99, 11)
    expected, _ = evaluate_range({"lq": LQ}, problem, np.array([0.25]), np.array([0.7]),
                                 Sampling.IID, False, 3, 0, 4)
    assert [(r.ret, r.steps, None) for r in result.results] == expected
    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        now = set(rollout_processes(worker.pid))
        if len(now) == 2 and not now & first:
            break
        time.sleep(0.05)
    assert len(now) == 2 and not now & first, (first, now)
    assert worker.running(), worker.log_text()
    assert worker.log_text().count("ran past its rollout budget by more than 1.0 s; killed") >= 2
    session.end()
    assert worker.stop() == 0, worker.log_text()  # the pool still terminates cleanly
    assert _family(address) == []


def test_a_sigterm_to_the_whole_process_group_ends_the_worker_within_seconds(
        hub, tmp_path: Path) -> None:
    # Issue 28: what timeout(1), systemd and `kill -- -PGID` send, the main process and every
    # rollout process SIGTERMed at once. The children died, the pool forked new ones (which,
    # forked after gRPC started, could hang deaf to SIGTERM) and the main process waited on
    # them forever. (The worker shares the test's process group, so the group signal is
    # sent to each of its processes.)
    import signal
    import time

    fake, address, processes = hub
    worker = start_worker(address, processes, tmp_path, "rpgpe.envs.lq:LQ")
    session = fake.sessions.get(timeout=WAIT)
    session.next("hello")
    session.send(welcome=pb.SessionWelcome(worker_id="w-1", heartbeat_interval_ms=50,
                                           heartbeat_timeout_ms=5000))
    children = children_of(worker.pid) + rollout_processes(worker.pid)
    assert len(children) == 3  # the zygote and --processes 2
    started = time.monotonic()
    for pid in [worker.pid] + children:
        os.kill(pid, signal.SIGTERM)
    worker.popen.wait(timeout=10 * SLOWDOWN)
    # 0 when the main process saw its SIGTERM first, 1 when it saw its zygote gone first.
    assert worker.popen.returncode in (0, 1), worker.log_text()
    assert time.monotonic() - started < 10 * SLOWDOWN
    # Nothing of it is left: not the processes signalled, nor replacements the zygote forked
    # (forked processes keep the worker's command line, with this test's own address).
    deadline = time.monotonic() + 5 * SLOWDOWN
    while _family(address) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _family(address) == [], worker.log_text()


def _family(address: str) -> list:
    """Live processes whose command line names `address` (a worker and its forks)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmdline = f.read().split(b"\0")
        except OSError:
            continue
        if b"rpgpe.worker" in cmdline and address.encode() in cmdline and alive(int(entry)):
            out.append(int(entry))
    return out


@pytest.mark.parametrize("log_format", ["text", "json"])
def test_exception_text_cannot_forge_log_lines(hub, tmp_path: Path, log_format: str) -> None:
    # Issue 28: "boom\nFORGED LINE" went into the worker's log as two lines.
    import json

    fake, address, processes = hub
    worker = start_worker(address, processes, tmp_path, "worker_test_envs:RAISING",
                          extra=["--log-format", log_format])
    session = fake.sessions.get(timeout=WAIT)
    session.next("hello")
    session.send(welcome=pb.SessionWelcome(worker_id="w-1", heartbeat_interval_ms=50,
                                           heartbeat_timeout_ms=5000))
    chunk = lq_chunk(3, 0, 2)
    chunk.problem.CopyFrom(pb.RolloutProblem(
        env=pb.EnvSpec(name="raising", params={"at": 1.0}), horizon=5, discount=1.0, seed=2))
    session.send(chunk=chunk)
    result = session.next("result")
    assert result.error_code != 0 and "boom" in result.error_message
    assert worker.stop() == 0
    lines = [line for line in worker.log_text().splitlines() if line.strip()]
    assert any("boom" in line for line in lines), lines
    assert not any(line.startswith(("FORGED", '{"level"')) for line in lines), lines
    assert not any("\x1b" in line for line in lines), lines
    if log_format == "json":
        for line in lines:
            entry = json.loads(line)  # every line one object
            assert set(entry) == {"time", "level", "daemon", "pid", "message"}, entry
        assert any("FORGED LINE" in json.loads(line)["message"] for line in lines)
    else:
        assert any("boom\\nFORGED LINE \\x1b[31mred" in line for line in lines), lines


def test_metrics_as_the_cpp_worker_serves_them(hub, tmp_path: Path) -> None:
    # Issue 28: the Python worker had no --metrics-listen (the C++ worker has).
    import time
    import urllib.error
    import urllib.request

    fake, address, processes = hub
    port_file = tmp_path / "metrics.port"
    worker = start_worker(address, processes, tmp_path, "rpgpe.envs.lq:LQ",
                          extra=["--metrics-listen", "127.0.0.1:0",
                                 "--metrics-port-file", str(port_file)])
    session = fake.sessions.get(timeout=WAIT)
    session.next("hello")
    session.send(welcome=pb.SessionWelcome(worker_id="w-1", heartbeat_interval_ms=50,
                                           heartbeat_timeout_ms=5000))
    session.send(chunk=lq_chunk(7, 4, 13))
    assert session.next("result").error_code == 0
    session.send(chunk=lq_chunk(8, 0, 2, sampling="sobol"))
    assert session.next("result").error_code != 0
    deadline = time.monotonic() + WAIT
    while not port_file.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    url = f"http://127.0.0.1:{int(port_file.read_text())}"
    with urllib.request.urlopen(url + "/metrics", timeout=10) as response:
        assert response.headers["Content-Type"] == "text/plain; version=0.0.4"
        text = response.read().decode()
    samples = dict(line.rsplit(" ", 1) for line in text.splitlines() if not line.startswith("#"))
    # rpgpe_worker_chunk_seconds, the C++ worker's buckets: two chunks observed.
    buckets = [(k, int(v)) for k, v in samples.items() if k.startswith("rpgpe_worker_chunk_seconds_b")]
    assert [k for k, _ in buckets][:2] == ['rpgpe_worker_chunk_seconds_bucket{le="0.001"}',
                                           'rpgpe_worker_chunk_seconds_bucket{le="0.002"}']
    assert len(buckets) == 18 and buckets[-1] == ('rpgpe_worker_chunk_seconds_bucket{le="+Inf"}', 2)
    assert all(a[1] <= b[1] for a, b in zip(buckets, buckets[1:])), buckets
    assert samples.pop("rpgpe_worker_chunk_seconds_count") == "2"
    assert float(samples.pop("rpgpe_worker_chunk_seconds_sum")) > 0
    samples = {k: v for k, v in samples.items() if not k.startswith("rpgpe_worker_chunk_seconds")}
    assert samples == {'rpgpe_worker_chunks_total{outcome="ok"}': "1",
                       'rpgpe_worker_chunks_total{outcome="error"}': "1",
                       "rpgpe_worker_rollouts_total": "9",
                       "rpgpe_worker_sessions_total": "1",
                       "rpgpe_worker_connected": "1",
                       # The Python worker's own (its rollout processes, rpgpe/_pool.py).
                       "rpgpe_worker_rollout_processes_replaced_total": "0"}, text
    with pytest.raises(urllib.error.HTTPError) as missing:
        urllib.request.urlopen(url + "/other", timeout=10)
    assert missing.value.code == 404
    assert worker.stop() == 0
    # Beyond loopback without --insecure: refused at start, naming the flag.
    refused = subprocess_run_worker(address, ["--metrics-listen", "10.1.2.3:9465"])
    assert refused.returncode == 2 and "--metrics-listen: 10.1.2.3:9465 is not a loopback address: serve it over TLS" in \
        refused.stderr, refused.stderr


def test_metrics_over_tls_require_the_client_certificate_under_mtls(tmp_path: Path) -> None:
    # As the C++ worker's listener (daemon/metrics_http.h): HTTPS with --tls-cert/--tls-key,
    # a client certificate signed by --tls-ca under --mtls.
    import ssl
    import urllib.error
    import urllib.request

    from test_client import make_pki

    from rpgpe import _metrics

    pki = make_pki(tmp_path / "pki")
    metrics = _metrics.WorkerMetrics()
    metrics.chunk_seconds(0.003)
    server = _metrics.serve(metrics, "127.0.0.1:0", tls_cert=str(pki / "node.pem"),
                            tls_key=str(pki / "node.key"), tls_ca=str(pki / "cluster-ca.pem"),
                            mtls=True)
    url = f"https://127.0.0.1:{server.server_address[1]}/metrics"
    trusted = ssl.create_default_context(cafile=str(pki / "cluster-ca.pem"))
    trusted.load_cert_chain(str(pki / "client.pem"), str(pki / "client.key"))
    with urllib.request.urlopen(url, timeout=10, context=trusted) as response:
        text = response.read().decode()
    assert 'rpgpe_worker_chunk_seconds_bucket{le="0.004"} 1' in text, text
    assert 'rpgpe_worker_chunk_seconds_bucket{le="0.002"} 0' in text, text
    for client_cert in (None, ("intruder.pem", "intruder.key")):
        context = ssl.create_default_context(cafile=str(pki / "cluster-ca.pem"))
        if client_cert:
            context.load_cert_chain(str(pki / client_cert[0]), str(pki / client_cert[1]))
        with pytest.raises((ssl.SSLError, ConnectionError, urllib.error.URLError)):
            urllib.request.urlopen(url, timeout=10, context=context).read()
    with pytest.raises((ConnectionError, urllib.error.URLError, http.client.HTTPException)):
        urllib.request.urlopen(url.replace("https", "http"), timeout=10).read()
    server.shutdown()
    with pytest.raises(ValueError, match="--mtls needs --tls-ca"):
        _metrics.serve(metrics, "127.0.0.1:0", tls_cert=str(pki / "node.pem"),
                       tls_key=str(pki / "node.key"), mtls=True)
    with pytest.raises(ValueError, match="does not load"):
        _metrics.serve(metrics, "127.0.0.1:0", tls_cert=str(pki / "token"),
                       tls_key=str(pki / "node.key"))


def subprocess_run_worker(address: str, extra: Sequence[str]) -> Any:
    import subprocess

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE)] + env.get("PYTHONPATH", "").split(os.pathsep))
    return subprocess.run([sys.executable, "-m", "rpgpe.worker", "--coordinator", address,
                           "--processes", "1", "--env", "rpgpe.envs.lq:LQ"] + list(extra),
                          capture_output=True, text=True, timeout=WAIT, env=env)
