"""The FastAPI application: ``create_app(settings)`` (``service.server`` serves it).

The lifespan opens the registry and the Dask client (an embedded LocalCluster unless
``settings.scheduler`` names one; a named scheduler need not answer yet). If it gets the
data root's lock (in the registry's local folder, which for a data root at a URL is apart
from it), this process coordinates: it takes up the sweeps a previous coordinator left
running or queued. Else another API process of the root coordinates, and this one takes
over when that one ends (``service.jobs``); its embedded LocalCluster, if it has one, is
started only then. Routers go per resource: sweeps, data, plots, docs, pages and health.
Every answer names the process that gave it (``X-Voi-Sweep-Process``: its pid).

When a token is set, every route but /health and the login needs it (the pages ask for
it with the login form). ``service.security.TrustedHosts`` refuses Host names that are
not the server's (``Settings.trusted_hosts``).
"""
from __future__ import annotations

import logging
import os
from contextlib import asynccontextmanager

from fastapi import Depends, FastAPI
from fastapi.openapi.utils import get_openapi

from service import errors
from service.cluster import ClusterWatch
from service.config import Settings
from service.coordinator import _package_version  # and with it Dask, before the first sweep
from service.deps import require_token
from service.jobs import DataRootLock, Sweeps
from service.reads import Reads, Records
from service.routes import data, docs, health, pages, plots, sweeps
from service.routes.sweeps import _problems
from service.security import FailedLogins, TrustedHosts
from storage import DataRoot, Registry
from service.sweepfile import SweepSpec

__all__ = ["create_app"]

_log = logging.getLogger("voi_sweep.api")


def create_app(settings: Settings | None = None) -> FastAPI:
    """The voi-sweep API for ``settings`` (default: read from the environment)."""
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        root = DataRoot(settings.data, registry=settings.registry_folder)
        lock = DataRootLock(root.registry_dir)
        registry = Registry(root.registry_path)
        cluster = ClusterWatch(settings.scheduler, settings.workers)
        try:
            app.state.cluster = cluster
            app.state.records = Records(registry)
            app.state.reads = Reads(settings.read_cache_bytes)
            app.state.sweeps = Sweeps(registry, root, cluster,
                                      max_running=settings.max_running, limits=settings.limits,
                                      scheduler_timeout=settings.scheduler_timeout,
                                      cell_seconds=settings.cell_seconds)
            app.state.sweeps.coordinate(lock)
            _log.info("voi-sweep API process %d: data %s, Dask %s, coordinating: %s", os.getpid(),
                      root.root, cluster.address, app.state.sweeps.coordinating)
            yield
        finally:
            if hasattr(app.state, "sweeps"):
                app.state.sweeps.close()
            cluster.close()
            lock.release()  # after its sweeps stopped: another process may take them up

    app = FastAPI(
        title="voi-sweep",
        summary="Value-of-information scheduling sweeps: value iteration and Monte Carlo on Dask, "
                "results in Zarr.",
        version=_version(),
        lifespan=lifespan,
        openapi_url=None, docs_url=None, redoc_url=None,  # served by routes.docs, secured
    )
    app.state.settings = settings
    app.state.failed_logins = FailedLogins(settings.max_failed_logins)
    errors.install(app)
    app.add_middleware(_HeadAsGet)
    app.add_middleware(_ProcessHeader)
    if settings.trusted_hosts is not None:
        app.add_middleware(TrustedHosts, names=settings.trusted_hosts)
    secured = [Depends(require_token)]
    app.include_router(health.router)
    for module in (sweeps, data, plots, docs):
        # 429: too many wrong bearer tokens from the client's address
        app.include_router(module.router, dependencies=secured, responses=_problems(429))
    app.include_router(pages.router)  # the pages ask for the token with a login form
    app.openapi = lambda: _openapi(app)
    return app


class _ProcessHeader:
    """Adds ``X-Voi-Sweep-Process: <pid>`` to every answer: with several API processes on
    one port, it says which one answered (pure ASGI: a few microseconds a request)."""

    def __init__(self, app):
        self.app = app
        self.header = (b"x-voi-sweep-process", str(os.getpid()).encode())

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_named(message):
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", ()), self.header]
            await send(message)

        await self.app(scope, receive, send_named)


class _HeadAsGet:
    """Answers HEAD on every GET route as GET would, headers only (RFC 9110 section 9.3.2):
    FastAPI routes GET alone, so HEAD got a 405 (pure ASGI)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] != "HEAD":
            return await self.app(scope, receive, send)

        async def send_headers(message):
            if message["type"] == "http.response.body":
                message = {**message, "body": b""}
            await send(message)

        await self.app({**scope, "method": "GET"}, receive, send_headers)


def _version() -> str:
    return _package_version()


def _openapi(app: FastAPI) -> dict:
    """FastAPI's schema, with the sweep file's definitions among the components."""
    if app.openapi_schema is None:
        schema = get_openapi(title=app.title, version=app.version, summary=app.summary,
                             routes=app.routes)
        definitions = SweepSpec.model_json_schema(ref_template="#/components/schemas/{model}")
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        components.update(definitions.pop("$defs", {}))
        app.openapi_schema = schema
    return app.openapi_schema
