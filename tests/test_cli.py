"""The command line's client commands (submit, status, list, cancel) against a real
server, run as the console script; and main()'s one-line refusals.

The server needs a token, and the commands take it from VOI_SWEEP_TOKEN unless a test
says otherwise. Every user error is checked for its exit status (2) and for exactly one
line on stderr, ``voi-sweep: error: ...``, with no traceback.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

import service.cli
from server import ENV, Server, free_port
from test_client import SLOW, TOKEN, asymmetric_W, settle, sweep_document
from waiting import START_SECONDS, allow, sweep_seconds

VOI_SWEEP = Path(sys.executable).parent / "voi-sweep"
CLEAN_ENV = {name: value for name, value in ENV.items()
             if name not in ("VOI_SWEEP_URL", "VOI_SWEEP_TOKEN")}
CLIENT_ENV = {**CLEAN_ENV, "VOI_SWEEP_TOKEN": TOKEN}


def voi_sweep(*args, env=None, token=True, quiet_seconds=START_SECONDS) -> subprocess.CompletedProcess:
    """Run the console script; VOI_SWEEP_TOKEN is the server's unless ``token`` is False.

    ``quiet_seconds``: what the command takes on a quiet machine (a sweep's, with --wait).
    """
    environment = {**(CLIENT_ENV if token else CLEAN_ENV), **(env or {})}
    return subprocess.run([str(VOI_SWEEP), *map(str, args)], capture_output=True, text=True,
                          env=environment, timeout=allow(quiet_seconds))


def assert_one_line_error(result: subprocess.CompletedProcess, *fragments: str, status: int = 2) -> str:
    """The command exited with ``status`` after printing exactly one error line."""
    assert result.returncode == status, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("voi-sweep: error: "), lines[0]
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with Server(tmp_path_factory.mktemp("cli") / "data", env={"VOI_SWEEP_TOKEN": TOKEN}) as running:
        yield running


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("files")
    documents = {"tiny": sweep_document(), "slow": SLOW, "asymmetric": asymmetric_W()}
    two_faults = asymmetric_W()
    two_faults["theta"] = [0.2, -1.0]
    documents["two_faults"] = two_faults
    paths = {}
    for name, document in documents.items():
        paths[name] = folder / f"{name}.json"
        paths[name].write_text(json.dumps(document))
    return paths


@pytest.fixture(scope="module")
def submitted(server, files) -> str:
    """The id of a tiny sweep that ``submit --wait`` followed to its success."""
    result = voi_sweep("submit", files["tiny"], "--url", server.url, "--wait", "--poll", "0.1",
                       quiet_seconds=sweep_seconds(2))
    assert result.returncode == 0, result.stderr
    sweep_id = result.stdout.strip()
    assert str(uuid.UUID(sweep_id)) == sweep_id and result.stdout.count("\n") == 1
    assert f"sweep {sweep_id} succeeded: 2/2 cells done, 0 failed" in result.stderr
    settle(server.url)
    return sweep_id


# -- against a real server -----------------------------------------------------------


def test_submit_wait_prints_the_id_and_exits_0(submitted):
    assert submitted


def test_status_shows_the_record(server, submitted):
    result = voi_sweep("status", submitted, "--url", server.url)
    assert result.returncode == 0, result.stderr
    assert f"id        {submitted}" in result.stdout
    assert "status    succeeded" in result.stdout and "2/2 cells done, 0 failed" in result.stdout
    as_json = json.loads(voi_sweep("status", submitted, "--json", "--url", server.url).stdout)
    assert as_json["id"] == submitted and as_json["sweep"]["name"] == "tiny"


def test_url_comes_from_the_environment(server, submitted):
    result = voi_sweep("status", submitted, env={"VOI_SWEEP_URL": server.url})
    assert result.returncode == 0, result.stderr


def test_list_shows_the_sweeps_filtered_by_status(server, submitted):
    listed = voi_sweep("list", "--url", server.url)
    assert listed.returncode == 0, listed.stderr
    assert submitted in listed.stdout and "succeeded" in listed.stdout
    assert voi_sweep("list", "--status", "cancelled", "--url", server.url).stdout.count(submitted) == 0
    page = json.loads(voi_sweep("list", "--status", "succeeded", "--json", "--url", server.url).stdout)
    assert submitted in [record["id"] for record in page["sweeps"]] and page["total"] >= 1


def test_list_refuses_an_unknown_status(server):
    assert_one_line_error(voi_sweep("list", "--status", "lost", "--url", server.url), "query.status")


def test_cancel_of_an_ended_sweep_is_one_line(server, submitted):
    assert_one_line_error(voi_sweep("cancel", submitted, "--url", server.url),
                          "cannot go from succeeded to cancelled")


def test_submit_wait_exits_1_when_the_sweep_is_cancelled(server, files):
    follower = subprocess.Popen(
        [str(VOI_SWEEP), "submit", str(files["slow"]), "--url", server.url, "--wait", "--quiet",
         "--poll", "0.1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=CLIENT_ENV)
    try:
        sweep_id = follower.stdout.readline().strip()
        cancelled = voi_sweep("cancel", sweep_id, "--url", server.url)
        assert cancelled.returncode == 0, cancelled.stderr
        assert cancelled.stdout.startswith(f"cancelled {sweep_id} (")
        stdout, stderr = follower.communicate(timeout=allow(START_SECONDS))
    finally:
        follower.kill()
    settle(server.url)
    assert follower.returncode == 1 and stdout == ""
    assert stderr.splitlines() == [stderr.strip()] and stderr.startswith(f"voi-sweep: error: sweep {sweep_id} cancelled")


def test_cancel_purge_deletes_the_sweep(server, files):
    sweep_id = voi_sweep("submit", files["tiny"], "--url", server.url).stdout.strip()
    purged = voi_sweep("cancel", sweep_id, "--purge", "--url", server.url)
    assert purged.returncode == 0 and purged.stdout == f"purged {sweep_id}\n", purged.stderr
    assert_one_line_error(voi_sweep("status", sweep_id, "--url", server.url), f"no sweep with id {sweep_id}")


# -- user errors: one line, exit 2 ---------------------------------------------------


def test_invalid_sweep_file_is_one_line_naming_every_fault(server, files):
    line = assert_one_line_error(voi_sweep("submit", files["two_faults"], "--url", server.url),
                                 "systems[0].W: not symmetric", "; theta")
    assert line.count("; ") >= 1


def test_submit_and_solve_refuse_a_bad_file_alike(server, files):
    remote = assert_one_line_error(voi_sweep("submit", files["asymmetric"], "--url", server.url))
    local = assert_one_line_error(voi_sweep("solve", files["asymmetric"]))
    assert remote == local == "voi-sweep: error: systems[0].W: not symmetric"


def test_missing_sweep_file_is_one_line(server, tmp_path):
    assert_one_line_error(voi_sweep("submit", tmp_path / "absent.json", "--url", server.url),
                          "absent.json: no such file")


@pytest.mark.parametrize("command", ["status", "cancel"])
def test_unknown_id_is_one_line(server, command):
    unknown = str(uuid.uuid4())
    assert_one_line_error(voi_sweep(command, unknown, "--url", server.url), f"no sweep with id {unknown}")
    assert_one_line_error(voi_sweep(command, "nope", "--url", server.url), "no sweep with id 'nope'")


def test_unreachable_server_is_one_line(files):
    url = f"http://127.0.0.1:{free_port()}"
    for args in (("status", str(uuid.uuid4())), ("submit", files["tiny"])):
        assert_one_line_error(voi_sweep(*args, "--url", url), f"cannot reach {url}: ")


def test_missing_or_wrong_token_is_one_line(server, files):
    assert_one_line_error(voi_sweep("list", "--url", server.url, token=False), "needs a token", "--token")
    assert_one_line_error(voi_sweep("list", "--url", server.url, "--token", "wrong"), "needs a token")
    assert_one_line_error(voi_sweep("submit", files["tiny"], "--url", server.url,
                                    env={"VOI_SWEEP_TOKEN": "wrong"}), "needs a token")


def test_token_flag_overrides_the_environment(server):
    assert voi_sweep("list", "--url", server.url, "--token", TOKEN, token=False).returncode == 0
    assert voi_sweep("list", "--url", server.url, "--token", TOKEN,
                     env={"VOI_SWEEP_TOKEN": "wrong"}).returncode == 0


def test_malformed_url_is_one_line():
    assert_one_line_error(voi_sweep("list", "--url", "127.0.0.1:8000"), "not an http(s) URL")


RETITLE = "\x1b]0;pwned\x07\x1b[2J"
"""An OSC sequence that retitles the terminal, then a CSI that clears it."""


def test_a_name_with_control_characters_is_refused_at_submit_and_never_reaches_the_terminal(server, tmp_path):
    # Refused at the field since issue 25 (a stored one would still be printed escaped:
    # see test_the_summary_table_escapes_the_labels)
    from service.client import Client, InvalidRequest

    with Client(server.url, token=TOKEN) as client:
        with pytest.raises(InvalidRequest, match=r"name: must not hold control or bidirectional characters: U\+001B"):
            client.submit(sweep_document(name=f"{RETITLE}tiny", theta=(1.5,)))
    path = tmp_path / "retitle.json"
    path.write_text(json.dumps(sweep_document(name=f"{RETITLE}tiny", theta=(1.5,))))
    result = voi_sweep("submit", path, "--url", server.url)
    line = assert_one_line_error(result, "name: must not hold control or bidirectional characters: U+001B")
    assert "\x1b" not in line and "\x07" not in line


def test_the_summary_table_escapes_the_labels():
    import numpy as np
    import xarray as xr

    shape = (1, 1, 1)
    dataset = xr.Dataset(
        {"J_opt": (("system", "theta"), [[0.5]]), "cost": (("system", "theta", "policy"), np.ones(shape)),
         "cost_se": (("system", "theta", "policy"), np.zeros(shape))},
        coords={"system": [f"{RETITLE}paper"], "theta": [1.0], "policy": ["voi"]})
    table = service.cli.summary_table(dataset)
    assert "\x1b" not in table and "\x07" not in table
    assert table.splitlines()[1].split()[:2] == ["\\x1b]0;pwned\\x07\\x1b[2Jpaper", "1.000"]


# -- main(): which errors are refusals -----------------------------------------------


def _refusals():
    from service.client import NotFound
    from service.errors import Conflict
    from storage.errors import SweepNotFound
    from workers.errors import ArgumentError

    return [service.cli.UserError("a user error"), ArgumentError("theta: must be > 0"),
            SweepNotFound("0000"), Conflict("already ended"),
            NotFound({"status": 404, "detail": "no sweep with id 0000"}, 404)]


@pytest.mark.parametrize("error", _refusals(), ids=lambda error: type(error).__name__)
def test_main_prints_each_refusal_as_one_line(monkeypatch, capsys, error):
    def refuse(args):
        raise error

    monkeypatch.setattr(service.cli, "command_example", refuse)
    assert service.cli.main(["example", "paper"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("voi-sweep: error: ")


def test_main_lets_a_defect_raise(monkeypatch):
    def defect(args):
        raise RuntimeError("a bug")

    monkeypatch.setattr(service.cli, "command_example", defect)
    with pytest.raises(RuntimeError):
        service.cli.main(["example", "paper"])


def test_main_refuses_a_malformed_environment(monkeypatch, capsys):
    monkeypatch.setitem(os.environ, "VOI_SWEEP_MAX_RUNNING", "many")
    assert service.cli.main(["list", "--url", "http://127.0.0.1:1"]) == 2
    assert capsys.readouterr().err.startswith("voi-sweep: error: invalid configuration: max_running")


def test_client_commands_start_without_xarray_zarr_fastapi_or_dask():
    """A client command (list, status, cancel...) reads its settings and talks HTTP: it
    loads none of the service's heavy libraries (it took 0.85 s with them, 0.3 s without)."""
    heavy = ("xarray", "zarr", "fastapi", "dask", "scipy")
    code = ("import sys, service.cli, service.client, service.config, storage.errors; "
            f"print([name for name in {heavy!r} if name in sys.modules])")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert loaded.stdout.strip() == "[]"
