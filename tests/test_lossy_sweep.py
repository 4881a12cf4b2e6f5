"""A lossy link through the product: the loss of a sweep file swept as a template parameter,
on a real Dask cluster and a real server, into Zarr stores, read over REST, in the client,
the figures, the page and the command line.

The reference for loss 0 is the same plant written without a loss: its stored numbers
must come back bit for bit.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

from server import ENV, Server
from test_parametric import cluster, opened, swept  # noqa: F401 - cluster: the module's LocalCluster, as a fixture
from waiting import allow, sweep_seconds
from service.client import Client as ApiClient
from service.figures import PARAMETER_KINDS, SWEEP_KINDS, figure, kinds_of
from storage.dataset import PARAMETER_ROLE, index_parameters, parameter_names
from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import solve

LOSSES, THETAS = [0.0, 0.1, 0.3], [0.5, 1.0]
PLANT = {"A": 1.2, "B": 1, "C": 1, "W": 0.01, "V": 0.01, "Q": 1, "R": 1}
SETTINGS = {
    "theta": THETAS,
    "monte_carlo": {"policies": ["voi", "voi_lossless", "greedy", "quadratic"], "trials": 20, "horizon": 50,
                    "parameters": 5, "seed": 5},
    "closed_loop": {"trials": 4, "horizon": 100},
}
LOSSY = {"name": "lossy", "systems": [{"label": "link", **PLANT, "loss": "q", "parameters": {"q": LOSSES}}],
         **SETTINGS}
LOSSLESS = {"name": "lossless", "systems": [{"label": "link", **PLANT}], **SETTINGS}


@pytest.fixture(scope="module")
def stores(cluster, tmp_path_factory):
    _, client = cluster
    return swept(client, tmp_path_factory.mktemp("lossy"), {"lossy": LOSSY, "lossless": LOSSLESS})


def test_loss_zero_gives_the_lossless_sweeps_stored_numbers_bit_for_bit(stores):
    lossy, lossless = opened(stores["lossy"]), opened(stores["lossless"])
    assert float(lossy.loss[0]) == 0.0
    for name in lossless.data_vars:
        have, want = lossy[name].values[:1], lossless[name].values
        assert np.array_equal(have, want, equal_nan=want.dtype.kind == "f"), name


def test_the_swept_loss_is_a_coordinate_along_system(stores):
    lossy = opened(stores["lossy"])
    assert lossy.loss.dims == ("system",) and lossy.loss.values.tolist() == LOSSES
    assert lossy.loss.attrs["role"] == PARAMETER_ROLE
    assert sorted(parameter_names(lossy)) == ["loss", "q"]
    lossless = opened(stores["lossless"])
    assert lossless.loss.values.tolist() == [0.0] and parameter_names(lossless) == []
    assert json.loads(lossy.attrs["resolved"])["loss"] == LOSSES


def test_each_cell_solves_its_systems_loss(stores):
    lossy = opened(stores["lossy"])
    model = derive(Plant(**{name: [[value]] for name, value in PLANT.items()}))
    for s, loss in enumerate(LOSSES):
        for t, theta in enumerate(THETAS):
            assert lossy.J_opt.values[s, t] == solve(Problem(model, theta, loss=loss)).J
    # a lost packet costs: J* grows with the loss at every theta
    assert np.all(np.diff(lossy.J_opt.values, axis=0) > 0)


def test_voi_lossless_is_stored_like_any_law(stores):
    lossy = opened(stores["lossy"])
    assert "voi_lossless" in lossy.policy.values.tolist()
    for name in ("cost", "cost_se", "rate", "cl_psi", "cl_rate"):
        assert np.isfinite(lossy[name].sel(policy="voi_lossless").values).all(), name


def test_the_parameter_figure_draws_against_the_loss_and_offers_no_heatmap_of_a_copy(stores):
    lossy = index_parameters(opened(stores["lossy"]))
    assert kinds_of(lossy) == SWEEP_KINDS + PARAMETER_KINDS[:1]  # loss copies q: no second axis
    drawn = figure(lossy, "parameter", parameter="loss")
    axes = drawn.axes[0]
    assert axes.get_xlabel() == "loss (drop probability)"
    # one line: q is the loss itself, so it names no lines of its own
    (line,) = [line for line in axes.get_lines() if not line.get_label().startswith("_")]
    assert line.get_xdata().tolist() == LOSSES
    # at the middle theta, J* of each loss
    np.testing.assert_allclose(line.get_ydata(), lossy.J_opt.sel(theta=THETAS[len(THETAS) // 2]).values)
    assert lossy.J_opt.sel(loss=0.1).dims == ("system", "theta")


@pytest.fixture(scope="module")
def served(cluster, tmp_path_factory):
    local, _ = cluster
    with Server(tmp_path_factory.mktemp("served") / "data",
                args=["--scheduler", local.scheduler_address]) as server:
        with ApiClient(server.url) as client:
            sweep = client.submit(LOSSY)
            sweep.wait(timeout=allow(sweep_seconds(len(LOSSES) * len(THETAS))))
            yield server, sweep


def test_rest_and_the_client_select_by_loss(served, stores):
    server, sweep = served
    expected = opened(stores["lossy"]).J_opt
    answer = httpx.get(f"{server.url}/sweeps/{sweep.id}/data/J_opt", params={"loss": 0.1, "theta": 1.0}).json()
    assert answer["coords"]["system"] == ["link[q=0.1]"]
    assert answer["values"] == [expected.values[1, 1]]
    selected = sweep.select("J_opt", loss=0.3)
    assert selected.loss.values.tolist() == [0.3]
    np.testing.assert_array_equal(selected.values, expected.values[2:])
    assert sweep.dataset().J_opt.sel(loss=0.1).values.tolist() == expected.values[1:2].tolist()


def test_the_page_shows_each_systems_loss(served):
    server, sweep = served
    page = httpx.get(f"{server.url}/sweeps/{sweep.id}/page").text
    header = re.search(r"<thead>(.*?)</thead>", page, re.S).group(1)
    assert re.findall(r"<th[^>]*>([^<]*)</th>", header)[:4] == ["system", "loss", "θ", "J*"]
    rows = re.findall(r"<td>(link\[q=[^<]*)</td>\s*<td class=\"num\">([^<]*)</td>", page)
    assert [(label, float(loss)) for label, loss in rows] == [
        (f"link[q={q:g}]", q) for q in LOSSES for _ in THETAS]


def test_a_critical_loss_is_refused_over_rest_with_both_numbers(served):
    server, _ = served
    critical = {**LOSSLESS, "systems": [{"label": "link", **PLANT, "loss": 0.7}]}
    response = httpx.post(f"{server.url}/sweeps", json=critical)
    assert response.status_code == 422
    (error,) = response.json()["errors"]
    assert error["field"] == "systems[0].loss"
    assert "0.7" in error["reason"] and "0.694" in error["reason"], error


def test_cli_solve_prints_each_systems_loss(tmp_path):
    spec_path = tmp_path / "lossy.json"
    spec_path.write_text(json.dumps({**LOSSY, "theta": [1.0]}))
    result = subprocess.run([str(Path(sys.executable).parent / "voi-sweep"), "solve", str(spec_path), "--quiet"],
                            env=ENV, capture_output=True, text=True,
                            timeout=allow(sweep_seconds(len(LOSSES))))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].split()[:3] == ["system", "loss", "theta"]
    assert [float(line.split()[1]) for line in lines[1:]] == LOSSES
