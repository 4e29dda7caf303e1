"""Fixtures of the Python SDK tests: the real rpgpe binaries on 127.0.0.1.

The tests run with the venv's python, in which the rpgpe package is installed
(tests/python/CMakeLists.txt does it; see docs/python.md). The binaries come
from $RPGPE_BUILD_DIR/bin (default: the repository's build/); the sources
from $RPGPE_SOURCE_DIR (default: this checkout). $RPGPE_SANITIZED=1 (set by
ctest in a sanitizer build) makes SLOWDOWN 4: waits are stretched by it (no
test asserts on time).

Fixtures:
  cluster      a Cluster with its coordinator started (ephemeral port, fast
               heartbeats, a fresh database in the test's tmp dir) and no
               worker; cluster.start_worker() starts C++ workers,
               cluster.start_process() anything else (a Python worker).
  coordinator  the same object (the name the SDK helpers' tests use).
  make_cluster a factory: make_cluster(coordinator_flags=[...],
               client_options={"token": ...}) for coordinators with TLS or
               a token; each is stopped at the end of the test.
  client       an rpgpe.Client of `cluster`.
  build_dir, bin_dir, source_dir: pathlib.Path.

$RPGPE_COORDINATOR and $RPGPE_AUTH_TOKEN are removed for every test. At the
end of a test every process still running is sent SIGTERM and must exit 0
(so that a sanitizer's report in a coordinator or worker fails the test); a
failed test prints the logs of its processes.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Sequence

import pytest

import rpgpe

SOURCE_DIR = Path(os.environ.get("RPGPE_SOURCE_DIR") or Path(__file__).resolve().parents[2])
BUILD_DIR = Path(os.environ.get("RPGPE_BUILD_DIR") or SOURCE_DIR / "build")
BIN_DIR = BUILD_DIR / "bin"
# How many times slower the C++ binaries run in this build (tests/support/process.h).
SLOWDOWN = 4 if os.environ.get("RPGPE_SANITIZED") == "1" else 1


def different_fields(a: rpgpe.IterationRecord, b: rpgpe.IterationRecord) -> List[str]:
    """The fields of two records that differ, wall time aside: arrays bit for bit (their
    bytes), scalars with == (for doubles, every bit but the sign of zero)."""
    import numpy as np

    differing = []
    for name in a.__dataclass_fields__:
        if name == "seconds":
            continue
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            if x.tobytes() != np.asarray(y).tobytes():
                differing.append(name)
        elif x != y:
            differing.append(name)
    return differing


class Process:
    """A child process with stdout and stderr appended to `log`."""

    def __init__(self, argv: Sequence[str], log: Path, env: Optional[Mapping[str, str]] = None):
        self.argv = [str(a) for a in argv]
        self.log = log
        with open(log, "ab") as out:
            self.popen = subprocess.Popen(self.argv, stdout=out, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL,
                                          env=dict(env) if env is not None else None)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def running(self) -> bool:
        return self.popen.poll() is None

    def signal(self, number: int) -> None:
        if self.running():
            self.popen.send_signal(number)

    def stop(self, timeout: float = 10.0 * SLOWDOWN) -> Optional[int]:
        """SIGTERM, then SIGKILL after `timeout` seconds. The exit code when it was running
        (a clean stop is 0), None when it had exited already."""
        if not self.running():
            return None
        self.popen.send_signal(signal.SIGTERM)
        try:
            self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
        return self.popen.returncode

    def kill(self) -> None:
        if self.running():
            self.popen.kill()
        self.popen.wait()

    def log_text(self) -> str:
        try:
            return self.log.read_text(errors="replace")
        except OSError:
            return ""


def wait_for(condition: Callable[[], bool], timeout: float, what: str,
             interval: float = 0.02) -> None:
    """Polls `condition` until it holds; AssertionError naming `what` after `timeout` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


# ------------------------------------------------------------ processes, from /proc


def children_of(pid: int) -> List[int]:
    """The pids whose parent is `pid`."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry))
    return out


def rollout_processes(pid: int) -> List[int]:
    """A Python worker's rollout processes: the children of its pool's zygote
    (rpgpe/_pool.py)."""
    return [g for c in children_of(pid) for g in children_of(c)]


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


class Cluster:
    """A coordinator (port 0, database in `directory`) and its workers, started for real.

    client_options: keyword arguments of rpgpe.Client (token, tls) for the
    fixtures' own calls (wait_for_workers, client()).
    """

    def __init__(self, directory: Path, coordinator_flags: Sequence[str] = (),
                 fast_heartbeats: bool = True,
                 client_options: Optional[Dict[str, Any]] = None) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.coordinator_flags = list(coordinator_flags)
        self.fast_heartbeats = fast_heartbeats
        self.client_options = dict(client_options or {})
        self.coordinator: Optional[Process] = None
        self.workers: List[Process] = []
        self.processes: List[Process] = []  # every process started, in order
        self.address = ""
        self._port = 0
        self._starts = 0
        self._clients: List[rpgpe.Client] = []

    @property
    def db(self) -> Path:
        return self.dir / "jobs.db"

    def start_coordinator(self, extra_flags: Sequence[str] = ()) -> str:
        """Starts (or restarts, on the same port and database) the coordinator; its address."""
        self._starts += 1
        port_file = self.dir / f"coordinator.{self._starts}.port"
        argv = [BIN_DIR / "rpgpe-coordinator", "--listen", f"127.0.0.1:{self._port}", "--db",
                self.db, "--port-file", port_file]
        if self.fast_heartbeats:
            argv += ["--heartbeat-interval-ms", "200", "--heartbeat-timeout-ms", "1500"]
        argv += self.coordinator_flags + list(extra_flags)
        self.coordinator = self._start(argv, self.dir / "coordinator.log")

        def port_written() -> bool:
            if not self.coordinator.running():
                raise AssertionError(
                    f"the coordinator exited with {self.coordinator.popen.returncode}:\n"
                    + self.coordinator.log_text()[-4000:])
            try:
                text = port_file.read_text().strip()
            except OSError:
                return False
            return text.isdigit() and int(text) > 0

        wait_for(port_written, 20 * SLOWDOWN, "the coordinator's port file")
        self._port = int(port_file.read_text().strip())
        self.address = f"127.0.0.1:{self._port}"
        return self.address

    def start_worker(self, threads: int = 1, extra_flags: Sequence[str] = (),
                     binary: str = "rpgpe-worker", name: Optional[str] = None) -> Process:
        """Starts a C++ worker dialling the coordinator (wait_for_workers to know it joined)."""
        index = len(self.workers)
        name = name or f"test-worker-{index}"
        argv = [BIN_DIR / binary, "--coordinator", self.address, "--threads", str(threads),
                "--name", name] + list(extra_flags)
        worker = self._start(argv, self.dir / f"worker.{index}.log")
        self.workers.append(worker)
        return worker

    def start_process(self, argv: Sequence[Any], log_name: str,
                      env: Optional[Mapping[str, str]] = None) -> Process:
        """Starts any process (e.g. [sys.executable, "worker.py", address]) with its log in
        the cluster's directory; it is stopped with the cluster."""
        return self._start(argv, self.dir / log_name, env)

    def _start(self, argv: Sequence[Any], log: Path,
               env: Optional[Mapping[str, str]] = None) -> Process:
        process = Process(argv, log, env)
        self.processes.append(process)
        return process

    def client(self, **overrides: Any) -> rpgpe.Client:
        """An rpgpe.Client of the coordinator (closed with the cluster)."""
        options = {**self.client_options, **overrides}
        client = rpgpe.Client(self.address, **options)
        self._clients.append(client)
        return client

    def wait_for_workers(self, count: int, timeout: float = 30.0 * SLOWDOWN) -> None:
        """Waits until the coordinator lists exactly `count` live workers."""
        client = self.client()

        def listed() -> bool:
            try:
                return len(client.workers()) == count
            except rpgpe.UnavailableError:
                return False

        wait_for(listed, timeout, f"{count} workers to join {self.address}")

    def run_cli(self, *args: Any, check: bool = True) -> subprocess.CompletedProcess:
        """Runs `build/bin/rpgpe ARGS` (add --coordinator yourself for remote commands)."""
        result = subprocess.run([str(BIN_DIR / "rpgpe")] + [str(a) for a in args],
                                capture_output=True, text=True, timeout=600 * SLOWDOWN)
        if check and result.returncode != 0:
            raise AssertionError(f"rpgpe {' '.join(map(str, args))} exited with "
                                 f"{result.returncode}:\n{result.stderr}")
        return result

    def logs(self) -> str:
        parts = []
        for p in self.processes:
            parts.append(f"---- {p.log.name}: {' '.join(p.argv)}\n{p.log_text()[-8000:]}")
        return "\n".join(parts)

    def stop(self) -> List[str]:
        """Closes the clients, then stops the workers and other processes, then the
        coordinator. Returns what went wrong: each process still running that did not exit
        0 on SIGTERM (in a sanitizer build, a leak or error report ends it non-zero). A
        process that had exited already (a test killed it) is not judged."""
        for client in self._clients:
            client.close()
        self._clients.clear()
        problems = []
        order = [p for p in reversed(self.processes) if p is not self.coordinator]
        if self.coordinator is not None:
            order.append(self.coordinator)
        for process in order:
            code = process.stop()
            if code not in (None, 0):
                problems.append(f"{' '.join(process.argv)} exited with {code} on SIGTERM "
                                f"(log {process.log})")
        return problems


@pytest.fixture(autouse=True)
def _no_ambient_connection_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    """The caller's $RPGPE_COORDINATOR / $RPGPE_AUTH_TOKEN would reach the SDK and the C++
    binaries (both read them): tests set what they need themselves."""
    monkeypatch.delenv("RPGPE_COORDINATOR", raising=False)
    monkeypatch.delenv("RPGPE_AUTH_TOKEN", raising=False)


@pytest.hookimpl(tryfirst=True, hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: Any) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()
    setattr(item, "rpgpe_report_" + report.when, report)


def _failed(request: pytest.FixtureRequest) -> bool:
    report = getattr(request.node, "rpgpe_report_call", None)
    return report is None or report.failed


@pytest.fixture
def make_cluster(tmp_path: Path, request: pytest.FixtureRequest
                 ) -> Iterator[Callable[..., Cluster]]:
    clusters: List[Cluster] = []

    def make(coordinator_flags: Sequence[str] = (), start: bool = True,
             fast_heartbeats: bool = True,
             client_options: Optional[Dict[str, Any]] = None) -> Cluster:
        cluster = Cluster(tmp_path / f"cluster{len(clusters)}", coordinator_flags,
                          fast_heartbeats, client_options)
        clusters.append(cluster)
        if start:
            cluster.start_coordinator()
        return cluster

    yield make
    problems = []
    for cluster in clusters:
        problems += cluster.stop()
        if problems or _failed(request):
            sys.stdout.write(cluster.logs() + "\n")
    assert not problems, "\n".join(problems)


@pytest.fixture
def cluster(make_cluster: Callable[..., Cluster]) -> Cluster:
    return make_cluster()


@pytest.fixture
def coordinator(cluster: Cluster) -> Cluster:
    return cluster


@pytest.fixture
def client(cluster: Cluster) -> rpgpe.Client:
    return cluster.client()


@pytest.fixture
def build_dir() -> Path:
    return BUILD_DIR


@pytest.fixture
def bin_dir() -> Path:
    return BIN_DIR


@pytest.fixture
def source_dir() -> Path:
    return SOURCE_DIR
