"""The sweeps the API runs: a first-in first-out queue, at most ``max_running`` at once.

Each running sweep is coordinated by ``service.coordinator.run`` in a thread of its
own, off the event loop; its cells run on the Dask cluster. The registry is the truth
about every sweep, so a restarted API finds the sweeps that were running or queued
and takes them up again, oldest first: the coordinator resumes each from its store.

Only one API process coordinates the sweeps of a data root: the one that holds
``DataRootLock``, an exclusive ``flock`` on a file in the registry's folder. The kernel
drops the lock when its process dies, however it dies. That folder is local (the data
root itself, unless the root is at a URL, where no flock exists): APIs that share a
bucket prefix must share the registry folder too.

The other API processes of the root (``serve --workers N``) serve reads and change
sweeps only through the registry: a sweep they accept or retry is queued there, one they
cancel or purge is no longer running there. The coordinating process polls the registry
every ``POLL_SECONDS`` and takes up the queued sweeps (``Registry.claim``, once each) and
stops the runs of sweeps no longer running. Each of the others tries the lock as often;
when the coordinating process dies, the first to get the lock takes its sweeps up again.

A lost Dask scheduler cancels the futures of every running sweep. Its cells were lost,
not failed: the sweep waits, still running, for the cluster to answer again and resumes
from its store. If no scheduler answers within ``scheduler_timeout`` seconds, the sweep
fails, with that reason; ``retry`` takes it up again later.
"""
from __future__ import annotations

import errno
import fcntl
import logging
import os
import socket
import sqlite3
import threading
import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pathlib import Path

from service.outcomes import progress_total
from service.errors import Conflict, InsufficientStorage, ServiceError
from storage import DataRoot, InvalidTransition, Registry, SweepRecord, ZarrStore
from storage.errors import SweepNotFound
from storage.registry import TERMINAL
from service.sweepfile import SweepSpec, load_spec, read_document

if TYPE_CHECKING:
    from service.cluster import ClusterWatch

__all__ = ["DataRootBusy", "DataRootLock", "Sweeps"]

_log = logging.getLogger("voi_sweep.jobs")

LOSS_GRACE_SECONDS = 5.0
"""How long a run that did not succeed waits for a lost scheduler to show (``_lost``)."""

_STORES_KEPT = 64
"""Opened result stores kept for reuse, the most recently used."""

_MAX_STORED_ERRORS = 200
"""Failed cells recorded per sweep in the registry (the store keeps them all), beside
the errors of the sweep as a whole, which are always recorded (the channel's)."""

POLL_SECONDS = 0.5
"""How often the coordinating process reads the registry for what other API processes
changed, and the others try the data root's lock: a sweep submitted to another process
starts, and a cancel there reaches its run, within this (plus a registry read)."""


def _disk_full(error: BaseException | None) -> bool:
    """Whether ``error``, or an error that caused it, is a full disk: an OSError with
    ENOSPC or EDQUOT, or SQLite's SQLITE_FULL (by their codes, not their messages)."""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        if isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        if isinstance(error, sqlite3.Error) and \
                getattr(error, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL:
            return True
        error = error.__cause__ or error.__context__
    return False


class DataRootBusy(ServiceError):
    """Another API already coordinates the sweeps of this data root."""

    status = 409


class DataRootLock:
    """An exclusive lock on a data root, held by the one API that coordinates its sweeps.

    ``flock`` on ``folder/LOCK``: the kernel releases it when the holder's process ends,
    even by SIGKILL, so a crashed API never blocks the next one. Taking it again in the
    process that holds it is allowed (the CLI takes it before the app's lifespan does);
    the file is unlocked when the last holder releases it.

    Parameters
    ----------
    root : path
        The registry's local folder: the data root itself, unless that is at a URL.
    name : str, optional
        The data root, as the refusal names it (default: ``root``).
    """

    LOCK = "api.lock"
    _held: dict[Path, list] = {}  # resolved path -> [descriptor, holders]
    _guard = threading.Lock()

    def __init__(self, root, name: str | None = None):
        self.path = (Path(root).expanduser().resolve() / self.LOCK)
        self.name = name or str(self.path.parent)
        self._holding = False

    def acquire(self) -> DataRootLock:
        """Take the lock.

        Raises
        ------
        DataRootBusy
            Naming the process that holds it, if another process does.
        """
        with self._guard:
            held = self._held.get(self.path)
            if held is None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                descriptor = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
                try:
                    fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    holder = os.pread(descriptor, 64, 0).decode(errors="replace").strip()
                    os.close(descriptor)
                    raise DataRootBusy(
                        f"the data root {self.name} is in use by another voi-sweep API "
                        f"(pid {holder or 'unknown'}); one API per data root") from None
                os.ftruncate(descriptor, 0)
                os.pwrite(descriptor, f"{os.getpid()}\n".encode(), 0)
                held = self._held[self.path] = [descriptor, 0]
            held[1] += 1
            self._holding = True
        return self

    def release(self) -> None:
        with self._guard:
            if not self._holding:
                return
            self._holding = False
            held = self._held[self.path]
            held[1] -= 1
            if held[1] == 0:
                del self._held[self.path]
                os.close(held[0])  # closing the last descriptor drops the flock

    def __enter__(self) -> DataRootLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


@dataclass
class _Running:
    thread: threading.Thread
    cancel: threading.Event
    stopping: bool = False  # set when the API shuts down: the sweep stays "running"
    interrupted: bool = False  # set when the scheduler was lost: the sweep resumes


class Sweeps:
    """Submit, run, cancel and purge sweeps; every change goes through the registry.

    Every API process of a data root has one; the one that ``coordinate`` makes the
    coordinator runs the sweeps, the others only change the registry.

    Parameters
    ----------
    registry : storage.Registry
    root : storage.DataRoot
    cluster : service.cluster.ClusterWatch
        Its client is shared by every sweep's coordinator thread.
    max_running : int
        Sweeps run at once; later ones wait, queued.
    limits : service.config.Limits
    scheduler_timeout : float
        Seconds a sweep waits for a lost (or not yet started) scheduler before it fails.
    poll : float
        Seconds between two looks at the registry (coordinating) or at the lock (not).
    cell_seconds : float, optional
        The time limit of one cell (``service.config.Settings.cell_seconds``).

    Attributes
    ----------
    runner : str
        This process in the registry's ``runner`` column: host, pid and a random part.
    coordinating : bool
        Whether this process runs the sweeps.
    """

    def __init__(self, registry: Registry, root: DataRoot, cluster: ClusterWatch, *,
                 max_running: int, limits, scheduler_timeout: float = 120.0,
                 poll: float = POLL_SECONDS, cell_seconds: float | None = None):
        self.registry, self.root, self.cluster = registry, root, cluster
        self.max_running, self.limits = max_running, limits
        self.scheduler_timeout, self.poll, self.cell_seconds = scheduler_timeout, poll, cell_seconds
        self.runner = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self.coordinating = False
        self._lock = threading.Lock()
        self._running: dict[uuid.UUID, _Running] = {}
        self._closed = False
        self._purging: set[uuid.UUID] = set()  # sweeps a purge of this process is deleting
        self._holding = False  # the data root's lock
        self._stop = threading.Event()
        self._watch: threading.Thread | None = None
        self._stores: dict[uuid.UUID, ZarrStore] = {}
        self._stores_lock = threading.Lock()  # readers' own: _lock is held across registry writes
        cluster.on_loss(self._interrupt_all)

    def coordinate(self, lock: DataRootLock) -> None:
        """Coordinate the data root's sweeps while this process holds ``lock``: from now
        if it is free, else from when its holder (another API process) ends.

        Either way a thread then polls every ``poll`` seconds: the registry, once
        coordinating, else the lock. ``close`` stops it; the caller releases the lock.
        """
        self._take(lock)
        self._watch = threading.Thread(target=self._poll, args=(lock,), daemon=True,
                                       name="voi-sweep-registry")
        self._watch.start()

    def _take(self, lock: DataRootLock) -> None:
        if not self._holding:
            try:
                lock.acquire()
            except DataRootBusy:
                return
            self._holding = True
            _log.info("process %d coordinates the sweeps of %s", os.getpid(), lock.name)
        # An embedded cluster starts only here: a process that does not coordinate runs
        # nothing on it. (If this raises, the next poll tries again, with the lock held.)
        self.cluster.start()
        # the lock's holder is the one coordinator alive: any other runner is dead
        self.registry.release_all()
        self.resume()

    def _poll(self, lock: DataRootLock) -> None:
        while not self._stop.wait(self.poll):
            try:
                if self.coordinating:
                    self._follow_registry()
                else:
                    self._take(lock)
            except Exception:  # noqa: BLE001 - a busy or full registry; the next poll tries again
                _log.exception("polling the registry failed")

    def _follow_registry(self) -> None:
        """Stop the runs of sweeps that another process cancelled, purged or queued
        again; start the sweeps it queued."""
        with self._lock:
            mine = list(self._running.items())  # taken up before the registry is read
        running = {sweep_id for sweep_id, status in self.registry.queue() if status == "running"}
        for sweep_id, item in mine:
            if sweep_id not in running:
                item.cancel.set()
        self._start_queued()

    def store(self, sweep_id: uuid.UUID) -> ZarrStore:
        """The sweep's result store (whether or not it exists yet).

        One object per sweep, kept for the next request: it holds the opened metadata
        and arrays, which cost some 20 ms to open again.
        """
        with self._stores_lock:
            store = self._stores.pop(sweep_id, None) or ZarrStore(self.root.store_path(sweep_id))
            self._stores[sweep_id] = store  # most recently used last
            while len(self._stores) > _STORES_KEPT:
                self._stores.pop(next(iter(self._stores)))
            return store

    # Read without the lock, which _start_queued holds across registry writes: /health
    # reads this on the event loop. One dict operation is atomic.
    @property
    def running(self) -> int:
        """The sweeps this process runs (the registry counts the data root's)."""
        return len(self._running)

    def writing(self, sweep_id: uuid.UUID) -> bool:
        """Whether the sweep's coordinator may still write to its store (it runs on for
        a moment after a cancel, until its cells in flight are done)."""
        if sweep_id in self._running:  # one dict operation: no lock, as in running
            return True
        return self.registry.get(sweep_id).runner is not None  # a coordinator elsewhere

    def submit(self, document: Mapping[str, Any] | bytes) -> SweepRecord:
        """Validate a sweep file, register it, lay out its store, and queue it.

        ``document`` is the parsed file or its JSON bytes, never a str: ``read_document``
        would read a str that is not JSON text as a path on this machine.

        Raises
        ------
        service.sweepfile.SpecError
            Listing every fault, or the limits it exceeds; nothing is registered then.
        """
        if not isinstance(document, (Mapping, bytes)):
            raise TypeError(f"a sweep file as a mapping or bytes, not {type(document).__name__}")
        # the file as sent, parsed once, within bounds (UTF-8, nesting, number sizes)
        sweep = dict(document) if isinstance(document, Mapping) else \
            read_document(document, limits=self.limits)
        spec = load_spec(sweep, limits=self.limits)
        # The store first: once registered, the sweep may be started by the coordinator.
        sweep_id = uuid.uuid4()
        # the coordinator (Dask) is loaded by the app that runs sweeps, not by the pages
        # and documents that import this module for its types
        from service.coordinator import template_for

        try:
            self.store(sweep_id).create(template_for(spec, spec.settings()))
            record = self.registry.add(sweep, name=spec.name, sweep_id=sweep_id,
                                       total=progress_total(spec))
        except BaseException as error:
            self.root.purge(sweep_id)
            if _disk_full(error):
                raise InsufficientStorage(f"the data disk is full, nothing was stored: {error}") \
                    from error
            raise
        self._start_queued()
        return self.registry.get(record.id)

    def cancel(self, sweep_id: uuid.UUID) -> SweepRecord:
        """Cancel a queued or running sweep; its finished cells stay stored. A run in
        another process stops at its coordinator's next poll.

        Raises
        ------
        storage.InvalidTransition
            If the sweep has already ended.
        """
        record = self.registry.set_status(sweep_id, "cancelled")
        with self._lock:
            running = self._running.get(sweep_id)
        if running is not None:
            running.cancel.set()
        return record

    def purge(self, sweep_id: uuid.UUID, *, timeout: float = 60.0) -> None:
        """Cancel the sweep if it has not ended, wait for its coordinator, delete it all.

        Idempotent: of two purges at once both succeed, or the later one finds no sweep
        (``SweepNotFound``). While it runs, a retry of the sweep is refused (``Conflict``)
        and the sweep is not started, so nothing writes it again once it is deleted.
        """
        with self._lock:
            self._purging.add(sweep_id)
        try:
            self._purge(sweep_id, timeout)
        finally:
            with self._lock:
                self._purging.discard(sweep_id)

    def _purge(self, sweep_id: uuid.UUID, timeout: float) -> None:
        record = self.registry.get(sweep_id)
        if record.status not in TERMINAL:
            try:
                self.cancel(sweep_id)
            except InvalidTransition:
                pass  # it ended meanwhile (another purge cancelled it): deleted all the same
        with self._lock:
            running = self._running.get(sweep_id)
        if running is not None:
            running.thread.join(timeout)
        else:  # coordinated by another process, if by any: until it stops writing
            end = time.monotonic() + timeout
            while self.registry.get(sweep_id).runner is not None and time.monotonic() < end:
                time.sleep(0.1)
        with self._stores_lock:
            self._stores.pop(sweep_id, None)
        self.root.purge(sweep_id)
        try:
            self.registry.delete(sweep_id)
        except SweepNotFound:
            pass  # another purge deleted it first

    def retry(self, sweep_id: uuid.UUID) -> SweepRecord:
        """Queue a failed or cancelled sweep again; it resumes from its store.

        Raises
        ------
        storage.InvalidTransition
            If the sweep is queued, running or has succeeded.
        """
        with self._lock:  # held to the requeue: a purge that starts meanwhile waits for it
            if sweep_id in self._purging:
                raise Conflict("the sweep is being purged; it cannot be retried")
            record = self.registry.requeue(sweep_id)
        self._start_queued()
        return self.registry.get(record.id)

    def resume(self) -> None:
        """Take up the sweeps a previous coordinator left running or queued, oldest first."""
        for sweep_id, status in self.registry.queue():
            if status == "running":
                self.registry.set_status(sweep_id, "queued")
        with self._lock:
            self.coordinating = not self._closed
        self._start_queued()

    def close(self, timeout: float = 30.0) -> None:
        """Stop coordinating; running sweeps stay "running", for the next coordinator to
        resume."""
        self._stop.set()
        if self._watch is not None:
            self._watch.join(timeout)
        with self._lock:
            self._closed = True
            running = list(self._running.values())
        for item in running:
            item.stopping = True
            item.cancel.set()
        for item in running:
            item.thread.join(timeout)

    def _start_queued(self) -> None:
        with self._lock:
            if self._closed or not self.coordinating:
                return
            free = self.max_running - len(self._running)
            queued = [sweep_id for sweep_id, status in self.registry.queue() if status == "queued"
                      and sweep_id not in self._running and sweep_id not in self._purging] if free > 0 else []
            for sweep_id in queued:
                record = self.registry.claim(sweep_id, self.runner)
                if record is None:
                    continue  # cancelled or purged meanwhile
                item = _Running(thread=threading.Thread(
                    target=self._coordinate, args=(record,), daemon=True,
                    name=f"voi-sweep-{record.id}"), cancel=threading.Event())
                self._running[record.id] = item
                item.thread.start()
                free -= 1
                if free == 0:
                    break

    def _interrupt_all(self) -> None:
        with self._lock:
            running = list(self._running.values())
        for item in running:
            item.interrupted = True
            item.cancel.set()

    def _wait_for_cluster(self, item: _Running, sweep_id: uuid.UUID):
        """A live connection within ``scheduler_timeout``; None if there was none, or if the
        API stops or the sweep is cancelled meanwhile. Clears the interrupt either way."""
        end = time.monotonic() + self.scheduler_timeout
        while True:
            item.interrupted = False
            item.cancel.clear()
            connection = self.cluster.connection(min(1.0, max(0.0, end - time.monotonic())))
            if connection is not None and not connection.lost():
                return connection
            if item.stopping or time.monotonic() >= end \
                    or self.registry.get(sweep_id).status != "running":
                return None

    def _coordinate(self, record: SweepRecord) -> None:
        from service.coordinator import run

        sweep_id = record.id
        item = self._running[sweep_id]
        try:
            spec = SweepSpec.model_validate(record.sweep)

            def progress(done: int, total: int, failed: int) -> None:
                self.registry.set_progress(sweep_id, done=done, total=total, failed=failed)

            while True:
                connection = self._wait_for_cluster(item, sweep_id)
                if item.stopping or self.registry.get(sweep_id).status != "running":
                    return  # the API stops, or a cancel came meanwhile: that status stands
                if connection is None:
                    self.registry.add_error(sweep_id, {"error": (
                        f"the Dask scheduler at {self.cluster.address} did not answer for "
                        f"{self.scheduler_timeout:g} s (VOI_SWEEP_SCHEDULER_TIMEOUT); the finished "
                        "cells are kept: retry the sweep once the cluster is back")})
                    self._finish(sweep_id, "failed")
                    return
                try:
                    outcome = run(spec, self.store(sweep_id), client=connection.client,
                                  progress=progress, cancel=item.cancel, cell_seconds=self.cell_seconds)
                except Exception:
                    if item.stopping:
                        return
                    if not self._lost(item, connection):
                        raise
                    _log.warning("sweep %s: lost the Dask scheduler; resuming when it answers",
                                 sweep_id, exc_info=True)
                    continue
                if item.stopping:
                    return
                # A run the user cancelled ended for that (an interrupt sets cancel too).
                cancelled = item.cancel.is_set() and not item.interrupted
                if outcome.status == "succeeded" or cancelled or not self._lost(item, connection):
                    break
                # The scheduler went away under this run: its cells were lost, not failed.
                _log.warning("sweep %s: lost the Dask scheduler; resuming when it answers", sweep_id)
            cells = [error for error in outcome.errors if "system" in error]
            for error in cells[:_MAX_STORED_ERRORS] + [e for e in outcome.errors if "system" not in e]:
                self.registry.add_error(sweep_id, error)
            self._finish(sweep_id, outcome.status)
        except Exception as error:  # noqa: BLE001 - the sweep fails with the reason; the API goes on
            _log.exception("sweep %s failed", sweep_id)
            if not item.stopping:
                reason = f"{type(error).__name__}: {error}"
                if _disk_full(error):
                    reason = (f"the data disk is full ({reason}); the finished cells are kept: "
                              "retry the sweep once there is space")
                self.registry.add_error(sweep_id, {"error": reason})
                self._finish(sweep_id, "failed")
        finally:
            with self._lock:
                self._running.pop(sweep_id, None)
            try:
                self.registry.release(sweep_id, self.runner)  # a purge elsewhere waits for it
            except Exception:  # noqa: BLE001 - the next coordinator releases every runner
                _log.exception("sweep %s: releasing it in the registry failed", sweep_id)
            self._start_queued()

    def _lost(self, item: _Running, connection, grace: float = LOSS_GRACE_SECONDS) -> bool:
        """Whether the scheduler was lost under this run.

        The futures of a dead scheduler can come back cancelled before the client has
        noticed that its connection is gone, so a run that did not succeed waits up to
        ``grace`` seconds for the loss to show before its cells count as failed.
        """
        end = time.monotonic() + grace
        while not (item.interrupted or connection.lost()):
            if time.monotonic() > end:
                return False
            time.sleep(0.1)
        return True

    def _finish(self, sweep_id: uuid.UUID, status: str) -> None:
        try:
            self.registry.set_status(sweep_id, status, expected="running")
        except InvalidTransition:
            pass  # a cancel ended the sweep first, or a retry queued it again: that stands
