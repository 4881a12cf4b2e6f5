"""The REST API on a real server: a ``voi-sweep serve`` subprocess on 127.0.0.1 with its
embedded Dask cluster, real Zarr stores on disk, real kills.

Sweeps are tiny (scalar or paper plants, 50 trials x 100 steps), so each claim is
checked on the real machinery in seconds.
"""
from __future__ import annotations

import io
import json
import socket
import time
import uuid
from pathlib import Path

import httpx
import matplotlib.image
import numpy as np
import pandas as pd
import pytest
import xarray as xr

from server import Server
from waiting import allow, sweep_seconds, wait_for

TERMINAL = ("succeeded", "failed", "cancelled")


def scalar_system(label: str, a: float = 1.2) -> dict:
    return {"label": label, "A": a, "B": 1, "C": 1, "W": 1, "V": 1, "Q": 1, "R": 1}


def tiny_sweep(name: str = "tiny", systems: int = 2, thetas=(0.5, 2.0, 5.0)) -> dict:
    return {
        "name": name,
        "systems": [scalar_system(f"s{i}", 1.1 + 0.1 * i) for i in range(systems)],
        "theta": list(thetas),
        "monte_carlo": {"trials": 50, "horizon": 100, "parameters": 10, "seed": 3},
    }


def finished(http: httpx.Client, sweep_id: str) -> dict:
    """The sweep's record once it has ended, waited for as long as its cells need."""
    def record():
        answer = http.get(f"/sweeps/{sweep_id}").json()
        return answer if answer["status"] in TERMINAL else None

    cells = http.get(f"/sweeps/{sweep_id}").json()["progress"]["total"]
    return wait_for(record, f"sweep {sweep_id} to end", sweep_seconds(cells))


def submit(http: httpx.Client, document: dict) -> str:
    response = http.post("/sweeps", json=document)
    assert response.status_code == 202, response.text
    return response.json()["id"]


def local_store(server: Server, sweep_id: str) -> Path:
    return server.data / "sweeps" / sweep_id / "dataset.zarr"


def assert_same_variables(actual: xr.Dataset, expected: xr.Dataset) -> None:
    assert sorted(actual.variables) == sorted(expected.variables)
    for name in expected.variables:
        have, want = actual[name].values, expected[name].values
        assert have.dtype == want.dtype, name
        assert np.array_equal(have, want, equal_nan=want.dtype.kind == "f"), name


def assert_problem(response: httpx.Response, status: int) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    problem = response.json()
    assert problem["status"] == status and problem["title"] and problem["detail"]
    return problem


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with Server(tmp_path_factory.mktemp("api") / "data", args=["--allowed-host", "voi.example"]) as running:
        yield running


@pytest.fixture(scope="module")
def http(server):
    with httpx.Client(base_url=server.url, timeout=allow(3)) as client:
        yield client


@pytest.fixture(scope="module")
def done_sweep(http) -> str:
    sweep_id = submit(http, tiny_sweep("finished"))
    assert finished(http, sweep_id)["status"] == "succeeded"
    return sweep_id


# --- sweeps ------------------------------------------------------------------------------


def test_submit_answers_202_with_location_and_the_sweep_runs_to_success(http):
    document = tiny_sweep("located")
    response = http.post("/sweeps", json=document)
    assert response.status_code == 202
    record = response.json()
    assert response.headers["location"] == f"/sweeps/{record['id']}"
    assert record["status"] in ("queued", "running") and record["sweep"] == document
    assert record["progress"]["total"] == 6
    final = finished(http, record["id"])
    assert final["status"] == "succeeded", final["errors"]
    assert final["progress"] == {"done": 6, "total": 6, "failed": 0}
    assert final["started_at"] <= final["finished_at"] and final["seconds"] > 0


def test_list_is_newest_first_paginated_and_filtered_by_status(http, done_sweep):
    ids = [submit(http, tiny_sweep(f"page{i}", systems=1, thetas=[1.0])) for i in range(3)]
    page = http.get("/sweeps", params={"limit": 2}).json()
    assert [s["id"] for s in page["sweeps"]] == ids[::-1][:2]
    assert page["limit"] == 2 and page["total"] >= 4
    second = http.get("/sweeps", params={"limit": 2, "offset": 1}).json()
    assert second["sweeps"][0]["id"] == ids[1]
    for sweep_id in ids:
        finished(http, sweep_id)
    succeeded = http.get("/sweeps", params={"status": "succeeded", "limit": 1000}).json()
    assert {*ids, done_sweep} <= {s["id"] for s in succeeded["sweeps"]}
    assert all(s["status"] == "succeeded" for s in succeeded["sweeps"])
    assert "sweep" not in page["sweeps"][0]  # the list leaves the (large) sweep files out
    assert_problem(http.get("/sweeps", params={"status": "done"}), 422)


def test_cancel_keeps_finished_cells_and_a_second_cancel_conflicts(http):
    document = tiny_sweep("cancelled", systems=4, thetas=[0.5, 1.0, 2.0, 4.0, 8.0])
    sweep_id = submit(http, document)
    record = http.delete(f"/sweeps/{sweep_id}")
    assert record.status_code == 200 and record.json()["status"] == "cancelled"
    assert finished(http, sweep_id)["status"] == "cancelled"
    problem = assert_problem(http.delete(f"/sweeps/{sweep_id}"), 409)
    assert "cannot go from cancelled" in problem["detail"]
    # what was done before the cancel is readable and consistent
    done = np.array(http.get(f"/sweeps/{sweep_id}/data/done").json()["values"])
    J = np.array(http.get(f"/sweeps/{sweep_id}/data/J_opt").json()["values"], dtype=float)
    assert np.isfinite(J[done]).all() and np.isnan(J[~done]).all()


def test_purge_deletes_the_sweep_and_its_data(http, server):
    sweep_id = submit(http, tiny_sweep("purged", systems=1, thetas=[1.0]))
    finished(http, sweep_id)
    assert local_store(server, sweep_id).exists()
    assert http.delete(f"/sweeps/{sweep_id}", params={"purge": "true"}).status_code == 204
    assert not (server.data / "sweeps" / sweep_id).exists()
    assert_problem(http.get(f"/sweeps/{sweep_id}"), 404)


def test_reads_kept_in_memory_follow_a_retry_and_a_purge(http, server):
    sweep_id = submit(http, tiny_sweep("retried", systems=2, thetas=[0.5, 2.0]))
    cancelled = http.delete(f"/sweeps/{sweep_id}").json()
    ended = finished(http, sweep_id)
    assert cancelled["status"] == ended["status"] == "cancelled"
    assert http.get(f"/sweeps/{sweep_id}").json() == ended  # the kept record, still right
    retried = http.post(f"/sweeps/{sweep_id}/retry").json()
    assert retried["status"] in ("queued", "running")
    assert http.get(f"/sweeps/{sweep_id}").json()["status"] in ("queued", "running", "succeeded")
    assert finished(http, sweep_id)["status"] == "succeeded"
    local = xr.open_zarr(local_store(server, sweep_id)).load()
    for _ in range(2):  # read, then read again from memory
        J = http.get(f"/sweeps/{sweep_id}/data/J_opt").json()["values"]
        assert J == local.J_opt.values.tolist() and np.isfinite(J).all()
    assert http.delete(f"/sweeps/{sweep_id}", params={"purge": "true"}).status_code == 204
    assert_problem(http.get(f"/sweeps/{sweep_id}"), 404)
    assert_problem(http.get(f"/sweeps/{sweep_id}/data/J_opt"), 404)


# --- refusals ----------------------------------------------------------------------------


def test_invalid_sweep_is_refused_with_the_field_path_of_every_fault(http):
    document = tiny_sweep("bad")
    document["systems"][0]["W"] = [[1, 0.5], [0.2, 1]]
    document["systems"][1]["label"] = "s0"
    document["theta"] = [1.0, -2.0]
    before = http.get("/sweeps").json()["total"]
    problem = assert_problem(http.post("/sweeps", json=document), 422)
    fields = {fault["field"] for fault in problem["errors"]}
    assert {"systems[0].W", "systems[1].label", "theta[1]"} <= fields, problem
    assert http.get("/sweeps").json()["total"] == before  # nothing registered


@pytest.mark.parametrize("body", [b"{not json", b"[]", b"", "{\"systems\": \"\u00e9\"}".encode()])
def test_malformed_bodies_are_422_not_500(http, body):
    assert_problem(http.post("/sweeps", content=body, headers={"content-type": "application/json"}), 422)


@pytest.mark.parametrize("content_type", ["text/plain", "application/x-www-form-urlencoded", None])
def test_a_sweep_not_sent_as_json_is_415(http, content_type):
    headers = {"content-type": content_type} if content_type else {}
    before = http.get("/sweeps").json()["total"]
    body = json.dumps(tiny_sweep("form")).encode()
    assert_problem(http.post("/sweeps", content=body, headers=headers), 415)
    assert http.get("/sweeps").json()["total"] == before


def test_a_sweep_over_the_limits_is_refused_naming_the_limit(http):
    document = tiny_sweep("huge")
    document["monte_carlo"].update(trials=10**6, horizon=10**6)
    problem = assert_problem(http.post("/sweeps", json=document), 422)
    assert "VOI_SWEEP_MAX_STEPS" in problem["detail"]
    assert problem["errors"][0]["field"] == "monte_carlo"


def test_a_body_over_the_limit_is_413_before_it_is_read_whole(http):
    huge = b"{" + b" " * (10 * 2**20 + 1) + b"}"
    assert_problem(http.post("/sweeps", content=huge, headers={"content-type": "application/json"}), 413)

    def chunks():  # no Content-Length: refused as it streams in
        for _ in range(11):
            yield b" " * 2**20

    assert_problem(http.post("/sweeps", content=chunks(), headers={"content-type": "application/json"}), 413)


def test_unknown_and_malformed_ids(http):
    assert_problem(http.get(f"/sweeps/{uuid.uuid4()}"), 404)
    for route in ("", "/dataset", "/data/J_opt", "/zarr/zarr.json", "/plots/costs.png", "/download"):
        assert_problem(http.get(f"/sweeps/{uuid.uuid4()}{route}"), 404)
        assert_problem(http.get(f"/sweeps/not-a-uuid{route}"), 422)
    assert_problem(http.delete(f"/sweeps/{uuid.uuid4()}"), 404)


@pytest.mark.parametrize("key", [
    "../../registry.sqlite3", "..%2F..%2Fregistry.sqlite3", "%2e%2e/%2e%2e/registry.sqlite3",
    "/etc/passwd", "%2Fetc%2Fpasswd", "J_opt/../../../registry.sqlite3", ".", "J_opt/c/..",
    "J_opt\\..\\..\\registry.sqlite3", "", "nope", "J_opt/c/9/9",
    # inside the store, but not as its own keys name it
    "J_opt/../zarr.json", "J_opt/./zarr.json", "./zarr.json", "J_opt/c/../zarr.json",
])
def test_zarr_route_serves_only_the_stores_keys(server, done_sweep, key):
    # raw request line: httpx would normalize the dots away before sending
    with socket.create_connection(("127.0.0.1", server.port), timeout=allow(1)) as sock:
        sock.sendall(f"GET /sweeps/{done_sweep}/zarr/{key} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                     "Connection: close\r\n\r\n".encode())
        answer = b""
        while chunk := sock.recv(65536):
            answer += chunk
    status = int(answer.split(b" ", 2)[1])
    assert status == 404, answer[:300]
    assert b"SQLite" not in answer and b"root:" not in answer


def test_zarr_route_serves_each_key_byte_for_byte(http, server, done_sweep):
    store = local_store(server, done_sweep)
    chunks = [path.relative_to(store).as_posix() for name in ("J_opt", "h", "done")
              for path in sorted((store / name / "c").rglob("*")) if path.is_file()]
    assert len(chunks) >= 3
    for key in ("zarr.json", "J_opt/zarr.json", *chunks):
        response = http.get(f"/sweeps/{done_sweep}/zarr/{key}")
        assert response.status_code == 200, key
        assert response.content == (store / key).read_bytes(), key
    assert http.head(f"/sweeps/{done_sweep}/zarr/zarr.json").status_code == 200


# --- reading results ---------------------------------------------------------------------


def test_zarr_over_http_equals_the_local_store(server, done_sweep):
    remote = xr.open_zarr(f"{server.url}/sweeps/{done_sweep}/zarr", zarr_format=3, consolidated=True)
    local = xr.open_zarr(local_store(server, done_sweep), zarr_format=3, consolidated=True)
    assert_same_variables(remote.load(), local.load())
    assert remote.attrs == local.attrs and remote.attrs["status"] == "succeeded"


def test_json_selection_by_label_and_nearest_theta(http, server, done_sweep):
    local = xr.open_zarr(local_store(server, done_sweep)).load()
    answer = http.get(f"/sweeps/{done_sweep}/data/cost",
                      params={"system": "s1", "theta": 1.9, "policy": "voi"}).json()
    assert answer["dims"] == [] and answer["coords"]["theta"] == 2.0
    assert answer["values"] == float(local.cost.sel(system="s1", theta=2.0, policy="voi"))
    grid = http.get(f"/sweeps/{done_sweep}/data/h", params={"system": "s0", "theta": 100}).json()
    assert grid["dims"] == ["g0"] and grid["coords"]["theta"] == 5.0
    want = local.h.sel(system="s0", theta=5.0).values
    assert np.array_equal(np.array(grid["values"], dtype=float), want, equal_nan=True)
    many = http.get(f"/sweeps/{done_sweep}/data/J_opt", params=[("theta", 0.4), ("theta", 6)]).json()
    assert many["dims"] == ["system", "theta"] and many["coords"]["theta"] == [0.5, 5.0]
    assert np.allclose(many["values"], local.J_opt.isel(theta=[0, 2]).values, rtol=0, atol=0)
    # nearest below, where the next theta above is another one
    below = http.get(f"/sweeps/{done_sweep}/data/J_opt", params=[("theta", 0.9), ("theta", 3.4)]).json()
    assert below["coords"]["theta"] == [0.5, 2.0]
    assert np.array_equal(below["values"], local.J_opt.isel(theta=[0, 1]).values)
    assert http.get(f"/sweeps/{done_sweep}/data/Psi_opt",
                    params={"system": "s0", "theta": 2.1}).json()["coords"]["theta"] == 2.0


def test_csv_selection_has_a_row_per_value_with_its_coordinates(http, server, done_sweep):
    local = xr.open_zarr(local_store(server, done_sweep)).load()
    response = http.get(f"/sweeps/{done_sweep}/data/cost", params={"theta": 0.5, "format": "csv"})
    assert response.headers["content-type"].startswith("text/csv")
    frame = pd.read_csv(io.StringIO(response.text))
    # each row says the loss its system was solved under (0: this sweep is lossless)
    assert list(frame.columns) == ["theta", "system", "policy", "loss", "cost"]
    assert len(frame) == 2 * 6 and (frame.theta == 0.5).all() and (frame.loss == 0).all()
    for row in frame.itertuples():
        assert row.cost == float(local.cost.sel(system=row.system, theta=0.5, policy=row.policy))


@pytest.mark.parametrize("params, field", [
    ({"system": "nope"}, "query.system"),
    ({"policy": "lqr"}, "query.policy"),
    ({"theta": "nan"}, "query.theta"),
    ({"theta": "abc"}, "query.theta"),
    ({"k": 3}, "query.k"),       # cost has no k
    ({"color": "red"}, "query.color"),
    ({"format": "xml"}, "query.format"),
])
def test_unknown_label_dim_or_value_is_422_naming_it(http, done_sweep, params, field):
    problem = assert_problem(http.get(f"/sweeps/{done_sweep}/data/cost", params=params), 422)
    assert problem["errors"][0]["field"].startswith(field), problem


def test_unknown_variable_is_422_naming_it(http, done_sweep):
    problem = assert_problem(http.get(f"/sweeps/{done_sweep}/data/nope"), 422)
    assert problem["errors"][0]["field"] == "path.variable" and "'nope'" in problem["detail"]


def test_dataset_info_describes_dims_variables_and_progress(http, done_sweep):
    info = http.get(f"/sweeps/{done_sweep}/dataset").json()
    assert info["dims"]["system"] == 2 and info["dims"]["theta"] == 3 and info["dims"]["policy"] == 6
    assert info["data_vars"]["cost"]["dims"] == ["system", "theta", "policy"]
    assert (info["done"], info["total"]) == (6, 6)
    assert json.loads(info["attrs"]["sweep"])["name"] == "finished"


def test_download_is_one_netcdf_file_equal_to_the_store(http, server, done_sweep, tmp_path):
    response = http.get(f"/sweeps/{done_sweep}/download")
    assert response.status_code == 200 and response.content[:4] == b"\x89HDF"
    path = tmp_path / "sweep.nc"
    path.write_bytes(response.content)
    with xr.open_dataset(path, engine="h5netcdf") as downloaded:
        local = xr.open_zarr(local_store(server, done_sweep)).load()
        for name in ("J_opt", "cost", "h", "done"):
            assert np.array_equal(downloaded[name].values, local[name].values, equal_nan=name != "done")
    assert not list((server.data / "sweeps" / done_sweep).glob("*.nc"))  # the temporary file is gone


@pytest.mark.parametrize("kind", ["value", "thresholds", "costs", "tradeoff", "excess"])
def test_plots_are_pngs(http, done_sweep, kind):
    response = http.get(f"/sweeps/{done_sweep}/plots/{kind}.png")
    assert response.status_code == 200 and response.content[:8] == b"\x89PNG\r\n\x1a\n"
    selected = http.get(f"/sweeps/{done_sweep}/plots/{kind}.png", params={"system": "s1", "theta": 2})
    assert selected.status_code == 200 and selected.content[:4] == b"\x89PNG"


def test_a_kept_value_figure_is_served_again_until_the_sweep_is_retried(server, http):
    sweep_id = submit(http, tiny_sweep("kept", systems=1, thetas=(0.5, 2.0)))
    http.delete(f"/sweeps/{sweep_id}")  # at once: few cells done, or none
    plots = server.data / "sweeps" / sweep_id / "plots"

    def value_figure():
        response = http.get(f"/sweeps/{sweep_id}/plots/value.png", params={"theta": 2.0})
        assert response.status_code == 200, response.text
        return response.content

    def kept(version_gone=None):
        """The figure, once a request has kept it (for a version other than the one given)."""
        content = value_figure()
        paths = list(plots.glob("*/value-*.png"))
        return content if paths and (version_gone is None or not version_gone.exists()) else None

    # kept once the sweep has ended and its coordinator has stopped writing
    first = wait_for(kept, "the figure to be kept", 12)
    (path,) = plots.glob("*/value-*.png")
    assert path.read_bytes() == first and value_figure() == first
    planted = b"\x89PNG\r\n\x1a\n planted"
    path.write_bytes(planted)
    assert value_figure() == planted  # read from the keep, not drawn again

    assert http.post(f"/sweeps/{sweep_id}/retry").status_code == 202
    assert finished(http, sweep_id)["status"] == "succeeded"
    # the first figure kept of the new version drops the earlier version's
    after = wait_for(lambda: kept(version_gone=path), "the retried sweep's figure to be kept", 12)
    assert after != planted and value_figure() == after
    image = matplotlib.image.imread(io.BytesIO(after), format="png")
    assert image.shape[0] >= 400 and image.shape[1] >= 600 and image[..., :3].std() > 0.05


def test_plot_selection_errors_name_the_field(http, done_sweep):
    problem = assert_problem(http.get(f"/sweeps/{done_sweep}/plots/value.png", params={"system": "x"}), 422)
    assert problem["errors"][0]["field"] == "query.system"
    assert_problem(http.get(f"/sweeps/{done_sweep}/plots/pie.png"), 422)


def test_health_answers_with_the_cluster(http):
    health = http.get("/health").json()
    assert health["status"] == "ok" and health["dask"]["workers"] == 1


def test_a_running_sweep_can_be_read_over_http_and_done_cells_are_complete(http, server):
    document = tiny_sweep("running", systems=6, thetas=[0.5, 1.0, 2.0, 4.0])
    sweep_id = submit(http, document)
    seen_partial = False
    # each look must come round faster than the sweep stays part way, on a loaded machine
    # too (at load 22 the sweep of 3 systems went from no cell done to all between two looks):
    # six systems, six blocks of cells; the store opened once, so that a look reads chunks only
    remote = xr.open_zarr(f"{server.url}/sweeps/{sweep_id}/zarr", zarr_format=3, consolidated=True)
    while True:
        record = http.get(f"/sweeps/{sweep_id}").json()
        status = record["status"]
        done = remote.done.values
        J, cost = remote.J_opt.values, remote.cost.values
        assert np.isfinite(J[done]).all() and np.isfinite(cost[done]).all()
        seen_partial |= bool(done.any() and not done.all())
        selection = http.get(f"/sweeps/{sweep_id}/data/J_opt")
        assert selection.status_code == 200
        # every cell done by the record read before: none kept from an older read
        landed = np.isfinite(np.array(selection.json()["values"], dtype=float)).sum()
        assert landed >= record["progress"]["done"]
        if status in TERMINAL:
            break
        time.sleep(0.05)
    assert status == "succeeded" and done.all()
    assert seen_partial, "never saw the sweep part way: the check above proved nothing"


# --- the service as a whole --------------------------------------------------------------


def test_three_sweeps_with_a_limit_of_two_one_queues_and_all_finish(tmp_path):
    with Server(tmp_path / "data", env={"VOI_SWEEP_MAX_RUNNING": "2"}) as server, \
            httpx.Client(base_url=server.url, timeout=allow(3)) as http:
        ids = [submit(http, tiny_sweep(f"q{i}", systems=2, thetas=[0.5, 1.0, 2.0])) for i in range(3)]
        statuses = [http.get(f"/sweeps/{i}").json()["status"] for i in ids]
        assert statuses == ["running", "running", "queued"]
        assert http.get("/health").json()["sweeps"]["running"] == 2
        records = [finished(http, i) for i in ids]
        assert [r["status"] for r in records] == ["succeeded"] * 3
        # first in, first out: the queued one started only after one of the others ended
        assert records[2]["started_at"] >= min(records[0]["finished_at"], records[1]["finished_at"])


# Slow (10 s): the same claim runs by default on the deployed topology, in
# test_drills.test_api_killed_mid_sweep_and_started_again_resumes_to_an_identical_dataset;
# an embedded cluster killed with its coordinator is test_sweep's coordinator drill.
@pytest.mark.slow
def test_api_killed_mid_sweep_resumes_to_an_identical_dataset(tmp_path):
    document = tiny_sweep("restart", systems=4, thetas=[0.5, 2.0, 5.0])
    server = Server(tmp_path / "data").start()
    try:
        with httpx.Client(base_url=server.url, timeout=allow(3)) as http:
            reference = submit(http, document)
            finished(http, reference)
            sweep_id = submit(http, document)
            wait_for(lambda: 0 < http.get(f"/sweeps/{sweep_id}").json()["progress"]["done"],
                       "the first cells")
        server.kill()
        before = xr.open_zarr(local_store(server, sweep_id)).done.values
        assert 0 < before.sum() < before.size, "killed too late to prove anything"
        server.start()  # the same data root, a new process
        with httpx.Client(base_url=server.url, timeout=allow(3)) as http:
            record = finished(http, sweep_id)
            assert record["status"] == "succeeded", record["errors"]
    finally:
        server.stop()
    resumed = xr.open_zarr(local_store(server, sweep_id)).load()
    uninterrupted = xr.open_zarr(local_store(server, reference)).load()
    assert_same_variables(resumed, uninterrupted)


TOKEN = "s3cret"
OPEN_ROUTES = ("/health", "/login", "/logout", "/static/style.css")
"""The routes a server with a token answers without it (the pages answer with the login form)."""


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    """A server with a token. Wrong tokens from 127.0.0.1 may reach 50 a minute here
    (the tests of the limit itself connect from 127.0.0.2)."""
    with Server(tmp_path_factory.mktemp("secured") / "data",
                env={"VOI_SWEEP_TOKEN": TOKEN, "VOI_SWEEP_MAX_FAILED_LOGINS": "50"}) as running:
        yield running


def client_of(server: Server, token: str | None = None, *, address: str = "127.0.0.1",
              cookies: dict | None = None) -> httpx.Client:
    """An httpx client of ``server`` from the loopback ``address``, with a bearer token."""
    headers = {"Authorization": f"Bearer {token}"} if token is not None else {}
    return httpx.Client(base_url=server.url, timeout=allow(3), headers=headers, cookies=cookies,
                        transport=httpx.HTTPTransport(local_address=address))


def test_with_a_token_every_route_but_the_open_ones_needs_it(secured):
    anonymous, wrong, right = client_of(secured), client_of(secured, "nope"), client_of(secured, TOKEN)
    for route in OPEN_ROUTES:
        assert anonymous.get(route).status_code < 400, route
    sweep_id = submit(right, tiny_sweep("secret", systems=1, thetas=[1.0]))
    for client in (anonymous, wrong):
        for method, route in (("GET", "/sweeps"), ("POST", "/sweeps"), ("GET", f"/sweeps/{sweep_id}"),
                              ("DELETE", f"/sweeps/{sweep_id}"), ("GET", f"/sweeps/{sweep_id}/data/J_opt"),
                              ("GET", f"/sweeps/{sweep_id}/zarr/zarr.json"),
                              ("GET", f"/sweeps/{sweep_id}/plots/costs.png"),
                              ("GET", f"/sweeps/{sweep_id}/download"), ("GET", f"/sweeps/{uuid.uuid4()}"),
                              ("GET", "/openapi.json"), ("GET", "/docs"), ("GET", "/redoc")):
            response = client.request(method, route, json=tiny_sweep() if method == "POST" else None)
            assert_problem(response, 401)
            assert response.headers["www-authenticate"] == "Bearer"
    assert finished(right, sweep_id)["status"] == "succeeded"
    assert right.get(f"/sweeps/{sweep_id}/zarr/zarr.json").status_code == 200
    assert right.get("/openapi.json").json()["info"]["title"] == "voi-sweep"
    assert "/openapi.json" in right.get("/docs").text
    remote = xr.open_zarr(f"{secured.url}/sweeps/{sweep_id}/zarr", zarr_format=3, consolidated=True,
                          storage_options={"headers": {"Authorization": f"Bearer {TOKEN}"}})
    assert remote.done.values.all()
    for client in (anonymous, wrong, right):
        client.close()


def test_a_proper_prefix_of_the_token_is_refused_as_bearer_as_login_and_as_session(secured):
    from service.security import session_cookie

    expires, signature = session_cookie(TOKEN).split(".")
    with client_of(secured) as anonymous:
        for prefix in (TOKEN[:1], TOKEN[:3], TOKEN[:-1]):
            assert_problem(anonymous.get("/sweeps", headers={"Authorization": f"Bearer {prefix}"}), 401)
            assert anonymous.post("/login", data={"token": prefix}).status_code == 401
        for cookie in (f"{expires}.{signature[:1]}", f"{expires}.{signature[:-1]}", TOKEN, TOKEN[:3]):
            anonymous.cookies.set("voi_sweep_session", cookie)
            assert_problem(anonymous.get("/sweeps"), 401)
        anonymous.cookies.set("voi_sweep_session", f"{expires}.{signature}")
        assert anonymous.get("/sweeps").status_code == 200
        assert anonymous.get("/sweeps", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200


def test_the_login_keeps_a_signed_expiring_session_not_the_token(secured):
    from service.security import SESSION_SECONDS, session_cookie

    with client_of(secured) as browser:
        accepted = browser.post("/login", data={"token": TOKEN})
        assert accepted.status_code == 303
        attributes = [part.strip().lower() for part in accepted.headers["set-cookie"].split(";")]
        name, _, value = accepted.headers["set-cookie"].split(";")[0].partition("=")
        assert name == "voi_sweep_session" and TOKEN not in value
        assert f"max-age={SESSION_SECONDS}" in attributes
        assert "httponly" in attributes and "samesite=strict" in attributes
        assert browser.get("/sweeps").status_code == 200
    for cookie in (session_cookie(TOKEN, now=time.time() - SESSION_SECONDS - 1),  # expired
                   session_cookie("the token before", now=time.time())):  # another token's
        with client_of(secured, cookies={"voi_sweep_session": cookie}) as stale:
            assert_problem(stale.get("/sweeps"), 401)


def test_wrong_tokens_from_one_address_get_429_with_retry_after_and_others_are_not_held(secured):
    """From 127.0.0.2: the limit is 50 a minute on this server (5 by default)."""
    with client_of(secured, "nope", address="127.0.0.2") as guesser:
        statuses = [guesser.get("/sweeps").status_code for _ in range(60)]
        assert statuses == [401] * 50 + [429] * 10
        refused = guesser.get("/sweeps")
        assert_problem(refused, 429)
        assert 0 < int(refused.headers["retry-after"]) <= 60
        # held, whatever it offers: the right token, at the login or as a bearer
        assert guesser.get("/sweeps", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 429
        login = guesser.post("/login", data={"token": TOKEN})
        assert login.status_code == 429 and "retry-after" in login.headers
        assert "set-cookie" not in login.headers and "Too many wrong tokens" in login.text
    with client_of(secured, TOKEN) as other:  # 127.0.0.1
        assert other.get("/sweeps").status_code == 200


def test_without_a_token_only_loopback_host_names_are_answered(server):
    # what a page on another site sends once its name resolves to 127.0.0.1 (DNS rebinding)
    with httpx.Client(base_url=server.url, timeout=allow(3)) as http:
        for host in ("evil.example", f"evil.example:{server.port}", "127.0.0.1.nip.io"):
            problem = assert_problem(http.get("/sweeps", headers={"Host": host}), 400)
            assert problem["errors"][0]["field"] == "header.host"
        for host in ("localhost", f"localhost:{server.port}", f"127.0.0.1:{server.port}", f"[::1]:{server.port}",
                     f"voi.example:{server.port}"):  # the last added by serve --allowed-host
            assert http.get("/sweeps", headers={"Host": host}).status_code == 200, host


def test_the_server_listens_on_loopback_by_default(server):
    from service.cli import build_parser

    assert build_parser().parse_args(["serve"]).host == "127.0.0.1"
    with pytest.raises(OSError):
        socket.create_connection((_other_address(), server.port), timeout=1).close()


def _other_address() -> str:
    """An address of this machine that is not loopback (or a test-net one if there is none)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.connect(("192.0.2.1", 9))
            return sock.getsockname()[0]
        except OSError:
            return "192.0.2.1"
