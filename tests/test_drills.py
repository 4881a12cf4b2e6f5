"""Fault drills on the deployed topology: ``dask scheduler``, ``dask worker`` processes and
``voi-sweep serve --scheduler``, each a separate process on 127.0.0.1, as in
docker-compose.yml. Parts are killed with SIGKILL and started again; every drill ends
with the sweep's dataset compared, variable by variable, with an uninterrupted run of
the same file on an embedded cluster.

Drills that take longer than CI should wait (a worker out of memory, a scheduler that
never comes back) are marked slow.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import xarray as xr

from cluster import Cluster
from server import BIN, ENV, Server, free_port
from service.client import Client
from test_api import TERMINAL, assert_same_variables, finished, local_store, submit, tiny_sweep
from waiting import START_SECONDS, allow, sweep_seconds, wait_for

DOCUMENT = tiny_sweep("drill", systems=6, thetas=[0.5, 2.0, 5.0])
CELLS = 18
RECONNECT_SECONDS = 60
"""VOI_SWEEP_SCHEDULER_TIMEOUT of the drills' API: far longer than a scheduler restart."""

REFERENCE = """
import sys
from service.coordinator import run
from storage import ZarrStore
outcome = run(sys.argv[1], ZarrStore(sys.argv[2]), workers=1)
assert outcome.status == "succeeded", outcome
"""


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> xr.Dataset:
    """DOCUMENT run on an embedded LocalCluster, in a subprocess with one BLAS thread."""
    folder = tmp_path_factory.mktemp("reference")
    (folder / "drill.json").write_text(json.dumps(DOCUMENT))
    subprocess.run([sys.executable, "-c", REFERENCE, str(folder / "drill.json"), str(folder / "drill.zarr")],
                   env=ENV, check=True, timeout=allow(sweep_seconds(CELLS)))
    return xr.open_zarr(folder / "drill.zarr").load()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with Cluster(tmp_path_factory.mktemp("cluster")) as running:
        yield running


@pytest.fixture(scope="module")
def api(cluster, tmp_path_factory):
    server = Server(tmp_path_factory.mktemp("api") / "data", args=["--scheduler", cluster.address],
                    env={"VOI_SWEEP_SCHEDULER_TIMEOUT": str(RECONNECT_SECONDS)})
    with server:
        yield server


@pytest.fixture
def http(api, cluster):
    """The API's client, once the cluster is whole again: scheduler up, two workers."""
    if cluster.scheduler is None or cluster.scheduler.poll() is not None:
        cluster.start_scheduler()
    for _ in range(2 - len(cluster.workers)):
        cluster.start_worker()
    cluster.wait_for_workers(2)
    with httpx.Client(base_url=api.url, timeout=allow(3)) as client:
        wait_for(lambda: client.get("/health").json()["dask"]["workers"] == 2, "the API to see two workers")
        yield client


def dataset(server: Server, sweep_id: str) -> xr.Dataset:
    return xr.open_zarr(local_store(server, sweep_id)).load()


def started(http: httpx.Client, sweep_id: str) -> dict:
    """The record once some cells, not all, are done."""
    def partly():
        record = http.get(f"/sweeps/{sweep_id}").json()
        assert record["status"] not in TERMINAL, f"ended before the drill: {record}"
        return record if record["progress"]["done"] > 0 else None

    return wait_for(partly, "the first cells", interval=0.05)


# --- the topology ------------------------------------------------------------------------


def test_a_sweep_through_the_client_on_separate_processes_equals_an_embedded_run(http, api, cluster, reference):
    with Client(api.url) as client:
        sweep = client.submit(DOCUMENT)
        record = sweep.wait(progress=False, poll=0.2, timeout=allow(sweep_seconds(CELLS)))
        assert record["status"] == "succeeded" and record["progress"]["done"] == CELLS
        assert_same_variables(sweep.dataset().load(), reference)  # read back over HTTP
        health = client.health()
    assert health["dask"] == {"answering": True, "workers": 2, "scheduler": cluster.address}
    # the cells ran on that cluster's workers: the scheduler saw this sweep's tasks
    prefixes = cluster.on_scheduler(lambda dask_scheduler: sorted(dask_scheduler.task_prefixes))
    assert {"system", "cells"} <= set(prefixes)


# --- drills ------------------------------------------------------------------------------


def test_worker_killed_mid_sweep_and_replaced_the_sweep_completes_identical(http, api, cluster, reference):
    sweep_id = submit(http, DOCUMENT)
    victim = wait_for(cluster.busy_worker, "a worker running a cells task", interval=0.05)
    cluster.kill_worker(victim)
    assert http.get(f"/sweeps/{sweep_id}").json()["progress"]["done"] < CELLS, "killed too late"
    cluster.start_worker()
    record = finished(http, sweep_id)
    assert record["status"] == "succeeded", record["errors"]
    assert record["progress"] == {"done": CELLS, "total": CELLS, "failed": 0}
    assert_same_variables(dataset(api, sweep_id), reference)


def test_api_killed_mid_sweep_and_started_again_resumes_to_an_identical_dataset(http, api, reference):
    sweep_id = submit(http, DOCUMENT)
    started(http, sweep_id)
    api.kill()
    before = xr.open_zarr(local_store(api, sweep_id)).done.values
    assert 0 < before.sum() < before.size, "killed too late to prove anything"
    api.start()  # the same data root: the lock of the killed API is gone with it
    with httpx.Client(base_url=api.url, timeout=allow(3)) as again:
        record = finished(again, sweep_id)
    assert record["status"] == "succeeded", record["errors"]
    after = dataset(api, sweep_id)
    assert after.done.values[before].all(), "a cell finished before the kill was lost"
    assert_same_variables(after, reference)


def test_scheduler_killed_mid_sweep_and_replaced_the_api_reconnects_and_resumes(http, api, cluster, reference):
    sweep_id = submit(http, DOCUMENT)
    started(http, sweep_id)
    cluster.kill_scheduler()
    cluster.kill_workers()  # they exit anyway without a scheduler; their supervisor restarts them
    wait_for(lambda: not http.get("/health").json()["dask"]["answering"], "/health to see the loss")
    record = http.get(f"/sweeps/{sweep_id}").json()
    assert record["status"] == "running" and record["progress"]["done"] < CELLS, record
    cluster.start_scheduler()
    cluster.start_worker()
    cluster.start_worker()
    statuses = set()

    def ended():
        record = http.get(f"/sweeps/{sweep_id}").json()
        statuses.add(record["status"])
        return record if record["status"] in TERMINAL else None

    # allow(...) is far longer than RECONNECT_SECONDS, the API's patience with a lost scheduler
    record = wait_for(ended, "the sweep to end", sweep_seconds(CELLS))
    assert record["status"] == "succeeded", record["errors"]
    assert statuses <= {"running", "succeeded"}, "it failed or was queued on the way"
    assert record["errors"] == [] and record["progress"]["failed"] == 0
    assert_same_variables(dataset(api, sweep_id), reference)
    assert http.get("/health").json()["dask"]["answering"]


@pytest.mark.slow
def test_scheduler_gone_for_good_fails_the_sweep_with_the_reason_and_retry_resumes_it(
        http, cluster, reference, tmp_path):
    timeout = 5
    with Server(tmp_path / "data", args=["--scheduler", cluster.address],
                env={"VOI_SWEEP_SCHEDULER_TIMEOUT": str(timeout)}) as server, \
            httpx.Client(base_url=server.url, timeout=allow(3)) as own:
        sweep_id = submit(own, DOCUMENT)
        started(own, sweep_id)
        cluster.kill_scheduler()
        cluster.kill_workers()
        lost = time.monotonic()
        record = finished(own, sweep_id)
        assert time.monotonic() - lost < timeout + allow(3)
        assert record["status"] == "failed"
        (error,) = record["errors"]
        assert cluster.address in error["error"] and f"did not answer for {timeout} s" in error["error"]
        cluster.start(workers=2)
        retried = own.post(f"/sweeps/{sweep_id}/retry")
        assert retried.status_code == 202, retried.text
        record = finished(own, sweep_id)
        assert record["status"] == "succeeded", record["errors"]
        assert_same_variables(dataset(server, sweep_id), reference)


def test_a_second_api_on_the_same_data_root_refuses_to_start_in_one_line(http, api, cluster):
    answer = subprocess.run(
        [str(BIN / "voi-sweep"), "serve", "--port", str(free_port()), "--data", str(api.data),
         "--scheduler", cluster.address], env=ENV, capture_output=True, text=True, timeout=allow(START_SECONDS))
    assert answer.returncode == 2
    lines = answer.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("voi-sweep: error: the data root"), answer.stderr
    assert f"pid {api.process.pid}" in lines[0]
    assert http.get("/health").status_code == 200  # the first goes on


# --- the data disk fills -----------------------------------------------------------------

SITECUSTOMIZE = """
# Injected by tests/test_drills.py where no tmpfs can be mounted: while FLAG exists, the
# Zarr stores under ROOT refuse writes with ENOSPC, as a full disk does.
import errno, os
from zarr.storage import LocalStore

FLAG, ROOT = {flag!r}, {root!r}
_set = LocalStore.set

async def set(self, key, value):
    if os.path.exists(FLAG) and str(self.root).startswith(ROOT):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), os.path.join(str(self.root), key))
    return await _set(self, key, value)

LocalStore.set = set
"""


class Disk:
    """The stores' disk: a small tmpfs mounted on ``data/sweeps`` where this process may
    mount one (the registry stays on the root's own disk, as with an object store), else a
    Zarr store that raises ENOSPC on demand."""

    def __init__(self, data: Path, size: str = "32m"):
        self.data, self.sweeps = data, data / "sweeps"
        self.sweeps.mkdir(parents=True)
        self.mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(self.sweeps)],
                                      capture_output=True).returncode == 0
        self.flag = data.parent / "disk-full"
        self.env = {}
        if not self.mounted:
            hook = data.parent / "hook"
            hook.mkdir()
            (hook / "sitecustomize.py").write_text(SITECUSTOMIZE.format(flag=str(self.flag), root=str(self.sweeps)))
            self.env = {"PYTHONPATH": os.pathsep.join(filter(None, [str(hook), ENV.get("PYTHONPATH")]))}

    def fill(self) -> None:
        if not self.mounted:
            self.flag.touch()
            return
        block = b"\0" * 2**16
        try:  # the disk may already be full when the ballast is created
            with open(self.sweeps / "ballast", "wb") as ballast:
                while True:
                    ballast.write(block)
                    ballast.flush()
        except OSError:
            pass

    def free(self) -> None:
        (self.sweeps / "ballast").unlink(missing_ok=True)
        self.flag.unlink(missing_ok=True)

    def close(self) -> None:
        if self.mounted:
            subprocess.run(["umount", "-l", str(self.sweeps)], capture_output=True)


def test_a_full_data_disk_fails_the_sweep_with_the_reason_harms_nothing_and_retry_resumes(
        http, cluster, reference, tmp_path):
    disk = Disk(tmp_path / "data")
    document = tiny_sweep("disk", systems=12, thetas=[0.5, 2.0, 5.0])
    try:
        with Server(disk.data, args=["--scheduler", cluster.address], env=disk.env) as server, \
                httpx.Client(base_url=server.url, timeout=allow(3)) as own:
            first = submit(own, DOCUMENT)
            assert finished(own, first)["status"] == "succeeded"
            kept = dataset(server, first)
            sweep_id = submit(own, document)
            started(own, sweep_id)
            disk.fill()
            record = finished(own, sweep_id)
            assert record["status"] == "failed"
            (error,) = record["errors"]
            assert "data disk is full" in error["error"] and "No space left on device" in error["error"]
            assert record["progress"]["done"] < 36
            # a new sweep is refused while the disk is full, with a clear reason, and not registered
            refused = own.post("/sweeps", json=DOCUMENT)
            assert refused.status_code == 507 and "disk is full" in refused.json()["detail"]
            listed = own.get("/sweeps").json()
            assert listed["total"] == 2 and {s["id"] for s in listed["sweeps"]} == {first, sweep_id}
            # what had finished is unharmed
            assert own.get(f"/sweeps/{first}").json()["status"] == "succeeded"
            assert_same_variables(dataset(server, first), kept)
            assert_same_variables(kept, reference)
            done_before = xr.open_zarr(local_store(server, sweep_id)).done.values
            disk.free()
            retried = own.post(f"/sweeps/{sweep_id}/retry")
            assert retried.status_code == 202 and retried.json()["errors"] == []
            record = finished(own, sweep_id)
            assert record["status"] == "succeeded", record["errors"]
            after = dataset(server, sweep_id)
            assert after.done.values.all() and after.done.values[done_before].all()
            # a retry of a sweep that succeeded is a conflict
            assert own.post(f"/sweeps/{sweep_id}/retry").status_code == 409
    finally:
        disk.close()


# --- a cell out of memory ----------------------------------------------------------------


@pytest.mark.slow
def test_a_cell_over_the_workers_memory_limit_fails_with_the_reason_and_the_rest_finish(tmp_path):
    # half_width is in units of e, the spacing follows each system's noise: the quiet system's
    # 1561 x 1777 grid needs about 900 MiB (under the solver's 1 GiB, so it is not refused),
    # the noisy one's a few MB
    paper = {"A": [[1.3, 0], [0, -1.1]], "B": [[0.1], [0.1]], "C": [[1, 0], [0, 1]],
             "Q": [[1, 0], [0, 1]], "R": 1}
    document = {
        "name": "memory",
        "systems": [{"label": "noisy", **paper, "W": [[1e-3, 0], [0, 1e-3]], "V": [[1e-3, 0], [0, 1e-3]]},
                    {"label": "quiet", **paper, "W": [[2.8e-7, 0], [0, 2.8e-7]], "V": [[2.8e-7, 0], [0, 2.8e-7]]}],
        "theta": [0.5, 2.0],
        "value_iteration": {"half_width": 0.2},
        "monte_carlo": {"trials": 50, "horizon": 100, "parameters": 10, "seed": 3},
    }
    with Cluster(tmp_path / "cluster", memory_limit="600MiB",
                 scheduler_env={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}) as cluster, \
            Server(tmp_path / "data", args=["--scheduler", cluster.address]) as server, \
            httpx.Client(base_url=server.url, timeout=allow(3)) as own:
        sweep_id = submit(own, document)
        record = finished(own, sweep_id)
        assert record["status"] == "failed"
        assert record["progress"] == {"done": 2, "total": 4, "failed": 2}
        assert record["error"].startswith("2 of 4 cells failed; system quiet, theta 0.5: ")
        cells = record["errors"]
        assert {(e["system"], e["theta"]) for e in cells} == {("quiet", 0.5), ("quiet", 2.0)}
        assert all("KilledWorker" in e["error"] for e in cells), record["errors"]
        stored = dataset(server, sweep_id)
        assert stored.done.sel(system="noisy").all() and not stored.done.sel(system="quiet").any()
        assert np.isfinite(stored.J_opt.sel(system="noisy")).all()
        cluster.wait_for_workers(2)  # the nanny brought the killed worker back


# --- load --------------------------------------------------------------------------------


@pytest.mark.slow
def test_many_sweeps_from_many_clients_all_finish_once_and_the_api_memory_stays_flat(tmp_path):
    """A smaller run of benchmarks/load.py (docs/performance.md, "Load", quotes the full one)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("load", Path(__file__).parent.parent / "benchmarks" / "load.py")
    load = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(load)
    # measure() checks that every sweep succeeded, each exactly once, and none is lost
    figures = load.measure(sweeps=20, clients=5, waves=2, deadline=allow(sweep_seconds(20)), folder=tmp_path)
    first, second = figures["waves"]
    assert second["rss_end_mib"] - first["rss_end_mib"] < 20, figures
    assert figures["rss_peak_mib"] - figures["rss_idle_mib"] < 150, figures
