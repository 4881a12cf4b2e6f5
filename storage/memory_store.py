"""An in-memory result store: the same contract as ``ZarrStore``, for tests and small runs."""
from __future__ import annotations

import threading
import warnings
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import xarray as xr
import zarr.storage

from storage.names import CHANNEL_DONE
from storage.store import CellValues, ResultStore, Schema

__all__ = ["MemoryStore"]


class MemoryStore(ResultStore):
    """A sweep's dataset held in this process.

    Writes and reads take one lock, so a reader never sees part of a write; ``open``
    returns a copy that later writes do not change. ``read_key`` lays the dataset out as
    an in-memory Zarr store, again after each write.
    """

    def __init__(self):
        self._lock = threading.RLock()
        self._dataset: xr.Dataset | None = None
        self._cached_schema: Schema | None = None
        self._attrs_changed = 0  # the version: counts create and update_attrs
        self._writes = 0
        self._keys: tuple[int, dict] | None = None  # (writes, the Zarr layout's keys)

    def __repr__(self) -> str:
        return "MemoryStore()"

    def exists(self) -> bool:
        return self._dataset is not None

    def create(self, template: xr.Dataset) -> None:
        with self._lock:
            if self._dataset is not None:
                raise FileExistsError("this memory store has already been created")
            dataset = template.copy(deep=False)
            for name, variable in template.data_vars.items():
                # the template's data are read-only broadcast views
                dataset[name] = variable.copy(data=np.array(variable.values))
            self._dataset = dataset
            self._cached_schema = Schema.of(dataset)
            self._attrs_changed += 1

    def _schema(self) -> Schema:
        if self._cached_schema is None:
            raise FileNotFoundError("this memory store has not been created")
        return self._cached_schema

    def _write_chunks(self, writes: list[tuple[str, tuple, np.ndarray]]) -> None:
        with self._lock:
            self._writes += 1
            for name, selection, values in writes:
                # one integer array at most among the indices: numpy's orthogonal case
                self._dataset.variables[name].values[selection] = values

    def write_cells(self, cells: Iterable[tuple[int, int, CellValues]]) -> None:
        with self._lock:
            super().write_cells(cells)

    def write_channel(self, values: CellValues) -> None:
        with self._lock:
            super().write_channel(values)

    def channel_done(self) -> bool:
        with self._lock:
            return bool(self._schema().channel) and bool(self._dataset[CHANNEL_DONE].values)

    def done_mask(self) -> np.ndarray:
        with self._lock:
            self._schema()
            return self._dataset["done"].values.copy()

    def open(self) -> xr.Dataset:
        with self._lock:
            self._schema()
            return self._dataset.copy(deep=True)

    def lazy(self) -> xr.Dataset:
        return self.open()

    def version(self) -> int:
        with self._lock:
            self._schema()
            return self._attrs_changed

    def _key_bytes(self, segments: list[str]) -> bytes:
        with self._lock:
            self._schema()
            if self._keys is None or self._keys[0] != (self._writes, self._attrs_changed):
                keys: dict = {}
                opened = self.open()
                for variable in opened.variables.values():
                    variable.encoding.pop("chunks", None)  # one chunk per variable will do
                with warnings.catch_warnings():
                    # consolidated metadata is not (yet) in the v3 spec, as ZarrStore says
                    warnings.simplefilter("ignore", category=UserWarning)
                    opened.to_zarr(zarr.storage.MemoryStore(keys), zarr_format=3, consolidated=True)
                self._keys = ((self._writes, self._attrs_changed), keys)
            keys = self._keys[1]
        try:
            return keys["/".join(segments)].to_bytes()
        except KeyError:
            raise KeyError("/".join(segments)) from None

    def update_attrs(self, attrs: Mapping[str, Any]) -> None:
        with self._lock:
            self._schema()
            self._dataset.attrs.update(dict(attrs))
            self._attrs_changed += 1
