"""The Python worker's rollout processes: a pool that replaces the ones that die.

``RolloutPool(processes, initializer, initargs)`` forks, at once, a *zygote*:
a process that does nothing but fork rollout processes when asked. Call it
before anything starts gRPC (gRPC does not survive a fork): every rollout
process is then a fork of the zygote, itself a fork of a process without
gRPC, so environment factories need not be picklable, and a rollout process
that dies (killed by the rollout budget's watchdog, by an operator or by the
OOM killer, or crashed in a C extension) is replaced by a new fork of the
zygote, never of the gRPC process.

Each rollout process has its own socket to the parent (passed by the zygote
with SCM_RIGHTS) and runs one task at a time, so the parent always knows
which task a dead process held: that task fails (``on_error``, naming the
process and how it ended) and the others go on. There are no queues shared
between processes whose locks a killed process could hold.

Lifetimes: the zygote and every rollout process die with the parent
(PR_SET_PDEATHSIG on Linux, and the end of their socket); the zygote SIGKILLs
its rollout processes when its socket to the parent ends. Rollout processes
and the zygote take the default SIGTERM and ignore SIGINT, as before (a
Ctrl-C reaches the whole process group; the parent stops gracefully).

Thread safety: ``submit``, ``pids`` and ``close`` may be called from any
thread; ``on_done`` and ``on_error`` run on the pool's own thread.
"""

from __future__ import annotations

import collections
import ctypes
import os
import signal
import socket
import threading
import time
from multiprocessing.connection import Connection, wait
from typing import Any, Callable, Optional, Sequence

_PR_SET_PDEATHSIG = 1
# Replacements forked in a row with no task completed in between, past which the
# pool gives up (a process that dies at start would otherwise be forked forever).
_MAX_DEATHS_IN_A_ROW_PER_PROCESS = 8


def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the end of the socket still ends it
        pass


def describe_wait_status(status: int) -> str:
    """"killed by signal 9 (SIGKILL)" or "exited with status 3", as the C++ worker says."""
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            name = f" ({signal.Signals(sig).name})"
        except ValueError:
            name = ""
        return f"killed by signal {sig}{name}"
    if os.WIFEXITED(status):
        return f"exited with status {os.WEXITSTATUS(status)}"
    return f"ended with wait status {status}"


def _rollout_main(conn: Connection, initializer: Callable[..., None],
                  initargs: Sequence[Any]) -> None:
    """A rollout process: runs the tasks its socket brings, one at a time."""
    try:
        initializer(*initargs)
        while True:
            try:
                fn, args = conn.recv()
            except (EOFError, OSError):
                break
            try:
                reply = ("ok", fn(*args))
            except BaseException as e:  # the task's own failure, reported
                reply = ("error", f"{type(e).__name__}: {e}")
            conn.send(reply)
    finally:
        os._exit(0)


def _zygote_main(control: socket.socket, initializer: Callable[..., None],
                 initargs: Sequence[Any]) -> None:
    """The zygote: forks a rollout process per "spawn" and reports how each ended."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    children: set[int] = set()
    try:
        while True:
            try:
                command = control.recv(64)
            except OSError:
                break
            if not command:
                break
            if command == b"spawn":
                ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
                pid = os.fork()
                if pid == 0:
                    control.close()
                    ours.close()
                    _die_with_parent()
                    _rollout_main(Connection(theirs.detach()), initializer, initargs)
                theirs.close()
                children.add(pid)
                socket.send_fds(control, [str(pid).encode()], [ours.fileno()])
                ours.close()
            elif command.startswith(b"status "):
                pid = int(command.split()[1])
                status = 0
                if pid in children:
                    _, status = os.waitpid(pid, 0)
                    children.discard(pid)
                control.sendall(f"{status}\n".encode())
    finally:
        for pid in children:
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except OSError:
                pass
        os._exit(0)


class _Process:
    def __init__(self, pid: int, conn: Connection) -> None:
        self.pid = pid
        self.conn = conn
        self.task: Optional[tuple[Any, Any, Any]] = None  # (fn and args, on_done, on_error)


class RolloutPool:
    """``processes`` rollout processes forked from a zygote (see the module's doc)."""

    def __init__(self, processes: int, initializer: Callable[..., None],
                 initargs: Sequence[Any] = (),
                 on_death: Callable[[int, str], None] = lambda pid, how: None) -> None:
        """``on_death(pid, how)`` runs on the pool's thread when a rollout process
        died, before its replacement is forked."""
        self.processes = processes
        self._on_death = on_death
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        pid = os.fork()
        if pid == 0:
            ours.close()
            _die_with_parent()
            _zygote_main(theirs, initializer, initargs)
        theirs.close()
        self.zygote_pid = pid
        self._control = ours
        self._control_lock = threading.Lock()
        self._lock = threading.Lock()
        self._queue: collections.deque[tuple[Any, Any, Any]] = collections.deque()
        self._procs: list[_Process] = []
        self._closing = False
        self.broken = ""  # why the pool stopped working ("" while it works)
        self.replaced = 0  # rollout processes replaced after a death
        self._deaths_in_a_row = 0
        self._wake_r, self._wake_w = os.pipe()
        for _ in range(processes):
            self._procs.append(self._spawn())
        self._thread = threading.Thread(target=self._loop, name="rpgpe-pool", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ the zygote

    def _spawn(self) -> _Process:
        with self._control_lock:
            self._control.sendall(b"spawn")
            msg, fds, _, _ = socket.recv_fds(self._control, 64, 1)
        if not fds:
            raise OSError("the rollout processes' zygote is gone")
        return _Process(int(msg.decode()), Connection(fds[0]))

    def _wait_status(self, pid: int) -> str:
        with self._control_lock:
            self._control.sendall(f"status {pid}".encode())
            line = b""
            while not line.endswith(b"\n"):
                part = self._control.recv(64)
                if not part:
                    raise OSError("the rollout processes' zygote is gone")
                line += part
        return describe_wait_status(int(line))

    # ------------------------------------------------------------ tasks

    def submit(self, fn: Callable[..., Any], args: tuple[Any, ...],
               on_done: Callable[[Any], None], on_error: Callable[[str], None]) -> None:
        """Runs ``fn(*args)`` (picklable, as for multiprocessing) in a rollout process;
        ``on_done(result)``, or ``on_error(message)`` when it raised, its process died
        or the pool is broken or closing."""
        with self._lock:
            refused = self.broken or ("the pool is closing" if self._closing else "")
            if not refused:
                self._queue.append(((fn, args), on_done, on_error))
        if refused:
            on_error(refused)
            return
        os.write(self._wake_w, b"x")

    def pids(self) -> list[int]:
        with self._lock:
            return [p.pid for p in self._procs]

    def _loop(self) -> None:
        wake = Connection(self._wake_r, writable=False)
        try:
            while True:
                with self._lock:
                    if self._closing:
                        return
                self._dispatch()
                with self._lock:  # after _dispatch: a process it found dead is gone
                    procs = list(self._procs)
                # Idle processes too: one that dies between tasks is replaced at once (an
                # idle process never writes, so readable means it is gone).
                ready = wait([wake] + [p.conn for p in procs])
                for r in ready:
                    if r is wake:
                        os.read(self._wake_r, 4096)
                        continue
                    self._receive(next(p for p in procs if p.conn is r))
        except Exception as e:  # never leave tasks waiting on a thread that is gone
            self._break(f"the rollout pool failed: {type(e).__name__}: {e}")
            with self._lock:
                held = [p.task for p in self._procs if p.task is not None]
            for task in held:
                task[2](self.broken)

    def _receive(self, proc: _Process) -> None:
        """The answer of `proc` (readable), or its death."""
        try:
            status, value = proc.conn.recv()
        except (EOFError, OSError):
            self._died(proc)
            return
        if proc.task is None:  # pragma: no cover - an idle process never writes
            return
        _, on_done, on_error = proc.task
        proc.task = None
        self._deaths_in_a_row = 0
        if status == "ok":
            on_done(value)
        else:
            on_error(f"rollout process {proc.pid} failed: {value}")

    def _dispatch(self) -> None:
        with self._lock:
            idle = [p for p in self._procs if p.task is None]
        for proc in idle:
            with self._lock:
                if not self._queue:
                    return
                task = self._queue.popleft()
            proc.task = task
            try:
                proc.conn.send(task[0])
            except OSError:
                self._died(proc)

    def _died(self, proc: _Process) -> None:
        """A rollout process is gone: its task fails, a new fork takes its place."""
        try:
            proc.conn.close()
        except OSError:
            pass
        try:
            how = self._wait_status(proc.pid)
        except OSError:
            how = "ended"
        task, proc.task = proc.task, None
        with self._lock:
            self._procs = [p for p in self._procs if p is not proc]
            closing = self._closing
        message = f"rollout process {proc.pid} died ({how})"
        self._on_death(proc.pid, how)
        if not closing and not self.broken:
            self._deaths_in_a_row += 1
            try:
                if self._deaths_in_a_row > _MAX_DEATHS_IN_A_ROW_PER_PROCESS * self.processes:
                    raise OSError(f"{self._deaths_in_a_row} rollout processes died in a row "
                                  "without completing a task")
                replacement = self._spawn()
                with self._lock:
                    self._procs.append(replacement)
                self.replaced += 1
            except OSError as e:
                self._break(f"{message}, and no new one can be started ({e})")
        if task is not None:
            task[2](f"{message}; the worker goes on with a new process")

    def _break(self, why: str) -> None:
        with self._lock:
            if self.broken:
                return
            self.broken = why
            queued = list(self._queue)
            self._queue.clear()
        for _, _, on_error in queued:
            on_error(why)

    # ------------------------------------------------------------ the end

    def close(self, timeout: float = 5.0) -> None:
        """Ends every process for good: SIGKILLs the rollout processes, ends the
        zygote (its socket closes) and reaps it; tasks not done fail."""
        with self._lock:
            if self._closing:
                return
            self._closing = True
            procs = list(self._procs)
            queued = list(self._queue)
            self._queue.clear()
        try:
            os.write(self._wake_w, b"x")
        except OSError:  # the loop is gone already (its end closed the pipe's read end)
            pass
        for proc in procs:
            try:
                os.kill(proc.pid, signal.SIGKILL)
            except OSError:
                pass
        self._thread.join(timeout)
        try:
            self._control.close()  # the zygote kills and reaps what is left, then exits
        except OSError:
            pass
        deadline = time.monotonic() + timeout
        while True:
            try:
                pid, _ = os.waitpid(self.zygote_pid, os.WNOHANG)
            except ChildProcessError:
                break
            if pid != 0:
                break
            if time.monotonic() > deadline:
                os.kill(self.zygote_pid, signal.SIGKILL)
                os.waitpid(self.zygote_pid, 0)
                break
            time.sleep(0.001)
        for proc in procs:
            try:
                proc.conn.close()
            except OSError:
                pass
        for _, _, on_error in queued:
            on_error("the pool is closing")
