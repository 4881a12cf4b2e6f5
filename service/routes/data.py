"""A sweep's results: dataset info, variable selections, the Zarr keys, a NetCDF download.

Everything here can be read while the sweep runs: cells not yet done hold fill values.
"""
from __future__ import annotations

import math
import os
import tempfile
from typing import Annotated, Any, Literal

import numpy as np
import xarray as xr
from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask

from service.deps import RecordDep, StoreDep, SweepsDep
from service.errors import InvalidRequest, NotFound
from service.routes.sweeps import _problems
from service.schemas import DataOut, DatasetInfo, VariableInfo
from storage.dataset import SIZES, parameter_names, unpadded
from storage.names import CHANNEL_DIMS

router = APIRouter(prefix="/sweeps/{sweep_id}", tags=["data"])

# Dims selected by label (system, policy, channel_policy), by nearest value (theta,
# budget), by value (slots: the slot count m), or by position.
_BY_LABEL = ("system", "policy", "channel_policy")
_NEAREST = ("theta", "budget")
_INDEX_DIMS = ("k", "row", "col", "g0", "g1", "g2", "g3")
_COORDS = ("system", "theta", "policy", *CHANNEL_DIMS, *_INDEX_DIMS)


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


def _positions(dataset: xr.Dataset, dim: str, values: list[str]) -> list[int]:
    """Positions along ``dim`` of the requested labels, theta values or indices."""
    size = dataset.sizes[dim]
    positions = []
    for value in values:
        if dim in _BY_LABEL:
            labels = [str(label) for label in dataset[dim].values]
            if value not in labels:
                raise InvalidRequest(f"{dim}: {value!r} is not a {dim} of this sweep",
                                     [(f"query.{dim}", f"{value!r} is not one of {labels}")])
            positions.append(labels.index(value))
        elif dim in _NEAREST:
            number = _finite_number(dim, value)
            positions.append(int(np.abs(dataset[dim].values - number).argmin()))
        elif dim == "slots":
            counts = [int(count) for count in dataset["slots"].values]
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


def _nearest_systems(dataset: xr.Dataset, name: str, values: list[str]) -> np.ndarray:
    """Which systems have, for parameter ``name``, the value nearest each one asked for."""
    have = np.asarray(dataset[name].values, dtype=float)
    choices = np.unique(have[np.isfinite(have)])
    mask = np.zeros(have.shape, dtype=bool)
    for value in values:
        number = _finite_number(name, value)
        if choices.size:
            mask |= have == choices[np.abs(choices - number).argmin()]
    return mask


def _selected(request: Request, store: StoreDep, variable: str) -> xr.DataArray:
    dataset = store.lazy()
    if variable not in dataset.variables:
        raise InvalidRequest(
            f"variable: {variable!r} is not a variable of this dataset",
            [("path.variable", f"{variable!r} is not one of {sorted(map(str, dataset.variables))}")])
    dims = dataset[variable].dims
    parameters = parameter_names(dataset)
    requested: dict[str, list[str]] = {}
    by_parameter: dict[str, list[str]] = {}
    unknown = []
    for key, value in request.query_params.multi_items():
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
        positions = _positions(dataset, dim, values)
        indexers[dim] = positions[0] if len(positions) == 1 else positions
    if by_parameter:
        indexers["system"] = _systems_by_parameter(dataset, by_parameter, parameters,
                                                   indexers.get("system"))
    return store.read(variable, indexers)


def _systems_by_parameter(dataset: xr.Dataset, by_parameter: dict[str, list[str]],
                          parameters: list[str], system: Any) -> Any:
    """Positions along system of the systems whose parameters match, nearest per value.

    Intersected with ``system=`` when that is given too. One position (the dim dropped)
    when every parameter got one value and one system matches, as ``sel`` does with
    ``storage.dataset.ParameterIndex``; a list otherwise.
    """
    mask = np.ones(dataset.sizes["system"], dtype=bool)
    for name, values in by_parameter.items():
        mask &= _nearest_systems(dataset, name, values)
    if system is not None:
        chosen = np.zeros_like(mask)
        chosen[system] = True
        mask &= chosen
    positions = np.flatnonzero(mask).tolist()
    if not positions:
        asked = "&".join(f"{name}={value}" for name, values in by_parameter.items() for value in values)
        raise InvalidRequest(f"no system of this sweep matches {asked}",
                             [(f"query.{name}", f"no system matches {asked}") for name in by_parameter])
    single = all(len(values) == 1 for values in by_parameter.values())
    if single and len(by_parameter) == len(parameters) and len(positions) == 1:
        return positions[0]
    return positions


def _jsonable(values: np.ndarray) -> Any:
    if values.dtype.kind == "f":
        return np.where(np.isfinite(values), values, None).tolist()
    return values.tolist()


@router.get("/data/{variable}", response_model=DataOut, responses={
    200: {"content": {"text/csv": {}}, "description": "JSON, or CSV with format=csv"},
    **_problems(401, 404, 422)})
def data(
    request: Request,
    store: StoreDep,
    variable: str,
    system: Annotated[list[str] | None, Query(description="system labels")] = None,
    theta: Annotated[list[float] | None, Query(description="theta values, nearest")] = None,
    policy: Annotated[list[str] | None, Query(description="policy names")] = None,
    k: Annotated[list[int] | None, Query(description="curve point positions")] = None,
    row: Annotated[list[int] | None, Query(description="matrix row positions")] = None,
    col: Annotated[list[int] | None, Query(description="matrix column positions")] = None,
    g0: Annotated[list[int] | None, Query(description="grid positions along g0")] = None,
    g1: Annotated[list[int] | None, Query(description="grid positions along g1")] = None,
    g2: Annotated[list[int] | None, Query(description="grid positions along g2")] = None,
    g3: Annotated[list[int] | None, Query(description="grid positions along g3 (n = 4)")] = None,
    budget: Annotated[list[float] | None, Query(description="channel budgets, nearest")] = None,
    slots: Annotated[list[int] | None, Query(description="channel slot counts m")] = None,
    channel_policy: Annotated[list[str] | None, Query(description="channel scheduler names")] = None,
    format: Literal["json", "csv"] = "json",
):
    """One variable's values with their coordinates; select by query
    (``system=paper&theta=0.2&policy=voi``; theta nearest; a channel's
    ``slots=1&channel_policy=voi_index``, budget nearest). A sweep with templates is
    also selected by plant parameter, nearest like theta (``a=1.3&w=0.001``): the
    systems whose values are nearest. Cells not done are null. The grid dims are the
    dataset's own, ``g0`` .. ``g{n-1}``, selected by position like ``k``. One system
    selected comes in its own shape: without the grid dims it lacks and the matrix padding
    of larger systems (``storage.dataset.unpadded``)."""
    # The typed parameters above document the query and refuse malformed values; the
    # selection reads the query itself, so that it can refuse dims the variable lacks.
    selected = unpadded(_selected(request, store, variable))
    if format == "csv":
        # a selected label stays a column, so that every row says which cell it is
        scalars = [name for name in selected.coords if name in _COORDS and selected[name].ndim == 0]
        # the systems' sizes say nothing of which value a row holds: the columns stay as before them
        frame = selected.drop_vars(list(SIZES), errors="ignore").expand_dims(scalars).to_dataframe(name=variable)
        return Response(frame.to_csv(), media_type="text/csv")
    coords = {name: _jsonable(np.asarray(coordinate.values))
              for name, coordinate in selected.coords.items()}
    coord_dims = {name: list(coordinate.dims) for name, coordinate in selected.coords.items()}
    return DataOut(variable=variable, dims=list(selected.dims), coords=coords, coord_dims=coord_dims,
                   values=_jsonable(np.asarray(selected.values)), attrs=dict(selected.attrs))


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
