"""The Python client against a real ``voi-sweep serve`` (tests/server.py).

One server per module, one tiny finished sweep that most tests read, and a second
server with a token for the tests of authentication. Faults that a real server cannot
be made to show on cue (a transient 503, a read timeout, a failed connect) come from
an ``httpx.MockTransport``.
"""
from __future__ import annotations

import json
import socket
import struct
import threading
import uuid

import httpx
import numpy as np
import pytest
import xarray as xr

from server import Server, free_port
from service.client import (
    ApiError, Client, Conflict, InvalidRequest, NotFound, ServerError, Sweep, SweepFailed,
    SweepList, Unauthorized, Unreachable,
)
from waiting import allow, sweep_seconds, wait_for

TOKEN = "s3cret"
PAPER = {"A": [[1.3, 0], [0, -1.1]], "B": [[0.1], [0.1]], "C": [[1, 0], [0, 1]],
         "W": [[0.001, 0], [0, 0.001]], "V": [[0.001, 0], [0, 0.001]],
         "Q": [[1, 0], [0, 1]], "R": [[1]]}


def sweep_document(labels=("paper",), theta=(0.2, 1.5), *, trials=50, horizon=100,
                   name="tiny") -> dict:
    """A sweep file of the paper's plant, its unstable pole moved a little per label."""
    systems = []
    for index, label in enumerate(labels):
        A = [row[:] for row in PAPER["A"]]
        A[0][0] = 1.3 - 0.1 * index
        systems.append({"label": label, **PAPER, "A": A})
    return {"name": name, "systems": systems, "theta": list(theta),
            "monte_carlo": {"trials": trials, "horizon": horizon, "parameters": 10, "seed": 3},
            "closed_loop": {"trials": 4, "horizon": 50}}


SLOW = sweep_document(("paper", "milder", "mildest"), (0.2, 0.6, 1.5, 3.0, 4.0), trials=50,
                      horizon=400, name="slow")
"""Some seconds of work: long enough to be cancelled before it ends."""


FINISHED = sweep_document(("paper", "milder"), (0.2, 1.5))
FINISHED["systems"][1]["A"][0][1] = 0.05  # A[0, 1] != A[1, 0]: a transposed matrix shows
"""The sweep of the ``finished`` fixture."""


def asymmetric_W() -> dict:
    document = sweep_document()
    document["systems"][0]["W"] = [[0.001, 0.0005], [0.0, 0.001]]
    return document


def settle(url: str) -> None:
    """Wait until the server runs no sweep, not even a cancelled one that is winding down.

    A sweep submitted while another sweep's coordinator ends can lose a race on its store
    (see the report on service/jobs.py), so the tests submit only once the server is idle.
    """
    wait_for(lambda: not httpx.get(f"{url}/health", timeout=allow(0.5)).json()["sweeps"]["running"],
             "the server to run no sweep", 3, interval=0.05)


def local_dataset(server: Server, sweep_id: str) -> xr.Dataset:
    """The server's own store of the sweep, opened from its disk."""
    return xr.open_zarr(server.data / "sweeps" / sweep_id / "dataset.zarr", zarr_format=3,
                        consolidated=True)


def assert_same_dataset(remote: xr.Dataset, local: xr.Dataset) -> None:
    remote, local = remote.load(), local.load()
    assert set(remote.variables) == set(local.variables)
    for name in local.variables:
        np.testing.assert_array_equal(remote[name].values, local[name].values, err_msg=name)  # NaN == NaN
    xr.testing.assert_identical(remote, local)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with Server(tmp_path_factory.mktemp("client") / "data") as running:
        yield running


@pytest.fixture(scope="module")
def client(server):
    with Client(server.url) as connected:
        yield connected


@pytest.fixture(scope="module")
def finished(client, tmp_path_factory) -> Sweep:
    """A succeeded sweep of two systems and two thetas, submitted from a file."""
    path = tmp_path_factory.mktemp("files") / "tiny.json"
    path.write_text(json.dumps(FINISHED))
    sweep = client.submit(path)
    sweep.wait(progress=False, poll=0.1, timeout=allow(sweep_seconds(4)))
    settle(client.url)
    return sweep


@pytest.fixture(scope="module")
def token_server(tmp_path_factory):
    with Server(tmp_path_factory.mktemp("token") / "data", env={"VOI_SWEEP_TOKEN": TOKEN}) as running:
        yield running


# -- results -------------------------------------------------------------------------


def test_dataset_over_http_equals_the_local_store(server, finished):
    assert_same_dataset(finished.dataset(), local_dataset(server, finished.id))


def test_select_equals_the_dataset_theta_nearest(finished):
    dataset = finished.dataset().load()
    cost = finished.select("cost", system="milder", theta=0.25, policy=["voi", "greedy"])
    expected = dataset.cost.sel(system="milder", policy=["voi", "greedy"]).sel(theta=0.25, method="nearest")
    assert cost.dims == expected.dims == ("policy",)
    np.testing.assert_array_equal(cost.values, expected.values)
    assert float(cost.theta) == 0.2 and str(cost.system.values) == "milder"
    assert list(cost.policy.values) == ["voi", "greedy"]


def test_select_reads_null_as_nan(finished):
    dataset = finished.dataset().load()
    param = finished.select("param")
    assert np.isnan(dataset.param.values).any(), "a policy without a parameter has NaN"
    np.testing.assert_array_equal(param.values, dataset.param.values)  # NaN where NaN
    assert param.dims == dataset.param.dims
    np.testing.assert_array_equal(param.theta.values, dataset.theta.values)


def test_select_several_thetas_of_a_grid_function(finished):
    dataset = finished.dataset().load()
    h = finished.select("h", system="paper", theta=[1.4, 0.3])
    expected = dataset.h.sel(system="paper").sel(theta=[1.4, 0.3], method="nearest")
    assert h.dims == expected.dims
    np.testing.assert_array_equal(h.values, expected.values)
    np.testing.assert_array_equal(h.theta.values, [1.5, 0.2])


def test_select_of_an_unknown_label_is_invalid(finished):
    with pytest.raises(InvalidRequest) as caught:
        finished.select("cost", system="nosuch")
    assert [field for field, _ in caught.value.errors] == ["query.system"]


def test_matrices_keep_their_rows_and_columns_over_rest_and_in_the_client(server, finished):
    """A of "milder" has A[0, 1] = 0.05 and A[1, 0] = 0; B is 2 x 1, so B[1, 0] = 0.1 and
    B[0, 1] is padding (NaN). The same entries from the data route (its JSON, and the
    client's select by position) and from the dataset (the Zarr route)."""
    A = np.array(FINISHED["systems"][1]["A"])
    dataset = finished.dataset().load()
    route = f"{server.url}/sweeps/{finished.id}/data"
    raw = httpx.get(f"{route}/A", params={"system": "milder"}, timeout=allow(3)).json()
    assert raw["dims"] == ["row", "col"] and raw["values"] == A.tolist()
    for row, col in ((0, 1), (1, 0)):
        cell = {"system": "milder", "row": row, "col": col}
        assert httpx.get(f"{route}/A", params=cell, timeout=allow(3)).json()["values"] == A[row, col]
        assert finished.select("A", **cell).item() == A[row, col]
        assert dataset.A.sel(cell).item() == A[row, col]
    B = [[0.1, np.nan], [0.1, np.nan]]
    selected = finished.select("B", system="paper")
    assert selected.dims == ("row", "col")
    np.testing.assert_array_equal(selected.values, B)
    np.testing.assert_array_equal(dataset.B.sel(system="paper").transpose("row", "col").values, B)


@pytest.mark.parametrize("kind, selection", [("tradeoff", {}), ("value", {"system": "paper", "theta": 1.5})])
def test_plot_writes_a_png(finished, tmp_path, kind, selection):
    path = finished.plot(kind, tmp_path / f"{kind}.png", **selection)
    assert path.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")


def test_download_is_the_dataset_as_netcdf(finished, tmp_path):
    path = finished.download(tmp_path / "sweep.nc")
    with xr.open_dataset(path, engine="h5netcdf") as downloaded:
        np.testing.assert_array_equal(downloaded.J_opt.values, finished.dataset().J_opt.values)
    assert not list(tmp_path.glob("*.part"))


# -- sweeps --------------------------------------------------------------------------


def test_finished_sweep_record(finished):
    record = finished.status()
    assert record["status"] == "succeeded"
    assert record["progress"] == {"done": 4, "total": 4, "failed": 0}
    assert record["sweep"]["name"] == "tiny" and record["errors"] == []


def test_sweeps_lists_newest_first_with_its_total(client, finished):
    page = client.sweeps(limit=1)
    assert isinstance(page, SweepList) and len(page) == 1 and page.total >= 1
    assert all(isinstance(sweep, Sweep) for sweep in page)
    assert finished.id in [sweep.id for sweep in client.sweeps(status="succeeded", limit=1000)]
    assert finished.id not in [sweep.id for sweep in client.sweeps(status="cancelled")]


def test_sweep_by_id_fetches_its_record(client, finished):
    again = client.sweep(finished.id)
    assert again.id == finished.id and again.record["status"] == "succeeded"


def test_submit_takes_json_text_and_a_dict_alike(client):
    for source in (json.dumps(asymmetric_W()), asymmetric_W()):
        with pytest.raises(InvalidRequest) as caught:
            client.submit(source)
        assert caught.value.errors == [("systems[0].W", "not symmetric")]


def test_wait_raises_sweep_failed_for_a_cancelled_sweep(client):
    sweep = client.submit(SLOW)
    record = sweep.cancel()
    assert record["status"] == "cancelled"
    with pytest.raises(SweepFailed) as caught:
        sweep.wait(progress=False, poll=0.1, timeout=allow(3))
    settle(client.url)
    assert caught.value.record["status"] == "cancelled"
    assert caught.value.record["id"] == sweep.id
    assert "cancelled" in str(caught.value)


def test_cancel_of_an_ended_sweep_is_a_conflict(finished):
    with pytest.raises(Conflict) as caught:
        finished.cancel()
    assert caught.value.status == 409 and caught.value.problem["status"] == 409


def test_purge_deletes_the_sweep(client, server):
    sweep = client.submit(sweep_document(theta=(1.5,)))
    assert sweep.cancel(purge=True) is None
    with pytest.raises(NotFound):
        sweep.status()
    assert not (server.data / "sweeps" / sweep.id).exists()


def test_health(client):
    health = client.health()
    assert health["status"] == "ok" and health["dask"]["workers"] == 1


# -- typed errors --------------------------------------------------------------------


def test_unknown_id_is_not_found(client):
    unknown = str(uuid.uuid4())
    with pytest.raises(NotFound) as caught:
        client.sweep(unknown)
    error = caught.value
    assert isinstance(error, ApiError) and error.status == 404
    assert error.problem["instance"] == f"/sweeps/{unknown}"
    assert unknown in error.detail and error.errors == []
    with pytest.raises(NotFound):
        Sweep(client, unknown).dataset()


def test_invalid_sweep_file_names_each_fault_by_its_field(client):
    document = asymmetric_W()
    document["theta"] = [0.2, -1.0]
    with pytest.raises(InvalidRequest) as caught:
        client.submit(document)
    error = caught.value
    assert error.status == 422 and error.problem["status"] == 422
    fields = [field for field, _ in error.errors]
    assert "systems[0].W" in fields and ("systems[0].W", "not symmetric") in error.errors
    assert len(fields) >= 2, "every fault, not only the first"
    assert "\n" not in str(error) and "systems[0].W: not symmetric" in str(error)


def test_a_file_that_is_not_json_is_invalid(client, tmp_path):
    path = tmp_path / "broken.json"
    path.write_text("{not json")
    with pytest.raises(InvalidRequest) as caught:
        client.submit(path)
    assert [field for field, _ in caught.value.errors] == ["body"]


def test_a_missing_file_is_file_not_found(client, tmp_path):
    with pytest.raises(FileNotFoundError):
        client.submit(tmp_path / "absent.json")


def test_unreachable_server_raises_unreachable():
    url = f"http://127.0.0.1:{free_port()}"
    with Client(url, retries=1) as nowhere:
        with pytest.raises(Unreachable) as caught:
            nowhere.health()
    assert caught.value.status is None
    assert str(caught.value).startswith(f"cannot reach {url}: ")


# -- the token -----------------------------------------------------------------------


def test_wrong_or_missing_token_is_unauthorized(token_server):
    for token in ("wrong", None):
        with Client(token_server.url, token=token) as client:
            with pytest.raises(Unauthorized) as caught:
                client.sweeps()
            assert caught.value.status == 401
            assert client.health()["status"] == "ok"  # /health needs no token


def test_right_token_submits_waits_and_opens_the_dataset(token_server, tmp_path):
    with Client(token_server.url, token=TOKEN) as client:
        sweep = client.submit(sweep_document(theta=(1.5,)))
        sweep.wait(progress=False, poll=0.1, timeout=allow(sweep_seconds(1)))
        assert_same_dataset(sweep.dataset(), local_dataset(token_server, sweep.id))
        assert sweep.select("J_opt", system="paper", theta=1.5).ndim == 0
        assert sweep.plot("costs", tmp_path / "costs.png").read_bytes().startswith(b"\x89PNG")
        assert [s.id for s in client.sweeps()] == [sweep.id]
    with Client(token_server.url, token="wrong") as stranger:
        with pytest.raises(Unauthorized):
            Sweep(stranger, sweep.id).dataset()


# -- retries (the faults come from a MockTransport) ----------------------------------


class Script:
    """A transport that answers each request with the next of ``answers`` and counts.

    An answer is a status (a problem+json of that status), an exception class (raised),
    or an ``httpx.Response``.
    """

    def __init__(self, *answers):
        self.answers = list(answers)
        self.requests: list[httpx.Request] = []
        self.lock = threading.Lock()

    def __call__(self, request: httpx.Request) -> httpx.Response:
        with self.lock:
            self.requests.append(request)
            answer = self.answers.pop(0) if len(self.answers) > 1 else self.answers[0]
        if isinstance(answer, type) and issubclass(answer, Exception):
            raise answer("scripted fault", request=request)
        if isinstance(answer, httpx.Response):  # a fresh copy: a response is read once
            return httpx.Response(answer.status_code, headers=answer.headers, content=answer.content)
        return httpx.Response(answer, json={"title": "scripted", "status": answer, "detail": f"status {answer}"},
                              headers={"content-type": "application/problem+json"})

    def client(self, retries: int = 3) -> Client:
        return Client("http://api.test", retries=retries, transport=httpx.MockTransport(self))


HEALTHY = httpx.Response(200, json={"status": "ok", "dask": {}, "sweeps": {}})
ACCEPTED = httpx.Response(202, json={"id": "7f0c4b44-6a55-4a5e-9d3e-2a5b8f7f2a10", "status": "queued"})


@pytest.mark.parametrize("fault", [503, 502, 504, httpx.ReadTimeout, httpx.ConnectError,
                                   httpx.RemoteProtocolError])
def test_get_is_retried_after_a_transient_fault(fault):
    script = Script(fault, HEALTHY)
    with script.client() as client:
        assert client.health()["status"] == "ok"
    assert [r.method for r in script.requests] == ["GET", "GET"]


def test_get_gives_up_after_its_retries():
    script = Script(503)
    with script.client(retries=2) as client:
        with pytest.raises(ServerError) as caught:
            client.health()
    assert caught.value.status == 503 and len(script.requests) == 3


@pytest.mark.parametrize("fault", [503, httpx.ReadTimeout, httpx.RemoteProtocolError])
def test_post_is_not_retried_once_sent(fault):
    script = Script(fault, ACCEPTED)
    with script.client() as client:
        with pytest.raises((ServerError, Unreachable)):
            client.submit(sweep_document())
    assert len(script.requests) == 1


def test_post_is_retried_when_the_connection_failed():
    script = Script(httpx.ConnectError, ACCEPTED)
    with script.client() as client:
        sweep = client.submit(sweep_document())
    assert sweep.id == ACCEPTED.json()["id"]
    assert [r.method for r in script.requests] == ["POST", "POST"]


def test_a_4xx_is_not_retried():
    script = Script(404, HEALTHY)
    with script.client() as client:
        with pytest.raises(NotFound):
            client.health()
    assert len(script.requests) == 1


def test_an_answer_without_problem_details_still_raises_typed():
    script = Script(httpx.Response(500, text="<html>oops</html>", headers={"content-type": "text/html"}))
    with script.client(retries=0) as client:
        with pytest.raises(ServerError) as caught:
            client.health()
    assert caught.value.status == 500 and caught.value.detail == "<html>oops</html>"


# -- retries on a real socket -----------------------------------------------------------


class Dropping:
    """A server on a loopback socket that reads each request and answers ``answer``, or
    drops the connection unanswered: closed (FIN) or reset (RST), after the whole
    request or after its headers only (``whole=False``: the body is still coming).

    ``requests`` counts the requests whose headers arrived. Not listening until
    ``listen()`` when ``listening`` is False: a connect to it is refused.
    """

    def __init__(self, *, reset: bool = False, whole: bool = True, answer: bytes | None = None,
                 listening: bool = True):
        self.reset, self.whole, self.answer = reset, whole, answer
        self.requests: list[bytes] = []
        self.socket = socket.socket()
        self.socket.bind(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.socket.getsockname()[1]}"
        self.thread = threading.Thread(target=self._serve, daemon=True)
        if listening:
            self.listen()

    def listen(self) -> None:
        self.socket.listen()
        self.thread.start()

    def _serve(self) -> None:
        while True:
            try:
                connection, _ = self.socket.accept()
            except OSError:
                return  # closed
            with connection:
                connection.settimeout(30)
                data = b""
                while b"\r\n\r\n" not in data and (chunk := connection.recv(65536)):
                    data += chunk
                head, _, body = data.partition(b"\r\n\r\n")
                self.requests.append(head.split(b"\r\n")[0])
                length = next((int(line.split(b":")[1]) for line in head.split(b"\r\n")
                               if line.lower().startswith(b"content-length:")), 0)
                while self.whole and len(body) < length and (chunk := connection.recv(65536)):
                    body += chunk
                if self.answer is not None:
                    connection.sendall(self.answer)
                elif self.reset:
                    connection.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))

    def __enter__(self) -> Dropping:
        return self

    def __exit__(self, *exc) -> None:
        self.socket.close()


def attempts_of(client: Client) -> list[str]:
    """The methods of the requests ``client`` starts to send (each before it connects)."""
    started: list[str] = []
    client._http.event_hooks["request"].append(lambda request: started.append(request.method))
    return started


@pytest.mark.parametrize("reset, whole", [(False, True), (True, True), (True, False)],
                         ids=["closed after the request", "reset after the request",
                              "reset while the body is sent"])
def test_a_post_is_never_sent_again_once_it_may_have_arrived(reset, whole):
    # a body large enough that a reset after the headers breaks its sending
    body = json.dumps({**sweep_document(), "padding": " " * (0 if whole else 32 * 2**20)})
    with Dropping(reset=reset, whole=whole) as server, Client(server.url, retries=3) as client:
        started = attempts_of(client)
        with pytest.raises(Unreachable) as caught:
            client.submit(body)
        assert started == ["POST"] and len(server.requests) == 1
        assert "the server may have acted on the POST" in str(caught.value)
        # a GET that meets the same fault is sent again, up to its retries
        with pytest.raises(Unreachable):
            client.health()
        assert started == ["POST"] + ["GET"] * 4 and len(server.requests) == 5


def test_a_post_whose_connection_was_refused_is_sent_once_it_connects():
    record = json.dumps({"id": "7f0c4b44-6a55-4a5e-9d3e-2a5b8f7f2a10", "status": "queued"}).encode()
    answer = (b"HTTP/1.1 202 Accepted\r\nContent-Type: application/json\r\nConnection: close\r\n"
              b"Content-Length: " + str(len(record)).encode() + b"\r\n\r\n" + record)
    with Dropping(answer=answer, listening=False) as server, Client(server.url, retries=3) as client:
        started = attempts_of(client)
        # the first attempt is refused (bound, not listening); the second finds it listening
        client._http.event_hooks["request"].append(lambda request: len(started) == 2 and server.listen())
        assert client.submit(sweep_document()).id == "7f0c4b44-6a55-4a5e-9d3e-2a5b8f7f2a10"
    assert started == ["POST", "POST"] and server.requests == [b"POST /sweeps HTTP/1.1"]


# -- wait ----------------------------------------------------------------------------


def record(status: str, done: int, failed: int = 0, total: int = 2) -> httpx.Response:
    return httpx.Response(200, json={"id": "7f0c4b44-6a55-4a5e-9d3e-2a5b8f7f2a10", "name": "tiny",
                                     "status": status, "errors": [],
                                     "progress": {"done": done, "total": total, "failed": failed}})


def test_wait_shows_cells_done_and_failed(capsys):
    script = Script(record("queued", 0), record("running", 1), record("succeeded", 2))
    with script.client() as client:
        final = Sweep(client, "7f0c4b44-6a55-4a5e-9d3e-2a5b8f7f2a10").wait(poll=0.01)
    assert final["status"] == "succeeded"
    shown = capsys.readouterr().err
    assert "2/2" in shown and "failed=0" in shown


def test_wait_shows_the_name_with_its_control_characters_escaped(capsys):
    named = httpx.Response(200, json={**record("succeeded", 2).json(), "name": "\x1b]0;pwned\x07tiny"})
    with Script(named).client() as client:
        Sweep(client, "7f0c4b44-6a55-4a5e-9d3e-2a5b8f7f2a10").wait(poll=0.01)
    shown = capsys.readouterr().err
    assert "\x1b]" not in shown and "\x07" not in shown and "\\x1b]0;pwned\\x07tiny" in shown


def test_wait_says_queued_and_counts_time_only_from_when_the_sweep_runs(capsys, monkeypatch):
    import tqdm.std

    clock = [0.0]
    monkeypatch.setattr(tqdm.std, "time", lambda: clock[0])
    # each look at the sweep with the seconds since the last: four minutes in the queue,
    # then two cells in two seconds
    answers = [(record("queued", 0), 60.0)] * 3 + [(record("running", 0), 60.0), (record("running", 1), 1.0),
                                                     (record("succeeded", 2), 1.0)]

    def answer(request: httpx.Request) -> httpx.Response:
        response, seconds = answers.pop(0) if len(answers) > 1 else answers[0]
        clock[0] += seconds
        return httpx.Response(200, content=response.content, headers=response.headers)

    with Client("http://api.test", transport=httpx.MockTransport(answer)) as client:
        Sweep(client, "7f0c4b44-6a55-4a5e-9d3e-2a5b8f7f2a10").wait(poll=0.001)
    shown = capsys.readouterr().err
    assert "tiny (queued)" in shown
    final = shown.replace("\r", "\n").strip().splitlines()[-1]
    assert final.startswith("tiny: 100%") and "2/2 [00:02<00:00" in final, final
    assert "1.00s/cell" in final or "1.00cell/s" in final, final


def test_wait_raises_sweep_failed_for_a_failed_sweep():
    script = Script(record("running", 1), record("failed", 1, failed=1))
    with script.client() as client:
        with pytest.raises(SweepFailed) as caught:
            Sweep(client, "7f0c4b44-6a55-4a5e-9d3e-2a5b8f7f2a10").wait(progress=False, poll=0.01)
    assert caught.value.record["progress"]["failed"] == 1


def test_wait_gives_up_after_its_timeout():
    script = Script(record("running", 1))
    with script.client() as client:
        with pytest.raises(TimeoutError):
            Sweep(client, "7f0c4b44-6a55-4a5e-9d3e-2a5b8f7f2a10").wait(progress=False, poll=0.01, timeout=0.1)


def test_public_names_are_pinned():
    import service.client

    assert sorted(service.client.__all__) == sorted([
        "Client", "Sweep", "SweepList", "ApiError", "Unauthorized", "NotFound", "Conflict",
        "TooLarge", "InvalidRequest", "ServerError", "Unreachable", "SweepFailed"])
    assert all(issubclass(getattr(service.client, name), ApiError) for name in
               ("Unauthorized", "NotFound", "Conflict", "TooLarge", "InvalidRequest", "ServerError",
                "Unreachable"))
