"""Where a sweep's files live under the data root, derived from its id and checked.

Layout under the root (``VOI_SWEEP_DATA``)::

    registry.sqlite3          the job registry
    sweeps/<id>/dataset.zarr  the sweep's Zarr store
    sweeps/<id>/plots/        its figures

Only a UUID is accepted as an id, and every path is resolved (following symlinks) and
refused unless it stays inside the root, so neither a crafted id nor a planted symlink
can reach files elsewhere.
"""
from __future__ import annotations

import shutil
import uuid
from pathlib import Path, PurePosixPath, PureWindowsPath

from storage.errors import PathError

__all__ = ["PathError", "DataRoot", "parse_sweep_id"]


def parse_sweep_id(sweep_id: uuid.UUID | str) -> uuid.UUID:
    """The sweep id as a UUID; anything else is refused.

    Raises
    ------
    PathError
        If ``sweep_id`` is not a UUID in its canonical or hex form.
    """
    if isinstance(sweep_id, uuid.UUID):
        return sweep_id
    text = str(sweep_id)
    try:
        parsed = uuid.UUID(text)
    except (ValueError, AttributeError, TypeError):
        raise PathError(f"not a sweep id (a UUID): {text!r}") from None
    # uuid.UUID also accepts braces and "urn:uuid:"; only the plain forms name files
    if text.lower() not in (str(parsed), parsed.hex):
        raise PathError(f"not a sweep id (a UUID): {text!r}")
    return parsed


class DataRoot:
    """The data directory, and every path inside it.

    Parameters
    ----------
    root : str or pathlib.Path
        Created if missing.
    """

    REGISTRY = "registry.sqlite3"
    SWEEPS = "sweeps"
    STORE = "dataset.zarr"
    PLOTS = "plots"

    def __init__(self, root: str | Path):
        self.root = Path(root).expanduser().resolve()
        self.root.mkdir(parents=True, exist_ok=True)

    def __repr__(self) -> str:
        return f"DataRoot({str(self.root)!r})"

    def inside(self, *parts: str) -> Path:
        """``root / parts``, refused unless it stays inside the root.

        Raises
        ------
        PathError
            For an absolute part, a ``..`` part, or a path that resolves (through
            symlinks) outside the root.
        """
        for part in parts:
            pure = [PurePosixPath(part), PureWindowsPath(part)]
            if any(p.is_absolute() or p.anchor for p in pure):
                raise PathError(f"absolute path refused: {part!r}")
            if any(".." in p.parts for p in pure):
                raise PathError(f"'..' refused in path: {part!r}")
        path = self.root.joinpath(*parts)
        resolved = path.resolve()
        if resolved != self.root and self.root not in resolved.parents:
            raise PathError(f"{str(path)!r} resolves to {str(resolved)!r}, outside the data "
                            f"root {str(self.root)!r}")
        return path

    @property
    def registry_path(self) -> Path:
        """The SQLite file of the job registry."""
        return self.inside(self.REGISTRY)

    def sweep_dir(self, sweep_id: uuid.UUID | str) -> Path:
        """The directory of one sweep's files."""
        return self.inside(self.SWEEPS, str(parse_sweep_id(sweep_id)))

    def store_path(self, sweep_id: uuid.UUID | str) -> Path:
        """The sweep's Zarr store."""
        return self.inside(self.SWEEPS, str(parse_sweep_id(sweep_id)), self.STORE)

    def plots_dir(self, sweep_id: uuid.UUID | str) -> Path:
        """The directory of the sweep's figures."""
        return self.inside(self.SWEEPS, str(parse_sweep_id(sweep_id)), self.PLOTS)

    def purge(self, sweep_id: uuid.UUID | str) -> bool:
        """Delete the sweep's files; False if there were none.

        A symlinked sweep directory is refused by ``sweep_dir`` before anything is
        removed, so purging never deletes outside the root.
        """
        directory = self.sweep_dir(sweep_id)
        if directory.is_symlink():
            raise PathError(f"{str(directory)!r} is a symlink; refusing to delete through it")
        if not directory.exists():
            return False
        shutil.rmtree(directory)
        return True
