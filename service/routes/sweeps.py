"""/sweeps: submit, list, inspect, cancel, retry and purge sweeps."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response

from service.deps import BodyDep, RecordDep, RegistryDep, SweepsDep
from service.errors import Problem
from service.schemas import Status, SweepOut, SweepPage, SweepSummary
from workers.spec import SweepSpec

router = APIRouter(prefix="/sweeps", tags=["sweeps"])

_SWEEP_FILE = {
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": SweepSpec.model_json_schema(
            ref_template="#/components/schemas/{model}")}},
    },
}


def _problems(*statuses: int) -> dict:
    return {status: {"model": Problem, "content": {"application/problem+json": {}}}
            for status in statuses}


@router.post("", status_code=202, response_model=SweepOut, openapi_extra=_SWEEP_FILE,
             responses=_problems(401, 413, 415, 422, 507))
def submit(body: BodyDep, sweeps: SweepsDep, response: Response) -> SweepOut:
    """Validate a sweep file, store it and schedule it; 202 with its Location."""
    record = sweeps.submit(body)
    response.headers["Location"] = f"/sweeps/{record.id}"
    return SweepOut.of(record)


@router.get("", response_model=SweepPage, responses=_problems(401, 422))
def list_sweeps(
    registry: RegistryDep,
    status: Annotated[Status | None, Query(description="only sweeps with this status")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
    offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
) -> SweepPage:
    """Sweeps, newest first, a page at a time."""
    records = registry.list(status=status, limit=limit, offset=offset)
    return SweepPage(sweeps=[SweepSummary.of(r) for r in records],
                     total=registry.count(status=status), limit=limit, offset=offset)


@router.get("/{sweep_id}", response_model=SweepOut, responses=_problems(401, 404, 422))
def get_sweep(record: RecordDep) -> SweepOut:
    """Status, progress, timings, errors and the sweep file.

    ``status`` is queued, running, succeeded, failed or cancelled. A sweep succeeds only
    when every cell is done. If any cell fails (its value iteration or its Monte Carlo
    raised, or its task was lost), the sweep ends **failed**: ``progress.failed`` counts
    those cells, ``error`` says in one line how many cells of how many failed and the first
    reasons (or what stopped the sweep: the scheduler, the disk), and ``errors`` lists each
    failed cell (system, theta, error).
    The finished cells stay readable, and ``POST /sweeps/{id}/retry`` computes only the
    cells not done.
    """
    return SweepOut.of(record)


@router.delete("/{sweep_id}", response_model=SweepOut, responses={
    204: {"description": "purged: the sweep and its data are deleted"},
    **_problems(401, 404, 409, 422)})
def cancel(record: RecordDep, sweeps: SweepsDep,
           purge: Annotated[bool, Query(description="also delete the sweep and its data")] = False):
    """Cancel a queued or running sweep (409 if it has ended); ``purge`` deletes it all."""
    if purge:
        sweeps.purge(record.id)
        return Response(status_code=204)
    return SweepOut.of(sweeps.cancel(record.id))


@router.post("/{sweep_id}/retry", status_code=202, response_model=SweepOut,
             responses=_problems(401, 404, 409, 422))
def retry(record: RecordDep, sweeps: SweepsDep, response: Response) -> SweepOut:
    """Queue a failed or cancelled sweep again (409 otherwise); it resumes from its store,
    keeping every finished cell."""
    retried = sweeps.retry(record.id)
    response.headers["Location"] = f"/sweeps/{record.id}"
    return SweepOut.of(retried)
