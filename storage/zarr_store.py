"""One Zarr v3 store per sweep, written cell by cell, readable while it is written.

Layout and ordering, which together make mid-write reads safe:

- ``create`` lays the store out in a scratch directory and renames it into place, so a
  store either exists whole or not at all. It writes the coordinates and attributes
  with xarray, then every data variable as an empty Zarr array (metadata only: no
  chunk is written, so creating a sweep of thousands of cells takes well under a
  second). Variables over (system, theta) are chunked in blocks of one system by
  ``theta_chunk`` theta values, the cells of one task (``storage.dataset``,
  "Chunks"); per-system variables have chunks of 1 along system. The metadata is
  consolidated right away and never changes while cells are written, so readers that
  open the store mid-sweep (``xr.open_zarr``, or over HTTP) get it in one key.
- A task writes its block as one chunk per variable (arrays are padded to the
  dataset's shape), so Zarr does not read the chunk back (except for the last block of
  a system when it is shorter than a chunk: zarr then looks for the chunk first, and
  finds none on a first write), and each chunk lands as one
  file replaced atomically (zarr's LocalStore writes a temporary file, then renames
  it). A reader sees each chunk either absent (the fill value) or whole. A write that
  covers part of a block (a resumed block, some of whose cells were done earlier) is a
  read-modify-write of its chunks: the cells done earlier are read and written back
  unchanged. That is safe because only one task at a time writes a block (the
  coordinator's plan), and, within a process, writes take the store's lock. Zarr v3
  sharding would give the same number of files, but its partial shard writes are
  read-modify-writes too, and its readers need ranged reads of one key.
- All of a block's data chunks are written before its ``done`` chunk. A reader that
  reads ``done`` first and then the data (``ZarrStore.open`` does, and masks cells
  that were not done) can never see part of a cell.
- ``finalize`` records the final attributes and consolidates the metadata again.

Chunks equal to the fill value are not stored (Zarr's default ``write_empty_chunks``
is False); reading them gives the fill value, which is what an unwritten cell holds.

At an fsspec URL (``s3://bucket/prefix/name.zarr``, ``storage.remote``) the same holds
without a rename: ``create`` lays the store out in a local scratch directory and uploads
it with the root ``zarr.json`` last, so the store exists once that key does; each chunk
and each metadata key is one PUT, which replaces an object whole.
"""
from __future__ import annotations

import asyncio
import functools
import math
import os
import shutil
import tempfile
import threading
import uuid
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
import zarr
import zarr.api.asynchronous

from storage.dataset import fill_value
from storage.names import CHANNEL_DONE, cell_dim
from storage.remote import Remote, is_url, local_path
from storage.store import STATES, ResultStore, Schema

__all__ = ["ZarrStore"]

# Chunks smaller than this are stored uncompressed: compressing eight bytes only costs.
_COMPRESS_FROM_BYTES = 1024


def _quiet_consolidate(path) -> None:
    with warnings.catch_warnings():
        # zarr warns that consolidated metadata is not (yet) in the v3 spec; xarray
        # and zarr-python read it, and other readers fall back to the per-array keys.
        warnings.simplefilter("ignore", category=UserWarning)
        zarr.consolidate_metadata(str(path) if isinstance(path, Path) else path, zarr_format=3)


class ZarrStore(ResultStore):
    """A sweep's dataset in a Zarr v3 directory store, or at an fsspec URL.

    Parameters
    ----------
    path : str or pathlib.Path
        The store's directory (``storage.paths.DataRoot.store_path`` derives it from
        the sweep id), or a URL such as ``s3://bucket/prefix/name.zarr``. Several
        ``ZarrStore`` objects, in several processes, may point at the same store:
        writers of different cells never touch the same chunk.
    """

    def __init__(self, path: str | Path):
        # a URL stays a str; the zarr and xarray calls below take ``self._target``
        self._remote = Remote(path) if is_url(path) else None
        self.path = self._remote.url if self._remote else local_path(path)
        self._target = self._remote.zarr_store if self._remote else str(self.path)
        self._seen = False  # at a URL: the store was seen to exist
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._cached_schema: Schema | None = None
        self._arrays: dict[str, Any] = {}
        self._lazy: tuple[Any, xr.Dataset] | None = None

    def __repr__(self) -> str:
        return f"ZarrStore({str(self.path)!r})"

    def __reduce__(self):
        # Unpickled in a worker, a store is that process's one instance for the path,
        # so its opened arrays are reused from task to task.
        return (_shared, (str(self.path),))

    def for_workers(self) -> ZarrStore:
        return self

    @property
    def shared(self) -> bool:
        """Whether the store is at a URL, which workers on any machine reach too."""
        return self._remote is not None

    def systems_stored(self) -> np.ndarray:
        # base alone, read with zarr (xarray would read it through a default Dask client)
        return np.isfinite(self._array("base")[...])

    def exists(self) -> bool:
        if self._remote:
            # once there, a store stays (purge drops the object): one HEAD, not one a request
            self._seen = self._seen or self._remote.exists("zarr.json")
            return self._seen
        return (self.path / "zarr.json").is_file()

    def create(self, template: xr.Dataset) -> None:
        """Lay out the store in a scratch directory, then rename it into place.

        The rename makes creation atomic: a process killed while creating leaves only
        a ``.partial-*`` directory beside the path, never a store that ``exists`` but
        lacks arrays, and a second creator fails instead of mixing two layouts.
        """
        if self._remote:
            self._create_remote(template)
            return
        if self.path.exists():
            raise FileExistsError(f"a store already exists at {self.path}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        scratch = self.path.with_name(f"{self.path.name}.partial-{uuid.uuid4().hex}")
        try:
            self._lay_out(scratch, template)
            # os.rename onto an existing non-empty directory fails: first creator wins
            os.rename(scratch, self.path)
        except OSError as error:
            shutil.rmtree(scratch, ignore_errors=True)
            if self.path.exists():
                raise FileExistsError(f"a store already exists at {self.path}") from error
            raise
        except BaseException:
            shutil.rmtree(scratch, ignore_errors=True)
            raise

    def _create_remote(self, template: xr.Dataset) -> None:
        # No rename on object storage: the root zarr.json, which makes the store exist,
        # is uploaded last. A second creator at the same URL is refused, though not
        # atomically; sweep ids are unique, so only two `voi-sweep run`s could race.
        if self.exists():
            raise FileExistsError(f"a store already exists at {self.path}")
        with tempfile.TemporaryDirectory(prefix="voi-sweep-store-") as scratch:
            self._lay_out(Path(scratch) / "store", template)
            self._remote.upload(Path(scratch) / "store", last="zarr.json")

    @staticmethod
    def _lay_out(path: Path, template: xr.Dataset) -> None:
        coordinates = xr.Dataset(coords=template.coords, attrs=template.attrs)
        coordinates.to_zarr(path, mode="w-", zarr_format=3, consolidated=False)
        layouts = []
        for name, variable in template.data_vars.items():
            leading = 2 if variable.dims[:2] == ("system", cell_dim(template.dims)) else 1
            chunks = variable.encoding.get("chunks")  # () for a scalar (channel_done)
            chunks = tuple((1,) * leading + variable.shape[leading:] if chunks is None else chunks)
            chunk_bytes = math.prod(chunks) * variable.dtype.itemsize
            layouts.append(dict(
                name=name,
                shape=variable.shape,
                chunks=chunks,
                dtype=variable.dtype,
                fill_value=fill_value(variable.dtype),
                dimension_names=variable.dims,
                attributes=dict(variable.attrs),
                compressors="auto" if chunk_bytes >= _COMPRESS_FROM_BYTES else None,
            ))
        _run_concurrently(_create_arrays(str(path), layouts))
        _quiet_consolidate(path)

    def _schema(self) -> Schema:
        if self._cached_schema is not None:  # readers take no lock once it is read
            return self._cached_schema
        with self._lock:
            if self._cached_schema is None:
                if not self.exists():
                    raise FileNotFoundError(f"no store at {self.path}; create it first")
                group = zarr.open_group(self._target, mode="r", zarr_format=3)
                # every coordinate of the dataset is an index: one dim, named like it
                # (a scalar, channel_done, has no dimension names: None)
                dims = {name: tuple(array.metadata.dimension_names or ()) for name, array in group.arrays()}
                arrays = {name: array for name, array in group.arrays() if dims[name] != (name,)}
                states = arrays[STATES][...] if STATES in arrays else None
                self._cached_schema = Schema({
                    name: (dims[name], array.shape, array.dtype) for name, array in arrays.items()
                }, theta_chunk=arrays["done"].chunks[1], states=states)
            return self._cached_schema

    def _array(self, name: str):
        array = self._arrays.get(name)
        if array is not None:  # readers and writers take no lock once it is open
            return array
        with self._lock:
            if name not in self._arrays:
                self._arrays[name] = zarr.open_array(self._target, path=name, mode="r+",
                                                     zarr_format=3)
            return self._arrays[name]

    def _write_chunks(self, writes: list[tuple[str, tuple, np.ndarray]]) -> None:
        if not writes:
            return
        basic, scattered = [], []
        for name, selection, values in writes:
            listed = any(isinstance(index, np.ndarray) for index in selection)
            (scattered if listed else basic).append((self._array(name), selection, values))
        with self._write_lock:
            _write_concurrently(basic)
            for array, selection, values in scattered:  # cells of a resumed block, not contiguous
                array.oindex[selection] = values

    def done_mask(self) -> np.ndarray:
        return np.asarray(self._array("done")[...], dtype=bool)

    def channel_done(self) -> bool:
        # with zarr: xarray keeps a scalar it has read, and lazy() lives until the metadata changes
        return bool(self._schema().channel) and bool(self._array(CHANNEL_DONE)[...])

    def open(self, chunks: Mapping[str, int] | str | None = None) -> xr.Dataset:
        """The dataset as it stands: finished cells, and fill values everywhere else.

        Parameters
        ----------
        chunks : optional
            None (the default) reads the cell variables now, as one consistent
            snapshot in numpy arrays. Anything else is passed to ``xr.open_zarr`` and
            gives dask arrays that are read (and masked) when used; ``{}`` uses the
            store's chunks.
        """
        schema = self._schema()
        dataset = xr.open_zarr(self._target, consolidated=True, zarr_format=3, chunks=chunks)
        # done is read before any data: a cell done now had all of its data written
        # earlier, and cells not done are masked, so no reader sees part of a cell.
        done = dataset["done"].load()
        if schema.channel and not bool(dataset[CHANNEL_DONE].load()):
            # the channel's values are whole once its flag is set, read here first too
            for name in schema.channel:
                dataset[name] = dataset[name].where(False)
        if bool(done.all()):
            return dataset
        for name in schema.cell:
            variable = dataset[name]
            fill = False if variable.dtype == bool else np.nan
            dataset[name] = variable.where(done, fill)
        return dataset

    def read(self, name: str, indexers: Mapping[str, Any] | None = None) -> xr.DataArray:
        """As ``ResultStore.read``, in one round trip to zarr's event loop: ``done`` and
        then the values are awaited one after the other there, so the order that keeps a
        reader from seeing part of a cell holds, and the request thread waits once."""
        dataset = self.lazy()
        indexers = dict(indexers or {})
        selected = dataset[name].isel(indexers)  # lazily: the coordinates, and no data
        if name in dataset.coords:
            return selected.load()
        if name in self._schema().channel:  # small, and hidden until its flag: as in the contract
            return super().read(name, indexers)
        masked = name in self._schema().cell and dataset.attrs.get("status") != "succeeded"
        selection = tuple(indexers.get(dim, slice(None)) for dim in dataset[name].dims)
        done, values = _run_concurrently(_read_done_then(
            self._array("done") if masked else None, selection[:2], self._array(name), selection))
        values = np.asarray(values)
        if masked:
            done = np.asarray(done).reshape(np.shape(done) + (1,) * (values.ndim - np.ndim(done)))
            values = np.where(done, values, False if values.dtype == bool else np.nan)
        return selected.copy(data=values)

    def version(self) -> tuple | str:
        """The root ``zarr.json``'s stamp: its time, inode and size here (``update_attrs``
        replaces the file, so one within a tick of the clock still changes the inode), its
        ETag at a URL."""
        try:
            if self._remote:
                return self._remote.stamp("zarr.json")
            stat = (self.path / "zarr.json").stat()
        except FileNotFoundError:
            raise FileNotFoundError(f"no store at {self.path}; create it first") from None
        return (stat.st_mtime_ns, stat.st_ino, stat.st_size)

    def lazy(self) -> xr.Dataset:
        """The store opened without reading data, reused until its metadata changes.

        Chunks are read from disk whenever values are used (nothing is cached), so a
        reader of a running sweep sees each cell as it lands. No lock: two readers that
        find the metadata changed both open it, and the last one's is kept.
        """
        stamp = self.version()
        opened = self._lazy
        if opened is None or opened[0] != stamp:
            dataset = xr.open_dataset(self._target, engine="zarr", chunks=None, cache=False,
                                      consolidated=True, zarr_format=3)
            opened = self._lazy = (stamp, dataset)
        return opened[1]

    def _key_bytes(self, segments: list[str]) -> bytes:
        if self._remote:
            # plain segments cannot climb out of the prefix: there are no links
            try:
                return self._remote.read("/".join(segments))
            except (FileNotFoundError, IsADirectoryError):
                raise KeyError("/".join(segments)) from None
        path = self.path.joinpath(*segments)
        resolved = path.resolve()
        if self.path.resolve() not in resolved.parents or not resolved.is_file():
            raise KeyError("/".join(segments))
        try:
            # chunks are replaced by rename, so one read gets one whole version
            return resolved.read_bytes()
        except FileNotFoundError:
            raise KeyError("/".join(segments)) from None

    def update_attrs(self, attrs: Mapping[str, Any]) -> None:
        group = zarr.open_group(self._target, mode="r+", zarr_format=3)
        group.attrs.update(dict(attrs))
        _quiet_consolidate(self._target)

    def finalize(self, attrs: Mapping[str, Any] | None = None) -> None:
        """Record ``attrs`` and consolidate the metadata (done even without attrs)."""
        if attrs:
            self.update_attrs(attrs)
        else:
            _quiet_consolidate(self._target)


@functools.lru_cache(maxsize=8)
def _shared(path: str) -> ZarrStore:
    return ZarrStore(path)


async def _create_arrays(path: str, layouts: list[dict]) -> None:
    group = await zarr.api.asynchronous.open_group(store=path, mode="r+", zarr_format=3)
    # metadata only: each array writes its own zarr.json, no chunk
    await asyncio.gather(*(group.create_array(**layout) for layout in layouts))


async def _read_done_then(done, done_selection, array, selection) -> tuple:
    """``done`` (unless None) at its selection, and only then ``array`` at its own."""
    flags = None if done is None else \
        await done._async_array.get_orthogonal_selection(done_selection)
    return flags, await array._async_array.get_orthogonal_selection(selection)


async def _write_chunks(targets) -> None:
    await asyncio.gather(*(
        array._async_array.setitem(selection, chunk) for array, selection, chunk in targets
    ))


def _write_concurrently(targets) -> None:
    """Write basic selections (ints and slices) of several arrays at once.

    Each ``Array.__setitem__`` is one round trip to zarr's event loop (~1-2 ms); a block
    touches some 30 arrays, so the writes are gathered into one round trip instead.
    """
    _run_concurrently(_write_chunks(targets))


def _run_concurrently(coroutine):
    # zarr's own loop thread, the one its synchronous API uses: a private loop would
    # work too, but would start and stop a thread pool on every call.
    from zarr.core.sync import sync

    return sync(coroutine)
