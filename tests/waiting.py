"""Waits in the tests: on the condition awaited, with deadlines scaled to the work and the load.

Each deadline starts from what the work takes on a quiet machine (``quiet_seconds``, e.g.
``sweep_seconds(cells)``). ``allow`` multiplies it by SLACK, and by the machine's load per
core when that is above 1: beside other test runs on a shared machine, every process runs
that many times slower. A deadline only ends a wait that would otherwise hang, so it errs
long; a wait on a condition returns as soon as it holds.
"""
from __future__ import annotations

import os
import time

SLACK = 10.0
"""How many times its quiet duration any work may take on an idle machine."""

START_SECONDS = 6.0
"""A process that imports the stack and starts a cluster or a server, generously, on a
quiet machine (measured: `voi-sweep serve` answers /health after 2.7 s)."""

CELL_SECONDS = 1.0
"""One cell of the tests' tiny sweeps, generously, with its share of the system tasks, on
a quiet machine (measured: 4 cells in 3.2 s, 15 in 5.6 s on a one-worker server)."""


def slowdown() -> float:
    """The last minute's load average per core, at least 1."""
    return max(1.0, os.getloadavg()[0] / len(os.sched_getaffinity(0)))


def allow(quiet_seconds: float) -> float:
    """Seconds to allow, on this machine now, for what takes ``quiet_seconds`` on a quiet one."""
    return SLACK * quiet_seconds * slowdown()


def sweep_seconds(cells: int) -> float:
    """What a sweep of ``cells`` of the tests' tiny cells takes on a quiet machine, start included."""
    return START_SECONDS + cells * CELL_SECONDS


def wait_for(condition, what: str, quiet_seconds: float = 6.0, interval: float = 0.1):
    """Poll ``condition`` until it returns something truthy, and return that.

    Raises TimeoutError after ``allow(quiet_seconds)``; the load is read again at each
    poll, so a load that rises during the wait lengthens it.
    """
    started, limit = time.monotonic(), allow(quiet_seconds)
    while True:
        value = condition()
        if value:
            return value
        limit = max(limit, allow(quiet_seconds))
        if time.monotonic() - started > limit:
            raise TimeoutError(f"timed out after {limit:.0f} s waiting for {what}")
        time.sleep(interval)
