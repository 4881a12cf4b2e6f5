"""The API's defences: the Host names it answers, the token, the page's session, and
the limit on wrong tokens.

- ``TrustedHosts`` refuses a request whose Host is not one of the server's names, so that
  a page on another site cannot reach a server without a token by DNS rebinding (the
  browser would send that site's name). ``Settings.trusted_hosts`` says which names.
- ``same_secret`` is the one comparison of a secret (the token, a session's signature),
  in constant time.
- ``session_cookie`` is what the page keeps once logged in: an expiry and its HMAC
  under the token, never the token. A new token refuses every earlier session.
- ``FailedLogins`` counts the wrong tokens of each client address; past its limit the
  address waits until the oldest of them is a ``window`` old.
"""
from __future__ import annotations

import hashlib
import hmac
import ipaddress
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable

from starlette.datastructures import Headers
from typing import TYPE_CHECKING

from starlette.datastructures import Headers

if TYPE_CHECKING:
    from starlette.types import ASGIApp, Receive, Scope, Send

__all__ = ["LOOPBACK_HOSTS", "SESSION_SECONDS", "TrustedHosts", "host_name", "same_secret",
           "session_cookie", "session_valid", "FailedLogins"]

LOOPBACK_HOSTS = frozenset({"localhost", "127.0.0.1", "::1"})
"""The Host names a server without a token answers, besides VOI_SWEEP_ALLOWED_HOSTS."""

SESSION_SECONDS = 12 * 3600
"""How long the page's session lasts (the cookie's Max-Age, and its signed expiry)."""

_HOST = re.compile(r"(?:\[(?P<ipv6>[0-9A-Fa-f:.]+)\]|(?P<name>[A-Za-z0-9._-]+))(?::[0-9]{1,5})?")


def host_name(header: str | None) -> str | None:
    """The name of a Host header, lower case, without its port or an IPv6 address's
    brackets (``[::1]:8000`` -> ``::1``); None for a malformed or missing one."""
    match = _HOST.fullmatch(header or "")
    if match is None:
        return None
    if match["ipv6"] is not None:
        try:
            return str(ipaddress.IPv6Address(match["ipv6"]))
        except ValueError:
            return None
    return match["name"].lower()


class TrustedHosts:
    """ASGI middleware: 400 (problem+json naming ``header.host``) for a request whose
    Host header is not one of ``names`` (as ``host_name`` gives them)."""

    def __init__(self, app: ASGIApp, names: Iterable[str]):
        self.app = app
        self.names = frozenset(names)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            header = Headers(scope=scope).get("host")
            if host_name(header) not in self.names:
                # here, not above: service.errors loads FastAPI, and the command line
                # reads host names through this module (service.config)
                from service.errors import problem_response

                shown = ", ".join(sorted(self.names))
                reason = (f"{header!r} is not a name of this server ({shown}); add it with "
                          "VOI_SWEEP_ALLOWED_HOSTS or serve --allowed-host")
                await problem_response(None, 400, f"Host: {reason}", [("header.host", reason)])(
                    scope, receive, send)
                return
        await self.app(scope, receive, send)


def same_secret(offered: str, expected: str) -> bool:
    """Whether ``offered`` is ``expected``, in a time that does not tell how much of it
    matched."""
    return hmac.compare_digest(offered.encode(), expected.encode())


def _signature(token: str, expires: int) -> str:
    return hmac.new(token.encode(), f"voi-sweep session until {expires}".encode(),
                    hashlib.sha256).hexdigest()


def session_cookie(token: str, now: float | None = None) -> str:
    """A session of ``SESSION_SECONDS`` from ``now`` (default: the clock):
    ``<expiry, Unix seconds>.<HMAC-SHA256 of it under the token>``."""
    expires = int(time.time() if now is None else now) + SESSION_SECONDS
    return f"{expires}.{_signature(token, expires)}"


def session_valid(cookie: str, token: str, now: float | None = None) -> bool:
    """Whether ``cookie`` is a session that ``token`` signed and that has not expired."""
    expires, _, signature = cookie.partition(".")
    if not (expires.isascii() and expires.isdigit() and len(expires) <= 12):
        return False
    if not same_secret(signature, _signature(token, int(expires))):
        return False
    return int(expires) > (time.time() if now is None else now)


class FailedLogins:
    """The wrong tokens of each client address, and how long an address must wait.

    Parameters
    ----------
    limit : int
        Wrong tokens an address may offer within ``window``; then it waits until the
        oldest of them is ``window`` old.
    window : float
        Seconds.
    clock : callable
        Seconds, monotonic (``time.monotonic``; a fake one in tests).
    addresses : int
        Addresses remembered at most (those whose failures are all older than
        ``window`` are forgotten first), so that many addresses cannot fill memory.
    """

    def __init__(self, limit: int, window: float = 60.0, clock: Callable[[], float] = time.monotonic,
                 addresses: int = 10_000):
        self.limit, self.window, self.clock, self.addresses = limit, window, clock, addresses
        self._failures: dict[str, deque[float]] = {}
        self._lock = threading.Lock()  # the bearer check runs in the thread pool

    def wait(self, address: str) -> float:
        """Seconds until ``address`` may offer a token again; 0 when it may now."""
        with self._lock:
            times = self._failures.get(address)
            if times is None or len(times) < self.limit:
                return 0.0
            return max(0.0, times[0] + self.window - self.clock())

    def fail(self, address: str) -> None:
        """Count a wrong token from ``address``."""
        with self._lock:
            now = self.clock()
            times = self._failures.pop(address, None) or deque(maxlen=self.limit)
            times.append(now)
            self._failures[address] = times  # last: the dict is oldest first
            if len(self._failures) > self.addresses:
                for stale in [a for a, t in self._failures.items() if t[-1] <= now - self.window]:
                    del self._failures[stale]
                while len(self._failures) > self.addresses:
                    del self._failures[next(iter(self._failures))]
