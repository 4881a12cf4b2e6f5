"""The JSON documents of the REST API (what OpenAPI at /docs shows)."""
from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

from service.outcomes import failure_reason, is_cell_error, is_channel_error
from storage import SweepRecord
from storage.registry import STATUSES, Progress

__all__ = ["cell_progress", "Status", "ProgressOut", "SweepSummary", "SweepOut", "SweepPage", "VariableInfo",
           "DatasetInfo", "Health", "DataOut"]

Status = Literal[STATUSES]


class ProgressOut(BaseModel):
    done: int
    total: int
    failed: int


class SweepSummary(BaseModel):
    """A sweep in a list: everything but the sweep file."""

    id: str
    name: str | None
    status: Status
    progress: ProgressOut
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    seconds: float | None
    """Seconds from start to finish (or to now, while it runs)."""
    error: str | None = Field(default=None, description=(
        "Why a failed sweep failed, in one line: what stopped it (the scheduler, the disk), "
        "else how many cells of how many failed and the first reasons; null unless failed."))

    @classmethod
    def of(cls, record: SweepRecord) -> SweepSummary:
        fields = record.to_dict()
        seconds = None
        if record.started_at is not None:
            finished = record.finished_at or datetime.now(record.started_at.tzinfo)
            seconds = (finished - record.started_at).total_seconds()
        return cls(**{name: fields[name] for name in cls.model_fields if name in fields},
                   seconds=seconds, error=_reason(record))


def _reason(record: SweepRecord) -> str | None:
    """``SweepSummary.error``: an error of the sweep as a whole (one of neither a cell nor
    the channel: the scheduler, the disk), else ``failure_reason`` of its failed cells and
    channel."""
    if record.status != "failed":
        return None
    whole = [error for error in record.errors
             if not (is_cell_error(error) or is_channel_error(error))]
    if whole:
        return str(whole[0].get("error", whole[0]) if isinstance(whole[0], dict) else whole[0])
    cells = cell_progress(record)
    return failure_reason(cells.failed, cells.total, record.errors)


def cell_progress(record: SweepRecord, channel_done: bool = False) -> Progress:
    """The progress of the record's cells alone: a sweep's progress counts its channel as
    one unit of work more (``service.outcomes.progress_total``), done once ``channel_done``
    (the store's flag, which the record lacks), failed once its error is recorded."""
    progress, channel = record.progress, record.sweep.get("channel") is not None
    channel_failed = any(is_channel_error(error) for error in record.errors)
    return Progress(done=progress.done - (channel and channel_done), total=progress.total - channel,
                    failed=progress.failed - channel_failed)


class SweepOut(SweepSummary):
    """A sweep with its errors and the sweep file as sent."""

    errors: list[Any]
    sweep: dict[str, Any]


class SweepPage(BaseModel):
    sweeps: list[SweepSummary]
    total: int
    limit: int
    offset: int


class VariableInfo(BaseModel):
    dims: list[str]
    shape: list[int]
    dtype: str
    attrs: dict[str, Any]


class DatasetInfo(BaseModel):
    """Like xpublish's /info: dims, coordinates, variables and attributes."""

    dims: dict[str, int]
    coords: dict[str, VariableInfo]
    data_vars: dict[str, VariableInfo]
    attrs: dict[str, Any]
    done: int
    total: int


class DataOut(BaseModel):
    """One variable's selected values, with the coordinates of what is left."""

    variable: str
    dims: list[str]
    coords: dict[str, Any]
    coord_dims: dict[str, list[str]] = Field(
        default_factory=dict, description="each coordinate's dims ([] for a scalar)")
    values: Any
    attrs: dict[str, Any]


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    dask: dict[str, Any] = Field(description=(
        "answering, workers, scheduler: the Dask cluster of this process; scheduler null for "
        "an embedded cluster not started, in a process that does not coordinate"))
    sweeps: dict[str, int] = Field(description=(
        "running: the data root's running sweeps (the same from every API process); max_running"))
    api: dict[str, Any] = Field(description=(
        "this API process: pid, whether it coordinates the sweeps (one of the "
        "`serve --workers N` processes does), and runs: the sweeps it runs (0 unless it coordinates)"))
