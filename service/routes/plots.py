"""/sweeps/{id}/plots/{kind}.png: the paper's four figures, the excess figure, for a
sweep with templates the figures against its plant parameters (parameter, heatmap), and
for a sweep whose loops share a channel the channel figure (and, with ``joint``, the joint
law's)."""
from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request, Response

from service.deps import RecordDep, StoreDep, SweepsDep
from service.errors import InvalidRequest
from service.figures import KINDS, SelectionError, figure_name, render_png
from storage.dataset import parameter_names
from service.routes.sweeps import _problems
from storage.registry import TERMINAL

router = APIRouter(prefix="/sweeps/{sweep_id}/plots", tags=["plots"])

Kind = Literal[KINDS]


@router.get("/{kind}.png", response_class=Response, responses={
    200: {"content": {"image/png": {}}, "description": "the figure"},
    **_problems(401, 404, 422)})
def plot(
    request: Request,
    record: RecordDep,
    store: StoreDep,
    sweeps: SweepsDep,
    kind: Kind,
    system: Annotated[str | None, Query(description="a system label")] = None,
    theta: Annotated[float | None, Query(
        description="value: the cell nearest this theta; parameter, heatmap: the theta nearest; "
                    "joint: 0 only (its stored law)")] = None,
    parameter: Annotated[list[str] | None, Query(
        description="parameter: the plant parameter on the x axis; heatmap: two, x then y")] = None,
    policy: Annotated[str | None, Query(description="heatmap: the law whose excess is drawn")] = None,
) -> Response:
    """A figure of the sweep's finished cells (a running sweep can be plotted).

    For ``parameter`` and ``heatmap``, any other plant parameter may be held at a value
    by its name (``w=0.001``, nearest); those kinds need a sweep with templates, and
    ``channel`` a sweep with a channel, ``joint`` one with ``"joint": true`` (422
    otherwise)."""
    selection = {name: value for name, value in (
        ("system", system), ("theta", theta), ("policy", policy)) if value is not None}
    if parameter is not None:
        selection["parameter"] = parameter[0] if len(parameter) == 1 else parameter
    # Other keys name plant parameters held fixed; the rest (the page's cache-busting
    # ``drawn``) are ignored, as they always were.
    extra = [key for key in request.query_params if key not in ("system", "theta", "parameter", "policy")]
    if extra:
        names = parameter_names(store.lazy())
        held = {key: request.query_params[key] for key in extra if key in names}
        if held:
            selection["at"] = held
    # Figures of a sweep that has ended, and whose coordinator has stopped writing, never
    # change until it is retried: drawn once, then kept in the root under the time it
    # ended, which a retried sweep ends with anew.
    name = None
    if record.status in TERMINAL and record.finished_at is not None and not sweeps.writing(record.id):
        try:
            name = figure_name(store.lazy(), kind, **selection)
        except SelectionError as error:
            raise _refusal(error) from None
    version = record.finished_at.strftime("%Y%m%dT%H%M%S%fZ") if name else None
    if name:
        png = sweeps.root.figure(record.id, name, version)
        if png is not None:
            return Response(png, media_type="image/png")
    try:
        png = render_png(store.open(), kind, **selection)
    except SelectionError as error:
        raise _refusal(error) from None
    if name:
        sweeps.root.save_figure(record.id, name, version, png)
        return Response(png, media_type="image/png")
    return Response(png, media_type="image/png", headers={"Cache-Control": "no-cache"})


def _refusal(error: SelectionError) -> InvalidRequest:
    return InvalidRequest(str(error), [(f"query.{error.field}", str(error))])
