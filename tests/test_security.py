"""The API's defences in this process: the Host names it answers, the session cookie,
the limit on wrong tokens, and the escaping of names on their way to a terminal.

The app runs without its lifespan (no cluster, no registry): the Host check answers
before any route, and the routes asked here (the stylesheet, the login) need neither.
The same claims on a real server are in test_api.py.
"""
from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from service.app import create_app
from service.config import Settings
from service.security import (
    SESSION_SECONDS, FailedLogins, host_name, session_cookie, session_valid,
)
from service.terminal import printable

NOW = 1_800_000_000.0


# -- Host names ---------------------------------------------------------------------


@pytest.mark.parametrize("header, name", [
    ("localhost", "localhost"), ("LocalHost:8000", "localhost"), ("127.0.0.1:80", "127.0.0.1"),
    ("[::1]", "::1"), ("[::1]:8000", "::1"), ("[0:0::1]", "::1"), ("api", "api"),
    ("evil.example", "evil.example"),
])
def test_host_name_drops_the_port_and_the_brackets(header, name):
    assert host_name(header) == name


@pytest.mark.parametrize("header", [None, "", "::1", "[::1", "[nope]", "a b", "x@127.0.0.1",
                                    "127.0.0.1:8000/x", "localhost:"])
def test_a_malformed_host_header_has_no_name(header):
    assert host_name(header) is None


def app_client(tmp_path, host: str, **settings) -> TestClient:
    app = create_app(Settings(data=str(tmp_path / "data"), **settings))
    return TestClient(app, base_url=f"http://{host}")


@pytest.mark.parametrize("host", ["localhost", "localhost:8000", "127.0.0.1:8000", "[::1]:8000"])
def test_without_a_token_loopback_names_are_answered(tmp_path, host):
    assert app_client(tmp_path, host).get("/static/style.css").status_code == 200


@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "api:8000", "192.168.1.5"])
def test_without_a_token_other_names_are_refused_naming_the_header(tmp_path, host):
    answer = app_client(tmp_path, host).get("/static/style.css")
    assert answer.status_code == 400
    assert answer.headers["content-type"] == "application/problem+json"
    [fault] = answer.json()["errors"]
    assert fault["field"] == "header.host" and "VOI_SWEEP_ALLOWED_HOSTS" in fault["reason"]


def test_allowed_hosts_adds_names_to_loopback(tmp_path):
    for host, status in (("api:8000", 200), ("API", 200), ("localhost:8000", 200), ("other:8000", 400)):
        answer = app_client(tmp_path, host, allowed_hosts=["api"]).get("/static/style.css")
        assert answer.status_code == status, host


def test_with_a_token_any_name_is_answered_unless_names_are_set(tmp_path):
    assert app_client(tmp_path, "evil.example", token="s3cret").get("/static/style.css").status_code == 200
    assert app_client(tmp_path, "evil.example", token="s3cret",
                      allowed_hosts=["api"]).get("/static/style.css").status_code == 400
    assert app_client(tmp_path, "evil.example", allowed_hosts=["*"]).get("/static/style.css").status_code == 200


def test_allowed_hosts_from_the_environment_is_comma_separated(monkeypatch):
    monkeypatch.setenv("VOI_SWEEP_ALLOWED_HOSTS", "api, Voi.Example:8000,[::1]")
    assert Settings().allowed_hosts == ["api", "voi.example", "::1"]
    monkeypatch.setenv("VOI_SWEEP_ALLOWED_HOSTS", "http://api/")
    with pytest.raises(ValidationError, match="not a host name"):
        Settings()


# -- the session ----------------------------------------------------------------------


def test_a_session_is_not_the_token_and_holds_until_it_expires():
    cookie = session_cookie("s3cret", now=NOW)
    assert "s3cret" not in cookie
    assert session_valid(cookie, "s3cret", now=NOW + SESSION_SECONDS - 1)
    assert not session_valid(cookie, "s3cret", now=NOW + SESSION_SECONDS)


def test_a_new_token_refuses_the_sessions_of_the_old_one():
    assert not session_valid(session_cookie("s3cret", now=NOW), "s3cret2", now=NOW)


def test_a_session_with_its_expiry_moved_or_its_signature_cut_is_refused():
    expires, signature = session_cookie("s3cret", now=NOW).split(".")
    for forged in (f"{int(expires) + 3600}.{signature}", f"{expires}.{signature[:-1]}",
                   f"{expires}.", f"{expires}", "", "s3cret", f"٣{expires[1:]}.{signature}"):
        assert not session_valid(forged, "s3cret", now=NOW), forged


# -- wrong tokens -----------------------------------------------------------------------


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_an_address_waits_once_it_has_offered_the_limit_of_wrong_tokens_in_the_window():
    clock = Clock()
    failed = FailedLogins(limit=3, window=60.0, clock=clock)
    for _ in range(3):
        assert failed.wait("10.0.0.1") == 0
        failed.fail("10.0.0.1")
        clock.now += 10
    assert failed.wait("10.0.0.1") == pytest.approx(30.0)  # the first failure is 30 s from aging out
    assert failed.wait("10.0.0.2") == 0
    clock.now += 30
    assert failed.wait("10.0.0.1") == 0  # one more may be tried...
    failed.fail("10.0.0.1")
    assert failed.wait("10.0.0.1") == pytest.approx(10.0)  # ...then the second one must age out


def test_failed_logins_remember_a_bounded_number_of_addresses():
    clock = Clock()
    failed = FailedLogins(limit=1, window=60.0, clock=clock, addresses=100)
    for number in range(1000):
        failed.fail(f"10.0.{number // 256}.{number % 256}")
    assert len(failed._failures) == 100
    assert failed.wait("10.0.3.231") > 0  # the newest are kept


# -- the terminal -----------------------------------------------------------------------


def test_printable_escapes_every_control_character_and_keeps_the_rest():
    assert printable("\x1b]0;pwned\x07sweep\x1b[2J") == "\\x1b]0;pwned\\x07sweep\\x1b[2J"
    assert printable("a\tb\nc\rd\x7f\x9b") == "a\\x09b\\x0ac\\x0dd\\x7f\\x9b"
    assert printable("pole[a=1.3] θ ünïcode") == "pole[a=1.3] θ ünïcode"
