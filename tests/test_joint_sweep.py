"""The exact optimum of one slot through the product (docs/model.md section 12): the sweep
file's ``channel.joint``, its refusals, the dataset's ``channel_joint*``, ``run``'s table,
the channel figure's mark and the page's table, from a real ``voi-sweep run`` and a real
``voi-sweep serve`` (the joint law's figure on the page, in Chromium too).

The reference for the stored values is ``workers.joint.joint_values`` called here, on the
problems the sweep's settings give.
"""
from __future__ import annotations

import copy
import json
import subprocess
from dataclasses import replace

import httpx
import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from server import BIN, ENV, Server
from service.cli import channel_table
from service.client import Client as ApiClient
from service.config import EXAMPLES
from service.figures import SelectionError, figure, kinds_of
from service.figures.common import DPI
from service.sweepfile import SpecError, estimate, load_spec
from storage import ZarrStore
from storage.dataset import joint_plane
from storage.names import CHANNEL_JOINT, CHANNEL_JOINT_LAW, CHANNEL_JOINT_VOI, JOINT_DIMS
from test_channel_sweep import DOCUMENT as CHANNEL_SWEEP, LOOPS
from test_pages import browser, context, page  # noqa: F401 - Chromium, as the page tests drive it
from waiting import allow, sweep_seconds
from workers.channel import BudgetSolver, extended_voi
from workers.joint import joint_values, solve_joint
from workers.model import derive

# the channel sweep's two loops, with the joint optimum asked
CHANNEL = {**CHANNEL_SWEEP["channel"], "joint": True}
DOCUMENT = {**CHANNEL_SWEEP, "name": "joint", "channel": CHANNEL}
SPEC = load_spec(DOCUMENT)
CELLS = len(SPEC.systems) * len(SPEC.thetas)
JOINT_SECONDS = 20.0
"""The channel of SPEC with its joint solve (about 5 s) and simulation, on a quiet machine, generously."""

THREE_STATES = {"label": "three", "A": [[1.1, 0, 0], [0, 0.9, 0], [0, 0, 0.8]], "B": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                "C": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "W": [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]],
                "V": [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]], "Q": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}
PAPER = {"label": "paper", "A": [[1.3, 0], [0, -1.1]], "B": [[0.1], [0.1]], "C": [[1, 0], [0, 1]],
         "W": [[0.001, 0], [0, 0.001]], "V": [[0.001, 0], [0, 0.001]], "Q": [[1, 0], [0, 1]], "R": [[1]]}


def reference_values(spec) -> dict:
    settings = spec.settings()
    channel = settings.channel
    problems = [settings.problem(derive(plant), index) for index, plant in enumerate(spec.plants())]
    return joint_values(problems, trials=channel.trials, horizon=channel.horizon, seed=channel.seed,
                        plane=joint_plane(), solver_options=settings.solver_options)


@pytest.fixture(scope="module")
def reference() -> dict:
    values = reference_values(SPEC)
    assert sorted(values) == sorted({**CHANNEL_JOINT, **CHANNEL_JOINT_LAW, **CHANNEL_JOINT_VOI})
    assert all(np.all(np.isfinite(value)) for value in values.values())
    return values


def faults_of(document):
    with pytest.raises(SpecError) as raised:
        load_spec(document)
    return raised.value.faults


# --- the sweep file ---------------------------------------------------------------------


@pytest.mark.parametrize("systems, channel, reason", [
    ([*LOOPS, {**LOOPS[0], "label": "third"}], {}, "exactly 2 systems, this sweep has 3"),
    ([PAPER, THREE_STATES], {}, "2 + 3 = 5 states; the joint solver supports at most 4"),
    (LOOPS, {"slots": [2]}, "slots must hold 1"),
    (LOOPS, {"joint": "yes"}, "valid boolean"),
])
def test_a_joint_the_solver_cannot_take_is_refused_at_channel_joint(systems, channel, reason):
    document = copy.deepcopy(DOCUMENT)
    document["systems"] = systems
    document["channel"].update(channel)
    faults = faults_of(document)
    assert [fault.location for fault in faults] == ["channel.joint"], faults
    assert reason in faults[0].reason, faults[0]


def test_joint_is_recorded_only_when_asked():
    assert SPEC.settings().resolved()["channel"]["joint"] is True
    assert SPEC.model_dump(mode="json")["channel"]["joint"] is True
    plain = copy.deepcopy(DOCUMENT)
    del plain["channel"]["joint"]
    spec = load_spec(plain)
    assert "joint" not in spec.settings().resolved()["channel"] and not spec.settings().channel.joint
    assert "joint" not in spec.model_dump(mode="json")["channel"]


def test_the_estimate_counts_the_joint_laws_simulation():
    # slots x schedulers x trials x horizon x loops, and the joint law's trials x horizon x loops
    assert estimate(SPEC)["channel_steps"] == 2 * 3 * 4 * 200 * 2 + 4 * 200 * 2


def test_the_bundled_example_is_the_paper_and_the_scalar_loop_on_one_slot():
    """The paper's plant and the scalar one: 3 joint states, within the grid's limits."""
    spec = load_spec(EXAMPLES / "channel-joint.json")
    assert spec.labels == ["paper", "scalar"] and [system.dims[0] for system in spec.systems] == [2, 1]
    channel = load_spec(EXAMPLES / "channel.json").settings().channel
    assert spec.settings().channel == replace(channel, joint=True)


# --- through a real run and a real server -----------------------------------------------


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    folder = tmp_path_factory.mktemp("joint")
    spec_path = folder / "joint.json"
    spec_path.write_text(json.dumps(DOCUMENT))
    result = subprocess.run([str(BIN / "voi-sweep"), "run", str(spec_path), "--out", str(folder / "out"),
                             "--workers", "1", "--quiet"], env=ENV, capture_output=True, text=True,
                            timeout=allow(sweep_seconds(CELLS) + JOINT_SECONDS))
    assert result.returncode == 0, result.stderr
    return folder, result, ZarrStore(folder / "out" / "joint.zarr").open().load()


def test_the_run_stores_the_joint_optimum_and_its_simulated_law(ran, reference):
    _, _, dataset = ran
    assert bool(dataset["channel_done"])
    for name in CHANNEL_JOINT:
        assert dataset[name].dims == () and float(dataset[name].values) == float(reference[name]), name
    law = dataset["channel_joint_law"]
    assert law.dims == JOINT_DIMS and law.dtype == np.int8
    np.testing.assert_array_equal(law.values, reference["channel_joint_law"])
    switch = dataset["channel_joint_voi_switch"]
    assert switch.dims == JOINT_DIMS
    np.testing.assert_array_equal(switch.values, reference["channel_joint_voi_switch"])
    np.testing.assert_array_equal(dataset["joint_s1"].values, np.linspace(-6, 6, 121))
    # the stored optimum is at or below every scheduler of one slot, and above the bound
    joint = float(dataset.channel_joint.values)
    assert float(dataset.channel_bound.sel(slots=1).values) < joint
    assert np.all(dataset.channel_cost.sel(slots=1).values > joint - 3.5 * dataset.channel_cost_se.sel(slots=1).values)


def test_runs_table_gives_each_schedulers_gap_to_the_joint_optimum(ran):
    _, result, dataset = ran
    table = channel_table(dataset)
    assert table in result.stdout
    lines = table.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("joint optimum of one slot"))
    assert float(lines[start].split()[5]) == pytest.approx(float(dataset.channel_joint.values), rel=1e-4)
    rows = [line.split() for line in lines[start + 2:]]
    assert [row[0] for row in rows] == list(dataset.channel_policy.values)
    joint, cost = float(dataset.channel_joint.values), dataset.channel_cost.sel(slots=1).values
    np.testing.assert_allclose([float(row[2].rstrip("%")) for row in rows], 100 * (cost - joint) / joint, atol=0.006)


def test_the_channel_figure_marks_the_joint_optimum_at_one_slot(ran):
    folder, _, dataset = ran
    assert (folder / "out" / "joint-channel.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    left, _ = figure(dataset, "channel").axes
    (mark,) = [line for line in left.get_lines() if line.get_label() == "the exact joint optimum of one slot"]
    np.testing.assert_array_equal(mark.get_xydata(), [[1.0, float(dataset.channel_joint.values)]])
    without = figure(dataset.drop_vars(list(CHANNEL_JOINT)), "channel").axes[0]
    assert not [line for line in without.get_lines() if "joint" in line.get_label()]


def test_the_joint_figure_draws_the_stored_law_with_the_systems_labels(ran, tmp_path):
    folder, _, dataset = ran
    assert "joint" in kinds_of(dataset)
    assert (folder / "out" / "joint-joint.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    drawn = figure(dataset, "joint")
    (axes,) = drawn.axes
    mesh = axes.collections[0]
    # the mesh is the stored law, rows along joint_s2 (as pcolormesh's images are)
    law = dataset["channel_joint_law"].values
    np.testing.assert_array_equal(np.asarray(mesh.get_array()).reshape(law.T.shape), law.T)
    left, right = axes.get_xlim(), axes.get_ylim()
    assert left[0] < -5.9 and left[1] > 5.9 and right[0] < -5.9 and right[1] > 5.9
    assert "'fast'" in axes.get_xlabel() and "'noisy'" in axes.get_ylabel()
    assert [text.get_text() for text in axes.get_legend().get_texts()] == [
        "loop 1 'fast' sends", "loop 2 'noisy' sends", "voi_index's switch at θ*(1)"]
    # voi_index's switching curve: the 0 level of the stored VoI_1 - VoI_2
    (curve,) = [c for c in axes.collections if c is not mesh]
    assert list(curve.levels) == [0.0]
    points = np.concatenate([path.vertices for path in curve.get_paths()])
    assert len(points) > 100
    switch = dataset["channel_joint_voi_switch"].values
    at = RegularGridInterpolator((dataset.joint_s1.values, dataset.joint_s2.values), switch)(points)
    assert np.max(np.abs(at)) < 1e-3 * np.max(np.abs(switch))
    # the stored law is theta = 0's, and the figure says so; another theta is refused, naming it
    assert "at θ = 0" in drawn.get_suptitle() and "θ = 0" in axes.get_title()
    with pytest.raises(SelectionError, match="theta = 0 only") as refused:
        figure(dataset, "joint", theta=0.05)
    assert refused.value.field == "theta"
    assert figure(dataset, "joint", theta=0).axes[0].collections[0].get_array().size == law.size
    # without the law there is no joint figure, and asking for one names the kind
    plain = dataset.drop_vars(["channel_joint_law", "channel_joint_voi_switch", *JOINT_DIMS])
    assert "joint" not in kinds_of(plain) and "channel" in kinds_of(plain)
    with pytest.raises(SelectionError, match="kind"):
        figure(plain, "joint")
    drawn.savefig(tmp_path / "joint.png")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A real server with the joint sweep finished on it: (server, sweep)."""
    with Server(tmp_path_factory.mktemp("joint-served") / "data") as server, ApiClient(server.url) as client:
        sweep = client.submit(DOCUMENT)
        sweep.wait(timeout=allow(sweep_seconds(CELLS) + JOINT_SECONDS))
        yield server, sweep


def test_the_page_shows_the_joint_optimum_and_the_gaps(served, reference):
    server, sweep = served
    page = httpx.get(f"{server.url}/sweeps/{sweep.id}/page", timeout=allow(10)).text
    drawn = httpx.get(f"{server.url}/sweeps/{sweep.id}/plots/joint.png", timeout=allow(30))
    priced = httpx.get(f"{server.url}/sweeps/{sweep.id}/plots/joint.png?theta=0.05", timeout=allow(30))
    law = httpx.get(f"{server.url}/sweeps/{sweep.id}/data/channel_joint_law", timeout=allow(10)).json()
    data = f"{server.url}/sweeps/{sweep.id}/data/channel_joint_law"
    row = httpx.get(f"{data}?joint_s1=0", timeout=allow(10))
    near = httpx.get(f"{data}?joint_s1=-0.06&joint_s2=2.5&joint_s2=7", timeout=allow(10))
    csv = httpx.get(f"{data}?joint_s1=0&joint_s2=-1&format=csv", timeout=allow(10))
    bad = httpx.get(f"{data}?joint_s2=left", timeout=allow(10))
    picked = sweep.select("channel_joint_law", joint_s1=[-6, 6], joint_s2=0.5)
    dataset = sweep.dataset(chunks=None).load()
    three = {**DOCUMENT, "systems": [*LOOPS, {**LOOPS[0], "label": "third"}]}
    refused = httpx.post(f"{server.url}/sweeps", json=three, timeout=allow(10))
    assert refused.status_code == 422
    (error,) = refused.json()["errors"]
    assert error["field"] == "channel.joint" and "exactly 2 systems" in error["reason"], error
    assert float(dataset.channel_joint.values) == float(reference["channel_joint"])
    assert 'id="channel-joint"' in page and 'id="channel-joint-gaps"' in page
    # the joint law's figure is on the page, and its route draws it
    assert 'id="figure-joint"' in page and f"/sweeps/{sweep.id}/plots/joint.png" in page
    assert drawn.status_code == 200 and drawn.content[:8] == b"\x89PNG\r\n\x1a\n"
    assert priced.status_code == 422 and "theta = 0 only" in priced.text, priced.text
    assert priced.json()["errors"][0]["field"] == "query.theta", priced.text
    # the law through the data route, whole and selected on its plane by value, nearest (as
    # theta): e1 = 0 is row 60 of -6..6 in steps of 0.1, -0.06 sd is nearest -0.1 (row 59),
    # and beyond the plane the nearest is its edge
    np.testing.assert_array_equal(law["values"], reference["channel_joint_law"])
    assert row.status_code == 200, row.text
    assert row.json()["dims"] == ["joint_s2"] and row.json()["coords"]["joint_s1"] == 0.0
    np.testing.assert_array_equal(row.json()["values"], reference["channel_joint_law"][60])
    assert near.status_code == 200, near.text
    assert near.json()["coords"]["joint_s1"] == pytest.approx(-0.1)
    assert near.json()["coords"]["joint_s2"] == pytest.approx([2.5, 6.0])
    np.testing.assert_array_equal(near.json()["values"], reference["channel_joint_law"][59, [85, 120]])
    # a selected plane coordinate stays a column of the CSV
    lines = csv.text.splitlines()
    assert csv.status_code == 200 and "joint_s1" in lines[0] and "joint_s2" in lines[0], csv.text[:200]
    assert lines[1].split(",")[-1] == str(reference["channel_joint_law"][60, 50])
    assert bad.status_code == 422 and bad.json()["errors"][0]["field"].startswith("query.joint_s2"), bad.text
    assert picked.dims == ("joint_s1",) and float(picked.joint_s2) == pytest.approx(0.5)
    np.testing.assert_array_equal(picked.values, reference["channel_joint_law"][[0, 120], 65])
    shown = page.split('id="channel-joint-value">')[1].split("<")[0]
    assert float(shown) == pytest.approx(float(reference["channel_joint"]), rel=1e-3)
    joint, cost = float(dataset.channel_joint.values), dataset.channel_cost.sel(slots=1).values
    table = page.split('id="channel-joint-gaps"')[1].split("</table>")[0]
    gaps = [float(cell.split(">")[1].rstrip("%")) for cell in table.split('<td class="num gap">')[1:]
            for cell in [">" + cell.split("</td>")[0]]]
    np.testing.assert_allclose(gaps, 100 * (cost - joint) / joint, atol=0.006)


def test_in_the_browser_the_page_shows_the_joint_law_drawn(served, page, tmp_path):
    """Chromium (the browser fixture of tests/test_pages.py) loads the page's figures: the
    joint law's among them, drawn, at its own size when the page is wide enough."""
    from playwright.sync_api import expect

    server, sweep = served
    page.goto(f"{server.url}/sweeps/{sweep.id}/page")
    expect(page.locator("#figure-joint[data-state=drawn]")).to_have_count(1)
    image = page.locator("#figure-joint img")
    natural = image.evaluate("image => [image.naturalWidth, image.naturalHeight]")
    assert natural == [round(7.2 * DPI), round(6.4 * DPI)]
    assert "joint" in page.inner_text("#figure-joint figcaption")
    page.locator("#figure-joint").screenshot(path=str(tmp_path / "joint-figure.png"))


def test_the_joint_solve_matches_the_workers_directly(reference):
    settings = SPEC.settings()
    problems = [settings.problem(derive(plant), index) for index, plant in enumerate(SPEC.plants())]
    solution = solve_joint(problems, 0.0)
    assert solution.J == float(reference["channel_joint"])
    # the stored law is the solution's policy on the plane, each scalar loop's e_i in sd(xi_i)
    plane = np.linspace(-6, 6, 121)
    sd = [float(np.sqrt(p.model.Xi[0, 0])) for p in problems]
    E1, E2 = np.meshgrid(plane * sd[0], plane * sd[1], indexing="ij")
    law = solution.policy(E1[..., None], E2[..., None])
    np.testing.assert_array_equal(reference["channel_joint_law"], law)
    # work-conserving at theta = 0 (never nobody), and both loops send somewhere on the plane
    assert set(np.unique(law)) == {1, 2}
    # each loop sends when it is 3 sd off its origin and the other is at its own
    middle, off = 60, int(np.searchsorted(plane, 3.0 - 1e-9))
    assert law[off, middle] == 1 and law[middle, off] == 2
    # voi_index's ranking: each loop's VoI at theta*(1), the channel's budget solution of one slot
    bound = BudgetSolver(problems, settings.solver_options).solve(1.0)
    voi = [extended_voi(loop, grid[..., None]) for loop, grid in zip(bound.solutions, (E1, E2))]
    np.testing.assert_allclose(reference["channel_joint_voi_switch"], voi[0] - voi[1], rtol=1e-12, atol=1e-15)
    switch = reference["channel_joint_voi_switch"]
    assert switch[off, middle] > 0 > switch[middle, off]
