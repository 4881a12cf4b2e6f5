"""Four-state plants (docs/model.md section 10): the block-coordinate solver against the exact
radial reference of an isotropic plant, the batch reactor, the grid rules and the
refusals beyond four dimensions."""
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.fft
import scipy.stats
from scipy import ndimage

from references import batch_reactor_plant, isotropic_plant, radial_J, refined_J, simulated_cost
from test_value_iteration import _peak_bytes
from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import (MAX_POINTS, DimensionError, GridTooLargeError, _Coordinates, least_grid,
                                     memory_estimate, solve)


TWO_OUTPUTS = np.array([[1.0, 0.0, 1.0, -1.0], [0.0, 1.0, 0.0, 0.0]])
"""The batch reactor's two outputs (Walsh and Ye): Xi of rank 2, e moves in all 4 dimensions."""


def _rotation(n: int, seed: int = 3) -> np.ndarray:
    return scipy.stats.special_ortho_group.rvs(n, random_state=seed)


def _reference(model, n: int, a: float, theta: float) -> float:
    return radial_J(n, a, model.M[0, 0], math.sqrt(model.Xi[0, 0]), theta)


def _relative(value: float, reference: float) -> float:
    return abs(value - reference) / reference


# The radial reference itself, against the solver where it is known to be good.

def test_the_radial_reference_is_the_scalar_problem_in_1_d():
    model = derive(isotropic_plant(1, 1.2))
    assert _relative(solve(Problem(model, 0.3)).J, _reference(model, 1, 1.2, 0.3)) < 1e-5


def test_the_radial_reference_agrees_with_a_fine_2_d_grid_rotated_or_not():
    """The 2-D solver converges to it as the spacing shrinks (6e-6 at 0.05 sd)."""
    for rotation in (None, _rotation(2)):
        model = derive(isotropic_plant(2, 0.9, rotation))
        fine = solve(Problem(model, 1.0), half_width=7 * math.sqrt(model.Xi[0, 0]), points_per_dim=281)
        assert _relative(fine.J, _reference(model, 2, 0.9, 1.0)) < 2e-5


@pytest.mark.slow  # a refined 3-D solve: 20-60 s
def test_the_radial_reference_agrees_with_a_refined_3_d_grid():
    model = derive(isotropic_plant(3, 0.9, _rotation(3)))
    solution = solve(Problem(model, 1.0))
    fine = refined_J(model, 1.0, solution, spacing=0.5, box=1.3)
    assert _relative(fine, _reference(model, 3, 0.9, 1.0)) < 1e-4



SMALL_CASES = [
    pytest.param(2, 0.9, 3.0, id="2-D,a=0.9,theta=3"),
    pytest.param(2, 1.1, 1.0, id="2-D,a=1.1,theta=1", marks=pytest.mark.slow),
    pytest.param(2, 1.2, 3.0, id="2-D,a=1.2,theta=3", marks=pytest.mark.slow),
    pytest.param(3, 0.9, 1.0, id="3-D,a=0.9,theta=1"),
    pytest.param(3, 1.1, 1.0, id="3-D,a=1.1,theta=1"),
    pytest.param(3, 0.9, 3.0, id="3-D,a=0.9,theta=3"),  # 1.4e-4 at 0.5 sd (AUTO_SPACING[3] until 2026-12-24)
    # 1.1e-4, -2.2e-4 and 1.1e-4 with the kink corrected along the axes (at 0.39, 0.4 and 0.4 sd)
    pytest.param(3, 0.9, 2.0, id="3-D,a=0.9,theta=2"),
    pytest.param(3, 1.1, 3.0, id="3-D,a=1.1,theta=3"),
    pytest.param(3, 1.0, 2.0, id="3-D,a=1.0,theta=2"),
]


@pytest.mark.parametrize("n, a, theta", SMALL_CASES)
def test_a_2_or_3_state_isotropic_plant_is_within_1e_4_of_the_radial_reference(n, a, theta):
    """The automatic grid (rotated plants), its kink correction shared by the boundary's
    normal. Measured: -9.3e-6, -6.6e-5, -2.2e-5 and 7.8e-5; with equal shares 8.2e-4,
    1.0e-3, 1.3e-3 and -1.8e-3 (a round no-send region, 1 to 3 nodes of 0.25-0.4 sd per
    inradius, met by the grid lines of one axis near tangency)."""
    model = derive(isotropic_plant(n, a, _rotation(n)))
    solution = solve(Problem(model, theta))
    assert solution.converged and solution.resolved
    assert _relative(solution.J, _reference(model, n, a, theta)) < 1e-4


@pytest.mark.slow  # 26 automatic 3-D solves: 7-10 s
@pytest.mark.parametrize("a, theta", [(a, theta) for a in (0.5, 0.9, 1.1, 1.2) for theta in (0.3, 1.0, 2.0, 3.0, 5.0)]
                         + [(a, theta) for a in (0.7, 1.0) for theta in (1.0, 2.0, 4.0)])
def test_every_rotated_isotropic_3_state_plant_that_says_resolved_is_within_1e_4(a, theta):
    """The table of docs/accuracy.md, "The kink over the no-send region": all within 4.4e-5
    (three were 1.1e-4 to 2.2e-4 off and said resolved, with the kink corrected along the
    axes); a = 1.2, theta = 0.3 says resolved False (1.8e-6 off)."""
    model = derive(isotropic_plant(3, a, _rotation(3)))
    solution = solve(Problem(model, theta))
    assert solution.converged
    if solution.resolved:
        assert _relative(solution.J, _reference(model, 3, a, theta)) < 1e-4


def test_a_3_state_isotropic_plant_with_a_narrow_no_send_region_is_refined_by_its_inradius():
    """a = 1.2, theta = 3 in 3-D: with the kink corrected along the axes, 1.0e-3 off the
    radial reference at 2 nodes per inradius, -1.4e-4 at 3 (0.3 sd), 7.3e-5 at 3.5 (0.26
    sd); integrated over the no-send region (REGION_KINK_DIMS), 9.4e-6 at 0.42 sd (2.2
    nodes per inradius: RESOLVE does not bind)."""
    model = derive(isotropic_plant(3, 1.2, _rotation(3)))
    solution = solve(Problem(model, 3.0))
    assert solution.converged and solution.resolved
    assert _relative(solution.J, _reference(model, 3, 1.2, 3.0)) < 1e-4


def test_a_3_state_no_send_region_about_a_node_across_is_refined_to_2_nodes_per_inradius():
    """a = 1.1, theta = 0.3 in 3-D: inradius 0.43 sd. REGION_RESOLVE = 2 refines the spacing to
    0.22 sd: -3.8e-6 off the radial reference, where at the automatic 0.42 sd (one node
    per inradius) it was 7.3e-5."""
    model = derive(isotropic_plant(3, 1.1, _rotation(3)))
    solution = solve(Problem(model, 0.3))
    assert solution.converged and solution.resolved
    assert _relative(solution.J, _reference(model, 3, 1.1, 0.3)) < 2e-5


def test_a_3_state_plant_with_one_output_and_a_narrow_region_says_it_is_not_resolved():
    """``three_state`` seen through one output (y = x0 + x1, W of rank 1: Xi of rank 1, e
    moves in 3 dimensions) at theta 0.05: its no-send region asks RESOLVE[3] = 3.5 nodes per
    inradius along the noise axis, finer than MAX_REFINEMENT allows, and J* is 6.6e-4 off a
    grid whose unsmoothed axes are 0.6 times as fine (the noise axis refined alike moves it
    by 1.2e-5). At 2 nodes per inradius it would say resolved."""
    plant = Plant(A=[[1.1, 0.3, 0.0], [-0.3, 0.95, 0.2], [0.0, 0.1, 0.9]], B=[[0.1, 0.0], [0.0, 0.1], [0.1, 0.1]],
                  C=[[1.0, 1.0, 0.0]], W=np.diag([0.01, 0.0, 0.0]), V=[[0.01]], Q=np.eye(3), R=np.eye(2))
    solution = solve(Problem(derive(plant), 0.05))
    assert solution.reachable_dim == 3 and solution.xi_rank == 1
    assert solution.converged and not solution.resolved


def _three_d_truncation(a: float, theta: float, half_width: float, points: int):
    from workers.value_iteration import _Coordinates, _Truncation

    model = derive(isotropic_plant(3, a, _rotation(3)))
    truncation = _Truncation(_Coordinates(model, "one-step"), theta, np.full(3, half_width), (points,) * 3,
                             1e-9, 10_000, 2**31)
    return truncation, _reference(model, 3, a, theta)


def test_the_3_d_kink_over_the_no_send_region_converges_as_the_spacing_shrinks():
    """a = 0.9, theta 2 in 3-D on its automatic box (+-7.88 sd): the kink integrated over the
    no-send region (REGION_KINK_DIMS), J* is 2.6e-5, 1.8e-5, 1.2e-5 and 6.9e-6 off the
    radial reference at 0.49, 0.44, 0.39 and 0.34 sd, falling about as s^4 (3.7 times from
    the first to the last; with 2 Gauss points a cut cell, 3.0). Corrected along the axes
    it was 3.3e-4, 7.5e-5, 1.1e-4 and 8.0e-6: without order, as the boundary met the grid
    lines near tangency."""
    errors = []
    for points in (33, 37, 41, 47):
        truncation, reference = _three_d_truncation(0.9, 2.0, 7.88, points)
        assert truncation.converged
        errors.append(_relative(truncation.J, reference))
    assert max(errors) < 3e-5
    assert all(coarse > fine for coarse, fine in zip(errors, errors[1:]))
    assert errors[0] / errors[-1] > 3.2


def test_the_3_d_kink_weights_of_an_earlier_iterate_of_the_law_leave_j_where_fresh_ones_put_it(monkeypatch):
    """The region's weights are made again for another law, or once the span has fallen
    _KINK_REFRESH times: a = 1.2, theta 3 on +-6 sd at 0.43 sd, from h = 0, is within
    1e-12 of its J* with weights made at every recomputation; made once, at the first, J*
    is 1.2e-4 off the radial reference (5.1e-6 with either)."""
    from workers.value_iteration import solver

    truncation, _ = _three_d_truncation(1.2, 3.0, 6.0, 29)
    monkeypatch.setattr(solver, "_KINK_REFRESH", 1.0)
    fresh, _ = _three_d_truncation(1.2, 3.0, 6.0, 29)
    assert truncation.converged and fresh.converged
    assert _relative(truncation.J, fresh.J) < 1e-10

# The 4-D solver against it.

def test_the_block_coordinates_of_a_rotation_are_two_planes_with_white_noise():
    coordinates = _Coordinates(derive(isotropic_plant(4, 0.9, _rotation(4))), "one-step")
    assert coordinates.blocks == ((0, 1), (2, 3))
    assert not coordinates.correlated
    np.testing.assert_allclose(coordinates.noise_white, np.eye(4), atol=1e-12)


FOUR_D_CASES = [
    pytest.param(0.9, 1.0, True, id="a=0.9,theta=1,rotated"),
    pytest.param(0.9, 0.2, False, id="a=0.9,theta=0.2", marks=pytest.mark.slow),
    pytest.param(0.9, 3.0, True, id="a=0.9,theta=3,rotated", marks=pytest.mark.slow),
    pytest.param(1.1, 1.0, True, id="a=1.1,theta=1,rotated", marks=pytest.mark.slow),
    pytest.param(1.2, 3.0, False, id="a=1.2,theta=3", marks=pytest.mark.slow),
]


@pytest.mark.parametrize("a, theta, rotated", FOUR_D_CASES)
def test_a_four_state_isotropic_plant_is_within_1e_4_of_the_radial_reference(a, theta, rotated):
    model = derive(isotropic_plant(4, a, _rotation(4) if rotated else None))
    solution = solve(Problem(model, theta))
    assert solution.converged and solution.reachable_dim == 4
    assert _relative(solution.J, _reference(model, 4, a, theta)) < 1e-4



@pytest.mark.slow  # a 37^4 solve: 10-20 s
def test_a_no_send_region_narrower_than_a_node_says_it_is_not_resolved():
    """a = 1.2, theta = 0.3 (rotated): the region's inradius is 0.295 sd, and RESOLVE asks
    for 0.1 sd, far finer than MAX_POINTS allows, so J* (measured 2.8e-4 off at 0.42 sd)
    is flagged."""
    model = derive(isotropic_plant(4, 1.2, _rotation(4)))
    solution = solve(Problem(model, 0.3))
    assert solution.converged and not solution.resolved
    assert np.asarray(solution.wanted_spacing) == pytest.approx(0.295 / 3, rel=0.05)
    assert math.prod(solution.points_per_dim) <= 2_000_000

def test_five_states_whose_error_moves_in_four_are_solved_on_them():
    """A fifth state, stable, noiseless and unmeasured: e stays in the first four, where
    the problem is the 4-D isotropic one."""
    n = 5
    A = np.diag([0.9] * 4 + [0.5])
    A[:4, :4] = 0.9 * _rotation(4)
    plant = Plant(A=A, B=np.eye(n), C=np.eye(n)[:4], W=np.diag([1.0] * 4 + [0.0]), V=np.eye(4),
                  Q=np.eye(n), R=np.eye(n))
    model = derive(plant)
    solution = solve(Problem(model, 1.0))
    assert solution.reachable_dim == 4 and solution.coordinates.shape == (5, 4)
    four = derive(isotropic_plant(4, 0.9))
    assert _relative(solution.J, _reference(four, 4, 0.9, 1.0)) < 1e-4


def test_six_states_whose_error_moves_in_six_are_refused_with_the_reason():
    with pytest.raises(DimensionError, match=r"moves in 6 dimensions \(n = 6\); value iteration supports at most 4"):
        solve(Problem(derive(isotropic_plant(6, 0.9)), 1.0))


def test_five_states_whose_error_moves_in_five_are_refused_when_the_sweep_is_read():
    from service.sweepfile import load_spec
    from service.sweepfile.faults import SpecError

    identity = np.eye(5).tolist()
    system = {"label": "five", "A": (0.9 * np.eye(5)).tolist(), "B": identity, "C": identity, "W": identity,
              "V": identity, "Q": identity, "R": identity}
    with pytest.raises(SpecError) as refused:
        load_spec({"name": "five", "systems": [system], "theta": [1.0]})
    [fault] = refused.value.faults
    assert fault.location == "systems[0]"
    assert "system 'five': its estimation error moves in 5 dimensions (n = 5)" in fault.reason


# The maps of the block coordinates, against their definitions.

BLOCK_CASES = ((np.kron(np.eye(2), [[0.8, 0.5], [-0.4, 0.9]]), ((0, 1), (2, 3))),  # a rotation's two planes
               (np.diag([1.1, -0.7, 0.5, 0.95]), ((0,), (1,), (2,), (3,))))  # scaled axes
_LOWER = np.tril(np.random.default_rng(4).uniform(-0.5, 0.5, (4, 4)))
_LOWER[1, 2] = 0.6  # a 2 x 2 block on axes 1 and 2
TRIANGULAR_CASE = (_LOWER, ((0,), (1, 2), (3,)))  # block lower triangular: each map spans the axes before its block


BLOCK_SHAPE, BLOCK_SPACING = (7, 9, 5, 7), (0.5, 0.4, 0.6, 0.5)


def _block_maps(A, blocks, triangular=False):
    """(BlockInterpolation, its nodes' axes, out_center, out_shape), 3 outputs beyond A(box)."""
    from workers.grid_maps import BlockInterpolation

    axes = tuple((np.arange(k) - k // 2) * s for k, s in zip(BLOCK_SHAPE, BLOCK_SPACING))
    out_center = tuple(int(math.ceil(r / s)) + 3 for r, s in zip(np.abs(A) @ [w[-1] for w in axes], BLOCK_SPACING))
    out_shape = tuple(2 * c + 1 for c in out_center)
    maps = BlockInterpolation(A, blocks, axes, BLOCK_SPACING, out_center, out_shape, triangular=triangular)
    return maps, axes, out_center, out_shape


@pytest.mark.parametrize("A, blocks, triangular", [(*case, False) for case in BLOCK_CASES] + [(*TRIANGULAR_CASE, True)],
                         ids=["planes", "axes", "triangular"])
def test_the_block_interpolation_is_the_4_d_spline_at_Ae_and_its_transpose_is_the_spread(A, blocks, triangular):
    rng = np.random.default_rng(4)
    maps, axes, out_center, out_shape = _block_maps(A, blocks, triangular)
    coefficients = rng.standard_normal(out_shape)
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=0).reshape(4, -1)
    positions = (A @ mesh) / np.asarray(BLOCK_SPACING)[:, None] + np.asarray(out_center)[:, None]
    expected = ndimage.map_coordinates(coefficients, positions, order=3, prefilter=False).reshape(BLOCK_SHAPE)
    np.testing.assert_allclose(maps.values(coefficients), expected, atol=1e-12)
    mass = rng.standard_normal(BLOCK_SHAPE)
    assert np.vdot(maps.spread(mass), coefficients) == pytest.approx(np.vdot(mass, expected), rel=1e-12)


@pytest.mark.parametrize("A, blocks", BLOCK_CASES, ids=["planes", "axes"])
def test_the_separable_expectation_is_the_whole_smoothing_then_the_whole_interpolation(A, blocks):
    """Block by block (a plane's two axis maps then its map; an axis's two maps as one
    matrix), as the iterations do it, and its transpose is the transpose."""
    from workers.grid_maps import SeparableExpectation

    rng = np.random.default_rng(5)
    maps, _, _, out_shape = _block_maps(A, blocks)
    smoothing = [rng.standard_normal((o, k)) for o, k in zip(out_shape, BLOCK_SHAPE)]
    expectation = SeparableExpectation(maps, smoothing)
    h = rng.standard_normal(BLOCK_SHAPE)
    coefficients = np.einsum("ai,bj,ck,dl,ijkl->abcd", *smoothing, h)
    np.testing.assert_allclose(expectation.values(h), maps.values(coefficients), rtol=1e-12, atol=1e-10)
    mass = rng.standard_normal(BLOCK_SHAPE)
    assert np.vdot(expectation.adjoint(mass), h) == pytest.approx(np.vdot(mass, expectation.values(h)), rel=1e-12)


@pytest.mark.parametrize("plant", [isotropic_plant(4, 1.1, _rotation(4)), batch_reactor_plant()],
                         ids=["separable noise, planes", "correlated noise, axes"])
def test_the_iterations_map_is_the_spline_of_the_smoothing_at_Ae_and_the_stationary_pass_its_transpose(plant,
                                                                                                        monkeypatch):
    from workers import grid_maps
    from workers.value_iteration import _Coordinates, _Operator

    rng = np.random.default_rng(8)
    op = _Operator(_Coordinates(derive(plant), "one-step"), [3.0, 3.5, 4.0, 3.0], (13, 15, 17, 13), 2**30)
    assert op.expectation is not None
    h = rng.standard_normal(op.shape)
    expected = op.expected_h_on_grid(op.coefficients(h, 0.7))
    np.testing.assert_allclose(op.expected_h_from(h, 0.7), expected, atol=1e-12)
    mass = rng.standard_normal(op.shape)
    linear = op.expected_h_from(h, 0.0)
    assert np.vdot(op._expected_adjoint(mass), h) == pytest.approx(np.vdot(mass, linear), rel=1e-11)
    # a symmetric h (the solver's iterates) and mass: the maps on half of the nodes, the same to rounding
    flip = (slice(None, None, -1),) * 4
    h, mass = h + h[flip], mass + mass[flip]
    np.testing.assert_allclose(op.expected_h_from(h, 0.7, symmetric=True), op.expected_h_from(h, 0.7),
                               rtol=0, atol=1e-13 * np.abs(h).max())
    np.testing.assert_allclose(op._expected_adjoint(mass, symmetric=True), op._expected_adjoint(mass),
                               rtol=0, atol=1e-13 * np.abs(mass).max())
    # and in parts on three threads (a solve alone: grid_maps.SOLVE_THREADS), however small the grid:
    # the same columns' products, the same to rounding (BLAS may take a narrower part's sums in
    # another order)
    monkeypatch.setattr(grid_maps, "_THREADED_NODES", 0)
    one = op.expected_h_from(h, 0.7, symmetric=True), op._expected_adjoint(mass, symmetric=True)
    with grid_maps.solve_threads(3):
        three = op.expected_h_from(h, 0.7, symmetric=True), op._expected_adjoint(mass, symmetric=True)
    for each, other in zip(one, three):
        np.testing.assert_allclose(other, each, rtol=0, atol=1e-14 * np.abs(each).max())


def test_the_warm_start_reads_the_old_voi_at_the_new_nodes_and_its_density_linearly_with_0_beyond():
    """The block path of the warm start against the general one: the spline at Ae of the
    points of the new grid, and scipy's linear interpolation of the stationary law."""
    import scipy.interpolate

    from workers.grid_maps import linear_on
    from workers.value_iteration import _Coordinates, _Operator

    rng = np.random.default_rng(7)
    coordinates = _Coordinates(derive(isotropic_plant(4, 1.1, _rotation(4))), "one-step")
    op = _Operator(coordinates, [3.0, 3.0, 3.5, 3.5], (13, 13, 15, 15), 2**30)
    coefficients = rng.standard_normal(op.out_shape)
    axes = [np.linspace(-w, w, k) for w, k in zip([3.5, 4.0, 3.0, 4.0], (15, 17, 13, 17))]  # wider and narrower
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    inside, voi = op.inside_and_voi_on(coefficients, axes, 1.0, 0.5)
    expected_inside, expected_voi = op.inside_and_voi(coefficients, mesh @ coordinates.from_z.T, 1.0, 0.5)
    assert np.array_equal(inside, expected_inside) and 0 < inside.mean() < 1
    np.testing.assert_allclose(voi[inside], expected_voi[inside], atol=1e-10)
    density = rng.random(op.shape)
    expected = scipy.interpolate.RegularGridInterpolator(op.axes, density, bounds_error=False, fill_value=0.0)(mesh)
    interpolated = linear_on(op.axes, density, axes)
    np.testing.assert_allclose(interpolated, expected, atol=1e-14)
    assert np.array_equal(interpolated > 0, inside)  # the density is positive on the old box


# (nodes, outputs, spacing) per axis: outputs wider than the nodes; on axes 0 and 3 (reach 2
# and 3 nodes) nodes wider than the outputs by more than the kernel (a contracting axis on a
# wide box: the batch reactor's 0.648 at W = V = 1e-3 I had 81 nodes, 65 outputs and reach 6,
# and its nodes did not fit the length of 80); the outputs wider than nodes and kernel on axes 0 and 3
CORRELATED_GRIDS = [
    pytest.param((5, 7, 5, 3), (9, 7, 11, 5), (0.9, 1.0, 1.1, 1.2), id="outputs wider"),
    pytest.param((13, 5, 3, 7), (3, 5, 5, 3), (3.0, 1.0, 3.0, 2.0), id="nodes wider than outputs and kernel"),
    pytest.param((3, 5, 3, 3), (15, 5, 3, 11), (3.0, 1.0, 2.5, 3.0), id="outputs wider than nodes and kernel"),
]


@pytest.mark.parametrize("shape, out_shape, spacing", CORRELATED_GRIDS)
def test_the_correlated_smoothing_is_the_trapezoid_rule_with_the_density_then_the_prefilter(shape, out_shape,
                                                                                             spacing):
    from workers.grid_maps import CorrelatedSmoothing

    rng = np.random.default_rng(6)
    factor = rng.standard_normal((4, 4)) * 0.4 + np.eye(4)
    noise = factor @ factor.T
    noise = noise / np.sqrt(np.outer(np.diag(noise), np.diag(noise)))  # unit marginals, correlated
    smoothing = CorrelatedSmoothing(shape, out_shape, spacing, noise)
    for axis, length in enumerate(smoothing.lengths):  # lengths that factor into small primes
        assert scipy.fft.next_fast_len(length, real=axis == 3) == length
    nodes = [(np.arange(k) - k // 2) * s for k, s in zip(shape, spacing)]
    outputs = [(np.arange(k) - k // 2) * s for k, s in zip(out_shape, spacing)]
    h = rng.standard_normal(shape)
    node_mesh = np.stack(np.meshgrid(*nodes, indexing="ij"), axis=-1).reshape(-1, 4)
    out_mesh = np.stack(np.meshgrid(*outputs, indexing="ij"), axis=-1).reshape(-1, 4)
    density = scipy.stats.multivariate_normal(np.zeros(4), noise).pdf(
        (out_mesh[:, None, :] - node_mesh[None, :, :]).reshape(-1, 4)).reshape(len(out_mesh), len(node_mesh))
    trapezoid = (density @ h.ravel() * np.prod(spacing)).reshape(out_shape)
    expected = ndimage.spline_filter(trapezoid, order=3, mode="mirror")
    np.testing.assert_allclose(smoothing.forward(h), expected, atol=1e-10)
    values = rng.standard_normal(out_shape)
    assert np.vdot(smoothing.adjoint(values), h) == pytest.approx(np.vdot(values, expected), rel=1e-10)
    zero = scipy.stats.multivariate_normal(np.zeros(4), noise).pdf(node_mesh) * np.prod(spacing)
    np.testing.assert_allclose(smoothing.at_zero.ravel(), zero, rtol=1e-10, atol=1e-12 * zero.max())  # 0 beyond 6 sd


def test_a_solve_alone_transforms_on_every_core_a_dask_task_on_one_and_the_results_agree_bit_for_bit(monkeypatch):
    """``SOLVE_THREADS``: os.cpu_count() by default (a script, ``voi-sweep solve``), 1 inside
    ``workers.tasks.one_thread`` (how the coordinator runs a task on a Dask worker, which
    holds one core); every transform of the correlated smoothing takes it as ``workers``."""
    import os

    from workers.grid_maps import SOLVE_THREADS, CorrelatedSmoothing, solve_threads
    from workers.tasks import one_thread

    assert SOLVE_THREADS.get() == (os.cpu_count() or 1)
    assert one_thread(SOLVE_THREADS.get) == 1 and SOLVE_THREADS.get() == (os.cpu_count() or 1)
    seen = []
    for name in ("fft", "ifft", "rfft", "irfft", "rfftn"):
        original = getattr(scipy.fft, name)
        monkeypatch.setattr(scipy.fft, name, lambda *args, _f=original, **kw: seen.append(kw.get("workers"))
                            or _f(*args, **kw))
    rng = np.random.default_rng(8)
    noise = np.full((4, 4), 0.3) + 0.7 * np.eye(4)
    shape, out_shape, spacing = (9, 7, 11, 9), (13, 9, 11, 7), (0.5, 0.6, 0.5, 0.7)
    h, values = rng.standard_normal(shape), rng.standard_normal(out_shape)
    results = {}
    for threads in (1, 2):
        with solve_threads(threads):
            seen.clear()
            smoothing = CorrelatedSmoothing(shape, out_shape, spacing, noise)
            results[threads] = (smoothing.forward(h), smoothing.adjoint(values))
            assert seen and set(seen) == {threads}
    for one, two in zip(results[1], results[2]):
        assert np.array_equal(one, two)
    with pytest.raises(ValueError, match="positive integer"):
        with solve_threads(0):
            pass


# Grid rules and memory.

MEMORY_CASES = [
    pytest.param(lambda: derive(isotropic_plant(4, 0.9)), 1.0, 21, id="isotropic, 1-D maps"),
    pytest.param(lambda: derive(isotropic_plant(4, 0.9, _rotation(4))), 1.0, 21, id="rotated, 2-D maps"),
    pytest.param(lambda: derive(batch_reactor_plant()), 0.1, 17, id="batch reactor, correlated"),
    pytest.param(lambda: derive(batch_reactor_plant(TWO_OUTPUTS)), 0.1, 21, id="two-output reactor, triangular"),
]


@pytest.mark.parametrize("make_model, theta, points", MEMORY_CASES)
def test_the_4_d_memory_estimate_bounds_what_the_solver_allocates(make_model, theta, points, monkeypatch):
    """As tests/test_value_iteration.py's: GMRES from the first step of a fixed law's chain."""
    import workers.value_iteration.fixed_point as fixed_point

    monkeypatch.setattr(fixed_point, "_PLAIN_STEPS", 0)
    model = make_model()
    solution, peak = _peak_bytes(lambda: solve(Problem(model, theta), points_per_dim=points))
    op = solution._operator
    estimate = memory_estimate(op.shape, op.out_shape, op.spacing, blocks=op.coordinates.blocks,
                               correlated=op.coordinates.correlated, triangular=op.coordinates.triangular)
    assert peak <= estimate <= 1.6 * peak + 2**20


def test_an_automatic_4_d_grid_over_the_memory_limit_is_refused_when_the_sweep_is_read():
    """The first random 4-state plant of the thirty (tests/random_plants.py, noise over 1e-4
    to 1e1) at theta 100: its least grid, 1.6 million nodes within MAX_POINTS, needs 3.2 GB
    in whitened coordinates (256 interpolation weights a node). The reason names the
    system, theta, the grid and its memory."""
    from random_plants import thirty_plants
    from service.sweepfile import load_spec
    from service.sweepfile.faults import SpecError

    plant = thirty_plants()[3][0].plant
    system = {"label": "random", **{name: np.atleast_2d(getattr(plant, name)).tolist()
                                    for name in ("A", "B", "C", "W", "V", "Q", "R")}}
    with pytest.raises(SpecError) as refused:
        load_spec({"name": "random", "systems": [system], "theta": [1.0, 100.0]})
    [fault] = refused.value.faults
    least = least_grid(derive(plant), 100.0)
    assert least.bytes > 2**30 and least.reachable_dim == 4 and math.prod(least.shape) <= MAX_POINTS[4]
    assert fault.location == "systems[0]"
    assert fault.reason.startswith(f"system 'random' at theta 100: value iteration needs at least "
                                   f"{least.describe()}, over its limit of 1 GiB")
    assert " x " in least.describe() and "GB" in least.describe()


def test_a_first_box_over_MAX_POINTS_is_judged_for_memory_on_the_grid_that_MAX_POINTS_makes():
    """The batch reactor at theta 10: at twice the automatic spacing its first box has 5.1
    million nodes (1.1 GB), but the solver coarsens any grid over MAX_POINTS further, so
    that grid is never allocated. Judged there, the reactor was refused; judged on the grid
    MAX_POINTS makes (1.7 million nodes, 428 MB), it is taken. Solved so, it peaked at
    0.66 GB (tracemalloc; 46 s, resolved False)."""
    from service.sweepfile import load_spec
    from workers.value_iteration.grid import _auto_spacing, _grid_bytes, _initial_half_width

    plant = batch_reactor_plant()
    model = derive(plant)
    least = least_grid(model, 10.0)
    assert math.prod(least.shape) <= MAX_POINTS[4] and least.bytes <= 2**30
    coordinates = _Coordinates(model, "one-step")
    box = _initial_half_width(coordinates, 10.0)
    assert least.box == tuple(box)
    assert _grid_bytes(coordinates, box, 2 * _auto_spacing(coordinates)) > 2**30  # the grid judged before
    system = {"label": "reactor", **{name: np.atleast_2d(getattr(plant, name)).tolist()
                                     for name in ("A", "B", "C", "W", "V", "Q", "R")}}
    load_spec({"name": "reactor", "systems": [system], "theta": [0.1, 10.0]})  # taken


@pytest.mark.slow  # one batch-reactor solve on 2 million nodes: about a minute
def test_the_batch_reactor_at_theta_10_taken_so_solves_within_the_memory_limit():
    """The promise of ``least_grid``: a first box that fits never raises GridTooLargeError.
    Measured: 23 x 45 x 47 x 41 nodes (the node budget's spacing, ``resolved`` False),
    J* 1.47216, a peak of 0.66 GB by tracemalloc, 46 s."""
    model = derive(batch_reactor_plant())
    solution, peak = _peak_bytes(lambda: solve(Problem(model, 10.0)))
    assert solution.converged and not solution.resolved
    assert math.prod(solution.points_per_dim) <= MAX_POINTS[4] and peak <= 2**30
    assert solution.J_low <= solution.J <= solution.J_high < 10.0


def test_a_4_d_grid_over_the_memory_limit_is_refused_before_it_is_allocated():
    model = derive(isotropic_plant(4, 0.9))
    with pytest.raises(GridTooLargeError, match=r"a grid of 41 x 41 x 41 x 41 = 2,825,761 points"):
        solve(Problem(model, 1.0), points_per_dim=41, max_memory=2**27)


# The batch reactor (Walsh and Ye), C = I: correlated noise in its eigenvector coordinates.

@pytest.fixture(scope="module")
def reactor():
    model = derive(batch_reactor_plant())
    return model, solve(Problem(model, 0.1))


@pytest.mark.slow  # three batch-reactor solves: 3-10 minutes
def test_the_batch_reactor_says_it_is_not_resolved_and_refining_moves_J_by_under_1e_3(reactor):
    """Measured: J* 0.0731747 on the automatic grid (0.54-0.56 sd, capped by MAX_POINTS),
    0.0732164 (+5.7e-4) at 0.8 times its spacing, 0.0732321 (+7.8e-4) at 0.4 sd: the
    correlated noise (its narrowest direction 0.44 of the marginal sd) and a no-send region
    of 0.8 sd ask for a finer grid than MAX_POINTS allows, and ``resolved`` says so. The
    box grown by 1.3 moves J* by -3.5e-5."""
    model, solution = reactor
    assert solution.converged and solution.reachable_dim == 4 and _Coordinates(model, "one-step").correlated
    assert not solution.resolved
    assert _relative(refined_J(model, 0.1, solution, spacing=0.8), solution.J) < 1e-3
    assert _relative(refined_J(model, 0.1, solution, box=1.3), solution.J) < 1e-4


@pytest.mark.slow
def test_the_batch_reactor_law_simulated_costs_J_within_3_standard_errors(reactor):
    """Measured: 0.0731907 +- 3.7e-5 against J* 0.0731747 (0.43 se; 0.16 se against the
    0.0731841 of the grid that overshot MAX_POINTS)."""
    model, solution = reactor
    mean, se = simulated_cost(model, 0.1, solution.policy, trials=400, horizon=2000, seed=17)
    assert abs(mean - solution.J) < 3 * se, (mean, se, solution.J)



def test_a_coarse_4_d_grid_converges_with_its_kink_correction_frozen_once_it_stalls():
    """The batch reactor at theta 0.05 on 11 nodes an axis (1 to 3.4 sd): recomputed
    every third iteration the correction kept the span at 3.5e-3 for 1000 iterations.
    Its corrected crossings cycle, and fixed once they do, the solve converges (measured:
    in 38 iterations; in 79 with the correction frozen by the stall rule alone, the next
    test)."""
    solution = solve(Problem(derive(batch_reactor_plant()), 0.05), points_per_dim=11, max_iter=300)
    assert max(solution.spacing) > 3
    assert solution.converged and solution.J_high - solution.J_low < solution.tol


def test_a_coarse_4_d_grid_whose_correction_stalls_without_a_cycle_in_view_converges_frozen(monkeypatch):
    """The stall rule, the fallback for a cycle longer than ``_KINK_CYCLE`` recomputations
    (or one across laws): with no cycle looked for, the case above converges only by it
    (measured: in 79 iterations, and not in 1000 without it)."""
    import workers.value_iteration.solver as solver

    monkeypatch.setattr(solver, "_KINK_CYCLE", 1)  # one recomputation in view: no cycle is seen
    solution = solve(Problem(derive(batch_reactor_plant()), 0.05), points_per_dim=11, max_iter=300)
    assert solution.converged and solution.J_high - solution.J_low < solution.tol


def test_a_coarse_4_d_grid_whose_corrected_crossings_cycle_converges_with_them_fixed():
    """The rotated isotropic plant a = 0.9, theta 3 on 9 nodes an axis of |z| <= 5 (1.85
    sd): the law stays one (9 waiting nodes), but four of its crossings sit at the bound
    of ``_KINK_RESOLVED``, and the correction on either set of corrected crossings (52 or
    48 of them) made VoI that asked for the other, recomputation after recomputation.
    Measured: the span stayed at 1.4e-3 for 600 iterations; the stall rule froze the
    correction after 83, at the two's mean. Corrected, once they cycle, on the crossings
    common to both, the solve converges in 31."""
    model = derive(isotropic_plant(4, 0.9, _rotation(4)))
    solution = solve(Problem(model, 3.0), points_per_dim=9, half_width=5.0, max_iter=50)
    assert solution.converged and math.isfinite(solution.J)
    assert solution.J_low <= solution.J <= solution.J_high and solution.J_high - solution.J_low < solution.tol


# Singular noise in 4-D: the triangular coordinates (grid_maps.triangular_form).

def _noise_plane_plant(a: float = 0.5, angle: float = 0.7):
    """e = (e1, e2) in two planes: e1 turns by ``angle`` and shrinks by ``a``, and feeds
    e2, which does not feed back; xi is N(0, I) on e1 only and the stage cost is |e1|^2.
    e visits all four dimensions, but h depends on e1 alone: the 2-D isotropic problem,
    whose J* the radial reference gives. (M and Xi are set directly: the problem, not a
    plant, is what is checked.)"""
    A = np.zeros((4, 4))
    A[:2, :2] = a * np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    A[2:, :2] = [[0.2, 0.1], [-0.1, 0.2]]
    A[2:, 2:] = [[0.9, 0.1], [0.0, 0.8]]
    model = derive(Plant(A=A, B=np.eye(4), C=np.eye(4), W=np.eye(4), V=np.eye(4), Q=np.eye(4), R=np.eye(4)))
    on_e1 = np.diag([1.0, 1.0, 0.0, 0.0])
    return dataclasses.replace(model, M=on_e1, Xi=on_e1)


def test_a_singular_4_d_problem_that_is_2_d_is_within_1e_4_of_the_radial_reference():
    """Measured: 4.9e-5 below it at 0.25 sd on the noise axes (1.5 Gramian sd on the
    others), in 2 s; the whitened coordinates' general 4-D spline would need 256 weights a node."""
    model = _noise_plane_plant()
    solution = solve(Problem(model, 1.0), half_width=(6, 6, 3, 3), points_per_dim=(49, 49, 13, 13))
    assert (solution.xi_rank, solution.reachable_dim) == (2, 4) and solution.converged
    assert "triangular coordinates" in solution.method
    assert _relative(solution.J, radial_J(2, 0.5, 1.0, 1.0, 1.0)) < 1e-4


@pytest.mark.parametrize("make_model", [lambda: derive(batch_reactor_plant(TWO_OUTPUTS)), _noise_plane_plant],
                         ids=["two-output reactor", "noise plane"])
def test_the_triangular_coordinates_put_white_noise_on_the_first_axes_and_keep_A_lower_triangular(make_model):
    model = make_model()
    coordinates = _Coordinates(model, "one-step")
    assert coordinates.triangular and (coordinates.xi_rank, coordinates.reachable_dim) == (2, 4)
    T, T_inv = coordinates.T, coordinates.T_inv
    scale = np.abs(model.Xi).max()
    np.testing.assert_allclose(T_inv @ model.Xi @ T_inv.T, np.diag([1.0, 1.0, 0.0, 0.0]), atol=1e-9)
    np.testing.assert_allclose(T[:, :2] @ T[:, :2].T, model.Xi, atol=1e-12 * scale)
    A_white = T_inv @ model.plant.A @ T
    np.testing.assert_allclose(A_white, coordinates.A_white, atol=1e-12)
    above = np.triu(np.ones((4, 4), dtype=bool), 1)
    for block in coordinates.blocks:
        above[np.ix_(block, block)] = False
    assert np.abs(A_white[above]).max() < 1e-12 and np.abs(np.tril(A_white, -1)).max() > 0.1  # coupled


def test_the_two_output_reactor_is_accepted_when_its_sweep_is_read():
    """Its least grid at theta 0.1 needs 830 MB in triangular coordinates (1.22 GB in the
    whitened ones, with 256 weights a node, where it was refused)."""
    from service.sweepfile import load_spec

    plant = batch_reactor_plant(TWO_OUTPUTS)
    system = {"label": "reactor", **{name: np.atleast_2d(getattr(plant, name)).tolist()
                                     for name in ("A", "B", "C", "W", "V", "Q", "R")}}
    spec = load_spec({"name": "reactor", "systems": [system], "theta": [0.02, 0.05, 0.1]})
    assert len(spec.systems) == 1
    least = least_grid(derive(plant), 0.1)
    assert least.bytes < 2**30 and least.reachable_dim == 4


@pytest.fixture(scope="module")
def two_output_reactor():
    model = derive(batch_reactor_plant(TWO_OUTPUTS))
    return model, {theta: solve(Problem(model, theta)) for theta in (0.05, 0.1)}


@pytest.mark.slow  # two automatic and four refined solves of 2 to 7 million nodes: 5-15 minutes
@pytest.mark.parametrize("theta", [0.05, 0.1])
def test_the_two_output_reactor_moves_by_under_1_5e_3_when_its_spacing_or_box_is_refined(two_output_reactor, theta):
    """Measured: J* 0.0418366 at theta 0.05 (35 x 33 x 45 x 37 nodes, 0.55 noise sd and 0.44
    Gramian sd) and 0.0740804 at 0.1 (31 x 35 x 47 x 39, 0.65 and 0.52); refined to 0.3 and
    0.56 (5.6 and 7.1 million nodes), 0.0418063 (-7.3e-4) and 0.0739997 (-1.1e-3), which a
    further refinement of either kind moved by under 2e-5 at theta 0.1. The box grown by
    1.3 moved J* by +2.9e-4 and -1.7e-4 (the grid's nodes move with it)."""
    model, solutions = two_output_reactor
    solution = solutions[theta]
    assert solution.converged and (solution.xi_rank, solution.reachable_dim) == (2, 4)
    assert "triangular coordinates" in solution.method
    fine = refined_J(model, theta, solution, spacing=np.array([0.3, 0.3, 0.56, 0.56]) / solution.spacing)
    assert _relative(solution.J, fine) < 1.5e-3
    assert _relative(refined_J(model, theta, solution, box=1.3), solution.J) < 5e-4


@pytest.mark.slow
@pytest.mark.parametrize("theta", [0.05, 0.1])
def test_the_two_output_reactor_law_simulated_costs_J_within_3_standard_errors(two_output_reactor, theta):
    """Measured (400 trials of 2000 steps): 0.0418248 +- 1.7e-5 against J* 0.0418366 at theta
    0.05 (-0.70 se), 0.0740518 +- 3.6e-5 against 0.0740804 at 0.1 (-0.78 se)."""
    model, solutions = two_output_reactor
    solution = solutions[theta]
    mean, se = simulated_cost(model, theta, solution.policy, trials=400, horizon=2000, seed=17)
    assert abs(mean - solution.J) < 3 * se, (mean, se, solution.J)


# The pendulum on a cart (examples/pendulum.json): its eigenvalues 1 (the cart) and 0.993
# (the friction pole) leave two nearly parallel eigenvectors, which xi spans only together.

def _pendulum():
    examples = Path(__file__).resolve().parents[1] / "examples"
    (system,) = json.loads((examples / "pendulum.json").read_text())["systems"]
    return derive(Plant(**{name: np.array(system[name]) for name in ("A", "B", "C", "W", "V", "Q", "R")}))


def test_nearly_parallel_eigenvectors_become_one_plane_so_that_the_grid_samples_the_noise():
    """On the four eigenvectors (condition 14) xi is 0.1 of its marginal sd wide, and its
    density sampled at 0.5 sd has mass 1.34: the iteration did not finish. Two planes,
    (1, 0.993) and (1.32, 0.756), leave it 0.96 wide and the mass 1 to 1e-9."""
    from workers.grid_maps import CorrelatedSmoothing

    model = _pendulum()
    A = model.plant.A
    eigenvalues, vectors = np.linalg.eig(A)
    assert np.linalg.cond(vectors) < 20 and np.all(eigenvalues.imag == 0)
    inverse = np.linalg.inv(vectors)
    marginal = inverse @ model.Xi @ inverse.T
    scale = np.sqrt(np.diag(marginal))
    across = marginal / np.outer(scale, scale)
    assert math.sqrt(np.linalg.eigvalsh(across)[0]) == pytest.approx(0.1, abs=0.01)
    assert CorrelatedSmoothing((9,) * 4, (9,) * 4, (0.5,) * 4, across).kernel_hat.flat[0] > 1.3

    coordinates = _Coordinates(model, "one-step")
    assert coordinates.blocks == ((0, 1), (2, 3))
    planes = [np.sort(np.linalg.eigvals(coordinates.A_white[np.ix_(block, block)]).real)
              for block in coordinates.blocks]
    np.testing.assert_allclose(sorted(planes, key=lambda plane: plane[0]),
                               [[0.7556, 1.3208], [0.9929, 1.0]], atol=1e-4)
    np.testing.assert_allclose(coordinates.T_inv @ A @ coordinates.T, coordinates.A_white, atol=1e-12)
    noise = coordinates.noise_white
    assert math.sqrt(np.linalg.eigvalsh(noise)[0]) > 0.9
    for block in coordinates.blocks:  # white within each plane
        np.testing.assert_allclose(noise[np.ix_(block, block)], np.eye(2), atol=1e-12)
    assert abs(CorrelatedSmoothing((9,) * 4, (9,) * 4, (0.5,) * 4, noise).kernel_hat.flat[0] - 1) < 1e-8
    # the batch reactor (0.44 wide on its eigenvectors) keeps them
    assert _Coordinates(derive(batch_reactor_plant()), "one-step").blocks == ((0,), (1,), (2,), (3,))


@pytest.mark.slow  # a pendulum solve and a simulation: 30-60 s
def test_a_pendulum_cell_converges_in_few_iterations_and_its_law_simulates_to_J():
    """Measured at theta 0.01: J* 0.0086435 in 11 iterations of the final grid (35 x 37 x 27
    x 35); its law simulated 0.0086504 +- 3.4e-6. The whitened grid's 0.0086101 is 4e-3
    below it; the eigenvector coordinates ran over 5 minutes without finishing."""
    model = _pendulum()
    solution = solve(Problem(model, 0.01))
    assert solution.converged and solution.iterations < 100
    assert "block coordinates" in solution.method
    mean, se = simulated_cost(model, 0.01, solution.policy, trials=400, horizon=2000, seed=17)
    assert abs(mean - solution.J) < 3 * se + 1e-3 * solution.J, (mean, se, solution.J)
