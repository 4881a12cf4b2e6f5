"""Benchmark of service.coordinator against the targets of issues 4 and 9.

    python benchmarks/sweep.py [--full] [--tiny-cells N] [--workers 2] [--plan-cells 100000]
                               [--resume-cells 100000] [--skip ROW ...]

To measure another checkout (a baseline) in the same session, copy this file out of the
repository and run the copy with that checkout's venv: outside a checkout it imports the
installed (editable) package.

Prints one table. Rows:

* overhead: 20 systems x 25 theta values (500 cells) on a LocalCluster of 2 worker
  processes into a Zarr store. Wall time of the sweep against the compute time of its
  tasks divided by the workers; the overhead is wall / (compute / workers) - 1, target
  <= 15% counting every task. The compute time is given two ways: the cells' own
  timing (SweepOutcome.compute_seconds) and Dask's task stream (every task's compute
  interval, the system tasks and the workers' Zarr writes included), which the target
  is judged on. The sweep file's
  defaults (2000 trials x 1000 steps, 6 policies, no closed loop) take about 12 minutes
  here, so by default the Monte Carlo is reduced to 100 trials x 200 steps (2 minutes);
  ``--full`` runs the defaults. The systems are the paper's, with A perturbed.
* tiny cells: throughput in cells/s through scheduling and storage (a scalar system,
  points_per_dim 21, policies ["greedy"], 1 trial of 1 step, no closed loop), target
  >= 200 cells/s, for each way cells reach the store: Zarr written by the workers (what
  an embedded LocalCluster does), Zarr written by the coordinator (what a remote
  cluster does), and the in-memory store. The coordinator's time inside store writes
  is measured around its calls to the store.
* memory: the coordinating process's resident set (VmRSS, sampled every 10 ms) before
  and at its peak during sweeps of 500, 2000 and 5000 tiny cells, one after the other
  on the same cluster, with the workers writing the Zarr store and with the coordinator
  writing it (then every cell's values pass through the coordinator); target: flat.

* plan: a sweep of 100,000 cells (docs/sweep-file.md's template over the pole a and the noise w,
  100 x 10 = 1000 systems, x 100 theta values), target at most 10 s and 500 MB in the
  coordinator: the sweep file read and its 1000 systems expanded and validated
  (``load_spec`` with the default limits), the dataset template laid out as a Zarr
  store, the registry row, and ``run`` with the numerics stubbed out (here only: the
  stubs return at once, and the stubbed cells count as done without writing, so that
  what is timed is the coordinator: its resume check of the store, its task plan, and
  scheduling every batch through to the end). The coordinator's resident set is sampled
  throughout; "flat" compares it when the first and the last batches finish.
* resume: a store of 100,000 cells (the plan's sweep) whose first 500 systems are done,
  resumed by ``run`` with the numerics stubbed: the time from its start to the first
  cells task submitted (the store's attributes checked, ``done_mask``,
  ``systems_stored``, the task plan) and the coordinator's peak resident set. A layout
  too slow for 100,000 cells is measured with ``--resume-cells`` on fewer and
  extrapolated linearly (its reads grow with the cells).

The cluster is started (and warmed with a small sweep, so that workers have imported
the numerics) before anything is timed. BLAS threads are pinned to 1 before numpy
loads. The machine has 2 cores: the coordinator shares them with the 2 workers.
"""
from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

_CHECKOUT = Path(__file__).resolve().parents[1]
if (_CHECKOUT / "storage").is_dir():
    sys.path.insert(0, str(_CHECKOUT))

from dask.distributed import Client, LocalCluster, get_task_stream  # noqa: E402

import service.coordinator  # noqa: E402
from service.config import Limits  # noqa: E402
from storage import MemoryStore, Registry, ZarrStore  # noqa: E402
from service.sweepfile import load_spec  # noqa: E402
from service.coordinator import batch_size, run, template_for  # noqa: E402
from workers.tasks import CellOutcome, SystemResult  # noqa: E402


def paper_systems(count: int, seed: int = 0) -> list[dict]:
    """The paper's plant with A perturbed: diagonal entries moved and a small coupling."""
    rng = np.random.default_rng(seed)
    systems = []
    for index in range(count):
        a11, a22 = 1.3 + rng.uniform(-0.15, 0.15), -1.1 + rng.uniform(-0.1, 0.1)
        a12, a21 = rng.uniform(-0.05, 0.05, size=2)
        systems.append({
            "label": f"paper-{index:02d}", "A": [[a11, a12], [a21, a22]], "B": [[0.1], [0.1]],
            "C": [[1, 0], [0, 1]], "W": [[0.001, 0], [0, 0.001]], "V": [[0.001, 0], [0, 0.001]],
            "Q": [[1, 0], [0, 1]], "R": [[1]],
        })
    return systems


def overhead_spec(full: bool):
    monte_carlo = {"trials": 2000, "horizon": 1000} if full else {"trials": 100, "horizon": 200}
    return load_spec({
        "name": "overhead", "systems": paper_systems(20),
        "theta": {"start": 0.1, "stop": 5, "num": 25}, "monte_carlo": monte_carlo,
    })


def tiny_spec(cells: int):
    """A sweep of ``cells`` tiny cells: scalar systems x up to 100 theta values."""
    thetas = min(cells, 100)
    systems = cells // thetas
    return load_spec({
        "name": "tiny",
        "systems": [{"label": f"scalar-{index:03d}", "A": 1.05 + 0.4 * index / max(systems - 1, 1),
                     "B": 1, "C": 1, "W": 0.01, "V": 0.01, "Q": 1, "R": 1} for index in range(systems)],
        "theta": {"start": 0.05, "stop": 2, "num": thetas},
        "value_iteration": {"points_per_dim": 21, "half_width": 0.5},
        "monte_carlo": {"policies": ["greedy"], "trials": 1, "horizon": 1, "parameters": 2},
        "closed_loop": None,
    })


class TimedWrites:
    """Mixed into a store class: counts the coordinator's seconds inside store writes.

    A subclass, not a wrapper, so that ``run`` still sees a ZarrStore (whose workers
    then write their own cells).
    """

    seconds = 0.0

    def _timed(self, method, *args):
        started = time.perf_counter()
        try:
            return method(*args)
        finally:
            self.seconds += time.perf_counter() - started

    def create(self, template):
        return self._timed(super().create, template)

    def write_system(self, system_index, values):
        return self._timed(super().write_system, system_index, values)

    def write_cells(self, cells):
        return self._timed(super().write_cells, cells)

    def finalize(self, attrs=None):
        return self._timed(super().finalize, attrs)


class TimedZarrStore(TimedWrites, ZarrStore):
    pass


class TimedMemoryStore(TimedWrites, MemoryStore):
    pass


def resident_bytes() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


class PeakMemory:
    """Samples this process's resident set in a thread; ``peak`` after the block."""

    def __enter__(self):
        self.before = resident_bytes()
        self.peak = self.before
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self):
        while not self._stop.wait(0.01):
            self.peak = max(self.peak, resident_bytes())

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, resident_bytes())
        self.after = resident_bytes()


def compute_seconds_of(stream, prefix: str = "") -> float:
    """Summed compute intervals of the tasks whose key starts with ``prefix``."""
    return sum(
        part["stop"] - part["start"]
        for record in stream.data if str(record["key"]).startswith(prefix)
        for part in record["startstops"] if part["action"] == "compute"
    )


def measure_overhead(client, workers: int, folder: Path, full: bool) -> list[tuple]:
    spec = overhead_spec(full)
    settings = spec.settings()
    with get_task_stream(client) as stream:
        started = time.perf_counter()
        outcome = run(spec, ZarrStore(folder / "overhead.zarr"), client)
        wall = time.perf_counter() - started
    assert outcome.status == "succeeded", outcome
    tasks, systems = compute_seconds_of(stream), compute_seconds_of(stream, "system-")
    # what a cells task spends beyond its cells' own timing: mostly the Zarr writes
    writes = compute_seconds_of(stream, "cells-") - outcome.compute_seconds
    mc = spec.monte_carlo
    shape = (f"{len(spec.systems)} x {len(spec.thetas)} = {outcome.total} cells, {len(mc.policies)} policies, "
             f"{mc.trials} trials x {mc.horizon} steps{'' if full else ' (reduced; --full: 2000 x 1000)'}, "
             f"cells per task: {getattr(service.coordinator, 'theta_block', batch_size)(settings)}")
    rows = [("overhead", "sweep", shape, "", ""), ("", "wall time", f"{wall:.1f} s", "", "")]
    for label, compute, detail in (
        ("compute of the cells (SweepOutcome)", outcome.compute_seconds, ""),
        ("compute of all tasks (task stream)", tasks,
         f" (cells {outcome.compute_seconds:.1f} + system tasks {systems:.1f} + in-task store writes {writes:.1f})"),
    ):
        ideal = compute / workers
        percent = 100 * (wall / ideal - 1)
        verdict = "" if compute != tasks else "ok" if percent <= 15 else "MISSED (<= 15%)"
        rows.append(("", label, f"{compute:.1f} s{detail} / {workers} = {ideal:.1f} s",
                     f"overhead {percent:.1f}%", verdict))
    return rows


def measure_throughput(cluster, client, folder: Path, cells: int) -> list[tuple]:
    spec = tiny_spec(cells)
    rows = []
    remote = Client(cluster.scheduler_address)  # client.cluster is None: the coordinator writes
    try:
        for label, store, using in (
            ("Zarr, written by the workers", TimedZarrStore(folder / "tiny-workers.zarr"), client),
            ("Zarr, written by the coordinator", TimedZarrStore(folder / "tiny-coordinator.zarr"), remote),
            ("in-memory store", TimedMemoryStore(), client),
        ):
            with get_task_stream(client) as stream:
                started = time.perf_counter()
                outcome = run(spec, store, using)
                wall = time.perf_counter() - started
            assert outcome.status == "succeeded" and outcome.done == cells, outcome
            rate = cells / wall
            in_tasks = compute_seconds_of(stream, "cells-") - outcome.compute_seconds
            rows.append(("tiny cells" if not rows else "", f"{cells} cells, {label}",
                         f"{wall:.2f} s; cells' compute {outcome.compute_seconds:.2f} s; store writes: "
                         f"coordinator {store.seconds:.2f} s, workers {in_tasks:.2f} s",
                         f"{rate:.0f} cells/s", "ok" if rate >= 200 else "MISSED (>= 200)"))
    finally:
        remote.close()
    return rows


def measure_memory(cluster, client, folder: Path) -> list[tuple]:
    rows = []
    remote = Client(cluster.scheduler_address)  # client.cluster is None: the coordinator writes
    try:
        for label, using in (("workers write", client), ("coordinator writes", remote)):
            peaks = []
            for cells in (500, 2000, 5000):
                store = ZarrStore(folder / f"memory-{label[0]}-{cells}.zarr")
                with PeakMemory() as memory:
                    outcome = run(tiny_spec(cells), store, using)
                assert outcome.status == "succeeded", outcome
                peaks.append(memory.peak)
                rows.append(("memory" if not rows else "", f"{cells} tiny cells, {label}",
                             f"RSS before {memory.before / 2**20:.0f} MiB, peak {memory.peak / 2**20:.0f} MiB, "
                             f"after {memory.after / 2**20:.0f} MiB",
                             f"+{(memory.peak - memory.before) / 2**20:.1f} MiB", ""))
            growth = (peaks[-1] - peaks[0]) / 2**20
            rows.append(("", f"{label}: peak at 5000 minus peak at 500 cells", "", f"{growth:+.1f} MiB",
                         "flat" if growth <= 20 else "GROWS"))
    finally:
        remote.close()
    return rows


def plan_document(cells: int) -> dict:
    """docs/sweep-file.md's template, a x w = 100 x 10 systems, and cells / 1000 theta values; tiny cells."""
    systems = 1000
    return {
        "name": "plan",
        "systems": [{"label": "pole", "A": [["a", 0], [0, -1.1]], "B": [[0.1], [0.1]], "C": "I",
                     "W": "w * I", "V": "0.001 * I", "Q": "I", "R": [[1]],
                     "parameters": {"a": {"start": 1.05, "stop": 1.5, "num": 100},
                                    "w": {"start": 1e-4, "stop": 1e-2, "num": 10, "spacing": "log"}}}],
        "theta": {"start": 0.05, "stop": 5, "num": max(1, cells // systems)},
        "value_iteration": {"points_per_dim": 21, "half_width": 0.5},
        "monte_carlo": {"policies": ["greedy"], "trials": 1, "horizon": 1, "parameters": 2},
        "closed_loop": None,
    }


def stub_system_task(settings, index, plant):
    """The system task without its numerics: nothing to store."""
    return SystemResult(index=index, model=None, curves=None, values={})


def stub_cells_task(settings, system, theta_indices, store=None):
    """The cells task without its numerics: every cell done, nothing to write."""
    return [CellOutcome(system.index, t, written=True) for t in theta_indices]


class FirstSubmission:
    """A Dask client that notes when the coordinator submits its first cells task."""

    def __init__(self, client):
        self._client = client
        self.first_cells = None

    def __getattr__(self, name):
        return getattr(self._client, name)

    def submit(self, function, *args, **kwargs):
        if self.first_cells is None and str(kwargs.get("key", "")).startswith("cells-"):
            self.first_cells = time.perf_counter()
        return self._client.submit(function, *args, **kwargs)


def measure_planning(client, folder: Path, cells: int) -> list[tuple]:
    document = plan_document(cells)
    timings, resident = {}, {}
    stubs = {"system_task": stub_system_task, "cells_task": stub_cells_task}
    originals = {name: getattr(service.coordinator, name) for name in stubs}
    timed = FirstSubmission(client)
    reports = []

    def progress(done, total, failed):
        reports.append(time.perf_counter())
        if len(reports) == 2 or done + failed == total:
            resident["first" if len(reports) == 2 else "last"] = resident_bytes()

    with PeakMemory() as memory:
        started = time.perf_counter()
        spec = load_spec(document, limits=Limits())
        timings["read, expand and validate the sweep file"] = time.perf_counter() - started

        started = time.perf_counter()
        store = ZarrStore(folder / "plan.zarr")
        store.create(template_for(spec, spec.settings()))
        timings["lay out the dataset template (Zarr)"] = time.perf_counter() - started

        started = time.perf_counter()
        registry = Registry(folder / "registry.sqlite")
        registry.add(document, name=spec.name, total=len(spec.systems) * len(spec.thetas))
        timings["the registry row"] = time.perf_counter() - started

        for name, stub in stubs.items():
            setattr(service.coordinator, name, stub)
        try:
            # a store laid out by run itself, as the CLI's run does
            started = time.perf_counter()
            outcome = run(spec, ZarrStore(folder / "plan-run.zarr"), timed, progress)
            ended = time.perf_counter()
        finally:
            for name, original in originals.items():
                setattr(service.coordinator, name, original)
        timings["run: template, store and task plan, to the first cells task submitted"] = (
            timed.first_cells - started)
    assert outcome.done == outcome.total == cells == len(spec.systems) * len(spec.thetas), outcome
    settings = spec.settings()
    tasks = math.ceil(len(spec.thetas) / batch_size(settings)) * len(spec.systems)
    rows = [("plan", f"{len(spec.systems)} systems (a template, 100 x 10) x {len(spec.thetas)} thetas",
             f"{cells} cells: {tasks} cells tasks + {len(spec.systems)} system tasks", "", "")]
    for label, seconds in timings.items():
        rows.append(("", label, f"{seconds:.2f} s", "", ""))
    total = sum(timings.values())
    rows.append(("", "planning, all of the above", "", f"{total:.1f} s", "ok" if total <= 10 else "MISSED (<= 10 s)"))
    rows.append(("", "coordinator RSS while planning and running", f"before {memory.before / 2**20:.0f} MiB, "
                 f"peak {memory.peak / 2**20:.0f} MiB, after {memory.after / 2**20:.0f} MiB",
                 f"{memory.peak / 2**20:.0f} MiB", "ok" if memory.peak <= 500 * 2**20 else "MISSED (<= 500 MiB)"))
    rows.append(("", "then every batch scheduled and back (numerics stubbed)", f"{ended - timed.first_cells:.1f} s",
                 f"{cells / (ended - timed.first_cells):.0f} cells/s", ""))
    growth = (resident["last"] - resident["first"]) / 2**20
    rows.append(("", "RSS when the last batch is back minus when the first is", "", f"{growth:+.1f} MiB",
                 "flat" if growth <= 20 else "GROWS"))
    return rows


def measure_resume(client, folder: Path, cells: int) -> list[tuple]:
    """Resume a store of ``cells`` cells (the planning sweep's systems x as many thetas as
    it takes) whose first half of systems is done: ``run`` from its start to the first
    cells task submitted (the store's attributes checked, ``done_mask``,
    ``systems_stored``, the plan), with the numerics stubbed as in the planning row. The
    API lays a store out at submission, so every sweep it runs takes this path."""
    spec = load_spec(plan_document(cells), limits=Limits())
    store = ZarrStore(folder / f"resume-{cells}.zarr")
    store.create(template_for(spec, spec.settings()))
    thetas = len(spec.thetas)
    for system in range(len(spec.systems) // 2):  # written as the workers would, a system at a time
        store.write_cells([(system, t, {"J_opt": 1.0}) for t in range(thetas)])
    stubs = {"system_task": stub_system_task, "cells_task": stub_cells_task}
    originals = {name: getattr(service.coordinator, name) for name in stubs}
    timed = FirstSubmission(client)
    for name, stub in stubs.items():
        setattr(service.coordinator, name, stub)
    try:
        with PeakMemory() as memory:
            started = time.perf_counter()
            outcome = run(spec, ZarrStore(store.path), timed)
    finally:
        for name, original in originals.items():
            setattr(service.coordinator, name, original)
    assert outcome.done == outcome.total == cells, outcome
    seconds = timed.first_cells - started
    per_100k = seconds * 100_000 / cells
    return [("resume", f"{cells} cells ({len(spec.systems)} systems x {thetas} thetas), half of them done",
             f"run's start to the first cells task: {seconds:.2f} s; coordinator RSS before "
             f"{memory.before / 2**20:.0f} MiB, peak {memory.peak / 2**20:.0f} MiB",
             f"{seconds:.2f} s, +{(memory.peak - memory.before) / 2**20:.0f} MiB",
             "" if cells == 100_000 else f"x {100_000 / cells:g} = {per_100k:.0f} s at 100,000 "
                                          "(linear extrapolation)")]


def print_table(rows) -> None:
    widths = [max(len(str(row[i])) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  ".join(str(cell).ljust(width) for cell, width in zip(row, widths)).rstrip())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--full", action="store_true",
                        help="the overhead sweep at the sweep file's defaults (about 12 minutes)")
    parser.add_argument("--tiny-cells", type=int, default=2000, help="cells of the throughput sweeps")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--plan-cells", type=int, default=100_000, help="cells of the planning sweep")
    parser.add_argument("--resume-cells", type=int, default=100_000,
                        help="cells of the resumed store (a multiple of 1000)")
    parser.add_argument("--skip", nargs="*", default=(),
                        choices=("overhead", "throughput", "memory", "plan", "resume"))
    args = parser.parse_args(argv)

    cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                           dashboard_address=":0")
    client = Client(cluster)
    rows = [("target", "what", "measured", "figure", "verdict")]
    try:
        with tempfile.TemporaryDirectory(prefix="voi-sweep-bench-") as scratch:
            folder = Path(scratch)
            run(tiny_spec(200), ZarrStore(folder / "warm.zarr"), client)  # workers import the numerics
            if "overhead" not in args.skip:
                rows += measure_overhead(client, args.workers, folder, args.full)
            if "throughput" not in args.skip:
                rows += measure_throughput(cluster, client, folder, args.tiny_cells)
            if "memory" not in args.skip:
                rows += measure_memory(cluster, client, folder)
            if "plan" not in args.skip:
                rows += measure_planning(client, folder, args.plan_cells)
            if "resume" not in args.skip:
                rows += measure_resume(client, folder, args.resume_cells)
    finally:
        client.close()
        cluster.close()
    print(f"service.coordinator benchmark: LocalCluster of {args.workers} processes x 1 thread, "
          f"{os.cpu_count()} cores")
    print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
