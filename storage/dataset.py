"""The dataset schema of docs/dataset.md: names, dims, fill values, the template.

One dataset holds a whole sweep. Its cells are (system, theta) pairs; everything a cell
produces sits in variables whose first two dims are ``system`` and ``theta``. A cell not
yet finished holds fill values: NaN for numbers, False for ``done`` and
``vi_converged``. Trust a cell's values only where ``done`` is True.

The grid axes
-------------
Each of the dims ``g0 .. g{n-1}`` has one fixed length G per sweep, chosen before the
sweep runs (``workers.settings.stored_points_per_dim``: the sweep's ``points_per_dim`` when
set, else a size from a point budget; with systems of different n, each dim as long as
the longest of theirs, see "Systems of different sizes"). A cell stores its grid functions on at most G
points per axis; a cell with fewer points is padded with NaN at the end of each axis,
and ``grid_e{i}`` holds the coordinates actually used (NaN in the padding). A cell whose
solver grid has more points must be resampled onto G points spanning its own box by
the task layer before it is written; the store refuses arrays longer than G rather than
cut them silently. This keeps the store exact whenever the sweep fixes the grid and
bounded whenever the solver chooses it.

Plant parameters
----------------
A system of the sweep file may be a template over named plant parameters
(``service.sweepfile.SystemTemplate``). Each parameter is a coordinate along ``system``,
named as in the file, float64, NaN for a system that does not have it (a hand-written
system, or another template's). Its attrs carry ``role: "plant parameter"``
(``parameter_names`` finds them).

These are plain 1-D coordinates, because that is what Zarr stores and ``xr.open_zarr``
gives back exactly: a pandas MultiIndex over ``system`` cannot be written to Zarr, and
a stacked (a, w, theta) layout could not hold hand-written systems beside templates.
xarray selects by value only through an index, and indexes are not stored, so one call
attaches it after opening::

    ds = index_parameters(xr.open_zarr(path))
    ds.J_opt.sel(a=1.3, theta=0.5)           # every w at a = 1.3
    ds.J_opt.sel(a=1.3, w=1e-3, theta=0.5)   # one system: the system dim is dropped
    ds.J_opt.sel(a=1.31, method="nearest")

``ParameterIndex`` is that index: one xarray index over all the parameter coordinates
of ``system``, which keeps the labels' own index (``sel(system="paper")`` still works)
and selects any subset of parameters at once, exactly or nearest.

The loss
--------
Every system's drop probability is the coordinate ``loss`` along ``system`` (0 when
lossless). Where the losses of a sweep differ (a template's ``"loss": "q"``, or systems
written with different losses) it carries the parameter role too, so it is selected and
drawn like a plant parameter (``ds.J_opt.sel(loss=0.1)``, REST ``?loss=0.1``, the
``parameter`` figure against it). A store laid out before the loss existed has no
``loss`` coordinate: its systems are lossless.

The channel
-----------
A sweep whose systems share one channel (docs/model.md section 9) adds the coordinates
``budget`` (average transmissions a step), ``slots`` (the slot counts m) and
``channel_policy`` (the schedulers), the eight ``channel_*`` variables over them (and
``system``), and the scalar flag ``channel_done``. They are written together, once, by
``ResultStore.write_channel``, the flag last; until it is set they hold NaN. Select
them like any variable: ``ds.channel_cost.sel(slots=1)``. A sweep without a channel has
none of these. A channel with ``joint`` adds the scalars ``channel_joint*`` and the
joint law ``channel_joint_law`` (int8, -1 until written) and voi_index's ranking
``channel_joint_voi_switch`` over the plane ``joint_s1``, ``joint_s2`` (``joint_plane``:
each loop's error in standard deviations of its noise).

Chunks
------
The template says how a store should chunk it, in each variable's
``encoding["chunks"]``: a cell variable has chunks of one system by ``theta_chunk``
consecutive theta values (a *block*: block k of a system holds theta indices
k * theta_chunk .. (k + 1) * theta_chunk - 1) and whole along its other dims; a
per-system variable has chunks of one system, and a channel variable is one chunk. The coordinator makes a task's batch of
cells one block, so each task writes whole chunks and no two tasks share one.

Matrices
--------
The system matrices share the dims ``row`` and ``col`` of length max(n, m, p); a
matrix smaller than that (B, C, K, L, R, V when m or p differ from n) is padded with
NaN, so ``A.sel(system=s)[:n, :n]`` etc. recover it.

Systems of different sizes
--------------------------
The systems of one sweep may differ in n, m and p (a scalar plant beside a 2-D one).
Each system's sizes are the int coordinates ``n_states``, ``n_inputs`` and
``n_outputs`` along ``system`` (``SIZES``). The dataset is laid out for the largest:
the grid dims g0..g{N-1} of the largest n, ``row`` and ``col`` of the largest
max(n, m, p), and each grid dim as long as the longest axis of the systems that have
it; ``n_points`` along ``system`` holds each system's own points per axis. A smaller
system's values are padded with NaN:

* its matrices on their leading rows and columns, as above;
* its grid functions on its own leading grid dims g0..g{n-1}, at the middle position
  (``padding_index``: length // 2) of each grid dim it lacks, NaN elsewhere; its
  ``grid_e{i}`` for i >= n are NaN. The middle is where the ``value`` figure slices a
  larger system (e_i = 0 on its symmetric grid), so one ``isel`` at the middles cuts
  every system's function through the same place;
* along its own axes, fewer stored points than the dim holds are padded at the end,
  as for any cell.

``unpadded`` gives one system's selection back in its own shape (what a sweep of that
system alone stores)::

    unpadded(ds.h.sel(system="scalar", theta=0.5))   # dims (g0,)
    unpadded(ds.B.sel(system="scalar"))              # 1 x 1

A store laid out before the sizes existed has no such coordinates: all its systems
have the dataset's sizes, and ``unpadded`` leaves its selections as they are.
"""
from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from typing import Any

import numpy as np
import xarray as xr
from xarray import Index
from xarray.core.indexing import IndexSelResult

from storage.errors import StoreError
from storage.names import (CELL_AXES, CELL_FLAGS, CELL_SCALARS, CHANNEL_BOUND, CHANNEL_BUDGET, CHANNEL_COSTS,
                           CHANNEL_DIMS, CHANNEL_DONE, CHANNEL_JOINT, CHANNEL_JOINT_LAW, CHANNEL_JOINT_VOI,
                           CHANNEL_LOOPS, CHANNEL_RATES, CLOSED_LOOP, CURVES, GRID_FUNCTIONS, POINTS,
                           LATER_CELL_VARIABLES, LOSS, OPTIMAL_RATE, PARAMETER_ROLE, POLICY_RESULTS, RATE, RATE_POLICY,
                           RATE_THETA, SIZES, STATES, SYSTEM_MATRICES, SYSTEM_SCALARS, JOINT_DIMS, JOINT_LAW_UNSET,
                           JOINT_PLANE_HALF_WIDTH, JOINT_PLANE_POINTS, cell_dim)

__all__ = [
    "SYSTEM_MATRICES",
    "SYSTEM_SCALARS",
    "CELL_SCALARS",
    "CELL_FLAGS",
    "LATER_CELL_VARIABLES",
    "GRID_FUNCTIONS",
    "POLICY_RESULTS",
    "CURVES",
    "CLOSED_LOOP",
    "PADDED_DIMS",
    "SIZES",
    "grid_dims",
    "grid_axis",
    "padding_index",
    "states",
    "unpadded",
    "grid_coordinate_names",
    "cell_variables",
    "system_variables",
    "template",
    "joint_plane",
    "fill_value",
    "PARAMETER_ROLE",
    "ParameterIndex",
    "parameter_names",
    "index_parameters",
]

PADDED_DIMS = frozenset({"row", "col", "k"})
"""Dims along which a written array may be shorter than the dataset (padded with NaN).
The grid dims g0..g{n-1} are padded too; see ``grid_dims``."""


def grid_dims(n: int) -> tuple[str, ...]:
    """The names of the grid dims: ``("g0", ..., "g{n-1}")``."""
    return tuple(f"g{axis}" for axis in range(n))


def grid_axis(dim: str) -> int | None:
    """The axis of a grid dim (``"g1"`` -> 1), None for any other dim."""
    return int(dim[1:]) if dim[:1] == "g" and dim[1:].isdigit() else None


def padding_index(length: int) -> int:
    """The position along a grid dim of ``length`` points at which a system without that
    axis holds its grid functions: the middle (see "Systems of different sizes")."""
    return length // 2


def grid_coordinate_names(n: int) -> tuple[str, ...]:
    """The names of the per-cell grid coordinate variables: ``("grid_e0", ...)``."""
    return tuple(f"grid_e{axis}" for axis in range(n))


def _lengths(value: int | Sequence[int], n: int, name: str) -> tuple[int, ...]:
    lengths = (value,) * n if np.isscalar(value) else tuple(value)
    if len(lengths) != n or any(int(k) != k or k < 1 for k in lengths):
        raise StoreError(f"{name}: must be a positive integer or {n} of them, got {value!r}")
    return tuple(int(k) for k in lengths)


def fill_value(dtype):
    """A variable's fill value, what it holds until written: False for a flag,
    ``JOINT_LAW_UNSET`` for an integer (``channel_joint_law``), NaN otherwise."""
    kind = np.dtype(dtype).kind
    return False if kind == "b" else JOINT_LAW_UNSET if kind in "iu" else np.nan


def joint_plane() -> np.ndarray:
    """The values of each of the joint law's coordinates ``JOINT_DIMS``, in standard
    deviations of the loop's noise (``storage.names.CHANNEL_JOINT_LAW``)."""
    return np.linspace(-JOINT_PLANE_HALF_WIDTH, JOINT_PLANE_HALF_WIDTH, JOINT_PLANE_POINTS)


def _fill(dtype: type, shape: tuple[int, ...]) -> np.ndarray:
    # A read-only broadcast view: the template of a large sweep costs no memory, and
    # stores copy it (MemoryStore) or only read its shape and dtype (ZarrStore).
    return np.broadcast_to(np.array(fill_value(dtype), dtype=dtype), shape)


def template(
    *,
    labels: Sequence[str],
    thetas: Sequence[float],
    policies: Sequence[str],
    n: int,
    grid_points: int | Sequence[int],
    curve_points: int,
    matrix_size: int | None = None,
    parameters: Mapping[str, Sequence[float]] | None = None,
    losses: Sequence[float] | None = None,
    sizes: Sequence[tuple[int, int, int]] | None = None,
    points: Sequence[int] | None = None,
    theta_chunk: int | None = None,
    channel: Mapping[str, Sequence] | None = None,
    attrs: Mapping[str, Any] | None = None,
    axis: str = "theta",
) -> xr.Dataset:
    """The empty dataset of a sweep: every variable of docs/dataset.md at its fill value.

    Parameters
    ----------
    labels : sequence of str, length S
        System labels, the ``system`` coordinate; unique.
    thetas : sequence of float, length T
        The ``theta`` coordinate; strictly increasing.
    policies : sequence of str, length P
        The ``policy`` coordinate.
    n : int
        State dimension, the number of grid dims.
    grid_points : int or sequence of int
        Length G of each grid dim (see the module docstring).
    curve_points : int
        Length of the ``k`` dim of the search curves.
    matrix_size : int, optional
        Length of ``row`` and ``col``: max(n, m, p). Defaults to n.
    parameters : mapping of str to sequence of float, optional
        Plant parameters: name to one value per system (NaN where a system has none),
        each a coordinate along ``system`` (see "Plant parameters" above).
    losses : sequence of float, length S, optional
        Each system's drop probability, the ``loss`` coordinate (see "The loss" above);
        default 0.
    sizes : sequence of (int, int, int), length S, optional
        Each system's (n, m, p), the coordinates ``SIZES`` (see "Systems of different
        sizes"); n at most ``n``, max(n, m, p) at most ``matrix_size``. Without them the
        store has the layout of a sweep whose systems all have the dataset's sizes.
    points : sequence of int, length S, optional
        The points per grid axis each system's cells store, the coordinate ``n_points``;
        each at most the length of its grid dims. Only with ``sizes``.
    theta_chunk : int, optional
        Theta values per chunk of the cell variables (see "Chunks" above); defaults
        to all of them, clipped to T.
    channel : mapping, optional
        The channel the systems share (see "The channel" above): ``budgets`` (floats),
        ``slots`` (ints) and ``policies`` (the schedulers), each strictly ordered as the
        coordinates ``budget``, ``slots`` and ``channel_policy``. None (the default)
        lays out no channel.
    attrs : mapping, optional
        Dataset attributes (the sweep file, resolved settings, version, ...). Values
        must be JSON-compatible.
    axis : {"theta", "rate"}
        The cell dim. A sweep by rate (docs/model.md section 11) gives its target rates as
        ``thetas`` (each in (0, 1]): the dim and coordinate ``rate`` stand where
        ``theta`` does, ``theta`` is a cell variable (the price that meets the rate),
        and each law's simulated rate is ``law_rate`` (``rate`` names the dim).

    Returns
    -------
    xarray.Dataset
        Data variables are read-only views of their fill value: copy before writing.
    """
    labels = list(labels)
    if len(set(labels)) != len(labels) or not labels:
        raise StoreError(f"labels: must be non-empty and unique, got {labels!r}")
    thetas = np.asarray(thetas, dtype=float)
    if thetas.ndim != 1 or thetas.size == 0 or np.any(np.diff(thetas) <= 0):
        raise StoreError("thetas: must be a non-empty, strictly increasing sequence")
    if axis not in CELL_AXES:
        raise StoreError(f"axis: must be one of {CELL_AXES}, got {axis!r}")
    if axis == RATE and not np.all((thetas > 0) & (thetas <= 1)):
        raise StoreError("thetas: the target rates of a sweep by rate must be in (0, 1]")
    if int(n) != n or n < 1:
        raise StoreError(f"n: must be a positive integer, got {n!r}")
    grid = _lengths(grid_points, n, "grid_points")
    (curve_points,) = _lengths(curve_points, 1, "curve_points")
    (matrix_size,) = _lengths(n if matrix_size is None else matrix_size, 1, "matrix_size")
    S, T, P = len(labels), thetas.size, len(policies)
    (theta_chunk,) = _lengths(T if theta_chunk is None else theta_chunk, 1, "theta_chunk")
    theta_chunk = min(theta_chunk, T)
    cell = ("system", axis)
    g = grid_dims(n)

    variables: dict[str, tuple] = {}

    def add(names: Mapping[str, str], dims: tuple[str, ...], shape: tuple[int, ...],
            dtype: type = float) -> None:
        # a variable not over system (the channel's) is one chunk
        leading = (1, theta_chunk) if dims[:2] == cell else (1,) if dims[:1] == ("system",) else ()
        encoding = {"chunks": leading + shape[len(leading):]}
        for name, description in names.items():
            variables[name] = (dims, _fill(dtype, shape), {"description": description},
                               dict(encoding))

    add(SYSTEM_MATRICES, ("system", "row", "col"), (S, matrix_size, matrix_size))
    add(SYSTEM_SCALARS, ("system",), (S,))
    add(CELL_SCALARS, cell, (S, T))
    add(OPTIMAL_RATE, cell, (S, T))
    if axis == RATE:
        add(RATE_THETA, cell, (S, T))
    add(CELL_FLAGS, cell, (S, T), bool)
    for i, name in enumerate(grid_coordinate_names(n)):
        add({name: f"grid coordinate e_{i} of the cell's grid (NaN in padding)"},
            (*cell, g[i]), (S, T, grid[i]))
    add(GRID_FUNCTIONS, (*cell, *g), (S, T, *grid))
    add(_policy_results(axis), (*cell, "policy"), (S, T, P))
    add(CURVES, (*cell, "policy", "k"), (S, T, P, curve_points))
    add(CLOSED_LOOP, (*cell, "policy"), (S, T, P))
    channel_coords = {} if channel is None else _channel_coords(channel)
    if channel is not None:
        B, M, C = (len(channel_coords[dim]) for dim in CHANNEL_DIMS)
        add(CHANNEL_BUDGET, ("budget",), (B,))
        add(CHANNEL_LOOPS, ("budget", "system"), (B, S))
        add(CHANNEL_BOUND, ("slots",), (M,))
        add(CHANNEL_COSTS, ("slots", "channel_policy"), (M, C))
        add(CHANNEL_RATES, ("slots", "channel_policy", "system"), (M, C, S))
        if channel.get("joint"):
            add(CHANNEL_JOINT, (), ())
            add(CHANNEL_JOINT_LAW, JOINT_DIMS, (JOINT_PLANE_POINTS,) * 2, np.int8)
            add(CHANNEL_JOINT_VOI, JOINT_DIMS, (JOINT_PLANE_POINTS,) * 2)
            for dim in JOINT_DIMS:
                channel_coords[dim] = (dim, joint_plane(), {
                    "description": f"loop {dim[-1]}'s error in standard deviations of its noise along "
                                   "its most-weighted axis (channel_joint_law)"})
        add({CHANNEL_DONE: "the channel is finished; trust the channel variables only where this "
                           "is True"}, (), (), bool)

    coords = {
        # object dtype: zarr v3 stores it as its variable-length string type
        "system": np.array(labels, dtype=object),
        axis: thetas,
        "policy": np.array(list(policies), dtype=object),
        "k": np.arange(curve_points),
        "row": np.arange(matrix_size),
        "col": np.arange(matrix_size),
        **{dim: np.arange(length) for dim, length in zip(g, grid)},
        **channel_coords,
    }
    for name, values in (parameters or {}).items():
        values = np.asarray(values, dtype=float)
        if (name in coords or name in variables or name in g or name in SIZES or name == POINTS
                or name.startswith("grid_e")):
            raise StoreError(f"parameters: {name!r} is a name of the dataset already")
        if values.shape != (S,):
            raise StoreError(f"parameters: {name!r} needs one value per system ({S}), "
                             f"got shape {values.shape}")
        coords[name] = ("system", values, {
            "description": f"plant parameter {name} of the sweep file's templates "
                           "(NaN for a system without it)",
            "role": PARAMETER_ROLE,
        })
    if sizes is not None:
        table = np.asarray(sizes)
        if (table.shape != (S, 3) or table.dtype.kind not in "iu" or np.any(table < 1)
                or np.any(table[:, 0] > n) or np.any(table.max(axis=1) > matrix_size)):
            raise StoreError(f"sizes: must be one (n, m, p) of positive integers per system "
                             f"({S}), n <= {n} and each <= {matrix_size}, got {sizes!r}")
        for (name, description), column in zip(SIZES.items(), table.T):
            coords[name] = ("system", column.astype(np.int64), {"description": description})
        if points is not None:
            counts = np.asarray(points)
            if (counts.shape != (S,) or counts.dtype.kind not in "iu" or np.any(counts < 1)
                    or any(count > min(grid[:size]) for count, size in zip(counts, table[:, 0]))):
                raise StoreError(f"points: must be one positive integer per system ({S}), each at most "
                                 f"its grid dims' lengths {tuple(grid)}, got {points!r}")
            coords[POINTS] = ("system", counts.astype(np.int64), {
                "description": "the points per grid axis the system's cells store"})
    elif points is not None:
        raise StoreError("points: only with sizes")
    losses = np.zeros(S) if losses is None else np.asarray(losses, dtype=float)
    if losses.shape != (S,) or not np.all((losses >= 0) & (losses < 1)):
        raise StoreError(f"losses: must be one value in [0, 1) per system ({S}), got {losses!r}")
    if LOSS in coords:
        raise StoreError(f"parameters: {LOSS!r} is a name of the dataset already")
    coords[LOSS] = ("system", losses, {
        "description": "the system's drop probability, the chance that a transmission is lost "
                       "(0 when lossless)",
        # a loss that differs between systems is swept: selected and drawn like a parameter
        **({"role": PARAMETER_ROLE} if np.unique(losses).size > 1 else {}),
    })
    return xr.Dataset(variables, coords=coords, attrs=dict(attrs or {}))


def _policy_results(axis: str) -> dict[str, str]:
    """``POLICY_RESULTS``, with ``rate`` as ``law_rate`` in a sweep by rate (``RATE_POLICY``)."""
    if axis != RATE:
        return POLICY_RESULTS
    return {next(iter(RATE_POLICY)) if name == RATE else name: description
            for name, description in POLICY_RESULTS.items()}


def _channel_coords(channel: Mapping[str, Sequence]) -> dict[str, np.ndarray]:
    budgets = np.asarray(channel["budgets"], dtype=float)
    slots = np.asarray(channel["slots"])
    policies = list(channel["policies"])
    if budgets.ndim != 1 or not budgets.size or not np.all(np.isfinite(budgets) & (budgets > 0)) \
            or np.any(np.diff(budgets) <= 0):
        raise StoreError(f"channel: budgets must be finite, > 0 and strictly increasing, got {budgets!r}")
    if slots.ndim != 1 or not slots.size or slots.dtype.kind not in "iu" or np.any(slots < 1) \
            or np.any(np.diff(slots) <= 0):
        raise StoreError(f"channel: slots must be integers >= 1, strictly increasing, got {slots!r}")
    if not policies or len(set(policies)) != len(policies):
        raise StoreError(f"channel: policies must be non-empty and unique, got {policies!r}")
    return {"budget": budgets, "slots": slots.astype(np.int64),
            "channel_policy": np.array(policies, dtype=object)}


def cell_variables(dataset: xr.Dataset) -> list[str]:
    """Names of the variables a cell writes: those over (system, theta), except done
    (over (system, rate) in a sweep by rate)."""
    cell = ("system", cell_dim(dataset.dims))
    return [
        name for name, variable in dataset.data_vars.items()
        if variable.dims[:2] == cell and name != "done"
    ]


def system_variables(dataset: xr.Dataset) -> list[str]:
    """Names of the per-system variables (the matrices and ``base``)."""
    return [
        name for name, variable in dataset.data_vars.items()
        if variable.dims[:1] == ("system",) and cell_dim(dataset.dims) not in variable.dims
    ]


def parameter_names(dataset: xr.Dataset | xr.DataArray) -> list[str]:
    """The plant-parameter coordinates of a sweep's dataset, in their order."""
    return [str(name) for name, coordinate in dataset.coords.items()
            if coordinate.attrs.get("role") == PARAMETER_ROLE and coordinate.dims == ("system",)]


def states(dataset: xr.Dataset) -> np.ndarray:
    """Each system's state dimension n, int array of shape (systems,).

    The ``n_states`` coordinate; for a store laid out before it existed, the number of
    grid dims (all its systems shared n).
    """
    if STATES in dataset.coords:
        return np.asarray(dataset[STATES].values, dtype=int)
    count = sum(grid_axis(str(dim)) is not None for dim in dataset.dims)
    return np.full(dataset.sizes["system"], count, dtype=int)


def unpadded(array: xr.DataArray) -> xr.DataArray:
    """One system's selection in its own shape, without the padding of larger systems.

    Parameters
    ----------
    array : xarray.DataArray
        A variable with its ``system`` dim selected away (``ds.h.sel(system="scalar")``).

    Returns
    -------
    xarray.DataArray
        The grid dims the system lacks dropped (at ``padding_index``, where its values
        are), its own grid dims cut to its ``n_points`` (when stored), and ``row`` and
        ``col`` cut to its max(n, m, p): what a sweep of that system alone stores. Unchanged when ``system`` is still a dim or the dataset has no
        ``SIZES`` (laid out before them, or built without them).
    """
    if "system" in array.dims or not all(name in array.coords for name in SIZES):
        return array
    n, m, p = (int(array[name]) for name in SIZES)
    indexers: dict[Hashable, Any] = {
        dim: padding_index(array.sizes[dim]) for dim in array.dims
        if grid_axis(str(dim)) is not None and grid_axis(str(dim)) >= n}
    if POINTS in array.coords:
        indexers.update({dim: slice(0, int(array[POINTS])) for dim in array.dims
                         if grid_axis(str(dim)) is not None and grid_axis(str(dim)) < n})
    indexers.update({dim: slice(0, max(n, m, p)) for dim in ("row", "col") if dim in array.dims})
    return array.isel(indexers, drop=True)


def index_parameters(dataset):
    """``dataset`` with a ``ParameterIndex`` over its parameter coordinates.

    Parameters
    ----------
    dataset : xarray.Dataset or xarray.DataArray
        A sweep's dataset (e.g. from ``xr.open_zarr``), or a variable of it.

    Returns
    -------
    Same type
        Selectable by parameter value (``.sel(a=1.3, theta=0.5)``); unchanged when the
        sweep has no parameters or they are indexed already.
    """
    names = [name for name in parameter_names(dataset) if name not in dataset.xindexes]
    if not names:
        return dataset
    return dataset.set_xindex(names, ParameterIndex)


class ParameterIndex(Index):
    """An xarray index over the plant-parameter coordinates of one dim (``system``).

    ``sel`` takes any subset of the parameters, each a value or a list of values, and
    keeps the systems that match all of them: exactly, or with ``method="nearest"``
    (and ``tolerance``) the value of that parameter nearest to each one asked for. When
    every parameter of the index is given a single value and one system matches, the
    dim is dropped, as a full key of a pandas MultiIndex does. Systems whose value is
    NaN (they lack the parameter) never match.
    """

    def __init__(self, values: Mapping[Hashable, np.ndarray], dim: Hashable,
                 attrs: Mapping[Hashable, Mapping] | None = None):
        self.values = {name: np.asarray(array, dtype=float) for name, array in values.items()}
        self.dim = dim
        self.attrs = {name: dict((attrs or {}).get(name, {})) for name in self.values}

    @classmethod
    def from_variables(cls, variables, *, options):
        dims = {variable.dims for variable in variables.values()}
        if len(dims) != 1 or len(next(iter(dims))) != 1:
            raise ValueError("ParameterIndex: the coordinates must share one dim, got "
                             f"{sorted(map(str, dims))}")
        (dim,) = dims.pop()
        return cls({name: variable.values for name, variable in variables.items()}, dim,
                   {name: variable.attrs for name, variable in variables.items()})

    def create_variables(self, variables=None):
        return {name: xr.Variable(self.dim, array, self.attrs[name])
                for name, array in self.values.items()}

    def _matches(self, name, label, method, tolerance) -> np.ndarray:
        values = self.values[name]
        wanted = np.atleast_1d(np.asarray(label, dtype=float))
        if method is not None:
            if method != "nearest":
                raise ValueError(f"ParameterIndex: method must be 'nearest' or None, got {method!r}")
            choices = np.unique(values[np.isfinite(values)])
            if choices.size == 0:
                raise KeyError(f"no system has a value of {name}")
            nearest = choices[np.abs(choices[:, None] - wanted[None, :]).argmin(axis=0)]
            if tolerance is not None:
                far = np.abs(nearest - wanted) > tolerance
                if far.any():
                    raise KeyError(f"no value of {name} within {tolerance} of {wanted[far].tolist()}")
            wanted = nearest
        mask = np.isin(values, wanted)
        missing = [value for value in wanted if not (values == value).any()]
        if missing:
            shown = ", ".join(f"{value:g}" for value in missing)
            known = ", ".join(f"{value:g}" for value in np.unique(values[np.isfinite(values)]))
            raise KeyError(f"no system has {name} = {shown} (its values: {known}; "
                           "method='nearest' takes the nearest)")
        return mask

    def sel(self, labels, method=None, tolerance=None) -> IndexSelResult:
        unknown = [name for name in labels if name not in self.values]
        if unknown:
            raise KeyError(f"not parameters of this index: {unknown}")
        mask = np.ones(len(next(iter(self.values.values()))), dtype=bool)
        for name, label in labels.items():
            mask &= self._matches(name, label, method, tolerance)
        positions = np.flatnonzero(mask)
        if positions.size == 0:
            asked = ", ".join(f"{name}={label}" for name, label in labels.items())
            raise KeyError(f"no system has {asked}")
        scalar = all(np.ndim(label) == 0 for label in labels.values())
        if scalar and len(labels) == len(self.values) and positions.size == 1:
            return IndexSelResult({self.dim: int(positions[0])})
        return IndexSelResult({self.dim: positions})

    def isel(self, indexers):
        indexer = indexers.get(self.dim)
        if indexer is None:
            return self
        if isinstance(indexer, xr.Variable):
            if indexer.ndim != 1:
                return None
            indexer = indexer.values
        if isinstance(indexer, (int, np.integer)):
            return None
        return type(self)({name: array[indexer] for name, array in self.values.items()},
                          self.dim, self.attrs)

    def equals(self, other, *args, **kwargs) -> bool:
        if not isinstance(other, ParameterIndex) or list(other.values) != list(self.values):
            return False
        return all(np.array_equal(self.values[name], other.values[name], equal_nan=True)
                   for name in self.values)

    def _repr_inline_(self, max_width: int) -> str:
        return f"ParameterIndex over {self.dim!s}: {', '.join(map(str, self.values))}"
