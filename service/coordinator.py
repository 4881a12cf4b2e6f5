"""The coordinator: run a sweep on a Dask cluster into a result store, resumably.

It runs in the front process (the CLI's ``run``, or the API's sweep threads), never on
a worker, and reaches the store only through the ``storage.store.ResultStore``
contract.

``run(spec, store)`` lays out the store (or, if it exists, checks that it holds this
sweep and continues with the cells not yet done), schedules the tasks of
``workers.tasks`` and writes each finished cell as it arrives. Cells are independent
and deterministic, so the finished dataset is the same however the work was split,
interrupted or retried.
"""
from __future__ import annotations

import itertools
import json
import math
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version

import numpy as np
from dask.distributed import Client, LocalCluster, as_completed
from dask.system import cpu_count

from storage.dataset import template
from storage.store import ResultStore
from storage.errors import StoreError
from service.sweepfile import SweepSpec, load_spec
from workers.monte_carlo.best import METHODS as COST_METHODS
from workers.settings import Settings
from workers.tasks import cells_task, system_task

__all__ = ["SweepOutcome", "failure_reason", "run", "template_for", "connect", "batch_size", "theta_block"]

CELL_STEPS_PER_TASK = 2_000_000
"""Batch small cells until a task simulates about this many steps."""

IN_FLIGHT_PER_WORKER = 4
"""Batches kept scheduled per worker; more are submitted as these finish."""

METHODS = {
    "value_iteration": "relative value iteration on a whitened grid, matrix-free "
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


def template_for(spec: SweepSpec, settings: Settings):
    """The empty dataset of ``spec``, with the sweep file and resolved settings as attributes,
    and each template parameter as a coordinate along ``system``."""
    n, m, p = spec.dims
    return template(
        labels=spec.labels, thetas=spec.thetas, policies=settings.policies, n=n,
        grid_points=settings.stored_points, curve_points=settings.parameters,
        matrix_size=max(n, m, p), parameters=spec.parameter_values(), losses=settings.losses,
        theta_chunk=theta_block(settings),
        attrs={
            "name": spec.name or "sweep",
            "sweep": _sweep_document(spec),
            "resolved": json.dumps(settings.resolved(), sort_keys=True),
            "version": _package_version(),
            "created": datetime.now(timezone.utc).isoformat(),
            "methods": json.dumps({**METHODS, "cost": COST_METHODS[settings.estimator]}),
        },
    )


def batch_size(settings: Settings) -> int:
    """Cells per task: small cells are batched so that scheduling costs little."""
    return max(1, min(len(settings.thetas), CELL_STEPS_PER_TASK // max(settings.steps_per_cell(), 1)))


def theta_block(settings: Settings) -> int:
    """Cells of one system per task and per chunk of the store: at most ``batch_size``,
    and the same for every block of a system (25 thetas at most 16 a task: 13 and 12)."""
    thetas = len(settings.thetas)
    return math.ceil(thetas / math.ceil(thetas / batch_size(settings)))


def connect(address: str | None = None, workers: int | None = None) -> tuple[Client, bool]:
    """A Dask client of the cluster at ``address``, else of a new embedded LocalCluster.

    Returns
    -------
    client : distributed.Client
    owned : bool
        Whether the cluster was started here (and should be closed by the caller).
    """
    if address:
        return Client(address, timeout="20s"), False
    cluster = LocalCluster(
        n_workers=workers or cpu_count(), threads_per_worker=1, processes=True,
        dashboard_address=":0",  # any free port: 8787 may be taken by another cluster
        preload=["service.worker_priority"],  # the workers yield the cores to this process
    )
    return Client(cluster), True


@dataclass
class SweepOutcome:
    """How a run ended.

    Attributes
    ----------
    status : {"succeeded", "failed", "cancelled"}
        "failed" when any cell failed (the others are stored).
    total, done, failed : int
        Cells in the sweep, finished (including earlier runs), failed in this run.
    errors : list of dict
        {"system", "theta", "error"} per failed cell.
    reason : str or None
        Why a failed run failed, in one line (``failure_reason``); None otherwise.
    seconds : float
        Wall time of this run.
    compute_seconds : float
        Summed time of the cells computed in this run.
    """

    status: str
    total: int
    done: int
    failed: int
    errors: list = field(default_factory=list)
    seconds: float = 0.0
    compute_seconds: float = 0.0
    reason: str | None = None


REASONS_QUOTED = 3
"""Failed cells whose errors a failed sweep's reason quotes."""


def failure_reason(failed: int, total: int, errors: list) -> str:
    """One line for a sweep whose cells failed: how many of how many, and the first reasons.

    >>> failure_reason(2, 4, [{"system": "a", "theta": 0.5, "error": "value iteration: X"}])
    '2 of 4 cells failed; system a, theta 0.5: value iteration: X'
    """
    quoted = [f"system {e['system']}, theta {e['theta']:.4g}: {e['error']}" for e in errors[:REASONS_QUOTED]]
    more = len(errors) - len(quoted)
    return f"{failed} of {total} cells failed; " + "; ".join(quoted) + (f"; and {more} more" if more > 0 else "")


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
) -> SweepOutcome:
    """Run the sweep ``spec`` into ``store``; resume if the store already holds part of it.

    Parameters
    ----------
    spec : SweepSpec, path, mapping or JSON text
        Validated with ``service.sweepfile.load_spec`` before anything is scheduled.
    store : ResultStore
    client : distributed.Client, optional
        None: connect to ``scheduler``, else start an embedded LocalCluster of
        ``workers`` processes (one thread each) for this run.
    progress : callable(done, total, failed), optional
        Called once at the start and after every finished batch.
    cancel : threading.Event, optional
        Set it to stop: queued work is cancelled, finished cells stay stored.
    retries : int
        Retries of a task that raises (Dask) and of a cell that raises (in its task).

    Returns
    -------
    SweepOutcome
    """
    started = time.perf_counter()
    spec = spec if isinstance(spec, SweepSpec) else load_spec(spec)
    settings = spec.settings(retries=retries)
    if store.exists():
        _check_same_sweep(store, spec)
        done, stored = store.done_mask(), store.systems_stored()
    else:
        # laid out here, so nothing is done yet: no need to read a large store back
        store.create(template_for(spec, settings))
        done = np.zeros((len(spec.systems), len(spec.thetas)), dtype=bool)
        stored = np.zeros(len(spec.systems), dtype=bool)
    total = int(done.size)
    outcome = SweepOutcome(status="succeeded", total=total, done=int(done.sum()), failed=0)
    if progress:
        progress(outcome.done, total, 0)
    # A system is run again when its matrices are missing, even if all its cells are done:
    # a run killed or cancelled after workers wrote cells, before the system was written.
    todo = [(s, [t for t in range(done.shape[1]) if not done[s, t]]) for s in range(done.shape[0])]
    todo = [(s, thetas) for s, thetas in todo if thetas or not stored[s]]
    if todo:
        store.update_attrs({"status": "running"})  # readers mask cells until it ends
        connected_here = client is None
        if connected_here:
            client, owned_cluster = connect(scheduler, workers)
        try:
            _schedule(client, spec, settings, store, todo, outcome, progress, cancel, retries)
        finally:
            if connected_here:
                # the client made here is closed here; the cluster only if started here
                cluster = client.cluster if owned_cluster else None
                client.close()
                if cluster is not None:
                    cluster.close()
    if cancel is not None and cancel.is_set() and outcome.done < total:
        outcome.status = "cancelled"
    elif outcome.failed or outcome.done < total:
        outcome.status = "failed"
        outcome.reason = failure_reason(total - outcome.done, total, outcome.errors)
    outcome.seconds = time.perf_counter() - started
    store.finalize({
        "status": outcome.status,
        "finished": datetime.now(timezone.utc).isoformat(),
        "failed_cells": json.dumps(outcome.errors),
    })
    return outcome


def _schedule(client, spec, settings, store, todo, outcome, progress, cancel, retries) -> None:
    token = uuid.uuid4().hex[:12]  # keys unique to this run: random work is never deduplicated
    # Workers on this machine write their own cells (in parallel, each to its own chunks);
    # a remote cluster may not see this disk, so the coordinator writes for it, unless
    # the store is one that every machine reaches (object storage).
    local = isinstance(getattr(client, "cluster", None), LocalCluster)
    worker_store = store.for_workers() if local or store.shared else None
    plants = spec.plants()
    systems = {
        s: client.submit(system_task, settings, s, plants[s], key=f"system-{token}-{s}",
                         pure=False, retries=retries)
        for s, _ in todo
    }
    system_of = {future.key: s for s, future in systems.items()}
    # One task per block of the store's chunks, so that no two tasks write one chunk; a
    # resumed block holds only its cells not done.
    size = store.theta_chunk()
    plan = [(s, list(block)) for s, thetas in todo
            for _, block in itertools.groupby(thetas, key=lambda t: t // size)]
    pending = iter(plan)
    # A system's future is an input of its batches: it is released once its result is
    # handled and its last batch is back, never before (a batch submitted on a released
    # future would be cancelled).
    batches_left = Counter(s for s, _ in plan)
    systems_handled = set()
    batches = {}

    def release_system(s) -> None:
        if not batches_left[s] and s in systems_handled:
            systems.pop(s).release()

    in_flight = IN_FLIGHT_PER_WORKER * max(1, len(client.scheduler_info().get("workers", {})) or 1)

    def submit_next() -> bool:
        item = next(pending, None)
        if item is None:
            return False
        s, thetas = item
        future = client.submit(cells_task, settings, systems[s], thetas, worker_store,
                               key=f"cells-{token}-{s}-{thetas[0]}", pure=False, retries=retries)
        batches[future.key] = (future, s, thetas)
        completed.add(future)
        return True

    completed = as_completed(list(systems.values()))
    for _ in range(in_flight):
        if not submit_next():
            break
    stopper = _cancel_watcher(client, cancel, lambda: [f for f, _, _ in batches.values()])
    try:
        for future in completed:
            if future.key in batches:
                _, s, thetas = batches.pop(future.key)
                _collect(future, s, thetas, spec, store, outcome,
                         cancelled=cancel is not None and cancel.is_set())
                future.release()
                batches_left[s] -= 1
                release_system(s)
                if progress:
                    progress(outcome.done, outcome.total, outcome.failed)
                if not (cancel is not None and cancel.is_set()):
                    submit_next()
            else:
                s = system_of[future.key]
                # Not "finished" may also mean lost with a killed worker after it finished:
                # Dask computes it again, and result() waits for that.
                if future.status not in ("error", "cancelled"):
                    system = future.result()
                    store.write_system(system.index, system.values)
                # A system task that failed fails each of its batches with its error;
                # they record its cells, once each.
                systems_handled.add(s)
                release_system(s)
            if cancel is not None and cancel.is_set():
                client.cancel([f for f, _, _ in batches.values()])
                break
    finally:
        stopper.set()


def _collect(future, s, thetas, spec, store, outcome, cancelled=False) -> None:
    if future.status != "finished":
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
    for t in thetas:
        outcome.errors.append({"system": spec.labels[s], "theta": float(spec.thetas[t]), "error": error})
    outcome.failed += len(thetas)


def _cancel_watcher(client, cancel, outstanding) -> threading.Event:
    """Cancel outstanding futures as soon as ``cancel`` is set, even mid-wait."""
    stopper = threading.Event()
    if cancel is None:
        return stopper

    def watch():
        while not stopper.is_set():
            if cancel.wait(0.2):
                client.cancel(outstanding())
                return

    threading.Thread(target=watch, daemon=True, name="voi-sweep-cancel").start()
    return stopper
