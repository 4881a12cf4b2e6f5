"""The coordinator: run a sweep on a Dask cluster into a result store, resumably.

It runs in the front process (the CLI's ``run``, or the API's sweep threads), never on
a worker, and reaches the store only through the ``storage.store.ResultStore``
contract.

``run(spec, store)`` lays out the store (or, if it exists, checks that it holds this
sweep and continues with the cells not yet done), schedules the tasks of
``workers.tasks`` and writes each finished cell as it arrives. Cells are independent
and deterministic, so the finished dataset is the same however the work was split,
interrupted or retried.

A sweep whose loops share a channel has one task more, on every system's result (not
on the cells: it solves its own problems), written when it arrives and recorded by the
store's ``channel_done``, so that a resumed run computes it only when it is missing.
Progress counts it as one unit of work beside the cells (``progress_total``); a failed
channel fails the sweep with its reason, and its cells stay stored.

How a run ends, and the errors of its cells and channel, are ``service.outcomes``; the
cluster it runs on, when none is given, is ``service.cluster.connect``'s.
"""
from __future__ import annotations

import bisect
import functools
import itertools
import json
import math
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version

import numpy as np
from dask.distributed import Client, Event, as_completed
from dask.system import cpu_count

from storage.dataset import template
from storage.store import ResultStore
from storage.errors import StoreError
from service.cluster import connect
from service.outcomes import CellError, SweepOutcome, channel_error, is_channel_error, outcome_reason, progress_total
from service.sweepfile import SweepSpec, load_spec
from workers.monte_carlo.best import METHODS as COST_METHODS
from workers.settings import Settings
from workers.stopping import Watch
from workers.tasks import cells_task, channel_task, one_thread, system_task
from workers.value_iteration import by_dimension

__all__ = ["run", "template_for", "batch_size", "theta_block"]

SOLVE_SECONDS = {1: 0.01, 2: 1.0, 3: 10.0, 4: 60.0}
"""A cell's value iteration by the system's n, at the default grid: the measured order of
a solve on this project's 2-core reference machine (a scalar plant 5-10 ms, the paper's
2-D plant about a second); larger n as 4."""

STEP_SECONDS = 1e-6
"""One simulated Monte Carlo step of a cell, measured the same way (0.1-2 us by law and n)."""

LAW_SECONDS = 0.01
"""A solved law's renewal estimate in a cell, however few its steps: its loop runs the
longest cycle of each block (about 60 steps of 0.1-0.3 ms on a scalar plant)."""

TASK_SECONDS = 30.0
"""A block of cells computes for about this long at most."""

BLOCKS_PER_WORKER = 4
"""Blocks aimed at per worker, when the sweep has the cells: the last ones even out."""

BLOCK_WRITE_SECONDS = 0.1
"""A block's write to the store (measured 40-190 ms): a block computes for ten times
this at least, but needs no more than ``MIN_BLOCK_CELLS`` cells for it."""

MIN_BLOCK_CELLS = 100

CELLS_PER_TASK: int | None = None
"""A fixed number of cells a block (the tests' and benchmarks' choice); None: ``batch_size``."""

IN_FLIGHT_PER_WORKER = 4
"""Batches kept scheduled per worker; more are submitted as these finish."""

STOP_SECONDS = 1.0
"""After a cancel, how long the work in flight has to stop by itself (it checks the
sweep's cancel flag between cells and inside them: ``workers.stopping``) and hand back
what it finished, before its futures are cancelled."""

METHODS = {
    "value_iteration": "relative value iteration on a whitened grid, matrix-free; a scalar plant on a "
                       "lossless link: its threshold law's renewal equations by Nystrom's method "
                       "(workers.value_iteration)",
    "curves": "renewal estimator over excursions for the threshold families, exact for periodic "
              "(workers.monte_carlo.curves)",
    "closed_loop": "whole-plant simulation: plant, Kalman filter, remote predictor, controller, "
                   "scheduler (workers.monte_carlo.closed_loop)",
    "regulation": "the average of (1 - delta) e'Me (the stage-cost split), so that "
                  "cost = theta * rate + regulation",
}


def _package_version() -> str:
    try:
        return version("voi-sweep")
    except PackageNotFoundError:
        return "unknown"


def _sweep_document(spec: SweepSpec) -> str:
    return json.dumps(spec.model_dump(mode="json"), sort_keys=True)


def template_for(spec: SweepSpec, settings: Settings, workers: int | None = None):
    """The empty dataset of ``spec``, with the sweep file and resolved settings as attributes,
    and each template parameter and each system's n, m, p as a coordinate along ``system``
    (laid out for the largest system: ``storage.dataset``, "Systems of different sizes")."""
    grid = settings.grid_points
    return template(
        labels=spec.labels, thetas=spec.thetas, policies=settings.policies, n=len(grid),
        grid_points=grid, curve_points=settings.parameters,
        matrix_size=max(max(size) for size in settings.sizes), parameters=spec.parameter_values(),
        losses=settings.losses, sizes=settings.sizes,
        points=[settings.stored_points(s) for s in range(len(settings.sizes))],
        theta_chunk=theta_block(settings, workers), axis=spec.axis,
        channel=None if settings.channel is None else {
            "budgets": settings.channel.budgets, "slots": settings.channel.slots,
            "policies": settings.channel.policies, "joint": settings.channel.joint},
        attrs={
            "name": spec.name or "sweep",
            "sweep": _sweep_document(spec),
            "resolved": json.dumps(settings.resolved(), sort_keys=True),
            "version": _package_version(),
            "created": datetime.now(timezone.utc).isoformat(),
            "methods": json.dumps({**METHODS, "cost": COST_METHODS[settings.estimator]}),
        },
    )


def cell_seconds(settings: Settings, system: int) -> float:
    """The expected compute of one cell of ``system``: its solve (two with voi_lossless
    on a lossy link), its solved laws' estimates and its simulated steps
    (``SOLVE_SECONDS``, ``LAW_SECONDS``, ``STEP_SECONDS``)."""
    n = settings.sizes[system][0]
    solves = 2 if "voi_lossless" in settings.policies and settings.losses[system] else 1
    laws = sum(policy in ("voi", "voi_lossless") for policy in settings.policies)
    return (solves * by_dimension(SOLVE_SECONDS, n) + laws * LAW_SECONDS
            + settings.steps_per_cell() * STEP_SECONDS)


def batch_size(settings: Settings, workers: int | None = None) -> int:
    """Cells per task, by their expected cost (``cell_seconds``, the cheapest system's).

    As many cells as ``BLOCKS_PER_WORKER`` blocks on each of ``workers`` (default: the
    machine's cores) leave, but enough that the block's write does not show (ten times
    ``BLOCK_WRITE_SECONDS`` of compute, or ``MIN_BLOCK_CELLS``); never so many that a
    worker is left without a block, nor more than ``TASK_SECONDS`` of compute.
    """
    thetas, systems = len(settings.thetas), len(settings.sizes)
    if CELLS_PER_TASK is not None:
        return max(1, min(thetas, CELLS_PER_TASK))
    workers = workers or cpu_count()
    cell = min(cell_seconds(settings, s) for s in range(systems))
    spread = math.ceil(thetas / math.ceil(BLOCKS_PER_WORKER * workers / systems))
    unseen_write = min(MIN_BLOCK_CELLS, math.ceil(10 * BLOCK_WRITE_SECONDS / cell))
    one_each = math.ceil(thetas / math.ceil(workers / systems))
    longest = max(1, math.floor(TASK_SECONDS / cell))
    return max(1, min(thetas, longest, one_each, max(spread, unseen_write)))


def theta_block(settings: Settings, workers: int | None = None) -> int:
    """Cells of one system per task and per chunk of the store: at most ``batch_size``,
    and the same for every block of a system (25 thetas at most 16 a task: 13 and 12)."""
    thetas = len(settings.thetas)
    return math.ceil(thetas / math.ceil(thetas / batch_size(settings, workers)))


def _check_same_sweep(store: ResultStore, spec: SweepSpec) -> None:
    stored = store.lazy().attrs.get("sweep")  # metadata only: a large store is not read
    if stored != _sweep_document(spec):
        raise StoreError("store: holds a different sweep; use a new output location")


def run(
    spec,
    store: ResultStore,
    client: Client | None = None,
    progress: Callable[[int, int, int], None] | None = None,
    *,
    cancel: threading.Event | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    retries: int = 2,
    cell_seconds: float | None = None,
) -> SweepOutcome:
    """Run the sweep ``spec`` into ``store``; resume if the store already holds part of it.

    Parameters
    ----------
    spec : SweepSpec, path, mapping or JSON text
        Validated with ``service.sweepfile.load_spec`` before anything is scheduled.
    store : ResultStore
    client : distributed.Client, optional
        None: connect to ``scheduler``, else start an embedded LocalCluster of
        ``workers`` processes (one thread each) for this run, at normal priority.
    progress : callable(done, total, failed), optional
        Called once at the start and after every finished batch (and the channel), with
        ``SweepOutcome.progress``: a sweep with a channel counts it as one unit more.
    cancel : threading.Event, optional
        Set it to stop: queued work is cancelled, the cells and the channel in flight
        stop within a moment (``STOP_SECONDS`` at most), finished cells stay stored.
    retries : int
        Retries of a task that raises (Dask) and of a cell that raises (in its task).
    cell_seconds : float, optional
        The time limit of one cell (and of the channel): a cell over it fails with that
        reason (``service.config.Settings.cell_seconds``). None: no limit.

    Returns
    -------
    SweepOutcome
    """
    started = time.perf_counter()
    spec = spec if isinstance(spec, SweepSpec) else load_spec(spec)
    settings = spec.settings(retries=retries)
    if store.exists():
        _check_same_sweep(store, spec)
        done, stored, channel_done = store.done_mask(), store.systems_stored(), store.channel_done()
    else:
        # laid out here, so nothing is done yet: no need to read a large store back
        # blocks for the cluster's workers, where they are known here
        count = len(client.scheduler_info().get("workers", {})) if client is not None else \
            None if scheduler else workers
        store.create(template_for(spec, settings, count or None))
        done = np.zeros((len(spec.systems), len(spec.thetas)), dtype=bool)
        stored = np.zeros(len(spec.systems), dtype=bool)
        channel_done = False
    outcome = SweepOutcome(status="succeeded", total=int(done.size), done=int(done.sum()), failed=0,
                           channel=None if settings.channel is None else "done" if channel_done else "pending")
    if progress:
        progress(*outcome.progress)
    # A system is run again when its matrices are missing, even if all its cells are done:
    # a run killed or cancelled after workers wrote cells, before the system was written.
    todo = [(s, [t for t in range(done.shape[1]) if not done[s, t]]) for s in range(done.shape[0])]
    todo = [(s, thetas) for s, thetas in todo if thetas or not stored[s]]
    if todo or outcome.channel == "pending":
        store.update_attrs({"status": "running"})  # readers mask cells until it ends
        connected_here = client is None
        if connected_here:
            # a cluster of this run alone (the CLI's) has no API to yield to
            client, owned_cluster = connect(scheduler, workers, lowered=False)
        try:
            _Schedule(client, spec, settings, store, outcome, progress=progress, cancel=cancel,
                      cell_seconds=cell_seconds).run(todo)
        finally:
            if connected_here:
                # the client made here is closed here; the cluster only if started here
                cluster = client.cluster if owned_cluster else None
                client.close()
                if cluster is not None:
                    cluster.close()
    if cancel is not None and cancel.is_set() and not outcome.complete:
        outcome.status = "cancelled"
    elif outcome.failed or not outcome.complete:
        outcome.status = "failed"
        outcome.reason = outcome_reason(outcome)
    outcome.seconds = time.perf_counter() - started
    final = {
        "status": outcome.status,
        "finished": datetime.now(timezone.utc).isoformat(),
        "failed_cells": json.dumps([error for error in outcome.errors if "system" in error]),
    }
    if outcome.channel is not None:  # the channel figure says why it has nothing to draw
        # "" when it did not fail: an attribute must be a string or a number in NetCDF
        final["failed_channel"] = next((e["error"] for e in outcome.errors if is_channel_error(e)), "")
    store.finalize(final)
    return outcome


def _workers_write(client: Client, store: ResultStore) -> ResultStore | None:
    """The store handle through which workers write their own cells, or None: the
    coordinator writes them.

    Workers of an embedded cluster (started in this process, so the client holds its
    ``cluster``: what ``service.cluster.ClusterWatch.embedded`` tests for the API's) share
    this machine and its disk, and write in parallel, each to its own chunks. A cluster
    given by address may not see this disk, unless the store is one every machine
    reaches (object storage).
    """
    embedded = getattr(client, "cluster", None) is not None
    return store.for_workers() if embedded or store.shared else None


class _Schedule:
    """One run's work on the cluster: what was submitted, what each future is for, and
    what is left.

    The plan is a graph: a task per system that has work left; the blocks of its cells
    on its result, one task per block of the store's chunks (so that no two tasks write
    one chunk; a resumed block holds only its cells not done), a few in flight per
    worker and more as they finish; and, for a sweep with a channel not yet stored, one
    channel task on every system's result. Each finished future is handled here, in
    the coordinator's thread, by the handler it was submitted with.
    """

    def __init__(self, client: Client, spec: SweepSpec, settings: Settings, store: ResultStore,
                 outcome: SweepOutcome, *, progress, cancel: threading.Event | None,
                 cell_seconds: float | None = None):
        self.client, self.spec, self.settings, self.store = client, spec, settings, store
        self.outcome, self.progress, self.cancel = outcome, progress, cancel
        self.token = uuid.uuid4().hex[:12]  # keys unique to this run: random work is never deduplicated
        # what every task watches: this run's cancel flag on the scheduler, and the time limit
        self.flag = f"voi-sweep-cancel-{self.token}"
        self.watch = Watch(cancelled=_CancelFlag(self.flag) if cancel is not None else None, seconds=cell_seconds)
        self.worker_store = _workers_write(client, store)
        self.completed = as_completed()
        self.work: dict[str, tuple] = {}  # key -> (future, what handles its result), until handled
        self.systems: dict[int, object] = {}  # system index -> its task's future, until released
        self.blocks_left: Counter = Counter()
        self.systems_handled: set[int] = set()
        self.pending = iter(())

    @property
    def cancelled(self) -> bool:
        return self.cancel is not None and self.cancel.is_set()

    def _submit(self, function, *args, kind: str, where: str, handler: Callable):
        # no retries by Dask: each task retries what is worth it, never the time limit
        # one thread a solve: the Dask worker holds one core (workers.grid_maps.SOLVE_THREADS)
        future = self.client.submit(one_thread, function, *args, key=f"{kind}-{self.token}{where}", pure=False,
                                    watch=self.watch)
        self.work[future.key] = (future, handler)
        self.completed.add(future)
        return future

    def _outstanding(self) -> list:
        """The futures of blocks and of the channel not yet handled."""
        return [future for key, (future, _) in list(self.work.items()) if not key.startswith("system-")]

    def _unhandled(self) -> list:
        """Every future not yet handled (what a cancel cancels once ``STOP_SECONDS`` are up)."""
        return [future for future, _ in list(self.work.values())]

    def run(self, todo: list[tuple[int, list[int]]]) -> None:
        """Submit the work of ``todo`` ((system, theta indices not done) pairs) and the
        channel when it is pending, and handle every result until all are in or a
        cancel comes."""
        plants = self.spec.plants()
        for s, _ in todo:
            self.systems[s] = self._submit(system_task, self.settings, s, plants[s], kind="system",
                                           where=f"-{s}", handler=functools.partial(self._on_system, s))
        if self.outcome.channel == "pending":
            # systems whose work is all done come as their plants (see workers.tasks.channel_task)
            inputs = [self.systems.get(s, plant) for s, plant in enumerate(plants)]
            self._submit(channel_task, self.settings, *inputs, kind="channel", where="",
                         handler=self._on_channel)
        size = self.store.theta_chunk()
        plan = [(s, list(block)) for s, thetas in todo
                for _, block in itertools.groupby(thetas, key=lambda t: t // size)]
        # A system's future is an input of its blocks: it is released once its result is
        # handled and its last block is back, never before (a block submitted on a
        # released future would be cancelled).
        self.blocks_left.update(s for s, _ in plan)
        self.pending = iter(plan)
        in_flight = IN_FLIGHT_PER_WORKER * max(1, len(self.client.scheduler_info().get("workers", {})))
        for _ in range(in_flight):
            if not self._submit_block():
                break
        stopper, gave_up = _cancel_watcher(self.client, self.cancel, self.flag, self._unhandled)
        try:
            # After a cancel the work in flight stops by itself and what it finished is
            # handled, until the watcher gives up on it and cancels the rest.
            for future in self.completed:
                _, handler = self.work.pop(future.key)
                handler(future)
                if gave_up.is_set():
                    break
        finally:
            stopper.set()
            if self.cancelled:
                try:
                    Event(self.flag, client=self.client).clear()  # which drops it from the scheduler
                except Exception:  # noqa: BLE001 - a lost scheduler took it along
                    pass

    def _submit_block(self) -> bool:
        item = next(self.pending, None)
        if item is None:
            return False
        s, thetas = item
        self._submit(cells_task, self.settings, self.systems[s], thetas, self.worker_store,
                     kind="cells", where=f"-{s}-{thetas[0]}", handler=functools.partial(self._on_block, s, thetas))
        return True

    def _report(self) -> None:
        if self.progress:
            self.progress(*self.outcome.progress)

    def _release_system(self, s: int) -> None:
        if not self.blocks_left[s] and s in self.systems_handled:
            self.systems.pop(s).release()

    def _on_system(self, s: int, future) -> None:
        # Not "finished" may also mean lost with a killed worker after it finished:
        # Dask computes it again, and result() waits for that.
        if future.status not in ("error", "cancelled"):
            system = future.result()
            self.store.write_system(system.index, system.values)
        # A system task that failed fails each of its blocks with its error (and the
        # channel); they record its cells, once each.
        self.systems_handled.add(s)
        self._release_system(s)

    def _on_block(self, s: int, thetas: list[int], future) -> None:
        _collect(future, s, thetas, self.spec, self.store, self.outcome, cancelled=self.cancelled)
        future.release()
        self.blocks_left[s] -= 1
        self._release_system(s)
        self._report()
        if not self.cancelled:
            self._submit_block()

    def _on_channel(self, future) -> None:
        if self.cancelled and (future.status != "finished" or future.result().error is not None):
            pass  # stopped by the cancel: still pending, for a resumed run
        elif future.status == "finished":
            result = future.result()
            self.outcome.compute_seconds += result.seconds
            if result.error is None:
                self.store.write_channel(result.values)
                self.outcome.channel = "done"
            else:
                self._channel_failed(result.error)
        elif future.status == "error":
            self._channel_failed(f"task failed: {future.exception()!r}")
        elif not (self.cancelled and future.status == "cancelled"):
            self._channel_failed(f"task {future.status}")
        future.release()
        self._report()

    def _channel_failed(self, error: str) -> None:
        self.outcome.channel = "failed"
        self.outcome.errors.append(channel_error(error))


def _collect(future, s, thetas, spec, store, outcome, cancelled=False) -> None:
    if future.status != "finished":
        if cancelled:
            return  # stopped by the cancel (or by its system task's stop): not computed, not failed
        if future.status == "error":
            _record_failure(outcome, spec, s, thetas, f"task failed: {future.exception()!r}")
        elif not (cancelled and future.status == "cancelled"):
            # cancelled or lost by Dask, not by the caller: these cells were not computed
            _record_failure(outcome, spec, s, thetas, f"task {future.status}")
        return
    outcomes = future.result()
    finished = [(o.system, o.theta, o.values) for o in outcomes if o.error is None and not o.written]
    if finished:
        store.write_cells(finished)
    outcome.done += sum(o.error is None for o in outcomes)
    outcome.compute_seconds += sum(o.seconds for o in outcomes)
    for o in outcomes:
        if o.error is not None:
            _record_failure(outcome, spec, o.system, [o.theta], o.error)


def _record_failure(outcome, spec, s, thetas, error) -> None:
    def order(entry):  # the sweep's order, whichever block finished first; the channel last
        if "system" not in entry:
            return (math.inf, math.inf)
        return spec.labels.index(entry["system"]), list(spec.thetas).index(entry[spec.axis])

    for t in thetas:
        entry = CellError(spec.labels[s], spec.axis, float(spec.thetas[t]), error).entry()
        bisect.insort(outcome.errors, entry, key=order)
    outcome.failed += len(thetas)


def _cancel_watcher(client, cancel, flag: str, unhandled) -> tuple[threading.Event, threading.Event]:
    """As soon as ``cancel`` is set, even mid-wait: set the run's cancel flag ``flag`` (a
    Dask Event the tasks watch), give the work in flight ``STOP_SECONDS`` to stop by
    itself, then cancel whatever is still unhandled.

    Returns (stopper, gave_up): set the first when the run ends; the second is set once
    the unhandled futures were cancelled.
    """
    stopper, gave_up = threading.Event(), threading.Event()
    if cancel is None:
        return stopper, gave_up

    def watch():
        while not stopper.is_set():
            if cancel.wait(0.2):
                try:
                    Event(flag, client=client).set()
                except Exception:  # noqa: BLE001 - a lost scheduler: its futures are gone anyway
                    pass
                stopper.wait(STOP_SECONDS)
                gave_up.set()
                client.cancel(unhandled())
                return

    threading.Thread(target=watch, daemon=True, name="voi-sweep-cancel").start()
    return stopper, gave_up


class _CancelFlag:
    """Whether a run was cancelled, asked from a worker: its Dask Event on the scheduler
    (``workers.stopping.Watch.cancelled``)."""

    def __init__(self, name: str):
        self.name = name

    def __call__(self) -> bool:
        return Event(self.name).is_set()
