"""A scalar plant on a lossless link: ``solve`` by the threshold law's renewal equations
(workers/value_iteration/threshold.py), checked against what is computed another way:
the independent renewal reference, the grid solver on a fine grid, the envelope
theorem, a finer quadrature, and a simulation of the law."""
import functools
import math

import numpy as np
import pytest

from rate_reference import optimal_threshold, threshold_law
from workers.errors import ArgumentError
from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import _odd_points, solve
from workers.value_iteration import threshold

PLANTS = [(0.5, 1.0)] + [(a, W) for a in (0.9, 1.0, 1.2, -0.9) for W in (0.1, 1.0)]
THETAS = (0.05, 0.5, 2.0, 5.0, 20.0)


def problem_of(a: float, W: float, theta: float, delay: str = "one-step") -> Problem:
    return Problem(derive(Plant(A=a, B=1.0, C=1.0, W=W, V=1.0, Q=1.0, R=1.0)), theta, delay)


def law_of(problem: Problem) -> tuple:
    """(a, M, std of xi) in units of e."""
    return (float(problem.model.plant.A[0, 0]), float(problem.weight[0, 0]),
            math.sqrt(float(problem.model.Xi[0, 0])))


@functools.cache
def threshold_solutions() -> tuple:
    """(problem, solution) of every (plant, theta) of PLANTS x THETAS whose solve takes the threshold law."""
    solved = [(problem, solve(problem)) for problem in
              (problem_of(a, W, theta) for a, W in PLANTS for theta in THETAS)]
    return tuple((problem, solution) for problem, solution in solved if solution.method == threshold.METHOD)


def edge_of(problem: Problem, solution) -> float:
    """The threshold k in units of e: e'Me = eta at |e| = k."""
    return math.sqrt(solution.eta_low / float(problem.weight[0, 0]))


def test_the_scalar_lossless_solves_take_the_threshold_law_but_where_it_almost_never_sends():
    taken = threshold_solutions()
    assert len(taken) >= len(PLANTS) * len(THETAS) - 4
    for problem, solution in taken:
        assert solution.rate >= 1e-7 and solution.edge_mass == 0.0 and solution.resolved and solution.converged
        assert solution.eta_low == solution.eta_high
    # a = 0.5, W = 1, theta = 2: the law sends once in 6e11 steps, beyond what doubles resolve of E L(xi)
    rare = solve(problem_of(0.5, 1.0, 2.0))
    assert rare.method != threshold.METHOD and rare.rate < 1e-7


def test_the_threshold_law_s_cost_and_rate_are_the_independent_renewal_reference_s():
    for problem, solution in threshold_solutions():
        a, M, std = law_of(problem)
        rate, regulation = threshold_law(a, M, std, edge_of(problem, solution))
        assert solution.rate == pytest.approx(rate, rel=1e-9)
        assert solution.regulation == pytest.approx(regulation, rel=1e-8, abs=1e-12)
        assert solution.J == pytest.approx(problem.theta * rate + regulation, rel=1e-10)


@pytest.mark.parametrize("a, W, theta", [(0.9, 1.0, 2.0), (1.2, 0.1, 0.5), (1.0, 1.0, 20.0), (-0.9, 0.1, 5.0)])
def test_the_threshold_is_the_best_symmetric_threshold(a, W, theta):
    problem = problem_of(a, W, theta)
    solution = solve(problem)
    k, _, _, cost = optimal_threshold(*law_of(problem), theta, tol=1e-10)
    assert edge_of(problem, solution) == pytest.approx(k, rel=1e-6)
    assert solution.J == pytest.approx(cost, rel=1e-11)
    a, M, std = law_of(problem)
    for moved in (0.99, 1.01):  # no threshold nearby costs less
        rate, regulation = threshold_law(a, M, std, moved * edge_of(problem, solution))
        assert theta * rate + regulation > solution.J


@pytest.mark.parametrize("a, W, theta", [(0.9, 1.0, 2.0), (1.2, 1.0, 0.5), (1.0, 0.1, 5.0), (0.5, 1.0, 0.05)])
def test_the_threshold_solve_is_the_grid_solver_s_on_a_fine_grid(a, W, theta):
    problem = problem_of(a, W, theta)
    solution = solve(problem)
    grid = solve(problem, half_width=1.5 * solution.half_width[0], points_per_dim=_odd_points(1.5 * solution.box[0], 0.05))
    assert solution.J == pytest.approx(grid.J, rel=2e-6)
    assert solution.rate == pytest.approx(grid.rate, rel=2e-6)
    assert solution.eta_low == pytest.approx(grid.eta_low, rel=1e-5)
    e = np.linspace(-0.9, 0.9, 37)[:, None] * grid.half_width[0]
    assert np.max(np.abs(solution.expected_h(e) - grid.expected_h(e))) <= 2e-6 * theta


def test_the_rate_is_the_derivative_of_J_in_theta():
    for a, W, theta in [(0.9, 1.0, 2.0), (1.2, 0.1, 0.5), (-0.9, 1.0, 5.0), (1.0, 1.0, 0.05)]:
        step = 1e-4 * theta
        above, below = solve(problem_of(a, W, theta + step)), solve(problem_of(a, W, theta - step))
        assert solve(problem_of(a, W, theta)).rate == pytest.approx((above.J - below.J) / (2 * step), rel=1e-7)


def test_the_quadrature_converges_and_its_bracket_holds_a_four_times_finer_rule_s_J():
    for problem, solution in threshold_solutions():
        a, M, std = law_of(problem)  # in z = e / std: the noise N(0, 1), the weight M std^2
        renewal = threshold._Renewal(a, M * std**2, problem.theta, [edge_of(problem, solution) / std],
                                     orders=[2 * threshold.ORDER], panel=threshold.PANEL / 2)
        J, rate = float(renewal.J[0]), float(renewal.rate[0])
        assert solution.J == pytest.approx(J, rel=1e-11) and solution.rate == pytest.approx(rate, rel=1e-10)
        assert solution.J_low <= J <= solution.J_high


def test_h_meets_theta_where_voi_changes_sign_and_the_law_sends_beyond():
    rng = np.random.default_rng(3)
    for problem, solution in threshold_solutions():
        k = edge_of(problem, solution)
        theta = problem.theta
        voi = solution.value_of_information(np.array([[k * (1 - 1e-6)], [k], [k * (1 + 1e-6)], [-k]]))
        assert voi[0] < 0 < voi[2] and abs(voi[1]) <= 1e-9 * theta and abs(voi[3]) <= 1e-9 * theta
        h = solution.h
        e = solution.grid[0]
        assert np.array_equal(h, h[::-1]) or np.max(np.abs(h - h[::-1])) <= 1e-12 * theta
        assert np.all(h[np.abs(e) >= k] == theta) and np.all(h[np.abs(e) < k] < theta)
        points = rng.normal(0.0, 2 * k, size=(200, 1))
        sends = solution.policy(points)
        assert np.array_equal(sends, np.abs(points[:, 0]) >= k)
        assert np.array_equal(sends, solution.value_of_information(points) >= 0)
        assert 20 <= sends.sum() <= 180


def test_the_delay_none_weights_sigma():
    for a, W, theta in [(0.9, 1.0, 2.0), (1.2, 0.1, 0.5)]:
        problem = problem_of(a, W, theta, delay="none")
        solution = solve(problem)
        assert solution.method == threshold.METHOD
        rate, regulation = threshold_law(*law_of(problem), edge_of(problem, solution))
        assert solution.J == pytest.approx(theta * rate + regulation, rel=1e-10)
        assert solution.J != pytest.approx(solve(problem_of(a, W, theta)).J, rel=1e-3)


def test_the_threshold_law_simulated_costs_J():
    problem = problem_of(0.9, 1.0, 2.0)
    solution = solve(problem)
    a, M, std = law_of(problem)
    k = edge_of(problem, solution)
    rng = np.random.default_rng(11)
    chains, steps, burn = 4000, 400, 50
    e = np.zeros(chains)
    costs = np.zeros(chains)
    for step in range(steps):
        send = np.abs(e) >= k
        cost = np.where(send, problem.theta, M * e * e)
        if step >= burn:
            costs += cost
        e = np.where(send, 0.0, a * e) + rng.normal(0.0, std, chains)
    per_chain = costs / (steps - burn)
    se = per_chain.std(ddof=1) / math.sqrt(chains)
    assert abs(per_chain.mean() - solution.J) <= 4 * se
    assert se <= 0.01 * solution.J


def test_the_grid_method_is_value_iteration_and_another_method_is_refused_naming_the_field():
    problem = problem_of(0.9, 1.0, 2.0)
    grid = solve(problem, method="grid")
    assert grid.method != threshold.METHOD and grid.edge_mass > 0 and grid.box_rounds >= 1
    assert grid.J == pytest.approx(solve(problem).J, rel=1e-4)
    with pytest.raises(ArgumentError, match=r"^method: must be 'auto' or 'grid', got 'dense'"):
        solve(problem, method="dense")


def test_a_grid_given_or_a_lossy_link_is_solved_on_the_grid():
    problem = problem_of(0.9, 1.0, 2.0)
    assert solve(problem, points_per_dim=101).method != threshold.METHOD
    assert solve(problem, half_width=6.0).method != threshold.METHOD
    assert solve(Problem(problem.model, 2.0, loss=0.2)).method != threshold.METHOD


def test_the_always_send_limit_and_a_tiny_no_send_interval_are_solved_exactly():
    """theta 1e-300 (the law sends at every step) and a = 2.2 at theta 1e-5 (a no-send
    interval 5e-6 sd wide, which no grid resolves): J against the renewal reference."""
    for problem in (problem_of(0.9, 1.0, 1e-300), problem_of(2.2, 1.0, 1e-5)):
        solution = solve(problem)
        assert solution.method == threshold.METHOD and solution.resolved
        rate, regulation = threshold_law(*law_of(problem), edge_of(problem, solution))
        assert solution.J == pytest.approx(problem.theta * rate + regulation, rel=1e-10)
        assert solution.J <= problem.theta
    assert solve(problem_of(0.9, 1.0, 1e-300)).J == pytest.approx(1e-300, rel=1e-12)


def test_policy_and_voi_keep_the_points_leading_axes():
    solution = solve(problem_of(0.9, 1.0, 2.0))
    e = np.asfortranarray(np.linspace(-4.0, 4.0, 12).reshape(3, 4, 1))
    assert solution.policy(e).shape == (3, 4) and solution.value_of_information(e).shape == (3, 4)
    assert solution.expected_h(e).shape == (3, 4)
    assert np.array_equal(solution.policy(e).ravel(), solution.policy(e.reshape(12, 1)))


def test_a_bracket_wider_than_tol_halves_the_panels_until_it_is_within_it():
    """The unstable a = 2 at 100 times its noise's cost: J near 5000, and the coarser rule's
    difference on panels of 2 sd (5e-10 of J) is over tol 1e-9. Halved panels bring the
    bracket within it, at the same J to the coarse bracket's width."""
    from workers.value_iteration.solution import price_scale

    problem = problem_of(2.0, 1.0, 1.0)
    problem = Problem(problem.model, 100 * price_scale(problem))
    loose = solve(problem, tol=1e-3)
    tight = solve(problem)
    assert loose.converged and loose.J_high - loose.J_low > 1e-9  # the case has teeth
    assert tight.converged and tight.J_high - tight.J_low < 1e-9 and tight.iterations > loose.iterations
    assert tight.J_low >= loose.J_low and tight.J_high <= loose.J_high
    rate, regulation = threshold_law(*law_of(problem), edge_of(problem, tight))
    assert tight.J == pytest.approx(problem.theta * rate + regulation, rel=1e-12)
