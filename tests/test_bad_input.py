"""No body gets a 5xx from a real server, and the connection it came on still answers.

A ``voi-sweep serve`` subprocess (uvicorn, its embedded cluster of one worker) takes
each bad sweep file of ``tests/bad_bodies.py`` through the three ways in (the JSON body
of ``POST /sweeps``, the page's form field and its file upload), then a hypothesis fuzz
of raw body bytes beyond the schema. Uvicorn resets the keep-alive connection after an
exception escapes the app, so every bad request is followed by one on the same
connection (the same client port) that must answer.
"""
from __future__ import annotations

import json
import time

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bad_bodies import BAD_BODIES, BAD_FIELDS, SWEEP, with_raw
from server import Server
from waiting import allow

ROUTES = ("api", "form", "upload")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    # small limits: a fuzzed body that happens to be a valid sweep stays tiny
    with Server(tmp_path_factory.mktemp("bad-input") / "data", env={
            "VOI_SWEEP_MAX_STEPS": str(10**6), "VOI_SWEEP_MAX_SYSTEMS": "4",
            "VOI_SWEEP_MAX_THETAS": "4", "VOI_SWEEP_MAX_GRID_POINTS": str(10**4),
            "VOI_SWEEP_MAX_RUNNING": "1", "VOI_SWEEP_MAX_BODY_BYTES": str(2**20)}) as running:
        yield running


@pytest.fixture(scope="module")
def http(server):
    with httpx.Client(base_url=server.url, timeout=allow(6)) as client:
        yield client


def client_port(response: httpx.Response) -> int:
    """The local port of the connection that carried ``response``."""
    return response.extensions["network_stream"].get_extra_info("client_addr")[1]


def send(http: httpx.Client, route: str, body: bytes) -> httpx.Response:
    if route == "api":
        return http.post("/sweeps", content=body, headers={"content-type": "application/json"})
    if route == "upload":
        return http.post("/submit", files={"upload": ("sweep.json", body, "application/json")})
    # the form's text field: the page's own multipart form, which the server decodes as
    # UTF-8 (else latin-1), so that only bytes that are UTF-8 are sent as text
    return http.post("/submit", files={"sweep": (None, body)})


def answered_on_the_same_connection(http: httpx.Client, response: httpx.Response) -> None:
    """The connection of ``response`` is still open and answers the next request."""
    assert response.status_code < 500, response.text
    after = http.get("/health")
    assert after.status_code == 200
    assert client_port(after) == client_port(response), "the connection was reset"


def cancelled(http: httpx.Client, response: httpx.Response) -> None:
    """A body that happened to be a valid sweep: cancel it, so that it does not run."""
    if response.status_code == 202:
        http.delete(f"/sweeps/{response.json()['id']}")


@pytest.mark.parametrize("route", ROUTES)
@pytest.mark.parametrize("bad", BAD_BODIES + BAD_FIELDS, ids=[bad.name for bad in BAD_BODIES + BAD_FIELDS])
def test_a_bad_sweep_file_gets_a_422_naming_its_place_and_the_connection_survives(http, bad, route):
    if route == "form" and b"\xe9" in bad.body:
        pytest.skip("the form's text is decoded as latin-1 when it is not UTF-8: not these bytes")
    response = send(http, route, bad.body)
    answered_on_the_same_connection(http, response)
    assert response.status_code == 422, response.text
    if route == "api":
        assert response.headers["content-type"] == "application/problem+json"
        problem = response.json()
        errors = [(error["field"], error["reason"]) for error in problem["errors"]]
        assert {field for field, _ in errors} == {bad.field}, errors
        assert bad.words in errors[0][1] and bad.words in problem["detail"], problem
    else:  # the form again, with the fault
        text = response.text.replace("&#39;", "'").replace("&#34;", '"').replace("&amp;", "&")
        assert bad.words.replace("\\\\", "\\") in text.replace("\\\\", "\\"), text[-2000:]


def test_the_tiny_sweep_is_accepted_on_each_route(http):
    # the bad bodies above differ from it in one thing only
    for route in ROUTES:
        response = send(http, route, json.dumps(SWEEP).encode())
        assert response.status_code in (202, 303), response.text
        sweep_id = (response.json()["id"] if route == "api"
                    else response.headers["location"].split("/")[-2])
        assert http.delete(f"/sweeps/{sweep_id}").status_code in (200, 409)


def test_a_sweep_of_exactly_the_systems_limit_is_taken_and_one_more_is_refused(http):
    """VOI_SWEEP_MAX_SYSTEMS=4 here: four systems, listed or from a template, are within
    it; a fifth is over it, counted before the template is expanded."""
    system = SWEEP["systems"][0]

    def listed(count):
        return {**SWEEP, "name": f"listed-{count}", "systems": [{**system, "label": f"s{i}"} for i in range(count)]}

    def templated(count):
        template = {**system, "label": "pole", "A": "a", "parameters": {"a": [1.1 + 0.01 * i for i in range(count)]}}
        return {**SWEEP, "name": f"template-{count}", "systems": [template]}

    for document in (listed(4), templated(4)):
        response = http.post("/sweeps", json=document)
        assert response.status_code == 202, response.text
        assert http.delete(f"/sweeps/{response.json()['id']}").status_code in (200, 409)
    for document, counted in ((listed(5), "5 systems"),
                              (templated(5), "5 systems after expanding the templates (systems[0] gives 5)")):
        response = http.post("/sweeps", json=document)
        assert 400 <= response.status_code < 500, response.text
        errors = [(error["field"], error["reason"]) for error in response.json()["errors"]]
        assert errors == [("systems", f"{counted} exceed the limit of 4 (VOI_SWEEP_MAX_SYSTEMS)")]


# --- fuzz: raw bytes beyond the schema --------------------------------------------------

def _leaf_paths(document, prefix=()):
    if isinstance(document, dict):
        for key, value in document.items():
            yield from _leaf_paths(value, (*prefix, key))
    elif isinstance(document, list):
        for index, value in enumerate(document):
            yield from _leaf_paths(value, (*prefix, index))
    yield prefix


LEAVES = [path for path in _leaf_paths(SWEEP) if path]
VALID = json.dumps(SWEEP).encode()

# JSON text, and text that is almost JSON, that a parser or a validator may trip on
RAW_VALUES = st.sampled_from([
    b"NaN", b"-Infinity", b"1e400", b"-1e400", b"1e-400", b"1.7976931348623157e308", b"5e-324",
    b"9" * 4301, b"-" + b"9" * 200, b"1" + b"0" * 99, str(2**63).encode(), str(2**64 + 1).encode(),
    b"0", b"-0.0", b"-1", b"true", b"null", b'""', b"[]", b"{}", b"[[]]", b"[[1e308, -1e308]]",
    b"[" * 40 + b"]" * 40, b"[" * 3000, b'"\\ud800"', b'"\\udfff\\ud800"', b'"\xe9"', b"\xff\xfe",
    b'"\\u0000"', b'"a ** 1e308"', b'"exp(exp(10))"', b'"1 / 0"', b'{"start": 0, "stop": 1e308, "num": 4}',
    b'{"start": 1, "stop": 2, "num": 1000000000000}', b'"' + b"x" * 5000 + b'"', b'"\\', b"01", b"1.",
])


@st.composite
def bodies(draw) -> bytes:
    """A valid tiny sweep with one leaf replaced by a raw value, its bytes mutated, or
    bytes of any kind."""
    kind = draw(st.sampled_from(("leaf", "mutated", "bytes")))
    if kind == "leaf":
        return with_raw(draw(st.sampled_from(LEAVES)), draw(RAW_VALUES))
    if kind == "bytes":
        return draw(st.binary(max_size=300))
    body = bytearray(VALID)
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, len(body)))
        cut = draw(st.integers(0, 3))
        body[at:at + cut] = draw(st.binary(max_size=4) | st.sampled_from(
            [b"[", b"]", b"{", b"}", b'"', b"\\", b",", b":", b"\xe9", b"\x00", b"1e999"]))
    return bytes(body)


def _fuzz(http, route: str, body: bytes) -> None:
    response = send(http, route, body)
    cancelled(http, response)
    answered_on_the_same_connection(http, response)


FUZZ_SECONDS = 5.0
"""Time the default run's fuzz may take; examples past it pass without a request."""


@pytest.fixture
def time_box():
    end = time.monotonic() + FUZZ_SECONDS
    return lambda: time.monotonic() < end


@settings(max_examples=100, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(body=bodies(), route=st.sampled_from(("api", "upload")))
def test_no_body_gets_a_5xx_or_loses_the_connection(http, time_box, body, route):
    if time_box():
        _fuzz(http, route, body)


@pytest.mark.slow
@pytest.mark.timeout(3600)
@settings(max_examples=1000, deadline=None, database=None, suppress_health_check=list(HealthCheck))
@given(body=bodies(), route=st.sampled_from(ROUTES))
def test_no_body_of_many_gets_a_5xx_or_loses_the_connection(http, body, route):
    _fuzz(http, route, body)
