"""Stopping work in flight: a cancelled sweep, or a cell over its time limit.

The task layer (``workers.tasks``) wraps a cell, or the channel, in ``watching(watch)``;
the long loops of the numerics (value iteration's iterations, the Monte Carlo's steps
and blocks, the channel's simulation) call ``checkpoint()`` between two of their
iterations. ``checkpoint`` costs a context-variable read when nothing is watched, and a
clock read when something is; it raises ``Cancelled`` or ``TimeLimitExceeded`` when the
work should stop. Outside ``watching`` (a library call of ``solve``) it does nothing.
"""
from __future__ import annotations

import contextlib
import contextvars
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from workers.errors import WorkersError

__all__ = ["Stopped", "Cancelled", "TimeLimitExceeded", "Watch", "watching", "checkpoint"]

POLL_SECONDS = 0.25
"""How often a watched loop asks whether its sweep was cancelled (a round trip to the
Dask scheduler): the work stops within this, plus one iteration."""


class Stopped(WorkersError):
    """Work stopped before it finished: cancelled, or over its time limit."""


class Cancelled(Stopped):
    """The sweep was cancelled while this work ran."""


class TimeLimitExceeded(Stopped):
    """The work ran longer than its time limit (the message names the limit)."""


@dataclass
class Watch:
    """What a task watches while it works.

    Attributes
    ----------
    cancelled : callable() -> bool, optional
        Whether the sweep was cancelled; asked at most every ``POLL_SECONDS`` (over the
        cells of a batch too). It must pickle: it travels with the task.
    seconds : float, optional
        The time limit of one cell (and of the channel); None for none.
    setting : str
        The setting ``seconds`` comes from, as a refusal names it.
    """

    cancelled: Callable[[], bool] | None = None
    seconds: float | None = None
    setting: str = "VOI_SWEEP_CELL_SECONDS"
    _next_poll: float = field(default=0.0, repr=False, compare=False)
    _seen: bool = field(default=False, repr=False, compare=False)

    def is_cancelled(self) -> bool:
        """Whether the sweep was cancelled, as last asked (a failed question counts as not)."""
        if self.cancelled is None or self._seen:
            return self._seen
        now = time.monotonic()
        if now < self._next_poll:
            return False
        self._next_poll = now + POLL_SECONDS
        try:
            self._seen = bool(self.cancelled())
        except Exception:  # noqa: BLE001 - a lost scheduler: the coordinator sees that itself
            pass
        return self._seen


class _Check:
    def __init__(self, watch: Watch):
        self.watch = watch
        self.deadline = None if watch.seconds is None else time.monotonic() + watch.seconds

    def __call__(self) -> None:
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise TimeLimitExceeded(f"stopped after {self.watch.seconds:g} s, the time limit of a cell "
                                    f"({self.watch.setting})")
        if self.watch.is_cancelled():
            raise Cancelled("the sweep was cancelled")


_current: contextvars.ContextVar[_Check | None] = contextvars.ContextVar("voi_sweep_stop", default=None)


@contextlib.contextmanager
def watching(watch: Watch | None):
    """Within this block, ``checkpoint()`` raises when ``watch`` says to stop (its time
    limit counts from here)."""
    if watch is None:
        yield
        return
    token = _current.set(_Check(watch))
    try:
        yield
    finally:
        _current.reset(token)


def checkpoint() -> None:
    """Raise ``Cancelled`` or ``TimeLimitExceeded`` if the watched work should stop."""
    check = _current.get()
    if check is not None:
        check()
