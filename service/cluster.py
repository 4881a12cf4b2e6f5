"""The connection to a Dask cluster: opened by ``connect``, and for the API watched and
remade in the background.

``connect`` opens a client of the cluster at an address, or of an embedded LocalCluster
(the command line's ``run`` and ``service.coordinator.run`` call it too). ``ClusterWatch`` owns the ``distributed.Client``. A daemon thread polls the scheduler
every ``interval`` seconds and keeps a cached ``ClusterView``. A synchronous
``Client.scheduler_info()`` is a round trip to the scheduler, which can hang while the
scheduler is gone; ``/health`` reads the cached view instead, so it answers at once
whatever the cluster does.

A lost scheduler (killed, restarted, or behind a broken network) cancels every future
of the client. The watch counts each loss in ``losses`` and tells its listeners, so
that the sweeps that were running stop and wait for the cluster to come back. For a
cluster given by address, it also remakes the client when Dask has given up on it, so
that a scheduler started again at the same address is found however late it comes.
The API needs no scheduler to start: until one answers, /health says "degraded" and the
sweeps wait, each for at most ``Sweeps.scheduler_timeout`` seconds.

An embedded cluster (no address given) is started by ``start``, which the process that
coordinates the sweeps calls when it takes the data root's lock: an API process that
only serves reads beside another that coordinates starts no worker processes.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import dask
from dask.distributed import Client, LocalCluster
from dask.system import cpu_count

__all__ = ["ClusterView", "ClusterWatch", "Connection", "connect"]

STALE_SECONDS = 5.0
"""A view older than this says the scheduler does not answer."""

_log = logging.getLogger("voi_sweep.cluster")


def connect(address: str | None = None, workers: int | None = None, timeout: float = 20.0, *,
            lowered: bool = True) -> tuple[Client, bool]:
    """A Dask client of the cluster at ``address`` (waiting up to ``timeout`` seconds for
    it to answer), else of a new embedded LocalCluster, whose workers run at a lower
    priority (``service.worker_priority``) unless ``lowered`` is False: only an API beside
    them needs the cores first.

    Returns
    -------
    client : distributed.Client
    owned : bool
        Whether the cluster was started here (and should be closed by the caller).
    """
    if address:
        return Client(address, timeout=f"{timeout}s"), False
    # A worker takes a task only when its thread is free: a busy or stuck worker then
    # never holds another sweep's tasks while a worker is free (Dask's default, 1.1,
    # queues a second task on a one-thread worker).
    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
        cluster = LocalCluster(
            n_workers=workers or cpu_count(), threads_per_worker=1, processes=True,
            dashboard_address=":0",  # any free port: 8787 may be taken by another cluster
            # what a task needs, imported while the cluster starts rather than by the first
            # task; and the workers yield the cores to this process
            preload=["workers.tasks", *(["service.worker_priority"] if lowered else [])],
        )
    return Client(cluster), True


@dataclass(frozen=True)
class ClusterView:
    scheduler: str | None
    workers: int
    seen: float  # time.monotonic() of the last answer; 0 for never

    @property
    def answering(self) -> bool:
        return self.seen > 0 and time.monotonic() - self.seen < STALE_SECONDS


@dataclass(frozen=True)
class Connection:
    """One live connection of the client to the scheduler.

    ``lost()`` is true once that connection is gone, even if the client has made a new
    one since: the futures made on it have been cancelled by Dask.
    """

    client: Client
    comm: object  # the client's scheduler_comm when the connection was taken

    def lost(self) -> bool:
        return self.client.status != "running" or self.client.scheduler_comm is not self.comm


class ClusterWatch:
    """The Dask client of the API, and a cached view of its cluster.

    Parameters
    ----------
    address : str or None
        The scheduler; None: an embedded LocalCluster of ``workers`` processes, from
        ``start`` on.
    workers : int or None
        Worker processes of the embedded cluster (None: one per core).
    interval : float
        Seconds between two polls of the scheduler.
    connect_timeout : float
        Seconds one attempt to connect to the scheduler may take.
    """

    def __init__(self, address: str | None = None, workers: int | None = None, *,
                 interval: float = 1.0, connect_timeout: float = 10.0):
        self.interval, self.connect_timeout = interval, connect_timeout
        self.losses = 0
        self._listeners: list[Callable[[], None]] = []
        self._changed = threading.Condition()
        self._client: Client | None = None
        self._comm = None
        self._workers = workers
        self._own = address is None  # an embedded cluster, started by start()
        self._cluster = None  # the embedded LocalCluster, once started
        self._starting = threading.Lock()
        self.address = address
        self.view = ClusterView(scheduler=address, workers=0, seen=0.0)
        self._stop = threading.Event()
        self._poll_once()
        self._thread = threading.Thread(target=self._poll, daemon=True, name="voi-sweep-cluster")
        self._thread.start()

    @property
    def embedded(self) -> bool:
        return self._cluster is not None

    @property
    def started(self) -> bool:
        """False only for an embedded cluster not started yet (``start``)."""
        return self.address is not None

    def start(self) -> None:
        """Start the embedded cluster, unless started (or given by address, or closed)."""
        with self._starting:
            if self.started or self._stop.is_set():
                return
            client, _ = connect(None, self._workers)
            self._cluster = client.cluster
            self._adopt(client)
            self.address = client.scheduler.address
        self._poll_once()

    def on_loss(self, listener: Callable[[], None]) -> None:
        """Call ``listener()`` (from the watch's thread) each time the scheduler is lost."""
        self._listeners.append(listener)

    def connection(self, timeout: float) -> Connection | None:
        """The live connection, waiting up to ``timeout`` seconds for one; None if none came."""
        end = time.monotonic() + timeout
        with self._changed:
            while True:
                client = self._client
                if client is not None and client.status == "running" \
                        and client.scheduler_comm is not None:
                    return Connection(client, client.scheduler_comm)
                left = end - time.monotonic()
                if left <= 0 or self._stop.is_set():
                    return None
                self._changed.wait(min(left, self.interval))

    def _adopt(self, client: Client) -> None:
        with self._changed:
            self._client, self._comm = client, client.scheduler_comm
            self._changed.notify_all()

    def _check_connection(self) -> None:
        """Count a lost connection once, and remake a client Dask has closed."""
        client = self._client
        if client is not None and self._comm is not None and (
                client.status != "running" or client.scheduler_comm is not self._comm):
            self._comm = None
            self.losses += 1
            _log.warning("lost the Dask scheduler at %s", self.address)
            for listener in self._listeners:
                try:
                    listener()
                except Exception:  # noqa: BLE001 - one listener's fault stops no other
                    _log.exception("a listener of the cluster failed")
        if client is not None and client.status == "running" and self._comm is None \
                and client.scheduler_comm is not None:
            _log.warning("connected again to the Dask scheduler at %s", self.address)
            self._adopt(client)  # Dask reconnected this client by itself
        elif (client is None or client.status in ("closed", "closing")) and not self._own:
            try:
                # the default client: the coordinator's as_completed takes its loop from it
                fresh = Client(self.address, timeout=f"{self.connect_timeout}s")
            except (OSError, TimeoutError) as error:
                _log.debug("no Dask scheduler at %s yet: %s", self.address, error)
                return
            if client is not None:
                _close_quietly(client)
            _log.warning("connected to the Dask scheduler at %s", self.address)
            self._adopt(fresh)

    def _poll_once(self) -> None:
        self._check_connection()
        client = self._client
        if client is None or client.status != "running":
            return
        try:
            info = client.scheduler_info()
        except Exception:  # noqa: BLE001 - an unreachable scheduler is what this reports
            return
        self.view = ClusterView(scheduler=self.address, workers=len(info.get("workers", {})),
                                seen=time.monotonic())

    def _poll(self) -> None:
        while not self._stop.wait(self.interval):
            try:
                self._poll_once()
            except Exception:  # noqa: BLE001 - the watch must outlive any one poll
                _log.exception("polling the Dask cluster failed")

    def close(self) -> None:
        """Stop watching; close the client, and the embedded cluster if started here."""
        self._stop.set()
        with self._changed:
            self._changed.notify_all()
        self._thread.join(self.interval + self.connect_timeout + 5)
        with self._starting:  # a start under way ends first, and its cluster is closed here
            if self._client is not None:
                _close_quietly(self._client)
            if self._cluster is not None:
                self._cluster.close()


def _close_quietly(client: Client) -> None:
    try:
        client.close(timeout=5)
    except Exception:  # noqa: BLE001 - a client of a dead scheduler may fail to close
        pass
