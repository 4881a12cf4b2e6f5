"""The dataset schema of SPEC.md ("The dataset"): names, dims, fill values, the template.

One dataset holds a whole sweep. Its cells are (system, theta) pairs; everything a cell
produces sits in variables whose first two dims are ``system`` and ``theta``. A cell not
yet finished holds fill values: NaN for numbers, False for ``done`` and
``vi_converged``. Trust a cell's values only where ``done`` is True.

The grid axes
-------------
Each of the dims ``g0 .. g{n-1}`` has one fixed length G per sweep, chosen before the
sweep runs (``workers.spec.stored_points_per_dim``: the sweep's ``points_per_dim`` when
set, else a size from a point budget). A cell stores its grid functions on at most G
points per axis; a cell with fewer points is padded with NaN at the end of each axis,
and ``grid_e{i}`` holds the coordinates actually used (NaN in the padding). A cell whose
solver grid has more points must be resampled onto G points spanning its own box by
the task layer before it is written; the store refuses arrays longer than G rather than
cut them silently. This keeps the store exact whenever the sweep fixes the grid and
bounded whenever the solver chooses it.

Matrices
--------
The system matrices share the dims ``row`` and ``col`` of length max(n, m, p); a
matrix smaller than that (B, C, K, L, R, V when m or p differ from n) is padded with
NaN, so ``A.sel(system=s)[:n, :n]`` etc. recover it.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import xarray as xr

from storage.errors import StoreError

__all__ = [
    "SYSTEM_MATRICES",
    "SYSTEM_SCALARS",
    "CELL_SCALARS",
    "CELL_FLAGS",
    "GRID_FUNCTIONS",
    "POLICY_RESULTS",
    "CURVES",
    "CLOSED_LOOP",
    "PADDED_DIMS",
    "grid_dims",
    "grid_coordinate_names",
    "cell_variables",
    "system_variables",
    "template",
]

SYSTEM_MATRICES = {
    "A": "state transition matrix",
    "B": "input matrix",
    "C": "output matrix",
    "W": "process noise covariance",
    "V": "measurement noise covariance",
    "Q": "state weight",
    "R": "input weight",
    "S": "LQR Riccati solution",
    "L": "LQR gain, u = -L xc",
    "Sigma": "L'GL, stage weight of the delay-free variant",
    "M": "A' Sigma A, stage weight with the one-step delay",
    "P_prior": "Kalman prediction covariance",
    "P_post": "Kalman filtering covariance, covariance of x - xs",
    "K": "steady Kalman gain",
    "Xi": "covariance of the mismatch noise xi",
}
SYSTEM_SCALARS = {
    "base": "tr(SW) + tr(M P_post) + tr(Sigma W): the part of Psi no schedule changes",
}
CELL_SCALARS = {
    "J_opt": "J*, optimal average scheduling cost from value iteration",
    "J_low": "lower end of the value-iteration bracket of J*",
    "J_high": "upper end of the value-iteration bracket of J*",
    "Psi_opt": "base + J_opt, optimal total average cost",
    "vi_iterations": "value-iteration iterations",
    "edge_mass": "stationary probability, under the computed law, of leaving the solved box",
    "eta_low": "min e'Me over the VoI law's send region on the grid",
    "eta_high": "max e'Me over the VoI law's no-send region on the grid",
}
CELL_FLAGS = {
    "vi_converged": "value iteration met its tolerance",
    "done": "the cell is finished; trust its values only where this is True",
}
GRID_FUNCTIONS = {
    "h": "relative value function h(e) on the grid",
    "Eh": "E h(Ae + xi) on the grid",
    "voi": "value of information VoI(e) on the grid; send where >= 0",
}
POLICY_RESULTS = {
    "cost": "time-domain Monte Carlo average cost J at the policy's best parameter",
    "cost_std": "standard deviation of the average cost over trials",
    "cost_se": "standard error of the average cost",
    "rate": "average transmission rate",
    "regulation": "average of (1 - delta) e'Me; cost = theta * rate + regulation",
    "param": "the policy's best parameter (eta, or N for periodic; NaN when it has none)",
}
CURVES = {
    "curve_param": "searched parameter values",
    "curve_cost": "average cost along the search curve",
    "curve_rate": "transmission rate along the search curve",
    "curve_regulation": "regulation cost along the search curve",
}
CLOSED_LOOP = {
    "cl_psi": "closed-loop simulated total average cost Psi",
    "cl_psi_se": "standard error of cl_psi",
    "cl_lqg": "closed-loop average of x'Qx + u'Ru (cl_psi = cl_lqg + theta * cl_rate)",
    "cl_rate": "closed-loop transmission rate",
}

PADDED_DIMS = frozenset({"row", "col", "k"})
"""Dims along which a written array may be shorter than the dataset (padded with NaN).
The grid dims g0..g{n-1} are padded too; see ``grid_dims``."""


def grid_dims(n: int) -> tuple[str, ...]:
    """The names of the grid dims: ``("g0", ..., "g{n-1}")``."""
    return tuple(f"g{axis}" for axis in range(n))


def grid_coordinate_names(n: int) -> tuple[str, ...]:
    """The names of the per-cell grid coordinate variables: ``("grid_e0", ...)``."""
    return tuple(f"grid_e{axis}" for axis in range(n))


def _lengths(value: int | Sequence[int], n: int, name: str) -> tuple[int, ...]:
    lengths = (value,) * n if np.isscalar(value) else tuple(value)
    if len(lengths) != n or any(int(k) != k or k < 1 for k in lengths):
        raise StoreError(f"{name}: must be a positive integer or {n} of them, got {value!r}")
    return tuple(int(k) for k in lengths)


def _fill(dtype: type, shape: tuple[int, ...]) -> np.ndarray:
    # A read-only broadcast view: the template of a large sweep costs no memory, and
    # stores copy it (MemoryStore) or only read its shape and dtype (ZarrStore).
    return np.broadcast_to(np.array(False if dtype is bool else np.nan, dtype=dtype), shape)


def template(
    *,
    labels: Sequence[str],
    thetas: Sequence[float],
    policies: Sequence[str],
    n: int,
    grid_points: int | Sequence[int],
    curve_points: int,
    matrix_size: int | None = None,
    attrs: Mapping[str, Any] | None = None,
) -> xr.Dataset:
    """The empty dataset of a sweep: every variable of SPEC.md at its fill value.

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
    attrs : mapping, optional
        Dataset attributes (the sweep file, resolved settings, version, ...). Values
        must be JSON-compatible.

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
    if int(n) != n or n < 1:
        raise StoreError(f"n: must be a positive integer, got {n!r}")
    grid = _lengths(grid_points, n, "grid_points")
    (curve_points,) = _lengths(curve_points, 1, "curve_points")
    (matrix_size,) = _lengths(n if matrix_size is None else matrix_size, 1, "matrix_size")
    S, T, P = len(labels), thetas.size, len(policies)
    cell = ("system", "theta")
    g = grid_dims(n)

    variables: dict[str, tuple] = {}

    def add(names: Mapping[str, str], dims: tuple[str, ...], shape: tuple[int, ...],
            dtype: type = float) -> None:
        for name, description in names.items():
            variables[name] = (dims, _fill(dtype, shape), {"description": description})

    add(SYSTEM_MATRICES, ("system", "row", "col"), (S, matrix_size, matrix_size))
    add(SYSTEM_SCALARS, ("system",), (S,))
    add(CELL_SCALARS, cell, (S, T))
    add(CELL_FLAGS, cell, (S, T), bool)
    for axis, name in enumerate(grid_coordinate_names(n)):
        add({name: f"grid coordinate e_{axis} of the cell's grid (NaN in padding)"},
            (*cell, g[axis]), (S, T, grid[axis]))
    add(GRID_FUNCTIONS, (*cell, *g), (S, T, *grid))
    add(POLICY_RESULTS, (*cell, "policy"), (S, T, P))
    add(CURVES, (*cell, "policy", "k"), (S, T, P, curve_points))
    add(CLOSED_LOOP, (*cell, "policy"), (S, T, P))

    coords = {
        # object dtype: zarr v3 stores it as its variable-length string type
        "system": np.array(labels, dtype=object),
        "theta": thetas,
        "policy": np.array(list(policies), dtype=object),
        "k": np.arange(curve_points),
        "row": np.arange(matrix_size),
        "col": np.arange(matrix_size),
        **{dim: np.arange(length) for dim, length in zip(g, grid)},
    }
    return xr.Dataset(variables, coords=coords, attrs=dict(attrs or {}))


def cell_variables(dataset: xr.Dataset) -> list[str]:
    """Names of the variables a cell writes: those over (system, theta), except done."""
    return [
        name for name, variable in dataset.data_vars.items()
        if variable.dims[:2] == ("system", "theta") and name != "done"
    ]


def system_variables(dataset: xr.Dataset) -> list[str]:
    """Names of the per-system variables (the matrices and ``base``)."""
    return [
        name for name, variable in dataset.data_vars.items()
        if variable.dims[:1] == ("system",) and "theta" not in variable.dims
    ]
