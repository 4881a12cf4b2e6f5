"""The result-store interface shared by every engine (like xarray's ``backends/common.py``).

A store holds one sweep's dataset (``storage.dataset``). The life of a store:

1. ``create(template)`` once, before any cell runs;
2. ``write_system`` per system and ``write_cell`` / ``write_cells`` per finished cell, in
   any order, from any thread; each write covers whole cells, and a cell's ``done``
   flag is set only after all its data is written. Cells are chunked in blocks of
   ``theta_chunk()`` theta values of one system: processes that write concurrently
   write different blocks;
   A sweep with a channel writes it once with ``write_channel``, its ``channel_done``
   flag last;
3. ``finalize(attrs)`` once the sweep ends (records attributes; the Zarr store
   consolidates its metadata).

Readers call ``open()`` or ``read()`` at any time and see, for every cell, either its
finished values or fill values. ``done_mask()`` says which cells are finished, which is
what a resumed sweep needs (and ``channel_done()`` whether the channel is). A store whose ``status`` attribute is ``"succeeded"`` is
complete: every cell is done and no writer is left, so ``read`` skips the done mask. A
writer that takes up a store again first sets ``status`` to ``"running"``.

Values for a cell are given as a mapping from variable name to array (or as an
``xarray.Dataset``), without the system and theta dims. Variables left out hold their
fill value. Arrays shorter than the dataset along ``k``, ``row``, ``col`` or a grid dim
are padded with NaN; longer arrays are refused (see ``storage.dataset``). A system with
fewer states than the dataset's grid dims gives its grid functions on its own axes; they
are placed at the middle of the others ("Systems of different sizes" there).
"""
from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import xarray as xr

from storage.dataset import LATER_CELL_VARIABLES, PADDED_DIMS, grid_axis, padding_index
from storage.names import CHANNEL_DONE, CHANNEL_JOINT, CHANNEL_JOINT_LAW, CHANNEL_JOINT_VOI, CHANNEL_VARIABLES
from storage.errors import StoreError
from storage.names import STATES, cell_dim

__all__ = ["ResultStore", "StoreError", "CellValues", "Schema", "Block"]

CellValues = Mapping[str, Any] | xr.Dataset

# Key segments zarr writes: names of arrays and groups, chunk indices, zarr.json.
_KEY_SEGMENT = re.compile(r"[A-Za-z0-9_\-.]+")


@dataclass(frozen=True)
class _Variable:
    dims: tuple[str, ...]
    shape: tuple[int, ...]
    dtype: np.dtype


def _paddable(dim: str) -> bool:
    return dim in PADDED_DIMS or grid_axis(dim) is not None


class Schema:
    """Names, dims, shapes and dtypes of a dataset's variables; checks and pads writes.

    Parameters
    ----------
    variables : mapping
        Data variable name to (dims, shape, dtype); ``system`` and ``theta`` must be
        among the dims of the cell variables.
    theta_chunk : int
        Theta values per chunk of the cell variables (``storage.dataset``, "Chunks").
    states : sequence of int, optional
        Each system's n (the ``n_states`` coordinate); None when all have the dataset's.
    """

    def __init__(self, variables: Mapping[str, tuple[tuple[str, ...], tuple[int, ...], Any]],
                 theta_chunk: int = 1, states=None):
        self.variables = {
            name: _Variable(tuple(dims), tuple(shape), np.dtype(dtype))
            for name, (dims, shape, dtype) in variables.items()
        }
        sizes = {}
        for variable in self.variables.values():
            sizes.update(zip(variable.dims, variable.shape))
        self.axis = cell_dim(sizes)  # theta, or rate in a sweep by rate
        self.systems, self.thetas = sizes["system"], sizes[self.axis]
        self.theta_chunk = int(theta_chunk)
        self.states = None if states is None else [int(n) for n in states]
        self.cell = [
            name for name, variable in self.variables.items()
            if variable.dims[:2] == ("system", self.axis) and name != "done"
        ]
        self.system = [
            name for name, variable in self.variables.items()
            if variable.dims[:1] == ("system",) and self.axis not in variable.dims
        ]
        self.channel = [name for name in self.variables
                        if name in CHANNEL_VARIABLES or name in CHANNEL_JOINT or name in CHANNEL_JOINT_LAW
                        or name in CHANNEL_JOINT_VOI]

    @classmethod
    def of(cls, dataset: xr.Dataset) -> Schema:
        """The schema of a dataset (only its metadata is read)."""
        chunks = dataset["done"].encoding.get("chunks") or (1, dataset.sizes[cell_dim(dataset.dims)])
        states = dataset[STATES].values if STATES in dataset.coords else None
        return cls({
            name: (variable.dims, variable.shape, variable.dtype)
            for name, variable in dataset.data_vars.items()
        }, theta_chunk=chunks[1], states=states)

    def _check_index(self, system_index: int, theta_index: int | None = None) -> None:
        if not 0 <= system_index < self.systems:
            raise StoreError(f"system index {system_index} outside 0..{self.systems - 1}")
        if theta_index is not None and not 0 <= theta_index < self.thetas:
            raise StoreError(f"theta index {theta_index} outside 0..{self.thetas - 1}")

    def _full(self, name: str, value: Any, leading: int, system_index: int) -> np.ndarray:
        """``value`` padded to the dataset's shape without its ``leading`` dims.

        A system with fewer states than the grid dims gives a grid function on its own
        axes (the leading grid dims); it is placed at the middle of the others.
        """
        variable = self.variables[name]
        dims, shape = variable.dims[leading:], variable.shape[leading:]
        n = None if self.states is None else self.states[system_index]
        lacking = 0 if n is None else sum(grid_axis(dim) is not None and grid_axis(dim) >= n
                                          for dim in dims)
        if lacking and lacking == len(dims):
            raise StoreError(f"{name}: system {system_index} has n = {n}, no axis {dims[0][1:]}")
        own = len(dims) - lacking  # the lacking grid dims are the trailing ones
        if isinstance(value, xr.DataArray):
            value = value.squeeze([d for d in ("system", self.axis) if d in value.dims], drop=True)
            value = value.transpose(*[d for d in dims if d in value.dims]).values
        array = np.asarray(value)
        if array.dtype.kind == "c":
            raise StoreError(f"{name}: complex values")
        array = self._padded(name, array.astype(variable.dtype, copy=False), dims[:own], shape[:own])
        if not lacking:
            return array
        embedded = np.full(shape, np.nan, dtype=variable.dtype)
        embedded[(Ellipsis, *(padding_index(size) for size in shape[own:]))] = array
        return embedded

    @staticmethod
    def _padded(name: str, array: np.ndarray, dims: tuple[str, ...], shape: tuple[int, ...]) -> np.ndarray:
        """``array`` padded with NaN to ``shape``; refused where it cannot be."""
        if array.shape == shape:
            return array
        if array.ndim != len(dims):
            raise StoreError(f"{name}: expected dims {dims}, got an array of shape {array.shape}")
        padding = []
        for dim, have, want in zip(dims, array.shape, shape):
            if have > want or (have < want and not _paddable(dim)):
                grid = have > want and dim not in PADDED_DIMS and _paddable(dim)
                hint = " (resample the cell's grid first)" if grid else ""
                raise StoreError(
                    f"{name}: {have} values along {dim}, the dataset holds {want}{hint}")
            padding.append((0, want - have))
        return np.pad(array, padding, constant_values=np.nan)

    def prepare_cell(self, system_index: int, theta_index: int,
                     values: CellValues) -> dict[str, np.ndarray]:
        """Check one cell's values and pad each to the dataset (no system and theta dims)."""
        self._check_index(system_index, theta_index)
        items = values.data_vars.items() if isinstance(values, xr.Dataset) else values.items()
        prepared = {}
        for name, value in items:
            if name == "done":
                raise StoreError("done: set by the store once the cell's data is written")
            if name not in self.cell:
                if name in LATER_CELL_VARIABLES:
                    continue  # a store laid out before this variable existed
                raise StoreError(f"{name}: not a cell variable of this dataset")
            prepared[name] = self._full(name, value, 2, system_index)
        return prepared

    def prepare_cells(self, cells: Iterable[tuple[int, int, CellValues]]) -> list[Block]:
        """Check cells and group them into writes of one block each (see ``Block``).

        A variable given for some cells of a block and not for others is written with
        its fill value for the others.
        """
        grouped: dict[tuple[int, int], dict[int, dict[str, np.ndarray]]] = {}
        for i, j, values in cells:
            prepared = self.prepare_cell(i, j, values)
            grouped.setdefault((i, j // self.theta_chunk), {})[j] = prepared
        blocks = []
        for (i, _), by_theta in grouped.items():
            thetas = sorted(by_theta)
            data = {}
            for name in dict.fromkeys(name for cell in by_theta.values() for name in cell):
                variable = self.variables[name]
                fill = np.array(False if variable.dtype == bool else np.nan, dtype=variable.dtype)
                data[name] = np.stack([
                    by_theta[j].get(name, np.broadcast_to(fill, variable.shape[2:]))
                    for j in thetas])
            blocks.append(Block(i, np.array(thetas), data))
        return blocks

    def prepare_system(self, system_index: int, values: CellValues) -> dict[str, np.ndarray]:
        """Check one system's values and pad each to the dataset (no system dim)."""
        self._check_index(system_index)
        items = values.data_vars.items() if isinstance(values, xr.Dataset) else values.items()
        prepared = {}
        for name, value in items:
            if name not in self.system:
                raise StoreError(f"{name}: not a per-system variable of this dataset")
            prepared[name] = self._full(name, value, 1, system_index)
        return prepared


    def prepare_channel(self, values: CellValues) -> dict[str, np.ndarray]:
        """Check the channel's values: every channel variable, each at its full shape.

        Raises
        ------
        StoreError
            When the dataset has no channel, for a variable that is not the channel's,
            one missing, or one of another shape (nothing is padded here: the budget,
            slots and policy axes are the sweep's own).
        """
        if not self.channel:
            raise StoreError("channel: this dataset has no channel")
        items = dict(values.data_vars.items() if isinstance(values, xr.Dataset) else values.items())
        unknown = [name for name in items if name not in self.channel]
        if unknown:
            raise StoreError(f"{unknown[0]}: not a channel variable of this dataset")
        missing = [name for name in self.channel if name not in items]
        if missing:
            raise StoreError(f"{missing[0]}: missing; the channel is written whole")
        prepared = {}
        for name in self.channel:
            variable = self.variables[name]
            value = items[name]
            if isinstance(value, xr.DataArray):
                value = value.transpose(*variable.dims).values
            array = np.asarray(value)
            if array.dtype.kind == "c":
                raise StoreError(f"{name}: complex values")
            if array.shape != variable.shape:
                raise StoreError(f"{name}: expected shape {variable.shape} along {variable.dims}, "
                                 f"got {array.shape}")
            if np.dtype(variable.dtype).kind in "iu":  # the joint law: a cast would hide NaN or 2.5
                limits = np.iinfo(variable.dtype)
                if array.dtype.kind not in "iu" or array.size and (array.min() < limits.min
                                                                   or array.max() > limits.max):
                    raise StoreError(f"{name}: expected integers in {limits.min}..{limits.max}, "
                                     f"got {array.dtype} values")
            prepared[name] = array.astype(variable.dtype, copy=False)
        return prepared


@dataclass(frozen=True)
class Block:
    """Cells of one system within one chunk along theta, ready to write.

    Attributes
    ----------
    system : int
    thetas : ndarray of int, shape (k,)
        Increasing theta indices, all within one block of ``Schema.theta_chunk``.
    data : dict of str to ndarray
        Variable name to values of shape (k, ...) (the dataset's shape without its
        system and theta dims).
    """

    system: int
    thetas: np.ndarray
    data: dict

    @property
    def selection(self) -> tuple:
        """The index of these cells along (system, theta): a slice where contiguous."""
        first, last = int(self.thetas[0]), int(self.thetas[-1])
        if last - first + 1 == len(self.thetas):
            return (self.system, slice(first, last + 1))
        return (self.system, self.thetas)


class ResultStore(ABC):
    """One sweep's dataset, written cell by cell and readable at any time."""

    @abstractmethod
    def exists(self) -> bool:
        """Whether ``create`` has been called (by this or an earlier process)."""

    @abstractmethod
    def create(self, template: xr.Dataset) -> None:
        """Lay out the dataset from ``storage.dataset.template``; refuse if it exists.

        Raises
        ------
        FileExistsError
            If the store already exists.
        """

    @abstractmethod
    def _schema(self) -> Schema:
        """The dataset's schema (raises FileNotFoundError before ``create``)."""

    @abstractmethod
    def _write_chunks(self, writes: list[tuple[str, tuple, np.ndarray]]) -> None:
        """Write values: (variable, selection of its leading dims, values).

        A selection is a tuple of ints, slices and integer arrays (orthogonal indexing,
        as ``numpy`` and ``zarr.Array.oindex``): ``(system,)`` for a per-system
        variable, ``Block.selection`` for cells. Writes to one chunk arrive in one
        call at most once.
        """

    @abstractmethod
    def done_mask(self) -> np.ndarray:
        """Which cells are finished, bool array of shape (systems, thetas)."""

    @abstractmethod
    def open(self) -> xr.Dataset:
        """The dataset as it stands: finished cells and fill values, never part of a cell."""

    @abstractmethod
    def lazy(self) -> xr.Dataset:
        """The dataset with coordinates and attributes read, and data read when used.

        Cells are not masked here: use ``read`` for values, which masks cells that were
        not done.
        """

    def read(self, name: str, indexers: Mapping[str, Any] | None = None) -> xr.DataArray:
        """One variable at positional ``indexers``, reading only what they select.

        Parameters
        ----------
        name : str
            A data variable or coordinate of the dataset.
        indexers : mapping, optional
            Dim name to position, positions or slice (as ``DataArray.isel``).

        Returns
        -------
        xarray.DataArray
            In memory. Cells not done hold fill values, as in ``open``.
        """
        dataset = self.lazy()
        indexers = dict(indexers or {})
        variable = dataset[name]
        schema = self._schema()
        if name in schema.channel and dataset.attrs.get("status") != "succeeded":
            done = self.channel_done()  # first, as for cells: values read after it are whole
            values = variable.isel(indexers).load()
            return values if done else values.where(False)
        if name not in schema.cell or dataset.attrs.get("status") == "succeeded":
            return variable.isel(indexers).load()
        # done first, as in open: data of a cell done now was written before
        done = dataset["done"].isel({d: i for d, i in indexers.items() if d in ("system", schema.axis)})
        done = done.load()
        values = variable.isel(indexers).load()
        return values.where(done, False if values.dtype == bool else np.nan)

    @abstractmethod
    def version(self) -> Hashable:
        """What changes whenever the dataset's attributes change (``update_attrs``,
        ``finalize``), read afresh at each call: equal values mean the same attributes.

        A store whose ``status`` is "succeeded" holds the same values for as long as its
        version stays the same (a writer sets ``status`` first, and ends with its own
        ``finished`` time), which is what lets a reader keep them (``service.reads``).
        At a URL the version is the content's ETag: the very same attributes written
        again are the same version.
        """

    def read_key(self, key: str) -> bytes:
        """The bytes of one key of the dataset laid out as a Zarr v3 store, with its
        metadata consolidated (``zarr.json``, ``cost/c/0/0/0``, ...), so that
        ``xr.open_zarr(url, zarr_format=3, consolidated=True)`` reads it over HTTP.

        Only plain segments are keys: no ``..``, no hidden or temporary files.

        Raises
        ------
        KeyError
            For a missing key, or one that is not a key of this store.
        """
        segments = key.split("/")
        if not key or any(not s or s.startswith(".") or not _KEY_SEGMENT.fullmatch(s)
                          for s in segments):
            raise KeyError(key)
        return self._key_bytes(segments)

    @abstractmethod
    def _key_bytes(self, segments: list[str]) -> bytes:
        """The bytes of the key of these plain segments; KeyError if there is none."""

    @abstractmethod
    def update_attrs(self, attrs: Mapping[str, Any]) -> None:
        """Add or replace dataset attributes (JSON-compatible values)."""

    def finalize(self, attrs: Mapping[str, Any] | None = None) -> None:
        """Record final attributes once the sweep has ended."""
        if attrs:
            self.update_attrs(attrs)

    def for_workers(self) -> ResultStore | None:
        """A picklable handle through which Dask workers write their own cells, or None.

        None (the default) means the store lives in this process only, so the
        coordinator writes every cell itself.
        """
        return None

    @property
    def shared(self) -> bool:
        """Whether workers on other machines reach this store too (object storage), so
        that they can write their own cells whatever cluster runs them."""
        return False

    def systems_stored(self) -> np.ndarray:
        """Which systems have their matrices and ``base`` written, bool of shape (systems,)."""
        return np.isfinite(self.open()["base"].values)

    def write_system(self, system_index: int, values: CellValues) -> None:
        """Write a system's matrices and ``base``.

        Parameters
        ----------
        system_index : int
        values : mapping or xarray.Dataset
            Per-system variables (A..Xi with dims (row, col); base a scalar).
        """
        prepared = self._schema().prepare_system(system_index, values)
        self._write_chunks([(name, (system_index,), array) for name, array in prepared.items()])

    def write_cell(self, system_index: int, theta_index: int, values: CellValues) -> None:
        """Write one finished cell, then mark it done.

        Parameters
        ----------
        system_index, theta_index : int
            Positions along ``system`` and ``theta``.
        values : mapping or xarray.Dataset
            Cell variables without the system and theta dims.

        Raises
        ------
        StoreError
            For an unknown variable, a wrong shape or an index out of range; nothing
            of the cell is written then.
        """
        self.write_cells([(system_index, theta_index, values)])

    def write_cells(self, cells: Iterable[tuple[int, int, CellValues]]) -> None:
        """Write several finished cells: all their data first, then their done flags.

        Every cell is checked before anything is written. Cells of one block (one
        system, one chunk along theta) are written together, as one chunk per variable
        when they fill the block. Processes writing one store concurrently must write
        different blocks (the coordinator gives each task one block); threads of one
        process may write any cells.

        Rewriting a finished cell with different values is not atomic for readers;
        sweeps never do that, since a cell's values are determined by its coordinates
        and seed.
        """
        blocks = self._schema().prepare_cells(cells)
        self._write_chunks([
            (name, block.selection, values) for block in blocks for name, values in block.data.items()
        ])
        # Last, so that a reader who sees done=True for a cell finds all of its data.
        self._write_chunks([
            ("done", block.selection, np.ones(len(block.thetas), dtype=bool)) for block in blocks
        ])

    def write_channel(self, values: CellValues) -> None:
        """Write the channel's values, all of them, then set ``channel_done``.

        Parameters
        ----------
        values : mapping or xarray.Dataset
            Every channel variable (``storage.names.CHANNEL_VARIABLES``) at its full
            shape: (budget,), (budget, system), (slots,), (slots, channel_policy) and
            (slots, channel_policy, system); with ``joint``, CHANNEL_JOINT's scalars and
            CHANNEL_JOINT_LAW's law and CHANNEL_JOINT_VOI's ranking (joint_s1, joint_s2) too.

        Raises
        ------
        StoreError
            See ``Schema.prepare_channel``; nothing is written then.
        """
        prepared = self._schema().prepare_channel(values)
        self._write_chunks([(name, (), array) for name, array in prepared.items()])
        # Last, so that a reader who sees the flag finds every channel value.
        self._write_chunks([(CHANNEL_DONE, (), np.array(True))])

    def channel_done(self) -> bool:
        """Whether the channel is written; False for a sweep without one."""
        if not self._schema().channel:
            return False
        return bool(self.read(CHANNEL_DONE).values)

    def theta_chunk(self) -> int:
        """Theta values per chunk of the cell variables: a task's batch of cells of one
        system should be one block, theta indices k * theta_chunk .. (k + 1) * theta_chunk - 1."""
        return self._schema().theta_chunk
