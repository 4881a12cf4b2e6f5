"""The sweeps the API runs: a first-in first-out queue, at most ``max_running`` at once.

Each running sweep is coordinated by ``service.coordinator.run`` in a thread of its
own, off the event loop; its cells run on the Dask cluster. The registry is the truth
about every sweep, so a restarted API finds the sweeps that were running or queued
and takes them up again, oldest first: the coordinator resumes each from its store.
"""
from __future__ import annotations

import json
import logging
import threading
import uuid
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from dask.distributed import Client

from service.coordinator import run, template_for
from storage import DataRoot, InvalidTransition, Registry, SweepRecord, ZarrStore
from storage.registry import TERMINAL
from workers.spec import SweepSpec, load_spec
from workers.tasks import settings_of

__all__ = ["Sweeps"]

_log = logging.getLogger("voi_sweep.jobs")

_STORES_KEPT = 64
"""Opened result stores kept for reuse, the most recently used."""

_MAX_STORED_ERRORS = 200
"""Failed cells recorded per sweep in the registry; the store keeps them all."""


@dataclass
class _Running:
    thread: threading.Thread
    cancel: threading.Event
    stopping: bool = False  # set when the API shuts down: the sweep stays "running"


class Sweeps:
    """Submit, run, cancel and purge sweeps; every change goes through the registry.

    Parameters
    ----------
    registry : storage.Registry
    root : storage.DataRoot
    client : distributed.Client
        Shared by every sweep's coordinator thread.
    max_running : int
        Sweeps run at once; later ones wait, queued.
    limits : service.config.Limits
    """

    def __init__(self, registry: Registry, root: DataRoot, client: Client, *,
                 max_running: int, limits):
        self.registry, self.root, self.client = registry, root, client
        self.max_running, self.limits = max_running, limits
        self._lock = threading.Lock()
        self._running: dict[uuid.UUID, _Running] = {}
        self._closed = False
        self._stores: dict[uuid.UUID, ZarrStore] = {}

    def store(self, sweep_id: uuid.UUID) -> ZarrStore:
        """The sweep's result store (whether or not it exists yet).

        One object per sweep, kept for the next request: it holds the opened metadata
        and arrays, which cost some 20 ms to open again.
        """
        with self._lock:
            store = self._stores.pop(sweep_id, None) or ZarrStore(self.root.store_path(sweep_id))
            self._stores[sweep_id] = store  # most recently used last
            while len(self._stores) > _STORES_KEPT:
                self._stores.pop(next(iter(self._stores)))
            return store

    @property
    def running(self) -> int:
        with self._lock:
            return len(self._running)

    def submit(self, document: Mapping[str, Any] | bytes) -> SweepRecord:
        """Validate a sweep file, register it, lay out its store, and queue it.

        ``document`` is the parsed file or its JSON bytes, never a str: ``load_spec``
        would read a str that is not JSON text as a path on this machine.

        Raises
        ------
        workers.spec.SpecError
            Listing every fault, or the limits it exceeds; nothing is registered then.
        """
        if not isinstance(document, (Mapping, bytes)):
            raise TypeError(f"a sweep file as a mapping or bytes, not {type(document).__name__}")
        spec = load_spec(document, limits=self.limits)
        # the file as sent (load_spec has parsed it once already, so this cannot fail)
        sweep = dict(document) if isinstance(document, Mapping) else json.loads(document)
        # The store first: once registered, the sweep may be started by any thread.
        sweep_id = uuid.uuid4()
        self.store(sweep_id).create(template_for(spec, settings_of(spec)))
        try:
            record = self.registry.add(sweep, name=spec.name, sweep_id=sweep_id,
                                       total=len(spec.systems) * len(spec.thetas))
        except BaseException:
            self.root.purge(sweep_id)
            raise
        self._start_queued()
        return self.registry.get(record.id)

    def cancel(self, sweep_id: uuid.UUID) -> SweepRecord:
        """Cancel a queued or running sweep; its finished cells stay stored.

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
        """Cancel the sweep if it has not ended, wait for its coordinator, delete it all."""
        record = self.registry.get(sweep_id)
        if record.status not in TERMINAL:
            self.cancel(sweep_id)
        with self._lock:
            running = self._running.get(sweep_id)
        if running is not None:
            running.thread.join(timeout)
        with self._lock:
            self._stores.pop(sweep_id, None)
        self.root.purge(sweep_id)
        self.registry.delete(sweep_id)

    def resume(self) -> None:
        """Take up the sweeps a previous API left running or queued, oldest first."""
        for record in self.registry.unfinished():
            if record.status == "running":
                self.registry.set_status(record.id, "queued")
        self._start_queued()

    def close(self, timeout: float = 30.0) -> None:
        """Stop coordinating; running sweeps stay "running", for the next start to resume."""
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
            if self._closed:
                return
            free = self.max_running - len(self._running)
            if free <= 0:
                return
            queued = [r for r in self.registry.unfinished()
                      if r.status == "queued" and r.id not in self._running]
            for record in queued[:free]:
                self.registry.set_status(record.id, "running")
                item = _Running(thread=threading.Thread(
                    target=self._coordinate, args=(record,), daemon=True,
                    name=f"voi-sweep-{record.id}"), cancel=threading.Event())
                self._running[record.id] = item
                item.thread.start()

    def _coordinate(self, record: SweepRecord) -> None:
        sweep_id = record.id
        item = self._running[sweep_id]
        try:
            spec = SweepSpec.model_validate(record.sweep)

            def progress(done: int, total: int, failed: int) -> None:
                self.registry.set_progress(sweep_id, done=done, total=total, failed=failed)

            outcome = run(spec, self.store(sweep_id), client=self.client, progress=progress,
                          cancel=item.cancel)
            if not item.stopping:
                for error in outcome.errors[:_MAX_STORED_ERRORS]:
                    self.registry.add_error(sweep_id, error)
                self._finish(sweep_id, outcome.status)
        except Exception as error:  # noqa: BLE001 - the sweep fails with the reason; the API goes on
            _log.exception("sweep %s failed", sweep_id)
            if not item.stopping:
                self.registry.add_error(sweep_id, {"error": f"{type(error).__name__}: {error}"})
                self._finish(sweep_id, "failed")
        finally:
            with self._lock:
                self._running.pop(sweep_id, None)
            self._start_queued()

    def _finish(self, sweep_id: uuid.UUID, status: str) -> None:
        try:
            self.registry.set_status(sweep_id, status)
        except InvalidTransition:
            pass  # a cancel ended the sweep first: that status stands
