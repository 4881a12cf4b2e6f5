"""Where a sweep's files live under the data root, derived from its id and checked.

Layout under the root (``VOI_SWEEP_DATA``)::

    registry.sqlite3          the job registry (in the registry folder, if one is given)
    sweeps/<id>/dataset.zarr  the sweep's Zarr store
    sweeps/<id>/plots/<v>/    its figures, kept for one version of its data

The root is a local folder or an fsspec URL (``s3://bucket/prefix``, see
``storage.remote``). The registry is SQLite, which needs a local file system, so a root
at a URL keeps it in a local registry folder instead.

Only a UUID is accepted as an id, and every path is resolved (following symlinks) and
refused unless it stays inside the root, so neither a crafted id nor a planted symlink
can reach files elsewhere. A URL has no links, and the keys derived from a UUID stay
under its prefix.
"""
from __future__ import annotations

import os
import secrets
import shutil
import uuid
from pathlib import Path, PurePosixPath, PureWindowsPath

from storage.errors import DataRootError, PathError
from storage.remote import Remote, is_url, local_path

__all__ = ["PathError", "DataRoot", "parse_sweep_id", "replace_file"]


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
    """The data directory (or a prefix at a URL), and every path inside it.

    Parameters
    ----------
    root : str or pathlib.Path
        A folder, created if missing, or a URL such as ``s3://bucket/prefix``, whose
        bucket must exist and answer.
    registry : str or pathlib.Path, optional
        The local folder of the job registry, created if missing; by default the root
        when it is a folder. A root at a URL has no registry unless given one.

    Raises
    ------
    storage.errors.DataRootError
        For a URL that cannot be used (``storage.remote.Remote``).
    """

    REGISTRY = "registry.sqlite3"
    SWEEPS = "sweeps"
    STORE = "dataset.zarr"
    PLOTS = "plots"

    def __init__(self, root: str | Path, registry: str | Path | None = None):
        self.remote = Remote(str(root)) if is_url(root) else None
        if self.remote:
            self.remote.check()
            self.root = self.remote.url
        else:
            self.root = local_path(root).expanduser().resolve()
            self.root.mkdir(parents=True, exist_ok=True)
        self.registry_dir = None
        if registry is not None:
            self.registry_dir = local_path(registry).expanduser().resolve()
            self.registry_dir.mkdir(parents=True, exist_ok=True)
        elif not self.remote:
            self.registry_dir = self.root

    def __repr__(self) -> str:
        return f"DataRoot({str(self.root)!r})"

    def inside(self, *parts: str) -> Path:
        """``root / parts``, refused unless it stays inside the root.

        Raises
        ------
        PathError
            For an absolute part, a ``..`` part, or a path that resolves (through
            symlinks) outside the root; for any part under a root at a URL.
        """
        if self.remote:
            raise PathError(f"the data root {self.root} is a URL, not a folder")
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
        """The SQLite file of the job registry.

        Raises
        ------
        storage.errors.DataRootError
            For a root at a URL given no registry folder.
        """
        if self.registry_dir is None:
            raise DataRootError(f"{self.root}: a data root at a URL keeps its registry in a "
                                "local folder, and none was given")
        if self.registry_dir == self.root:
            return self.inside(self.REGISTRY)
        return self.registry_dir / self.REGISTRY

    def sweep_dir(self, sweep_id: uuid.UUID | str) -> Path:
        """The directory of one sweep's files."""
        return self.inside(self.SWEEPS, str(parse_sweep_id(sweep_id)))

    def store_path(self, sweep_id: uuid.UUID | str) -> Path | str:
        """The sweep's Zarr store: a path, or a URL under a root at a URL."""
        if self.remote:
            return self._remote_sweep(sweep_id).join(self.STORE).url
        return self.inside(self.SWEEPS, str(parse_sweep_id(sweep_id)), self.STORE)

    def plots_dir(self, sweep_id: uuid.UUID | str) -> Path:
        """The directory of the sweep's figures."""
        return self.inside(self.SWEEPS, str(parse_sweep_id(sweep_id)), self.PLOTS)

    def _remote_sweep(self, sweep_id: uuid.UUID | str) -> Remote:
        return self.remote.join(self.SWEEPS, str(parse_sweep_id(sweep_id)))

    def figure(self, sweep_id: uuid.UUID | str, name: str, version: str) -> bytes | None:
        """The PNG that ``save_figure`` kept under ``name`` for ``version``, or None."""
        key = f"{self.PLOTS}/{version}/{name}.png"
        if self.remote:
            try:
                return self._remote_sweep(sweep_id).read(key)
            except FileNotFoundError:
                return None
        path = self.inside(self.SWEEPS, str(parse_sweep_id(sweep_id)), key)
        return path.read_bytes() if path.is_file() else None

    def save_figure(self, sweep_id: uuid.UUID | str, name: str, version: str, png: bytes) -> None:
        """Keep a figure's PNG under ``name`` for one version of the sweep's data (a
        sweep that is retried ends again as a new version), and drop those kept for
        other versions. It replaces the last one whole: no reader sees half."""
        key = f"{self.PLOTS}/{version}/{name}.png"
        if self.remote:
            remote = self._remote_sweep(sweep_id)
            try:
                folders = remote.fs.ls(remote.key(self.PLOTS), detail=False)
            except FileNotFoundError:
                folders = []
            for folder in folders:
                if folder.rstrip("/").rsplit("/", 1)[-1] != version:
                    remote.fs.rm(folder, recursive=True)
            remote.write(key, png)
            return
        plots = self.plots_dir(sweep_id)
        if plots.is_dir():
            for folder in plots.iterdir():
                if folder.name != version and folder.is_dir() and not folder.is_symlink():
                    shutil.rmtree(folder, ignore_errors=True)
        path = self.inside(self.SWEEPS, str(parse_sweep_id(sweep_id)), key)
        path.parent.mkdir(parents=True, exist_ok=True)
        replace_file(path, png)

    def scratch_dir(self, sweep_id: uuid.UUID | str) -> Path | None:
        """A local folder for the sweep's temporary files (a download being written): its
        own folder, or None (the system's temporary folder) under a root at a URL."""
        return None if self.remote else self.sweep_dir(sweep_id)

    def purge(self, sweep_id: uuid.UUID | str) -> bool:
        """Delete the sweep's files; False if there were none.

        Atomic and idempotent: the sweep's directory is renamed aside first (one rename:
        a reader sees all of it or none), then deleted. Of two purges at once, one
        renames it and deletes it, the other finds nothing and returns False.
        A symlinked sweep directory is refused by ``sweep_dir`` before anything is
        removed, so purging never deletes outside the root.
        """
        if self.remote:
            return self._remote_sweep(sweep_id).remove()
        directory = self.sweep_dir(sweep_id)
        if directory.is_symlink():
            raise PathError(f"{str(directory)!r} is a symlink; refusing to delete through it")
        aside = directory.with_name(f".purging-{directory.name}-{secrets.token_hex(4)}")
        try:
            os.rename(directory, aside)
        except FileNotFoundError:
            return False
        shutil.rmtree(aside)
        return True


def replace_file(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file beside it, so that a reader sees
    the old file or the new one, never half of one. The file gets the usual mode (0644
    under a umask of 022), as ``open`` would give it."""
    # not tempfile.mkstemp, whose file is 0600 whatever the umask
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp")
    handle = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(handle, "wb") as file:
            file.write(data)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
