"""The Python client of the voi-sweep API (docs/service.md, "The Python client").

    from service.client import Client

    with Client("http://127.0.0.1:8000", token=None) as client:
        sweep = client.submit("examples/paper.json")    # a path, a dict or JSON text
        sweep.wait()                                     # progress bar; SweepFailed if it failed
        ds = sweep.dataset()                             # lazy, over the Zarr route
        sweep.plot("tradeoff", "tradeoff.png")

Every refusal of the server is raised as a subclass of ``ApiError`` that carries the
problem details (RFC 9457) of the answer; a server that cannot be reached raises
``Unreachable``. Idempotent requests (GET, HEAD) are retried, with a short backoff, on
connection errors, read timeouts and 502, 503 and 504. Any other request is retried
only when the connection could not be opened, so before anything was sent: a sweep is
never submitted twice.
"""
from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx

from service.terminal import printable

if TYPE_CHECKING:
    import xarray

__all__ = [
    "Client", "Sweep", "SweepList",
    "ApiError", "Unauthorized", "NotFound", "Conflict", "TooLarge", "InvalidRequest",
    "ServerError", "Unreachable", "SweepFailed",
]

_IDEMPOTENT = ("GET", "HEAD")
_RETRY_STATUSES = (502, 503, 504)
_MAX_BACKOFF = 2.0
"""Seconds: the longest wait between two attempts (a Retry-After is capped by it too)."""


class ApiError(Exception):
    """The server refused a request, or could not be asked.

    ``str(error)`` is one line: the fields at fault joined by "; ", else the detail.

    Attributes
    ----------
    status : int or None
        The HTTP status; None when no answer came (``Unreachable``).
    problem : dict
        The problem document as sent (``type``, ``title``, ``status``, ``detail``,
        ``instance``, ``errors``), or one made up from a response that had none.
    detail : str
    errors : list of (str, str)
        ``(field, reason)`` per fault, e.g. ``("systems[0].W", "not symmetric")``.
    """

    status: int | None = None

    def __init__(self, problem: Mapping[str, Any], status: int | None = None):
        self.problem = dict(problem)
        if status is not None:
            self.status = status
        self.detail = str(self.problem.get("detail") or self.problem.get("title") or "")
        self.errors = [(str(item.get("field", "")), str(item.get("reason", "")))
                       for item in self.problem.get("errors") or [] if isinstance(item, Mapping)]
        super().__init__(self._line())

    def _line(self) -> str:
        if self.errors:
            return "; ".join(f"{field}: {reason}" if field else reason for field, reason in self.errors)
        return "; ".join(line.strip() for line in self.detail.splitlines() if line.strip())

    def __repr__(self) -> str:
        return f"{type(self).__name__}(status={self.status}, {str(self)!r})"


class Unauthorized(ApiError):
    """401: the server needs a token and the request had none, or a wrong one."""

    status = 401


class NotFound(ApiError):
    """404: no such sweep, no data yet, or no such key of its store."""

    status = 404


class Conflict(ApiError):
    """409: e.g. cancelling a sweep that has already ended."""

    status = 409


class TooLarge(ApiError):
    """413: the sweep file is over the server's VOI_SWEEP_MAX_BODY_BYTES."""

    status = 413


class InvalidRequest(ApiError):
    """422: an invalid sweep file (``errors`` names each fault, ``systems[0].W``), a sweep
    over the server's limits, or a refused parameter (``query.theta``, ``path.sweep_id``)."""

    status = 422


class ServerError(ApiError):
    """5xx: a defect or an outage of the server (after the retries, for a GET)."""

    status = 500


class Unreachable(ApiError):
    """No answer: the connection failed or timed out (after the retries, for a GET)."""

    status = None


class SweepFailed(Exception):
    """``Sweep.wait`` saw the sweep end without succeeding (failed or cancelled).

    Attributes
    ----------
    record : dict
        The sweep's final record (``status``, ``progress``, ``errors``, ...).
    """

    def __init__(self, record: Mapping[str, Any]):
        self.record = dict(record)
        progress = self.record.get("progress") or {}
        message = (f"sweep {self.record.get('id')} {self.record.get('status')}: "
                   f"{progress.get('done', '?')}/{progress.get('total', '?')} cells done, "
                   f"{progress.get('failed', '?')} failed")
        errors = self.record.get("errors") or []
        if self.record.get("error"):  # the server's one line: how many cells failed, and why
            message += f"; {self.record['error']}"
        elif errors:
            first = errors[0].get("error", errors[0]) if isinstance(errors[0], Mapping) else errors[0]
            message += f"; first error: {str(first).strip().splitlines()[0] if str(first).strip() else '?'}"
        super().__init__(message)


_BY_STATUS = {cls.status: cls for cls in (Unauthorized, NotFound, Conflict, TooLarge, InvalidRequest)}


def _error_of(response: httpx.Response) -> ApiError:
    """The typed error of a response with a 4xx or 5xx status."""
    status = response.status_code
    problem: Any = None
    if "json" in response.headers.get("content-type", ""):
        try:
            problem = response.json()
        except ValueError:
            problem = None
    if not isinstance(problem, Mapping):
        text = response.text.strip()
        problem = {"type": "about:blank", "title": response.reason_phrase, "status": status,
                   "detail": text[:500] if text else response.reason_phrase, "errors": []}
    if status >= 500:
        return ServerError(problem, status)
    return _BY_STATUS.get(status, ApiError)(problem, status)


class SweepList(list):
    """One page of ``Client.sweeps``: a list of ``Sweep``, newest first.

    Attributes
    ----------
    total : int
        Sweeps on the server that match the filter (all pages).
    limit, offset : int
        This page's size limit and position.
    """

    def __init__(self, sweeps, *, total: int, limit: int, offset: int):
        super().__init__(sweeps)
        self.total, self.limit, self.offset = total, limit, offset


class Client:
    """A connection to a voi-sweep API.

    Parameters
    ----------
    url : str
        The API's root, e.g. ``http://127.0.0.1:8000``.
    token : str, optional
        Sent as ``Authorization: Bearer <token>`` (the server's VOI_SWEEP_TOKEN).
    timeout : float
        Seconds for each of connecting, reading and writing one request.
    retries : int
        How many times a GET or HEAD is sent again after a connection error, a timeout
        or a 502, 503 or 504 (and any request after a failed connect).
    transport : httpx.BaseTransport, optional
        Replaces the network (e.g. an ``httpx.MockTransport`` in tests).

    Notes
    -----
    Close it with ``close()``, or use it as a context manager.
    """

    def __init__(self, url: str, token: str | None = None, timeout: float = 30.0,
                 retries: int = 3, *, transport: httpx.BaseTransport | None = None):
        if retries < 0:
            raise ValueError(f"retries: must be >= 0, not {retries}")
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = timeout
        self.retries = retries
        headers = {"Accept": "application/json, application/problem+json;q=0.9, */*;q=0.1"}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        self._http = httpx.Client(base_url=self.url, headers=headers,
                                  timeout=httpx.Timeout(timeout), transport=transport)

    # -- life -------------------------------------------------------------------------

    def close(self) -> None:
        """Close the connections."""
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Client({self.url!r})"

    # -- requests ---------------------------------------------------------------------

    def _request(self, method: str, path: str, *, params=None, content: bytes | None = None,
                 headers: Mapping[str, str] | None = None, into: Path | None = None) -> httpx.Response:
        """Send a request, retrying what may be retried; raise the typed error of a refusal.

        With ``into``, the body is streamed into that file instead of being read.
        """
        idempotent = method in _IDEMPOTENT
        attempts = 1 + self.retries
        for attempt in range(attempts):
            last = attempt == attempts - 1
            try:
                request = self._http.build_request(method, path, params=params, content=content,
                                                   headers=headers)
                response = self._http.send(request, stream=into is not None)
                try:
                    if response.status_code in _RETRY_STATUSES and idempotent and not last:
                        time.sleep(self._backoff(attempt, response))
                        continue
                    if response.is_error:
                        response.read()
                        raise _error_of(response)
                    if into is not None:
                        _stream_into(response, into)
                    return response
                finally:
                    if into is not None:
                        response.close()
            except (httpx.ConnectError, httpx.ConnectTimeout) as error:
                # nothing was sent: any request may go again
                if last:
                    raise self._unreachable(error, method) from error
            except (httpx.TimeoutException, httpx.NetworkError, httpx.RemoteProtocolError) as error:
                if last or not idempotent:
                    raise self._unreachable(error, method) from error
            time.sleep(self._backoff(attempt))
        raise AssertionError("unreachable")  # the loop returns or raises

    @staticmethod
    def _backoff(attempt: int, response: httpx.Response | None = None) -> float:
        delay = 0.1 * 2 ** attempt
        if response is not None:
            after = response.headers.get("retry-after", "")
            if after.replace(".", "", 1).isdigit():
                delay = float(after)
        return min(delay, _MAX_BACKOFF)

    def _unreachable(self, error: httpx.TransportError, method: str) -> Unreachable:
        if isinstance(error, (httpx.ConnectError, httpx.ConnectTimeout)):
            detail = f"cannot reach {self.url}: {str(error) or type(error).__name__}"
        else:
            reason = (f"no answer in {self.timeout:g} s" if isinstance(error, httpx.TimeoutException)
                      else str(error) or type(error).__name__)
            detail = f"no answer from {self.url}: {reason}"
            if method not in _IDEMPOTENT:
                detail += f" (the server may have acted on the {method})"
        return Unreachable({"title": "Unreachable", "detail": detail})

    def _json(self, method: str, path: str, **kwargs) -> Any:
        return self._request(method, path, **kwargs).json()

    # -- the API ----------------------------------------------------------------------

    def submit(self, source: str | os.PathLike | Mapping[str, Any] | bytes) -> Sweep:
        """Submit a sweep file; the server validates it before anything runs.

        Parameters
        ----------
        source : str, os.PathLike, Mapping or bytes
            A path to a JSON file, JSON text (a str starting with ``{``), or the
            parsed document.

        Returns
        -------
        Sweep
            The queued sweep; ``Sweep.record`` holds the record of the submission.

        Raises
        ------
        FileNotFoundError
            If ``source`` names a file that does not exist.
        InvalidRequest
            422, with a ``(field, reason)`` per fault of the file, e.g.
            ``("systems[0].W", "not symmetric")``, or the limits it exceeds.
        TooLarge
            413, a file over the server's size limit.
        """
        body = _body_of(source)
        response = self._request("POST", "/sweeps", content=body,
                                 headers={"Content-Type": "application/json"})
        record = response.json()
        return Sweep(self, record["id"], record)

    def sweep(self, sweep_id: str) -> Sweep:
        """The sweep with this id, its record fetched (``NotFound`` if there is none)."""
        sweep = Sweep(self, str(sweep_id))
        sweep.status()
        return sweep

    def sweeps(self, status: str | None = None, limit: int = 50, offset: int = 0) -> SweepList:
        """One page of the server's sweeps, newest first.

        Parameters
        ----------
        status : {"queued", "running", "succeeded", "failed", "cancelled"}, optional
            Only sweeps with this status.
        limit : int
            At most this many (1..1000).
        offset : int
            Skip this many first.

        Returns
        -------
        SweepList
            A list of ``Sweep``; each one's ``record`` holds its summary as listed
            (everything but the sweep file; ``status()`` fetches the full record).
            ``.total`` counts every matching sweep, for paging on.
        """
        params: dict[str, Any] = {"limit": limit, "offset": offset}
        if status is not None:
            params["status"] = status
        page = self._json("GET", "/sweeps", params=params)
        return SweepList([Sweep(self, item["id"], item) for item in page["sweeps"]],
                         total=page["total"], limit=page["limit"], offset=page["offset"])

    def health(self) -> dict[str, Any]:
        """The server's /health: ``status`` ("ok" or "degraded"), ``dask``, ``sweeps``."""
        return self._json("GET", "/health")


def _body_of(source: Any) -> bytes:
    if isinstance(source, Mapping):
        return json.dumps(source, allow_nan=False).encode()
    if isinstance(source, (bytes, bytearray)):
        return bytes(source)
    if isinstance(source, str) and source.lstrip().startswith("{"):
        return source.encode()
    if isinstance(source, (str, os.PathLike)):
        # sent as it is: the server alone judges the file, JSON syntax included
        return Path(source).read_bytes()
    raise TypeError(f"source: a path, a mapping, JSON text or bytes, not {type(source).__name__}")


def _stream_into(response: httpx.Response, path: Path) -> None:
    partial = path.with_name(path.name + ".part")
    try:
        with open(partial, "wb") as file:
            for chunk in response.iter_bytes():
                file.write(chunk)
        os.replace(partial, path)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise


class Sweep:
    """One sweep on the server.

    Parameters
    ----------
    client : Client
    sweep_id : str
    record : dict, optional
        The record as last seen.

    Attributes
    ----------
    id : str
    record : dict or None
        The record as last fetched (by ``status``, ``wait``, ``cancel``, or the call
        that made this object); None before any.
    """

    def __init__(self, client: Client, sweep_id: str, record: Mapping[str, Any] | None = None):
        self.client = client
        self.id = str(sweep_id)
        self.record = None if record is None else dict(record)

    def __repr__(self) -> str:
        status = self.record.get("status") if self.record else "?"
        return f"Sweep({self.id!r}, status={status!r})"

    @property
    def _route(self) -> str:
        return f"/sweeps/{self.id}"

    def status(self) -> dict[str, Any]:
        """The sweep's record, fetched now.

        Returns
        -------
        dict
            ``id``, ``name``, ``status`` (queued, running, succeeded, failed or
            cancelled), ``progress`` (``done``, ``total``, ``failed`` cells),
            ``created_at``, ``started_at``, ``finished_at``, ``seconds``, ``errors``
            and ``sweep`` (the file as sent).
        """
        self.record = self.client._json("GET", self._route)
        return self.record

    def wait(self, progress: bool = True, poll: float = 0.5, timeout: float | None = None) -> dict[str, Any]:
        """Wait for the sweep to end.

        Parameters
        ----------
        progress : bool
            Show a progress bar (on stderr): cells finished of the total, and the
            failed count. While the sweep is queued the bar says so; its clock and
            rate start when the sweep runs.
        poll : float
            Seconds between two looks at the sweep's status.
        timeout : float, optional
            Give up after this many seconds (``TimeoutError``); None waits for ever.

        Returns
        -------
        dict
            The final record, of a sweep that succeeded.

        Raises
        ------
        SweepFailed
            If the sweep failed or was cancelled; ``.record`` holds its final record.
        TimeoutError
            If ``timeout`` passed first.
        """
        from tqdm import tqdm

        from storage.registry import TERMINAL

        deadline = None if timeout is None else time.monotonic() + timeout
        record = self.status()
        name = printable(record.get("name") or self.id[:8])
        bar = tqdm(total=record["progress"]["total"], desc=name, unit="cell", disable=not progress,
                   leave=True)
        running = False
        try:
            while True:
                counts = record["progress"]
                cells = counts["done"] + counts["failed"]
                if record["status"] == "queued":
                    running = False
                    bar.set_description(f"{name} (queued)", refresh=False)
                elif record["status"] == "running" and not running:
                    # The clock and the rate start when the sweep runs: time in the queue is
                    # not compute time, and cells done before (a resumed sweep's) not this run's.
                    running = True
                    bar.set_description(name, refresh=False)
                    bar.reset(total=counts["total"])
                    bar.initial = cells
                bar.total = counts["total"]
                bar.n = cells
                bar.set_postfix(failed=counts["failed"], status=record["status"], refresh=False)
                bar.refresh()
                if record["status"] in TERMINAL:
                    break
                if deadline is not None and time.monotonic() >= deadline:
                    raise TimeoutError(f"sweep {self.id} still {record['status']} after {timeout:g} s")
                time.sleep(poll if deadline is None else max(0.0, min(poll, deadline - time.monotonic())))
                record = self.status()
        finally:
            bar.close()
        if record["status"] != "succeeded":
            raise SweepFailed(record)
        return record

    def cancel(self, purge: bool = False) -> dict[str, Any] | None:
        """Cancel the sweep if it is queued or running; its finished cells stay stored.

        Parameters
        ----------
        purge : bool
            Also delete the sweep and all its data (whatever its status).

        Returns
        -------
        dict or None
            The cancelled sweep's record; None when purged.

        Raises
        ------
        Conflict
            Without ``purge``, if the sweep has already ended.
        """
        if purge:
            self.client._request("DELETE", self._route, params={"purge": "true"})
            self.record = None
            return None
        self.record = self.client._json("DELETE", self._route)
        return self.record

    def dataset(self, **open_kwargs) -> xarray.Dataset:
        """The sweep's results, opened lazily over the Zarr route (during the sweep too).

        Parameters
        ----------
        **open_kwargs
            Passed on to ``xarray.open_zarr`` (e.g. ``chunks``).

        Returns
        -------
        xarray.Dataset
            Cells not yet done hold fill values (NaN). The plant parameters of the
            sweep's templates are indexed (``storage.dataset.index_parameters``), so
            ``ds.J_opt.sel(a=1.3, theta=0.5)`` selects by value. Systems of different
            sizes are padded to the largest; ``storage.dataset.unpadded`` gives one
            system's selection in its own shape.

        Raises
        ------
        NotFound
            If the sweep is unknown or has no data yet.
        Unauthorized
            If the server needs a token and the client's is missing or wrong.
        """
        import xarray as xr

        from storage.dataset import index_parameters

        # asked here first, so that a wrong token or id raises its typed error, not aiohttp's
        self.client._request("HEAD", f"{self._route}/zarr/zarr.json")
        storage_options: dict[str, Any] = {}
        if self.client.token:
            # fsspec's HTTPFileSystem passes its extra options to every aiohttp request
            storage_options["headers"] = {"Authorization": f"Bearer {self.client.token}"}
        return index_parameters(xr.open_zarr(
            f"{self.client.url}{self._route}/zarr", zarr_format=3, consolidated=True,
            storage_options=storage_options, **open_kwargs))

    def select(self, variable: str, **labels) -> xarray.DataArray:
        """One variable's values, selected on the server.

        Parameters
        ----------
        variable : str
            E.g. ``"J_opt"``, ``"cost"``, ``"h"``.
        **labels
            ``system`` and ``policy`` by label, ``theta`` (``rate`` in a sweep by rate),
            ``budget`` and the joint law's plane (``joint_s1``, ``joint_s2``, in noise
            sd) by nearest value, ``slots`` by its value, the other dims (``k``,
            ``row``, ``col``, ``g0``..) by position; a list selects several.
            A plant parameter of the sweep's templates (``a=1.3``) selects the systems
            whose value is nearest, as theta does.

        Returns
        -------
        xarray.DataArray
            Cells not done are NaN. A dim selected by one value is dropped and kept as
            a scalar coordinate, as ``DataArray.sel`` does. One system selected comes in
            its own shape (the server drops the padding of larger systems).
        """
        import numpy as np
        import xarray as xr

        params = {name: np.ravel(value).tolist() if np.ndim(value) else value
                  for name, value in labels.items()}
        answer = self.client._json("GET", f"{self._route}/data/{variable}", params=params)
        dims = tuple(answer["dims"])
        values = _array(answer["values"])
        coords: dict[str, Any] = {}
        coord_dims = answer.get("coord_dims") or {}
        for name, value in answer["coords"].items():
            if name in dims:
                coords[name] = (name, _array(value))
            elif name in coord_dims:
                # a plant parameter along system, or a scalar left by the selection
                along = tuple(coord_dims[name])
                coords[name] = (along, _array(value)) if along else (np.nan if value is None else value)
            elif not isinstance(value, list):
                coords[name] = np.nan if value is None else value
            else:
                # a non-index coordinate: along the one dim of its length, if only one fits
                fits = [dim for dim, size in zip(dims, values.shape) if size == len(value)]
                if len(fits) == 1:
                    coords[name] = (fits[0], _array(value))
        return xr.DataArray(values, dims=dims, coords=coords, name=answer["variable"],
                            attrs=answer.get("attrs") or {})

    def plot(self, kind: str, path: str | os.PathLike, **selection) -> Path:
        """Write one of the sweep's figures as PNG.

        Parameters
        ----------
        kind : {"value", "thresholds", "costs", "tradeoff", "excess", "frontier"}
        path : str or os.PathLike
            Where to write it.
        **selection
            ``system`` (a label) and ``theta`` (for "value": the cell nearest it).

        Returns
        -------
        pathlib.Path
        """
        path = Path(path)
        self.client._request("GET", f"{self._route}/plots/{kind}.png", params=selection or None,
                             into=path)
        return path

    def download(self, path: str | os.PathLike) -> Path:
        """Write the whole result as one NetCDF-4 file (cells not done hold fill values).

        Returns
        -------
        pathlib.Path
        """
        path = Path(path)
        self.client._request("GET", f"{self._route}/download", into=path)
        return path


def _array(values: Any):
    """A JSON array as numpy, null read as NaN."""
    import numpy as np

    if values is None:
        return np.array(np.nan)
    array = np.asarray(values, dtype=object)
    nulls = np.equal(array, None)
    if nulls.any():
        array = np.where(nulls, np.nan, array).astype(float)
        return array
    return np.asarray(values)
