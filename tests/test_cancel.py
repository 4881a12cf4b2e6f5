"""A cancel reaches the work in flight, and a cell has a time limit: on a real cluster.

The long cell here is one Monte Carlo cost of 10^8 steps (a scalar plant, the VoI law
alone, so its system task is a few milliseconds): alone it runs for minutes. A cancel
or the time limit stops it between two of its steps (``workers.stopping``), and the
worker it ran on takes the next sweep's tasks at once.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from service.cluster import connect
from service.coordinator import run
from service.sweepfile import load_spec
from storage import ZarrStore
from waiting import allow, slowdown, sweep_seconds, wait_for

VOI_SWEEP = Path(sys.executable).parent / "voi-sweep"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

SCALAR = {"A": [[0.9]], "B": [[1.0]], "C": [[1.0]], "W": [[1.0]], "V": [[1.0]], "Q": [[1.0]], "R": [[1.0]]}

LONG = {
    "name": "long",
    "systems": [{"label": "scalar", **SCALAR}],
    "theta": [1.0],
    "monte_carlo": {"policies": ["voi"], "trials": 1000, "horizon": 100_000},
}
"""One cell of minutes: 1.25e8 simulated steps of the VoI law."""

SHORT = {
    "name": "short",
    "systems": [{"label": "scalar", **SCALAR}],
    "theta": [0.25, 0.5, 1.0, 2.0, 4.0, 8.0],
    "monte_carlo": {"policies": ["voi"], "trials": 10, "horizon": 20},
}

FREE_SECONDS = 5.0
"""The issue's target: a cancelled long cell frees its worker within this (on a quiet
machine; scaled by the load per core as every wait of the suite)."""


@pytest.fixture(scope="module")
def client():
    """The embedded cluster as ``run`` and ``serve`` start it: two one-thread workers."""
    client, _ = connect(None, workers=2)
    yield client
    cluster = client.cluster
    client.close()
    cluster.close()


def _start(spec, store, client, **options):
    box, cancel = {}, threading.Event()

    def target():
        try:
            box["result"] = run(spec, store, client, cancel=cancel, **options)
        except BaseException as error:  # noqa: BLE001 - re-raised by the test
            box["error"] = error

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, box, cancel


def _cells_running(client) -> int:
    return sum(key.startswith("cells-") for keys in client.processing().values() for key in keys)


def _busy_workers(client) -> int:
    return sum(bool(keys) for keys in client.processing().values())


def test_a_cancelled_long_cell_frees_its_worker_within_seconds_and_the_next_sweep_runs_as_fast_as_alone(
        client, tmp_path):
    short = load_spec(SHORT)
    run(short, ZarrStore(tmp_path / "warm.zarr"), client)  # the workers' first imports, not timed
    started = time.perf_counter()
    alone = run(short, ZarrStore(tmp_path / "alone.zarr"), client)
    alone_seconds = time.perf_counter() - started
    assert alone.status == "succeeded"

    store = ZarrStore(tmp_path / "long.zarr")
    thread, box, cancel = _start(load_spec(LONG), store, client)
    wait_for(lambda: _cells_running(client), "the long cell to start", sweep_seconds(1), interval=0.05)
    time.sleep(1.0)  # well inside the cell: its first blocks of excursions
    cancelled = time.perf_counter()
    cancel.set()
    wait_for(lambda: not _busy_workers(client), "the workers to be free", FREE_SECONDS, interval=0.05)
    freed = time.perf_counter() - cancelled
    thread.join(allow(FREE_SECONDS))
    returned = time.perf_counter() - cancelled
    assert not thread.is_alive()
    assert "error" not in box, box.get("error")
    assert box["result"].status == "cancelled"
    assert box["result"].done == 0
    assert freed < FREE_SECONDS * slowdown(), f"the worker was free {freed:.1f} s after the cancel"
    assert returned < FREE_SECONDS * slowdown(), f"run returned {returned:.1f} s after the cancel"
    assert store.open().attrs["status"] == "cancelled"
    assert not store.done_mask().any()

    started = time.perf_counter()
    after = run(short, ZarrStore(tmp_path / "after.zarr"), client)
    after_seconds = time.perf_counter() - started
    assert after.status == "succeeded"
    assert after_seconds < 1.5 * alone_seconds * slowdown() + 1.0, \
        f"the sweep after the cancel took {after_seconds:.2f} s, alone {alone_seconds:.2f} s"
    print(f"\ncancel: workers free after {freed:.2f} s, run returned after {returned:.2f} s; "
          f"next sweep {after_seconds:.2f} s, alone {alone_seconds:.2f} s")


def test_a_cell_over_its_time_limit_fails_with_that_reason_and_cells_within_it_finish(client, tmp_path):
    store = ZarrStore(tmp_path / "limited.zarr")
    started = time.perf_counter()
    outcome = run(load_spec(LONG), store, client, cell_seconds=1.0)
    seconds = time.perf_counter() - started
    assert (outcome.status, outcome.done, outcome.failed) == ("failed", 0, 1)
    error = outcome.errors[0]["error"]
    assert "TimeLimitExceeded" in error and "1 s" in error and "VOI_SWEEP_CELL_SECONDS" in error, error
    assert seconds < allow(sweep_seconds(1)) + 1.0
    assert not store.done_mask().any()

    # cells that finish within the limit are not touched by it
    fine = run(load_spec(SHORT), ZarrStore(tmp_path / "fine.zarr"), client, cell_seconds=30.0)
    assert (fine.status, fine.done, fine.failed) == ("succeeded", len(SHORT["theta"]), 0)


def test_a_system_task_over_the_time_limit_fails_its_cells_with_that_reason(client, tmp_path):
    # theta 5e4 (the largest solved is 1e5 tr(M Xi) = 5.2e4): the searched policies' pilot
    # excursions never cross their thresholds
    # (before the limit, the system task ran for minutes, holding its worker)
    spec = load_spec({**SHORT, "theta": [1.0, 5e4], "monte_carlo": {"trials": 10, "horizon": 20}})
    started = time.perf_counter()
    outcome = run(spec, ZarrStore(tmp_path / "stuck.zarr"), client, cell_seconds=2.0, retries=0)
    seconds = time.perf_counter() - started
    assert (outcome.status, outcome.done, outcome.failed) == ("failed", 0, 2)
    assert all("TimeLimitExceeded" in error["error"] and "2 s" in error["error"] for error in outcome.errors), \
        outcome.errors
    assert seconds < allow(sweep_seconds(2)) + 2.0


def test_a_system_task_over_the_time_limit_is_not_tried_again(client, tmp_path):
    # with two retries, a system task that Dask retried held its worker three limits long
    spec = load_spec({**SHORT, "theta": [1.0, 5e4], "monte_carlo": {"trials": 10, "horizon": 20}})
    started = time.perf_counter()
    outcome = run(spec, ZarrStore(tmp_path / "stuck.zarr"), client, cell_seconds=4.0, retries=2)
    seconds = time.perf_counter() - started
    assert (outcome.status, outcome.failed) == ("failed", 2)
    assert all("TimeLimitExceeded" in error["error"] for error in outcome.errors), outcome.errors
    assert seconds < 10.0, f"{seconds:.1f} s: the 4 s limit ran more than once"


# --- Ctrl-C on `voi-sweep run` ------------------------------------------------------------------

MANY = {
    "name": "many",
    "systems": [{"label": "scalar", **SCALAR}],
    "theta": [0.25 * (i + 1) for i in range(12)],
    "monte_carlo": {"policies": ["voi"], "trials": 1000, "horizon": 1000},
}
"""Cells of about a second each: a run that is part way when the test presses Ctrl-C."""

INTERRUPT_SECONDS = 2.0
"""The issue's target: Ctrl-C ends a `voi-sweep run` within this (quiet; scaled by the load)."""


def _done(path) -> int:
    try:
        return int(xr.open_zarr(path, chunks=None)["done"].values.sum())
    except (OSError, KeyError, ValueError):
        return 0


def test_ctrl_c_stops_a_run_within_two_seconds_keeping_every_finished_cell_and_a_rerun_resumes(tmp_path):
    spec_path = tmp_path / "many.json"
    spec_path.write_text(json.dumps(MANY))
    out = tmp_path / "out"
    path = out / "many.zarr"
    command = [str(VOI_SWEEP), "run", str(spec_path), "--out", str(out), "--workers", "2", "--quiet"]
    # its own process group, which the test signals as a terminal's Ctrl-C does: the
    # workers get the SIGINT too
    process = subprocess.Popen(command, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    try:
        wait_for(lambda: _done(path) >= 2, "two cells to be done", sweep_seconds(4), interval=0.05)
        pressed = time.perf_counter()
        os.killpg(process.pid, signal.SIGINT)
        process.wait(allow(INTERRUPT_SECONDS))
        seconds = time.perf_counter() - pressed
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    stderr = process.stderr.read()
    assert process.returncode == 130, stderr
    lines = stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("voi-sweep: interrupted: "), stderr
    reported = int(lines[0].split("interrupted: ")[1].split("/")[0])
    assert 2 <= reported < len(MANY["theta"])
    assert seconds < INTERRUPT_SECONDS * slowdown(), f"the run ended {seconds:.2f} s after Ctrl-C"
    dataset = xr.open_zarr(path, chunks=None)
    assert dataset.attrs["status"] == "cancelled"
    assert int(dataset["done"].values.sum()) == reported  # every cell reported done is stored
    assert np.isfinite(dataset["J_opt"].values[dataset["done"].values]).all()
    print(f"\nCtrl-C: the run ended {seconds:.2f} s after it, {reported} cells kept")

    again = subprocess.run(command, env=ENV, capture_output=True, text=True,
                           timeout=allow(sweep_seconds(len(MANY["theta"]))))
    assert again.returncode == 0, again.stderr
    assert f"resuming {path}" in again.stderr
    assert f"{len(MANY['theta'])}/{len(MANY['theta'])} cells done, 0 failed" in again.stdout
    assert xr.open_zarr(path, chunks=None)["done"].values.all()
