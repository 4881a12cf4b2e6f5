"""Systems of different sizes in one sweep: a scalar plant beside the paper's 2-D plant, on a
real cluster (``dask scheduler`` and ``dask worker`` processes) behind a real server, read
back from the Zarr store, over REST, in the client, the figures and the page (Chromium).

The reference for each system is a sweep of its plant alone at the same position (the
random streams are keyed by the system's index), computed here by the task layer that
the workers run: its stored numbers must come back bit for bit, the padding around them
NaN. A store laid out before the sizes existed (no
``n_states``, ``n_inputs``, ``n_outputs``) must still read as before.
"""
from __future__ import annotations

import re
from pathlib import Path

import httpx
import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import QuadMesh

from cluster import Cluster
from server import Server
from test_api import finished, local_store, submit
from test_pages import browser, context, page  # noqa: F401 - the Chromium fixtures
from service.client import Client as ApiClient
from service.coordinator import template_for
from service.figures import figure
from service.sweepfile import load_spec
from storage import DataRoot, Registry, ZarrStore
from storage.dataset import SIZES, unpadded
from storage.names import POINTS
from workers.tasks import cells_task, system_task

SCALAR = {"label": "scalar", "A": 1.2, "B": 1, "C": 1, "W": 0.01, "V": 0.01, "Q": 1, "R": 1}
PAPER = {"label": "paper", "A": [[1.3, 0], [0, -1.1]], "B": [[0.1], [0.1]], "C": [[1, 0], [0, 1]],
         "W": [[0.001, 0], [0, 0.001]], "V": [[0.001, 0], [0, 0.001]], "Q": [[1, 0], [0, 1]], "R": [[1]]}
THETAS = [0.5, 1.0]
SETTINGS = {
    "theta": THETAS,
    "value_iteration": {"points_per_dim": 41},
    "monte_carlo": {"policies": ["voi", "quadratic", "greedy"], "trials": 20, "horizon": 50,
                    "parameters": 5, "seed": 3},
    "closed_loop": None,
}
MIXED = {"name": "mixed", "systems": [SCALAR, PAPER], **SETTINGS}
# each plant at its position in MIXED: the scalar first, the paper's plant second
ALONE = {"name": "scalar alone", "systems": [SCALAR], **SETTINGS}
TWINS = {"name": "paper second", "systems": [dict(PAPER, label="twin"), PAPER], **SETTINGS}
# a 3-state plant beside the paper's: 21 stored points per axis beside its 101
I3 = np.eye(3).tolist()
THREE = {"label": "three", "A": [[0.9, 0.2, 0], [0, 0.8, 0], [0, 0, 0.7]], "B": I3, "C": I3,
         "W": (0.01 * np.eye(3)).tolist(), "V": (0.01 * np.eye(3)).tolist(), "Q": I3, "R": I3}
THREE_MIXED = {"name": "three beside two", "systems": [PAPER, THREE],
               **SETTINGS, "value_iteration": {"points_per_dim": 9}}
MIDDLE = 101 // 2  # the stored grid has 101 points per axis; the scalar sits at g1 = 50


def computed_sweep(data: Path, document: dict, *, old_layout: bool = False) -> str:
    """``document`` computed here by the task layer (what the cluster's workers run) into a
    store of the data folder ``data``, registered as succeeded, before a server starts on
    it (a running server could take the queued record first); with ``old_layout``, without
    the sizes coordinates, as a sweep laid out before them left it."""
    spec = load_spec(document)
    settings = spec.settings()
    root = DataRoot(data)
    registry = Registry(root.registry_path)
    cells = len(spec.systems) * len(THETAS)
    record = registry.add(document, total=cells)
    registry.set_status(record.id, "running")
    store = ZarrStore(root.store_path(record.id))
    template = template_for(spec, settings)
    store.create(template.drop_vars([*SIZES, POINTS]) if old_layout else template)
    for s, plant in enumerate(spec.plants()):
        system = system_task(settings, s, plant)
        store.write_system(s, system.values)
        store.write_cells([(o.system, o.theta, o.values) for o in cells_task(settings, system, range(len(THETAS)))])
    store.finalize({"status": "succeeded"})
    registry.set_progress(record.id, done=cells)
    registry.set_status(record.id, "succeeded")
    return str(record.id)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """The mixed sweep, submitted to a server on a cluster of worker processes; beside it
    the references and the old-layout store, computed here."""
    folder = tmp_path_factory.mktemp("mixed")
    cluster = Cluster(folder / "cluster").start(workers=1)
    try:
        data = folder / "data"
        ids = dict(alone=computed_sweep(data, ALONE), twins=computed_sweep(data, TWINS),
                   old=computed_sweep(data, ALONE, old_layout=True), three=computed_sweep(data, THREE_MIXED))
        with Server(data, args=["--scheduler", cluster.address]) as server, \
                httpx.Client(base_url=server.url, timeout=30) as http:
            ids["mixed"] = submit(http, MIXED)
            assert finished(http, ids["mixed"])["status"] == "succeeded"
            yield server, http, ids
    finally:
        cluster.close()


def opened(server: Server, sweep_id: str) -> xr.Dataset:
    return xr.open_zarr(local_store(server, sweep_id), zarr_format=3, consolidated=True, chunks=None).load()


@pytest.fixture(scope="module")
def datasets(served):
    server, _, ids = served
    return {name: opened(server, sweep_id) for name, sweep_id in ids.items()}


def assert_same(have: xr.DataArray, want: xr.DataArray, name: str) -> None:
    assert have.dims == want.dims and have.dtype == want.dtype, name
    assert np.array_equal(have.values, want.values, equal_nan=want.dtype.kind == "f"), name


# --- the dataset -------------------------------------------------------------------------

def test_each_system_stores_what_a_sweep_of_its_plant_alone_stores_bit_for_bit(datasets):
    mixed = datasets["mixed"]
    for s, reference in ((0, datasets["alone"]), (1, datasets["twins"])):
        want = reference.isel(system=s)
        assert set(mixed.data_vars) - set(reference.data_vars) == ({"grid_e1"} if s == 0 else set())
        for name in reference.data_vars:
            assert_same(unpadded(mixed[name].isel(system=s)), want[name], name)
    assert mixed.done.values.all()


def test_each_systems_sizes_are_stored_along_system(datasets):
    mixed = datasets["mixed"]
    assert [mixed[name].values.tolist() for name in SIZES] == [[1, 2], [1, 1], [1, 2]]
    assert mixed.sizes["row"] == mixed.sizes["col"] == 2
    assert (mixed.sizes["g0"], mixed.sizes["g1"]) == (101, 101)


def test_the_scalar_is_padded_with_nan_around_its_own_values(datasets):
    scalar = datasets["mixed"].isel(system=0)
    for name in ("h", "Eh", "voi"):
        values = scalar[name].transpose("theta", "g0", "g1").values
        assert np.isfinite(values[:, :, MIDDLE]).all(), name  # its own line, at the middle of g1
        assert np.isnan(np.delete(values, MIDDLE, axis=2)).all(), name
    assert np.isfinite(scalar.grid_e0.values).all() and np.isnan(scalar.grid_e1.values).all()
    for name in ("A", "B", "C", "K", "L", "Xi"):
        matrix = scalar[name].values
        assert np.isfinite(matrix[0, 0]) and np.isnan(matrix.ravel()[1:]).all(), name
    # the larger system fills the grid
    assert np.isfinite(datasets["mixed"].isel(system=1).h.values).all()


# --- REST and the client -----------------------------------------------------------------

def test_rest_gives_one_system_in_its_own_shape(served, datasets):
    _, http, ids = served
    alone = datasets["alone"].isel(system=0)
    answer = http.get(f"/sweeps/{ids['mixed']}/data/h", params={"system": "scalar", "theta": 1.0}).json()
    assert answer["dims"] == ["g0"] and answer["coords"]["n_states"] == 1
    assert answer["values"] == alone.h.sel(theta=1.0).values.tolist()
    assert http.get(f"/sweeps/{ids['mixed']}/data/B", params={"system": "scalar"}).json()["values"] == [[1.0]]
    paper = http.get(f"/sweeps/{ids['mixed']}/data/h", params={"system": "paper", "theta": 1.0}).json()
    assert paper["dims"] == ["g0", "g1"]
    assert paper["values"] == datasets["twins"].h.isel(system=1).sel(theta=1.0).values.tolist()


def test_a_three_state_system_beside_a_two_state_one_comes_back_on_its_own_21_cubed(served, datasets):
    _, http, ids = served
    mixed = datasets["three"]
    assert (mixed.sizes["g0"], mixed.sizes["g1"], mixed.sizes["g2"]) == (101, 101, 21)
    assert mixed[POINTS].values.tolist() == [101, 21]
    three = mixed.h.sel(system="three", theta=1.0)
    own = unpadded(three)
    assert own.shape == (21, 21, 21) and np.isfinite(own.values).all()
    assert np.isnan(three.values).sum() == three.size - 21 ** 3  # all the rest is padding
    answer = http.get(f"/sweeps/{ids['three']}/data/h", params={"system": "three", "theta": 1.0}).json()
    assert answer["dims"] == ["g0", "g1", "g2"] and answer["values"] == own.values.tolist()
    grid = http.get(f"/sweeps/{ids['three']}/data/grid_e0", params={"system": "three", "theta": 1.0}).json()
    assert grid["values"] == mixed.grid_e0.sel(system="three", theta=1.0).values[:21].tolist()
    # the 2-state system keeps its own 101 x 101, the g2 it lacks dropped
    paper = http.get(f"/sweeps/{ids['three']}/data/h", params={"system": "paper", "theta": 1.0}).json()
    assert np.shape(paper["values"]) == (101, 101)


def test_rest_refuses_a_grid_axis_the_one_system_selected_lacks_naming_its_n(served, datasets):
    _, http, ids = served
    refused = http.get(f"/sweeps/{ids['mixed']}/data/grid_e1", params={"system": "scalar"})
    assert refused.status_code == 422
    (error,) = refused.json()["errors"]
    assert error["field"] == "query.system"
    assert error["reason"] == "system 'scalar' has 1 state, on the grid dims g0; grid_e1 is along g1"
    # the scalar's own axis, the paper's second one, and both systems together are answered
    scalar = http.get(f"/sweeps/{ids['mixed']}/data/grid_e0", params={"system": "scalar"}).json()
    assert scalar["values"] == datasets["alone"].grid_e0.isel(system=0).values.tolist()
    paper = http.get(f"/sweeps/{ids['mixed']}/data/grid_e1", params={"system": "paper"}).json()
    assert paper["values"] == datasets["twins"].grid_e1.isel(system=1).values.tolist()
    both = http.get(f"/sweeps/{ids['mixed']}/data/grid_e1", params={"theta": 0.5})
    assert both.status_code == 200 and both.json()["dims"] == ["system", "g1"]


def test_rest_gives_several_systems_padded_with_null(served, datasets):
    _, http, ids = served
    answer = http.get(f"/sweeps/{ids['mixed']}/data/h", params={"theta": 0.5}).json()
    assert answer["dims"] == ["system", "g0", "g1"]
    assert answer["coords"]["n_states"] == [1, 2] and answer["coord_dims"]["n_states"] == ["system"]
    scalar = np.array(answer["values"][0], dtype=float)  # null: NaN
    assert np.isfinite(scalar[:, MIDDLE]).all() and np.isnan(np.delete(scalar, MIDDLE, axis=1)).all()


def test_the_client_selects_one_system_in_its_own_shape(served, datasets):
    server, _, ids = served
    with ApiClient(server.url) as client:
        sweep = client.sweep(ids["mixed"])
        selected = sweep.select("voi", system="scalar", theta=0.5)
        assert selected.dims == ("g0",) and int(selected.n_states) == 1
        np.testing.assert_array_equal(selected.values, datasets["alone"].voi.isel(system=0, theta=0).values)
        lazy = sweep.dataset()
        assert_same(unpadded(lazy.Eh.sel(system="scalar", theta=1.0)).load(),
                    datasets["alone"].Eh.isel(system=0, theta=1), "Eh")


# --- the figures and the page ------------------------------------------------------------

def test_the_value_figure_draws_each_system_on_its_own_axes(datasets):
    mixed = datasets["mixed"]
    curves = figure(mixed, "value", system="scalar", theta=1.0)
    (h,) = [line for line in curves.axes[0].get_lines() if line.get_label() == "h(e)"]
    np.testing.assert_array_equal(h.get_xdata(), mixed.grid_e0.isel(system=0, theta=1).values)
    np.testing.assert_array_equal(h.get_ydata(), datasets["alone"].h.isel(system=0, theta=1).values)
    images = figure(mixed, "value", system="paper", theta=1.0)
    (mesh,) = [child for child in images.axes[0].get_children() if isinstance(child, QuadMesh)]
    assert mesh.get_array().shape == (101, 101) and np.isfinite(mesh.get_array()).all()


def test_the_page_shows_each_systems_n_and_a_value_figure_of_each_size(served, page):
    from playwright.sync_api import expect

    server, _, ids = served
    page.goto(f"{server.url}/sweeps/{ids['mixed']}/page")
    header = page.locator("#summary thead th")
    assert [header.nth(i).inner_text() for i in range(3)] == ["system", "n", "θ"]
    rows = page.locator("#summary tbody tr")
    assert [(rows.nth(i).locator("td").nth(0).inner_text(), rows.nth(i).locator("td").nth(1).inner_text())
            for i in range(rows.count())] == [("scalar", "1"), ("scalar", "1"), ("paper", "2"), ("paper", "2")]
    assert "—" not in page.inner_text("#summary tbody")
    for s, label in enumerate(("scalar", "paper")):
        image = page.locator(f"#figure-value-{s} img")
        assert image.get_attribute("src").endswith(f"/plots/value.png?system={label}")
        expect(page.locator(f"#figure-value-{s}")).to_have_attribute("data-state", "drawn")
        assert image.evaluate("image => image.naturalWidth") > 0
    expect(page.locator("figure[data-state=drawn]")).to_have_count(7)  # two value figures, five others


# --- a store laid out before the sizes ---------------------------------------------------

def test_a_store_laid_out_before_the_sizes_reads_as_before_over_rest_and_on_the_page(served, datasets):
    _, http, ids = served
    old = ids["old"]
    assert not {*SIZES, POINTS} & set(datasets["old"].coords)
    for variable, params in (("h", {"system": "scalar", "theta": 0.5}), ("A", {}), ("cost", {"policy": "voi"})):
        have = http.get(f"/sweeps/{old}/data/{variable}", params=params).json()
        want = http.get(f"/sweeps/{ids['alone']}/data/{variable}", params=params).json()
        for name in (*SIZES, POINTS):  # all the new layout adds
            del want["coords"][name], want["coord_dims"][name]
        assert have == want, variable
    assert http.get(f"/sweeps/{old}/plots/value.png").headers["content-type"] == "image/png"
    page = http.get(f"/sweeps/{old}/page").text
    header = re.search(r"<thead>(.*?)</thead>", page, re.S).group(1)
    assert re.findall(r"<th[^>]*>([^<]*)</th>", header)[:3] == ["system", "θ", "J*"]
    assert page.count('class="figure"') == 6
