"""A sweep's results: dataset info, variable selections, the Zarr keys, a NetCDF download.

Everything here can be read while the sweep runs: cells not yet done hold fill values.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
import xarray as xr
from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field
from starlette.background import BackgroundTask

from service.deps import RecordDep, StoreDep, SweepId, SweepsDep, store_of
from service.errors import InvalidRequest, NotFound
from service.reads import Layout, Reads, orthogonal
from service.routes.sweeps import _problems
from service.schemas import DataOut, DatasetInfo, VariableInfo
from storage.dataset import SIZES, grid_axis, grid_dims, unpadded
from storage.names import CHANNEL_DIMS, JOINT_DIMS, POINTS, RATE, STATES
from storage.store import ResultStore

router = APIRouter(prefix="/sweeps/{sweep_id}", tags=["data"])

# Dims selected by label (system, policy, channel_policy), by nearest value (theta,
# rate in a sweep by rate, budget, the joint law's plane joint_s1 and joint_s2 in noise
# sd), by value (slots: the slot count m), or by position.
_BY_LABEL = ("system", "policy", "channel_policy")
_NEAREST = ("theta", RATE, "budget", *JOINT_DIMS)
_INDEX_DIMS = ("k", "row", "col", "g0", "g1", "g2", "g3")
_COORDS = ("system", "theta", RATE, "policy", *CHANNEL_DIMS, *JOINT_DIMS, *_INDEX_DIMS)


def _info(variable: xr.Variable | xr.DataArray) -> VariableInfo:
    return VariableInfo(dims=list(variable.dims), shape=list(variable.shape),
                        dtype=str(variable.dtype), attrs=dict(variable.attrs))


@router.get("/dataset", response_model=DatasetInfo, responses=_problems(401, 404, 422))
def dataset_info(store: StoreDep) -> DatasetInfo:
    """Dims, coordinates, variables and attributes (like xpublish's /info)."""
    dataset = store.lazy()
    done = store.read("done")
    return DatasetInfo(
        dims={name: int(size) for name, size in dataset.sizes.items()},
        coords={name: _info(variable) for name, variable in dataset.coords.items()},
        data_vars={name: _info(variable) for name, variable in dataset.data_vars.items()},
        attrs=dict(dataset.attrs), done=int(done.sum()), total=int(done.size),
    )


def _positions(layout: Layout, dim: str, values: list[str]) -> list[int]:
    """Positions along ``dim`` of the requested labels, theta values or indices."""
    size = layout.coords[dim].size
    positions = []
    for value in values:
        if dim in _BY_LABEL:
            labels = [str(label) for label in layout.coords[dim]]
            if value not in labels:
                raise InvalidRequest(f"{dim}: {value!r} is not a {dim} of this sweep",
                                     [(f"query.{dim}", f"{value!r} is not one of {labels}")])
            positions.append(labels.index(value))
        elif dim in _NEAREST:
            number = _finite_number(dim, value)
            positions.append(int(np.abs(layout.coords[dim] - number).argmin()))
        elif dim == "slots":
            counts = [int(count) for count in layout.coords["slots"]]
            if not (value.isdigit() and int(value) in counts):
                raise InvalidRequest(f"slots: {value!r} is not a slot count of this sweep",
                                     [("query.slots", f"{value!r} is not one of {counts}")])
            positions.append(counts.index(int(value)))
        else:
            if not (value.isdigit() and int(value) < size):
                raise InvalidRequest(f"{dim}: {value!r} is not a position in 0..{size - 1}",
                                     [(f"query.{dim}", f"not a position in 0..{size - 1}")])
            positions.append(int(value))
    return positions


def _finite_number(name: str, value: str) -> float:
    """The query value ``value`` of ``name`` as a finite float, else a 422 naming it."""
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not math.isfinite(number):
        raise InvalidRequest(f"{name}: not a finite number: {value!r}",
                             [(f"query.{name}", f"not a finite number: {value!r}")])
    return number


@dataclass(frozen=True)
class Selected:
    """One variable's selected values, with the coordinates of what is left.

    Attributes
    ----------
    variable : str
    dims : tuple of str
    values : ndarray
        Cells not done hold fill values (NaN, or False for a flag).
    coords : dict of str to (dims, ndarray)
        Every coordinate along the variable's dims, selected as the variable was (a
        dim selected by one position is left as a scalar coordinate, as ``isel`` does).
    attrs : dict
    """

    variable: str
    dims: tuple[str, ...]
    values: np.ndarray
    coords: dict[str, tuple[tuple[str, ...], np.ndarray]]
    attrs: dict

    def data_array(self) -> xr.DataArray:
        return xr.DataArray(self.values, dims=self.dims, coords=self.coords, attrs=self.attrs,
                            name=self.variable)


def select(store: ResultStore, reads: Reads, variable: str,
           query: list[tuple[str, str]], landed: Any = None) -> Selected:
    """The values of ``variable`` that the query's (key, value) pairs select.

    ``system`` and ``policy`` by label, ``theta`` (and ``rate``, ``budget``, ``joint_s1``,
    ``joint_s2``) nearest, ``slots`` by value, the other dims by position; a
    plant parameter (``a=1.3``) by ``storage.dataset.ParameterIndex``, nearest, as the
    client's ``index_parameters`` does. ``format`` is not a selection. ``landed``: as
    ``Reads.read`` takes it.

    Raises
    ------
    InvalidRequest
        Naming the query key and the reason: a variable, dim, label or parameter the
        sweep lacks, a value that is not a number or a position, no system that matches.
    """
    _, layout = reads.layout(store)
    if variable not in layout.dims:
        raise InvalidRequest(
            f"variable: {variable!r} is not a variable of this dataset",
            [("path.variable", f"{variable!r} is not one of {sorted(layout.dims)}")])
    dims = layout.dims[variable]
    parameters = layout.parameters
    requested: dict[str, list[str]] = {}
    by_parameter: dict[str, list[str]] = {}
    unknown = []
    for key, value in query:
        if key == "format":
            continue
        if key in parameters and "system" in dims:
            by_parameter.setdefault(key, []).append(value)
        elif key in dims:
            requested.setdefault(key, []).append(value)
        elif key not in unknown:
            unknown.append(key)
    if unknown:
        known = list(dims) + (parameters if "system" in dims else [])
        raise InvalidRequest(
            f"{', '.join(unknown)}: not {'a dimension or parameter' if parameters else 'a dimension'} "
            f"of {variable} (its dims: {list(dims)}"
            + (f"; parameters: {parameters})" if parameters else ")"),
            [(f"query.{key}", f"not one of {known}") for key in unknown])
    indexers: dict[str, Any] = {}
    for dim, values in requested.items():
        positions = _positions(layout, dim, values)
        indexers[dim] = positions[0] if len(positions) == 1 else positions
    if by_parameter:
        indexers["system"] = _systems_by_parameter(layout, by_parameter, indexers.get("system"))
    _check_axes(layout, variable, indexers.get("system"),
                ["query.system"] if "system" in requested else [f"query.{name}" for name in by_parameter])
    values = reads.read(store, variable, indexers, landed)
    coords = {}
    for name in layout.coords_of(variable):
        along = layout.dims[name]
        coords[name] = (tuple(d for d in along if not isinstance(indexers.get(d), int)),
                        orthogonal(layout.coords[name], along, indexers))
    return Selected(variable, tuple(d for d in dims if not isinstance(indexers.get(d), int)),
                    values, coords, layout.attrs[variable])


def _systems_by_parameter(layout: Layout, by_parameter: dict[str, list[str]], system: Any) -> Any:
    """Positions along system of the systems whose parameters match, nearest per value
    (``ParameterIndex.sel``).

    Intersected with ``system=`` when that is given too. One position (the dim dropped)
    when every parameter got one value and one system matches, as ``sel`` does; a list
    otherwise.
    """
    labels = {name: [_finite_number(name, value) for value in values]
              for name, values in by_parameter.items()}
    asked = "&".join(f"{name}={value}" for name, values in by_parameter.items() for value in values)
    try:
        chosen = np.atleast_1d(layout.index.sel(
            {name: numbers[0] if len(numbers) == 1 else numbers for name, numbers in labels.items()},
            method="nearest").dim_indexers["system"]).tolist()
    except KeyError:  # no system has a value of some parameter, or none has them all
        chosen = []
    if system is not None:
        within = set(np.atleast_1d(system).tolist())
        chosen = [position for position in chosen if position in within]
    if not chosen:
        raise InvalidRequest(f"no system of this sweep matches {asked}",
                             [(f"query.{name}", f"no system matches {asked}") for name in by_parameter])
    single = all(len(values) == 1 for values in by_parameter.values())
    if single and len(by_parameter) == len(layout.parameters) and len(chosen) == 1:
        return chosen[0]
    return chosen


def _check_axes(layout: Layout, variable: str, system: Any, fields: list[str]) -> None:
    """Refuse a variable along grid dims only, none of which the one system selected has
    (``grid_e1`` of a scalar beside a 2-state plant): it would be padding, NaN throughout.

    Raises
    ------
    InvalidRequest
        At ``fields`` (what selected the system), saying the system's n.
    """
    axes = [dim for dim in layout.dims[variable] if grid_axis(dim) is not None]
    if not (isinstance(system, int) and axes and STATES in layout.coords):
        return
    n = int(layout.coords[STATES][system])
    if min(map(grid_axis, axes)) >= n:
        reason = (f"system {str(layout.coords['system'][system])!r} has {n} state{'s' * (n != 1)}, "
                  f"on the grid dims {', '.join(grid_dims(n))}; {variable} is along {', '.join(axes)}")
        raise InvalidRequest(f"{variable}: {reason}", [(field, reason) for field in fields])


def _own_shape(selected: Selected) -> Selected:
    """One system selected in its own shape, without the padding of larger systems
    (``storage.dataset.unpadded``); as it is when nothing is padded, without xarray."""
    if "system" in selected.dims or not all(name in selected.coords for name in SIZES):
        return selected
    n, m, p = (int(selected.coords[name][1]) for name in SIZES)
    points = int(selected.coords[POINTS][1]) if POINTS in selected.coords else math.inf
    sizes = dict(zip(selected.dims, selected.values.shape))
    if (all(grid_axis(dim) is None or (grid_axis(dim) < n and sizes[dim] <= points) for dim in selected.dims)
            and all(sizes.get(dim, 0) <= max(n, m, p) for dim in ("row", "col"))):
        return selected
    array = unpadded(selected.data_array())
    return Selected(selected.variable, tuple(map(str, array.dims)), array.values,
                    {str(name): (tuple(map(str, c.dims)), np.asarray(c.values)) for name, c in array.coords.items()},
                    selected.attrs)


def _jsonable(values: np.ndarray) -> Any:
    """``values`` as JSON-ready lists, non-finite floats as None, element by element in C."""
    if values.dtype.kind == "f" and not np.isfinite(values).all():
        return np.where(np.isfinite(values), values, None).tolist()
    return values.tolist()


def _json(selected: Selected) -> bytes:
    """The ``DataOut`` document, encoded as FastAPI would (no per-element Python)."""
    document = {
        "variable": selected.variable, "dims": list(selected.dims),
        "coords": {name: _jsonable(values) for name, (_, values) in selected.coords.items()},
        "coord_dims": {name: list(dims) for name, (dims, _) in selected.coords.items()},
        "values": _jsonable(selected.values), "attrs": selected.attrs,
    }
    return json.dumps(document, ensure_ascii=False, allow_nan=False,
                      separators=(",", ":")).encode("utf-8")


class DataQuery(BaseModel):
    """The /data route's query, as one model: FastAPI documents and checks it in one
    validation (in paired runs 0.92-0.95 of the p50 of thirteen typed parameters). The
    selection reads the query itself, so that it can refuse dims the variable lacks."""

    system: list[str] | None = Field(None, description="system labels")
    theta: list[float] | None = Field(None, description="theta values, nearest")
    rate: list[float] | None = Field(None, description="target rates of a sweep by rate, nearest")
    policy: list[str] | None = Field(None, description="policy names")
    k: list[int] | None = Field(None, description="curve point positions")
    row: list[int] | None = Field(None, description="matrix row positions")
    col: list[int] | None = Field(None, description="matrix column positions")
    g0: list[int] | None = Field(None, description="grid positions along g0")
    g1: list[int] | None = Field(None, description="grid positions along g1")
    g2: list[int] | None = Field(None, description="grid positions along g2")
    g3: list[int] | None = Field(None, description="grid positions along g3 (n = 4)")
    budget: list[float] | None = Field(None, description="channel budgets, nearest")
    slots: list[int] | None = Field(None, description="channel slot counts m")
    channel_policy: list[str] | None = Field(None, description="channel scheduler names")
    joint_s1: list[float] | None = Field(None, description="loop 1's error on the joint law's plane, in sd of its "
                                                           "noise, nearest")
    joint_s2: list[float] | None = Field(None, description="loop 2's error on the joint law's plane, in sd of its "
                                                           "noise, nearest")
    format: Literal["json", "csv"] = "json"


@router.get("/data/{variable}", response_model=DataOut, responses={
    200: {"content": {"text/csv": {}}, "description": "JSON, or CSV with format=csv"},
    **_problems(401, 404, 422)})
async def data(request: Request, sweep_id: SweepId, variable: str,
               query: Annotated[DataQuery, Query()]):
    """One variable's values with their coordinates; select by query
    (``system=paper&theta=0.2&policy=voi``; theta nearest; a channel's
    ``slots=1&channel_policy=voi_index``, budget nearest; the joint law's plane
    ``joint_s1=0&joint_s2=2.5``, nearest, in sd of each loop's noise). A sweep with templates is
    also selected by plant parameter, nearest like theta (``a=1.3&w=0.001``): the
    systems whose values are nearest. Cells not done are null. The grid dims are the
    dataset's own, ``g0`` .. ``g{n-1}``, selected by position like ``k``. One system
    selected comes in its own shape: without the grid dims it lacks and the matrix padding
    of larger systems (``storage.dataset.unpadded``); a variable along those dims only
    (``grid_e1`` of a scalar) is refused."""
    # ``DataQuery`` documents the query and refuses malformed values. One hop to the thread pool for the record, the store and the selection: a hop per
    # dependency cost more than a kept selection does.
    return await run_in_threadpool(_answer, request, sweep_id, variable, query.format)


def _answer(request: Request, sweep_id: SweepId, variable: str, format: str) -> Response:
    record, store = store_of(request, sweep_id)
    # the record's count of done cells, read before the store: a cell done since changes it
    selected = _own_shape(select(store, request.app.state.reads, variable,
                                 request.query_params.multi_items(), record.progress.done))
    if format == "csv":
        # a selected label stays a column, so that every row says which cell it is
        array = selected.data_array()
        scalars = [name for name in array.coords if name in _COORDS and array[name].ndim == 0]
        # the systems' sizes say nothing of which value a row holds: the columns stay as before them
        frame = array.drop_vars([*SIZES, POINTS], errors="ignore").expand_dims(scalars).to_dataframe(name=variable)
        return Response(frame.to_csv(), media_type="text/csv")
    return Response(_json(selected), media_type="application/json")


@router.head("/zarr/{key:path}", include_in_schema=False)
@router.get("/zarr/{key:path}", responses={
    200: {"content": {"application/octet-stream": {}}, "description": "the key's bytes"},
    **_problems(401, 404, 422)})
def zarr_key(store: StoreDep, key: str) -> Response:
    """The store's keys byte for byte: ``xr.open_zarr(".../zarr", zarr_format=3,
    consolidated=True)`` reads the sweep over HTTP (404 for a key not written)."""
    try:
        content = store.read_key(key)
    except KeyError:
        raise NotFound(f"no key {key!r} in this sweep's store") from None
    media = "application/json" if key.rsplit("/", 1)[-1] == "zarr.json" else "application/octet-stream"
    return Response(content, media_type=media, headers={"Cache-Control": "no-cache"})


@router.get("/download", response_class=FileResponse, responses={
    200: {"content": {"application/x-netcdf": {}}, "description": "the dataset as NetCDF-4"},
    **_problems(401, 404, 422)})
def download(record: RecordDep, store: StoreDep, sweeps: SweepsDep) -> FileResponse:
    """The whole result as one NetCDF file (cells not done hold fill values)."""
    handle, path = tempfile.mkstemp(suffix=".nc", dir=sweeps.root.scratch_dir(record.id))
    os.close(handle)
    try:
        store.open().to_netcdf(path, engine="h5netcdf")
    except BaseException:
        os.unlink(path)
        raise
    name = f"{record.name or 'sweep'}-{record.id}.nc".replace("/", "-").replace('"', "")
    return FileResponse(path, media_type="application/x-netcdf", filename=name,
                        background=BackgroundTask(os.unlink, path))
