"""Result stores (Zarr and in-memory), the job registry, and the data root's paths.

Depends on xarray, zarr and numpy only: nothing here imports the numerics, Dask or the
web service. The public names below load their module on first use (as in ``service``),
so that a light submodule (``storage.errors``, ``storage.remote``) does not load xarray
and zarr: the command-line client reads its settings through them.
"""
from __future__ import annotations

import importlib

_HOMES = {
    "template": "storage.dataset",
    "ResultStore": "storage.store",
    "StoreError": "storage.store",
    "MemoryStore": "storage.memory_store",
    "ZarrStore": "storage.zarr_store",
    "DataRoot": "storage.paths",
    "PathError": "storage.paths",
    "parse_sweep_id": "storage.paths",
    "Registry": "storage.registry",
    "SweepRecord": "storage.registry",
    "Progress": "storage.registry",
    "SweepNotFound": "storage.registry",
    "InvalidTransition": "storage.registry",
}

__all__ = list(_HOMES)


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'storage' has no attribute {name!r}")
