"""Loops on one channel through the product (issue 16): the sweep file's ``channel``
section, the channel planned as one Dask task on its systems' results, stored through
the result store, resumed, cancelled, failed, and read over REST, in the client, in
``run``'s table, in the channel figure and in the sweep page's table (in Chromium).

The sweeps here are tiny: two scalar loops, two thetas, short simulations. The
reference for every stored channel value is ``workers.channel.channel_values`` called
here, on the problems the sweep's settings give.
"""
from __future__ import annotations

import copy
import json
import subprocess
import threading

import httpx
import numpy as np
import pytest
import xarray as xr
from dask.distributed import Client, LocalCluster
from matplotlib.container import ErrorbarContainer

import workers.tasks
from cluster import Cluster
from server import BIN, ENV, Server
from service.cli import channel_table
from service.client import Client as ApiClient
from service.coordinator import run
from service.figures import SWEEP_KINDS, figure, kinds_of
from service.outcomes import progress_total
from service.sweepfile import Fault, LimitError, SpecError, check_limits, estimate, load_spec
from service.config import EXAMPLES, Limits
from storage import MemoryStore, ZarrStore
from storage.names import CHANNEL_DIMS, CHANNEL_VARIABLES
from test_pages import browser  # noqa: F401 (the Chromium fixture)
from waiting import allow, sweep_seconds, wait_for
from workers.channel import SCHEDULERS, channel_values
from workers.errors import WorkersError
from workers.model import derive

LOOPS = [
    {"label": "fast", "A": 1.2, "B": 1, "C": 1, "W": 0.01, "V": 0.01, "Q": 1, "R": 1},
    {"label": "noisy", "A": 0.9, "B": 1, "C": 1, "W": 0.03, "V": 0.01, "Q": 1, "R": 1, "loss": 0.1},
]
CHANNEL = {"budgets": [0.4, 1.0], "slots": [1, 2], "trials": 4, "horizon": 200, "seed": 7}
DOCUMENT = {
    "name": "channel",
    "systems": LOOPS,
    "theta": [0.5, 2.0],
    "monte_carlo": {"policies": ["voi", "periodic"], "trials": 20, "horizon": 50, "parameters": 5, "seed": 3},
    "channel": CHANNEL,
}
SPEC = load_spec(DOCUMENT)
CELLS = len(SPEC.systems) * len(SPEC.thetas)


def direct(spec) -> dict:
    """The channel of ``spec`` from ``channel_values`` itself, on its settings' problems."""
    settings = spec.settings()
    channel = settings.channel
    problems = [settings.problem(derive(plant), index) for index, plant in enumerate(spec.plants())]
    return channel_values(problems, budgets=channel.budgets, slots=channel.slots, policies=channel.policies,
                          trials=channel.trials, horizon=channel.horizon,
                          seed=channel.seed,
                          solver_options=settings.solver_options)


@pytest.fixture(scope="module")
def reference() -> dict:
    values = direct(SPEC)
    assert sorted(values) == sorted(CHANNEL_VARIABLES)
    # the comparisons below are only worth something if the reference holds numbers
    assert all(np.isfinite(array).all() for array in values.values())
    return values


def assert_channel_is(dataset: xr.Dataset, reference: dict) -> None:
    assert bool(dataset["channel_done"])
    for name, values in reference.items():
        np.testing.assert_array_equal(dataset[name].values, values, err_msg=name)


# --- the sweep file ---------------------------------------------------------------------


def with_channel(**changes) -> dict:
    document = copy.deepcopy(DOCUMENT)
    document["channel"].update(changes)
    return document


def faults_of(document) -> list[Fault]:
    with pytest.raises(SpecError) as raised:
        load_spec(document)
    return raised.value.faults


@pytest.mark.parametrize("changes, location, reason", [
    ({"budgets": []}, "channel.budgets", "at least 1"),
    ({"budgets": [0.5, -1.0]}, "channel.budgets[1]", "> 0"),
    ({"budgets": [1.0, 0.5]}, "channel.budgets[1]", "strictly increasing"),
    ({"budgets": "1"}, "channel.budgets", "valid list"),
    ({"slots": [0, 1]}, "channel.slots[0]", "greater than or equal to 1"),
    ({"slots": [1.5]}, "channel.slots[0]", "valid integer"),
    ({"slots": [2, 1]}, "channel.slots[1]", "strictly increasing"),
    ({"policies": ["voi"]}, "channel.policies[0]", "'voi_index', 'largest_error' or 'round_robin'"),
    ({"policies": ["round_robin", "round_robin"]}, "channel.policies[1]", "duplicate policy"),
    ({"policies": []}, "channel.policies", "at least 1"),
    ({"trials": 0}, "channel.trials", "greater than or equal to 1"),
    ({"horizon": 0}, "channel.horizon", "greater than or equal to 1"),
    ({"seed": -1}, "channel.seed", "greater than or equal to 0"),
    ({"slot": [1]}, "channel.slot", "Extra inputs"),
])
def test_a_bad_channel_section_is_refused_at_its_field(changes, location, reason):
    faults = faults_of(with_channel(**changes))
    assert [fault.location for fault in faults] == [location], faults
    assert reason in faults[0].reason, faults[0]


def test_a_channel_without_budgets_or_slots_is_refused_at_each():
    document = copy.deepcopy(DOCUMENT)
    document["channel"] = {}
    assert [(f.location, f.reason) for f in faults_of(document)] == [
        ("channel.budgets", "Field required"), ("channel.slots", "Field required")]


def test_a_channel_over_one_system_is_refused():
    faults = faults_of({**DOCUMENT, "systems": LOOPS[:1]})
    assert [fault.location for fault in faults] == ["channel"]
    assert "at least 2 systems" in faults[0].reason and "has 1" in faults[0].reason


def test_a_template_gives_the_channel_its_loops():
    template = {**LOOPS[0], "label": "pole", "A": "a", "parameters": {"a": [1.1, 1.2]}}
    assert len(load_spec({**DOCUMENT, "systems": [template]}).systems) == 2


def test_a_channel_is_refused_beside_other_faults_in_one_refusal():
    document = {**with_channel(slots=[0]), "theta": [-1.0]}
    assert [fault.location for fault in faults_of(document)] == ["theta[0]", "channel.slots[0]"]


def test_no_channel_null_or_absent_keeps_the_sweep_document_of_before():
    # a store laid out before the channel existed holds its file without the key, and must resume
    absent = {key: value for key, value in DOCUMENT.items() if key != "channel"}
    for document in (absent, {**absent, "channel": None}):
        spec = load_spec(document)
        assert spec.channel is None and spec.settings().channel is None
        assert "channel" not in spec.model_dump(mode="json")
        assert spec.settings().resolved()["channel"] is None


def test_resolved_settings_record_what_each_null_chose():
    document = copy.deepcopy(DOCUMENT)
    document["channel"] = {"budgets": [0.5], "slots": [1], "policies": None, "trials": None, "horizon": None,
                           "seed": None}
    resolved = load_spec(document).settings().resolved()["channel"]
    assert resolved == {"budgets": [0.5], "slots": [1], "policies": list(SCHEDULERS),
                        "trials": 200, "horizon": 5000, "seed": DOCUMENT["monte_carlo"]["seed"]}
    assert SCHEDULERS == ("voi_index", "largest_error", "round_robin")


def test_channel_dims_may_not_be_parameter_names():
    for name in CHANNEL_DIMS:
        template = {**LOOPS[0], "label": "pole", "A": name, "parameters": {name: [1.1, 1.2]}}
        (fault,) = faults_of({**DOCUMENT, "systems": [template]})
        assert fault.location == f"systems[0].parameters.{name}", fault


def test_the_bundled_example_shares_one_channel_among_three_loops_of_two_sizes():
    spec = load_spec(EXAMPLES / "channel.json")
    assert spec.labels == ["paper", "scalar", "noisy paper"]
    assert [system.dims[0] for system in spec.systems] == [2, 1, 2]
    paper, noisy = spec.plants()[0], spec.plants()[2]
    np.testing.assert_array_equal(noisy.W, 3 * paper.W)
    channel = spec.settings().channel
    assert (channel.slots, channel.budgets[0], channel.budgets[-1]) == ((1, 2), 0.3, 1.5)
    assert channel.policies == SCHEDULERS


def test_the_estimate_counts_the_channels_joint_simulation():
    figures = estimate(SPEC)
    cells = CELLS * 2 * 20 * 50
    assert figures["channel_steps"] == 2 * 3 * 4 * 200 * 2  # slots x schedulers x trials x horizon x loops
    assert figures["steps"] == cells + figures["channel_steps"]


def test_a_channel_over_the_step_limit_is_refused_at_the_channel():
    spec = load_spec(with_channel(trials=1000, horizon=100_000))
    with pytest.raises(LimitError) as raised:
        check_limits(spec, Limits(max_steps=10**9))
    (fault,) = raised.value.faults
    assert fault.location == "channel" and "VOI_SWEEP_MAX_STEPS" in fault.reason
    assert raised.value.estimate["channel_steps"] == 2 * 3 * 1000 * 100_000 * 2


# --- through a real cluster, a real server and a real store -------------------------------


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """SPEC submitted to ``voi-sweep serve`` on a cluster of separate Dask processes (one
    scheduler, two workers), and run to its end."""
    folder = tmp_path_factory.mktemp("channel")
    with Cluster(folder / "dask") as dask_cluster:
        with Server(folder / "data", args=["--scheduler", dask_cluster.address]) as server:
            with ApiClient(server.url) as client:
                sweep = client.submit(DOCUMENT)
                sweep.wait(timeout=allow(sweep_seconds(CELLS) + CHANNEL_SECONDS))
                yield server, sweep


CHANNEL_SECONDS = 3.0
"""The channel of SPEC on a quiet machine, generously (measured: 15 s at a load of 9 per core)."""


def test_the_served_channel_is_what_channel_values_gives_for_the_sweeps_problems(served, reference):
    _, sweep = served
    assert_channel_is(sweep.dataset(chunks=None).load(), reference)


def test_progress_counts_the_channel_as_one_unit_more_than_the_cells(served):
    _, sweep = served
    status = sweep.status()
    assert status["status"] == "succeeded"
    assert status["progress"] == {"done": CELLS + 1, "total": CELLS + 1, "failed": 0}
    assert progress_total(SPEC) == CELLS + 1


def test_rest_selects_the_channel_cost_by_slot_count(served, reference):
    server, sweep = served
    route = f"{server.url}/sweeps/{sweep.id}/data"
    # slots=1 is the slot count 1, not the position 1 (which holds m = 2)
    answer = httpx.get(f"{route}/channel_cost", params={"slots": 1}).json()
    assert answer["dims"] == ["channel_policy"] and answer["coords"]["slots"] == 1
    assert answer["coords"]["channel_policy"] == list(SCHEDULERS)
    assert answer["values"] == reference["channel_cost"][0].tolist()
    answer = httpx.get(f"{route}/channel_rates", params={"slots": 2, "channel_policy": "voi_index"}).json()
    assert answer["values"] == reference["channel_rates"][1, 0].tolist()
    answer = httpx.get(f"{route}/channel_theta", params={"budget": 0.9}).json()  # nearest: 1.0
    assert (answer["coords"]["budget"], answer["values"]) == (1.0, reference["channel_theta"][1])
    refused = httpx.get(f"{route}/channel_cost", params={"slots": 3})
    assert refused.status_code == 422
    assert [error["field"] for error in refused.json()["errors"]] == ["query.slots"]


def test_the_client_selects_the_channel_cost_by_slot_count(served, reference):
    _, sweep = served
    dataset = sweep.dataset(chunks=None)
    np.testing.assert_array_equal(dataset.channel_cost.sel(slots=1).values, reference["channel_cost"][0])
    np.testing.assert_array_equal(dataset.channel_bound.sel(slots=2).values, reference["channel_bound"][1])


def test_runs_table_gives_theta_star_per_budget_and_each_schedulers_gap_per_slot_count(served, reference):
    _, sweep = served
    lines = channel_table(sweep.dataset(chunks=None).load()).splitlines()
    budgets = [line.split() for line in lines[1:3]]
    assert [float(row[0]) for row in budgets] == CHANNEL["budgets"]
    np.testing.assert_allclose([float(row[1]) for row in budgets], reference["channel_theta"], rtol=1e-3)
    np.testing.assert_allclose([float(row[2]) for row in budgets], reference["channel_regulation"], rtol=1e-4)
    assert lines[4].split() == ["slots", "bound", *SCHEDULERS]
    first = lines[5]
    assert first.split()[0] == "1"
    bound, cost = reference["channel_bound"][0], reference["channel_cost"][0, 0]
    assert f"{cost:.5g}+-{reference['channel_cost_se'][0, 0]:.1e} ({100 * (cost - bound) / bound:+.0f}%)" in first


def test_the_sweeps_figures_page_and_download_are_served_beside_a_channel(served):
    server, sweep = served
    route = f"{server.url}/sweeps/{sweep.id}"
    for kind in SWEEP_KINDS:
        drawn = httpx.get(f"{route}/plots/{kind}.png", timeout=allow(10))
        assert drawn.status_code == 200 and drawn.content[:8] == b"\x89PNG\r\n\x1a\n", kind
    assert httpx.get(f"{route}/page", timeout=allow(10)).status_code == 200
    info = httpx.get(f"{route}/dataset").json()
    assert {dim: info["dims"][dim] for dim in CHANNEL_DIMS} == {"budget": 2, "slots": 2, "channel_policy": 3}
    download = httpx.get(f"{route}/download", timeout=allow(10))
    assert download.status_code == 200


# Slow (an embedded cluster of its own, about 10 s): the table itself is checked above, on
# the served sweep; this checks that `run` prints it, and its last line.
@pytest.mark.slow
def test_cli_run_prints_the_channels_table_and_counts_it(tmp_path, reference):
    spec_path = tmp_path / "channel.json"
    spec_path.write_text(json.dumps(DOCUMENT))
    result = subprocess.run([str(BIN / "voi-sweep"), "run", str(spec_path), "--out", str(tmp_path / "out"),
                             "--workers", "1", "--quiet"], env=ENV, capture_output=True, text=True,
                            timeout=allow(sweep_seconds(CELLS) + CHANNEL_SECONDS))
    assert result.returncode == 0, result.stderr
    assert_channel_is(ZarrStore(tmp_path / "out" / "channel.zarr").open(), reference)
    table = channel_table(ZarrStore(tmp_path / "out" / "channel.zarr").open())
    assert table in result.stdout
    assert f"{CELLS}/{CELLS} cells done, 0 failed, the channel done" in result.stdout
    assert (tmp_path / "out" / "channel-channel.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_bad_channel_section_is_refused_over_rest_at_its_field(served):
    server, _ = served
    response = httpx.post(f"{server.url}/sweeps", json=with_channel(slots=[0]))
    assert response.status_code == 422
    (error,) = response.json()["errors"]
    assert error["field"] == "channel.slots[0]"


# --- resume, failure and cancel, on workers in this process ------------------------------------


@pytest.fixture
def in_process_client():
    """A cluster whose workers are threads here, so that monkeypatches reach them."""
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0") as local:
        with Client(local) as client:
            yield client


class Recording:
    """The coordinator's client, noting the kind of each task it submits (system, cells, channel)."""

    def __init__(self, client):
        self._client = client
        self.kinds = []

    def __getattr__(self, name):
        return getattr(self._client, name)

    def submit(self, function, *args, **kwargs):
        self.kinds.append(str(kwargs["key"]).split("-")[0])
        return self._client.submit(function, *args, **kwargs)


def chunk_identities(path, names) -> dict:
    """(inode, mtime) of every chunk file of ``names``: a rewrite changes them."""
    return {chunk: (chunk.stat().st_ino, chunk.stat().st_mtime_ns)
            for name in names for chunk in sorted((path / name).rglob("*"))
            if chunk.is_file() and chunk.name != "zarr.json"}


def test_a_failed_channel_fails_the_sweep_with_its_reason_and_keeps_the_cells_then_resumes_alone(
        in_process_client, reference, monkeypatch, tmp_path):
    def no_root(*args, **kwargs):
        raise WorkersError("no price meets the budget")

    monkeypatch.setattr(workers.tasks, "channel_values", no_root)
    path = tmp_path / "sweep.zarr"
    outcome = run(SPEC, ZarrStore(path), in_process_client)
    assert (outcome.status, outcome.done, outcome.failed, outcome.channel) == ("failed", CELLS, 0, "failed")
    assert outcome.reason == "channel: WorkersError: no price meets the budget"
    assert outcome.errors == [{"channel": True, "error": "channel: WorkersError: no price meets the budget"}]
    assert outcome.progress == (CELLS, CELLS + 1, 1)
    store = ZarrStore(path)
    assert store.done_mask().all() and not store.channel_done()
    assert store.open().attrs["failed_channel"] == outcome.reason  # what the channel figure says
    cells = chunk_identities(path, ["J_opt", "cost", "done", "A"])

    monkeypatch.undo()
    client = Recording(in_process_client)
    again = run(SPEC, ZarrStore(path), client)
    assert (again.status, again.done, again.channel) == ("succeeded", CELLS, "done")
    assert client.kinds == ["channel"]  # its plants derived in the task: no system task again
    assert chunk_identities(path, ["J_opt", "cost", "done", "A"]) == cells
    assert_channel_is(ZarrStore(path).open(), reference)
    assert ZarrStore(path).open().attrs["failed_channel"] == ""


def test_a_stored_channel_is_not_computed_again_when_failed_cells_resume(
        in_process_client, reference, monkeypatch, tmp_path):
    compute = workers.tasks.cell_values

    def failing(settings, system, theta_index, **options):
        if (system.index, theta_index) == (1, 0):
            raise RuntimeError("broken")
        return compute(settings, system, theta_index, **options)

    monkeypatch.setattr(workers.tasks, "cell_values", failing)
    path = tmp_path / "sweep.zarr"
    outcome = run(SPEC, ZarrStore(path), in_process_client, retries=0)
    assert (outcome.status, outcome.done, outcome.failed, outcome.channel) == ("failed", CELLS - 1, 1, "done")
    assert outcome.reason.startswith("1 of 4 cells failed; system noisy, theta 0.5: RuntimeError: broken")
    channel = chunk_identities(path, [*CHANNEL_VARIABLES, "channel_done"])
    assert len(channel) == len(CHANNEL_VARIABLES) + 1

    monkeypatch.undo()
    client = Recording(in_process_client)
    again = run(SPEC, ZarrStore(path), client)
    assert (again.status, again.done, again.channel) == ("succeeded", CELLS, "done")
    assert client.kinds == ["system", "cells"]
    assert chunk_identities(path, [*CHANNEL_VARIABLES, "channel_done"]) == channel
    assert_channel_is(ZarrStore(path).open(), reference)


def test_the_channel_is_filled_while_a_cell_still_runs(monkeypatch, reference, tmp_path):
    release = threading.Event()
    compute = workers.tasks.cell_values

    def held(settings, system, theta_index, **options):
        if (system.index, theta_index) == (0, 0):
            release.wait(allow(60))
        return compute(settings, system, theta_index, **options)

    monkeypatch.setattr(workers.tasks, "cell_values", held)
    store = ZarrStore(tmp_path / "sweep.zarr")
    # two threads: the held cell's, and one for the other system's cells and the channel
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=":0") as local, \
            Client(local) as client:
        running = threading.Thread(target=run, args=(SPEC, store, client), daemon=True)
        running.start()
        try:
            wait_for(lambda: store.exists() and store.channel_done(), "the channel, while a cell is held",
                     CHANNEL_SECONDS + sweep_seconds(CELLS))
            assert not store.done_mask()[0, 0]
        finally:
            release.set()
            running.join(allow(60))
    assert store.done_mask().all()
    assert_channel_is(store.open(), reference)


def test_a_cancel_while_the_channel_runs_stops_the_sweep_and_a_resume_finishes_it(
        in_process_client, reference, monkeypatch):
    running, release = threading.Event(), threading.Event()
    compute = workers.tasks.channel_values

    def held(*args, **kwargs):
        running.set()
        release.wait(allow(60))
        return compute(*args, **kwargs)

    monkeypatch.setattr(workers.tasks, "channel_values", held)
    cancel = threading.Event()
    threading.Thread(target=lambda: (running.wait(allow(60)), cancel.set()), daemon=True).start()
    store = MemoryStore()
    try:
        outcome = run(SPEC, store, in_process_client, cancel=cancel)
    finally:
        release.set()
    assert (outcome.status, outcome.channel) == ("cancelled", "pending")
    assert not store.channel_done() and store.open().attrs["status"] == "cancelled"

    monkeypatch.undo()
    again = run(SPEC, store, in_process_client)
    assert (again.status, again.done, again.channel) == ("succeeded", CELLS, "done")
    assert_channel_is(store.open(), reference)


# --- the channel figure and the page's table ----------------------------------------------


def test_the_channel_figure_draws_each_schedulers_cost_the_bound_and_the_budget_curve(served):
    server, sweep = served
    drawn = httpx.get(f"{server.url}/sweeps/{sweep.id}/plots/channel.png", timeout=allow(10))
    assert drawn.status_code == 200 and drawn.content[:8] == b"\x89PNG\r\n\x1a\n"
    dataset = sweep.dataset(chunks=None).load()
    assert "channel" in kinds_of(dataset)
    # without "joint": true there is no joint law, so no joint figure (asked for: 422 at kind)
    assert "joint" not in kinds_of(dataset)
    joint = httpx.get(f"{server.url}/sweeps/{sweep.id}/plots/joint.png", timeout=allow(10))
    assert joint.status_code == 422 and "joint" in joint.text
    left, right = figure(dataset, "channel").axes
    # the left panel: one error bar per scheduler (drawn at m plus a small offset), then the bound
    (bound,) = [line for line in left.get_lines() if line.get_label()[0] != "_"]
    np.testing.assert_allclose(bound.get_xydata(), np.c_[CHANNEL["slots"], dataset.channel_bound.values])
    bars = [c for c in left.containers if isinstance(c, ErrorbarContainer)]
    assert len(bars) == dataset.sizes["channel_policy"]
    # each scheduler's bars are its own standard errors, which differ from one to another here
    se = dataset.channel_cost_se.values
    assert not np.allclose(se, se[:, :1])
    for p, bar in enumerate(bars):
        np.testing.assert_allclose(bar.lines[0].get_xdata(), CHANNEL["slots"], atol=0.1)
        np.testing.assert_array_equal(bar.lines[0].get_ydata(), dataset.channel_cost.values[:, p])
        (segments,) = bar.lines[2]
        np.testing.assert_allclose([(top[1] - bottom[1]) / 2 for bottom, top in segments.get_segments()],
                                   se[:, p], rtol=1e-12)
    curve, bounds = right.get_lines()
    np.testing.assert_array_equal(curve.get_xydata(), np.c_[CHANNEL["budgets"], dataset.channel_regulation.values])
    np.testing.assert_array_equal(bounds.get_xydata(), np.c_[CHANNEL["slots"], dataset.channel_bound.values])


def test_the_channel_figure_says_so_until_the_channel_is_computed(served):
    _, sweep = served
    dataset = sweep.dataset(chunks=None).load().assign(channel_done=False)
    texts = [text.get_text() for text in figure(dataset, "channel").texts]
    assert any("the channel is not computed yet" in text for text in texts)


def test_a_sweep_without_a_channel_refuses_the_channel_figure_at_its_kind(served):
    server, _ = served
    with ApiClient(server.url) as client:
        sweep = client.submit({**DOCUMENT, "name": "no channel", "channel": None})
        sweep.wait(timeout=allow(sweep_seconds(CELLS)))
        assert "channel" not in kinds_of(sweep.dataset(chunks=None))
    refused = httpx.get(f"{server.url}/sweeps/{sweep.id}/plots/channel.png", timeout=allow(10))
    assert refused.status_code == 422
    (error,) = refused.json()["errors"]
    assert error["field"] == "query.kind" and "this sweep has none" in error["reason"]
    page = httpx.get(f"{server.url}/sweeps/{sweep.id}/page", timeout=allow(10)).text
    assert 'id="channel"' not in page and "figure-channel" not in page


def test_the_pages_channel_table_shows_the_datasets_values_in_the_browser(served, browser):
    server, sweep = served
    dataset = sweep.dataset(chunks=None).load()
    page = browser.new_page()
    try:
        page.goto(f"{server.url}/sweeps/{sweep.id}/page")
        budgets = page.locator("#channel-budgets tbody tr").all_inner_texts()
        schedulers = page.locator("#channel-schedulers tbody tr").all_inner_texts()
        assert page.locator("#figure-channel img").count() == 1
    finally:
        page.close()
    rows = [[float(value) for value in row.split()] for row in budgets]
    np.testing.assert_allclose(rows, np.c_[CHANNEL["budgets"], dataset.channel_theta.values,
                                           dataset.channel_regulation.values], rtol=1e-3)
    bound, cost, se = (dataset[name].values for name in ("channel_bound", "channel_cost", "channel_cost_se"))
    for m, row in enumerate(schedulers):
        # m, bound, then per scheduler: cost, "±", se, gap in %
        cells = row.replace("%", "").split()
        assert int(cells[0]) == CHANNEL["slots"][m]
        np.testing.assert_allclose(float(cells[1]), bound[m], rtol=1e-3)
        shown = np.array([[float(cells[at]), float(cells[at + 2]), float(cells[at + 3])]
                          for at in range(2, len(cells), 4)])
        gap = 100 * (cost[m] - bound[m]) / bound[m]
        np.testing.assert_allclose(shown[:, 0], cost[m], rtol=1e-3)
        np.testing.assert_allclose(shown[:, 1], se[m], rtol=0.05, atol=1e-4)
        np.testing.assert_allclose(shown[:, 2], gap, atol=0.051)
