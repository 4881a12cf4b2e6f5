"""What makes a finished sweep's reads cheap: its record, its layout and its small
variables, kept in memory and checked for change at every read.

- ``Records`` keeps the registry records of ended sweeps. Each ``get`` first reads the
  record's ``Registry.stamp`` (some microseconds, on a kept connection), and reads the
  record again when it changed: a retry, a purge, or the last progress of a cancelled
  sweep's cells in flight, made by this process or by any other on the same registry.
- ``Reads`` keeps, per store and ``ResultStore.version``, the store's ``Layout`` (names,
  dims, coordinates, attributes: what a selection needs), and the variables of a store
  whose status is "succeeded", decoded whole, in a cache bounded in bytes
  (``Settings.read_cache_bytes``). A writer sets a store's status to "running" before it
  writes again, which changes the version, so nothing kept is read after that.

Only this process's memory is used: several API processes each keep their own.
"""
from __future__ import annotations

import threading
import uuid
from collections.abc import Hashable, Mapping
from dataclasses import dataclass
from typing import Any

import cachetools
import numpy as np

from storage.dataset import ParameterIndex, parameter_names
from storage.registry import TERMINAL, Registry, SweepRecord
from storage.store import ResultStore

__all__ = ["Layout", "Records", "Reads", "orthogonal"]

RECORDS_KEPT = 256
"""Records of ended sweeps kept, the most recently read (a sweep file may be large)."""

LAYOUTS_KEPT = 64
"""Store layouts kept, the most recently read (as ``service.jobs`` keeps stores)."""


class _Kept:
    """A thread-safe LRU mapping bounded by the total ``size`` of its values
    (``cachetools.LRUCache``, under a lock of its own); a value larger than the whole
    bound is not kept."""

    def __init__(self, limit: int, size=lambda value: 1):
        self._cache = cachetools.LRUCache(max(limit, 1), getsizeof=size)
        self._lock = threading.Lock()  # readers' only: no writer of a store takes it

    def get(self, key: Hashable) -> Any:
        with self._lock:
            return self._cache.get(key)

    def put(self, key: Hashable, value: Any) -> None:
        if self._cache.getsizeof(value) > self._cache.maxsize:
            return
        with self._lock:
            self._cache[key] = value

    @property
    def total(self) -> int:
        return int(self._cache.currsize)


class Records:
    """The registry's records, those of ended sweeps kept between reads.

    Parameters
    ----------
    registry : storage.Registry
    """

    def __init__(self, registry: Registry):
        self.registry = registry
        self._kept = _Kept(RECORDS_KEPT)

    def get(self, sweep_id: uuid.UUID) -> SweepRecord:
        """The sweep's record as the registry holds it now.

        Raises
        ------
        storage.SweepNotFound
        """
        # the stamp before the record: a record read after it is at least as new, so a
        # change between the two is seen at the next read
        stamp = self.registry.stamp(sweep_id)
        kept = self._kept.get(sweep_id)
        if kept is not None and kept[0] == stamp:
            return kept[1]
        record = self.registry.get(sweep_id)
        if record.status in TERMINAL:
            self._kept.put(sweep_id, (stamp, record))
        return record


@dataclass(frozen=True)
class Layout:
    """What a selection needs of a store, read once per version of it.

    Attributes
    ----------
    dims : dict of str to tuple of str
        Every variable's dims, data variables and coordinates.
    coords : dict of str to ndarray
        The coordinates' values, in the dataset's order.
    attrs : dict of str to dict
        Every variable's attributes.
    parameters : list of str
        The plant-parameter coordinates (``storage.dataset.parameter_names``).
    index : ParameterIndex or None
        Over ``parameters``, when there are any.
    succeeded : bool
        Whether the store's status is "succeeded": its values stay as they are for as
        long as this version does.
    """

    dims: dict[str, tuple[str, ...]]
    coords: dict[str, np.ndarray]
    attrs: dict[str, dict]
    parameters: list[str]
    index: ParameterIndex | None
    succeeded: bool

    @classmethod
    def of(cls, store: ResultStore) -> Layout:
        dataset = store.lazy()
        variables = {**dataset.coords, **dataset.data_vars}
        parameters = parameter_names(dataset)
        coords = {str(name): np.asarray(coordinate.values) for name, coordinate in dataset.coords.items()}
        return cls(
            dims={str(name): tuple(map(str, variable.dims)) for name, variable in variables.items()},
            coords=coords, attrs={str(name): dict(variable.attrs) for name, variable in variables.items()},
            parameters=parameters,
            index=ParameterIndex({name: coords[name] for name in parameters}, "system")
            if parameters else None,
            succeeded=dataset.attrs.get("status") == "succeeded")

    def coords_of(self, name: str) -> list[str]:
        """The coordinates a variable carries: those along its dims only (as xarray's)."""
        dims = set(self.dims[name])
        return [coordinate for coordinate in self.coords if set(self.dims[coordinate]) <= dims]


def orthogonal(values: np.ndarray, dims: tuple[str, ...], indexers: Mapping[str, Any]) -> np.ndarray:
    """``values`` along ``dims`` at positional ``indexers``, each dim on its own (as
    ``isel``): a position drops its dim, a list of positions keeps it."""
    for axis in reversed(range(len(dims))):
        if dims[axis] in indexers:
            values = np.take(values, indexers[dims[axis]], axis=axis)
    return np.asarray(values)


class Reads:
    """Stores' layouts, and the decoded variables of succeeded stores, bounded in bytes.

    Parameters
    ----------
    max_bytes : int
        Bytes of decoded variables kept, over all stores; 0 keeps none. A variable over
        an eighth of it is read from its store each time, so that it does not push out
        the many small ones a page and its clients read.
    """

    def __init__(self, max_bytes: int):
        self.max_bytes = max_bytes
        self._layouts = _Kept(LAYOUTS_KEPT)
        self._values = _Kept(max_bytes, size=lambda array: array.nbytes)

    def layout(self, store: ResultStore) -> tuple[Hashable, Layout]:
        """The store's version and its layout at that version."""
        version = store.version()
        key = (store, version)
        layout = self._layouts.get(key)
        if layout is None:
            layout = Layout.of(store)
            self._layouts.put(key, layout)
        return version, layout

    def read(self, store: ResultStore, name: str, indexers: Mapping[str, Any]) -> np.ndarray:
        """``store.read(name, indexers)``'s values, from memory when the store has succeeded.

        The version is read before the layout says whether the store succeeded, so a
        store taken up again meanwhile is at worst kept under a version that is gone.
        """
        version, layout = self.layout(store)
        if not layout.succeeded or self.max_bytes <= 0:
            return np.asarray(store.read(name, indexers).values)
        key = (store, version, name)
        values = self._values.get(key)
        if values is None:
            values = np.asarray(store.read(name).values)
            if values.nbytes <= self.max_bytes // 8:
                values.flags.writeable = False  # shared by every reader
                self._values.put(key, values)
        return orthogonal(values, layout.dims[name], indexers)

    @property
    def kept_bytes(self) -> int:
        """Bytes of decoded variables kept now."""
        return self._values.total
