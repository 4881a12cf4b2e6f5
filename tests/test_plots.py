"""The paper's four figures and the excess figure, drawn from real sweep datasets built
without Dask.

One small sweep of the paper's system (three theta values) is computed once per module
with the task layer of ``workers.tasks`` and written to ``MemoryStore``s: every cell, one
cell, or none. A scalar sweep covers n = 1. A hand-made three-state dataset covers the
slice through e_2 = 0 and the grid's NaN padding, which no solver run would produce this
cheaply; a hand-made four-state one the slice through the two axes of most e'Me.
"""
from __future__ import annotations

import io
import sys
import threading
from types import SimpleNamespace

import matplotlib.image
import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import QuadMesh
from matplotlib.container import ErrorbarContainer
from matplotlib.contour import ContourSet

from service.figures import (CHANNEL_KINDS, KINDS, PARAMETER_KINDS, SWEEP_KINDS, SelectionError, figure,
                             figure_name, render_png, save_plot)
from storage import MemoryStore, ZarrStore
from storage.dataset import template
from service.sweepfile import load_spec
from service.coordinator import template_for
from workers import tasks
from workers.tasks import cells_task, system_task

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
NOTICE = "no finished cells yet"
EVERY_LAW = "every law"

PAPER_SYSTEM = {
    "label": "paper",
    "A": [[1.3, 0], [0, -1.1]], "B": [[0.1], [0.1]], "C": [[1, 0], [0, 1]],
    "W": [[0.001, 0], [0, 0.001]], "V": [[0.001, 0], [0, 0.001]],
    "Q": [[1, 0], [0, 1]], "R": [[1]],
}
SCALAR_SYSTEM = {"label": "scalar", "A": 1.2, "B": 1, "C": 1, "W": 0.01, "V": 0.01, "Q": 1, "R": 1}


def sweep_file(system: dict, theta) -> dict:
    return {
        "name": f"{system['label']} plots test",
        "systems": [system],
        "theta": theta,
        "monte_carlo": {"trials": 50, "horizon": 100, "parameters": 10},
        "closed_loop": None,
    }


def computed(document: dict) -> SimpleNamespace:
    """The sweep's spec, settings, system results and every cell's outcome."""
    spec = load_spec(document)
    settings = spec.settings()
    systems = [system_task(settings, index, plant) for index, plant in enumerate(spec.plants())]
    outcomes = [
        outcome
        for system in systems
        for outcome in cells_task(settings, system, range(len(settings.thetas)))
    ]
    assert all(outcome.error is None for outcome in outcomes), [o.error for o in outcomes]
    return SimpleNamespace(spec=spec, settings=settings, systems=systems, outcomes=outcomes)


def dataset_of(sweep: SimpleNamespace, cells: list[tuple[int, int, dict]]):
    """A store of ``sweep`` holding the systems and exactly ``cells``; its dataset."""
    store = MemoryStore()
    store.create(template_for(sweep.spec, sweep.settings))
    for system in sweep.systems:
        store.write_system(system.index, system.values)
    if cells:
        store.write_cells(cells)
    return store.open()


def all_cells(sweep: SimpleNamespace) -> list[tuple[int, int, dict]]:
    return [(o.system, o.theta, o.values) for o in sweep.outcomes]


def copies(sweep: SimpleNamespace, count: int):
    """A dataset of ``count`` systems, each holding the first system's computed values."""
    document = sweep.spec.model_dump(mode="json")
    system = document["systems"][0]
    document["systems"] = [{**system, "label": f"copy {i}"} for i in range(count)]
    spec = load_spec(document)
    store = MemoryStore()
    store.create(template_for(spec, spec.settings()))
    for s in range(count):
        store.write_system(s, sweep.systems[0].values)
        store.write_cells([(s, o.theta, o.values) for o in sweep.outcomes if o.system == 0])
    return store.open()


@pytest.fixture(scope="module")
def paper_sweep() -> SimpleNamespace:
    return computed(sweep_file(PAPER_SYSTEM, {"start": 0.1, "stop": 5, "num": 3}))


@pytest.fixture(scope="module")
def paper(paper_sweep):
    return dataset_of(paper_sweep, all_cells(paper_sweep))


@pytest.fixture(scope="module")
def partial(paper_sweep):
    """A sweep still running: only the last cell (theta = 5) is done."""
    return dataset_of(paper_sweep, all_cells(paper_sweep)[-1:])


@pytest.fixture(scope="module")
def empty(paper_sweep):
    return dataset_of(paper_sweep, [])


@pytest.fixture(scope="module")
def scalar():
    sweep = computed(sweep_file(SCALAR_SYSTEM, [0.2, 1.0]))
    return dataset_of(sweep, all_cells(sweep))


def failing_value_iteration(document: dict, fails) -> SimpleNamespace:
    """``computed``, but with value iteration raising as a 1e308 box does (OverflowError)
    at each theta where ``fails(theta)``: those cells fail."""
    solve = tasks.solve

    def solve_or_overflow(problem, **options):
        if fails(problem.theta):
            raise OverflowError("(34, 'Numerical result out of range')")
        return solve(problem, **options)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(tasks, "solve", solve_or_overflow)
        spec = load_spec(document)
        settings = spec.settings()
        systems = [system_task(settings, index, plant) for index, plant in enumerate(spec.plants())]
        outcomes = [outcome for system in systems
                    for outcome in cells_task(settings, system, range(len(settings.thetas)))]
    assert [o.error is not None for o in outcomes] == [fails(settings.thetas[o.theta]) for o in outcomes]
    return SimpleNamespace(spec=spec, settings=settings, systems=systems, outcomes=outcomes)


def finished_cells(sweep: SimpleNamespace) -> list[tuple[int, int, dict]]:
    return [(o.system, o.theta, o.values) for o in sweep.outcomes if o.error is None]


# a template over two plant parameters, so that every kind can be drawn
POLE_SYSTEM = {"label": "pole", "A": "a", "B": 1, "C": 1, "W": "w", "V": 0.01, "Q": 1, "R": 1,
               "parameters": {"a": [1.1, 1.3], "w": [0.005, 0.02]}}


@pytest.fixture(scope="module")
def unsolved():
    """A sweep whose value iteration failed in every cell."""
    sweep = failing_value_iteration(sweep_file(POLE_SYSTEM, [0.5, 1.0, 2.0]), lambda theta: True)
    return dataset_of(sweep, finished_cells(sweep))


@pytest.fixture(scope="module")
def partly_solved_sweep():
    """A sweep whose value iteration failed at theta 1 and 2, not at 0.5."""
    return failing_value_iteration(sweep_file(POLE_SYSTEM, [0.5, 1.0, 2.0]), lambda theta: theta > 0.7)


@pytest.fixture(scope="module")
def partly_solved(partly_solved_sweep):
    return dataset_of(partly_solved_sweep, finished_cells(partly_solved_sweep))


@pytest.fixture(scope="module")
def done_unsolved(partly_solved_sweep):
    """As a store of a version before failed value iteration failed its cell: cells
    done with their laws' costs but without the solver's variables, at theta 1 and 2,
    and at every theta of the first system."""
    solved = finished_cells(partly_solved_sweep)[1:]
    unsolved = {name: values for name, values in solved[0][2].items()
                if name in ("cost", "cost_std", "cost_se", "rate", "regulation", "param")
                or name.startswith("curve_")}
    return dataset_of(partly_solved_sweep, solved + [(0, 0, unsolved)] + [
        (system, theta, unsolved) for system in range(len(solved) + 1) for theta in (1, 2)])


def three_state(points: int = 7, used: int = 5):
    """A three-state dataset whose one finished cell uses ``used`` of ``points`` per axis.

    h = min(theta, e'e), voi = e'e - theta, Eh = h + 1: enough to check what is drawn.
    """
    dataset = template(labels=["three"], thetas=[0.5, 1.0], policies=["voi", "quadratic"], n=3,
                       grid_points=points, curve_points=4)
    store = MemoryStore()
    store.create(dataset)
    theta = 0.5
    axis = np.linspace(-1.0, 1.0, used)
    e0, e1, e2 = np.meshgrid(axis, axis, axis, indexing="ij")
    quadratic = e0**2 + e1**2 + 2 * e2**2
    h = np.minimum(theta, quadratic)
    store.write_cell(0, 0, {
        "grid_e0": axis, "grid_e1": axis, "grid_e2": axis,
        "h": h, "Eh": h + 1.0, "voi": quadratic - theta, "J_opt": 0.3,
        "cost": [0.31, 0.32], "param": [np.nan, 0.4],
    })
    return store.open()


def four_state(M_diagonal=(1.0, 1.0, 1.0, 1.0), widths=(1.0, 1.0, 1.0, 1.0), used: int = 5):
    """A four-state dataset with the diagonal M given, whose one finished cell has the
    half-widths given and h = min(theta, e'De) with D = diag(1, 2, 3, 4), so that each
    value tells its position along every axis.
    """
    dataset = template(labels=["four"], thetas=[0.5], policies=["voi", "quadratic"], n=4,
                       grid_points=used, curve_points=4)
    store = MemoryStore()
    store.create(dataset)
    store.write_system(0, {"M": np.diag(M_diagonal)})
    theta = 0.5
    axes = [np.linspace(-width, width, used) for width in widths]
    quadratic = sum((axis + 1) * e**2 for axis, e in enumerate(np.meshgrid(*axes, indexing="ij")))
    h = np.minimum(theta, quadratic)
    store.write_cell(0, 0, {
        **{f"grid_e{axis}": values for axis, values in enumerate(axes)},
        "h": h, "Eh": h + 1.0, "voi": quadratic - theta, "J_opt": 0.3,
        "cost": [0.31, 0.32], "param": [np.nan, 0.4],
    })
    return store.open()


def png_of(drawn) -> bytes:
    """A figure rasterized the way ``render_png`` does it."""
    buffer = io.BytesIO()
    drawn.savefig(buffer, format="png", dpi=drawn.dpi)
    return buffer.getvalue()


def png_image(png: bytes) -> np.ndarray:
    assert png[:8] == PNG_SIGNATURE
    return matplotlib.image.imread(io.BytesIO(png), format="png")


def expected_pixels(drawn) -> tuple[int, int]:
    """The figure's size in whole pixels, as its canvas counts them: (rows, columns)."""
    width, height = drawn.canvas.get_width_height(physical=True)
    assert width >= 600 and height >= 400, "too small to read"
    return height, width


def all_text(drawn) -> str:
    texts = [drawn.get_suptitle(), *(text.get_text() for text in drawn.texts)]
    for axes in drawn.axes:
        texts += [axes.get_title(), axes.get_xlabel(), axes.get_ylabel()]
        texts += [text.get_text() for text in axes.texts]
    for legend in drawn.legends + [a.get_legend() for a in drawn.axes if a.get_legend()]:
        texts += [text.get_text() for text in legend.get_texts()]
    return "\n".join(texts)


def panels(drawn) -> list:
    """The figure's axes without its colour bars."""
    return [axes for axes in drawn.axes if axes.get_label() != "<colorbar>"]


def lines_by_label(axes) -> dict:
    return {line.get_label(): line for line in axes.get_lines()}


def mesh_of(axes) -> QuadMesh:
    (mesh,) = [c for c in axes.collections if isinstance(c, QuadMesh)]
    return mesh


def errorbars_by_label(axes) -> dict:
    return {c.get_label(): c for c in axes.containers if isinstance(c, ErrorbarContainer)}


def half_widths(container: ErrorbarContainer) -> np.ndarray:
    """The error bars' half-heights, NaN where a point has no bar."""
    _, _, (bars,) = container.lines
    return np.array([(segment[1, 1] - segment[0, 1]) / 2 if len(segment) else np.nan
                     for segment in bars.get_segments()])


def top_row(drawn) -> list:
    """The panels of a figure but the excess figure's lower row, which shows every law."""
    return [axes for axes in drawn.axes if axes.get_label() != EVERY_LAW]


def legend_laws(drawn) -> set[str]:
    """The laws the figure's legend names."""
    (legend,) = drawn.legends
    return {text.get_text() for text in legend.get_texts()} - {"J* (value iteration)"}


def laws_in_view(drawn) -> set[str]:
    """The laws with at least one point inside the limits of some panel."""
    seen = set()
    for axes in drawn.axes:
        (left, right), (low, high) = sorted(axes.get_xlim()), sorted(axes.get_ylim())
        for label, container in errorbars_by_label(axes).items():
            x, y = (np.asarray(values, dtype=float) for values in container.lines[0].get_data())
            if np.any((left <= x) & (x <= right) & (low <= y) & (y <= high)):
                seen.add(label)
    return seen


def boundary_of(axes) -> ContourSet | None:
    for collection in axes.collections:
        if isinstance(collection, ContourSet) and not collection.filled:
            if list(collection.levels) == [0.0]:
                return collection
    return None


# --- every kind ------------------------------------------------------------------

def test_kinds_are_the_papers_four_figures_excess_and_frontier_then_the_parametric_two_and_the_channel():
    assert SWEEP_KINDS == ("value", "thresholds", "costs", "tradeoff", "excess", "frontier")
    assert PARAMETER_KINDS == ("parameter", "heatmap")  # tests/test_parametric.py
    assert CHANNEL_KINDS == ("channel",)  # tests/test_channel_sweep.py
    assert KINDS == SWEEP_KINDS + PARAMETER_KINDS + CHANNEL_KINDS


@pytest.mark.parametrize("kind", SWEEP_KINDS)
def test_every_kind_renders_a_png_of_its_figure_size(paper, kind):
    image = png_image(render_png(paper, kind))
    assert image.shape[:2] == expected_pixels(figure(paper, kind))
    assert image[..., :3].std() > 0.05, "the image is blank"


@pytest.mark.parametrize("kind", SWEEP_KINDS)
def test_partial_dataset_renders(partial, kind):
    drawn = figure(partial, kind)
    assert NOTICE not in all_text(drawn)
    image = png_image(png_of(drawn))
    assert image.shape[:2] == expected_pixels(drawn) and image[..., :3].std() > 0.05


@pytest.mark.parametrize("kind", SWEEP_KINDS)
def test_empty_dataset_says_no_finished_cells_yet(empty, kind):
    drawn = figure(empty, kind)
    assert NOTICE in all_text(drawn)
    assert "0 of 3 cells done" in all_text(drawn)
    assert png_image(render_png(empty, kind)).shape[:2] == expected_pixels(drawn)


@pytest.mark.parametrize("kind", SWEEP_KINDS + PARAMETER_KINDS)
@pytest.mark.parametrize("cells", ["unsolved", "partly_solved"])
def test_cells_without_a_solution_still_draw(request, cells, kind):
    drawn = figure(request.getfixturevalue(cells), kind)
    assert png_image(png_of(drawn)).shape[:2] == expected_pixels(drawn)


def test_value_of_no_solved_cell_says_so(unsolved, done_unsolved):
    assert NOTICE in all_text(figure(unsolved, "value", theta=0.5))
    text = all_text(figure(done_unsolved, "value"))
    assert "value iteration solved no finished cell of system 'pole[a=1.1,w=0.005]'" in text


def test_value_draws_the_solved_cell_nearest_a_failed_one(partly_solved, done_unsolved):
    for dataset in (partly_solved, done_unsolved):
        title = figure(dataset, "value", system=1, theta=2.0).get_suptitle()
        assert "θ = 0.5 " in title and "cell nearest to θ = 2" in title
        # the middle theta, drawn by default, failed
        assert "θ = 0.5 " in figure(dataset, "value", system=1).get_suptitle()


def test_save_plot_writes_the_png_and_returns_its_path(paper, tmp_path):
    path = save_plot(paper, "costs", tmp_path / "paper-costs.png")
    assert path == tmp_path / "paper-costs.png"
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    assert [p.name for p in tmp_path.iterdir()] == ["paper-costs.png"]  # no temporary left


def test_save_plot_passes_the_selection_on(scalar, tmp_path):
    path = save_plot(scalar, "value", tmp_path / "value.png", system="scalar", theta=1.0)
    assert path.read_bytes() == render_png(scalar, "value", system="scalar", theta=1.0)
    assert path.read_bytes() != render_png(scalar, "value")  # the default: theta = 0.2


def test_a_lazy_zarr_dataset_draws_the_same_figure(paper_sweep, paper, tmp_path):
    store = ZarrStore(tmp_path / "sweep.zarr")
    store.create(template_for(paper_sweep.spec, paper_sweep.settings))
    for system in paper_sweep.systems:
        store.write_system(system.index, system.values)
    store.write_cells(all_cells(paper_sweep)[:2])
    lazy = store.open(chunks={})  # dask arrays, as a server reading a running sweep holds
    assert lazy["h"].chunks is not None
    eager = dataset_of(paper_sweep, all_cells(paper_sweep)[:2])
    for theta in (0.1, 5.0):
        shown, expected = (
            [np.asarray(mesh_of(axes).get_array()) for axes in panels(figure(data, "value", theta=theta))]
            for data in (lazy, eager))
        np.testing.assert_array_equal(shown, expected)
    lines = lines_by_label(figure(lazy, "costs").axes[0])
    np.testing.assert_allclose(lines["J* (value iteration)"].get_ydata(), paper["J_opt"].values[0, :2])


# --- value -----------------------------------------------------------------------

def test_value_defaults_to_the_first_system_at_the_middle_theta(paper):
    assert "system 'paper', θ = 2.55 " in figure(paper, "value").get_suptitle()


def test_value_takes_the_finished_theta_nearest_the_request(paper, partial):
    assert "θ = 0.1 " in figure(paper, "value", theta=0.7).get_suptitle()
    assert "θ = 5 " in figure(paper, "value", theta=4.2).get_suptitle()
    # of a running sweep, only a finished cell can be drawn, and the title says so
    title = figure(partial, "value", theta=0.1).get_suptitle()
    assert "θ = 5 " in title and "nearest to θ = 0.1" in title and "1 of 3 cells done" in title


def test_value_draws_h_and_Eh_on_the_cells_own_grid(paper):
    drawn = figure(paper, "value", theta=2.55)
    h_axes, Eh_axes = panels(drawn)
    cell = paper.isel(system=0, theta=1)
    for axes, name in ((h_axes, "h"), (Eh_axes, "Eh")):
        shown = np.asarray(mesh_of(axes).get_array()).reshape(cell[name].shape[::-1])
        np.testing.assert_allclose(shown, cell[name].values.T)
        e0, e1 = cell["grid_e0"].values, cell["grid_e1"].values
        half_step = (e0[1] - e0[0]) / 2
        np.testing.assert_allclose(axes.get_xlim(), (e0[0] - half_step, e0[-1] + half_step))
        assert axes.get_ylim()[1] == pytest.approx(e1[-1] + (e1[1] - e1[0]) / 2)


def test_value_draws_the_send_boundary(paper):
    drawn = figure(paper, "value")
    for axes in panels(drawn):
        boundary = boundary_of(axes)
        assert boundary is not None and len(boundary.allsegs[0]) > 0
    assert "send boundary VoI = 0" in all_text(drawn)


def test_value_drops_the_grid_padding():
    dataset = three_state(points=7, used=5)
    assert np.isnan(dataset["grid_e0"].values[0, 0, 5:]).all()  # the store padded it
    drawn = figure(dataset, "value")
    shown = np.asarray(mesh_of(drawn.axes[0]).get_array())
    assert shown.size == 5 * 5 and np.isfinite(shown).all()
    assert np.all(np.isfinite(drawn.axes[0].get_xlim()))


def test_value_of_three_states_is_the_slice_through_e2_zero():
    dataset = three_state()
    drawn = figure(dataset, "value")
    assert "slice through $e_2$ = 0" in drawn.get_suptitle()
    cell = dataset.isel(system=0, theta=0)
    expected = cell["h"].values[:5, :5, 2]  # the middle of the five used points: e_2 = 0
    shown = np.asarray(mesh_of(drawn.axes[0]).get_array()).reshape(5, 5)
    np.testing.assert_allclose(shown, expected.T)


@pytest.mark.parametrize("M_diagonal, widths, shown", [
    ((1.0, 3.0, 0.5, 2.0), (1.0, 1.0, 1.0, 1.0), (1, 3)),
    ((4.0, 3.0, 2.0, 1.0), (1.0, 1.0, 1.0, 1.0), (0, 1)),
    # the box counts: a narrow axis carries little of e'Me however large its M_ii
    ((9.0, 1.0, 1.0, 1.0), (0.2, 1.0, 2.0, 1.5), (2, 3)),
])
def test_value_of_four_states_is_the_slice_through_the_axes_of_most_eMe(M_diagonal, widths, shown):
    dataset = four_state(M_diagonal, widths)
    drawn = figure(dataset, "value")
    first, second = shown
    others = [axis for axis in range(4) if axis not in shown]
    assert (f"slice through $e_{first}$, $e_{second}$; "
            f"$e_{others[0]}$ = $e_{others[1]}$ = 0") in drawn.get_suptitle()
    for axes in panels(drawn):
        assert axes.get_xlabel().startswith(f"$e_{first}$")
        assert axes.get_ylabel().startswith(f"$e_{second}$")
    h = dataset["h"].isel(system=0, theta=0).values
    where = [slice(None) if axis in shown else 2 for axis in range(4)]  # the middles: e = 0
    shown_values = np.asarray(mesh_of(drawn.axes[0]).get_array()).reshape(5, 5)
    np.testing.assert_allclose(shown_values, h[tuple(where)].T)
    # the image spans the shown axes' own boxes (nearest shading: half a step beyond)
    np.testing.assert_allclose(drawn.axes[0].get_xlim(), np.multiply((-1.25, 1.25), widths[first]))
    np.testing.assert_allclose(drawn.axes[0].get_ylim(), np.multiply((-1.25, 1.25), widths[second]))


def test_value_of_a_scalar_system_draws_curves(scalar):
    drawn = figure(scalar, "value", theta=1.0)
    (axes,) = drawn.axes
    assert not [c for c in axes.collections if isinstance(c, QuadMesh)]
    lines = lines_by_label(axes)
    cell = scalar.sel(system="scalar", theta=1.0)
    np.testing.assert_allclose(lines["h(e)"].get_xdata(), cell["grid_e0"].values)
    np.testing.assert_allclose(lines["h(e)"].get_ydata(), cell["h"].values)
    np.testing.assert_allclose(lines["E h(Ae + ξ)"].get_ydata(), cell["Eh"].values)
    # the boundary: a vertical line where VoI changes sign, on each side of e = 0
    crossings = sorted(line.get_xdata()[0] for line in axes.get_lines()
                       if len(line.get_xdata()) == 2 and line.get_xdata()[0] == line.get_xdata()[1])
    assert len(crossings) == 2 and crossings[0] < 0 < crossings[1]
    voi = np.interp(crossings, cell["grid_e0"].values, cell["voi"].values)
    np.testing.assert_allclose(voi, 0, atol=1e-9)


@pytest.mark.parametrize("kind", SWEEP_KINDS)
def test_scalar_system_renders(scalar, kind):
    png_image(render_png(scalar, kind))


# --- thresholds, costs, tradeoff -------------------------------------------------

def test_thresholds_plot_the_best_parameter_of_each_threshold_family(paper):
    drawn = figure(paper, "thresholds")
    assert len(drawn.axes) == 3
    policies = list(paper["policy"].values)
    for axes, family in zip(drawn.axes, ("quadratic", "norm_Ae", "norm_e")):
        (line,) = [line for label, line in lines_by_label(axes).items() if label.startswith("best η")]
        np.testing.assert_allclose(line.get_xdata(), paper["theta"].values)
        best = paper["param"].values[0, :, policies.index(family)]
        np.testing.assert_allclose(line.get_ydata(), best)
        assert family in axes.get_ylabel()


def test_a_thresholds_title_wider_than_its_one_panel_wraps_inside_the_figure(partial):
    """One threshold family draws one narrow panel; a running sweep's heading is wider."""
    drawn = figure(partial.sel(policy=["voi", "quadratic"]), "thresholds")
    (title,) = [text for text in drawn.texts if text.get_text() == drawn.get_suptitle()]
    drawn.canvas.draw()
    renderer = drawn.canvas.get_renderer()
    one_line, _, _ = renderer.get_text_width_height_descent(title.get_text(), title.get_fontproperties(), False)
    assert one_line > drawn.bbox.width  # on one line it would be clipped at both edges
    box, page = title.get_window_extent(renderer), drawn.bbox
    assert page.x0 <= box.x0 and box.x1 <= page.x1 and box.y1 <= page.y1
    assert box.height > 1.5 * title.get_fontsize() * drawn.dpi / 72  # two lines or more
    # the layout makes room for it: the panel's own title is below it
    assert drawn.axes[0].title.get_window_extent(renderer).y1 <= box.y0
    assert "1 of 3 cells done" in drawn.get_suptitle()


def test_costs_draw_every_policy_and_J_opt(paper):
    drawn = figure(paper, "costs")
    axes = drawn.axes[0]
    lines = lines_by_label(axes)
    np.testing.assert_allclose(lines.pop("J* (value iteration)").get_ydata(), paper["J_opt"].values[0])
    policy_lines = [line for label, line in lines.items() if not label.startswith("_")]
    assert len(policy_lines) == paper.sizes["policy"]
    for p, line in enumerate(policy_lines):  # in the order of the policy coordinate
        np.testing.assert_allclose(line.get_ydata(), paper["cost"].values[0, :, p])
    assert "VoI law" in policy_lines[list(paper["policy"].values).index("voi")].get_label()


def test_costs_shade_one_std_either_side(paper):
    axes = figure(paper, "costs").axes[0]
    bands = [c for c in axes.collections if c.get_paths()]
    assert len(bands) == paper.sizes["policy"]
    cost, std = paper["cost"].values[0], paper["cost_std"].values[0]
    for p, band in enumerate(bands):
        heights = band.get_paths()[0].vertices[:, 1]
        assert heights.min() == pytest.approx((cost[:, p] - std[:, p]).min())
        assert heights.max() == pytest.approx((cost[:, p] + std[:, p]).max())
    assert "±1 std of one run's average" in all_text(axes.figure)


def test_costs_of_a_running_sweep_show_only_finished_cells(partial):
    drawn = figure(partial, "costs")
    lines = lines_by_label(drawn.axes[0])
    np.testing.assert_allclose(lines["J* (value iteration)"].get_xdata(), [5.0])
    assert "1 of 3 cells done" in drawn.get_suptitle()
    assert drawn.axes[0].get_xlim()[0] < 0.1  # the axis spans the whole sweep


def test_thresholds_draw_one_line_style_per_system(paper_sweep):
    drawn = figure(copies(paper_sweep, 2), "thresholds")
    for axes in drawn.axes:
        lines = lines_by_label(axes)
        first, second = lines["copy 0"], lines["copy 1"]
        np.testing.assert_allclose(first.get_ydata(), second.get_ydata())
        assert first.get_linestyle() != second.get_linestyle()
    only = figure(copies(paper_sweep, 2), "thresholds", system="copy 1")
    assert "copy 0" not in lines_by_label(only.axes[0])


@pytest.mark.parametrize("kind", ["costs", "tradeoff", "excess"])
def test_many_systems_draw_a_panel_each_up_to_a_cap(paper_sweep, kind):
    two = figure(copies(paper_sweep, 2), kind)
    assert [axes.get_title() for axes in top_row(two)] == ["system 'copy 0'", "system 'copy 1'"]
    five = figure(copies(paper_sweep, 5), kind)
    assert len(top_row(five)) == 4 and "first 4 of 5 systems" in five.get_suptitle()
    assert [axes.get_title() for axes in top_row(figure(copies(paper_sweep, 5), kind, system=4))] \
        == ["system 'copy 4'"]


def test_tradeoff_says_regulation_is_the_stage_cost_split(paper):
    axes = figure(paper, "tradeoff").axes[0]
    assert "(1 − δ) e'Me" in axes.get_ylabel() and "stage-cost split" in axes.get_ylabel()
    assert "rate" in axes.get_xlabel()


def test_tradeoff_draws_the_search_curves_and_best_points(paper):
    axes = figure(paper, "tradeoff").axes[0]
    policies = list(paper["policy"].values)
    quadratic = policies.index("quadratic")
    curve_rates = paper["curve_rate"].values[0, 0, quadratic]
    drawn = [np.asarray(line.get_xdata(), dtype=float) for line in axes.get_lines()]
    assert any(x.size == curve_rates.size and np.allclose(np.sort(x), np.sort(curve_rates))
               for x in drawn)
    best = paper["rate"].values[0, :, quadratic]
    assert any(x.size == best.size and np.allclose(x, best) for x in drawn)


# --- frontier --------------------------------------------------------------------

def test_frontier_draws_the_optimal_law_as_a_line_and_each_law_as_points_with_error_bars(paper):
    axes = figure(paper, "frontier").axes[0]
    rate, regulation = paper["rate_opt"].values[0], paper["regulation_opt"].values[0]
    order = np.argsort(rate)
    lines = [(np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)) for line in axes.get_lines()]
    assert any(x.size == rate.size and np.allclose(x, rate[order]) and np.allclose(y, regulation[order])
               for x, y in lines)
    policies = list(paper["policy"].values)
    bars = [c for c in axes.containers if isinstance(c, ErrorbarContainer)]
    assert len(bars) == len(policies)
    for p, container in enumerate(bars):
        x, y = (np.asarray(v, float) for v in container.lines[0].get_data())
        np.testing.assert_allclose(x, paper["rate"].values[0, :, p])
        np.testing.assert_allclose(y, paper["regulation"].values[0, :, p])
        assert container.has_yerr


@pytest.mark.parametrize("spread, scale", [(1.5, "linear"), (40.0, "log")])
def test_frontier_axes_are_logarithmic_where_the_values_span_more_than_a_decade(paper, spread, scale):
    changed = paper.copy(deep=True)
    T = changed.sizes["theta"]
    rates = np.geomspace(0.1 / spread, 0.1, T)
    changed["rate_opt"] = (("system", "theta"), np.tile(rates, (changed.sizes["system"], 1)))
    changed["rate"] = changed["rate"] * 0 + xr.DataArray(rates, dims="theta")
    changed["regulation"] = changed["regulation"] * 0 + xr.DataArray(1 / rates, dims="theta")
    changed["regulation_opt"] = (("system", "theta"), np.tile(1 / rates, (changed.sizes["system"], 1)))
    axes = figure(changed, "frontier").axes[0]
    assert axes.get_xscale() == scale and axes.get_yscale() == scale


# --- excess ----------------------------------------------------------------------

def relative_excess(dataset) -> tuple[xr.DataArray, xr.DataArray]:
    """(cost - J*) / J* and cost_se / J* in percent, by xarray's alignment of names."""
    J = dataset["J_opt"]
    excess = 100 * (dataset["cost"] - J) / J
    half = 100 * dataset["cost_se"] / J
    return (values.transpose("system", "theta", "policy") for values in (excess, half))


def with_excess(dataset, percent: dict, se_percent: float):
    """``dataset`` with each policy's cost set ``percent[policy]`` above J*."""
    changed = dataset.copy(deep=True)
    above = xr.DataArray([percent[str(p)] for p in dataset["policy"].values], dims="policy")
    J = dataset["J_opt"]
    changed["cost"] = (J * (1 + above / 100)).transpose(*dataset["cost"].dims)
    changed["cost_se"] = (J * se_percent / 100 * xr.ones_like(above)).transpose(
        *dataset["cost_se"].dims)
    return changed


@pytest.mark.parametrize("states", [1, 2, 3])
def test_excess_renders_for_one_two_and_three_states(request, states):
    dataset = {1: lambda: request.getfixturevalue("scalar"),
               2: lambda: request.getfixturevalue("paper"),
               3: three_state}[states]()
    assert dataset["h"].ndim - 2 == states
    drawn = figure(dataset, "excess")
    assert NOTICE not in all_text(drawn)
    image = png_image(png_of(drawn))
    assert image.shape[:2] == expected_pixels(drawn) and image[..., :3].std() > 0.05


@pytest.mark.parametrize("count", [1, 2, 3])
def test_excess_draws_a_panel_per_system(paper_sweep, count):
    drawn = figure(copies(paper_sweep, count), "excess")
    assert [axes.get_title() for axes in top_row(drawn)] == [f"system 'copy {i}'" for i in range(count)]
    png_image(png_of(drawn))


def test_excess_plots_each_policys_cost_relative_to_J_opt(paper):
    axes = figure(paper, "excess").axes[0]
    bars = list(errorbars_by_label(axes).values())
    assert len(bars) == paper.sizes["policy"]  # in the order of the policy coordinate
    excess, half = relative_excess(paper)
    for p, container in enumerate(bars):
        line = container.lines[0]
        np.testing.assert_allclose(line.get_xdata(), paper["theta"].values)
        np.testing.assert_allclose(line.get_ydata(), excess.values[0, :, p])
        np.testing.assert_allclose(half_widths(container), half.values[0, :, p], atol=1e-9)
    assert "VoI law" in bars[list(paper["policy"].values).index("voi")].get_label()
    assert "%" in axes.yaxis.get_major_formatter()(1.5)


def test_excess_draws_J_opt_as_the_line_at_zero(paper):
    drawn = figure(paper, "excess")
    reference = lines_by_label(drawn.axes[0])["J* (value iteration)"]
    np.testing.assert_array_equal(reference.get_ydata(), [0, 0])
    assert "J* (value iteration)" in all_text(drawn)


def test_excess_zooms_on_the_best_laws_and_shows_every_law_in_a_second_row(paper):
    drawn = figure(paper, "excess")
    zoom, every = drawn.axes
    assert every.get_label() == EVERY_LAW and every.get_yscale() == "symlog"
    low, high = zoom.get_ylim()
    excess, half = (values.sel(system="paper") for values in relative_excess(paper))
    for policy in ("voi", "quadratic"):
        points, bars = excess.sel(policy=policy).values, half.sel(policy=policy).values
        assert low <= (points - bars).min() and (points + bars).max() <= high
    assert low < 0 < high
    periodic = excess.sel(policy="periodic").values
    assert periodic.min() > high  # beyond the zoom, in the row below
    bottom, top = every.get_ylim()
    assert bottom <= (excess - half).min() and (excess + half).max() <= top
    # the zoom's range is shaded in the row below, and stays linear there
    (band,) = [patch for patch in every.patches if patch.get_alpha()]
    np.testing.assert_allclose([band.get_y(), band.get_y() + band.get_height()], [low, high])
    assert every.yaxis.get_transform().linthresh == pytest.approx(max(-low, high))


@pytest.mark.parametrize("case", ["paper", "far apart", "two systems"])
def test_every_law_the_excess_legend_names_is_in_view(request, paper_sweep, case):
    dataset = {
        "paper": lambda: request.getfixturevalue("paper"),
        "far apart": lambda: with_excess(request.getfixturevalue("paper"), {
            "voi": 0.1, "quadratic": 0.2, "norm_Ae": 0.4, "greedy": 20.0, "norm_e": 8.0,
            "periodic": 50.0}, se_percent=0.05),
        "two systems": lambda: copies(paper_sweep, 2),
    }[case]()
    drawn = figure(dataset, "excess")
    assert len(legend_laws(drawn)) == dataset.sizes["policy"]
    assert laws_in_view(drawn) == legend_laws(drawn)
    image = png_image(png_of(drawn))
    assert image.shape[:2] == expected_pixels(drawn) and image[..., :3].std() > 0.05


def test_excess_keeps_tenths_of_a_percent_between_good_laws_readable(paper):
    percent = {"voi": 0.1, "quadratic": 0.2, "norm_Ae": 0.4,
               "greedy": 20.0, "norm_e": 8.0, "periodic": 50.0}
    zoom, every = figure(with_excess(paper, percent, se_percent=0.05), "excess").axes
    low, high = zoom.get_ylim()
    assert low < 0 and 0.45 < high and high - low < 1.0
    assert (percent["quadratic"] - percent["voi"]) / (high - low) > 0.1  # a tenth of the height
    bottom, top = every.get_ylim()
    assert bottom < 0 and top > percent["periodic"]


def test_excess_with_every_law_in_the_zoom_is_one_row(paper):
    drawn = figure(with_excess(paper, dict.fromkeys(map(str, paper["policy"].values), 0.2),
                               se_percent=0.05), "excess")
    assert len(drawn.axes) == 1 and drawn.axes[0].get_yscale() == "linear"
    assert laws_in_view(drawn) == legend_laws(drawn)


def test_excess_of_a_running_sweep_shows_only_finished_cells(partial):
    drawn = figure(partial, "excess")
    for container in errorbars_by_label(drawn.axes[0]).values():
        np.testing.assert_allclose(container.lines[0].get_xdata(), [5.0])
    assert "1 of 3 cells done" in drawn.get_suptitle()
    assert drawn.axes[0].get_xlim()[0] < 0.1  # the axis spans the whole sweep
    image = png_image(png_of(drawn))
    assert image.shape[:2] == expected_pixels(drawn) and image[..., :3].std() > 0.05


# --- refusals --------------------------------------------------------------------

def test_unknown_kind_is_refused_naming_kind_and_the_kinds(paper):
    allowed = r"^kind: .*value, thresholds, costs, tradeoff, excess, frontier, parameter, heatmap.*'contour'"
    with pytest.raises(ValueError, match=allowed) as error:
        figure(paper, "contour")
    assert isinstance(error.value, SelectionError) and error.value.field == "kind"
    with pytest.raises(ValueError, match="^kind: "):
        render_png(paper, "heatmap")


@pytest.mark.parametrize("system", ["nope", 3, -1])
def test_unknown_system_is_refused_naming_system(paper, system):
    with pytest.raises(ValueError, match=r"^system: ") as error:
        figure(paper, "value", system=system)
    assert error.value.field == "system"


@pytest.mark.parametrize("system", ["nope", 3, -1])
@pytest.mark.parametrize("kind", SWEEP_KINDS)
def test_unknown_system_is_refused_alike_by_every_kind(paper, kind, system):
    with pytest.raises(SelectionError) as costs:
        figure(paper, "costs", system=system)
    with pytest.raises(SelectionError) as error:
        figure(paper, kind, system=system)
    assert error.value.field == "system" and str(error.value) == str(costs.value)


def test_unknown_system_message_lists_the_known_ones(paper):
    with pytest.raises(ValueError, match=r"'nope' is not a system of this sweep \(known: 'paper'\)"):
        render_png(paper, "costs", system="nope")


@pytest.mark.parametrize("theta", ["high", float("nan"), True])
def test_bad_theta_is_refused_naming_theta(paper, theta):
    with pytest.raises(ValueError, match=r"^theta: "):
        figure(paper, "value", theta=theta)


# --- a web server's needs ----------------------------------------------------------

def test_concurrent_renders_match_a_serial_one(paper):
    expected = render_png(paper, "costs")
    results = [None] * 2

    def render(slot):
        results[slot] = render_png(paper, "costs")

    threads = [threading.Thread(target=render, args=(slot,)) for slot in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert results == [expected] * 2


def test_rendering_never_imports_pyplot(paper, monkeypatch):
    # pyplot's global state is what a threaded server must avoid; None in sys.modules
    # makes any import of it fail, even if another test imported it before
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    for kind in SWEEP_KINDS:
        drawn = figure(paper, kind)
        assert type(drawn.canvas).__name__ == "FigureCanvasAgg"
    png_image(render_png(paper, "thresholds"))


# --- kept figures --------------------------------------------------------------------

def test_selections_with_one_name_draw_one_figure(paper):
    selections = [{}, {"theta": 2.55}, {"system": "paper", "theta": 2.55}, {"theta": 2.5},
                  {"theta": 2.0}, {"theta": 0.1}, {"system": 0, "theta": 0.1000001}]
    drawn = {}
    for selection in selections:
        drawn.setdefault(figure_name(paper, "value", **selection), set()).add(
            render_png(paper, "value", **selection))
    # the middle cell asked for three ways; theta 2.5 and 2 draw it with a note each
    assert len(drawn) == 4 and all(len(pngs) == 1 for pngs in drawn.values()), drawn.keys()
    assert figure_name(paper, "costs") != figure_name(paper, "costs", system="paper")
    assert figure_name(paper, "heatmap", policy="voi") is None
    with pytest.raises(SelectionError, match="^system: "):
        figure_name(paper, "value", system="nope")
