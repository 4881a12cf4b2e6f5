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
    view = request.app.state.cluster.view
    sweeps = request.app.state.sweeps
    return Health(status="ok" if view.answering and view.workers else "degraded",
                  dask={"answering": view.answering, "workers": view.workers,
                        "scheduler": view.scheduler},
                  sweeps={"running": sweeps.running, "max_running": sweeps.max_running},
                  api={"pid": os.getpid(), "coordinating": sweeps.coordinating})
