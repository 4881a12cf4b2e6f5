"""/health: liveness, whether the Dask cluster answers, and which API process answered
(needs no token)."""
from __future__ import annotations

import os

from fastapi import APIRouter, Request

from service.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health)
async def health(request: Request) -> Health:
    """Answers from memory, on the event loop, so it stays fast while sweeps run."""
    cluster, sweeps = request.app.state.cluster, request.app.state.sweeps
    view = cluster.view
    # an embedded cluster not started: this process does not coordinate, and needs none
    ready = (view.answering and view.workers) or not cluster.started
    return Health(status="ok" if ready else "degraded",
                  dask={"answering": view.answering, "workers": view.workers,
                        "scheduler": view.scheduler},
                  sweeps={"running": sweeps.running, "max_running": sweeps.max_running},
                  api={"pid": os.getpid(), "coordinating": sweeps.coordinating})
