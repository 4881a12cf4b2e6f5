"""The front process of voi-sweep: configuration, the coordinator, the REST API, the
Python client, the command line and the figures.

The public names below load their module on first use, so that the command line starts
without importing FastAPI, Dask and xarray for commands that do not need them.
"""
from __future__ import annotations

import importlib

__all__ = [
    "ApiError",
    "Client",
    "Limits",
    "Settings",
    "Sweep",
    "SweepFailed",
    "SweepOutcome",
    "create_app",
    "run",
]

_HOMES = {
    "ApiError": "service.client",
    "Client": "service.client",
    "Limits": "service.config",
    "Settings": "service.config",
    "Sweep": "service.client",
    "SweepFailed": "service.client",
    "SweepOutcome": "service.outcomes",
    "create_app": "service.app",
    "run": "service.coordinator",
}


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'service' has no attribute {name!r}")
