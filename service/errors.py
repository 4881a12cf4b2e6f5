"""Problem details (RFC 9457) for every error the API answers, and the map to them.

Each typed error of the packages maps to one HTTP status here, in one place:

| error | status |
|---|---|
| ``service.sweepfile.SpecError`` (an invalid sweep file, or one over a limit) | 422 |
| other ``workers.errors.WorkersError`` | 422 |
| ``storage.errors.SweepNotFound`` | 404 |
| ``storage.errors.PathError`` | 404 |
| ``storage.errors.InvalidTransition`` | 409 |
| ``ServiceError`` subclasses | their own ``status`` (and ``headers``) |
| request validation (FastAPI) | 422 |
| anything raised by a read of a sweep that a purge is deleting, or deleted | 404 |

Anything else is a defect: 500, with no detail beyond its type.
"""
from __future__ import annotations

import logging
import math
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException
from starlette.routing import Match

from storage.errors import InvalidTransition, PathError, StorageError, SweepNotFound
from workers.errors import WorkersError
from service.sweepfile import SpecError

__all__ = ["ServiceError", "NotFound", "Unauthorized", "TooManyRequests", "PayloadTooLarge", "Conflict", "InsufficientStorage",
           "UnsupportedMediaType", "InvalidRequest", "Problem", "FieldFault", "problem_response", "install"]

PROBLEM_JSON = "application/problem+json"
_log = logging.getLogger("voi_sweep.api")


class ServiceError(Exception):
    """Base class of the service's own errors; ``status`` is the HTTP status.

    Parameters
    ----------
    detail : str
    errors : list of (field, reason), optional
        The fields at fault, when there are any.
    """

    status = 500

    def __init__(self, detail: str, errors: list[tuple[str, str]] | None = None):
        super().__init__(detail)
        self.detail = detail
        self.errors = list(errors or [])

    @property
    def headers(self) -> dict[str, str]:
        """Headers the answer carries besides the problem document."""
        return {}


class NotFound(ServiceError):
    status = 404


class Unauthorized(ServiceError):
    status = 401

    @property
    def headers(self) -> dict[str, str]:
        return {"WWW-Authenticate": "Bearer"}


class TooManyRequests(ServiceError):
    """Too many wrong tokens from the client's address (``service.security.FailedLogins``).

    Parameters
    ----------
    detail : str
    retry_after : float
        Seconds until the address may offer a token again (the Retry-After header).
    """

    status = 429

    def __init__(self, detail: str, retry_after: float):
        super().__init__(detail)
        self.retry_after = retry_after

    @property
    def headers(self) -> dict[str, str]:
        return {"Retry-After": str(math.ceil(self.retry_after))}


class PayloadTooLarge(ServiceError):
    status = 413


class Conflict(ServiceError):
    status = 409


class UnsupportedMediaType(ServiceError):
    status = 415


class InsufficientStorage(ServiceError):
    """The data disk is full: nothing of the request was kept (RFC 4918's 507)."""

    status = 507


class InvalidRequest(ServiceError):
    """A request whose parameters are refused; ``errors`` names each."""

    status = 422


class FieldFault(BaseModel):
    """One fault: where (``systems[1].W``, ``query.theta``) and why."""

    field: str
    reason: str


class Problem(BaseModel):
    """An RFC 9457 problem document."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str
    instance: str | None = None
    errors: list[FieldFault] = []


def problem_response(request: Request | None, status: int, detail: str,
                     errors: list[tuple[str, str]] | None = None,
                     headers: dict[str, str] | None = None) -> JSONResponse:
    """A ``application/problem+json`` response."""
    body = Problem(
        title=HTTPStatus(status).phrase, status=status, detail=detail,
        instance=None if request is None else request.url.path,
        errors=[FieldFault(field=f, reason=r) for f, r in errors or []],
    )
    return JSONResponse(body.model_dump(), status_code=status, media_type=PROBLEM_JSON,
                        headers=headers)


def _classify(error: Exception) -> tuple[int, list[tuple[str, str]]]:
    if isinstance(error, ServiceError):
        return error.status, error.errors
    if isinstance(error, SpecError):
        return 422, [(fault.location or "body", fault.reason) for fault in error.faults]
    if isinstance(error, WorkersError):
        return 422, []
    if isinstance(error, (SweepNotFound, PathError)):
        return 404, []
    if isinstance(error, InvalidTransition):
        return 409, []
    if isinstance(error, StorageError):
        return 409, []
    raise TypeError(f"not a known error class: {type(error).__name__}")


def _location(loc: tuple[Any, ...]) -> str:
    return ".".join(str(part) for part in loc)


def _leaf_routes(routes):
    """The routes themselves, out of the routers FastAPI keeps included routers in."""
    for route in routes:
        included = getattr(route, "original_router", None)
        if included is not None:
            yield from _leaf_routes(included.routes)
        else:
            yield route


def _allowed_methods(request: Request) -> set[str]:
    methods = set()
    for route in _leaf_routes(request.app.router.routes):
        match, _ = route.matches({**request.scope, "method": "GET"})
        if match != Match.NONE and getattr(route, "methods", None):
            methods |= route.methods
    return methods


def _purged(request: Request) -> bool:
    """Whether the request's sweep is gone, or going: no longer registered, or its
    directory renamed aside by a purge (``storage.paths.DataRoot.purge``)."""
    sweep_id = request.path_params.get("sweep_id")
    sweeps = getattr(request.app.state, "sweeps", None)
    if sweep_id is None or sweeps is None:
        return False
    try:
        sweeps.registry.get(sweep_id)
        return not sweeps.root.remote and not sweeps.root.sweep_dir(sweep_id).is_dir()
    except (SweepNotFound, PathError, ValueError):
        return True
    except Exception:  # noqa: BLE001 - the defect stands as it is
        return False


def install(app: FastAPI) -> None:
    """Answer every error of ``app`` as problem+json."""

    async def known(request: Request, error: Exception) -> JSONResponse:
        status, errors = _classify(error)
        detail = error.detail if isinstance(error, ServiceError) else str(error)
        if isinstance(error, SpecError):
            detail = "; ".join(map(str, error.faults))  # one line; each fault is in errors too
        headers = error.headers if isinstance(error, ServiceError) else None
        return problem_response(request, status, detail, errors, headers)

    async def invalid(request: Request, error: RequestValidationError) -> JSONResponse:
        errors = [(_location(item["loc"]), item["msg"]) for item in error.errors()]
        detail = "; ".join(f"{field}: {reason}" for field, reason in errors)
        return problem_response(request, 422, detail, errors)

    async def http(request: Request, error: HTTPException) -> JSONResponse:
        detail = error.detail if isinstance(error.detail, str) else HTTPStatus(error.status_code).phrase
        headers = dict(error.headers or {})
        if error.status_code == 405:
            # Starlette names only the first route that matched the path; list them all
            headers["Allow"] = ", ".join(sorted(_allowed_methods(request)))
        return problem_response(request, error.status_code, detail, headers=headers)

    async def defect(request: Request, error: Exception) -> JSONResponse:
        if _purged(request):
            # a read that raced a purge of its sweep: its files went from under it
            return problem_response(request, 404, "the sweep was purged (its data is deleted)")
        _log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response(request, 500, f"internal error ({type(error).__name__})")

    for error_class in (ServiceError, WorkersError, StorageError):
        app.add_exception_handler(error_class, known)
    app.add_exception_handler(RequestValidationError, invalid)
    app.add_exception_handler(HTTPException, http)
    app.add_exception_handler(Exception, defect)
