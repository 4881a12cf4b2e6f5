"""Many loops on one channel (docs/model.md section 9): the budget solution, the bound, the schedulers."""
import math

import numpy as np
import pytest
import scipy.optimize

from tests.systems import paper_plant, scalar_plant
from workers.channel import (SCHEDULERS, THETA_RTOL, BudgetSolver, always_send_regulation, channel_values,
                             extended_voi, schedules)
from workers.model import Plant, derive
from workers.monte_carlo import seeds
from workers.monte_carlo._kernels import psd_sqrt
from workers.monte_carlo.laws import resolve
from workers.monte_carlo.time_domain import lost_coins, run_mismatch, standard_noise
from workers.problem import Problem
from workers.value_iteration import solve


def scalar(theta=1.0, loss=0.0) -> Problem:
    return Problem(derive(scalar_plant()), theta, loss=loss)


def stable_heavy(theta=1.0) -> Problem:
    """A stable scalar loop with a large weight: its e'We is often the largest, but it decays by itself."""
    return Problem(derive(Plant(A=0.5, B=1.0, C=1.0, W=0.2, V=0.01, Q=20.0, R=1.0)), theta)


def example() -> list:
    """The issue's three loops: the paper's plant, a scalar unstable plant, the paper's
    plant with three times the process noise."""
    paper = paper_plant()
    noisy = Plant(A=paper.A, B=paper.B, C=paper.C, W=3 * paper.W, V=paper.V, Q=paper.Q, R=paper.R)
    return [Problem(derive(plant), 1.0) for plant in (paper, scalar_plant(), noisy)]


def test_copies_share_the_budget_at_the_price_where_one_loop_sends_R_over_N():
    copies, budget = 3, 0.6
    solution = BudgetSolver([scalar()] * copies).solve(budget)
    # an independent root finder on one loop's own solves
    theta = scipy.optimize.brentq(lambda t: solve(scalar(t)).rate - budget / copies, 0.05, 20, xtol=1e-12)
    assert solution.theta == pytest.approx(theta, rel=THETA_RTOL)
    assert np.allclose(solution.rates, budget / copies, atol=1e-6)
    # the solver's rate may jump at theta: then the loop mixes its laws either side to meet R / N
    low, high = solve(scalar(theta * (1 - 1e-9))), solve(scalar(theta * (1 + 1e-9)))
    weight = 1.0 if low.rate == high.rate else (budget / copies - high.rate) / (low.rate - high.rate)
    regulation = weight * (low.J - low.theta * low.rate) + (1 - weight) * (high.J - high.theta * high.rate)
    assert solution.total == pytest.approx(copies * regulation, rel=1e-5)


@pytest.mark.parametrize("budget", [0.3, 0.9])
def test_the_rates_at_theta_star_sum_to_the_budget(budget):
    solution = BudgetSolver([scalar(), scalar(loss=0.2)]).solve(budget)
    assert abs(solution.rates.sum() - budget) <= 1e-6
    assert solution.total == pytest.approx(solution.dual, rel=1e-4)  # the dual bound, at theta*


def test_a_budget_of_every_loop_is_the_regulation_of_always_sending():
    lossless = BudgetSolver([scalar(), scalar()]).solve(2.0)
    assert lossless.theta == 0 and lossless.total == 0 and np.all(lossless.rates == 1)
    lossy = BudgetSolver([scalar(loss=0.3), scalar()]).solve(3.0)
    assert lossy.total == pytest.approx(always_send_regulation(scalar(loss=0.3))) and lossy.total > 0


def test_always_send_regulation_agrees_with_a_simulation():
    problems = [scalar(loss=0.3), Problem(derive(paper_plant()), 1.0, loss=0.2)]
    simulated = schedules(problems, {}, slots=[2], policies=["round_robin"], trials=40, horizon=2000, seed=3)
    expected = sum(always_send_regulation(p) for p in problems)
    assert np.all(simulated.rates == 1)
    assert abs(simulated.cost[0, 0] - expected) <= 3 * simulated.cost_se[0, 0]


def non_normal(loss=0.3) -> Problem:
    """A lossy plant whose A is not normal (A'A != AA'): H = loss (W + A'HA) differs from
    the transposed equation's solution here, where a diagonal A cannot tell them apart."""
    plant = Plant(A=[[1.2, 1.0], [0, 0.5]], B=[[0.1], [1.0]], C=np.eye(2), W=0.01 * np.eye(2),
                  V=0.01 * np.eye(2), Q=np.eye(2), R=1.0)
    return Problem(derive(plant), 1.0, loss=loss)


def test_always_send_regulation_on_a_non_normal_plant_is_the_series_and_the_simulation():
    problem = non_normal()
    A, weight, loss, Xi = problem.model.plant.A, problem.weight, problem.loss, problem.model.Xi
    assert not np.allclose(A.T @ A, A @ A.T)
    # tr(H Xi) with H = sum_k loss^(k+1) A'^k W A^k: the series, summed until its terms vanish
    series, term = 0.0, loss * weight
    while np.abs(term).max() > 1e-16:
        series += np.trace(term @ Xi)
        term = loss * A.T @ term @ A
    assert always_send_regulation(problem) == pytest.approx(series, rel=1e-10)
    simulated = schedules([problem], {}, slots=[1], policies=["round_robin"], trials=200, horizon=500, seed=5)
    assert abs(simulated.cost[0, 0] - series) <= 3 * simulated.cost_se[0, 0]


def round_robin_cost(problems, m, horizon) -> float:
    """The expected total regulation of round robin from e = 0, lossless, by the error's
    covariance step by step: loop i attempts at step k when (i - k m) mod N < m; its
    covariance is then Xi at the next step, else A P A' + Xi, and it pays tr(W P) when it
    does not attempt."""
    count, total = len(problems), 0.0
    for i, problem in enumerate(problems):
        A, Xi, weight = problem.model.plant.A, problem.model.Xi, problem.weight
        P = np.zeros_like(Xi)
        for k in range(horizon):
            sends = (i - k * m) % count < m
            total += 0.0 if sends else float(np.trace(weight @ P))
            P = Xi if sends else A @ P @ A.T + Xi
    return total / horizon


def test_round_robin_sends_m_loops_in_turn_at_the_cost_of_its_schedule():
    """Four loops on m = 2 slots: each sends every second step. A schedule that turns by
    one loop a step instead of m sends each loop two steps in a row, then waits two, at a
    higher cost and the same rates."""
    problems = [Problem(derive(Plant(A=a, B=1.0, C=1.0, W=0.01, V=0.01, Q=1.0, R=1.0)), 1.0)
                for a in (1.3, 1.1, 0.9, 1.2)]
    horizon = 300
    simulated = schedules(problems, {}, slots=[1, 2], policies=["round_robin"], trials=100, horizon=horizon, seed=4)
    assert np.allclose(simulated.rates[:, 0], np.array([[0.25], [0.5]]), atol=1 / horizon)
    for row, m in enumerate((1, 2)):
        expected = round_robin_cost(problems, m, horizon)
        assert abs(simulated.cost[row, 0] - expected) <= 3 * simulated.cost_se[row, 0], (m, expected)


def test_the_bound_is_built_from_each_solves_lower_end_of_its_bracket():
    """The dual bound holds for J* only when built from J_low: a loose tolerance widens the
    solves' brackets (7e-5 of J here) far beyond the gap between the bound and the budget's
    regulation, so J in its place would claim a bound above what the solves certify."""
    problems, options = [scalar(), scalar(loss=0.2)], {"tol": 1e-3, "method": "grid"}
    for budget in (0.3, 0.9):
        solution = BudgetSolver(problems, options).solve(budget)
        solves = [solve(problem.at(solution.theta), **options) for problem in problems]
        certified = sum(s.J_low for s in solves) - solution.theta * budget
        uncertified = sum(s.J for s in solves) - solution.theta * budget
        assert uncertified - certified > 1e-5 * uncertified  # the bracket is wide enough to tell
        assert solution.dual == pytest.approx(certified, rel=1e-7, abs=0)
        assert solution.dual <= solution.total


def test_a_loops_rate_at_theta_star_agrees_with_a_simulation_of_its_voi_law():
    solution = BudgetSolver([scalar(), scalar(loss=0.2)]).solve(0.5)
    for problem, law, rate in zip([scalar(), scalar(loss=0.2)], solution.solutions, solution.rates):
        problem = problem.at(solution.theta)
        root, trials, horizon = seeds.root(11), 100, 3000
        noise = standard_noise(root, 0, range(trials), horizon, 1)
        lost = lost_coins(root, 0, range(trials), horizon, problem.loss)
        sends, _ = run_mismatch(problem.model, problem.weight, resolve(law, problem.theta, problem.loss),
                                psd_sqrt(problem.model.Xi), noise, lost)
        per_trial = sends / horizon
        se = per_trial.std(ddof=1) / math.sqrt(trials)
        # the law's own rate; the budget's rate mixes it with the other side's across a jump
        assert abs(per_trial.mean() - law.rate) <= 3 * se + 5e-3  # 5e-3: the jumps of the solver's rate
        assert abs(law.rate - rate) <= abs(solution.jump) + 1e-6


def test_every_slot_is_used_and_a_lost_packet_uses_its_slot():
    problems = [scalar(loss=0.3), scalar(loss=0.3), stable_heavy()]
    bounds = {1: BudgetSolver(problems).solve(1.0)}
    simulated = schedules(problems, bounds, slots=[1, 3], policies=SCHEDULERS, trials=8, horizon=300, seed=1)
    assert np.allclose(simulated.rates[0].sum(axis=-1), 1.0)
    assert np.all(simulated.rates[1] == 1)


def test_voi_index_ranks_by_value_of_information_and_no_scheduler_beats_the_bound():
    # the stable loop's e'We is often the largest, but sending it is worth little
    problems = [scalar(), scalar(), stable_heavy()]
    bounds = {1: BudgetSolver(problems).solve(1.0)}
    simulated = schedules(problems, bounds, slots=[1], policies=SCHEDULERS, trials=20, horizon=1000, seed=2)
    for other in (1, 2):
        difference = simulated.per_trial[0, other] - simulated.per_trial[0, 0]  # common random numbers: paired
        assert difference.mean() > 3 * difference.std(ddof=1) / math.sqrt(difference.size)
    assert np.all(simulated.cost >= bounds[1].dual - 3 * simulated.cost_se)  # no scheduler beats the bound


def test_voi_beyond_the_grid_continues_the_solvers_tail():
    for problem in (scalar(), scalar(loss=0.3)):
        solution = solve(problem, method="grid")
        edge = float(solution.grid[0][-1])
        points = np.linspace(edge, 20 * edge, 400)[:, None]
        voi = extended_voi(solution, points)
        inside = np.isfinite(solution.value_of_information(points))
        assert np.all(np.isfinite(voi)) and not inside.all()
        last, first = np.flatnonzero(inside)[-1], np.flatnonzero(~inside)[0]
        step = voi[first + 1] - voi[first]  # the spline's last value and the tail's first agree
        assert abs(voi[first] - voi[last]) <= 3 * abs(step)


def test_channel_values_have_the_agreed_names_and_shapes():
    problems = [scalar(), scalar(loss=0.2), stable_heavy()]
    values = channel_values(problems, budgets=[0.5, 1.0, 4.0], slots=[1, 3], policies=("voi_index", "round_robin"),
                            trials=4, horizon=100, seed=0, solver_options={})
    shapes = {"channel_theta": (3,), "channel_regulation": (3,), "channel_rate": (3, 3),
              "channel_loop_regulation": (3, 3), "channel_bound": (2,), "channel_cost": (2, 2),
              "channel_cost_se": (2, 2), "channel_rates": (2, 2, 3)}
    assert {name: value.shape for name, value in values.items()} == shapes
    assert values["channel_theta"][2] == 0 and values["channel_bound"][1] == pytest.approx(
        always_send_regulation(problems[1]))
    assert np.allclose(values["channel_rate"].sum(axis=1)[:2], [0.5, 1.0], atol=1e-6)


def test_on_the_example_no_scheduler_is_below_the_bound_and_voi_index_is_the_best():
    """The issue's three loops on one slot: every scheduler at or above the bound, and
    voi_index below largest_error and round_robin, by paired differences on the common
    random numbers (some 4 and 50 standard errors here). m = 1 only: the bound of two
    slots solves the loops at theta* = 0.02, on grids that take some 30 s."""
    problems = example()
    bound = BudgetSolver(problems).solve(1.0)
    simulated = schedules(problems, {1: bound}, slots=[1], policies=SCHEDULERS, trials=30, horizon=600, seed=0)
    assert SCHEDULERS[0] == "voi_index"
    assert np.all(simulated.cost[0] >= bound.dual - 3 * simulated.cost_se[0])
    for other in (1, 2):
        difference = simulated.per_trial[0, other] - simulated.per_trial[0, 0]
        assert difference.mean() > 3 * difference.std(ddof=1) / math.sqrt(difference.size), SCHEDULERS[other]


def test_the_lossy_rate_is_continuous_in_theta():
    # a flat VoI at the centre node once counted as half a send, 3% of the rate at 0.208
    rates = [solve(scalar(theta, loss=0.2)).rate for theta in (0.207, 0.208, 0.209)]
    assert np.all(np.diff(rates) < 0) and np.all(np.abs(np.diff(rates)) < 1e-3)
