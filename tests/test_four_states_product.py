"""Four-state plants through the product: a 4-D sweep on a real Dask cluster of separate
processes and a real server, into a Zarr store, read over REST with g3 selections, drawn
(the value figure's slice), shown on the page in Chromium and solved by ``voi-sweep solve``;
and the two four-state examples.

The sweep is small (9 points per axis, two thetas, tiny Monte Carlo), so it runs in
seconds. Its plant has a rotation in (e0, e1) and a state e3 its weights hardly price,
so that the value figure's slice is not just the first two axes.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
import scipy.linalg
import xarray as xr

from cluster import Cluster
from references import batch_reactor_plant
from server import ENV, Server
from test_pages import browser, context, page  # noqa: F401 - the Chromium fixtures
from waiting import allow, sweep_seconds
from service.client import Client as ApiClient
from service.figures import figure
from service.sweepfile import SpecError, load_spec

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
THETAS = [0.2, 0.5]
POINTS = 9
FOUR = {
    "name": "four states",
    "systems": [{
        "label": "four",
        "A": [[1.1, 0.2, 0, 0], [-0.2, 1.1, 0, 0], [0, 0, 0.9, 0], [0, 0, 0, 0.7]],
        "B": np.eye(4).tolist(), "C": np.eye(4).tolist(),
        "W": (0.01 * np.eye(4)).tolist(), "V": (0.01 * np.eye(4)).tolist(),
        # e3 is hardly priced (M_33 = 0.026 against 1.8 and 2.5): never on the slice
        "Q": np.diag([1, 1, 4, 0.25]).tolist(), "R": np.eye(4).tolist(),
    }],
    "theta": THETAS,
    "value_iteration": {"points_per_dim": POINTS},
    "monte_carlo": {"policies": ["voi", "quadratic"], "trials": 20, "horizon": 50, "parameters": 5,
                    "seed": 4},
    "closed_loop": None,
}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """FOUR run by a server on a cluster of a scheduler and two worker processes."""
    folder = tmp_path_factory.mktemp("four")
    with Cluster(folder / "cluster") as cluster:
        with Server(folder / "data", args=["--scheduler", cluster.address]) as server:
            with ApiClient(server.url) as client:
                sweep = client.submit(FOUR)
                sweep.wait(progress=False, timeout=allow(sweep_seconds(4 * len(THETAS))))
                yield server, sweep


@pytest.fixture(scope="module")
def http(served):
    server, _ = served
    with httpx.Client(base_url=server.url, timeout=allow(10)) as client:
        yield client


@pytest.fixture(scope="module")
def dataset(served) -> xr.Dataset:
    server, sweep = served
    return xr.open_zarr(f"{server.url}/sweeps/{sweep.id}/zarr", zarr_format=3, consolidated=True,
                        chunks=None).load()


def test_a_four_state_sweep_solves_every_cell_on_the_cluster(served, dataset):
    _, sweep = served
    assert sweep.status()["status"] == "succeeded"
    assert dataset.done.values.all() and np.isfinite(dataset.J_opt.values).all()
    assert dataset.h.dims == ("system", "theta", "g0", "g1", "g2", "g3")
    # stored on 9 points an axis (the most whose 4-D grid stays within 101**2 points)
    assert dataset.h.shape[2:] == (9,) * 4 and np.isfinite(dataset.h.values).all()
    # a dearer transmission costs more
    assert np.all(np.diff(dataset.J_opt.values[0]) > 0)


def test_rest_selects_along_g3(served, http, dataset):
    _, sweep = served
    answer = http.get(f"/sweeps/{sweep.id}/data/h",
                       params={"system": "four", "theta": 0.5, "g3": [0, 3], "g0": 7}).json()
    assert answer["dims"] == ["g1", "g2", "g3"]
    assert answer["coords"]["g3"] == [0, 3] and answer["coords"]["g0"] == 7
    expected = dataset.h.isel(system=0, theta=1, g0=7, g3=[0, 3]).values
    np.testing.assert_array_equal(np.array(answer["values"], dtype=float), expected)
    # one position drops the dim, as for g0 .. g2
    single = http.get(f"/sweeps/{sweep.id}/data/grid_e3",
                       params={"system": "four", "theta": 0.2, "g3": 8}).json()
    assert single["dims"] == [] and single["values"] == float(dataset.grid_e3.values[0, 0, -1])


def test_rest_refuses_a_g3_past_the_grid_naming_it(served, http, dataset):
    _, sweep = served
    stored = dataset.sizes["g3"]
    response = http.get(f"/sweeps/{sweep.id}/data/h", params={"g3": stored})
    assert response.status_code == 422
    (error,) = response.json()["errors"]
    assert error["field"] == "query.g3" and f"0..{stored - 1}" in error["reason"]


def test_the_openapi_schema_documents_g0_to_g3(http):
    schema = http.get("/openapi.json").json()
    parameters = schema["paths"]["/sweeps/{sweep_id}/data/{variable}"]["get"]["parameters"]
    documented = {parameter["name"]: parameter for parameter in parameters}
    for dim in ("g0", "g1", "g2", "g3"):
        assert documented[dim]["in"] == "query" and "grid positions" in documented[dim]["description"]


def test_the_value_figure_is_the_slice_through_the_priced_axes(dataset):
    drawn = figure(dataset, "value", theta=0.5)
    title = drawn.get_suptitle()
    # e2 has the largest M_ii, e3 almost none: e3 is held at 0, e2 is drawn
    assert "slice through $e_" in title and "$e_3$ = 0" in title.split("; ")[-1], title
    x_axis, y_axis = (int(label[3]) for label in (drawn.axes[0].get_xlabel(), drawn.axes[0].get_ylabel()))
    assert 2 in (x_axis, y_axis) and 3 not in (x_axis, y_axis)
    held = [axis for axis in range(4) if axis not in (x_axis, y_axis)]
    cell = dataset.isel(system=0, theta=1)
    stored = dataset.sizes["g0"]
    expected = cell.h.isel({f"g{axis}": stored // 2 for axis in held}).transpose(
        f"g{x_axis}", f"g{y_axis}").values
    shown = np.asarray(drawn.axes[0].collections[0].get_array()).reshape(stored, stored)
    np.testing.assert_allclose(shown, expected.T)


def test_the_page_shows_the_four_state_sweep_and_its_figures(served, http, page, tmp_path):
    from playwright.sync_api import expect

    server, sweep = served
    page.goto(f"{server.url}/sweeps/{sweep.id}/page")
    expect(page.locator("#status")).to_have_text("succeeded")
    rows = page.locator("#summary tbody tr")
    assert rows.count() == len(THETAS)
    assert "—" not in page.inner_text("#summary tbody")
    page.wait_for_function("[...document.images].every(image => image.complete)")
    widths = page.evaluate("[...document.images].map(image => image.naturalWidth)")
    assert len(widths) == 6 and all(width > 0 for width in widths), widths  # the frontier among them
    expect(page.locator("figure[data-state=drawn]")).to_have_count(6)
    page.screenshot(path=str(tmp_path / "four-states-page.png"), full_page=True)
    value = http.get(f"/sweeps/{sweep.id}/plots/value.png", params={"theta": 0.5})
    assert value.status_code == 200 and value.content[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "four-states-value.png").write_bytes(value.content)


def test_cli_solve_prints_a_four_axis_grid(tmp_path):
    spec_path = tmp_path / "four.json"
    spec_path.write_text(json.dumps({**FOUR, "theta": [0.5]}))
    result = subprocess.run([str(Path(sys.executable).parent / "voi-sweep"), "solve", str(spec_path), "--quiet"],
                            env=ENV, capture_output=True, text=True, timeout=allow(sweep_seconds(4)))
    assert result.returncode == 0, result.stderr
    header, row = result.stdout.splitlines()
    assert row.split()[0] == "four" and row.split()[-2] == "x".join([str(POINTS)] * 4)
    # the grid column lines up under its header
    assert header.index("grid") + len("grid") == row.index(row.split()[-2]) + len(row.split()[-2])


# --- the examples -------------------------------------------------------------------------

def zero_order_hold(A, B, h: float) -> tuple[np.ndarray, np.ndarray]:
    """A and B of x' = A x + B u held over h: the blocks of expm(h [[A, B], [0, 0]])."""
    n, m = np.shape(B)
    augmented = np.zeros((n + m, n + m))
    augmented[:n, :n], augmented[:n, n:] = A, B
    held = scipy.linalg.expm(h * augmented)
    return held[:n, :n], held[:n, n:]


def pendulum_on_cart(cart=0.5, mass=0.2, friction=0.1, length=0.3, inertia=0.006, g=9.8):
    """The linearised cart and pendulum of the Control Tutorials, state (x, xdot, phi, phidot)."""
    p = inertia * (cart + mass) + cart * mass * length**2
    A = [[0, 1, 0, 0],
         [0, -(inertia + mass * length**2) * friction / p, mass**2 * g * length**2 / p, 0],
         [0, 0, 0, 1],
         [0, -mass * length * friction / p, mass * g * length * (cart + mass) / p, 0]]
    B = [[0], [(inertia + mass * length**2) / p], [0], [mass * length / p]]
    return np.array(A), np.array(B)


def test_the_batch_reactor_example_is_the_plant_the_solver_is_measured_on():
    document = json.loads((EXAMPLES / "batch_reactor.json").read_text())
    (system,) = document["systems"]
    plant = batch_reactor_plant()  # held at h = 0.05 by tests/references.py, W = V = 0.01 I
    for name in ("A", "B", "C", "W", "V", "Q", "R"):
        np.testing.assert_allclose(system[name], getattr(plant, name), rtol=1e-8, atol=1e-10, err_msg=name)
    assert "h = 0.05" in document["description"]


def test_the_pendulum_example_is_the_tutorials_cart_held_at_h_0_05():
    document = json.loads((EXAMPLES / "pendulum.json").read_text())
    (system,) = document["systems"]
    A, B = zero_order_hold(*pendulum_on_cart(), 0.05)
    np.testing.assert_allclose(system["A"], A, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(system["B"], B, rtol=1e-8, atol=1e-10)
    assert system["C"] == np.eye(4).tolist()
    assert "h = 0.05" in document["description"]


@pytest.mark.parametrize("name", ["batch_reactor", "pendulum"])
def test_the_four_state_examples_validate(name):
    spec = load_spec(EXAMPLES / f"{name}.json")
    assert [size[0] for size in spec.sizes] == [4] and spec.description


def test_a_sweep_file_may_say_what_it_is_and_keeps_it_with_its_data():
    paper = json.loads((EXAMPLES / "paper.json").read_text())
    spec = load_spec({**paper, "description": "the paper's plant"})
    assert spec.description == "the paper's plant"
    assert spec.model_dump(mode="json")["description"] == "the paper's plant"  # stored as "sweep"
    with pytest.raises(SpecError) as refused:
        load_spec({**paper, "description": "x" * 4001})
    (fault,) = refused.value.faults
    assert fault.location == "description" and "4000" in fault.reason
