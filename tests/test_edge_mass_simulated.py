"""edge_mass against the time its own law spends outside the solved box, simulated.

``Solution.edge_mass`` is the stationary probability, under the computed law, of being
outside the solved box (where the law sends). Here the law runs from e = 0 past a
burn-in of 100 steps (the chain restarts at every send, so it forgets its start within
a few steps), and the fraction of steps spent outside the box is counted. The paper's
Xi is diagonal, so the solved box is the grid's box in e.

The solver's edge_mass sits below the simulated one by O(spacing): the edge node of
its trapezoid rule counts a full cell as inside, half of which lies outside. Measured
at theta = 1: 0.78 of the simulation at the automatic spacing (0.25 sd), 0.88 at 0.13 sd
and 0.94 at 0.065 sd. So the check runs at about 0.15 sd.
"""
import numpy as np
import pytest

from workers.problem import Problem
from workers.value_iteration import solve

from independent import simulate
from systems import model_of


@pytest.mark.parametrize("theta, half_width, points", [(1.0, (0.15, 0.3), (61, 121)),
                                                       (5.0, (0.2, 0.35), (61, 107))])
def test_edge_mass_equals_the_simulated_time_outside_the_box(theta, half_width, points):
    model = model_of("paper")
    solution = solve(Problem(model, theta), half_width=half_width, points_per_dim=points)
    box = np.array([axis[-1] for axis in solution.grid])
    assert np.allclose(box, half_width)
    outside = []
    simulate(model, theta, solution.policy, trials=2000, horizon=400, seed=21, burn_in=100,
             observe=lambda e, delta: outside.append(np.any(np.abs(e) > box, axis=1)))
    per_trial = np.mean(outside, axis=0)
    simulated = per_trial.mean()
    standard_error = per_trial.std(ddof=1) / np.sqrt(per_trial.size)
    assert standard_error < 0.02 * simulated  # 0.0084 and 0.011, each to about 1.2%
    # Measured: 0.877 and 0.86 of the simulation (see above); a 0.3 band leaves a 2.1x margin.
    assert 0.7 * simulated <= solution.edge_mass <= 1.1 * simulated
