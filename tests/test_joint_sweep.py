"""The exact optimum of one slot through the product (docs/model.md section 12): the sweep
file's ``channel.joint``, its refusals, the dataset's ``channel_joint*``, ``run``'s table,
the channel figure's mark and the page's table, from a real ``voi-sweep run`` and a real
``voi-sweep serve``.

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

from server import BIN, ENV, Server
from service.cli import channel_table
from service.client import Client as ApiClient
from service.config import EXAMPLES
from service.figures import figure
from service.sweepfile import SpecError, estimate, load_spec
from storage import ZarrStore
from storage.names import CHANNEL_JOINT
from test_channel_sweep import DOCUMENT as CHANNEL_SWEEP, LOOPS
from waiting import allow, sweep_seconds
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
    return joint_values(problems, trials=channel.trials, horizon=channel.horizon, seed=channel.seed)


@pytest.fixture(scope="module")
def reference() -> dict:
    values = reference_values(SPEC)
    assert sorted(values) == sorted(CHANNEL_JOINT)
    assert all(np.isfinite(value) for value in values.values())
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
    for name, value in reference.items():
        assert dataset[name].dims == () and float(dataset[name].values) == float(value), name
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


def test_the_page_shows_the_joint_optimum_and_the_gaps(tmp_path, reference):
    with Server(tmp_path / "data") as server, ApiClient(server.url) as client:
        sweep = client.submit(DOCUMENT)
        sweep.wait(timeout=allow(sweep_seconds(CELLS) + JOINT_SECONDS))
        page = httpx.get(f"{server.url}/sweeps/{sweep.id}/page", timeout=allow(10)).text
        dataset = sweep.dataset(chunks=None).load()
        three = {**DOCUMENT, "systems": [*LOOPS, {**LOOPS[0], "label": "third"}]}
        refused = httpx.post(f"{server.url}/sweeps", json=three, timeout=allow(10))
    assert refused.status_code == 422
    (error,) = refused.json()["errors"]
    assert error["field"] == "channel.joint" and "exactly 2 systems" in error["reason"], error
    assert float(dataset.channel_joint.values) == float(reference["channel_joint"])
    assert 'id="channel-joint"' in page and 'id="channel-joint-gaps"' in page
    shown = page.split('id="channel-joint-value">')[1].split("<")[0]
    assert float(shown) == pytest.approx(float(reference["channel_joint"]), rel=1e-3)
    joint, cost = float(dataset.channel_joint.values), dataset.channel_cost.sel(slots=1).values
    table = page.split('id="channel-joint-gaps"')[1].split("</table>")[0]
    gaps = [float(cell.split(">")[1].rstrip("%")) for cell in table.split('<td class="num gap">')[1:]
            for cell in [">" + cell.split("</td>")[0]]]
    np.testing.assert_allclose(gaps, 100 * (cost - joint) / joint, atol=0.006)


def test_the_joint_solve_matches_the_workers_directly(reference):
    settings = SPEC.settings()
    problems = [settings.problem(derive(plant), index) for index, plant in enumerate(SPEC.plants())]
    assert solve_joint(problems, 0.0).J == float(reference["channel_joint"])
