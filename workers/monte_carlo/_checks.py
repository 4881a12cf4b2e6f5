"""The checks of the estimators' arguments; each refusal is an ``ArgumentError`` naming the argument."""
from __future__ import annotations

import math

import numpy as np

from workers.errors import ArgumentError


def check_count(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ArgumentError(f"{name}: must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_thetas(thetas) -> np.ndarray:
    array = np.atleast_1d(np.asarray(thetas, dtype=float))
    if array.ndim != 1 or array.size == 0 or not np.all(np.isfinite(array)) or np.any(array <= 0):
        raise ArgumentError(f"thetas: must be a non-empty 1-D array of finite values > 0, got {thetas!r}")
    return array


def check_grid(family: str, grid) -> np.ndarray:
    array = np.asarray(grid, dtype=float)
    if array.ndim != 1 or array.size < 1 or not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ArgumentError(f"grids[{family!r}]: must be a 1-D array of finite values >= 0")
    if np.any(np.diff(array) <= 0):
        raise ArgumentError(f"grids[{family!r}]: must be strictly increasing")
    if family == "periodic" and np.any((array != np.round(array)) | (array < 1)):
        raise ArgumentError("grids['periodic']: periods must be integers >= 1")
    return array
