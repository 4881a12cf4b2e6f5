"""/health: liveness, whether the Dask cluster answers, and which API process answered
(needs no token)."""
from __future__ import annotations

import os

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool

from service.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health)
async def health(request: Request) -> Health:
    """Answers from memory, but for the data root's running sweeps: one count in the
    registry, the same whichever API process answers, read off the event loop."""
    cluster, sweeps = request.app.state.cluster, request.app.state.sweeps
    running = await run_in_threadpool(sweeps.registry.count, status="running")
    view = cluster.view
    # an embedded cluster not started: this process does not coordinate, and needs none
    ready = (view.answering and view.workers) or not cluster.started
    return Health(status="ok" if ready else "degraded",
                  dask={"answering": view.answering, "workers": view.workers,
                        "scheduler": view.scheduler},
                  sweeps={"running": running, "max_running": sweeps.max_running},
                  api={"pid": os.getpid(), "coordinating": sweeps.coordinating, "runs": sweeps.running})
