"""A prefix at an fsspec URL (``s3://bucket/prefix``): what the stores and the data root
need of object storage.

Credentials and the endpoint come from the file system's own configuration, for S3
botocore's chain: AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY (or a profile, or an
instance role), AWS_ENDPOINT_URL or AWS_ENDPOINT_URL_S3 for a server other than AWS
(MinIO, moto), AWS_DEFAULT_REGION. Nothing here reads them itself, so a Dask worker that
unpickles a store finds the same bucket through its own environment.

Object stores have no rename, so nothing here is atomic across keys; each key is (one
PUT replaces an object whole, and readers see the old version or the new one). The Zarr
store builds its guarantees on that: a store exists once its root ``zarr.json`` is
written, and that key is written last.
"""
from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

from fsspec.core import split_protocol, url_to_fs

from storage.errors import DataRootError

__all__ = ["is_url", "Remote"]

# Listings are never cached: a cached listing would hide keys that another process (a
# worker, a second reader) has written since, or report deleted ones.
_OPTIONS = {"use_listings_cache": False}
# s3fs asks for an object's size (a HEAD) before each whole read, to split large objects
# into parallel ranges; chunks are small, so that only doubles the requests.
_PROTOCOL_OPTIONS = {"s3": {"max_concurrency": 1}, "s3a": {"max_concurrency": 1}}


def is_url(location: Any) -> bool:
    """Whether ``location`` is a URL of a file system other than this machine's.

    ``file://`` URLs and plain paths (str or ``os.PathLike``) are local.
    """
    if not isinstance(location, str):
        return False
    protocol, _ = split_protocol(location)
    return protocol not in (None, "file", "local")


def local_path(location: str | Path) -> Path:
    """The local path of a plain path or a ``file://`` URL."""
    if isinstance(location, str):
        protocol, path = split_protocol(location)
        if protocol in ("file", "local"):
            return Path(path)
    return Path(location)


class Remote:
    """A prefix of an fsspec file system, by URL.

    Parameters
    ----------
    url : str
        ``protocol://bucket/prefix``; a trailing slash is ignored.

    Raises
    ------
    storage.errors.DataRootError
        For a protocol fsspec does not know, one whose package is not installed (s3fs
        for s3://), or a URL that names no bucket.
    """

    def __init__(self, url: str):
        protocol, _ = split_protocol(url)
        self.options = {**_OPTIONS, **_PROTOCOL_OPTIONS.get(protocol, {})}
        try:
            self.fs, path = url_to_fs(url, **self.options)
        except ValueError as error:  # "Protocol not known: ..."
            raise DataRootError(f"{url}: {protocol!r} is not a file system fsspec knows "
                                f"({error})") from None
        except ImportError as error:
            raise DataRootError(f"{url}: {error}") from None
        self.path = path.rstrip("/")
        if not self.path or self.path.startswith("/"):
            raise DataRootError(f"{url}: names no bucket (write {protocol}://BUCKET/PREFIX)")
        self.protocol = protocol
        self.url = f"{protocol}://{self.path}"

    def __repr__(self) -> str:
        return f"Remote({self.url!r})"

    @property
    def bucket(self) -> str:
        return self.path.split("/", 1)[0]

    def join(self, *parts: str) -> Remote:
        return Remote("/".join([self.url, *parts]))

    def key(self, key: str) -> str:
        """The file system's path of ``key`` under this prefix."""
        return f"{self.path}/{key}" if key else self.path

    @functools.cached_property
    def zarr_store(self):
        """A ``zarr.storage.FsspecStore`` at this prefix (for zarr and xarray)."""
        from zarr.storage import FsspecStore

        return FsspecStore.from_url(self.url, storage_options=dict(self.options))

    def exists(self, key: str) -> bool:
        return self.fs.isfile(self.key(key))

    def read(self, key: str) -> bytes:
        """The bytes of ``key``; FileNotFoundError if it is missing (or is a prefix)."""
        return self.fs.cat_file(self.key(key))

    def write(self, key: str, data: bytes) -> None:
        """Replace ``key`` whole (one PUT)."""
        self.fs.pipe_file(self.key(key), data)

    def stamp(self, key: str) -> str:
        """What changes whenever ``key`` is written: its ETag, else its size and time."""
        info = self.fs.info(self.key(key))
        return str(info.get("ETag") or (info.get("size"), info.get("LastModified"), info.get("mtime")))

    def upload(self, folder: Path, last: str) -> None:
        """Copy the files under ``folder`` to this prefix, the key ``last`` after all others.

        Whatever the prefix held before is deleted first, so that a killed upload leaves
        nothing behind that the next one would mix in.
        """
        self.remove()
        files = sorted(p for p in Path(folder).rglob("*") if p.is_file())
        keys = [p.relative_to(folder).as_posix() for p in files]
        first = [(str(p), self.key(k)) for p, k in zip(files, keys) if k != last]
        if first:
            self.fs.put([lpath for lpath, _ in first], [rpath for _, rpath in first])
        self.fs.put_file(str(Path(folder) / last), self.key(last))

    def remove(self) -> bool:
        """Delete every key under this prefix; False if there was none."""
        if not self.fs.find(self.path):
            return False
        self.fs.rm(self.path, recursive=True)
        return True

    def check(self) -> None:
        """Refuse a bucket that does not exist or cannot be read with these credentials.

        Raises
        ------
        storage.errors.DataRootError
            In one line, with the file system's reason.
        """
        try:
            self.fs.ls(self.bucket, detail=False)
        except FileNotFoundError:
            raise DataRootError(f"{self.url}: the bucket {self.bucket!r} does not exist") from None
        except PermissionError as error:
            raise DataRootError(f"{self.url}: access refused to the bucket {self.bucket!r} "
                                f"(check the credentials): {_one_line(error)}") from None
        except Exception as error:  # noqa: BLE001 - any failure to reach it, said in one line
            raise DataRootError(f"{self.url}: cannot reach the bucket {self.bucket!r}: "
                                f"{type(error).__name__}: {_one_line(error)}") from None


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split())
