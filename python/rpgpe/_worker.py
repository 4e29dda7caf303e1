"""rpgpe.serve: a rollout worker for environments written in Python.

The worker speaks the protocol of worker/worker_session.cc with the
coordinator's WorkerHub (proto/rpgpe/v1/rpgpe.proto): it dials out (it listens
on nothing), opens one ``WorkerHub.Session`` stream, says Hello with its name,
``processes`` as its threads, its version and a descriptor with fingerprint
(probe set "p1", rpgpe/_fingerprint.py) per environment it offers, and after
the Welcome heartbeats at the welcome's interval. Each ChunkRequest is
checked as worker/chunk_evaluator.cc checks it, its thetas regenerated from
(job seed, iteration, index) by the C++ worker's own code (the extension rpgpe._core),
and its rollouts run in ``processes`` rollout processes (the GIL rules out
threads; rpgpe/_pool.py); the ChunkResult echoes the chunk's binding. A
ChunkCancel stops a chunk before its next rollout and it is not answered.
Errors carry the C++ worker's codes: INVALID_ARGUMENT for a bad request,
FAILED_PRECONDITION for a non-finite reward or state (naming the environment
and the step) or an exception raised by the environment's code, RESOURCE_EXHAUSTED for a rollout past the chunk's rollout budget
(rpgpe/_budget.py: checked after each step, and a rollout process whose step
does not return within the budget plus BUDGET_GRACE_S is killed and replaced),
the failure of the lowest sample index when several fail. When
the session ends (stream broken, coordinator silent past the heartbeat
timeout) the worker dials again with backoff (100 ms doubling to 2 s, reset
after a session that lasted 20 s), as a new worker.

Example::

    import rpgpe
    from rpgpe.envs import PENDULUM
    rpgpe.serve({"pendulum": PENDULUM}, coordinator="127.0.0.1:50051", processes=2)

The pool's zygote is forked before any gRPC channel exists (gRPC does not
survive a fork) and forks every rollout process, first or replacement, so
environment factories need not be picklable. A rollout process that dies (an
operator's kill, the OOM killer, a crash in a C extension) is replaced; the
part of a chunk it held is answered with INTERNAL naming the process and how
it ended (the coordinator sends those samples to another worker), and the
worker serves on. It stops only when no rollout process can be started any
more (the zygote is gone).
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import queue
import signal
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Optional

import numpy as np

from rpgpe._budget import BUDGET_GRACE_S, RESOURCE_EXHAUSTED, SampleTable, budget_message
from rpgpe._environment import (Environment, ObsSums, Parameter, Rollout, RolloutError,
                                as_environment)
from rpgpe._fingerprint import environment_fingerprint
from rpgpe._policy import MAX_PARAMETERS, PolicySpec
from rpgpe._pool import RolloutPool
from rpgpe import _core
from rpgpe._random import Sampling, StreamId

__all__ = ["serve", "Worker", "Environment", "Parameter", "evaluate_range"]

_log = logging.getLogger("rpgpe.worker")

MAX_SAMPLES = 1_000_000  # common/job_spec.h kMaxSamples
_CANCEL_SLOTS = 4096
_OK = 0
_CANCELLED = 1
_INVALID_ARGUMENT = 3
_FAILED_PRECONDITION = 9
_INTERNAL = 13


def _version() -> str:
    try:
        from rpgpe import __version__
    except ImportError:  # pragma: no cover - a partial tree
        __version__ = "0"
    return f"{__version__} (python)"


# ---------------------------------------------------------------- rollouts (pool processes)

# One sample's answer: (return, steps, counted states or None).
SampleOutcome = tuple[float, int, Optional[ObsSums]]


@dataclass(frozen=True)
class _Problem:
    """A chunk's RolloutProblem, as plain picklable values."""

    env: str
    params: tuple[tuple[str, float], ...]
    policy: PolicySpec
    horizon: int
    discount: float
    seed: int
    rollout_budget_ms: int = 0  # 0: unlimited; not part of the key (the runner ignores it)
    # "none" or "running" (docs/observation-normalization.md); not part of the key either
    # (the runner takes the normalizer per episode).
    obs_norm: str = "none"

    def key(self) -> tuple[Any, ...]:
        p = self.policy
        return (self.env, self.params, p.kind, p.features, p.bias,
                tuple(tuple(c) for c in p.rbf_centers), p.rbf_width, tuple(p.hidden),
                p.output_tanh_scale, self.horizon, self.discount)


_ENVS: dict[str, Environment] = {}
_CANCEL: Any = None  # multiprocessing RawArray of cancel flags, by slot
_TABLE: Optional[SampleTable] = None  # the samples this process runs, shown to the parent
_RUNNERS: dict[tuple[Any, ...], Rollout] = {}


def _init_process(envs: dict[str, Environment], cancel: Any, table: SampleTable) -> None:
    global _ENVS, _CANCEL, _TABLE
    # The parent handles SIGTERM/SIGINT (python -m rpgpe.worker stops gracefully); a rollout
    # process takes the default SIGTERM, so that Pool.terminate always ends it, and ignores
    # SIGINT (a Ctrl-C reaches the whole process group).
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _ENVS = envs
    _CANCEL = cancel
    _TABLE = table
    table.claim()
    _RUNNERS.clear()


def _runner(envs: Mapping[str, Environment], problem: _Problem,
            cache: dict[tuple[Any, ...], Rollout]) -> Rollout:
    key = problem.key()
    runner = cache.get(key)
    if runner is None:
        env = envs.get(problem.env)
        if env is None:
            raise RolloutError(_INVALID_ARGUMENT, f"env.name: unknown '{problem.env}'; accepted: "
                               f"{', '.join(sorted(envs))}")
        runner = Rollout(env, dict(problem.params), problem.policy, problem.horizon,
                         problem.discount)
        if len(cache) > 64:
            cache.clear()
        cache[key] = runner
    return runner


def evaluate_range(envs: Mapping[str, Environment], problem: _Problem, eta: np.ndarray,
                   tau: np.ndarray, sampling: Sampling, test: bool, iteration: int, lo: int,
                   hi: int, cancelled: Callable[[], bool] = lambda: False,
                   cache: Optional[dict[tuple[Any, ...], Rollout]] = None,
                   began: Callable[[int], None] = lambda index: None,
                   ended: Callable[[], None] = lambda: None,
                   normalizer: Optional[tuple[np.ndarray, np.ndarray]] = None,
                   ) -> tuple[list[SampleOutcome], Optional[tuple[int, int, str]]]:
    """Samples [lo, hi) of a chunk (RolloutRunner::EvaluateSample each).

    Returns (results of lo.. up to the first failure, failure or None), each
    result (return, steps, counted states or None), the failure as (index,
    code, message). With ``problem.obs_norm`` "running" the policy sees states
    through ``normalizer`` (the iteration's frozen (mean, std); None: as they
    are) and training samples count their states. A rollout still running
    ``problem.rollout_budget_ms`` after it started (read after each step; 0:
    no budget) fails with RESOURCE_EXHAUSTED and budget_message. ``began(i)``
    is called as sample i starts and ``ended()`` when it has ended, whatever
    the outcome.
    """
    results: list[SampleOutcome] = []
    try:
        runner = _runner(envs, problem, {} if cache is None else cache)
    except RolloutError as e:
        return results, (lo, e.code, e.message)
    normalized = problem.obs_norm == "running"
    frozen = None
    if normalized and normalizer is not None:
        try:
            frozen = _core.ObservationNormalizer(*normalizer)
        except ValueError as e:
            return results, (lo, _INVALID_ARGUMENT, str(e))
        state_dim = runner.policy.state_dim
        if runner.instance is not None and frozen.mean.size != state_dim:  # RolloutRunner's check
            return results, (lo, _INVALID_ARGUMENT,
                             f"obs_norm: the normalizer has {frozen.mean.size} dimensions, the "
                             f"environment's state {state_dim}")
    count_states = normalized and not test
    # Test episodes are always i.i.d.: they estimate J, not a gradient.
    thetas = _core.sample_thetas(eta, tau, problem.seed, iteration, lo, hi,
                                 int(Sampling.IID if test else sampling),
                                 int(StreamId.TEST_PARAMETER if test else StreamId.PARAMETER_NOISE))
    rollout_stream = StreamId.TEST_ROLLOUT if test else StreamId.ROLLOUT
    budget_ms = problem.rollout_budget_ms
    for i in range(lo, hi):
        if cancelled():
            return results, (i, _CANCELLED, "evaluation cancelled")
        rng = _core.RandomStream(problem.seed, iteration, i, int(rollout_stream))
        began(i)
        deadline = time.monotonic() + budget_ms / 1000.0 if budget_ms > 0 else None
        try:
            results.append(runner.run_normalized(thetas[i - lo], rng, deadline, frozen,
                                                 count_states))
        except RolloutError as e:
            if e.code == RESOURCE_EXHAUSTED:
                return results, (i, e.code, budget_message(problem.env, test, iteration, i,
                                                           budget_ms))
            return results, (i, e.code, e.message)
        except Exception as e:  # the environment's own code raised: deterministic, as a
            # C++ environment's error (FAILED_PRECONDITION: the coordinator fails the job with
            # it rather than blaming the worker)
            return results, (i, _FAILED_PRECONDITION, f"environment '{problem.env}' raised "
                                           f"{type(e).__name__} at sample {i}: {e}")
        finally:
            ended()
    return results, None


def part_bounds(begin: int, end: int, processes: int) -> list[int]:
    """How samples [begin, end) are split among rollout processes: up to 4 parts per process,
    contiguous and within one sample of each other in size; part p is [b[p], b[p + 1])."""
    n = end - begin
    parts = max(1, min(n, 4 * processes))
    return [begin + (n * p) // parts for p in range(parts + 1)]


def _pool_task(slot: int, problem: _Problem, eta: np.ndarray, tau: np.ndarray, sampling: int,
               test: bool, iteration: int, lo: int, hi: int,
               normalizer: Optional[tuple[np.ndarray, np.ndarray]] = None,
               ) -> tuple[list[SampleOutcome], Optional[tuple[int, int, str]]]:
    table = _TABLE
    assert table is not None
    return evaluate_range(_ENVS, problem, eta, tau, Sampling(sampling), test, iteration, lo, hi,
                          cancelled=lambda: bool(_CANCEL[slot]), cache=_RUNNERS,
                          began=lambda i: table.begin(slot, i, problem.rollout_budget_ms),
                          ended=table.end, normalizer=normalizer)


# ---------------------------------------------------------------- chunk checks (parent)


def _problem_from_proto(p: Any) -> _Problem:
    """The problem of a RolloutProblem; _BadChunk(INVALID_ARGUMENT) for an unknown obs_norm."""
    obs_norm = p.obs_norm or "none"
    if obs_norm not in ("none", "running"):
        raise _BadChunk(_INVALID_ARGUMENT,
                        f"obs_norm: unknown '{obs_norm[:64]}'; accepted: none, running")
    return _Problem(env=p.env.name, params=tuple(sorted(p.env.params.items())),
                    policy=PolicySpec.from_proto(p.policy), horizon=int(p.horizon),
                    discount=float(p.discount), seed=int(p.seed),
                    rollout_budget_ms=max(0, int(p.rollout_budget_ms)), obs_norm=obs_norm)


class _BadChunk(Exception):
    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


def _check_chunk(envs: Mapping[str, Environment], request: Any,
                 cache: dict[tuple[Any, ...], Rollout]
                 ) -> tuple[_Problem, np.ndarray, np.ndarray, Sampling,
                            Optional[tuple[np.ndarray, np.ndarray]]]:
    """worker/chunk_evaluator.cc's checks of a ChunkRequest (INVALID_ARGUMENT), and
    proto/convert_workers.cc's of its normalizer: (problem, eta, tau, sampling,
    (obs_mean, obs_std) or None)."""
    if not request.HasField("problem"):
        raise _BadChunk(_INVALID_ARGUMENT, "problem: required")
    if not request.HasField("binding"):
        raise _BadChunk(_INVALID_ARGUMENT, "binding: required")
    try:
        sampling = Sampling.parse(request.sampling)
    except ValueError as e:
        raise _BadChunk(_INVALID_ARGUMENT, str(e)) from None
    eta = np.array(request.eta, dtype=np.float64)
    tau = np.array(request.tau, dtype=np.float64)
    if eta.size > MAX_PARAMETERS:
        raise _BadChunk(_INVALID_ARGUMENT, f"eta: at most {MAX_PARAMETERS} entries, got {eta.size}")
    if eta.size != tau.size:
        raise _BadChunk(_INVALID_ARGUMENT,
                        f"tau: length must equal eta's ({eta.size}), got {tau.size}")
    for i in range(eta.size):
        if not math.isfinite(eta[i]):
            raise _BadChunk(_INVALID_ARGUMENT, f"eta[{i}]: must be a finite number, got {eta[i]}")
        if not math.isfinite(tau[i]) or tau[i] <= 0.0:
            raise _BadChunk(_INVALID_ARGUMENT, f"tau[{i}]: must be finite and > 0, got {tau[i]}")
    problem = _problem_from_proto(request.problem)
    normalizer = None
    if len(request.obs_mean) or len(request.obs_std):
        normalizer = (np.array(request.obs_mean, dtype=np.float64),
                      np.array(request.obs_std, dtype=np.float64))
        try:
            _core.ObservationNormalizer(*normalizer)
        except ValueError as e:
            raise _BadChunk(_INVALID_ARGUMENT, str(e)) from None
    try:
        runner = _runner(envs, problem, cache)
    except RolloutError as e:
        raise _BadChunk(e.code, e.message) from None
    if runner.num_params != eta.size:
        raise _BadChunk(_INVALID_ARGUMENT, f"eta: must have d = {runner.num_params} entries (the "
                                           f"policy's parameters), got {eta.size}")
    b = request.binding
    if b.iteration < 0:
        raise _BadChunk(_INVALID_ARGUMENT, f"iteration: must be >= 0, got {b.iteration}")
    if b.begin < 0 or b.end < b.begin or b.end - b.begin > MAX_SAMPLES:
        raise _BadChunk(_INVALID_ARGUMENT, f"begin, end: need 0 <= begin <= end and at most "
                                           f"{MAX_SAMPLES} samples, got [{b.begin}, {b.end})")
    return problem, eta, tau, sampling, normalizer


# ---------------------------------------------------------------- the session


def _proto_modules() -> tuple[Any, Any]:
    from rpgpe._proto.rpgpe.v1 import rpgpe_pb2, rpgpe_pb2_grpc

    return rpgpe_pb2, rpgpe_pb2_grpc


class _Chunk:
    """A chunk in flight: its parts in the pool and what they returned.

    ``answered`` once its result is sent (or it was dropped, cancelled): parts
    that return later are ignored. ``overran(index)`` answers it with the budget
    error of sample ``index`` (the watchdog killed the process running it).
    """

    def __init__(self, request: Any, slot: int, parts: int) -> None:
        self.request = request
        self.slot = slot
        self.remaining = parts
        self.outcomes: list[tuple[int, list[tuple[float, int]], Optional[tuple[int, int, str]]]] = []
        self.cancelled = False
        self.answered = False
        self.overran: Callable[[int], None] = lambda index: None


class Worker:
    """One worker: its pool of rollout processes and its session with a coordinator.

    ``serve`` is ``Worker(...).run()``; use the class to stop a worker from
    another thread (``stop``) or to read ``worker_id`` and ``chunks_served``.
    """

    def __init__(self, envs: Mapping[str, Any], coordinator: Optional[str] = None,
                 processes: Optional[int] = None, name: Optional[str] = None,
                 token: Optional[str] = None, tls: Any = None, token_file: Optional[str] = None,
                 reconnect_initial_ms: int = 100, reconnect_max_ms: int = 2000,
                 welcome_timeout_ms: int = 5000) -> None:
        from rpgpe import client as _client  # TlsOptions, token and PEM handling

        if not envs:
            raise ValueError("envs: offer at least one environment")
        self.envs = {n: as_environment(n, v) for n, v in envs.items()}
        coordinator = coordinator or os.environ.get("RPGPE_COORDINATOR") or "127.0.0.1:50051"
        _client._check_host_port(coordinator)
        self.coordinator = coordinator
        if processes is None:
            processes = len(os.sched_getaffinity(0))
        if not isinstance(processes, int) or not 1 <= processes <= 4096:
            raise ValueError(f"processes: must be in [1, 4096], got {processes!r}")
        self.processes = processes
        self.name = name or f"{socket.gethostname()}-{os.getpid()}"
        if len(self.name.encode()) > 256:
            raise ValueError("name: at most 256 bytes")
        self._token = _client._resolve_token(token, token_file)
        if tls is not None and not isinstance(tls, _client.TlsOptions):
            raise TypeError(f"tls must be an rpgpe.TlsOptions or None, got {type(tls).__name__}")
        if self._token and tls is None and not _client._is_loopback(coordinator):
            raise ValueError(f"coordinator: {coordinator} is not a loopback address: a bearer "
                             "token needs TLS there (tls=rpgpe.TlsOptions(ca=...))")
        self._tls = tls
        self._client = _client
        self.reconnect_initial_ms = reconnect_initial_ms
        self.reconnect_max_ms = reconnect_max_ms
        self.welcome_timeout_ms = welcome_timeout_ms
        self.fingerprints = {n: environment_fingerprint(e) for n, e in self.envs.items()}
        for n, f in self.fingerprints.items():
            _log.info("offers %s %s (%s)", n, self.envs[n].version, f)
        from rpgpe._metrics import WorkerMetrics

        self.metrics = WorkerMetrics()  # served by --metrics-listen (rpgpe._metrics)
        self._stop = threading.Event()
        self._draining = False
        self._lock = threading.Lock()
        self._call: Any = None
        self.worker_id = ""
        self.chunks_served = 0
        self._slot = 0
        self._runners: dict[tuple[Any, ...], Rollout] = {}
        self._by_slot: dict[int, _Chunk] = {}  # chunks in flight by cancel slot (the watchdog's)
        # Fork the pool's zygote now, before any gRPC machinery exists in this process
        # (rpgpe/_pool.py): every rollout process, first or replacement, is a fork of it.
        ctx = multiprocessing.get_context("fork")
        self._cancel = ctx.RawArray("b", _CANCEL_SLOTS)
        # Twice the processes: a process that dies holding its row's lock keeps the row.
        self._table = SampleTable(ctx, 2 * processes)
        self._pool = RolloutPool(processes, _init_process,
                                 (self.envs, self._cancel, self._table),
                                 on_death=self._rollout_process_died)
        self._children_lock = threading.Lock()
        self._budget_killed: set[int] = set()  # pids the watchdog killed, until they are reaped
        self.fatal = ""

    # -------------------------------------------------------------- lifecycle

    def _check_children(self) -> bool:
        """False (and ``fatal`` set, the worker stopping) once the pool cannot start
        rollout processes any more (its zygote is gone, or processes die as they start)."""
        if self._pool.broken and not self._stop.is_set():
            self.fatal = f"{self._pool.broken}; the worker stops"
            _log.error("%s", self.fatal)
            self._stop.set()
            return False
        return True

    def _rollout_process_died(self, pid: int, how: str) -> None:
        """The pool's on_death: frees the process's row of the SampleTable (unless the
        budget watchdog killed it: that freed it) and says so."""
        with self._children_lock:  # the watchdog kills and records under it
            if pid in self._budget_killed:
                self._budget_killed.discard(pid)
                return
        self._table.release(pid)
        if not self._stop.is_set():
            _log.warning("rollout process %d died (%s); its chunk fails and a new process takes "
                         "its place", pid, how)
            self.metrics.process_replaced()

    def _enforce_budgets(self) -> None:
        """Kills each rollout process whose sample has run past its budget plus
        BUDGET_GRACE_S and answers that sample's chunk with the budget error (the
        lowest index among the chunk's samples then past their budget)."""
        now = time.monotonic()
        for row, started, slot, index in self._table.overrun(now, BUDGET_GRACE_S):
            lowest = min([index] + self._table.past_budget(slot, now))
            with self._children_lock:
                pid = self._table.kill(row, started)
                if pid is None:
                    continue
                self._budget_killed.add(pid)
            _log.warning("rollout process %d: sample %d ran past its rollout budget by more "
                         "than %.1f s; killed (a new one takes its place)", pid, index,
                         BUDGET_GRACE_S)
            chunk = self._by_slot.get(slot)
            if chunk is not None:
                chunk.overran(lowest)

    def _watch_budgets(self) -> None:
        while not self._stop.wait(0.05):
            try:
                self._enforce_budgets()
            except Exception:  # pragma: no cover - never leave budgets unwatched silently
                _log.exception("the rollout budget watchdog failed")

    def run(self) -> None:
        """Serves until ``stop`` (or a rollout process dies: ``fatal``); dials again with
        backoff whenever a session ends."""
        backoff = self.reconnect_initial_ms
        watchdog = threading.Thread(target=self._watch_budgets, name="rpgpe-budget", daemon=True)
        watchdog.start()
        try:
            while not self._stop.is_set() and self._check_children():
                started = time.monotonic()
                why = self._serve_once()
                self.metrics.session(connected=False)
                with self._lock:
                    self.worker_id = ""
                if self._stop.is_set():
                    break
                if (time.monotonic() - started) * 1000 > 10 * self.reconnect_max_ms:
                    backoff = self.reconnect_initial_ms
                _log.warning("session with coordinator %s ended (%s); dialling again in %d ms",
                             self.coordinator, why, backoff)
                self._stop.wait(backoff / 1000.0)
                backoff = min(2 * backoff, self.reconnect_max_ms)
        finally:
            if self._stop.is_set():
                watchdog.join(1.0)
            self._end_pool()

    def _end_pool(self, timeout: float = 5.0) -> None:
        """Ends the rollout processes and their zygote for good (rpgpe/_pool.py)."""
        self._pool.close(timeout)

    def stop(self, grace: float = 5.0) -> None:
        """Takes no new chunk, waits up to ``grace`` s for chunks in flight, then leaves."""
        self._draining = True
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and getattr(self, "_in_flight", None):
            time.sleep(0.02)
        self._stop.set()
        with self._lock:
            call = self._call
        if call is not None:
            call.cancel()

    # -------------------------------------------------------------- one session

    def _channel(self) -> Any:
        import grpc

        options = [
            ("grpc.initial_reconnect_backoff_ms", 100),
            ("grpc.max_reconnect_backoff_ms", 1000),
            ("grpc.min_reconnect_backoff_ms", 5000),
            ("grpc.keepalive_time_ms", 20_000),
            ("grpc.keepalive_timeout_ms", 10_000),
            ("grpc.keepalive_permit_without_calls", 1),
            ("grpc.max_receive_message_length", 1 << 30),
            ("grpc.max_send_message_length", 1 << 30),
        ]
        tls = self._tls
        if tls is None:
            return grpc.insecure_channel(self.coordinator, options=options)
        if (tls.cert is None) != (tls.key is None):
            raise ValueError("tls.cert and tls.key: give both or neither")
        credentials = grpc.ssl_channel_credentials(
            root_certificates=self._client._read_pem("tls.ca", tls.ca),
            private_key=self._client._read_pem("tls.key", tls.key),
            certificate_chain=self._client._read_pem("tls.cert", tls.cert))
        if tls.server_name:
            options.append(("grpc.ssl_target_name_override", tls.server_name))
        return grpc.secure_channel(self.coordinator, credentials, options=options)

    def _hello(self, pb: Any) -> Any:
        hello = pb.WorkerHello(name=self.name, threads=self.processes, version=_version())
        for n in sorted(self.envs):
            hello.environments.append(self.envs[n].to_proto(pb, self.fingerprints[n]))
        return pb.WorkerMessage(hello=hello)

    def _serve_once(self) -> str:
        import grpc

        pb, pb_grpc = _proto_modules()
        out: "queue.Queue[Any]" = queue.Queue()
        state = {"welcomed": False, "interval": 1000, "timeout": 5000,
                 "last_received": time.monotonic(), "last_sent": 0.0, "ended": False,
                 "silent": False}
        in_flight: dict[int, _Chunk] = {}
        self._in_flight = in_flight
        lock = threading.Lock()

        def requests() -> Any:
            yield self._hello(pb)
            while True:
                message = out.get()
                if message is None:
                    return
                state["last_sent"] = time.monotonic()
                yield message

        metadata = (("authorization", "Bearer " + self._token),) if self._token else None
        channel = self._channel()
        call = pb_grpc.WorkerHubStub(channel).Session(requests(), metadata=metadata)
        with self._lock:
            self._call = call
        if self._stop.is_set():
            call.cancel()

        def heartbeats() -> None:
            last_sent = 0.0
            while not state["ended"]:
                time.sleep(0.05)
                if not self._check_children():
                    call.cancel()
                    return
                now = time.monotonic()
                limit = state["timeout"] if state["welcomed"] else self.welcome_timeout_ms
                if (now - state["last_received"]) * 1000 > limit:
                    state["silent"] = True
                    call.cancel()
                    return
                # As the C++ worker: no heartbeat while the session carries traffic both
                # ways within the interval (answers out, chunks in).
                busy = ((now - state["last_sent"]) * 1000 < state["interval"]
                        and (now - state["last_received"]) * 1000 < state["interval"])
                if (state["welcomed"] and (now - last_sent) * 1000 >= state["interval"]
                        and not busy):
                    last_sent = now
                    out.put(pb.WorkerMessage(heartbeat=pb.WorkerHeartbeat()))

        beat = threading.Thread(target=heartbeats, name="rpgpe-heartbeat", daemon=True)
        beat.start()
        why = "the coordinator ended the session"
        try:
            for message in call:
                state["last_received"] = time.monotonic()
                body = message.WhichOneof("body")
                if body == "welcome":
                    w = message.welcome
                    state["interval"] = max(10, w.heartbeat_interval_ms)
                    state["timeout"] = max(2 * state["interval"], w.heartbeat_timeout_ms)
                    state["welcomed"] = True
                    with self._lock:
                        self.worker_id = w.worker_id[:64]
                    _log.info("joined coordinator %s as %s (heartbeat every %d ms)",
                              self.coordinator, self.worker_id, w.heartbeat_interval_ms)
                    self.metrics.session(connected=True)
                elif body == "chunk":
                    self._start_chunk(pb, message.chunk, in_flight, lock, out)
                elif body == "cancel":
                    with lock:
                        chunk = in_flight.get(message.cancel.chunk_id)
                        if chunk is not None:
                            chunk.cancelled = True
                            self._cancel[chunk.slot] = 1
            why = "OK: the coordinator closed the stream"
        except grpc.RpcError as e:
            code = e.code() if hasattr(e, "code") else None
            why = f"{code.name if code else 'UNKNOWN'}: {e.details() if hasattr(e, 'details') else e}"
        finally:
            state["ended"] = True
            with lock:
                for chunk in in_flight.values():
                    chunk.cancelled = True
                    self._cancel[chunk.slot] = 1
            out.put(None)
            beat.join()
            with self._lock:
                self._call = None
            channel.close()
        if state["silent"]:
            return "no word from the coordinator within the heartbeat timeout"
        return why

    def _start_chunk(self, pb: Any, request: Any, in_flight: dict[int, _Chunk],
                     lock: threading.Lock, out: "queue.Queue[Any]") -> None:
        chunk_id = request.chunk_id
        binding = pb.ChunkBinding()
        binding.CopyFrom(request.binding)
        started = time.monotonic()

        def answer(results: Optional[list[SampleOutcome]], code: int = _OK,
                   message: str = "") -> None:
            elapsed = time.monotonic() - started
            # The coordinator's iteration breakdown: the rest of the round trip is the wire's.
            r = pb.ChunkResult(chunk_id=chunk_id, binding=binding,
                               worker_micros=max(0, int(elapsed * 1e6)))
            self.metrics.chunk_seconds(elapsed)
            self.metrics.chunk(code == _OK, len(results or []))
            if code == _OK:
                for ret, steps, counted in results or []:
                    sample = r.results.add(ret=ret, steps=steps)
                    if counted is not None and counted[0] > 0:
                        sample.obs.count = counted[0]
                        sample.obs.sum.extend(counted[1].tolist())
                        sample.obs.sum_squares.extend(counted[2].tolist())
            else:
                r.error_code = code
                r.error_message = message
                _log.warning("job %s iteration %d samples [%d, %d): %s", binding.job_id[:64],
                             binding.iteration, binding.begin, binding.end, message)
            out.put(pb.WorkerMessage(result=r))

        if self._draining:
            answer(None, _CANCELLED, "the worker is stopping")
            return
        try:
            problem, eta, tau, sampling, normalizer = _check_chunk(self.envs, request,
                                                                   self._runners)
        except _BadChunk as e:
            answer(None, e.code, e.message)
            return
        begin, end = int(binding.begin), int(binding.end)
        test = binding.kind == pb.SAMPLE_KIND_TEST
        bounds = part_bounds(begin, end, self.processes)
        parts = len(bounds) - 1
        with lock:
            slot = self._slot
            self._slot = (self._slot + 1) % _CANCEL_SLOTS
            self._cancel[slot] = 0
            chunk = _Chunk(request, slot, parts)
            in_flight[chunk_id] = chunk
            self._by_slot[slot] = chunk

        def finish() -> bool:  # under lock: True when the chunk is to be answered now
            chunk.answered = True
            in_flight.pop(chunk_id, None)
            if self._by_slot.get(slot) is chunk:
                del self._by_slot[slot]
            return not chunk.cancelled

        def done(lo: int, outcome: Any) -> None:
            with lock:
                if chunk.answered:
                    return
                chunk.outcomes.append((lo, *outcome))
                chunk.remaining -= 1
                if chunk.remaining or not finish():
                    return
            failures = [f for _, _, f in chunk.outcomes if f is not None]
            if failures:
                index, code, message = min(failures, key=lambda f: f[0])
                answer(None, code, message)
                return
            results: list[SampleOutcome] = []
            for _, part, _ in sorted(chunk.outcomes, key=lambda o: o[0]):
                results.extend(part)
            answer(results)
            self.chunks_served += 1

        def overran(index: int) -> None:
            # The part that ran sample `index` is lost with its process: answer now, and
            # stop the chunk's other parts before their next sample.
            with lock:
                if chunk.answered:
                    return
                self._cancel[slot] = 1
                if not finish():
                    return
            failures = [f for _, _, f in chunk.outcomes if f is not None]
            failures.append((index, RESOURCE_EXHAUSTED,
                             budget_message(problem.env, test, int(binding.iteration), index,
                                            problem.rollout_budget_ms)))
            _, code, message = min(failures, key=lambda f: f[0])
            answer(None, code, message)

        chunk.overran = overran

        def failed(lo: int, message: str) -> None:
            # INTERNAL: the coordinator sends the samples to another worker (a process
            # killed from outside says nothing about the environment).
            done(lo, ([], (lo, _INTERNAL, f"samples [{lo}, {bounds[bounds.index(lo) + 1]}): "
                                          f"{message}")))

        if end == begin:
            with lock:
                chunk.remaining = 1
            done(begin, ([], None))
            return
        for p in range(parts):
            lo, hi = bounds[p], bounds[p + 1]
            self._pool.submit(
                _pool_task, (slot, problem, eta, tau, int(sampling), test, int(binding.iteration),
                             lo, hi, normalizer),
                on_done=lambda outcome, lo=lo: done(lo, outcome),
                on_error=lambda message, lo=lo: failed(lo, message))


def serve(envs: Mapping[str, Any], coordinator: Optional[str] = None,
          processes: Optional[int] = None, name: Optional[str] = None,
          token: Optional[str] = None, tls: Any = None, token_file: Optional[str] = None,
          **options: Any) -> None:
    """Serves ``envs`` (name -> rpgpe.Environment, or a Gymnasium-API class or
    factory) to the coordinator at ``coordinator`` (HOST:PORT; default
    $RPGPE_COORDINATOR or 127.0.0.1:50051) with ``processes`` rollout
    processes (default: the CPUs this process may use), until interrupted.
    ``token``/``token_file``/``tls`` as for rpgpe.Client. Blocks."""
    worker = Worker(envs, coordinator=coordinator, processes=processes, name=name, token=token,
                    tls=tls, token_file=token_file, **options)
    try:
        worker.run()
    except KeyboardInterrupt:
        worker.stop(0)
    if worker.fatal:
        raise RuntimeError(worker.fatal)
