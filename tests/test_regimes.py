"""The 1e-4 claim across regimes (issue 8, item 2): n = 1, 2, 3; theta / E xi'M xi from
0.05 to 100; stable and unstable A, complex eigenvalues, correlated and singular Xi.

Each automatic J* is checked against an independent reference where one fits (the dense
scalar MDP) and otherwise against a refined solve (half the spacing, or a box 1.5 times
larger), and against a simulation of its own law. The scalar cases run by default; the
2-D and 3-D matrix is slow (``pytest -m slow tests/test_regimes.py``).
"""
import math

import numpy as np
import pytest

from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import solve

from references import dense_scalar_reference, refined_J, simulated_cost
from systems import model_of, one_output_plant

SCALARS = {
    "unstable": Plant(A=1.2, B=1.0, C=1.0, W=0.01, V=0.01, Q=1.0, R=1.0),
    "unstable, large noise": Plant(A=2.0, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0),
    "stable": Plant(A=0.8, B=1.0, C=1.0, W=0.01, V=0.01, Q=1.0, R=1.0),
}
RATIOS = (0.05, 0.3, 3.0, 30.0, 100.0)


def noise_cost(model):
    """E xi'M xi = tr(M Xi): the cost of waiting one step after a send."""
    return float(np.trace(model.M @ model.Xi))


SCALAR_CASES = [
    # The dense reference needs minutes where theta is large against a large noise.
    pytest.param(name, ratio, marks=[pytest.mark.slow] if name == "unstable, large noise" and ratio > 3 else [])
    for name in SCALARS for ratio in RATIOS
]


@pytest.mark.parametrize("name, ratio", SCALAR_CASES)
def test_scalar_J_within_1e4_of_the_dense_reference_and_3_se_of_a_simulation(name, ratio):
    model = derive(SCALARS[name])
    theta = ratio * noise_cost(model)
    solution = solve(Problem(model, theta))
    J, _ = dense_scalar_reference(model.plant.A.item(), model.M.item(), math.sqrt(model.Xi.item()), theta,
                                  cells=4001 if ratio < 1 else 2001)
    assert solution.converged and solution.resolved
    assert solution.J == pytest.approx(J, rel=1e-4)
    assert solution.J == pytest.approx(refined_J(model, theta, solution, spacing=0.5), rel=1e-4)
    assert solution.J == pytest.approx(refined_J(model, theta, solution, box=1.5), rel=1e-4)
    mean, se = simulated_cost(model, theta, solution.policy, trials=200, horizon=1000, seed=31)
    assert abs(mean - solution.J) < 3 * se


@pytest.mark.parametrize("name, ratio", SCALAR_CASES)
def test_scalar_eta_interval_is_ordered_and_a_point(name, ratio):
    """In 1-D the send boundary is two points +-e*, so eta_low = eta_high = M e*^2, up
    to interpolation; and always eta_low <= eta_high."""
    model = derive(SCALARS[name])
    solution = solve(Problem(model, ratio * noise_cost(model)))
    assert solution.eta_low <= solution.eta_high <= solution.eta_low * (1 + 1e-9)


TWO_AND_THREE = {
    "paper (diagonal, unstable)": lambda: model_of("paper"),
    "coupled (complex eigenvalues, correlated Xi)": lambda: model_of("coupled"),
    "one output (singular Xi)": lambda: derive(one_output_plant()),
    "stable 2-D": lambda: derive(Plant(A=[[0.9, 0.2], [0.0, 0.7]], B=[[1.0], [0.5]], C=np.eye(2),
                                       W=0.01 * np.eye(2), V=0.01 * np.eye(2), Q=np.eye(2), R=1.0)),
    "three state": lambda: model_of("three_state"),
}


MATRIX = [pytest.param(name, ratio) for name in TWO_AND_THREE for ratio in (0.05, 0.3, 3.0, 30.0)]


@pytest.mark.slow
@pytest.mark.parametrize("name, ratio", MATRIX)
def test_J_within_1e4_of_refinement_and_3_se_of_a_simulation(name, ratio):
    model = TWO_AND_THREE[name]()
    theta = ratio * noise_cost(model)
    solution = solve(Problem(model, theta))
    assert solution.converged
    finer = refined_J(model, theta, solution, spacing=0.5 if model.n < 3 else 0.7)
    larger = refined_J(model, theta, solution, box=1.5)
    assert solution.J == pytest.approx(finer, rel=1e-4)
    assert solution.J == pytest.approx(larger, rel=1e-4)
    mean, se = simulated_cost(model, theta, solution.policy, trials=200, horizon=1000, seed=31)
    assert abs(mean - solution.J) < 3 * se
