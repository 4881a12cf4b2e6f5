"""Honest status, on a real ``voi-sweep serve`` with its embedded Dask cluster.

A sweep whose cells fail ends ``failed``, never ``succeeded`` with 0 failed: its
``progress.failed`` counts them and its ``error`` says how many of how many and why. Its
finished cells stay readable, and ``retry`` computes the others. A sweep sure to fail
(a grid over the solver's memory, a plant it does not support, absurd settings) is
refused before anything runs, with 422 naming the field.

Run-time failures are injected: a ``sitecustomize`` on the server's PYTHONPATH (read by
the server and its worker processes) makes value iteration raise for the theta values
listed in a file, as an overflow would, and the channel fail while another file exists.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import httpx
import numpy as np
import pytest

from server import BIN, ENV, Server
from service.client import Client, SweepFailed
from service.figures import figure
from storage import ZarrStore
from test_api import assert_problem, finished, local_store, submit, tiny_sweep
from waiting import START_SECONDS, allow, sweep_seconds

SITECUSTOMIZE = """
import os
import workers.value_iteration as _vi

_solve = _vi.solve


def solve(problem, **settings):
    # the thetas listed in the file fail, as an overflowing grid would
    path = os.environ["VOI_SWEEP_TEST_FAILING"]
    failing = open(path).read().split() if os.path.exists(path) else []
    if float(problem.theta) in {float(value) for value in failing}:
        raise OverflowError("cannot convert float infinity to integer")
    return _solve(problem, **settings)


_vi.solve = solve

import workers.channel as _channel  # after the patch above: the channel's solves fail as the cells' do
from workers.errors import WorkersError

_channel_values = _channel.channel_values


def channel_values(*args, **kwargs):
    # the channel fails while the file exists, as a budget no price meets would
    if os.path.exists(os.environ["VOI_SWEEP_TEST_CHANNEL_FAILS"]):
        raise WorkersError("no price meets the budget")
    return _channel_values(*args, **kwargs)


_channel.channel_values = channel_values  # before workers.tasks imports it
"""


@pytest.fixture(scope="module")
def faults(tmp_path_factory):
    """The hook's environment, the file of failing thetas (empty: none fail), and the file
    whose existence fails the channel."""
    folder = tmp_path_factory.mktemp("faults")
    (folder / "hook").mkdir()
    (folder / "hook" / "sitecustomize.py").write_text(SITECUSTOMIZE)
    failing, channel_fails = folder / "failing", folder / "channel-fails"
    env = {"PYTHONPATH": os.pathsep.join(filter(None, [str(folder / "hook"), ENV.get("PYTHONPATH")])),
           "VOI_SWEEP_TEST_FAILING": str(failing), "VOI_SWEEP_TEST_CHANNEL_FAILS": str(channel_fails)}
    return env, failing, channel_fails


@pytest.fixture(scope="module")
def server(tmp_path_factory, faults):
    with Server(tmp_path_factory.mktemp("status") / "data", env=faults[0]) as running:
        yield running


@pytest.fixture(scope="module")
def http(server):
    with httpx.Client(base_url=server.url, timeout=allow(3)) as client:
        yield client


def test_a_sweep_whose_value_iteration_fails_in_every_cell_fails_with_how_many_and_why(http, server, faults):
    faults[1].write_text("0.5 5.0")
    sweep_id = submit(http, tiny_sweep("all-fail", systems=1, thetas=[0.5, 5.0]))
    record = finished(http, sweep_id)

    assert record["status"] == "failed"
    assert record["progress"] == {"done": 0, "total": 2, "failed": 2}
    assert record["error"] == (
        "2 of 2 cells failed; system s0, theta 0.5: value iteration: OverflowError: cannot convert float "
        "infinity to integer; system s0, theta 5: value iteration: OverflowError: cannot convert float "
        "infinity to integer")
    assert [(e["system"], e["theta"]) for e in record["errors"]] == [("s0", 0.5), ("s0", 5.0)]
    with Client(server.url) as client, pytest.raises(SweepFailed, match="2 of 2 cells failed; system s0"):
        client.sweep(sweep_id).wait(progress=False, timeout=allow(sweep_seconds(2)))


def test_a_sweep_with_a_failed_cell_fails_keeps_its_finished_cells_and_retry_finishes_it(http, faults):
    faults[1].write_text("0.5")
    sweep_id = submit(http, tiny_sweep("one-fails", systems=1, thetas=[0.5, 2.0]))
    record = finished(http, sweep_id)
    assert record["status"] == "failed"
    assert record["progress"] == {"done": 1, "total": 2, "failed": 1}
    assert record["error"].startswith("1 of 2 cells failed; system s0, theta 0.5: value iteration: OverflowError")
    J = http.get(f"/sweeps/{sweep_id}/data/J_opt").json()["values"][0]
    assert J[0] is None and J[1] > 0  # the finished cell is readable, the failed one is not

    faults[1].write_text("")
    assert http.post(f"/sweeps/{sweep_id}/retry").status_code == 202
    retried = finished(http, sweep_id)
    assert retried["status"] == "succeeded" and retried["error"] is None
    assert retried["progress"] == {"done": 2, "total": 2, "failed": 0}
    again = http.get(f"/sweeps/{sweep_id}/data/J_opt").json()["values"][0]
    assert again[1] == J[1] and again[0] > 0


OVERFLOW = "value iteration: OverflowError: cannot convert float infinity to integer"
CHANNEL = {"budgets": [0.5], "slots": [1], "trials": 4, "horizon": 100, "seed": 1}
"""A channel of the tiny sweeps' loops, computed in a second or two."""


def test_a_failed_sweeps_reason_counts_its_cells_and_not_the_channel_beside_them(http, faults):
    # 0.7: no price the channel's root finding tries (it starts at 1, by factors of 4)
    faults[1].write_text("0.7")
    sweep_id = submit(http, {**tiny_sweep("cells-fail", systems=2, thetas=[0.7, 3.0]), "channel": CHANNEL})
    record = finished(http, sweep_id)
    assert record["status"] == "failed"
    assert record["progress"] == {"done": 3, "total": 5, "failed": 2}  # 2 cells and the channel done
    head, *quoted = record["error"].split("; ")
    assert head == "2 of 4 cells failed"
    assert sorted(quoted) == [f"system s0, theta 0.7: {OVERFLOW}", f"system s1, theta 0.7: {OVERFLOW}"]
    assert http.get(f"/sweeps/{sweep_id}/data/channel_done").json()["values"] is True
    page = http.get(f"/sweeps/{sweep_id}/page").text
    assert "done (4 cells and the channel)" in page and "2 of 4 cells finished" in page


@pytest.fixture(scope="module")
def all_failed(http, faults) -> dict:
    """The record of a sweep whose 202 cells and channel all failed: more failed cells than
    the registry keeps (``service.jobs._MAX_STORED_ERRORS``, 200)."""
    thetas = [round(0.5 + 0.05 * k, 2) for k in range(101)]
    faults[1].write_text(" ".join(map(repr, thetas)))
    faults[2].touch()
    try:
        sweep_id = submit(http, {**tiny_sweep("all-fail", systems=2, thetas=thetas), "channel": CHANNEL})
        return finished(http, sweep_id)
    finally:
        faults[2].unlink()


CHANNEL_FAILED = "channel: WorkersError: no price meets the budget"


def test_a_failed_channel_is_named_beside_its_cells_and_kept_past_the_cap_on_stored_errors(all_failed):
    assert all_failed["status"] == "failed"
    assert all_failed["progress"] == {"done": 0, "total": 203, "failed": 203}
    assert all_failed["error"].startswith("202 of 202 cells failed; system s")
    assert all_failed["error"].endswith(f": {OVERFLOW}; and 199 more; {CHANNEL_FAILED}")
    cells = [error for error in all_failed["errors"] if "system" in error]
    assert len(cells) == 200 and all_failed["errors"][-1] == {"channel": True, "error": CHANNEL_FAILED}


def test_the_channel_figure_of_a_failed_channel_says_it_failed_and_why(server, http, all_failed):
    dataset = ZarrStore(local_store(server, all_failed["id"])).open()
    texts = [text.get_text() for text in figure(dataset, "channel").texts]
    assert f"the channel failed ({CHANNEL_FAILED}); retrying the sweep computes it again" in texts
    assert not any("not computed yet" in text for text in texts)
    # while a retry runs, it is pending again
    texts = [text.get_text() for text in figure(dataset.assign_attrs(status="running"), "channel").texts]
    assert any("the channel is not computed yet" in text for text in texts)
    drawn = http.get(f"/sweeps/{all_failed['id']}/plots/channel.png", timeout=allow(10))
    assert drawn.status_code == 200 and drawn.content[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_page_of_a_failed_channel_counts_cells_only_and_says_why_the_channel_failed(http, all_failed):
    page = http.get(f"/sweeps/{all_failed['id']}/page").text
    assert "0 of 202 cells finished" in page
    assert "2 more failed cells are recorded in the dataset" in page  # 202 failed, 200 listed
    assert f"The channel failed: <code>{CHANNEL_FAILED}</code>" in page
    assert 'id="channel-pending"' not in page


@pytest.mark.slow  # an embedded cluster and five figures: 20-90 s
def test_voi_sweep_run_of_a_failing_sweep_exits_2_with_one_line(tmp_path, faults):
    faults[1].write_text("0.5")
    spec = tmp_path / "fails.json"
    spec.write_text(json.dumps(tiny_sweep("fails", systems=1, thetas=[0.5])))
    done = subprocess.run([str(BIN / "voi-sweep"), "run", str(spec), "--out", str(tmp_path / "out"),
                           "--workers", "1", "--quiet"], env={**ENV, **faults[0]}, capture_output=True,
                          text=True, timeout=allow(START_SECONDS + sweep_seconds(1)))
    assert done.returncode == 2, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert last == ("voi-sweep: error: sweep failed: 1 of 1 cells failed; system s0, theta 0.5: "
                    "value iteration: OverflowError: cannot convert float infinity to integer")


def _plant(n: int, a: float = 0.9) -> dict:
    identity = np.eye(n).tolist()
    return {"label": f"n{n}", "A": (a * np.eye(n)).tolist(), "B": identity, "C": identity, "W": identity,
            "V": identity, "Q": identity, "R": identity}


REFUSED = {
    "half_width 1e308": ({"value_iteration": {"half_width": 1e308}}, "value_iteration.half_width",
                         "grid of more points than can be counted"),
    "a 3-D grid of 1.36 GB": ({"systems": [{**_plant(3, 3.0), "W": (0.01 * np.eye(3)).tolist(),
                                            "V": (0.01 * np.eye(3)).tolist()}],
                               "value_iteration": {"points_per_dim": 99, "half_width": 1.0}},
                              "value_iteration.points_per_dim",
                              "system 'n3' at theta 5: value iteration asks for a grid of 99 x 99 x 99 = "
                              "970,299 points"),
    "a 5-state plant": ({"systems": [_plant(5)]}, "systems[0]", "moves in 5 dimensions (n = 5); value "
                                                                "iteration supports at most 4"),
    "a 6-state plant": ({"systems": [_plant(6)]}, "systems[0]", "moves in 6 dimensions"),
    "W of 1e308": ({"systems": [{**tiny_sweep()["systems"][0], "W": 1e308}]}, "systems[0].W",
                   "magnitude 1e+308"),
    "tol 1e-20": ({"value_iteration": {"tol": 1e-20}}, "value_iteration.tol", "must be >= 1e-14"),
    "max_iter 1e7": ({"value_iteration": {"max_iter": 10**7}}, "value_iteration.max_iter", "1000000"),
    "points_per_dim 1e7": ({"value_iteration": {"points_per_dim": 10**7 + 1}}, "value_iteration.points_per_dim",
                           "1000001"),
    "Xi = 0": ({"systems": [{**tiny_sweep()["systems"][0], "A": 0.5, "W": 0}]}, "systems[0]",
               "nothing to schedule"),
}


@pytest.mark.parametrize("change, field, reason", REFUSED.values(), ids=REFUSED.keys())
def test_a_sweep_sure_to_fail_is_refused_with_422_naming_the_field(http, change, field, reason):
    problem = assert_problem(http.post("/sweeps", json={**tiny_sweep("refused", systems=1), **change}), 422)
    assert [error["field"] for error in problem["errors"]] == [field], problem
    assert reason in problem["errors"][0]["reason"], problem
    assert "points_per_dim" not in problem["detail"] or "points_per_dim" in str(change)


def test_a_larger_plant_whose_noise_reaches_at_most_3_dimensions_is_accepted_and_solves():
    """What the refusal says is supported is: a 4-state plant with two noiseless, unmeasured
    stable modes, whose estimation error moves in the paper plant's 2 dimensions."""
    from workers.model import derive
    from workers.problem import Problem
    from service.sweepfile import load_spec
    from workers.value_iteration import solve

    four = {"label": "four", "A": np.diag([1.3, -1.1, 0.5, 0.5]).tolist(),
            "B": [[0.1], [0.1], [0.0], [0.0]], "C": [[1, 0, 0, 0], [0, 1, 0, 0]],
            "W": np.diag([1e-3, 1e-3, 0, 0]).tolist(), "V": (1e-3 * np.eye(2)).tolist(),
            "Q": np.eye(4).tolist(), "R": 1}
    spec = load_spec({**tiny_sweep("four", systems=1, thetas=[0.2]), "systems": [four]})
    solution = solve(Problem(derive(spec.plants()[0]), 0.2))
    assert solution.reachable_dim == 2 and solution.converged and solution.J > 0
