"""What the API knows of its Dask cluster, refreshed in the background.

A synchronous ``Client.scheduler_info()`` is a round trip to the scheduler, which can
hang while the scheduler is gone; ``/health`` reads this cached view instead, so it
answers at once whatever the cluster does.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from dask.distributed import Client

__all__ = ["ClusterView", "ClusterWatch"]

STALE_SECONDS = 5.0
"""A view older than this says the scheduler does not answer."""


@dataclass(frozen=True)
class ClusterView:
    scheduler: str | None
    workers: int
    seen: float  # time.monotonic() of the last answer; 0 for never

    @property
    def answering(self) -> bool:
        return self.seen > 0 and time.monotonic() - self.seen < STALE_SECONDS


class ClusterWatch:
    """Polls the scheduler every ``interval`` seconds in a daemon thread."""

    def __init__(self, client: Client, interval: float = 1.0):
        self.client, self.interval = client, interval
        self.view = ClusterView(scheduler=client.scheduler.address, workers=0, seen=0.0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True, name="voi-sweep-cluster")
        self._poll_once()
        self._thread.start()

    def _poll_once(self) -> None:
        try:
            info = self.client.scheduler_info()
        except Exception:  # noqa: BLE001 - an unreachable scheduler is what this reports
            return
        self.view = ClusterView(scheduler=self.client.scheduler.address,
                                workers=len(info.get("workers", {})), seen=time.monotonic())

    def _poll(self) -> None:
        while not self._stop.wait(self.interval):
            self._poll_once()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(self.interval + 5)
