"""Sweeps end to end: real Dask processes, real stores, real crashes.

Every sweep here is tiny (a few systems and thetas, short Monte Carlo runs), so that
each claim is checked on the real machinery in seconds. The reference for "identical"
is a serial computation: ``workers.tasks.system_task`` and ``cells_task`` called in
one process, in order, into a ``MemoryStore``.

Bit for bit needs the same BLAS threading everywhere: a multi-threaded OpenBLAS sums
some products in another order (Eh then differs in the last bit). Workers inherit
OMP_NUM_THREADS=1 from conftest, but this pytest process loaded numpy before conftest
ran (zarr's pytest plugin imports it), so its BLAS may use every core. The reference is
therefore computed in a subprocess with one BLAS thread, like the workers; tests whose
workers run in this process compare with a serial computation in this process.
"""
from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from dask.distributed import Client, LocalCluster

import service.coordinator
import workers.tasks
from storage import MemoryStore, ZarrStore
from systems import paper_plant
from service.sweepfile import load_spec
from service.coordinator import batch_size, run, template_for
from waiting import START_SECONDS, allow, sweep_seconds, wait_for
from workers.tasks import cells_task, one_thread, system_task

BIN = Path(sys.executable).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def paper_system(label: str, a11: float = 1.3) -> dict:
    """The paper's plant as a sweep-file entry, with its unstable eigenvalue set to ``a11``."""
    plant = paper_plant()
    system = {name: np.asarray(getattr(plant, name)).tolist() for name in ("A", "B", "C", "W", "V", "Q", "R")}
    system["A"][0][0] = a11
    return {"label": label, **system}


SPEC_DOCUMENT = {
    "name": "tiny",
    "systems": [paper_system("paper"), paper_system("milder", 1.2), paper_system("harsher", 1.4)],
    "theta": [0.2, 0.6, 1.5, 3.0],
    "monte_carlo": {"trials": 50, "horizon": 100, "parameters": 10, "seed": 11},
    "closed_loop": {"trials": 4, "horizon": 50},
}
SPEC = load_spec(SPEC_DOCUMENT)
CELLS = len(SPEC.systems) * len(SPEC.thetas)
CELL_VARIABLES_TO_CHECK = ("J_opt", "cost", "h")


def serial_dataset(spec) -> xr.Dataset:
    """The sweep computed in this process, system by system, into a MemoryStore."""
    settings = spec.settings()
    store = MemoryStore()
    store.create(template_for(spec, settings))
    for index, plant in enumerate(spec.plants()):
        system = system_task(settings, index, plant)
        store.write_system(index, system.values)
        outcomes = cells_task(settings, system, range(len(spec.thetas)))
        assert [o.error for o in outcomes] == [None] * len(outcomes)
        store.write_cells([(o.system, o.theta, o.values) for o in outcomes])
    return store.open()


def assert_same_data(actual: xr.Dataset, expected: xr.Dataset, cells=None) -> None:
    """Every data variable equal bit for bit (NaN equal to NaN), coords equal.

    ``cells``: a bool mask (system, theta); then only the cell variables of those cells
    are compared (a stopped sweep need not have written every system's matrices).
    """
    assert sorted(actual.data_vars) == sorted(expected.data_vars)
    for name in ("system", "theta", "policy"):
        assert list(actual[name].values) == list(expected[name].values), name
    for name in expected.data_vars:
        have, want = actual[name].values, expected[name].values
        if cells is not None:
            if expected[name].dims[:2] != ("system", "theta"):
                continue
            have, want = have[cells], want[cells]
        assert have.dtype == want.dtype, name
        if not np.array_equal(have, want, equal_nan=want.dtype.kind == "f"):
            same = have == want
            if want.dtype.kind == "f":
                same |= np.isnan(have) & np.isnan(want)
            where = np.argwhere(~same)
            raise AssertionError(f"{name}: {len(where)} values differ, first at {tuple(where[0])}: "
                                 f"{have[tuple(where[0])]!r} != {want[tuple(where[0])]!r}")


def chunk_identities(path: Path, cells) -> dict:
    """(inode, mtime) of the J_opt and done chunk files holding ``cells``: a rewrite changes them."""
    identities = {}
    block = ZarrStore(path).theta_chunk()
    for s, t in cells:
        for name in ("J_opt", "done"):
            status = (path / name / "c" / str(s) / str(t // block)).stat()
            identities[name, s, t // block] = (status.st_ino, status.st_mtime_ns)
    return identities


def in_background(function, *args, **kwargs):
    """Run ``function`` in a thread; returns (thread, box) where box gets "result" or "error"."""
    box = {}

    def target():
        try:
            box["result"] = function(*args, **kwargs)
        except BaseException as error:  # noqa: BLE001 - re-raised by the test
            box["error"] = error

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, box


def joined(thread, box, cells: int = CELLS):
    thread.join(allow(sweep_seconds(cells)))
    assert not thread.is_alive(), "the sweep did not finish in time"
    if "error" in box:
        raise box["error"]
    return box["result"]


SERIAL = """
import pickle, sys
sys.path.insert(0, sys.argv[1])
import test_sweep
with open(sys.argv[2], "wb") as file:
    pickle.dump(test_sweep.serial_dataset(test_sweep.SPEC), file)
"""


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> xr.Dataset:
    """SPEC computed serially in a process with one BLAS thread, as the workers have."""
    path = tmp_path_factory.mktemp("reference") / "serial.pickle"
    subprocess.run([sys.executable, "-c", SERIAL, str(Path(__file__).parent), str(path)],
                   env=ENV, check=True, timeout=allow(sweep_seconds(CELLS)))
    with open(path, "rb") as file:
        dataset = pickle.load(file)
    # the comparisons below are only worth something if the reference holds numbers
    assert dataset["done"].values.all()
    assert np.isfinite(dataset["J_opt"].values).all()
    assert np.isfinite(dataset["cl_psi"].values).all()
    return dataset


@pytest.fixture(scope="module")
def client():
    """The embedded topology: a LocalCluster of 2 worker processes, 1 thread each."""
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()


@pytest.fixture
def in_process_client():
    """An in-process cluster: workers are threads here, so monkeypatches reach them."""
    clients = []

    def start(workers: int = 1) -> Client:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=False,
                               dashboard_address=":0")
        clients.append(Client(cluster))
        return clients[-1]

    yield start
    for started in clients:
        cluster = started.cluster
        started.close()
        cluster.close()


# --- equality with the serial computation ---------------------------------------------------


def test_sweep_on_local_cluster_equals_serial_computation_bit_for_bit(client, reference, tmp_path):
    outcome = run(SPEC, ZarrStore(tmp_path / "sweep.zarr"), client)
    assert (outcome.status, outcome.done, outcome.failed) == ("succeeded", CELLS, 0)
    assert_same_data(ZarrStore(tmp_path / "sweep.zarr").open(), reference)


def test_memory_and_zarr_stores_give_the_same_dataset(client, tmp_path):
    spec = load_spec({**SPEC_DOCUMENT, "systems": SPEC_DOCUMENT["systems"][:2], "theta": [0.2, 1.5]})
    memory = MemoryStore()
    run(spec, memory, client)
    run(spec, ZarrStore(tmp_path / "sweep.zarr"), client)
    zarr_dataset = xr.open_zarr(tmp_path / "sweep.zarr", chunks=None).load()
    assert zarr_dataset["done"].values.all()
    assert_same_data(zarr_dataset, memory.open())
    for name in ("sweep", "resolved", "status"):
        assert zarr_dataset.attrs[name] == memory.open().attrs[name], name


# (1, 1) is slow (a cluster of its own, 4-6 s). By default (2, 3) matches the serial
# reference (one process, 4 cells a task); one cell a task matches it in the cancel test,
# and run()'s own embedded cluster in the coordinator drill and the command line's run.
@pytest.mark.parametrize("workers_count, cells_per_task", [pytest.param(1, 1, marks=pytest.mark.slow), (2, 3)])
def test_result_does_not_depend_on_worker_count_or_batch_size(
    client, reference, monkeypatch, workers_count, cells_per_task
):
    settings = SPEC.settings()
    # the reference computes the 4 cells of a system in one task; here 1 or 3 (and 1) per task
    monkeypatch.setattr(service.coordinator, "CELLS_PER_TASK", cells_per_task)
    assert batch_size(settings) == cells_per_task
    store = MemoryStore()
    if workers_count == 2:
        outcome = run(SPEC, store, client)
    else:
        outcome = run(SPEC, store, workers=workers_count)  # an embedded cluster of its own
    assert outcome.status == "succeeded"
    assert_same_data(store.open(), reference)


# --- failures ---------------------------------------------------------------------------------


# Slow (8 s, a cluster of its own): by default a worker is killed mid-sweep in
# test_drills.test_worker_killed_mid_sweep_and_replaced_the_sweep_completes_identical and
# test_object_store.test_a_sweep_into_a_bucket_survives_a_killed_worker_and_reads_back_everywhere.
@pytest.mark.slow
def test_worker_killed_mid_sweep_loses_nothing(reference, tmp_path):
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(cluster)
    try:
        thread, box = in_background(run, SPEC, ZarrStore(tmp_path / "sweep.zarr"), client)

        def busy_worker():
            for address, keys in client.processing().items():
                if any(str(key).startswith("cells-") for key in keys):
                    return address
            return None

        async def exit_now():  # a coroutine runs on the worker's event loop, beside the task
            os._exit(1)

        victim = wait_for(busy_worker, "a worker running a cells task", interval=0.01)
        client.run(exit_now, workers=[victim], wait=False)
        wait_for(lambda: victim not in client.scheduler_info()["workers"], "the killed worker to go")
        outcome = joined(thread, box)
        assert (outcome.status, outcome.done, outcome.failed) == ("succeeded", CELLS, 0)
        assert_same_data(ZarrStore(tmp_path / "sweep.zarr").open(), reference)
    finally:
        client.close()
        cluster.close()


def _live_members(group: int) -> list[int]:
    """Processes of a process group that are not zombies (from /proc)."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        state, process_group = fields[0], int(fields[2])
        if process_group == group and state != "Z":
            members.append(int(entry.name))
    return members


COORDINATOR = """
import sys
import service.coordinator
from storage import ZarrStore
from service.sweepfile import load_spec
# two cells per task and per chunk: the store fills in small steps, a block at a time
service.coordinator.CELLS_PER_TASK = 2
service.coordinator.run(sys.argv[1], ZarrStore(sys.argv[2]), workers=2)
"""


def test_coordinator_killed_mid_sweep_resumes_to_the_identical_dataset(client, reference, tmp_path):
    spec_path = tmp_path / "tiny.json"
    spec_path.write_text(json.dumps(SPEC_DOCUMENT))
    path = tmp_path / "sweep.zarr"
    coordinator = subprocess.Popen(
        [sys.executable, "-c", COORDINATOR, str(spec_path), str(path)],
        env=ENV, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    try:
        store = ZarrStore(path)

        def partly_done():
            if coordinator.poll() is not None:
                pytest.fail(f"the coordinator exited ({coordinator.returncode}) before it was killed")
            return store.exists() and 0 < store.done_mask().sum() < CELLS

        wait_for(partly_done, "some but not all cells done", interval=0.005)
        coordinator.send_signal(signal.SIGKILL)
        coordinator.wait(allow(3))
    finally:
        # its worker processes are orphans now; make sure none writes while we resume
        try:
            os.killpg(coordinator.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        wait_for(lambda: not _live_members(coordinator.pid), "the coordinator's workers to die")
    assert coordinator.returncode == -signal.SIGKILL

    store = ZarrStore(path)
    before = store.done_mask()
    assert 0 < before.sum() < CELLS
    finished = [tuple(cell) for cell in np.argwhere(before)]
    identities = chunk_identities(path, finished)
    calls = []
    outcome = run(SPEC, store, client, progress=lambda *counts: calls.append(counts))

    assert calls[0] == (before.sum(), CELLS, 0)
    assert (outcome.status, outcome.done, outcome.failed) == ("succeeded", CELLS, 0)
    assert_same_data(ZarrStore(path).open(), reference)
    # the blocks finished before the kill were not computed (nor written) again
    assert chunk_identities(path, finished) == identities


class SystemLosingStore(MemoryStore):
    """Drops one system's matrices, as a coordinator killed before writing them would."""

    def __init__(self, lost: int):
        super().__init__()
        self.lost = lost

    def write_system(self, system_index, values):
        if system_index != self.lost:
            super().write_system(system_index, values)


def test_resume_writes_a_system_whose_cells_are_done_but_matrices_missing(client, reference):
    store = SystemLosingStore(lost=2)
    run(SPEC, store, client)
    assert store.done_mask().all() and np.isnan(store.open()["A"].values[2]).all()
    store.lost = None
    outcome = run(SPEC, store, client)
    assert (outcome.status, outcome.done) == ("succeeded", CELLS)
    assert_same_data(store.open(), reference)


def test_reader_never_errors_nor_sees_a_done_cell_without_values(client, monkeypatch, tmp_path):
    # many small cells, one per task: many writes for the reader to run into
    spec = load_spec({**SPEC_DOCUMENT, "systems": SPEC_DOCUMENT["systems"][:2],
                      "theta": np.linspace(0.2, 3.0, 12).tolist(), "closed_loop": None,
                      "monte_carlo": {"trials": 20, "horizon": 50, "parameters": 5}})
    cells = len(spec.systems) * len(spec.thetas)
    monkeypatch.setattr(service.coordinator, "CELLS_PER_TASK", 1)
    path = tmp_path / "sweep.zarr"
    thread, box = in_background(run, spec, ZarrStore(path), client)
    wait_for(ZarrStore(path).exists, "the store to be created", interval=0.01)
    reads, partial = 0, 0
    while True:
        finished = not thread.is_alive()
        dataset = xr.open_zarr(path, chunks=None)  # numpy, not dask: no trip to the cluster
        done = dataset["done"].values  # first: a cell done now has all its data written
        for name in CELL_VARIABLES_TO_CHECK:
            values = dataset[name].values
            missing = np.isnan(values).any(axis=tuple(range(2, values.ndim)))
            assert not (done & missing).any(), f"{name}: NaN in a done cell after {reads} reads"
        reads += 1
        partial += bool(0 < done.sum() < cells)
        if finished:
            break
    assert joined(thread, box, cells).status == "succeeded"
    assert done.all()
    assert partial >= 3, f"only {partial} of {reads} reads saw the sweep part way"


def test_cancelled_sweep_stops_early_keeps_finished_cells_and_resumes(
    client, reference, monkeypatch, tmp_path
):
    monkeypatch.setattr(service.coordinator, "CELLS_PER_TASK", 1)
    cancel = threading.Event()

    def progress(done, total, failed):
        if done > 0:
            cancel.set()

    path = tmp_path / "sweep.zarr"
    outcome = run(SPEC, ZarrStore(path), client, progress=progress, cancel=cancel)
    assert outcome.status == "cancelled"
    assert 0 < outcome.done < CELLS
    store = ZarrStore(path)
    assert store.open().attrs["status"] == "cancelled"
    done = store.done_mask()
    assert done.sum() >= outcome.done
    assert_same_data(store.open(), reference, cells=done)

    outcome = run(SPEC, ZarrStore(path), client)
    assert (outcome.status, outcome.done) == ("succeeded", CELLS)
    assert_same_data(ZarrStore(path).open(), reference)


def test_a_system_with_singular_mismatch_noise_is_solved_with_the_others(client, tmp_path):
    # The second state has no process noise and a stable mode, so the mismatch noise Xi
    # is singular (rank 1). Before issue 8 value iteration refused it; now it is solved
    # on the reachable subspace (the first axis), and every cell finishes.
    undriven = paper_system("undriven")
    undriven["A"][1][1] = 0.9
    undriven["W"] = [[0.001, 0.0], [0.0, 0.0]]
    spec = load_spec({
        "systems": [paper_system("paper"), undriven], "theta": [0.5, 2.0],
        "monte_carlo": {"trials": 20, "horizon": 50, "parameters": 5},
    })
    store = ZarrStore(tmp_path / "sweep.zarr")
    outcome = run(spec, store, client)

    assert (outcome.status, outcome.done, outcome.failed) == ("succeeded", 4, 0)
    dataset = store.open()
    assert dataset["done"].values.all()
    assert np.isfinite(dataset["J_opt"].values).all()
    assert np.isfinite(dataset["cost"].sel(system="undriven").values).all()


def test_a_cell_that_raises_once_is_retried_and_one_that_always_raises_is_recorded(
    in_process_client, monkeypatch
):
    # Workers in this process, so that the patch reaches them; the reference is computed
    # here too, with this process's BLAS (see the module docstring).
    spec = load_spec({**SPEC_DOCUMENT, "systems": SPEC_DOCUMENT["systems"][:2], "theta": [0.2, 0.6, 1.5]})
    expected = serial_dataset(spec)
    calls = {}
    compute = workers.tasks.cell_values

    def flaky(settings, system, theta_index, **options):
        cell = (system.index, theta_index)
        calls[cell] = calls.get(cell, 0) + 1
        if cell == (0, 1) and calls[cell] == 1:
            raise RuntimeError("transient")
        if cell == (1, 2):
            raise RuntimeError("broken")
        return compute(settings, system, theta_index, **options)

    monkeypatch.setattr(workers.tasks, "cell_values", flaky)
    store = MemoryStore()
    outcome = run(spec, store, in_process_client(), retries=2)

    assert (outcome.status, outcome.done, outcome.failed) == ("failed", 5, 1)
    assert outcome.errors == [{"system": "milder", "theta": 1.5, "error": "RuntimeError: broken"}]
    assert calls[0, 1] == 2 and calls[1, 2] == 3  # retried once; tried retries + 1 times
    done = store.done_mask()
    assert done.tolist() == [[True, True, True], [True, True, False]]
    assert_same_data(store.open(), expected, cells=done)
    assert store.open().attrs["status"] == "failed"


def test_each_task_is_one_block_and_a_resumed_block_keeps_its_done_cells_bit_for_bit(
    in_process_client, monkeypatch, tmp_path
):
    spec = load_spec({**SPEC_DOCUMENT, "systems": SPEC_DOCUMENT["systems"][:2], "theta": [0.2, 0.6, 1.5]})
    expected = serial_dataset(spec)
    # at most 2 cells a task: blocks {0, 1} and {2} of each system
    monkeypatch.setattr(service.coordinator, "CELLS_PER_TASK", 2)
    tasks, compute, broken = [], workers.tasks.cell_values, {(1, 1), (1, 2)}

    class Recording:  # the coordinator's client, noting each cells task it submits
        def __init__(self, client):
            self._client = client

        def __getattr__(self, name):
            return getattr(self._client, name)

        def submit(self, function, *args, **kwargs):
            if function is one_thread and args[0] is cells_task:  # one_thread(cells_task, settings, system, thetas, ...)
                tasks.append((int(str(kwargs["key"]).split("-")[2]), list(args[3])))
            return self._client.submit(function, *args, **kwargs)

    def failing(settings, system, theta_index, **options):
        if (system.index, theta_index) in broken:
            raise RuntimeError("broken")
        return compute(settings, system, theta_index, **options)

    monkeypatch.setattr(workers.tasks, "cell_values", failing)
    path, client = tmp_path / "sweep.zarr", Recording(in_process_client())
    first = run(spec, ZarrStore(path), client, retries=0)
    assert (first.status, first.failed) == ("failed", 2)
    assert ZarrStore(path).theta_chunk() == 2
    assert sorted(tasks) == [(0, [0, 1]), (0, [2]), (1, [0, 1]), (1, [2])]
    before = ZarrStore(path).open().load()

    broken.clear()
    tasks.clear()
    again = run(spec, ZarrStore(path), client)
    assert (again.status, again.done) == ("succeeded", 6)
    # cells 1 and 2 of system 1 are in different blocks: two tasks, not one batch of two;
    # cell 1 is written into the chunks that hold its done neighbour, cell 0
    assert sorted(tasks) == [(1, [1]), (1, [2])]
    after = ZarrStore(path).open().load()
    cells = [name for name in after.data_vars if after[name].dims[:2] == ("system", "theta")]
    for name in cells:  # bit for bit: NaN where NaN, the same bytes elsewhere
        for system, theta in [(0, 0), (0, 1), (0, 2), (1, 0)]:
            assert after[name][system, theta].values.tobytes() == \
                before[name][system, theta].values.tobytes(), (name, system, theta)
    assert_same_data(after, expected)


def test_a_system_task_that_raises_fails_each_of_its_cells_once(in_process_client, monkeypatch):
    compute = workers.tasks.system_task

    def no_curves(settings, index, plant, watch=None):
        if index == 1:
            raise RuntimeError("no curves")
        return compute(settings, index, plant, watch)

    monkeypatch.setattr(service.coordinator, "system_task", no_curves)
    # one cell per task: batches of the good systems are submitted after their system
    # tasks have finished, which is when a released system result would be missing
    monkeypatch.setattr(service.coordinator, "CELLS_PER_TASK", 1)
    store = MemoryStore()
    outcome = run(SPEC, store, in_process_client())

    assert (outcome.status, outcome.done, outcome.failed) == ("failed", 8, 4)
    assert [(e["system"], e["theta"]) for e in outcome.errors] == [("milder", t) for t in SPEC.thetas]
    assert all("RuntimeError('no curves')" in e["error"] for e in outcome.errors)
    assert store.done_mask().tolist() == [[True] * 4, [False] * 4, [True] * 4]


# --- the real topology: scheduler and workers as separate processes ----------------------------


@pytest.fixture(scope="module")
def scheduler_address(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1 (free ports)."""
    folder = tmp_path_factory.mktemp("dask")
    scheduler_file = folder / "scheduler.json"
    processes = []

    def start(name, *arguments):
        log = open(folder / f"{name}.log", "wb")
        processes.append(subprocess.Popen([str(BIN / "dask"), *arguments], env=ENV,
                                          stdout=log, stderr=subprocess.STDOUT))
        log.close()

    def address():
        try:
            return json.loads(scheduler_file.read_text())["address"]
        except (OSError, ValueError, KeyError):
            return None

    try:
        start("scheduler", "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
              "--scheduler-file", str(scheduler_file))
        address = wait_for(address, "the scheduler's address")
        for index in range(2):
            start(f"worker-{index}", "worker", address, "--nthreads", "1", "--no-dashboard",
                  "--host", "127.0.0.1", "--name", f"worker-{index}")
        with Client(address, timeout=allow(3)) as probe:
            probe.wait_for_workers(2, timeout=allow(START_SECONDS))
        yield address
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in processes:
            try:
                process.wait(allow(2))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def _on_scheduler(address, function):
    with Client(address, timeout=allow(3)) as probe:
        return probe.run_on_scheduler(function)


def _clients(address) -> int:
    """Clients connected to the scheduler, this probe's included."""
    return _on_scheduler(address, lambda dask_scheduler: len(dask_scheduler.clients))


def _transitions(address) -> int:
    return _on_scheduler(address, lambda dask_scheduler: dask_scheduler.transition_counter)


def test_sweep_on_separate_scheduler_and_worker_processes_equals_serial_and_disconnects(
    scheduler_address, reference, tmp_path
):
    clients = _clients(scheduler_address)
    outcome = run(SPEC, ZarrStore(tmp_path / "sweep.zarr"), scheduler=scheduler_address)
    assert (outcome.status, outcome.done) == ("succeeded", CELLS)
    assert_same_data(ZarrStore(tmp_path / "sweep.zarr").open(), reference)
    # the client run() connected is closed: a service running sweeps must not collect them
    wait_for(lambda: _clients(scheduler_address) == clients, "the sweep's client to disconnect",
             1, interval=0.2)


def test_cli_with_a_scheduler_address_runs_on_that_cluster(scheduler_address, reference, tmp_path):
    spec_path = tmp_path / "tiny.json"
    spec_path.write_text(json.dumps(SPEC_DOCUMENT))
    before = _transitions(scheduler_address)
    result = voi_sweep("run", spec_path, "--out", tmp_path / "out", "--scheduler", scheduler_address)
    assert result.returncode == 0, result.stderr
    # a system task and a batch per system, each through waiting, processing and memory
    assert _transitions(scheduler_address) - before >= 3 * 2 * len(SPEC.systems)
    assert_same_data(ZarrStore(tmp_path / "out" / "tiny.zarr").open(), reference)


# --- the command line ---------------------------------------------------------------------------

CLI_DOCUMENT = {
    "name": "cli tiny",
    "systems": [paper_system("paper")],
    "theta": [0.5, 2.0],
    "monte_carlo": {"trials": 50, "horizon": 100, "parameters": 10},
}
PLOTS = ("value", "thresholds", "costs", "tradeoff")


def voi_sweep(*arguments) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "voi-sweep"), *map(str, arguments)], env=ENV,
                          capture_output=True, text=True, timeout=allow(sweep_seconds(CELLS)))


def test_cli_run_writes_store_plots_and_summary_then_resumes_on_rerun(tmp_path):
    spec_path = tmp_path / "cli.json"
    spec_path.write_text(json.dumps(CLI_DOCUMENT))
    out = tmp_path / "out"
    result = voi_sweep("run", spec_path, "--out", out, "--workers", "2", "--quiet")
    assert result.returncode == 0, result.stderr

    path = out / "cli-tiny.zarr"
    dataset = xr.open_zarr(path, chunks=None)
    assert dataset["done"].values.all() and dataset.attrs["status"] == "succeeded"
    umask = os.umask(0o022)
    os.umask(umask)  # the process's umask, which the command inherited
    for kind in PLOTS:
        plot = out / f"cli-tiny-{kind}.png"
        assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", kind
        assert plot.stat().st_mode & 0o777 == 0o666 & ~umask, kind  # 0644 under 022, not 0600
    lines = result.stdout.splitlines()
    assert lines[0].split()[:3] == ["system", "theta", "J*"]
    assert [line.split()[:2] for line in lines[1:3]] == [["paper", "0.500"], ["paper", "2.000"]]
    assert "2/2 cells done, 0 failed" in result.stdout

    identities = chunk_identities(path, [(0, 0), (0, 1)])
    again = voi_sweep("run", spec_path, "--out", out, "--quiet")
    assert again.returncode == 0, again.stderr
    assert f"resuming {path}" in again.stderr
    assert "2/2 cells done, 0 failed" in again.stdout
    assert chunk_identities(path, [(0, 0), (0, 1)]) == identities


HEAVY = ("dask", "distributed", "xarray", "zarr", "fastapi", "httpx")
REFUSAL = f"""
import sys
import service.cli
status = service.cli.main(sys.argv[1:])
print([name for name in {HEAVY!r} if name in sys.modules])
sys.exit(status)
"""


def test_cli_refuses_a_bad_sweep_file_with_one_line_naming_the_field_before_loading_dask(tmp_path):
    # `voi-sweep run` is service.cli.main; run here in a process that then lists what it loaded
    document = json.loads(json.dumps(CLI_DOCUMENT))
    document["systems"][0]["W"] = [[0.001, 0.0005], [0.0, 0.001]]
    spec_path = tmp_path / "bad.json"
    spec_path.write_text(json.dumps(document))
    result = subprocess.run([sys.executable, "-c", REFUSAL, "run", str(spec_path), "--out", str(tmp_path / "out")],
                            env=ENV, capture_output=True, text=True, timeout=allow(START_SECONDS))
    assert result.stdout.strip() == "[]", "the refusal loaded the sweep's stack (at load: many seconds)"
    assert result.returncode == 2
    assert result.stderr.splitlines() == [result.stderr.strip()]
    assert result.stderr.startswith("voi-sweep: error: systems[0].W: ")
    assert "symmetric" in result.stderr
    assert not (tmp_path / "out").exists()
