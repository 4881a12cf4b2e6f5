"""Random plants of one to four states (tests/random_plants.py): every one solved with a
finite J* and a consistent bracket, or refused at validation in the user's terms; nothing
else raised. The default run takes a fixed subset of the thirty (one to three states, noise
over 1e-4 to 1e1 among them); the slow run all thirty, the forty 4-state and twenty 3-state
plants at their two thetas, and simulates a subset's laws."""
import math

import pytest

from random_plants import FOUR_PLANTS, THREE_PLANTS, outcome, random_plants, thirty_plants
from references import simulated_cost

THIRTY = thirty_plants()
QUICK = (4, 5, 6, 8, 12, 16, 17, 20, 21, 24, 25, 28, 29)
"""Of the thirty, the default run's: the 1-state and the quick 2-state plants (noise over 1e-4
to 1e1 among them, one refused for Xi = 0) and a 3-state one; 24 s together on a loaded
machine (benchmarks/random_plants.py --thirty --plants ...). The 4-state ones are slow."""


def _check(result):
    assert result.kind in ("solved", "refused"), result.row()
    if result.kind == "refused":  # in the user's terms: the reason and what to try
        assert result.detail and "Traceback" not in result.detail, result.row()
        return
    s = result.solution
    assert math.isfinite(s.J) and s.J > 0, result.row()
    assert s.J_low <= s.J <= s.J_high, result.row()
    assert s.J_high - s.J_low <= max(10 * s.tol, 1e-6 * s.J), result.row()
    assert s.J <= result.theta * (1 + 1e-9), result.row()  # always sending costs theta


@pytest.mark.parametrize("number", QUICK)
def test_a_quick_subset_of_the_thirty_plants(number):
    plant, scale = THIRTY[number]
    _check(outcome(plant, scale))


def test_a_3_state_plant_on_a_grid_coarsened_to_fit_costs_less_than_sending_always():
    """The fourth random 3-state plant (noise over 1e-4 to 1e1) at its smaller theta: its
    grid, coarsened to fit MAX_POINTS, is 0.83 sd, and its no-send region a fifth of a node
    across. The kink's quadrature of the region (REGION_KINK_DIMS) does not hold there and
    put J* at 1.4 theta; corrected along the axes (``_REGION_SPACING``), 0.91 theta."""
    plant = random_plants(3, 4)[3]
    _check(outcome(plant, plant.thetas[0]))


def test_a_pilot_solved_as_the_final_grid_whose_box_is_then_cut_is_not_taken_for_it():
    """Random 3-state plant 18 (noise over 1e-4 to 1e1): its pilot's grid is the finest that
    fits, so it is solved as the final grid, but its box is then cut to where the stationary
    law lives, and the final grid is another. The second round asked the pilot, already
    dropped, whether it was this grid: AttributeError (the 3- and 4-state plants 3, 9, 18,
    19 and 24 did)."""
    plant = random_plants(3, 19)[18]
    for scale in plant.thetas:
        _check(outcome(plant, scale))


@pytest.mark.slow
@pytest.mark.parametrize("number", [k for k in range(30) if k not in QUICK])
def test_the_rest_of_the_thirty_plants(number):
    plant, scale = THIRTY[number]
    _check(outcome(plant, scale))


@pytest.mark.slow
@pytest.mark.parametrize("n, index", [(4, k) for k in range(FOUR_PLANTS)] + [(3, k) for k in range(THREE_PLANTS)])
def test_every_random_3_and_4_state_plant_at_both_thetas(n, index):
    plant = random_plants(n, index + 1)[index]
    for scale in plant.thetas:
        _check(outcome(plant, scale))


@pytest.mark.slow
@pytest.mark.parametrize("number", [0, 1, 5, 9, 13])
def test_the_law_of_a_solved_plant_simulates_to_its_J_within_3_5_se(number):
    plant, scale = THIRTY[number]
    result = outcome(plant, scale)
    _check(result)
    if result.kind != "solved" or not result.solution.resolved:
        pytest.skip(f"not a resolved solve: {result.row()}")
    from workers.model import derive

    mean, se = simulated_cost(derive(plant.plant), result.theta, result.solution.policy, trials=200,
                              horizon=2000, seed=26)
    assert abs(mean - result.solution.J) <= 3.5 * se, (mean, se, result.row())
