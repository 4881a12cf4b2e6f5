"""What makes a sweep's reads cheap: its record, its layout and its variables, kept in
memory and checked for change at every read.

- ``Records`` keeps the registry records. Each ``get`` first reads the record's
  ``Registry.stamp`` (some microseconds, on a kept connection), and reads the record
  again when it changed: a cell done, a retry, a purge, or the last progress of a
  cancelled sweep's cells in flight, made by this process or by any other on the same
  registry.
- ``Reads`` keeps, per store and ``ResultStore.version``, the store's ``Layout`` (names,
  dims, coordinates, attributes: what a selection needs), and variables decoded whole,
  in a cache bounded in bytes (``Settings.read_cache_bytes``): every variable of a store
  whose status is "succeeded", and the cell variables of a store still written, with
  the done mask they were read at. A read of those first reads the done mask, then only
  the cells done since. A writer sets a store's status to "running"
  before it writes again (a retry, a resume), which changes the version, so nothing
  kept is read after that.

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
from storage.names import cell_dim
from storage.registry import Registry, SweepRecord
from storage.store import ResultStore

__all__ = ["Layout", "Records", "Reads", "orthogonal"]

RECORDS_KEPT = 256
"""Records kept, the most recently read (a sweep file may be large)."""

LAYOUTS_KEPT = 64
"""Store layouts kept, the most recently read (as ``service.jobs`` keeps stores)."""


class _Kept:
    """A thread-safe LRU mapping bounded by the total ``size`` of its values
    (``cachetools.LRUCache``, under a lock of its own); a value larger than ``largest``
    (default: the whole bound) is not kept."""

    def __init__(self, limit: int, size=lambda value: 1, largest: int | None = None):
        self._cache = cachetools.LRUCache(max(limit, 1), getsizeof=size)
        self._largest = self._cache.maxsize if largest is None else largest
        self._lock = threading.Lock()  # readers' only: no writer of a store takes it
        self._makers = cachetools.LRUCache(1024)  # a lock per key being made, under _lock

    def get(self, key: Hashable) -> Any:
        with self._lock:
            return self._cache.get(key)

    def put(self, key: Hashable, value: Any) -> None:
        if self._cache.getsizeof(value) > self._largest:
            return
        with self._lock:
            self._cache[key] = value

    def get_or_make(self, key: Hashable, make, current=lambda kept: True) -> Any:
        """The value kept under ``key`` while ``current(kept)``, else ``make(kept)``'s (kept
        is None when nothing is), kept in its place.

        One reader at a time makes a key's value; the others wait, then find it: 16
        clients that ask at once for a sweep's cells do not read them 16 times over.
        """
        kept = self.get(key)
        if kept is not None and current(kept):
            return kept
        with self._lock:
            maker = self._makers.get(key)
            if maker is None:
                maker = self._makers[key] = threading.Lock()
        with maker:
            kept = self.get(key)
            if kept is not None and current(kept):
                return kept
            value = make(kept)
            self.put(key, value)
            return value

    @property
    def total(self) -> int:
        return int(self._cache.currsize)


class Records:
    """The registry's records, kept between reads while their stamp stays.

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

    def is_cell(self, name: str) -> bool:
        """Whether ``name`` is a cell variable (over system and theta, or rate) or ``done``."""
        return name not in self.coords and self.dims[name][:2] == ("system", cell_dim(self.coords))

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


@dataclass(frozen=True)
class _Landed:
    """A cell variable of a store still written: its values, every cell in ``done``
    whole (and maybe some more: those done while it was read)."""

    done: np.ndarray
    values: np.ndarray

    @property
    def nbytes(self) -> int:
        return self.done.nbytes + self.values.nbytes


def _frozen(kept):
    """``kept`` (an array or ``_Landed``) made read-only: every reader shares it."""
    for array in (kept.done, kept.values) if isinstance(kept, _Landed) else (kept,):
        array.flags.writeable = False
    return kept


class Reads:
    """Stores' layouts, and decoded variables, bounded in bytes.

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
        self._values = _Kept(max_bytes, size=lambda kept: kept.nbytes, largest=max_bytes // 8)

    def layout(self, store: ResultStore) -> tuple[Hashable, Layout]:
        """The store's version and its layout at that version."""
        version = store.version()
        key = (store, version)
        layout = self._layouts.get(key)
        if layout is None:
            layout = Layout.of(store)
            self._layouts.put(key, layout)
        return version, layout

    def read(self, store: ResultStore, name: str, indexers: Mapping[str, Any],
             landed: Hashable | None = None) -> np.ndarray:
        """``store.read(name, indexers)``'s values, from memory where they are kept: the
        variables of a succeeded store, the cell variables of one still written.

        Parameters
        ----------
        store : ResultStore
        name : str
        indexers : mapping of str to int or list of int
            Positions, as ``isel`` takes them.
        landed : hashable, optional
            For a store still written: what changes whenever a cell of it is done (the
            registry's count of done cells), read before this call. While it stays, the
            done mask is not read again. None reads it at every call.

        The version is read before the layout says whether the store succeeded, so a
        store taken up again meanwhile is at worst kept under a version that is gone.
        """
        version, layout = self.layout(store)
        if self.max_bytes <= 0 or not (layout.succeeded or layout.is_cell(name)):
            return np.asarray(store.read(name, indexers).values)
        key = (store, version, name)
        if layout.succeeded:
            values = self._values.get_or_make(key, lambda _: _frozen(np.asarray(store.read(name).values)))
        else:
            values = self._landed(store, key, landed).values
        return orthogonal(values, layout.dims[name], indexers)

    def _done(self, store: ResultStore, version: Hashable, landed: Hashable | None) -> np.ndarray:
        """The store's done mask, read once per ``landed`` (at each call for None)."""
        if landed is None:
            return store.done_mask()
        return self._values.get_or_make((store, version, "done", landed),
                                        lambda _: _frozen(store.done_mask()))

    def _landed(self, store: ResultStore, key: tuple, landed: Hashable | None) -> _Landed:
        """The cell variable ``key[2]`` of a store still written, every cell done by now
        in it: the done mask, then only the cells done since the kept copy, are read.

        Readers never change a kept copy (they keep a new one), and take no lock of
        the store's writers.
        """
        done = self._done(store, key[1], landed)  # before any values: its cells were written whole
        if key[2] == "done":
            return _Landed(done, done)

        def current(kept: _Landed) -> bool:
            return kept.done is done or np.array_equal(kept.done, done)

        def update(kept: _Landed | None) -> _Landed:
            if kept is None or (kept.done & ~done).any():  # nothing kept, or not this store's
                return _frozen(_Landed(done, np.asarray(store.read(key[2]).values)))
            new = done & ~kept.done
            systems, thetas = np.flatnonzero(new.any(axis=1)), np.flatnonzero(new.any(axis=0))
            read = np.asarray(store.read(key[2], {"system": systems.tolist(),
                                                  cell_dim(store.lazy().dims): thetas.tolist()}).values)
            values = kept.values.copy()
            at_system, at_theta = np.nonzero(new)
            values[at_system, at_theta] = read[np.searchsorted(systems, at_system),
                                               np.searchsorted(thetas, at_theta)]
            return _frozen(_Landed(done, values))

        return self._values.get_or_make(key, update, current)

    @property
    def kept_bytes(self) -> int:
        """Bytes of decoded variables kept now."""
        return self._values.total
