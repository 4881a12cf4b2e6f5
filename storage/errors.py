"""The errors of ``storage``, under one base class, ``StorageError``.

Each also subclasses the built-in it refines (``ValueError``, ``KeyError``), so callers
that catch those keep working.
"""
from __future__ import annotations

__all__ = ["StorageError", "StoreError", "PathError", "DataRootError", "RegistryError", "SweepNotFound",
           "InvalidTransition"]


class StorageError(Exception):
    """Base class of every error raised by ``storage``."""


class StoreError(StorageError, ValueError):
    """A write or a layout does not fit the dataset: unknown variable, wrong shape, bad
    index, or a store that holds another sweep."""


class PathError(StorageError, ValueError):
    """A sweep id or a path would leave the data root, or is not an id at all."""


class DataRootError(StorageError, ValueError):
    """The data root cannot be used: an unknown URL scheme, no bucket, a bucket that does
    not exist or refuses these credentials."""


class RegistryError(StorageError, ValueError):
    """A registry query out of its domain: unknown status, page size, offset."""


class SweepNotFound(StorageError, KeyError):
    """No sweep with this id is registered."""

    def __str__(self) -> str:
        return f"no sweep with id {self.args[0]}"


class InvalidTransition(StorageError, ValueError):
    """The requested status cannot follow the sweep's current status."""
