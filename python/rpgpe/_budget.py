"""The rollout budget (RolloutProblem.rollout_budget_ms) in the Python worker.

Two mechanisms enforce it, as the C++ worker does:

* cooperatively, in the rollout process: Rollout.run reads time.monotonic()
  after reset and after each step and stops an episode past its deadline
  (rpgpe/_environment.py); evaluate_range answers with ``budget_message``;
* for a step that never returns, in the parent: every rollout process writes
  the sample it starts and when into its row of a ``SampleTable`` (shared
  memory, forked with the pool), and the parent's watchdog kills a process
  whose sample has run past the budget plus ``BUDGET_GRACE_S`` and answers
  the chunk with the same error (rpgpe/_worker.py).

Not imported from rpgpe; rpgpe/_worker.py uses it.
"""

from __future__ import annotations

import os
import signal
import time
from typing import Any, Optional

__all__ = ["BUDGET_GRACE_S", "RESOURCE_EXHAUSTED", "SampleTable", "budget_message"]

RESOURCE_EXHAUSTED = 8  # google.rpc.Code of a rollout past its budget

# How long past its budget a sample may run before the parent kills its rollout
# process. The cooperative check (after each step) answers first for any step
# that returns within the grace, so the kill is kept for steps that hang; 1 s
# covers a loaded machine's scheduling delays and the watchdog's 50 ms poll.
BUDGET_GRACE_S = 1.0

_STARTED, _BUDGET_MS, _SLOT, _INDEX = range(4)  # the cells of one row
_CELLS = 4


def budget_message(env: str, test: bool, iteration: int, index: int, budget_ms: int) -> str:
    """RolloutBudgetExceeded's message (common/rollout.cc), byte for byte:
    every kind of worker answers an overrun with exactly this."""
    return (f"environment '{env}': sample {index} ({'test' if test else 'train'}, iteration "
            f"{iteration}) ran past its rollout budget of {budget_ms} ms (rollout_budget_ms)")


class SampleTable:
    """What each rollout process is running, in memory shared with the parent.

    One row per rollout process: (started, budget_ms, chunk slot, sample
    index), ``started`` a time.monotonic() value (CLOCK_MONOTONIC, the same
    clock in every process of the machine) and 0.0 while the process is
    between samples; plus the pid owning the row (0: free) and a lock per row.

    A rollout process claims a free row in its pool initializer (``claim``)
    and brackets each sample with ``begin`` and ``end``, each under the row's
    lock. The parent kills a process only under that lock and only while the
    row still shows the sample it judged (``kill``): the process is then inside
    the sample's own code (or waiting for the lock to end it), never inside the
    pool's queues, so killing it leaves every queue lock free and the pool
    usable. The killed process's row is freed for the process the pool forks
    in its place.

    Create it in the parent before forking the pool; ``claim``, ``begin`` and
    ``end`` run in rollout processes, ``overrun``, ``past_budget`` and
    ``kill`` in the parent.
    """

    def __init__(self, ctx: Any, rows: int) -> None:
        self.rows = rows
        self._cells = ctx.RawArray("d", rows * _CELLS)
        self._owners = ctx.RawArray("q", rows)
        self._locks = [ctx.Lock() for _ in range(rows)]
        self._claim = ctx.Lock()
        self._row = -1  # in a rollout process: the row it claimed

    # ------------------------------------------------------------ rollout processes

    def claim(self) -> None:
        """Takes a free row for this process (none free: its samples go unwatched)."""
        with self._claim:
            for k in range(self.rows):
                if self._owners[k] == 0:
                    self._owners[k] = os.getpid()
                    self._row = k
                    return
        self._row = -1

    def begin(self, slot: int, index: int, budget_ms: int) -> None:
        """Sample ``index`` of the chunk in cancel slot ``slot`` starts now."""
        k = self._row
        if k < 0:
            return
        base = k * _CELLS
        with self._locks[k]:
            self._cells[base + _BUDGET_MS] = float(budget_ms)
            self._cells[base + _SLOT] = float(slot)
            self._cells[base + _INDEX] = float(index)
            self._cells[base + _STARTED] = time.monotonic()

    def end(self) -> None:
        """The sample begun last has ended (returned or raised)."""
        k = self._row
        if k < 0:
            return
        with self._locks[k]:
            self._cells[k * _CELLS + _STARTED] = 0.0

    # ------------------------------------------------------------ the parent

    def _row_of(self, k: int) -> tuple[float, int, int, int]:
        base = k * _CELLS
        c = self._cells
        return c[base + _STARTED], int(c[base + _BUDGET_MS]), int(c[base + _SLOT]), \
            int(c[base + _INDEX])

    def overrun(self, now: float, grace: float) -> list[tuple[int, float, int, int]]:
        """(row, started, slot, index) of each sample with a budget that has been
        running longer than its budget plus ``grace`` seconds at ``now``."""
        out = []
        for k in range(self.rows):
            started, budget_ms, slot, index = self._row_of(k)
            if started > 0.0 and budget_ms > 0 and now - started > budget_ms / 1000.0 + grace:
                out.append((k, started, slot, index))
        return out

    def past_budget(self, slot: int, now: float) -> list[int]:
        """The indices of the samples of chunk ``slot`` running past their budget."""
        out = []
        for k in range(self.rows):
            started, budget_ms, s, index = self._row_of(k)
            if s == slot and started > 0.0 and budget_ms > 0 and \
                    now - started > budget_ms / 1000.0:
                out.append(index)
        return out

    def release(self, pid: int) -> None:
        """Frees the row of ``pid``, a rollout process that died (not by ``kill``),
        for the process forked in its place. A row whose lock the dead process held
        (it died inside ``begin`` or ``end``) stays taken: rows are twice the
        processes, so that its replacement still finds one."""
        for k in range(self.rows):
            if int(self._owners[k]) != pid:
                continue
            if self._locks[k].acquire(timeout=0.1):
                try:
                    self._owners[k] = 0
                    self._cells[k * _CELLS + _STARTED] = 0.0
                finally:
                    self._locks[k].release()

    def kill(self, k: int, started: float) -> Optional[int]:
        """SIGKILLs the process of row ``k`` if the row still shows the sample that
        started at ``started``, and frees the row; the pid killed, or None (the
        sample ended meanwhile, or its process is between a lock and a write:
        judge again at the next poll)."""
        lock = self._locks[k]
        if not lock.acquire(timeout=0.1):
            return None
        try:
            pid = int(self._owners[k])
            if self._cells[k * _CELLS + _STARTED] != started or pid == 0:
                return None
            # Freed first: the pool forks the replacement once this process is dead, and
            # that one must find the row free (it waits on the lock to use it).
            self._owners[k] = 0
            self._cells[k * _CELLS + _STARTED] = 0.0
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            return pid
        finally:
            lock.release()
