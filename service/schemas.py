"""The JSON documents of the REST API (what OpenAPI at /docs shows)."""
from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, Field

from storage import SweepRecord
from storage.registry import STATUSES

__all__ = ["Status", "ProgressOut", "SweepSummary", "SweepOut", "SweepPage", "VariableInfo",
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
        "Why a failed sweep failed, in one line: how many cells of how many failed and the "
        "first reasons, or what stopped it (the first of ``errors``); null unless failed."))

    @classmethod
    def of(cls, record: SweepRecord) -> SweepSummary:
        fields = record.to_dict()
        seconds = None
        if record.started_at is not None:
            finished = record.finished_at or datetime.now(record.started_at.tzinfo)
            seconds = (finished - record.started_at).total_seconds()
        error = None
        if record.status == "failed" and record.errors:
            first = record.errors[0]
            error = str(first.get("error", first) if isinstance(first, dict) else first)
        return cls(**{name: fields[name] for name in cls.model_fields if name in fields},
                   seconds=seconds, error=error)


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
    dask: dict[str, Any]
    sweeps: dict[str, int]
