"""Parametric sweeps end to end: a template over two plant parameters, on a real Dask
cluster, into real Zarr stores, read back locally, over REST, in the client and the CLI.

The reference is the same sweep with every system written out by hand: it must give
the same dataset bit for bit, with the parameters as coordinates besides.
"""
from __future__ import annotations

import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
import xarray as xr
from dask.distributed import Client, LocalCluster
from matplotlib.collections import QuadMesh

from server import ENV, Server
from service.client import Client as ApiClient
from service.coordinator import run, template_for
from service.figures import PARAMETER_KINDS, SWEEP_KINDS, SelectionError, figure, kinds_of, render_png
from storage import MemoryStore, ZarrStore
from storage.dataset import PARAMETER_ROLE, index_parameters, parameter_names
from waiting import START_SECONDS, allow, sweep_seconds
from service.sweepfile import load_spec

A_VALUES, W_VALUES, THETAS = [1.1, 1.2, 1.3], [0.005, 0.02], [0.5, 1.0]
SETTINGS = {
    "theta": THETAS,
    "monte_carlo": {"policies": ["voi", "quadratic", "greedy"], "trials": 20, "horizon": 50,
                    "parameters": 5, "seed": 3},
    "closed_loop": None,
}
FIXED = {"label": "fixed", "A": 1.25, "B": 1, "C": 1, "W": 0.01, "V": 0.01, "Q": 1, "R": 1}
POLE = {"label": "pole", "A": "a", "B": 1, "C": 1, "W": "w", "V": 0.01, "Q": 1, "R": "0.5 * 2",
        "parameters": {"a": {"start": 1.1, "stop": 1.3, "num": 3}, "w": W_VALUES}}
PARAMETRIC = {"name": "pole", "systems": [FIXED, POLE], **SETTINGS}
BY_HAND = {"name": "pole", "systems": [FIXED] + [
    {"label": f"pole[a={a:g},w={w:g}]", "A": a, "B": 1, "C": 1, "W": w, "V": 0.01, "Q": 1, "R": 1}
    for a in A_VALUES for w in W_VALUES], **SETTINGS}
CELLS = (1 + len(A_VALUES) * len(W_VALUES)) * len(THETAS)


@pytest.fixture(scope="module")
def cluster():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as local:
        with Client(local) as client:
            yield local, client


def swept(client, folder: Path, documents: dict) -> dict:
    """Each named sweep file run by the coordinator on ``client``, into folder/<name>.zarr."""
    paths = {}
    for name, document in documents.items():
        paths[name] = folder / f"{name}.zarr"
        outcome = run(document, ZarrStore(paths[name]), client)
        assert outcome.status == "succeeded" and not outcome.failed, outcome
    return paths


@pytest.fixture(scope="module")
def stores(cluster, tmp_path_factory):
    """Both sweeps run by the coordinator on the same cluster, each into a Zarr store."""
    _, client = cluster
    paths = swept(client, tmp_path_factory.mktemp("parametric"), {"parametric": PARAMETRIC, "by_hand": BY_HAND})
    assert all(opened(path).done.values.sum() == 14 for path in paths.values())
    return paths


def opened(path: Path) -> xr.Dataset:
    return xr.open_zarr(path, zarr_format=3, consolidated=True, chunks=None)


# --- the dataset -------------------------------------------------------------------------

def test_two_parameter_sweep_equals_the_same_systems_written_by_hand(stores):
    parametric, by_hand = opened(stores["parametric"]), opened(stores["by_hand"])
    assert list(parametric.system.values) == list(by_hand.system.values) == [
        "fixed", "pole[a=1.1,w=0.005]", "pole[a=1.1,w=0.02]", "pole[a=1.2,w=0.005]",
        "pole[a=1.2,w=0.02]", "pole[a=1.3,w=0.005]", "pole[a=1.3,w=0.02]"]
    assert sorted(parametric.data_vars) == sorted(by_hand.data_vars)
    assert parametric.done.values.all()
    for name in by_hand.data_vars:
        have, want = parametric[name].values, by_hand[name].values
        assert have.dtype == want.dtype, name
        assert np.array_equal(have, want, equal_nan=want.dtype.kind == "f"), name


def test_each_swept_parameter_is_a_coordinate_along_system(stores):
    dataset = opened(stores["parametric"])
    assert parameter_names(dataset) == ["a", "w"]
    for name, values in (("a", [1.1, 1.1, 1.2, 1.2, 1.3, 1.3]), ("w", W_VALUES * 3)):
        coordinate = dataset[name]
        assert coordinate.dims == ("system",) and coordinate.attrs["role"] == PARAMETER_ROLE
        assert math.isnan(coordinate.values[0])  # the hand-written system has none
        assert coordinate.values[1:].tolist() == values
    # and they are what the plant matrices hold
    np.testing.assert_array_equal(dataset.A.values[1:, 0, 0], dataset.a.values[1:])
    np.testing.assert_array_equal(dataset.W.values[1:, 0, 0], dataset.w.values[1:])
    assert parameter_names(opened(stores["by_hand"])) == []


def test_memory_and_zarr_stores_hold_the_same_parameter_coordinates():
    spec = load_spec(PARAMETRIC)
    memory = MemoryStore()
    memory.create(template_for(spec, spec.settings()))
    for name, values in spec.parameter_values().items():
        np.testing.assert_array_equal(memory.open()[name].values, values)


def test_results_select_by_parameter_value_locally(stores):
    dataset = index_parameters(opened(stores["parametric"]))
    by_hand = opened(stores["by_hand"])

    family = dataset.J_opt.sel(a=1.2, theta=0.5)  # every w at a = 1.2
    assert family.dims == ("system",) and family.w.values.tolist() == W_VALUES
    np.testing.assert_array_equal(
        family.values, by_hand.J_opt.sel(system=["pole[a=1.2,w=0.005]", "pole[a=1.2,w=0.02]"], theta=0.5).values)

    one = dataset.J_opt.sel(a=1.3, w=0.02, theta=1.0)  # every parameter given: one system
    assert one.dims == () and str(one.system.values) == "pole[a=1.3,w=0.02]"
    assert one.item() == by_hand.J_opt.sel(system="pole[a=1.3,w=0.02]", theta=1.0).item()

    nearest = dataset.J_opt.sel(a=1.24, theta=0.6, method="nearest")
    assert nearest.a.values.tolist() == [1.2, 1.2] and float(nearest.theta) == 0.5
    assert dataset.sel(system="fixed").J_opt.dims == ("theta",)  # labels select as before
    with pytest.raises(KeyError, match="no system has a = 1.25"):
        dataset.J_opt.sel(a=1.25)


def test_J_star_grows_with_the_pole_and_the_noise(stores):
    # a physical check of the numbers: a more unstable plant, or more noise, costs more
    J = index_parameters(opened(stores["parametric"])).J_opt
    for w in W_VALUES:
        assert np.all(np.diff(J.sel(w=w, theta=1.0).values) > 0)
    for a in A_VALUES:
        low, high = J.sel(a=a, theta=1.0).values
        assert high > low


# --- the figures ---------------------------------------------------------------------------

def test_a_sweep_with_two_parameters_draws_every_kind(stores):
    dataset = ZarrStore(stores["parametric"]).open()
    assert kinds_of(dataset) == SWEEP_KINDS + PARAMETER_KINDS  # and no channel
    assert kinds_of(ZarrStore(stores["by_hand"]).open()) == SWEEP_KINDS


def test_the_parameter_figure_draws_J_star_against_a_for_each_w(stores):
    dataset = ZarrStore(stores["parametric"]).open()
    drawn = figure(dataset, "parameter", theta=1.0)
    left, right = drawn.axes[:2]
    lines = {line.get_label(): line for line in left.get_lines()}
    assert sorted(lines) == ["w = 0.005", "w = 0.02"]
    for w in W_VALUES:
        x, y = lines[f"w = {w:g}"].get_data()
        assert list(x) == A_VALUES
        labels = [f"pole[a={a:g},w={w:g}]" for a in A_VALUES]
        np.testing.assert_array_equal(y, dataset.J_opt.sel(system=labels, theta=1.0).values)
    # the excess panel: each law's (cost - J*) / J* at the first w, against a
    assert "w = 0.005" in right.get_title()
    png = render_png(dataset, "parameter", parameter="w", at={"a": 1.2})
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_heatmap_holds_J_star_over_a_and_w(stores):
    dataset = ZarrStore(stores["parametric"]).open()
    drawn = figure(dataset, "heatmap", theta=0.5, policy="quadratic")
    mesh = next(child for child in drawn.axes[0].get_children() if isinstance(child, QuadMesh))
    grid = np.asarray(mesh.get_array()).reshape(len(W_VALUES), len(A_VALUES))  # rows along w
    for i, a in enumerate(A_VALUES):
        for j, w in enumerate(W_VALUES):
            assert grid[j, i] == dataset.J_opt.sel(system=f"pole[a={a:g},w={w:g}]", theta=0.5).item()
    assert "quadratic" in drawn.axes[1].get_title()


@pytest.mark.parametrize("kind", PARAMETER_KINDS)
def test_parameter_figures_of_a_sweep_without_parameters_are_refused(stores, kind):
    with pytest.raises(SelectionError, match="this sweep has none") as raised:
        figure(ZarrStore(stores["by_hand"]).open(), kind)
    assert raised.value.field == "kind"


@pytest.mark.parametrize("selection, field, message", [
    ({"parameter": "b"}, "parameter", "'b' is not a parameter of this sweep (its parameters: a, w)"),
    ({"at": {"b": 1}}, "b", "not a parameter of this sweep"),
    ({"at": {"a": 1.2}}, "a", "is drawn on an axis"),
    ({"at": {"w": "x"}}, "w", "must be a finite number"),
    ({"policy": "voi"}, "policy", "only the heatmap draws one policy"),
])
def test_a_bad_parameter_selection_is_refused_naming_it(stores, selection, field, message):
    with pytest.raises(SelectionError, match=re.escape(message)) as raised:
        figure(ZarrStore(stores["parametric"]).open(), "parameter", **selection)
    assert raised.value.field == field


def test_a_heatmap_needs_two_parameters():
    document = {**PARAMETRIC, "systems": [{**POLE, "W": 0.01, "parameters": {"a": [1.1, 1.2]}}]}
    spec = load_spec(document)
    store = MemoryStore()
    store.create(template_for(spec, spec.settings()))
    with pytest.raises(SelectionError, match="'heatmap' needs two plant parameters"):
        figure(store.open(), "heatmap")
    assert kinds_of(store.open()) == SWEEP_KINDS + ("parameter",)


# --- REST, the client and the CLI ------------------------------------------------------------

@pytest.fixture(scope="module")
def served(cluster, tmp_path_factory):
    """A real server on the module's cluster, with the parametric sweep run through it."""
    local, _ = cluster
    with Server(tmp_path_factory.mktemp("served") / "data",
                args=["--scheduler", local.scheduler_address]) as server:
        with ApiClient(server.url) as client:
            sweep = client.submit(PARAMETRIC)
            sweep.wait(timeout=allow(sweep_seconds(CELLS)))
            yield server, sweep


def test_rest_selects_by_parameter_value_nearest_like_theta(served, stores):
    server, sweep = served
    expected = index_parameters(opened(stores["parametric"])).J_opt
    answer = httpx.get(f"{server.url}/sweeps/{sweep.id}/data/J_opt", params={"a": 1.3, "theta": 0.5}).json()
    assert answer["dims"] == ["system"]
    assert answer["coords"]["system"] == ["pole[a=1.3,w=0.005]", "pole[a=1.3,w=0.02]"]
    assert answer["coords"]["w"] == W_VALUES and answer["coord_dims"]["w"] == ["system"]
    assert answer["values"] == expected.sel(a=1.3, theta=0.5).values.tolist()

    near = httpx.get(f"{server.url}/sweeps/{sweep.id}/data/J_opt",
                     params={"a": 1.28, "w": 0.019, "theta": 0.9}).json()
    assert near["dims"] == [] and near["coords"]["system"] == "pole[a=1.3,w=0.02]"
    assert near["values"] == expected.sel(a=1.3, w=0.02, theta=1.0).item()

    csv = httpx.get(f"{server.url}/sweeps/{sweep.id}/data/J_opt", params={"a": 1.1, "format": "csv"}).text
    assert csv.splitlines()[0].split(",")[:2] == ["system", "theta"] and "w" in csv.splitlines()[0]


@pytest.mark.parametrize("params, field, words", [
    ({"b": 1, "c": 2}, ["query.b", "query.c"], "b, c: not a dimension or parameter of J_opt"),
    ({"a": "x"}, ["query.a"], "a: not a finite number"),
    ({"a": 1.1, "system": "fixed"}, ["query.a"], "no system of this sweep matches a=1.1"),
])
def test_rest_refuses_an_unknown_or_bad_parameter_with_a_422_naming_it(served, params, field, words):
    server, sweep = served
    response = httpx.get(f"{server.url}/sweeps/{sweep.id}/data/J_opt", params=params)
    assert response.status_code == 422
    assert response.headers["content-type"].startswith("application/problem+json")
    problem = response.json()
    assert words in problem["detail"]
    assert [error["field"] for error in problem["errors"]] == field


def test_the_client_selects_by_parameter_and_its_dataset_by_value(served, stores):
    _, sweep = served
    expected = index_parameters(opened(stores["parametric"]))
    selected = sweep.select("J_opt", a=1.3)
    assert selected.dims == ("system", "theta")
    assert selected.w.dims == ("system",) and selected.w.values.tolist() == W_VALUES
    np.testing.assert_array_equal(selected.values, expected.J_opt.sel(a=1.3).values)
    remote = sweep.dataset()
    assert remote.J_opt.sel(a=1.2, theta=0.5).values.tolist() == expected.J_opt.sel(a=1.2, theta=0.5).values.tolist()


def test_rest_draws_the_parameter_figures(served):
    server, sweep = served
    for kind, params in (("parameter", {}), ("heatmap", {"policy": "greedy"}), ("parameter", {"w": 0.02})):
        response = httpx.get(f"{server.url}/sweeps/{sweep.id}/plots/{kind}.png", params=params)
        assert response.status_code == 200 and response.content[:8] == b"\x89PNG\r\n\x1a\n", kind
    refused = httpx.get(f"{server.url}/sweeps/{sweep.id}/plots/parameter.png", params={"parameter": "b"})
    assert refused.status_code == 422 and refused.json()["errors"][0]["field"] == "query.parameter"


def test_cli_run_writes_the_parameter_figures(cluster, tmp_path):
    local, _ = cluster
    spec_path = tmp_path / "pole.json"
    spec_path.write_text(json.dumps(PARAMETRIC))
    result = subprocess.run(
        [str(Path(sys.executable).parent / "voi-sweep"), "run", str(spec_path), "--out", str(tmp_path / "out"),
         "--scheduler", local.scheduler_address, "--quiet"],
        env=ENV, capture_output=True, text=True, timeout=allow(START_SECONDS + sweep_seconds(CELLS)))
    assert result.returncode == 0, result.stderr
    for kind in SWEEP_KINDS + PARAMETER_KINDS:
        assert (tmp_path / "out" / f"pole-{kind}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", kind
    assert "pole[a=1.3,w=0.02]" in result.stdout
    assert "14/14 cells done, 0 failed" in result.stdout


def test_a_sweep_file_over_the_limits_after_expansion_is_refused_over_rest(served):
    server, _ = served
    huge = {**PARAMETRIC, "systems": [{**POLE, "parameters": {"a": {"start": 1.1, "stop": 1.3, "num": 1000},
                                                              "w": {"start": 0.01, "stop": 0.02, "num": 1000}}}]}
    response = httpx.post(f"{server.url}/sweeps", json=huge)
    assert response.status_code == 422
    assert "1000000 systems after expanding the templates" in response.text
