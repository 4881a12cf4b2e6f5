"""How a sweep ends, in words both the coordinator and the pages use: its outcome, its
progress, and the errors of its cells and of its channel.

A failed cell and a failed channel are each recorded as one entry of a sweep's errors,
a plain dict, so that the registry and the store keep them as JSON: a cell's
``{"system", "theta", "error"}`` (``"rate"`` for ``"theta"`` in a sweep by rate), the
channel's ``{"channel": True, "error": "channel: ..."}``. ``CellError`` and
``ChannelError`` are those entries typed: built by the coordinator, read back and
formatted by ``failure_reason``. This module imports no Dask, so the API's documents
(``service.schemas``) and pages format an error line without it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from service.sweepfile import SweepSpec

__all__ = ["SweepOutcome", "CellError", "ChannelError", "failure_reason", "outcome_reason", "channel_error",
           "is_cell_error", "is_channel_error", "progress_total", "REASONS_QUOTED"]


@dataclass(frozen=True)
class CellError:
    """The error of one failed cell: its system's label, its theta (or rate) and why.

    >>> CellError("a", "theta", 0.5, "value iteration: X").line()
    'system a, theta 0.5: value iteration: X'
    """

    system: str
    axis: str
    """The sweep's axis: "theta", or "rate" in a sweep by rate."""
    value: float
    error: str

    def entry(self) -> dict:
        """The entry of a sweep's errors (``SweepOutcome.errors``, the registry's)."""
        return {"system": self.system, self.axis: self.value, "error": self.error}

    @classmethod
    def of(cls, entry) -> CellError:
        """The cell error of an entry that ``is_cell_error``."""
        axis = "rate" if "rate" in entry else "theta"
        return cls(entry["system"], axis, entry[axis], entry["error"])

    def line(self) -> str:
        return f"system {self.system}, {self.axis} {self.value:.4g}: {self.error}"


@dataclass(frozen=True)
class ChannelError:
    """The error of a sweep's channel (the channel is not a cell).

    >>> ChannelError("WorkersError: Y").entry()
    {'channel': True, 'error': 'channel: WorkersError: Y'}
    """

    error: str

    def entry(self) -> dict:
        """The entry of a sweep's errors, its line under ``"error"``."""
        return {"channel": True, "error": f"channel: {self.error}"}


def channel_error(error: str) -> dict:
    """The entry of ``SweepOutcome.errors`` (and of the registry's errors) for a channel
    that failed with ``error``."""
    return ChannelError(error).entry()


def is_channel_error(error) -> bool:
    """Whether an entry of a sweep's errors is its channel's (``channel_error``)."""
    return isinstance(error, dict) and error.get("channel") is True


def is_cell_error(error) -> bool:
    """Whether an entry of a sweep's errors is a cell's (``CellError.entry``)."""
    return isinstance(error, dict) and "system" in error


@dataclass
class SweepOutcome:
    """How a run ended.

    Attributes
    ----------
    status : {"succeeded", "failed", "cancelled"}
        "failed" when any cell or the channel failed (the rest is stored).
    total, done, failed : int
        Cells in the sweep, finished (including earlier runs), failed in this run.
    errors : list of dict
        {"system", "theta", "error"} per failed cell ("rate" for "theta" in a sweep by rate);
        ``channel_error`` for the channel.
    reason : str or None
        Why a failed run failed, in one line (``failure_reason``, and the channel's
        error); None otherwise.
    seconds : float
        Wall time of this run.
    compute_seconds : float
        Summed time of the cells (and the channel) computed in this run.
    channel : {None, "done", "failed", "pending"}
        None for a sweep without a channel; "done" once it is stored (by this run or an
        earlier one), "pending" when the run stopped before it finished.
    """

    status: str
    total: int
    done: int
    failed: int
    errors: list = field(default_factory=list)
    seconds: float = 0.0
    compute_seconds: float = 0.0
    reason: str | None = None
    channel: str | None = None

    @property
    def progress(self) -> tuple[int, int, int]:
        """(done, total, failed) as ``run``'s progress counts them: each cell is one unit of
        work, and the channel one more (``progress_total``)."""
        if self.channel is None:
            return self.done, self.total, self.failed
        return self.done + (self.channel == "done"), self.total + 1, self.failed + (self.channel == "failed")

    @property
    def complete(self) -> bool:
        """Every cell done, and the channel when the sweep has one."""
        return self.done == self.total and self.channel in (None, "done")


def progress_total(spec: SweepSpec) -> int:
    """The units of work a sweep's progress counts: one per cell, and one for its channel."""
    return len(spec.systems) * len(spec.thetas) + (spec.channel is not None)


REASONS_QUOTED = 3
"""Failed cells whose errors a failed sweep's reason quotes."""


def failure_reason(failed: int, total: int, errors: list) -> str:
    """One line for a failed sweep: how many of its cells failed, of how many, with the
    first reasons; then the channel's error, when it failed (the channel is not a cell).

    >>> failure_reason(2, 4, [{"system": "a", "theta": 0.5, "error": "value iteration: X"}])
    '2 of 4 cells failed; system a, theta 0.5: value iteration: X; and 1 more'
    >>> failure_reason(0, 4, [channel_error("WorkersError: Y")])
    'channel: WorkersError: Y'
    """
    parts = []
    if failed:
        quoted = [CellError.of(e).line() for e in errors if is_cell_error(e)][:REASONS_QUOTED]
        parts = [f"{failed} of {total} cells failed", *quoted]
        if failed > len(quoted):  # counted, not listed: the registry keeps the first errors only
            parts.append(f"and {failed - len(quoted)} more")
    return "; ".join(parts + [e["error"] for e in errors if is_channel_error(e)])


def outcome_reason(outcome: SweepOutcome) -> str:
    """``SweepOutcome.reason`` of a failed run: ``failure_reason`` of its cells and channel."""
    parts = [failure_reason(outcome.total - outcome.done, outcome.total, outcome.errors)]
    if outcome.channel == "pending":
        parts.append("the channel was not computed")
    return "; ".join(part for part in parts if part)
