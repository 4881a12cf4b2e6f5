"""The web pages: the sweeps at /, each sweep's page, the submit form and the login.

Server-rendered with Jinja2, every value autoescaped. The only scripts poll the JSON
routes (GET /sweeps, GET /sweeps/{id}) for live progress, and take each figure's
placeholder away once it has loaded (without them the image covers it), so every page
works without JavaScript but for that. When the server has a token, the pages ask for it
with a login form and keep a session in an HttpOnly, SameSite=Strict cookie
(``SESSION_COOKIE``: an expiry signed with the token, ``service.security.session_cookie``,
never the token), which the JSON routes accept too (``service.deps.authorized``), so that the page's
scripts and images reach them. Wrong tokens are limited per client address (429 with
Retry-After, ``Settings.max_failed_logins``).

| route | does |
|---|---|
| GET / | the sweeps, newest first, with live progress; beside them the submit form |
| POST /submit | form field ``sweep`` (or a file ``upload``): 303 to the sweep's page, or the form again with each fault |
| GET /sweeps/{id}/page | status (and why it failed), progress, timings, the summary table, the channel table (a sweep with a channel), the figures, errors, data links |
| POST /sweeps/{id}/page/cancel | the cancel button without JavaScript (with it, the button calls DELETE /sweeps/{id}) |
| GET, POST /login; GET /logout | the token, kept in the cookie |
| GET /static/{name} | the stylesheet and the scripts' shared helpers |
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from datetime import datetime
from functools import cache
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote, urlsplit

import jinja2
import numpy as np
from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates
from starlette.datastructures import FormData, UploadFile

from service.config import EXAMPLES
from service.outcomes import is_channel_error
from service.deps import SESSION_COOKIE, SettingsDep, SweepsDep, authorized, signed_in, token_is_right
from service.errors import TooManyRequests
from service.jobs import Sweeps
from service.figures import kinds_of
from service.schemas import SweepSummary, cell_progress
from service.security import SESSION_SECONDS, session_cookie
from storage import InvalidTransition, ResultStore, SweepRecord
from storage.errors import PathError, SweepNotFound
from storage.paths import parse_sweep_id
from storage.dataset import states
from storage.names import CHANNEL_DONE, RATE, cell_dim
from storage.registry import TERMINAL
from service.sweepfile import SpecError

__all__ = ["router"]

router = APIRouter(tags=["pages"], include_in_schema=False)

_HERE = Path(__file__).resolve().parent.parent
_STATIC = _HERE / "static"
_STATIC_FILES = {"style.css": "text/css", "pages.js": "text/javascript"}
_LOGIN_BYTES = 64 * 1024

PAGE_SIZE = 50
"""Sweeps listed on the index page at once (and polled by its script)."""

MAX_TABLE_ROWS = 1000
"""Cells the summary table shows; the CSV links give them all."""

FIGURE_TITLES = {
    "value": "h and E h(Ae + ξ) of one cell, with the send boundary VoI = 0",
    "thresholds": "Best thresholds η against θ",
    "costs": "Time-domain cost J against θ, with J* from value iteration",
    "tradeoff": "Regulation cost against transmission rate",
    "excess": "Each law's excess over J*, (J − J*) / J*",
    "frontier": "Regulation against attempt rate: the optimal law's frontier and each law's points",
    "parameter": "J* and each law's excess against a plant parameter",
    "heatmap": "J* and a law's excess over two plant parameters",
    "channel": "Each scheduler's total regulation against slots, with the bound; the budget curve",
    "joint": "The exact joint optimum's law of one slot at θ = 0 (the slot free, used every step): which loop "
             "sends at each pair of errors",
}
"""Captions of the figures, in the order of ``service.figures.KINDS``."""


def _number(value: Any, digits: int = 5) -> str:
    """``value`` to ``digits`` significant digits; a dash for a cell not done."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}g}"


def _fixed(value: Any, decimals: int) -> str:
    """``value`` to ``decimals`` places; a dash for a cell not done."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{decimals}f}"


def _when(value: datetime | None) -> str:
    return "—" if value is None else value.strftime("%Y-%m-%d %H:%M:%S UTC")


def _seconds(value: float | None) -> str:
    if value is None:
        return "—"
    minutes, seconds = divmod(value, 60)
    return f"{int(minutes)} min {seconds:.0f} s" if minutes else f"{seconds:.1f} s"


def _context(request: Request) -> dict[str, Any]:
    settings = request.app.state.settings
    return {"root": request.scope.get("root_path", "").rstrip("/"),
            "version": request.app.version,
            "login": settings.token is not None,
            "signed_in": signed_in(request, settings)}


_environment = jinja2.Environment(
    loader=jinja2.FileSystemLoader(_HERE / "templates"), autoescape=True,
    trim_blocks=True, lstrip_blocks=True)
_environment.filters.update(number=_number, fixed=_fixed, when=_when, seconds=_seconds)
_environment.tests["finite"] = lambda value: isinstance(value, (int, float)) and math.isfinite(value)
templates = Jinja2Templates(env=_environment, context_processors=[_context])


@cache
def _example() -> str:
    """The paper's sweep file, which the form starts with (empty if not installed)."""
    try:
        return (EXAMPLES / "paper.json").read_text(encoding="utf-8")
    except OSError:
        return ""


def _render(request: Request, name: str, status: int = 200, headers: dict[str, str] | None = None,
            **context: Any) -> Response:
    return templates.TemplateResponse(request, name, context, status_code=status,
                                      headers={"Cache-Control": "no-store", **(headers or {})})


def _error_page(request: Request, status: int, title: str, detail: str) -> Response:
    return _render(request, "error.html", status, title=title, detail=detail)


# --- forms ------------------------------------------------------------------------------

class _TooLarge(Exception):
    pass


async def _read_body(request: Request, limit: int) -> bytes:
    """The request's body, refused past ``limit`` bytes by its declared length or as it
    streams in."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise _TooLarge
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise _TooLarge
        chunks.append(chunk)
    return b"".join(chunks)


async def _form(request: Request, limit: int, *, max_files: int) -> FormData:
    """The posted form (form-encoded or multipart), refused past ``limit`` bytes."""
    body = await _read_body(request, limit)

    async def replay() -> dict:
        return {"type": "http.request", "body": body, "more_body": False}

    return await Request(request.scope, replay).form(max_files=max_files, max_fields=8,
                                                      max_part_size=limit)


# --- the token -------------------------------------------------------------------------

def _safe_next(target: str | None) -> str:
    """``target`` if it is a path on this site, else "/" (no open redirects)."""
    if not target or not target.startswith("/") or "\\" in target:
        return "/"
    if any(ord(c) < 33 or ord(c) == 127 for c in target):
        return "/"
    parts = urlsplit(target)
    return target if not parts.scheme and not parts.netloc else "/"


def _login_page(request: Request, *, status: int = 401, message: str | None = None,
                next_path: str | None = None, headers: dict[str, str] | None = None) -> Response:
    if next_path is None:
        next_path = request.url.path + (f"?{request.url.query}" if request.url.query else "")
    return _render(request, "login.html", status, headers, message=message, next=_safe_next(next_path))


def _cross_site(request: Request) -> bool:
    """Whether a form post comes from another site (refused: the pages change state)."""
    site = request.headers.get("sec-fetch-site")
    if site is not None:
        return site not in ("same-origin", "none")
    origin = request.headers.get("origin")
    if origin is None:
        return False  # not sent by a browser's form: no ambient cookie to abuse
    return urlsplit(origin).netloc != request.headers.get("host")


def _refuse_cross_site(request: Request) -> Response:
    return _error_page(request, 403, "Refused", "This form was posted from another site.")


@router.get("/login")
def login_form(request: Request, settings: SettingsDep, next: str = "/") -> Response:
    """The login form (straight to the sweeps when the server has no token)."""
    if settings.token is None:
        return RedirectResponse(_safe_next(next), status_code=303)
    return _login_page(request, status=200, next_path=next)


@router.post("/login")
async def login(request: Request, settings: SettingsDep) -> Response:
    """Check the token (in constant time) and keep a session in the cookie; 401 if
    wrong, 429 (with Retry-After) while the address has offered too many wrong ones."""
    if _cross_site(request):
        return _refuse_cross_site(request)
    try:
        form = await _form(request, _LOGIN_BYTES, max_files=0)
    except _TooLarge:
        return _login_page(request, status=413, message="That form is too large.", next_path="/")
    target = _safe_next(str(form.get("next") or "/"))
    if settings.token is None:
        return RedirectResponse(target, status_code=303)
    try:
        right = token_is_right(request, settings, str(form.get("token") or ""))
    except TooManyRequests as error:
        wait = error.headers["Retry-After"]
        return _login_page(request, status=429, message=f"Too many wrong tokens: try again in {wait} s.",
                           next_path=target, headers=error.headers)
    if not right:
        return _login_page(request, message="That token is not this server's.", next_path=target)
    response = RedirectResponse(target, status_code=303)
    response.set_cookie(SESSION_COOKIE, session_cookie(settings.token.get_secret_value()),
                        max_age=SESSION_SECONDS, httponly=True, samesite="strict",
                        secure=request.url.scheme == "https", path="/")
    return response


@router.get("/logout")
def logout(request: Request, settings: SettingsDep) -> Response:
    """End the session: clear the cookie."""
    response = RedirectResponse("/login" if settings.token is not None else "/", status_code=303)
    response.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="strict",
                           secure=request.url.scheme == "https")
    return response


@router.get("/static/{name}")
def static(name: str) -> Response:
    """The stylesheet and the scripts' helpers (only the files in ``_STATIC_FILES``)."""
    if name not in _STATIC_FILES:
        return Response("not found", status_code=404, media_type="text/plain")
    return FileResponse(_STATIC / name, media_type=_STATIC_FILES[name],
                        headers={"Cache-Control": "public, max-age=3600"})


# --- the sweeps ------------------------------------------------------------------------

def _system_count(record: SweepRecord) -> int | None:
    """The systems a sweep runs (templates expanded): its cells over its theta values."""
    theta = record.sweep.get("theta") or record.sweep.get("rate")  # a sweep by rate's cells are over its rates
    count = len(theta) if isinstance(theta, list) else theta.get("num") if isinstance(theta, dict) else None
    return record.progress.total // count if count else None


def _index(request: Request, sweeps: Sweeps, *, offset: int = 0, text: str | None = None,
           faults: list[str] = (), status: int = 200) -> Response:
    registry = sweeps.registry
    records = registry.list(limit=PAGE_SIZE, offset=offset)
    return _render(
        request, "index.html", status,
        sweeps=[(SweepSummary.of(record), _system_count(record)) for record in records],
        total=registry.count(), offset=offset, page_size=PAGE_SIZE,
        text=_example() if text is None else text, faults=list(faults))


@router.get("/")
def index(
    request: Request, settings: SettingsDep, sweeps: SweepsDep,
    offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
) -> Response:
    """The sweeps, newest first, with their progress; the form to submit one."""
    if not authorized(request, settings):
        return _login_page(request)
    return _index(request, sweeps, offset=offset)


async def _sweep_field(request: Request, limit: int) -> bytes:
    """The sweep file of the submit form: the ``upload`` file if one was chosen, else the
    ``sweep`` text."""
    # URL encoding at most triples the text; the form's other fields need a little more
    form = await _form(request, 3 * limit + 4096, max_files=1)
    try:
        upload = form.get("upload")
        if isinstance(upload, UploadFile) and upload.filename:
            return await upload.read()
        text = form.get("sweep") or ""
        return (text if isinstance(text, str) else "").encode("utf-8")
    finally:
        await form.close()


@router.post("/submit")
async def submit(request: Request, settings: SettingsDep, sweeps: SweepsDep) -> Response:
    """Submit the form's sweep file: 303 to its page, or the form again (422, 413)
    with the text kept and each fault named."""
    if not authorized(request, settings):
        return _login_page(request, next_path="/")
    if _cross_site(request):
        return _refuse_cross_site(request)
    limit = settings.max_body_bytes
    try:
        document = await _sweep_field(request, limit)
    except _TooLarge:
        return await run_in_threadpool(
            _index, request, sweeps, text="", status=413,
            faults=[f"the sweep file is over the limit of {limit} bytes (VOI_SWEEP_MAX_BODY_BYTES)"])
    text = document.decode("utf-8", errors="replace")
    if len(document) > limit:
        return await run_in_threadpool(
            _index, request, sweeps, text=text, status=413,
            faults=[f"the sweep file has {len(document)} bytes, over the limit of {limit} "
                    "(VOI_SWEEP_MAX_BODY_BYTES)"])
    if not text.strip():
        return await run_in_threadpool(_index, request, sweeps, text=text, status=422,
                                       faults=["empty: paste a sweep file or choose one"])
    try:
        # bytes, never str: a str that does not start with "{" would be read as a path
        record = await run_in_threadpool(sweeps.submit, document)
    except SpecError as error:
        faults = [f"{f.location}: {f.reason}" if f.location else f.reason for f in error.faults]
        return await run_in_threadpool(_index, request, sweeps, text=text, status=422,
                                       faults=faults)
    root = request.scope.get("root_path", "").rstrip("/")
    return RedirectResponse(f"{root}/sweeps/{record.id}/page", status_code=303)


@dataclass(frozen=True)
class _Row:
    """One (system, theta) cell of the summary table."""

    system: str
    loss: float
    n: int
    theta: float
    done: bool
    J_opt: float
    costs: list[tuple[float, float]]
    best: int | None
    """Position of the lowest cost among ``costs``, None when none is finite."""
    rate: float | None = None
    """The target rate of a sweep by rate (``theta`` is then the price that meets it)."""


@dataclass(frozen=True)
class _Summary:
    policies: list[str]
    rows: list[_Row]
    cells: int
    theta_decimals: int
    J_decimals: int
    cost_decimals: list[int]
    """Decimal places of each column: one precision per column."""
    lossy: bool = False
    """Whether a system has a loss: then the table shows each system's."""
    loss_decimals: int = 0
    mixed: bool = False
    """Whether the systems differ in n: then the table shows each system's."""
    by_rate: bool = False
    """A sweep by rate: the table shows each row's target rate beside its price."""


def _significant_decimals(values: np.ndarray, digits: int) -> int:
    """Decimal places that give the smallest nonzero value ``digits`` significant digits."""
    finite = np.abs(values[np.isfinite(values) & (values != 0)])
    if not finite.size:
        return digits - 1
    return int(np.clip(digits - 1 - math.floor(math.log10(finite.min())), 0, 8))


def _se_decimals(values: np.ndarray, se: np.ndarray) -> int:
    """Decimal places that give the smallest standard error two significant digits (the
    digits a Monte Carlo cost can claim); those of J* for a law without one (periodic's
    cost is exact)."""
    positive = se[np.isfinite(se) & (se > 0)]
    if not positive.size:
        return _significant_decimals(values, 4)
    return int(np.clip(1 - math.floor(math.log10(positive.min())), 0, 8))


def _exact_decimals(values: np.ndarray) -> int:
    """The fewest decimal places (up to 6) that write every value exactly, as the sweep
    file gave them; four significant digits when none do."""
    for decimals in range(7):
        if np.allclose(np.round(values, decimals), values, rtol=1e-9, atol=0):
            return decimals
    return _significant_decimals(values, 4)


def _summary(store: ResultStore) -> _Summary:
    """J* and each policy's cost +- se per cell, as the CLI's ``summary_table``."""
    lazy = store.lazy()
    axis = cell_dim(lazy.dims)  # a sweep by rate: its rows are (system, rate), theta a variable
    systems, thetas = lazy.sizes["system"], lazy.sizes[axis]
    shown = {"system": slice(0, max(1, math.ceil(MAX_TABLE_ROWS / max(thetas, 1))))}
    J_opt = store.read("J_opt", shown)
    prices = store.read("theta", shown).values if axis == RATE else None
    cost = store.read("cost", shown).values
    cost_se = store.read("cost_se", shown).values
    done = store.read("done", shown).values
    # a store laid out before the loss existed has no loss coordinate: lossless
    losses = np.asarray(lazy["loss"].values if "loss" in lazy.coords else np.zeros(systems), dtype=float)
    n = states(lazy)
    rows = []
    for s, label in enumerate(J_opt["system"].values):
        for t, value in enumerate(J_opt[axis].values):
            costs = [(float(c), float(e)) for c, e in zip(cost[s, t], cost_se[s, t])]
            finite = [(c, p) for p, (c, _) in enumerate(costs) if math.isfinite(c)]
            theta, rate = (float(value), None) if prices is None else (float(prices[s, t]), float(value))
            rows.append(_Row(system=str(label), loss=float(losses[s]), n=int(n[s]), theta=theta,
                             done=bool(done[s, t]), J_opt=float(J_opt.values[s, t]), costs=costs,
                             best=min(finite)[1] if finite else None, rate=rate))
    return _Summary(policies=[str(p) for p in lazy["policy"].values],
                    rows=rows[:MAX_TABLE_ROWS], cells=systems * thetas,
                    theta_decimals=_exact_decimals(np.asarray(J_opt[axis].values, dtype=float)) if prices is None
                    else _significant_decimals(np.asarray(prices, dtype=float), 5),
                    J_decimals=_significant_decimals(np.asarray(J_opt.values, dtype=float), 4),
                    cost_decimals=[_se_decimals(cost[..., p], cost_se[..., p])
                                   for p in range(cost.shape[-1])],
                    lossy=bool(np.any(losses > 0)), loss_decimals=_exact_decimals(losses),
                    mixed=bool(np.unique(n).size > 1), by_rate=prices is not None)


@dataclass(frozen=True)
class _Scheduled:
    slots: int
    bound: float
    costs: list[tuple[float, float, float | None]]
    """Each scheduler's (cost, se, gap to this row's bound in %; None when the bound is 0)."""


@dataclass(frozen=True)
class _Channel:
    """The channel table, as the CLI's ``channel_table``: None values until it is done."""
    done: bool
    error: str | None = None
    """Why it failed, when it did (the sweep's channel error); None otherwise."""
    budgets: list[tuple[float, float, float]] | None = None
    """(R, theta*(R), the least total regulation) per budget."""
    policies: list[str] | None = None
    rows: list[_Scheduled] | None = None
    theta_decimals: int = 0
    exact_decimals: int = 0
    """Of the values computed exactly (the budget curve, the bounds): four significant digits."""
    cost_decimals: int = 0
    joint: tuple[float, float, float] | None = None
    """With ``joint``: the exact optimum of one slot, its law's simulated cost and se."""
    joint_gaps: list[tuple[str, float, float]] | None = None
    """Each scheduler's (name, cost at m = 1, gap to the joint optimum in %)."""


def _joint(dataset, policies: list[str]) -> dict:
    """The joint optimum of one slot and each scheduler's gap to it at m = 1 (none without joint)."""
    if "channel_joint" not in dataset:
        return {}
    joint = float(dataset["channel_joint"].values)
    figures = (joint, float(dataset["channel_joint_cost"].values), float(dataset["channel_joint_se"].values))
    slots = [int(m) for m in dataset["slots"].values]
    if 1 not in slots:
        return {"joint": figures}
    cost = np.asarray(dataset["channel_cost"].values, dtype=float)[slots.index(1)]
    return {"joint": figures, "joint_gaps": [(policy, float(c), 100 * (c - joint) / joint)
                                             for policy, c in zip(policies, cost)]}


def _channel(dataset, errors: list) -> _Channel | None:
    """The channel the loops share (None for a sweep without one); ``errors`` are the
    sweep's, where a failed channel's reason is."""
    if CHANNEL_DONE not in dataset:
        return None
    if not bool(dataset[CHANNEL_DONE].values):
        failed = [error["error"] for error in errors if is_channel_error(error)]
        return _Channel(done=False, error=failed[0] if failed else None)
    read = {name: np.asarray(dataset[name].values, dtype=float) for name in (
        "channel_theta", "channel_regulation", "channel_bound", "channel_cost", "channel_cost_se")}
    bound, cost, se = read["channel_bound"], read["channel_cost"], read["channel_cost_se"]
    rows = [_Scheduled(slots=int(slots), bound=float(bound[m]), costs=[
        (float(c), float(e), 100 * (c - bound[m]) / bound[m] if bound[m] > 0 else None)
        for c, e in zip(cost[m], se[m])]) for m, slots in enumerate(dataset["slots"].values)]
    return _Channel(
        done=True, budgets=list(zip(map(float, dataset["budget"].values), map(float, read["channel_theta"]),
                                    map(float, read["channel_regulation"]))),
        policies=[str(policy) for policy in dataset["channel_policy"].values], rows=rows,
        theta_decimals=_significant_decimals(read["channel_theta"], 4),
        exact_decimals=_significant_decimals(np.concatenate([read["channel_regulation"], bound]), 4),
        cost_decimals=_se_decimals(cost, se),
        **_joint(dataset, [str(policy) for policy in dataset["channel_policy"].values]))


def _figures(dataset, kinds: list[str]) -> list[tuple[str, str, str, str]]:
    """(id, kind, query, caption) of each figure of the page: in a sweep whose systems
    differ in n, a value figure for the first system of each n (a cell of one system is
    all the figure draws)."""
    figures = [(f"figure-{kind}", kind, "", FIGURE_TITLES[kind]) for kind in kinds]
    n = states(dataset)
    if "value" not in kinds or np.unique(n).size == 1:
        return figures
    labels = [str(label) for label in dataset["system"].values]
    firsts = [int(np.flatnonzero(n == size)[0]) for size in np.unique(n)]
    value = [(f"figure-value-{s}", "value", f"?system={quote(labels[s], safe='')}",
              f"{FIGURE_TITLES['value']}: system '{labels[s]}' (n = {n[s]})") for s in firsts]
    at = kinds.index("value")
    return figures[:at] + value + figures[at + 1:]


def _record_or_page(request: Request, sweeps: Sweeps, sweep_id: str) -> SweepRecord | Response:
    try:
        # the record kept since the last read while its stamp stays, as for /data
        return request.app.state.records.get(parse_sweep_id(sweep_id))
    except PathError:
        return _error_page(request, 404, "Not a sweep", f"{sweep_id!r} is not a sweep id (a UUID).")
    except SweepNotFound:
        return _error_page(request, 404, "No such sweep", f"There is no sweep {sweep_id}.")


@router.get("/sweeps/{sweep_id}/page")
def sweep_page(request: Request, settings: SettingsDep, sweeps: SweepsDep, sweep_id: str) -> Response:
    """One sweep: status and its reason, progress, timings, summary table, figures, errors,
    data links."""
    # the id is checked here rather than typed uuid.UUID, so that a bad one gets a page
    if not authorized(request, settings):
        return _login_page(request)
    record = _record_or_page(request, sweeps, sweep_id)
    if isinstance(record, Response):
        return record
    store = sweeps.store(record.id)
    has_data = store.exists()
    summary = _summary(store) if has_data else None
    lazy = store.lazy() if has_data else None
    base = str(request.base_url).rstrip("/")
    cell_errors = [error for error in record.errors if isinstance(error, dict) and "system" in error]
    channel = _channel(lazy, record.errors) if has_data else None
    return _render(
        request, "sweep.html", sweep=SweepSummary.of(record), errors=cell_errors,
        cells=cell_progress(record, channel is not None and channel.done),
        has_channel=record.sweep.get("channel") is not None,
        document=json.dumps(record.sweep, indent=2), summary=summary,
        figures=_figures(lazy, list(kinds_of(lazy))) if has_data else [],
        channel=channel,
        has_data=has_data, active=record.status not in TERMINAL,
        zarr_url=f"{base}/sweeps/{record.id}/zarr")


@router.post("/sweeps/{sweep_id}/page/cancel")
def cancel(request: Request, settings: SettingsDep, sweeps: SweepsDep, sweep_id: str) -> Response:
    """The cancel button without JavaScript: cancel, then back to the sweep's page."""
    if not authorized(request, settings):
        return _login_page(request, next_path=f"/sweeps/{sweep_id}/page")
    if _cross_site(request):
        return _refuse_cross_site(request)
    record = _record_or_page(request, sweeps, sweep_id)
    if isinstance(record, Response):
        return record
    try:
        sweeps.cancel(record.id)
    except InvalidTransition:
        return _error_page(request, 409, "Already ended",
                           f"Sweep {record.id} has already ended ({record.status}).")
    root = request.scope.get("root_path", "").rstrip("/")
    return RedirectResponse(f"{root}/sweeps/{record.id}/page", status_code=303)

