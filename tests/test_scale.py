"""Several API processes on one port: ``voi-sweep serve --workers 2``, real processes on
127.0.0.1 with the embedded cluster (started once, by the supervisor).

Exactly one process coordinates (it holds the data root's lock, ``/health`` says
``coordinating``); the other serves reads and changes sweeps through the registry.
Each answer names its process (``X-Voi-Sweep-Process``), so a test can tell which one
took a request; a request meant for one process goes on a connection just seen to reach
it.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from contextlib import closing

import httpx
import psutil
import pytest
import xarray as xr

from server import BIN, ENV, Server, free_port
from service.jobs import DataRootLock
from storage import DataRoot, Registry
from test_api import assert_same_variables, finished, local_store, submit, tiny_sweep
from waiting import START_SECONDS, allow, sweep_seconds, wait_for

PROCESS = "x-voi-sweep-process"


FAILOVER = tiny_sweep("failover", systems=6, thetas=[0.5, 2.0, 5.0])


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with Server(tmp_path_factory.mktemp("scale") / "data", api_workers=2) as running:
        wait_for(lambda: len(processes(running)) == 2 and coordinator(running) is not None,
                 "both API processes to answer, one coordinating", START_SECONDS)
        yield running


@pytest.fixture(scope="module")
def reference(server) -> str:
    """FAILOVER run through, submitted to the process that does not coordinate."""
    sweep_id = through(server, "POST", "/sweeps", json=FAILOVER, coordinating=False).json()["id"]
    assert ended(server, sweep_id)["status"] == "succeeded"
    return sweep_id


def health(server: Server) -> dict:
    """/health on a new connection: whichever process takes it answers."""
    return httpx.get(f"{server.url}/health", timeout=allow(1)).json()["api"]


def processes(server: Server, tries: int = 20) -> set[int]:
    return {health(server)["pid"] for _ in range(tries)}


def coordinator(server: Server) -> int | None:
    """The coordinating process's pid, as /health and the lock file both say."""
    for _ in range(20):
        api = health(server)
        if api["coordinating"]:
            holder = (DataRoot(server.data).registry_dir / "api.lock").read_text().strip()
            return api["pid"] if holder == str(api["pid"]) else None
    return None


def client_of(server: Server, *, coordinating: bool) -> httpx.Client:
    """A client on one connection that reaches the coordinating process, or the other."""
    def found():
        client = httpx.Client(base_url=server.url, timeout=allow(3),
                              limits=httpx.Limits(max_connections=1))
        if client.get("/health").json()["api"]["coordinating"] == coordinating:
            return client
        client.close()
        return None

    return wait_for(found, f"a connection to the {'' if coordinating else 'non-'}coordinating process")


def through(server: Server, method: str, path: str, *, coordinating: bool, **kwargs) -> httpx.Response:
    """One request taken by the coordinating process, or by the other."""
    with closing(client_of(server, coordinating=coordinating)) as client:
        pid = client.get("/health").json()["api"]["pid"]
        answer = client.request(method, path, **kwargs)
    assert int(answer.headers[PROCESS]) == pid, "the connection moved to another process"
    return answer


def registry(server: Server) -> Registry:
    return Registry(DataRoot(server.data).registry_path)


def record(server: Server, sweep_id: str) -> dict:
    return httpx.get(f"{server.url}/sweeps/{sweep_id}", timeout=allow(3)).json()


def ended(server: Server, sweep_id: str) -> dict:
    with httpx.Client(base_url=server.url, timeout=allow(3)) as http:
        return finished(http, sweep_id)


# --- the registry, shared by processes ---------------------------------------------------

CLAIMER = """
import sys
from storage import Registry
registry = Registry(sys.argv[1])
print("ready", flush=True)
sys.stdin.readline()  # all start together
for sweep_id in sys.argv[3:]:
    if registry.claim(sweep_id, sys.argv[2]) is not None:
        print(sweep_id, flush=True)
"""


def test_processes_racing_to_claim_the_same_sweeps_take_each_once(tmp_path):
    shared = Registry(tmp_path / "registry.sqlite3")
    ids = [str(shared.add({"name": f"s{i}"}).id) for i in range(60)]
    claimers = [subprocess.Popen([sys.executable, "-c", CLAIMER, str(shared.path), f"runner-{n}", *ids],
                                 env=ENV, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
                for n in range(4)]
    for claimer in claimers:  # every one has opened the registry and waits
        assert claimer.stdout.readline() == "ready\n"
    for claimer in claimers:
        claimer.stdin.write("go\n")
        claimer.stdin.flush()
    taken = [claimer.communicate(timeout=allow(START_SECONDS))[0].split() for claimer in claimers]
    assert all(claimer.returncode == 0 for claimer in claimers)
    assert sorted(sum(taken, [])) == sorted(ids), "a sweep claimed twice, or by no one"
    for n, mine in enumerate(taken):
        for sweep_id in mine:
            stored = shared.get(sweep_id)
            assert (stored.status, stored.runs, stored.runner) == ("running", 1, f"runner-{n}")


def test_an_older_registry_gains_the_run_columns_and_keeps_its_sweeps(tmp_path):
    import sqlite3

    path = tmp_path / "registry.sqlite3"
    sweep_id = Registry(path).add({"name": "old"}).id
    with sqlite3.connect(path) as connection:  # as the file was before the columns came
        connection.execute("ALTER TABLE sweeps DROP COLUMN runs")
        connection.execute("ALTER TABLE sweeps DROP COLUMN runner")
    reopened = Registry(path)
    assert reopened.get(sweep_id).runs == 0
    assert reopened.claim(sweep_id, "me").runs == 1


# --- the processes ------------------------------------------------------------------------


# --- an API process of create_app beside the root's coordinator ------------------------------

def test_an_api_that_does_not_coordinate_starts_its_embedded_cluster_only_when_it_takes_over(tmp_path):
    data = tmp_path / "data"
    holder = DataRootLock(data).acquire()  # this process coordinates the root, as another API would
    port = free_port()
    with open(tmp_path / "api.log", "wb") as log:
        api = subprocess.Popen(
            [str(BIN / "uvicorn"), "--factory", "service.app:create_app", "--port", str(port),
             "--log-level", "warning"], env={**ENV, "VOI_SWEEP_DATA": str(data), "VOI_SWEEP_WORKERS": "1"},
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=allow(3)) as http:
            def answer():
                try:
                    return http.get("/health").json()
                except httpx.HTTPError:
                    assert api.poll() is None, (tmp_path / "api.log").read_text()
                    return None

            before = wait_for(answer, "the API to answer /health", START_SECONDS)
            assert before["api"] == {"pid": api.pid, "coordinating": False, "runs": 0}
            # no worker processes, and no cluster to be degraded by
            assert psutil.Process(api.pid).children(recursive=True) == []
            assert before["status"] == "ok" and before["dask"]["scheduler"] is None
            sweep_id = submit(http, tiny_sweep("taken over", systems=1, thetas=[0.5]))  # queued, for the coordinator

            holder.release()  # the coordinator ends: this process takes over, with a cluster of its own
            assert finished(http, sweep_id)["status"] == "succeeded"
            after = http.get("/health").json()
            assert after["api"]["coordinating"] and after["status"] == "ok" and after["dask"]["workers"] == 1
            assert psutil.Process(api.pid).children(recursive=True) != []
    finally:
        holder.release()
        os.killpg(api.pid, signal.SIGKILL)
        api.wait(allow(3))


def test_one_process_coordinates_and_both_answer_on_the_one_port(server):
    pids = processes(server, tries=40)
    assert len(pids) == 2 and server.process.pid not in pids  # the supervisor serves nothing
    answers = [health(server) for _ in range(40)]
    assert {a["pid"] for a in answers if a["coordinating"]} == {coordinator(server)}
    # the embedded cluster was started once, by the supervisor: both name the same scheduler
    schedulers = {httpx.get(f"{server.url}/health", timeout=allow(1)).json()["dask"]["scheduler"]
                  for _ in range(20)}
    assert len(schedulers) == 1


@pytest.mark.parametrize("coordinating", [True, False], ids=["coordinating", "other"])
def test_a_submission_to_either_process_runs_exactly_once(server, coordinating):
    with closing(client_of(server, coordinating=coordinating)) as client:
        answer = client.post("/sweeps", json=tiny_sweep("once", systems=1))
        assert answer.status_code == 202, answer.text
        answered = client.get("/health").json()
    assert answered["api"]["runs"] == (1 if coordinating else 0), "only the coordinating process runs sweeps"
    sweep_id = answer.json()["id"]
    assert ended(server, sweep_id)["status"] == "succeeded"
    taken = registry(server).get(sweep_id)
    assert (taken.runs, taken.runner) == (1, None)  # taken up once, and let go
    done = xr.open_zarr(local_store(server, sweep_id)).done.values
    assert done.all()


def test_every_process_counts_the_data_roots_running_sweeps_alike(server):
    sweep_id = through(server, "POST", "/sweeps", json=tiny_sweep("counted", systems=8, thetas=[0.5, 1.0, 2.0]),
                       coordinating=False).json()["id"]
    wait_for(lambda: record(server, sweep_id)["status"] == "running", "the sweep to run", interval=0.05)
    answers = [httpx.get(f"{server.url}/health", timeout=allow(1)).json() for _ in range(20)]
    still_running = record(server, sweep_id)["status"] == "running"
    through(server, "DELETE", f"/sweeps/{sweep_id}", coordinating=False)
    assert still_running, "the sweep ended before every answer was in: make it longer"
    assert {a["api"]["coordinating"] for a in answers} == {True, False}
    assert {a["sweeps"]["running"] for a in answers} == {1}
    assert {(a["api"]["coordinating"], a["api"]["runs"]) for a in answers} == {(True, 1), (False, 0)}


def test_reads_agree_across_processes(server, reference):
    sweep_id = reference
    paths = [f"/sweeps/{sweep_id}", f"/sweeps/{sweep_id}/data/J_opt",
             f"/sweeps/{sweep_id}/data/cost?theta=2.0&policy=voi", f"/sweeps/{sweep_id}/dataset",
             "/sweeps?limit=5"]
    bodies: dict[str, dict[str, set[int]]] = {path: {} for path in paths}
    for _ in range(12):
        for path in paths:
            answer = httpx.get(f"{server.url}{path}", timeout=allow(3))  # a new connection each
            assert answer.status_code == 200, answer.text
            bodies[path].setdefault(answer.text, set()).add(int(answer.headers[PROCESS]))
    assert len(set().union(*(pids for by_body in bodies.values() for pids in by_body.values()))) == 2
    for path, by_body in bodies.items():
        assert len(by_body) == 1, f"{path}: the processes answered differently"


def test_a_cancel_through_the_other_process_stops_the_run(server):
    sweep_id = through(server, "POST", "/sweeps", json=tiny_sweep("cancel", systems=8, thetas=[0.5, 1.0, 2.0]),
                       coordinating=True).json()["id"]
    wait_for(lambda: record(server, sweep_id)["progress"]["done"] > 0, "the first cells", interval=0.05)
    answer = through(server, "DELETE", f"/sweeps/{sweep_id}", coordinating=False)
    assert answer.status_code == 200 and answer.json()["status"] == "cancelled", answer.text
    # the coordinator's poll stops the run: its process runs nothing, long before the end
    with closing(client_of(server, coordinating=True)) as client:
        wait_for(lambda: client.get("/health").json()["api"]["runs"] == 0,
                 "the run to stop", sweep_seconds(2))
    stopped = registry(server).get(sweep_id)
    assert stopped.status == "cancelled" and stopped.runner is None
    assert stopped.progress.done < stopped.progress.total, "it ran to the end"


# Slow (20 s at a load of 8): the run must wind down first; the cancel test above shows
# that a change through the other process reaches the run.
@pytest.mark.slow
def test_a_purge_through_the_other_process_waits_for_the_run_to_stop(server):
    sweep_id = through(server, "POST", "/sweeps", json=tiny_sweep("purge", systems=8, thetas=[0.5, 1.0, 2.0]),
                       coordinating=True).json()["id"]
    wait_for(lambda: record(server, sweep_id)["progress"]["done"] > 0, "the first cells", interval=0.05)
    answer = through(server, "DELETE", f"/sweeps/{sweep_id}?purge=true", coordinating=False)
    assert answer.status_code == 204, answer.text
    with closing(client_of(server, coordinating=True)) as client:
        assert client.get("/health").json()["api"]["runs"] == 0, "purged while it was written"
    assert not (server.data / "sweeps" / sweep_id).exists()
    assert record(server, sweep_id)["status"] == 404


def test_the_coordinator_killed_mid_sweep_another_takes_over_and_the_results_are_identical(
        server, reference):
    sweep_id = through(server, "POST", "/sweeps", json=FAILOVER, coordinating=False).json()["id"]
    wait_for(lambda: record(server, sweep_id)["progress"]["done"] > 0, "the first cells", interval=0.05)
    victim = coordinator(server)
    before = record(server, sweep_id)["progress"]["done"]
    os.kill(victim, signal.SIGKILL)
    killed = time.monotonic()
    assert before < record(server, sweep_id)["progress"]["total"], "killed too late to prove anything"

    def taken_over():
        holder = coordinator(server)
        return holder if holder not in (None, victim) else None

    # within seconds: the others try the lock every 0.5 s
    heir = wait_for(taken_over, "another process to take the lock", 2)
    took = time.monotonic() - killed
    wait_for(lambda: f":{heir}:" in (registry(server).get(sweep_id).runner or ""),
             "the new coordinator to take the sweep up", 2)
    wait_for(lambda: record(server, sweep_id)["progress"]["done"] > before, "resumed progress",
             sweep_seconds(2), interval=0.05)
    resumed = time.monotonic() - killed
    print(f"failover: lock taken by {heir} {took:.1f} s after SIGKILL; first resumed cell "
          f"{resumed:.1f} s after it (load {os.getloadavg()[0]:.1f})")
    done = ended(server, sweep_id)
    assert done["status"] == "succeeded", done["errors"]
    assert registry(server).get(sweep_id).runs == 2  # its first run, and the resumed one
    assert_same_variables(xr.open_zarr(local_store(server, sweep_id)).load(),
                          xr.open_zarr(local_store(server, reference)).load())
