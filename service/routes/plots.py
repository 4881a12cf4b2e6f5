"""/sweeps/{id}/plots/{kind}.png: the paper's four figures and the excess figure."""
from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response

from service.deps import RecordDep, StoreDep, SweepsDep
from service.errors import InvalidRequest
from service.plots import KINDS, SelectionError, render_png, save_plot
from service.routes.sweeps import _problems
from storage.registry import TERMINAL

router = APIRouter(prefix="/sweeps/{sweep_id}/plots", tags=["plots"])

Kind = Literal[KINDS]


@router.get("/{kind}.png", response_class=Response, responses={
    200: {"content": {"image/png": {}}, "description": "the figure"},
    **_problems(401, 404, 422)})
def plot(
    record: RecordDep,
    store: StoreDep,
    sweeps: SweepsDep,
    kind: Kind,
    system: Annotated[str | None, Query(description="a system label")] = None,
    theta: Annotated[float | None, Query(description="for value: the cell nearest this theta")] = None,
) -> Response:
    """A figure of the sweep's finished cells (a running sweep can be plotted)."""
    # Figures of a sweep that has ended never change: drawn once, then read from disk.
    cached = None
    if record.status in TERMINAL and system is None and theta is None:
        cached = sweeps.root.plots_dir(record.id) / f"{kind}.png"
        if cached.is_file():
            return Response(cached.read_bytes(), media_type="image/png")
    try:
        dataset = store.open()
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            return Response(save_plot(dataset, kind, cached).read_bytes(), media_type="image/png")
        png = render_png(dataset, kind, system=system, theta=theta)
    except SelectionError as error:
        raise InvalidRequest(str(error), [(f"query.{error.field}", str(error))]) from None
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-cache"})
