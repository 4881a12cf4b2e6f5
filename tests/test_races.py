"""Cancel, retry, purge and reads racing on a real server: no answer is a 5xx.

Nine threads, for a few seconds a round, each pick at random one of three sweeps and
one of: cancel, retry, purge, and the reads (the record, ``/data`` of two variables,
the dataset's description, the download). A purge is atomic and idempotent (its sweep's
folder is renamed aside, then deleted), a retry of a sweep being purged is refused,
and a read of a sweep going or gone answers 404. After each round nothing of a purged
sweep is left on disk, and a sweep outside the race is untouched.
"""
from __future__ import annotations

import os
import random
import threading
import time
from collections import Counter

import httpx
import numpy as np
import pytest

from server import Server
from test_api import finished, scalar_system, submit
from waiting import allow, wait_for

THREADS = 9
ROUND_SECONDS = 2.0
ROUNDS = int(os.environ.get("VOI_SWEEP_RACE_ROUNDS", "3"))
"""Rounds of the race (each on three fresh sweeps); the issue's figure is 20."""


def sweep(name: str, thetas=(0.5, 1.0, 2.0, 4.0)) -> dict:
    return {"name": name, "systems": [scalar_system(f"{name}-a", 1.1), scalar_system(f"{name}-b", 1.2)],
            "theta": list(thetas), "monte_carlo": {"trials": 20, "horizon": 50, "parameters": 5, "seed": 3}}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with Server(tmp_path_factory.mktemp("races") / "data", workers=2) as running:
        yield running


@pytest.fixture(scope="module")
def http(server):
    with httpx.Client(base_url=server.url, timeout=allow(5)) as client:
        yield client


def _race(url: str, sweep_ids: list[str], seconds: float) -> Counter:
    answers: Counter = Counter()
    lock = threading.Lock()
    end = time.monotonic() + seconds

    def worker(seed: int):
        rng = random.Random(seed)
        with httpx.Client(base_url=url, timeout=allow(10)) as client:
            while time.monotonic() < end:
                sweep_id = rng.choice(sweep_ids)
                action = rng.choice(["cancel", "retry", "purge", "record", "data", "data", "dataset",
                                     "download"])
                if action == "cancel":
                    answer = client.delete(f"/sweeps/{sweep_id}")
                elif action == "purge":
                    answer = client.delete(f"/sweeps/{sweep_id}", params={"purge": "true"})
                elif action == "retry":
                    answer = client.post(f"/sweeps/{sweep_id}/retry")
                elif action == "record":
                    answer = client.get(f"/sweeps/{sweep_id}")
                elif action == "data":
                    answer = client.get(f"/sweeps/{sweep_id}/data/{rng.choice(['J_opt', 'done'])}")
                elif action == "dataset":
                    answer = client.get(f"/sweeps/{sweep_id}/dataset")
                else:
                    answer = client.get(f"/sweeps/{sweep_id}/download")
                with lock:
                    answers[action, answer.status_code] += 1

    threads = [threading.Thread(target=worker, args=(seed,)) for seed in range(THREADS)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return answers


def test_nine_threads_of_cancel_retry_purge_and_reads_get_no_5xx_and_leave_nothing_behind(http, server):
    bystander = submit(http, sweep("bystander", thetas=(0.5, 2.0)))
    assert finished(http, bystander)["status"] == "succeeded"
    kept = http.get(f"/sweeps/{bystander}/data/J_opt").json()["values"]

    total: Counter = Counter()
    for round_ in range(ROUNDS):
        racers = [submit(http, sweep(f"racer{round_}{i}")) for i in range(3)]
        answers = _race(server.url, racers, ROUND_SECONDS)
        total.update(answers)
        failures = {key: count for key, count in answers.items() if key[1] >= 500}
        assert not failures, f"round {round_}: 5xx answers {failures} of {sum(answers.values())}"
        for sweep_id in racers:  # purged whole, or still whole
            http.delete(f"/sweeps/{sweep_id}", params={"purge": "true"})
            wait_for(lambda: http.get(f"/sweeps/{sweep_id}").status_code == 404, "the purge", 3)
            assert not (server.data / "sweeps" / sweep_id).exists()
        leftovers = [p.name for p in (server.data / "sweeps").iterdir() if p.name != bystander]
        assert not leftovers, f"round {round_}: left on disk: {leftovers}"

    assert http.get(f"/sweeps/{bystander}").json()["status"] == "succeeded"
    assert np.array_equal(np.array(http.get(f"/sweeps/{bystander}/data/J_opt").json()["values"], dtype=float),
                          np.array(kept, dtype=float), equal_nan=True)
    requests = sum(total.values())
    print(f"\nrace: {ROUNDS} rounds of {THREADS} threads x {ROUND_SECONDS:g} s, {requests} requests, "
          f"0 of 5xx; by action and status: {dict(sorted(total.items()))}")


def test_head_on_a_get_route_answers_as_get_without_a_body(http):
    got, head = http.get("/health"), http.head("/health")
    assert head.status_code == got.status_code == 200
    assert head.content == b""
    assert head.headers["content-type"] == got.headers["content-type"]
    # a route without GET still names its methods
    refused = http.head(f"/sweeps/{'0' * 8}-0000-4000-8000-{'0' * 12}/retry")
    assert refused.status_code == 405 and refused.headers["allow"] == "POST"


def test_a_retry_while_a_purge_waits_for_the_run_to_stop_is_refused(http, server):
    long = {**sweep("long", thetas=(1.0,)), "monte_carlo": {"policies": ["voi"], "trials": 1000, "horizon": 100_000}}
    sweep_id = submit(http, long)
    wait_for(lambda: http.get(f"/sweeps/{sweep_id}").json()["status"] == "running", "the sweep to run", 6,
             interval=0.05)
    answers = {}

    def purge():
        answers["purge"] = http.delete(f"/sweeps/{sweep_id}", params={"purge": "true"}).status_code

    thread = threading.Thread(target=purge)
    thread.start()
    retries = []
    while thread.is_alive():  # the purge cancels, then waits for the run to stop
        retries.append(http.post(f"/sweeps/{sweep_id}/retry").status_code)
    thread.join()
    assert answers["purge"] == 204
    assert retries and set(retries) <= {404, 409}, retries
    assert not (server.data / "sweeps" / sweep_id).exists()
    assert http.get(f"/sweeps/{sweep_id}").status_code == 404
