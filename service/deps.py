"""The API's dependencies, as ``Annotated`` aliases for the routers."""
from __future__ import annotations

import math
import uuid
from typing import Annotated

from fastapi import Depends, Path, Request

from service.config import Settings
from service.errors import NotFound, PayloadTooLarge, TooManyRequests, Unauthorized, UnsupportedMediaType
from service.jobs import Sweeps
from service.reads import Reads
from service.security import same_secret, session_valid
from storage import Registry, ResultStore, SweepRecord

__all__ = ["SESSION_COOKIE", "SettingsDep", "SweepsDep", "RegistryDep", "ReadsDep", "RecordDep",
           "StoreDep", "SweepId", "store_of", "BodyDep", "authorized", "signed_in", "token_is_right",
           "require_token"]

SESSION_COOKIE = "voi_sweep_session"
"""The page's session (``service.security.session_cookie``), set by the login."""


# Dependencies that only look in memory are async: FastAPI runs a sync one in the
# threadpool, a hand-over that costs more than the lookup.

async def _settings(request: Request) -> Settings:
    return request.app.state.settings


async def _sweeps(request: Request) -> Sweeps:
    return request.app.state.sweeps


async def _registry(request: Request) -> Registry:
    return request.app.state.sweeps.registry


async def _reads(request: Request) -> Reads:
    return request.app.state.reads


SettingsDep = Annotated[Settings, Depends(_settings)]
SweepsDep = Annotated[Sweeps, Depends(_sweeps)]
RegistryDep = Annotated[Registry, Depends(_registry)]
ReadsDep = Annotated[Reads, Depends(_reads)]
SweepId = Annotated[uuid.UUID, Path(description="the sweep's id, a UUID")]


def _record(sweep_id: SweepId, request: Request) -> SweepRecord:
    # kept for an ended sweep, and checked against the registry at each read
    return request.app.state.records.get(sweep_id)


RecordDep = Annotated[SweepRecord, Depends(_record)]


def _store(record: RecordDep, sweeps: SweepsDep) -> ResultStore:
    store = sweeps.store(record.id)
    if not store.exists():
        raise NotFound(f"sweep {record.id} has no data yet")
    return store


StoreDep = Annotated[ResultStore, Depends(_store)]


def store_of(request: Request, sweep_id: uuid.UUID) -> tuple[SweepRecord, ResultStore]:
    """What ``RecordDep`` and ``StoreDep`` give, called by a route in its own thread: a
    route that hops to the thread pool once, rather than once per dependency
    (``routes.data.data``).

    Raises
    ------
    storage.SweepNotFound, NotFound
    """
    record = _record(sweep_id, request)
    return record, _store(record, request.app.state.sweeps)


def token_is_right(request: Request, settings: Settings, offered: str) -> bool:
    """Whether ``offered`` is the token. A wrong one counts against the client's address
    (``app.state.failed_logins``).

    Raises
    ------
    TooManyRequests
        While the address has offered too many wrong tokens, whatever it offers now.
    """
    failed = request.app.state.failed_logins
    address = request.client.host if request.client else ""
    wait = failed.wait(address)
    if wait:
        raise TooManyRequests(f"too many wrong tokens from {address}: try again in "
                              f"{math.ceil(wait)} s", retry_after=wait)
    if same_secret(offered, settings.token.get_secret_value()):
        return True
    failed.fail(address)
    return False


def signed_in(request: Request, settings: Settings) -> bool:
    """Whether the request carries an unexpired session of the page, signed by the token."""
    cookie = request.cookies.get(SESSION_COOKIE)
    return (settings.token is not None and cookie is not None
            and session_valid(cookie, settings.token.get_secret_value()))


def authorized(request: Request, settings: Settings) -> bool:
    """Whether the request carries the token as a bearer, or the page's session.

    Raises
    ------
    TooManyRequests
        For a bearer token from an address that offered too many wrong ones.
    """
    if settings.token is None:
        return True
    scheme, _, credentials = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer":
        return token_is_right(request, settings, credentials.strip())
    # a session cannot be guessed (it is signed), so a wrong one is not counted
    return signed_in(request, settings)


async def require_token(request: Request, settings: SettingsDep) -> None:
    """Refuse with 401 unless ``authorized``."""
    if not authorized(request, settings):
        raise Unauthorized("this server needs a token: send 'Authorization: Bearer <token>'")


async def _body(request: Request, settings: SettingsDep) -> bytes:
    # Only JSON: a browser on another site can post a form (text/plain) without asking
    # the user, but not application/json.
    media = request.headers.get("content-type", "").partition(";")[0].strip().lower()
    if media != "application/json":
        raise UnsupportedMediaType(f"a sweep file is sent as application/json, not {media or 'nothing'!r}")
    # refused before it is read whole: by its declared length, else as it streams in
    limit = settings.max_body_bytes
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise PayloadTooLarge(f"the sweep file has {declared} bytes, over the limit of {limit} "
                              "(VOI_SWEEP_MAX_BODY_BYTES)")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise PayloadTooLarge(f"the sweep file has over {limit} bytes, the limit "
                                  "(VOI_SWEEP_MAX_BODY_BYTES)")
        chunks.append(chunk)
    return b"".join(chunks)


BodyDep = Annotated[bytes, Depends(_body)]
