"""Object storage: the data root as an S3 URL, against a real S3 server on loopback.

The server is moto's (``moto_server``, a separate process on 127.0.0.1), started here
with its access control on: two IAM users, "workers" who may write anything and "api"
who may not write a cell's ``done`` flag, so that a coordinator writing cells itself
would fail the sweep. The store contract of ``test_storage`` runs against a store in its
bucket (slow; a few of its claims by default). A sweep then runs through ``voi-sweep
serve`` and separate ``dask scheduler`` / ``dask worker`` processes into the bucket, a
worker killed mid-sweep, and is read back from the bucket with xarray, over the REST
Zarr route, and compared with ``voi-sweep run`` into the same bucket.
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import uuid
from pathlib import Path

import dask
import httpx
import numpy as np
import pytest
import xarray as xr
from dask.distributed import Client as DaskClient

from cluster import Cluster
from server import BIN, ENV, Server, free_port
from service.client import Client
from service.coordinator import run
from storage.errors import DataRootError
from storage.remote import Remote
from storage.zarr_store import ZarrStore
from test_api import TERMINAL, assert_same_variables, finished, submit, tiny_sweep
from test_reads import SelectionContract
from test_storage import StoreContract, assert_cell_is_tagged, full_cell, make_template
from waiting import START_SECONDS, allow, sweep_seconds, wait_for

pytest.importorskip("s3fs")
pytest.importorskip("moto")

DOCUMENT = tiny_sweep("bucket", systems=4, thetas=[0.5, 2.0, 5.0])
CELLS = 12


def reads():
    """More Dask threads for this test's own reads: each chunk is a round trip."""
    return dask.config.set(num_workers=16)


ALLOW_ALL = {"Effect": "Allow", "Action": "*", "Resource": "*"}


class S3Server:
    """``moto_server`` on a free loopback port, checking credentials and IAM policies.

    Attributes
    ----------
    env, api_env : dict
        The AWS_* variables of the "workers" user (anything) and of the "api" user (no
        PutObject on a cell's done flag).
    """

    def __init__(self, folder: Path):
        self.port = free_port()
        self.endpoint = f"http://127.0.0.1:{self.port}"
        self.base = {"AWS_DEFAULT_REGION": "us-east-1", "AWS_ENDPOINT_URL": self.endpoint}
        self.log = folder / "moto.log"
        self.process: subprocess.Popen | None = None

    def start(self) -> S3Server:
        # Requests are authenticated after the first six: the IAM calls below.
        with open(self.log, "ab") as log:
            self.process = subprocess.Popen(
                [str(BIN / "moto_server"), "-H", "127.0.0.1", "-p", str(self.port)],
                env={**ENV, "INITIAL_NO_AUTH_ACTION_COUNT": "6"}, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True)

        def listening():
            if self.process.poll() is not None:
                raise RuntimeError(f"moto_server exited:\n{self.log.read_text()}")
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=allow(0.1)).close()
                return True
            except OSError:
                return False

        wait_for(listening, "moto_server to listen", START_SECONDS)
        self.env = {**self.base, **self._user("workers", [ALLOW_ALL])}
        self.api_env = {**self.base, **self._user("api", [ALLOW_ALL, {
            "Effect": "Deny", "Action": "s3:PutObject",
            "Resource": "arn:aws:s3:::*/dataset.zarr/done/c/*"}])}
        return self

    def _user(self, name: str, statements: list[dict]) -> dict:
        import boto3

        iam = boto3.client("iam", endpoint_url=self.endpoint, region_name="us-east-1",
                           aws_access_key_id="bootstrap", aws_secret_access_key="bootstrap")
        iam.create_user(UserName=name)
        key = iam.create_access_key(UserName=name)["AccessKey"]
        iam.put_user_policy(UserName=name, PolicyName=name, PolicyDocument=json.dumps(
            {"Version": "2012-10-17", "Statement": statements}))
        return {"AWS_ACCESS_KEY_ID": key["AccessKeyId"], "AWS_SECRET_ACCESS_KEY": key["SecretAccessKey"]}

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(allow(3))


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """A running S3 server, with this process's AWS_* variables set to the workers' user."""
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


def new_bucket() -> str:
    name = f"voi-{uuid.uuid4().hex[:12]}"
    Remote(f"s3://{name}").fs.mkdir(name)
    return name


@pytest.fixture
def bucket(s3) -> str:
    return new_bucket()


# --- the store contract, in a bucket ----------------------------------------------------------


@pytest.mark.slow
class TestS3ZarrStore(StoreContract):
    """Every claim of the store contract, for a Zarr store in an S3 bucket (about 75 s)."""

    @pytest.fixture(autouse=True)
    def _bucket(self, bucket):
        self.bucket = bucket

    def new_store(self, tmp_path, name: str = "sweep") -> ZarrStore:
        return ZarrStore(f"s3://{self.bucket}/prefix/{name}.zarr")


class TestS3Selection(SelectionContract):
    """REST selections, and the values kept of a succeeded store, in a bucket."""

    @pytest.fixture(autouse=True)
    def _bucket(self, bucket):
        self.bucket = bucket

    def new_store(self, tmp_path, name: str = "sweep") -> ZarrStore:
        return ZarrStore(f"s3://{self.bucket}/prefix/{name}.zarr")


@pytest.fixture
def store(bucket) -> ZarrStore:
    created = ZarrStore(f"s3://{bucket}/prefix/sweep.zarr")
    created.create(make_template())
    return created


def test_a_store_in_a_bucket_reads_back_its_cells_in_a_new_object(store):
    store.write_cell(1, 0, full_cell(make_template(), 1, 0))
    reopened = ZarrStore(store.path)
    assert reopened.exists()
    np.testing.assert_array_equal(reopened.done_mask(), [[False] * 3, [True, False, False]])
    assert_cell_is_tagged(reopened.open().load(), 1, 0)
    xr.testing.assert_identical(reopened.open().isel(system=0).load(),
                                make_template().isel(system=0))


def test_a_store_in_a_bucket_opens_with_plain_xarray_consolidated(store, s3):
    store.write_cell(0, 1, full_cell(make_template(), 0, 1))
    store.finalize({"status": "running"})
    plain = xr.open_zarr(store.path, zarr_format=3, consolidated=True, storage_options={
        "key": s3.env["AWS_ACCESS_KEY_ID"], "secret": s3.env["AWS_SECRET_ACCESS_KEY"],
        "client_kwargs": {"endpoint_url": s3.endpoint}})
    assert plain.attrs["status"] == "running"
    assert_cell_is_tagged(plain.load(), 0, 1)


def test_keys_are_read_byte_for_byte_and_never_outside_the_store(store, bucket):
    remote = Remote(f"s3://{bucket}")
    remote.write("prefix/secret", b"not of the store")
    assert store.read_key("zarr.json") == remote.read("prefix/sweep.zarr/zarr.json")
    for key in ["../secret", "..", "h/../../secret", "/zarr.json", "", "h//zarr.json", "h/c", "nope"]:
        with pytest.raises(KeyError):
            store.read_key(key)


def test_a_killed_upload_is_not_a_store_and_the_next_create_replaces_it(bucket):
    remote = Remote(f"s3://{bucket}/killed.zarr")  # keys, but no root zarr.json: killed mid-upload
    remote.write("J_opt/zarr.json", b"{}")
    remote.write("stale/zarr.json", b"{}")
    store = ZarrStore(remote.url)
    assert not store.exists()
    store.create(make_template())
    assert store.exists() and not remote.exists("stale/zarr.json")
    with pytest.raises(FileExistsError):
        store.create(make_template())


# --- bad configuration ------------------------------------------------------------------------


@pytest.mark.parametrize("url, reason", [
    ("nosuch://bucket/prefix", "not a file system fsspec knows"),
    ("s3://", "names no bucket"),
    ("s3:///prefix", "names no bucket"),
])
def test_a_bad_url_is_refused_in_one_line(url, reason):
    with pytest.raises(DataRootError, match=reason) as error:
        Remote(url)
    assert "\n" not in str(error.value)


def one_line_refusal(answer_code: int, stderr: str) -> str:
    assert answer_code == 2, stderr
    assert "Traceback" not in stderr
    (line,) = stderr.strip().splitlines()
    assert line.startswith("voi-sweep: error: VOI_SWEEP_DATA (--data): "), line
    return line


@pytest.mark.parametrize("data, reason", [
    ("nosuch://b/p", "not a file system fsspec knows"),
    ("s3:///p", "names no bucket"),
    ("s3://no-such-bucket/p", "the bucket 'no-such-bucket' does not exist"),
])
def test_serve_refuses_a_bad_data_root_in_one_line_naming_voi_sweep_data(
        s3, data, reason, tmp_path, capsys):
    from service.cli import main

    code = main(["serve", "--data", data, "--registry", str(tmp_path / "registry"),
                 "--scheduler", "tcp://127.0.0.1:1"])
    assert reason in one_line_refusal(code, capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


def test_serve_refuses_wrong_credentials_in_one_line(s3, bucket, tmp_path):
    wrong = {**ENV, **s3.env, "AWS_SECRET_ACCESS_KEY": "wrong"}
    answer = subprocess.run(
        [str(BIN / "voi-sweep"), "serve", "--port", str(free_port()), "--data", f"s3://{bucket}/p",
         "--registry", str(tmp_path / "registry"), "--scheduler", "tcp://127.0.0.1:1"],
        env=wrong, capture_output=True, text=True, timeout=allow(START_SECONDS), cwd=tmp_path)
    line = one_line_refusal(answer.returncode, answer.stderr)
    assert "access refused" in line and "check the credentials" in line
    assert list(tmp_path.iterdir()) == []


# --- a sweep on separate processes into a bucket ------------------------------------------------


@pytest.fixture(scope="module")
def sweep_bucket(s3) -> str:
    return new_bucket()


@pytest.fixture(scope="module")
def cluster(s3, tmp_path_factory):
    with Cluster(tmp_path_factory.mktemp("cluster"), worker_env=s3.env) as running:
        yield running


@pytest.fixture(scope="module")
def reference(cluster, tmp_path_factory) -> xr.Dataset:
    """DOCUMENT run on the same cluster into a local Zarr store, written by this process."""
    store = ZarrStore(tmp_path_factory.mktemp("reference") / "bucket.zarr")
    with DaskClient(cluster.address, timeout=allow(2)) as client:
        assert run(DOCUMENT, store, client=client).status == "succeeded"
    return xr.open_zarr(store.path).load()


@pytest.fixture(scope="module")
def api(s3, sweep_bucket, cluster, tmp_path_factory):
    folder = tmp_path_factory.mktemp("api")
    server = Server(f"s3://{sweep_bucket}/data", folder=folder, env=s3.api_env,
                    args=["--scheduler", cluster.address, "--registry", str(folder / "registry")])
    with server:
        yield server


def test_a_sweep_into_a_bucket_survives_a_killed_worker_and_reads_back_everywhere(
        api, cluster, reference, sweep_bucket, s3):
    with httpx.Client(base_url=api.url, timeout=allow(3)) as http:
        sweep_id = submit(http, DOCUMENT)
        victim = wait_for(cluster.busy_worker, "a worker running a cells task", interval=0.05)
        cluster.kill_worker(victim)
        assert http.get(f"/sweeps/{sweep_id}").json()["progress"]["done"] < CELLS, "killed too late"
        cluster.start_worker()
        record = finished(http, sweep_id)
        # the API may not write a cell's done flag: every cell was written by a worker
        assert record["status"] == "succeeded", record["errors"]
        assert record["progress"] == {"done": CELLS, "total": CELLS, "failed": 0}

        url = f"s3://{sweep_bucket}/data/sweeps/{sweep_id}/dataset.zarr"
        with reads():
            from_bucket = xr.open_zarr(url, zarr_format=3, consolidated=True).load()
        assert_same_variables(from_bucket, reference)
        assert from_bucket.attrs["status"] == "succeeded"
        bucket = Remote(url)
        chunks = [path.removeprefix(bucket.path + "/") for name in ("J_opt", "done")
                  for path in bucket.fs.find(bucket.key(f"{name}/c"))]
        assert len(chunks) >= 4, chunks
        for key in ("zarr.json", *chunks):
            assert http.get(f"/sweeps/{sweep_id}/zarr/{key}").content == bucket.read(key), key
        answer = http.get(f"/sweeps/{sweep_id}/data/J_opt").json()
        assert np.array_equal(answer["values"], from_bucket.J_opt.values)
        with Client(api.url) as client, reads():  # xr.open_zarr over the REST Zarr route
            some = ["J_opt", "cost", "curve_cost", "h", "A", "done", "system", "theta"]
            assert_same_variables(client.sweep(sweep_id).dataset()[some].load(), from_bucket[some])

        # the figures are kept in the bucket; the page and the download read it too
        png = http.get(f"/sweeps/{sweep_id}/plots/excess.png")
        assert png.status_code == 200 and png.content.startswith(b"\x89PNG")
        kept = Remote(f"s3://{sweep_bucket}/data/sweeps/{sweep_id}")
        (figure,) = [key for key in kept.fs.find(kept.key("plots")) if key.endswith("/excess.png")]
        assert kept.fs.cat_file(figure) == png.content
        assert http.get(f"/sweeps/{sweep_id}/page").status_code == 200
        download = http.get(f"/sweeps/{sweep_id}/download")
        assert download.status_code == 200 and download.content.startswith(b"\x89HDF")

        # nothing on this machine but the registry (and the server's log)
        assert sorted(p.name for p in api.folder.iterdir()) == ["registry", api.log.name]

        # an API started again finds the sweep in its registry and its data in the bucket
        api.stop()
        api.start()
        again = http.get(f"{api.url}/sweeps/{sweep_id}").json()
        assert again["status"] == "succeeded"
        assert http.get(f"{api.url}/sweeps/{sweep_id}/zarr/zarr.json").content == Remote(url).read("zarr.json")

        purged = http.delete(f"{api.url}/sweeps/{sweep_id}", params={"purge": "true"})
        assert purged.status_code in (200, 204), purged.text
        assert not Remote(f"s3://{sweep_bucket}/data/sweeps/{sweep_id}").fs.find(
            f"{sweep_bucket}/data/sweeps/{sweep_id}")


@pytest.mark.slow
def test_an_api_killed_mid_sweep_resumes_from_the_bucket_to_an_identical_dataset(
        api, cluster, sweep_bucket, tmp_path):
    # More blocks (one per system) than the API keeps in flight on two workers, so that
    # cells are left when it is killed: the workers finish what they were given.
    document = tiny_sweep("bucket-resume", systems=12, thetas=[0.5, 2.0, 5.0])
    store = ZarrStore(tmp_path / "reference.zarr")
    with DaskClient(cluster.address, timeout=allow(2)) as client:
        assert run(document, store, client=client).status == "succeeded"
    reference = xr.open_zarr(store.path).load()
    with httpx.Client(base_url=api.url, timeout=allow(3)) as http:
        sweep_id = submit(http, document)

        def partly():
            record = http.get(f"/sweeps/{sweep_id}").json()
            assert record["status"] not in TERMINAL, f"ended before the kill: {record}"
            return record["progress"]["done"] > 0

        wait_for(partly, "the first cells", interval=0.05)
        api.kill()
        url = f"s3://{sweep_bucket}/data/sweeps/{sweep_id}/dataset.zarr"
        before = xr.open_zarr(url).done.values
        assert 0 < before.sum() < before.size, "killed too late to prove anything"
        api.start()
        record = finished(http, sweep_id)
    assert record["status"] == "succeeded", record["errors"]
    with reads():
        after = xr.open_zarr(url, zarr_format=3, consolidated=True).load()
    assert after.done.values[before].all(), "a cell finished before the kill was lost"
    assert_same_variables(after, reference)


@pytest.mark.slow
def test_run_into_a_bucket_writes_the_store_and_figures_there_and_nothing_here(
        s3, sweep_bucket, reference, tmp_path):
    (tmp_path / "bucket.json").write_text(json.dumps(DOCUMENT))
    answer = subprocess.run(
        [str(BIN / "voi-sweep"), "run", "bucket.json", "--out", f"s3://{sweep_bucket}/run",
         "--workers", "1", "--quiet"], env={**ENV, **s3.env}, cwd=tmp_path, capture_output=True,
        text=True, timeout=allow(START_SECONDS + sweep_seconds(CELLS)))
    assert answer.returncode == 0, answer.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bucket.json"]
    remote = Remote(f"s3://{sweep_bucket}/run")
    for kind in ("value", "thresholds", "costs", "tradeoff", "excess"):
        assert remote.read(f"bucket-{kind}.png").startswith(b"\x89PNG"), kind
    assert_same_variables(xr.open_zarr(f"{remote.url}/bucket.zarr").load(), reference)
    again = subprocess.run(  # run again: it resumes from the bucket, with nothing left to do
        [str(BIN / "voi-sweep"), "run", "bucket.json", "--out", f"s3://{sweep_bucket}/run",
         "--workers", "1", "--quiet"], env={**ENV, **s3.env}, cwd=tmp_path, capture_output=True,
        text=True, timeout=allow(START_SECONDS + sweep_seconds(CELLS)))
    assert again.returncode == 0 and "resuming s3://" in again.stderr, again.stderr
