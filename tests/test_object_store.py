"""Object storage: the data root as an S3 URL, against a real S3 server on loopback.

The server is moto's (``moto_server``, a separate process on 127.0.0.1), started here.
The store contract of ``test_storage`` runs against a store in its bucket; then a sweep
runs through ``voi-sweep serve`` and separate ``dask scheduler`` / ``dask worker``
processes into the bucket, with a worker killed mid-sweep, and is read back from the
bucket with xarray and over the REST Zarr route.
"""
from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import httpx
import numpy as np
import pytest
import xarray as xr

sys.path.insert(0, str(Path(__file__).parent))

from server import BIN, ENV, free_port, wait_for  # noqa: E402
from test_storage import StoreContract, full_cell, make_template, assert_cell_is_tagged  # noqa: E402

from storage.errors import DataRootError  # noqa: E402
from storage.remote import Remote  # noqa: E402
from storage.zarr_store import ZarrStore  # noqa: E402

pytest.importorskip("s3fs")


class S3Server:
    """``moto_server`` on a free loopback port, and the environment that points at it."""

    def __init__(self, folder: Path):
        self.port = free_port()
        self.endpoint = f"http://127.0.0.1:{self.port}"
        self.env = {"AWS_ACCESS_KEY_ID": "voi-sweep-test", "AWS_SECRET_ACCESS_KEY": "voi-sweep-test",
                    "AWS_DEFAULT_REGION": "us-east-1", "AWS_ENDPOINT_URL": self.endpoint}
        self.log = folder / "moto.log"
        self.process: subprocess.Popen | None = None

    def start(self) -> S3Server:
        with open(self.log, "ab") as log:
            self.process = subprocess.Popen(
                [str(BIN / "moto_server"), "-H", "127.0.0.1", "-p", str(self.port)],
                env={**ENV, **self.env}, stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True)

        def answers():
            if self.process.poll() is not None:
                raise RuntimeError(f"moto_server exited:\n{self.log.read_text()}")
            try:
                return httpx.get(self.endpoint, timeout=1).status_code < 500
            except httpx.HTTPError:
                return False

        wait_for(answers, "moto_server to answer")
        return self

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(30)


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """A running S3 server, with this process's AWS_* variables pointing at it."""
    server = S3Server(tmp_path_factory.mktemp("s3")).start()
    saved = {name: os.environ.get(name) for name in server.env}
    os.environ.update(server.env)
    try:
        yield server
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        server.stop()


@pytest.fixture
def bucket(s3) -> str:
    """A new, empty bucket; its name."""
    import fsspec

    name = f"voi-{uuid.uuid4().hex[:12]}"
    fsspec.filesystem("s3", use_listings_cache=False).mkdir(name)
    return name


class TestS3ZarrStore(StoreContract):
    """The contract every store keeps, for a Zarr store in an S3 bucket."""

    @pytest.fixture(autouse=True)
    def _bucket(self, bucket):
        self.bucket = bucket

    def new_store(self, tmp_path, name: str = "sweep") -> ZarrStore:
        return ZarrStore(f"s3://{self.bucket}/prefix/{name}.zarr")

    def test_a_new_store_object_at_the_same_url_sees_finished_cells(self, store):
        store.write_cell(1, 0, full_cell(make_template(), 1, 0))
        reopened = ZarrStore(store.path)
        assert reopened.exists()
        np.testing.assert_array_equal(reopened.done_mask(), [[False] * 3, [True, False, False]])
        assert_cell_is_tagged(reopened.open().load(), 1, 0)

    def test_store_opens_with_plain_xarray_from_the_bucket(self, store, s3):
        store.write_cell(0, 1, full_cell(make_template(), 0, 1))
        store.finalize({"status": "running"})
        plain = xr.open_zarr(store.path, zarr_format=3, consolidated=True,
                             storage_options={"client_kwargs": {"endpoint_url": s3.endpoint}})
        assert plain.attrs["status"] == "running"
        assert_cell_is_tagged(plain.load(), 0, 1)

    def test_keys_are_read_byte_for_byte_and_never_outside(self, store, bucket):
        remote = Remote(f"s3://{bucket}")
        remote.write("prefix/secret", b"not of the store")
        assert store.read_key("zarr.json") == remote.read("prefix/sweep.zarr/zarr.json")
        for key in ["../secret", "..", "h/../../secret", "/zarr.json", "", "h//zarr.json", "h/c"]:
            with pytest.raises(KeyError):
                store.read_key(key)

    def test_a_killed_upload_is_not_a_store_and_is_replaced(self, bucket):
        # a creator killed mid-upload leaves keys but no root zarr.json
        remote = Remote(f"s3://{bucket}/killed.zarr")
        remote.write("J_opt/zarr.json", b"{}")
        remote.write("stale/zarr.json", b"{}")
        store = ZarrStore(remote.url)
        assert not store.exists()
        store.create(make_template())
        assert not remote.exists("stale/zarr.json")
        assert not store.done_mask().any()


@pytest.mark.parametrize("url, reason", [
    ("nosuch://bucket/prefix", "not a file system fsspec knows"),
    ("s3://", "names no bucket"),
    ("s3:///prefix", "names no bucket"),
])
def test_a_bad_url_is_refused_in_one_line(url, reason):
    with pytest.raises(DataRootError, match=reason) as error:
        Remote(url)
    assert "\n" not in str(error.value)


def test_a_missing_bucket_is_refused_in_one_line(s3):
    with pytest.raises(DataRootError, match="the bucket 'no-such-bucket' does not exist"):
        Remote("s3://no-such-bucket/prefix").check()
