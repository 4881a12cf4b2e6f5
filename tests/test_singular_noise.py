"""Singular Xi (docs/model.md section 4): solved on the reachable subspace, smoothed along the
noise only, and checked against refinement, a dense reference and a simulation."""
import math

import numpy as np
import pytest

from workers.model import derive
from workers.problem import Problem
from workers.value_iteration import solve

from references import dense_scalar_reference, refined_J, simulated_cost
from systems import one_output_plant, rotated, rotation, unobserved_stable_mode_plant


@pytest.fixture(scope="module")
def one_output():
    model = derive(one_output_plant())
    return model, {theta: solve(Problem(model, theta)) for theta in (0.2, 1.0)}


@pytest.fixture(scope="module")
def reducible():
    model = derive(unobserved_stable_mode_plant())
    return model, solve(Problem(model, 1.0))


def test_reducible_case_is_solved_on_its_one_dimensional_reachable_subspace(reducible):
    model, solution = reducible
    assert np.linalg.matrix_rank(model.Xi, tol=1e-12) == 1
    assert (solution.xi_rank, solution.reachable_dim) == (1, 1)
    assert solution.coordinates.shape == (2, 1)
    direction = solution.coordinates[:, 0] / np.linalg.norm(solution.coordinates[:, 0])
    assert abs(direction[0]) == pytest.approx(1.0, abs=1e-12)  # R is the x_0 axis
    assert solution.converged


def test_reducible_J_matches_the_dense_scalar_problem_on_the_subspace(reducible):
    """On R = span{x_0} the problem is scalar: a = A_00, weight M_00, xi_0 ~ N(0, Xi_00)."""
    model, solution = reducible
    J, _ = dense_scalar_reference(model.plant.A[0, 0], model.M[0, 0], math.sqrt(model.Xi[0, 0]), 1.0,
                                  cells=2001)
    assert solution.J == pytest.approx(J, rel=1e-4)


def test_reducible_J_agrees_with_a_simulation_of_its_law_in_two_dimensions(reducible):
    model, solution = reducible
    mean, se = simulated_cost(model, 1.0, solution.policy, trials=300, horizon=1000, seed=21)
    assert abs(mean - solution.J) < 3 * se
    assert se < 0.01 * solution.J


def test_reducible_case_turned_off_the_axes_has_the_same_J_law_and_eta(reducible):
    """Turned by 0.6 rad, R is no longer a coordinate axis. Restricting e'Me to R by
    slicing its matrix instead of projecting it on R's basis changes nothing on the plant
    above, but here moves J* from 0.31143 to 0.27864 (measured: the turned J* is the
    unturned one to 1.3e-14)."""
    model, solution = reducible
    angle = 0.6
    turned = solve(Problem(derive(rotated(unobserved_stable_mode_plant(), angle)), 1.0))
    direction = turned.coordinates[:, 0] / np.linalg.norm(turned.coordinates[:, 0])
    assert turned.reachable_dim == 1
    assert abs(direction @ [np.cos(angle), np.sin(angle)]) == pytest.approx(1.0, abs=1e-12)  # R turned
    assert turned.J == pytest.approx(solution.J, rel=1e-9)
    assert (turned.eta_low, turned.eta_high) == pytest.approx((solution.eta_low, solution.eta_high), rel=1e-9)
    # Points on R and off it (read at their projection on R), turned with the plant.
    e = np.random.default_rng(4).normal(scale=0.5 * solution.half_width[0], size=(200, 2))
    voi = solution.value_of_information(e)
    assert np.isfinite(voi).sum() > 150 and (voi >= 0).any() and (voi < 0).any()  # measured 190 of 200
    np.testing.assert_allclose(turned.value_of_information(e @ rotation(2, angle).T), voi, rtol=0, atol=1e-9)


def test_one_output_case_smooths_one_axis_of_a_two_dimensional_grid(one_output):
    model, solutions = one_output
    solution = solutions[1.0]
    assert (solution.xi_rank, solution.reachable_dim) == (1, 2)
    # The first axis of z is the noise: e = coordinates @ z, and xi = coordinates @ (g, 0).
    noise = solution.coordinates[:, :1]
    assert np.allclose(noise @ noise.T, model.Xi, atol=1e-12 * np.abs(model.Xi).max())
    assert np.all(np.isfinite(solution.h))
    assert solution.edge_mass * 1.0 <= 1e-6 * solution.J


@pytest.mark.parametrize("theta", [0.2, 1.0])
@pytest.mark.parametrize("change", ["noise axis finer", "unsmoothed axis finer", "box larger"])
def test_one_output_J_moves_less_than_1e4_under_refinement(one_output, theta, change):
    model, solutions = one_output
    solution = solutions[theta]
    spacing, box = {"noise axis finer": ((0.5, 1.0), 1.0), "unsmoothed axis finer": ((1.0, 0.5), 1.0),
                    "box larger": ((1.0,), 1.5)}[change]
    reference = refined_J(model, theta, solution, spacing=spacing, box=box)
    assert solution.J == pytest.approx(reference, rel=1e-4)


@pytest.mark.parametrize("theta", [0.2, 1.0])
def test_one_output_J_agrees_with_a_simulation_of_its_law(one_output, theta):
    model, solutions = one_output
    solution = solutions[theta]
    mean, se = simulated_cost(model, theta, solution.policy, trials=300, horizon=1000, seed=22)
    assert abs(mean - solution.J) < 3 * se
    assert se < 0.01 * solution.J
