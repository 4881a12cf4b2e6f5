"""Issue 26: what the solver says of a plant it cannot resolve. The always-send limit
(J* = theta exactly), a box whose rounds end before edge_mass is negligible (not
``resolved``), and the bracket's meaning in the dataset."""
import math

import numpy as np
import pytest

import workers.value_iteration as value_iteration
from systems import model_of, scalar_plant
from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import solve


def _plant(n: int, noise: float) -> Plant:
    """A stable, coupled plant of n states with noise W = V = noise I."""
    A = 0.8 * np.eye(n) + 0.05 * np.eye(n, k=1)
    return Plant(A=A, B=np.eye(n), C=np.eye(n), W=noise * np.eye(n), V=noise * np.eye(n), Q=np.eye(n), R=np.eye(n))


@pytest.mark.parametrize("n, noise, theta", [(1, 1e99, 1.0), (1, 1.0, 1e-300), (2, 1e99, 1.0), (2, 1.0, 1e-300),
                                             (3, 1e99, 1.0)])
def test_the_always_send_limit_gives_J_theta_exactly(n, noise, theta):
    """Where sending always is the only sensible law (a no-send region far inside one cell
    around e = 0), J* = theta to rounding. The grid's law waits at the node e = 0, and the
    trapezoid rule took that dip over its whole cell: J* was theta (1 - 4e-4), (1 - 7e-4),
    (1 - 1e-3) in 1-D, 2-D, 3-D, with J_low = J_high; the isolated node's correction
    integrates its region instead."""
    solution = solve(Problem(derive(_plant(n, noise)), theta), method="grid")
    assert solution.J == pytest.approx(theta, rel=1e-12)
    assert solution.J_low <= solution.J <= solution.J_high <= theta * (1 + 1e-12)
    assert not solution.resolved  # the region holds no node but e = 0 at the finest spacing allowed


def test_a_box_whose_rounds_end_before_its_edge_mass_is_negligible_is_not_resolved(monkeypatch):
    """The automatic box grows until edge_mass * theta <= 1e-6 J*, or its rounds run out;
    then the cell says so (``resolved`` False), though no memory limit capped it. Before,
    only a box the memory limit capped was unresolved."""
    model, theta = derive(scalar_plant()), 1.0
    assert solve(Problem(model, theta), method="grid").resolved
    monkeypatch.setattr(value_iteration.solver, "_EDGE_TOLERANCE", -1.0)  # no box is ever enough
    solution = solve(Problem(model, theta), method="grid")
    assert solution.box_rounds > 6 and not solution.resolved


def test_the_dataset_says_the_bracket_is_the_grid_problem_s():
    from storage.names import CELL_FLAGS, CELL_SCALARS

    for name in ("J_low", "J_high"):
        assert "grid problem's J*" in CELL_SCALARS[name] and "vi_resolved" in CELL_SCALARS[name]
    assert "edge_mass" in CELL_FLAGS["vi_resolved"]


def _no_reach_limit(monkeypatch):
    """The output grid as before: A applied to the box, however far."""
    monkeypatch.setattr(value_iteration._Coordinates, "kernel_reach",
                        property(lambda self: np.full(self.reachable_dim, np.inf)))


def test_an_output_grid_ends_where_the_smoothing_stops_with_the_same_J(monkeypatch):
    """A 2-state plant whose noise spans 1e-4 to 1e1 (tests/random_plants.py, 2-D #3):
    A_white has entries up to 84, so A carried the box about 80 times beyond itself and the
    output grid covered it: on 31 x 31 nodes 2945 x 2353 outputs, 394 MB at the peak and
    189 s. Beyond the box and the kernel's 9 sd F = h_out, so the grid ends there (51 x 55,
    0.7 MB, 0.8 s) with the same J* (1e-15 apart), E h and VoI, also at points beyond it."""
    from random_plants import random_plants
    from test_value_iteration import _peak_bytes

    model = derive(random_plants(2, 4)[3].plant)
    theta = 0.5 * float(np.trace(model.M @ model.Xi))
    solution, peak = _peak_bytes(lambda: solve(Problem(model, theta), points_per_dim=(31, 31)))
    op = solution._operator
    assert op.out_shape[0] < 3 * op.shape[0] and op.out_shape[1] < 3 * op.shape[1]
    assert peak <= value_iteration.memory_estimate(op.shape, op.out_shape, op.spacing) <= 1.6 * peak + 2**20
    e = np.array([[3.0, 1.0], [30.0, -20.0], [0.3, 0.2]])  # the second's Ae lies beyond the output grid
    _no_reach_limit(monkeypatch)
    full = solve(Problem(model, theta), points_per_dim=(7, 7), half_width=solution.half_width)
    monkeypatch.undo()
    clipped_small = solve(Problem(model, theta), points_per_dim=(7, 7), half_width=solution.half_width)
    assert full._operator.out_shape[0] > 5 * clipped_small._operator.out_shape[0]
    assert clipped_small.J == pytest.approx(full.J, rel=1e-12)
    np.testing.assert_allclose(clipped_small.expected_h(e), full.expected_h(e), rtol=1e-10)
    np.testing.assert_allclose(clipped_small.value_of_information(e), full.value_of_information(e), rtol=1e-10)
    assert np.all(np.isfinite(solution.expected_h(e)))


def _system(plant, label="plant") -> dict:
    return {"label": label, **{name: np.atleast_2d(getattr(plant, name)).tolist()
                               for name in ("A", "B", "C", "W", "V", "Q", "R")}}


def test_a_refusal_for_memory_is_the_same_sentence_in_the_library_and_the_sweep_file_and_its_advice_fits():
    """A 4-state plant whose noise spans 1e-4 to 1e1 (tests/random_plants.py, 4-D #9) at
    theta 35: the library refused with its pilot's grid and the sweep file with its least
    grid, two figures; now both say the least grid's, and the theta they advise is one
    the sweep file takes."""
    from random_plants import random_plants
    from service.sweepfile import load_spec
    from service.sweepfile.faults import SpecError
    from workers.value_iteration import GridTooLargeError, least_grid

    plant = random_plants(4, 10)[9].plant
    model, theta = derive(plant), 35.0
    with pytest.raises(GridTooLargeError) as library:
        solve(Problem(model, theta))
    with pytest.raises(SpecError) as sweep_file:
        load_spec({"name": "ill", "systems": [_system(plant)], "theta": [theta]})
    [fault] = sweep_file.value.faults
    assert fault.reason == f"system 'plant' at theta 35: {library.value}"
    least = least_grid(model, theta)
    assert "try theta <= " in str(library.value) and least.fitting_theta < theta
    fitting = least_grid(model, least.fitting_theta)
    assert fitting.bytes <= 2**30 < least_grid(model, 1.05 * least.fitting_theta).bytes
    load_spec({"name": "ill", "systems": [_system(plant)], "theta": [least.fitting_theta]})  # taken


def test_the_advised_theta_and_half_width_solve_within_the_limit():
    """The paper's plant at theta 5 under 0.95 of its least grid's figure: refused, and
    solved at the theta, or the half_width, the refusal advises, within that limit."""
    from workers.value_iteration import least_grid

    paper = model_of("paper")
    limit = int(0.95 * least_grid(paper, 5.0).bytes)
    least = least_grid(paper, 5.0, max_memory=limit)
    assert math.isfinite(least.fitting_theta) and math.isfinite(least.fitting_half_width)
    for options in ({"theta": least.fitting_theta}, {"theta": 5.0, "half_width": least.fitting_half_width}):
        options = dict(options)
        solution = solve(Problem(paper, options.pop("theta")), max_memory=limit, **options)
        assert math.isfinite(solution.J) and solution.converged


def test_the_automatic_grid_keeps_within_MAX_POINTS_even_beyond_twice_the_automatic_spacing(monkeypatch):
    """With MAX_POINTS[2] = 100 the paper's plant's box at twice the automatic spacing has
    17 x 17 = 289 nodes: the grid overshot it. Now it is coarsened further, and says it is
    not resolved."""
    monkeypatch.setitem(value_iteration.MAX_POINTS, 2, 100)
    solution = solve(Problem(model_of("paper"), 1.0))
    assert math.prod(solution.points_per_dim) <= 100
    assert not solution.resolved and math.isfinite(solution.J)


def test_voi_sweep_solve_says_whether_each_cell_is_resolved(tmp_path, capsys):
    """The CLI's table has a ``res`` column and its JSON records a ``resolved`` field: the
    2-state plant at theta 1 is resolved, at theta 1e-300 (the always-send limit) it is not
    (a scalar plant on a lossless link is solved exactly at any theta: test_threshold.py)."""
    import json

    from service.cli import main

    sweep = tmp_path / "sweep.json"
    sweep.write_text(json.dumps({"name": "res", "theta": [1e-300, 1.0], "systems": [
        {"label": "pair", "A": [[0.9, 0.0], [0.0, 0.8]], "B": [[1.0], [1.0]], "C": [[1.0, 0.0], [0.0, 1.0]],
         "W": [[1.0, 0.0], [0.0, 1.0]], "V": [[1.0, 0.0], [0.0, 1.0]], "Q": [[1.0, 0.0], [0.0, 1.0]], "R": [[1.0]]}]}))
    assert not main(["solve", "--quiet", str(sweep)])
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[8] == "res" and [line.split()[7] for line in table[1:]] == ["NO", "yes"]
    assert not main(["solve", "--quiet", "--json", str(sweep)])
    assert [record["resolved"] for record in json.loads(capsys.readouterr().out)] == [False, True]


@pytest.mark.slow  # a 25 x 35 x 49 x 41 correlated 4-D solve and its simulation: 16 min under load 20
def test_the_batch_reactor_at_a_tenth_of_the_noise_is_solved_and_simulates_to_its_J():
    """The batch reactor (Walsh and Ye, h = 0.05, C = Q = R = I) with W = V = 1e-3 I at
    theta 0.1 crashed in the FFT's slab placement (81 nodes, 80 places: commit "grid_maps:
    the correlated smoothing's circular length fits..."). Measured (loaded machine): three
    box rounds, the last 25 x 35 x 49 x 41 nodes on a box of +-6.5, 8.9, 13, 11 sd at
    0.52-0.55 sd (0.5 wanted), resolved, edge_mass 2.6e-8, J* 0.0352849, simulated
    0.0353001 +- 5.4e-5 (0.28 se) over 200 x 2000 steps."""
    from references import batch_reactor_plant, simulated_cost

    model = derive(batch_reactor_plant(noise=1e-3))
    solution = solve(Problem(model, 0.1))
    assert solution.converged and solution.reachable_dim == 4 and math.isfinite(solution.J)
    assert solution.J_low <= solution.J <= solution.J_high
    mean, se = simulated_cost(model, 0.1, solution.policy, trials=200, horizon=2000, seed=17)
    assert abs(mean - solution.J) <= 3.5 * se, (mean, se, solution.J)
