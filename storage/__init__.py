"""Result stores (Zarr and in-memory), the job registry, and the data root's paths.

Depends on xarray, zarr and numpy only: nothing here imports the numerics, Dask or the
web service.
"""
from storage.dataset import template
from storage.memory_store import MemoryStore
from storage.paths import DataRoot, PathError, parse_sweep_id
from storage.registry import (
    InvalidTransition,
    Progress,
    Registry,
    SweepNotFound,
    SweepRecord,
)
from storage.store import ResultStore, StoreError
from storage.zarr_store import ZarrStore

__all__ = [
    "template",
    "ResultStore",
    "StoreError",
    "MemoryStore",
    "ZarrStore",
    "DataRoot",
    "PathError",
    "parse_sweep_id",
    "Registry",
    "SweepRecord",
    "Progress",
    "SweepNotFound",
    "InvalidTransition",
]
