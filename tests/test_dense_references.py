"""J*, its bracket, h and the law against dense references that share no code with the solver.

The references (``independent.dense_reference``) are cell-based MDPs written from
docs/model.md section 3, with exact Gaussian cell masses and h constant on cells: a
different discretization from the solver's (trapezoid convolution, cubic spline). Their
error falls as the cell width squared (measured: halving the width cuts it by 3.99-4.3),
so Richardson's extrapolation of two widths is the reference J. Plants with a diagonal A
and a diagonal Xi make the 2-D transition a product of two 1-D ones, so a grid of
0.1 noise standard deviations costs under a second.
"""
import numpy as np
import pytest
from scipy import ndimage

from workers.problem import Problem
from workers.value_iteration import solve

from independent import PAPER_BOXES, dense_reference, richardson
from systems import model_of

# The paper's cases: PAPER_BOXES, in cells of 0.2 and 0.1 sd. Measured Richardson error
# (against the pair 0.1 and 0.05 sd): 1.5e-5, 9e-7 and 6e-7 relative.
SCALAR_THETA = 1.0


@pytest.fixture(scope="module")
def paper():
    return model_of("paper")


@pytest.fixture(scope="module")
def paper_references(paper):
    """theta -> (reference J, the finer dense solution)."""
    references = {}
    for theta, box in PAPER_BOXES.items():
        coarse_solution = dense_reference(paper, theta, box, 0.2, tol=1e-9)
        fine_solution = dense_reference(paper, theta, box, 0.1, tol=1e-9)
        references[theta] = (richardson(coarse_solution.J, fine_solution.J), fine_solution)
    return references


@pytest.fixture(scope="module")
def paper_solutions(paper):
    return {theta: solve(Problem(paper, theta)) for theta in PAPER_BOXES}


@pytest.fixture(scope="module")
def scalar_reference():
    model = model_of("scalar")
    # Cells of 0.02 and 0.01 sd; the pair (0.005, 0.0025) gives the same J to 4e-7. (The
    # scalar J* against a dense reference is test_value_iteration.py's.)
    coarse = dense_reference(model, SCALAR_THETA, (12,), 0.02, tol=1e-12)
    fine = dense_reference(model, SCALAR_THETA, (12,), 0.01, tol=1e-12)
    return model, richardson(coarse.J, fine.J), fine


# --- J* ------------------------------------------------------------------------------


@pytest.mark.parametrize("theta", sorted(PAPER_BOXES))
def test_paper_J_is_within_1e4_of_the_dense_reference(paper_solutions, paper_references, theta):
    """The 1e-4 claim for the paper's 2-D example (docs/accuracy.md), against an independent solve.

    Measured: 5.7e-6, 1.9e-5 and 3.1e-6 relative at theta = 0.2, 1 and 5, the kink
    correction shared by the boundary's normal (5.4e-5, 1.7e-5 and 4.5e-6 with equal shares).
    """
    reference, _ = paper_references[theta]
    assert paper_solutions[theta].J == pytest.approx(reference, rel=1e-4)


def test_paper_J_with_a_narrow_no_send_region_is_within_2e5_of_the_dense_reference(paper):
    """theta = 0.02: the no-send region is 0.38 noise sd across at its narrowest, so the
    spacing comes from it (test_value_iteration.py checks that spacing). Cells of 0.05 and
    0.025 sd resolve it; on the box of 9 x 11 sd (the solver's: 9 x 10.8; 12 x 14 moves the
    dense J by 1e-15).

    Measured: 1.5e-6 relative (8.5e-8 with equal shares of the kink correction). A spacing
    taken from the largest boundary radius instead of the inradius is 1.1e-4 off.
    """
    theta, box = 0.02, (9, 11)
    coarse = dense_reference(paper, theta, box, 0.05, tol=1e-12)
    fine = dense_reference(paper, theta, box, 0.025, tol=1e-12)
    assert solve(Problem(paper, theta)).J == pytest.approx(richardson(coarse.J, fine.J), rel=2e-5)


# --- the bracket -----------------------------------------------------------------------


def grid_of(solution):
    return {"points_per_dim": solution.points_per_dim, "half_width": solution.half_width}



@pytest.mark.parametrize("theta, iterations", [(1.0, 3), (1.0, 5), (1.0, 8), (5.0, 5), (5.0, 12)])
def test_bracket_of_an_unconverged_solve_contains_the_reference_J(paper, paper_references, paper_solutions,
                                                                  theta, iterations):
    """min(Th - h) <= J* <= max(Th - h) for any h: here for the h of a few iterations
    from h = 0, on the automatic grid (given, so that no pilot solve starts them).

    The solver brackets the J* of its own discretization, which is within 1e-4 of the
    reference; these brackets are 8e-3 to 3 times J* wide (measured), far wider.
    """
    reference, _ = paper_references[theta]
    solution = solve(Problem(paper, theta), max_iter=iterations, **grid_of(paper_solutions[theta]))
    assert not solution.converged
    assert solution.J_high - solution.J_low > 1e-3 * reference  # wide enough to mean something
    slack = 1e-4 * reference
    assert solution.J_low - slack <= reference <= solution.J_high + slack


def test_scalar_bracket_of_an_unconverged_solve_contains_the_reference_J(scalar_reference):
    model, reference, _ = scalar_reference
    grid = grid_of(solve(Problem(model, SCALAR_THETA), method="grid"))
    for iterations in (2, 3, 5, 8):  # widths 3, 1.6, 0.18 and 3.2e-3 times J* (measured)
        solution = solve(Problem(model, SCALAR_THETA), max_iter=iterations, **grid)
        assert solution.J_high - solution.J_low > 1e-3 * reference
        assert solution.J_low - 1e-4 * reference <= reference <= solution.J_high + 1e-4 * reference


# --- h and the law -----------------------------------------------------------------------


def test_scalar_h_matches_the_dense_reference(scalar_reference):
    model, _, dense = scalar_reference
    solution = solve(Problem(model, SCALAR_THETA))
    centers = dense.centers[0]
    inside = np.abs(centers) <= solution.grid[0][-1]
    h, _, _ = solution.on_grid([centers[inside]])
    # Measured: 4.1e-5 theta at most (4.0e-5 against cells four times finer).
    np.testing.assert_allclose(h, dense.h[inside], rtol=0, atol=1e-4 * SCALAR_THETA)


@pytest.mark.parametrize("theta", sorted(PAPER_BOXES))
def test_paper_h_matches_the_dense_reference(paper_solutions, paper_references, theta):
    _, dense = paper_references[theta]
    solution = paper_solutions[theta]
    inside = [np.abs(c) <= g[-1] for c, g in zip(dense.centers, solution.grid)]
    h, _, _ = solution.on_grid([c[i] for c, i in zip(dense.centers, inside)])
    difference = np.abs(h - dense.h[np.ix_(*inside)])
    # Measured (cells of 0.1 sd, whose own error dominates at the kink): at most 3.7e-4,
    # 3.1e-4 and 2.2e-4 theta, on average 2.0e-5, 2.9e-5 and 2.6e-5 theta.
    assert difference.max() <= 1e-3 * theta
    assert difference.mean() <= 8e-5 * theta


def test_scalar_law_sends_where_the_dense_reference_sends(scalar_reference):
    model, _, dense = scalar_reference
    solution = solve(Problem(model, SCALAR_THETA))
    # Measured: no cell of 0.01 sd disagrees.
    np.testing.assert_array_equal(solution.policy(dense.centers[0][:, None]), dense.send)


@pytest.mark.parametrize("theta", sorted(PAPER_BOXES))
def test_paper_law_sends_where_the_dense_reference_sends(paper_solutions, paper_references, theta):
    """Inside the solver's box, the laws differ only next to the dense law's boundary."""
    _, dense = paper_references[theta]
    solution = paper_solutions[theta]
    mesh = np.stack(np.meshgrid(*dense.centers, indexing="ij"), axis=-1)
    inside = np.all(np.abs(mesh) <= 0.9 * np.array([g[-1] for g in solution.grid]), axis=-1)
    disagree = (solution.policy(mesh) != dense.send) & inside
    cells_to_boundary = np.where(dense.send, ndimage.distance_transform_edt(dense.send),
                                 ndimage.distance_transform_edt(~dense.send))
    # Measured (cells of 0.1 sd): no cell disagrees at theta = 0.2 and 1; 6 of 63,085 at
    # theta = 5, each adjacent to the boundary.
    assert disagree.sum() <= 1e-3 * inside.sum()
    assert np.all(cells_to_boundary[disagree] <= 2)
    assert dense.send[inside].any() and not dense.send[inside].all()
