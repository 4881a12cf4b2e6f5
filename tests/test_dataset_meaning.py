"""A stored sweep's numbers mean what docs/dataset.md's table says, checked from outside.

A tiny sweep runs through the units of work a Dask worker runs (``system_task``,
``cells_task``) into a real Zarr store, as ``tests/test_sweep.py`` shows the cluster
does bit for bit. Then:

* ``base`` is recomputed from the stored plant with scipy's Riccati solvers, and
  ``Psi_opt`` must be that base plus ``J_opt``;
* ``cl_psi`` must be base + the law's cost within their standard errors (docs/model.md section 6);
* ``cl_psi_se`` must behave as a standard error: four times the trials, half the size.
"""
import math

import numpy as np
import pytest
import scipy.linalg

from service.coordinator import template_for
from storage import ZarrStore
from service.sweepfile import load_spec
from workers.tasks import cells_task, system_task

from systems import paper_plant

FEW, MANY = 40, 160
"""Closed-loop trials of the two sweeps: MANY = 4 FEW, so the standard error halves.

The first FEW trials of both share their random streams, so log(se ratio) scatters by
sqrt(1/78 - 1/318) = 10% per cell; the two systems' cells are independent of each other."""


def document(closed_loop_trials: int) -> dict:
    plant = paper_plant()
    paper = {name: np.asarray(getattr(plant, name)).tolist() for name in ("A", "B", "C", "W", "V", "Q", "R")}
    heavier = {**paper, "Q": [[2.0, 0.0], [0.0, 2.0]]}  # another base, a grid as cheap
    return {
        "name": "meaning",
        "systems": [{"label": "paper", **paper}, {"label": "heavier", **heavier}],
        "theta": [1.0],
        # A fixed grid (one solve, no box rounds): these checks need no 1e-4 J*.
        "value_iteration": {"points_per_dim": 41, "half_width": 0.55},
        "monte_carlo": {"policies": ["voi", "greedy", "quadratic"], "trials": 100, "horizon": 400,
                        "parameters": 8, "seed": 3},
        "closed_loop": {"trials": closed_loop_trials, "horizon": 200},
    }


def stored_sweep(path, closed_loop_trials: int):
    spec = load_spec(document(closed_loop_trials))
    settings = spec.settings()
    store = ZarrStore(path)
    store.create(template_for(spec, settings))
    for index, plant in enumerate(spec.plants()):
        system = system_task(settings, index, plant)
        store.write_system(index, system.values)
        outcomes = cells_task(settings, system, range(len(spec.thetas)))
        assert [outcome.error for outcome in outcomes] == [None] * len(outcomes)
        store.write_cells([(o.system, o.theta, o.values) for o in outcomes])
    return store.open().load()


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    folder = tmp_path_factory.mktemp("meaning")
    return {trials: stored_sweep(folder / f"{trials}.zarr", trials) for trials in (FEW, MANY)}


def base_from_the_matrices(A, B, C, W, V, Q, R) -> float:
    """tr(SW) + tr(M P_post) + tr(Sigma W), each matrix from its definition (docs/model.md section 2)."""
    S = scipy.linalg.solve_discrete_are(A, B, Q, R)
    G = R + B.T @ S @ B
    L = np.linalg.solve(G, B.T @ S @ A)
    Sigma = L.T @ G @ L
    M = A.T @ Sigma @ A
    P_prior = scipy.linalg.solve_discrete_are(A.T, C.T, W, V)
    K = P_prior @ C.T @ np.linalg.inv(C @ P_prior @ C.T + V)
    P_post = (np.eye(len(A)) - K @ C) @ P_prior
    return float(np.trace(S @ W) + np.trace(M @ P_post) + np.trace(Sigma @ W))


def plant_of(dataset, system: str) -> dict:
    """The stored plant matrices of ``system``, cut to their sizes (n = 2, m = p = 2 here)."""
    cell = dataset.sel(system=system)
    sizes = {"A": (2, 2), "B": (2, 1), "C": (2, 2), "W": (2, 2), "V": (2, 2), "Q": (2, 2), "R": (1, 1)}
    return {name: cell[name].values[: rows, : cols] for name, (rows, cols) in sizes.items()}


def test_base_is_recomputed_from_the_stored_matrices_and_psi_opt_is_base_plus_J_opt(sweeps):
    dataset = sweeps[FEW]
    for system in dataset.system.values:
        base = base_from_the_matrices(**plant_of(dataset, system))
        cell = dataset.sel(system=system)
        assert float(cell.base) == pytest.approx(base, rel=1e-9)
        assert base > 0.1 * float(cell.J_opt.max())  # large enough that leaving it out shows
        np.testing.assert_allclose(cell.Psi_opt.values, base + cell.J_opt.values, rtol=1e-9)


def test_closed_loop_psi_is_base_plus_each_laws_cost_within_standard_errors(sweeps):
    """Measured: |z| at most 1.5 over the 6 cells and laws."""
    dataset = sweeps[MANY]
    difference = dataset.cl_psi - (dataset.base + dataset.cost)
    se = np.hypot(dataset.cl_psi_se, dataset.cost_se)
    assert np.isfinite(difference.values).all()
    assert (np.abs(difference) <= 4 * se).all(), (difference / se).values
    # The VoI law's own closed loop against Psi_opt, whose J_opt carries no sampling error.
    voi = dataset.sel(policy="voi")
    assert (np.abs(voi.cl_psi - voi.Psi_opt) <= 4 * voi.cl_psi_se).all()


def test_closed_loop_psi_se_halves_with_four_times_the_trials(sweeps):
    """A standard error shrinks like 1/sqrt(trials); a standard deviation would not move.

    Measured: the geometric mean over the 6 cells and laws of se(40 trials) / se(160
    trials) is 2.04; 2 +- 3 times its scatter (7%) is 1.58 to 2.42.
    """
    ratio = (sweeps[FEW].cl_psi_se / sweeps[MANY].cl_psi_se).values
    assert np.isfinite(ratio).all() and ratio.size == 6
    geometric_mean = math.exp(np.mean(np.log(ratio)))
    assert 1.5 <= geometric_mean <= 2.6, ratio
