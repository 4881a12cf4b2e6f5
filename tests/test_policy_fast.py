"""The voi law's fast path (Solution.policy, value_of_information) against the plain pieces."""
import numpy as np
import pytest
from scipy import ndimage

from systems import model_of, one_output_plant, unobserved_stable_mode_plant
from workers.model import derive
from workers.problem import Problem
from workers.value_iteration import solve

MODELS = {
    "paper": lambda: model_of("paper"),
    "scalar": lambda: model_of("scalar"),
    "three_state": lambda: model_of("three_state"),
    "one_output": lambda: derive(one_output_plant()),
    "unobserved_stable_mode": lambda: derive(unobserved_stable_mode_plant()),
}
POINTS = {"three_state": 9}


def plain_voi(solution, e):
    """e'We + E h(Ae + xi) - theta - J* step by step, as the operator defines each piece."""
    op = solution._operator
    coordinates = op.coordinates
    z = e @ coordinates.to_z.T
    positions = coordinates.A_white @ z.T / np.asarray(op.spacing)[:, None] + np.asarray(op.out_center)[:, None]
    upper = np.asarray(op.out_shape)[:, None] - 1
    within = (positions >= 1) & (positions <= upper - 2)
    # an axis whose output grid ends where F is constant (h_out) is read at its edge beyond
    reach = np.abs(coordinates.A_white) @ np.asarray(op.half_width)
    constant_beyond = (reach > np.asarray(op.half_width) + coordinates.kernel_reach)[:, None]
    valid = np.all(within, axis=0) | np.any(~within & constant_beyond, axis=0)
    spline = ndimage.map_coordinates(solution._coefficients, np.clip(positions, 1, upper - 2), order=3,
                                     prefilter=False, mode="mirror")
    Eh = np.where(valid, spline, np.nan)
    return coordinates.quadratic(e) + Eh - solution.theta - solution.J


@pytest.mark.parametrize("name", list(MODELS))
def test_fast_policy_equals_the_plain_computation(name):
    model = MODELS[name]()
    solution = solve(Problem(model, 1.0), points_per_dim=POINTS.get(name), method="grid")
    op = solution._operator
    coordinates = op.coordinates
    rng = np.random.default_rng(3)
    # Whitened points over 1.5 times the box (about half of them outside in some axis),
    # and, when R is a proper subspace, pushed off it (they are read at their projection).
    z = rng.uniform(-1.5, 1.5, size=(4000, coordinates.reachable_dim)) * np.asarray(op.half_width)
    e = z @ coordinates.from_z.T
    e = e + rng.normal(size=e.shape) @ (np.eye(model.n) - coordinates.basis @ coordinates.basis.T)
    # As the loops hand them over: the rows of a column-major state array.
    e = np.asfortranarray(e)
    inside = op.inside(e)
    expected = plain_voi(solution, e)
    assert 0.2 < inside.mean() < 0.9
    assert np.isfinite(expected[inside]).mean() > 0.9
    voi = solution.value_of_information(e)
    np.testing.assert_array_equal(np.isnan(voi), np.isnan(expected))
    np.testing.assert_allclose(voi, expected, rtol=1e-12, atol=1e-12 * np.nanmax(np.abs(expected)))
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(solution.policy(e), ~inside | (expected >= 0))
    # Shapes other than (count, n) keep their leading axes.
    grid = e[:12].reshape(3, 4, model.n)
    assert solution.policy(grid).shape == (3, 4)
    np.testing.assert_allclose(solution.value_of_information(grid), expected[:12].reshape(3, 4),
                               rtol=1e-12, atol=1e-12 * np.nanmax(np.abs(expected)))
