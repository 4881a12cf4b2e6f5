"""The value-iteration solver against the claims of docs/model.md sections 3-4.

The Monte Carlo and dense reference solvers here are written from docs/model.md alone,
independent of the code under test.
"""
import math

import numpy as np
import pytest
import scipy.optimize
import scipy.stats
from scipy.interpolate import RegularGridInterpolator

from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import GridTooLargeError, SingularNoiseError, solve

from references import dense_scalar_reference, simulate
from systems import PLANTS, model_of, paper_plant


@pytest.fixture(scope="module")
def paper():
    return model_of("paper")


@pytest.fixture(scope="module")
def paper_solutions(paper):
    return {theta: solve(Problem(paper, theta)) for theta in (0.2, 1.0, 5.0)}


# --- convergence and the bracket -------------------------------------------------


@pytest.mark.parametrize("theta", [0.2, 1.0, 5.0])
def test_converged_bracket_is_no_wider_than_the_tolerance(paper_solutions, theta):
    # Whether the bracket holds J* is checked against a dense reference in
    # test_dense_references.py (J is the centre node's value, inside it by construction).
    solution = paper_solutions[theta]
    assert solution.converged
    assert solution.J_high - solution.J_low <= solution.tol


def test_iteration_stops_at_max_iter_without_converging(paper):
    solution = solve(Problem(paper, 1.0), max_iter=3, half_width=0.3, points_per_dim=41)
    assert solution.iterations == 3
    assert not solution.converged
    assert solution.J_high - solution.J_low > solution.tol
    assert np.isfinite(solution.J)


def test_looser_tolerance_takes_fewer_iterations_and_its_bracket_holds_the_tight_J(paper, paper_solutions):
    loose = solve(Problem(paper, 1.0), tol=1e-4)
    tight = paper_solutions[1.0]
    assert loose.iterations < tight.iterations
    assert loose.J_low - 1e-12 <= tight.J <= loose.J_high + 1e-12


@pytest.mark.parametrize("tol", [1e-4, 1e-6])
def test_a_1_d_solve_at_a_loose_tol_is_one_grid_within_half_the_tol_of_the_default(monkeypatch, tol):
    """1-D at tol 1e-6 or looser (``_FINE_PILOT_TOL``) the pilot runs on the automatic spacing
    and is the final grid: one grid a solve, not two or three. Measured over 80 plants (a
    0.5-1.2, W 1 and 0.1, theta 0.05-20, lossless and at loss 0.3): J within 0.40 tol of the
    default solve's at 1e-4, 0.31 at 1e-5, 0.34 at 1e-6 (the default's two grids: 0.44, 0.30
    and 0.31); here a = 0.5, 0.9 and the walk at theta 0.5, 2 and 5, within 0.17 tol (at a =
    0.5 from theta 2 the stationary extent would cut the box, and another grid be solved)."""
    from workers.value_iteration import solver

    grids = []
    inner = solver._Truncation

    def recorded(*args, **kwargs):
        grids.append(args[3])
        return inner(*args, **kwargs)

    for a in (0.5, 0.9, 1.0):
        model = derive(Plant(A=a, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0))
        for theta in (0.5, 2.0, 5.0):
            exact = solve(Problem(model, theta), method="grid").J
            grids.clear()
            monkeypatch.setattr(solver, "_Truncation", recorded)
            J = solve(Problem(model, theta), tol=tol, method="grid").J
            monkeypatch.undo()
            assert len(grids) == 1, grids
            assert abs(J - exact) <= 0.5 * tol


# --- invariants of the solution -------------------------------------------------


@pytest.mark.parametrize("theta", [0.2, 1.0, 5.0])
def test_h_is_symmetric(paper_solutions, theta):
    solution = paper_solutions[theta]
    assert np.allclose(solution.h, solution.h[::-1, ::-1], rtol=0, atol=1e-12 * theta)  # measured 4.4e-15


def test_voi_is_symmetric_for_a_coupled_system():
    model = model_of("coupled")
    solution = solve(Problem(model, 0.5))
    e = np.random.default_rng(1).normal(scale=0.1, size=(500, 2))
    inside = solution._operator.inside(e)
    assert inside.sum() > 400
    voi = solution.value_of_information(e[inside])
    assert np.allclose(voi, solution.value_of_information(-e[inside]), atol=1e-9)


@pytest.mark.parametrize("theta", [0.2, 1.0, 5.0])
def test_h_is_nonnegative_and_the_grid_holds_both_decisions(paper_solutions, theta):
    # h <= theta, and h = theta where sending, is how on_grid builds h; h itself is
    # checked against a dense reference in test_dense_references.py.
    solution = paper_solutions[theta]
    assert solution.h.min() >= -1e-9 * theta
    sending = solution.voi >= 0
    assert sending.any() and (~sending).any()


@pytest.mark.parametrize("theta", [0.2, 1.0, 5.0])
def test_J_equals_expected_h_of_xi(paper, paper_solutions, theta):
    """J* = E h(xi), by Gauss-Hermite quadrature of the stored grid h (not the solver's own sum)."""
    solution = paper_solutions[theta]
    interpolate = RegularGridInterpolator(
        solution.grid, solution.h, method="cubic", bounds_error=False, fill_value=theta
    )
    nodes, weights = np.polynomial.hermite_e.hermegauss(60)
    std = np.sqrt(np.diag(paper.Xi))  # the paper's Xi is diagonal
    points = np.stack(np.meshgrid(nodes * std[0], nodes * std[1], indexing="ij"), axis=-1)
    expected = np.sum(np.outer(weights, weights) * interpolate(points)) / (2 * np.pi)
    assert expected == pytest.approx(solution.J, rel=1.5e-3)  # cubic interpolation across the kink


def test_J_is_at_most_theta_nondecreasing_and_concave_in_theta(paper):
    thetas = np.linspace(0.5, 3.0, 6)
    J = np.array([solve(Problem(paper, theta)).J for theta in thetas])
    assert np.all(J <= thetas)
    assert np.all(np.diff(J) > 0)
    slopes = np.diff(J) / np.diff(thetas)
    assert np.all(np.diff(slopes) < 1e-4)


def test_policy_sends_outside_the_grid(paper_solutions):
    solution = paper_solutions[1.0]
    far = np.array([[10.0, 0.0], [0.0, -10.0], [3.0, 3.0]])
    assert solution.policy(far).all()
    assert not solution.policy(np.zeros(2))
    assert solution.policy(np.zeros((4, 3, 2))).shape == (4, 3)


def test_policy_on_the_grid_matches_stored_voi(paper_solutions):
    solution = paper_solutions[1.0]
    mesh = np.stack(np.meshgrid(*solution.grid, indexing="ij"), axis=-1)
    assert np.array_equal(solution.policy(mesh), solution.voi >= 0)


def test_edge_mass_of_the_automatic_box_is_negligible(paper_solutions):
    for theta, solution in paper_solutions.items():
        assert 0 <= solution.edge_mass * theta <= 1e-6 * solution.J


def test_edge_mass_is_large_when_the_box_is_too_small(paper):
    solution = solve(Problem(paper, 1.0), half_width=0.07, points_per_dim=21)
    assert solution.edge_mass > 0.05


# --- accuracy ---------------------------------------------------------------------


@pytest.mark.parametrize("theta", [0.2, 1.0, 5.0])
def test_refinement_doubling_points_or_growing_box_moves_J_less_than_1e4(paper, paper_solutions, theta):
    automatic = paper_solutions[theta]
    widths = np.asarray(automatic.half_width)
    finer = solve(Problem(paper, theta), half_width=widths,
                  points_per_dim=[2 * k - 1 for k in automatic.points_per_dim])
    larger = solve(
        Problem(paper, theta), half_width=1.5 * widths,
        points_per_dim=[2 * int(1.5 * (k - 1) / 2) + 1 for k in automatic.points_per_dim],
    )
    assert finer.J == pytest.approx(automatic.J, rel=1e-4)
    assert larger.J == pytest.approx(automatic.J, rel=1e-4)


def test_grid_refinement_converges(paper):
    """The error against a fine grid falls as the spacing shrinks."""
    widths = 0.6
    J = {k: solve(Problem(paper, 1.0), half_width=widths, points_per_dim=k).J for k in (31, 61, 121, 241)}
    errors = [abs(J[k] - J[241]) for k in (31, 61)]
    assert errors[1] < errors[0] / 8  # measured: 9.0e-3 then 3.8e-4 relative, 24 times less
    assert abs(J[121] - J[241]) < 1.5e-5 * J[241]  # measured 4.2e-6


@pytest.mark.parametrize("theta", [0.2, 1.0, 5.0])
def test_J_agrees_with_time_domain_monte_carlo_of_its_own_policy(paper, paper_solutions, theta):
    solution = paper_solutions[theta]
    costs = simulate(paper, theta, solution.policy, trials=400, horizon=1500, seed=11, burn_in=50)
    standard_error = costs.std(ddof=1) / math.sqrt(costs.size)
    assert abs(costs.mean() - solution.J) < 3 * standard_error
    assert standard_error < 0.01 * solution.J  # the check has teeth


def test_delay_free_variant_agrees_with_monte_carlo_and_costs_less(paper, paper_solutions):
    solution = solve(Problem(paper, 1.0, delay="none"))
    costs = simulate(paper, 1.0, solution.policy, trials=400, horizon=1500, seed=12, delay="none", burn_in=50)
    standard_error = costs.std(ddof=1) / math.sqrt(costs.size)
    assert abs(costs.mean() - solution.J) < 3 * standard_error
    # The paper's A is unstable, so M = A'Sigma A weighs waiting more than Sigma does.
    assert solution.J < 0.95 * paper_solutions[1.0].J  # measured: 0.87 times


def test_voi_law_does_not_lose_to_the_best_quadratic_threshold(paper, paper_solutions):
    """With common random numbers, J(voi) <= min_eta J(quadratic, eta) + 3 standard errors."""
    theta = 1.0
    solution = paper_solutions[theta]
    etas = np.linspace(0.2, 0.8, 13)
    trials, horizon = 300, 1000

    def weight_of(e):
        return np.einsum("...i,ij,...j->...", e, paper.M, e)

    rules = [solution.policy] + [lambda e, eta=eta: weight_of(e) >= eta for eta in etas]
    costs = np.array([simulate(paper, theta, rule, trials=trials, horizon=horizon, seed=5) for rule in rules])
    best = 1 + int(np.argmin(costs[1:].mean(axis=1)))
    difference = costs[0] - costs[best]
    standard_error = difference.std(ddof=1) / math.sqrt(trials)
    assert difference.mean() < 3 * standard_error
    assert 1 < best < len(etas)  # the search range brackets the best threshold


def test_scalar_J_matches_a_dense_fine_grid_solver():
    """For n = 1 a dense, nearest-cell MDP on 4001 cells is an independent reference."""
    model = model_of("scalar")
    theta = 1.0
    solution = solve(Problem(model, theta))
    J, _ = dense_scalar_reference(model.plant.A.item(), model.M.item(), math.sqrt(model.Xi.item()), theta,
                                  cells=2001)
    assert solution.J == pytest.approx(J, rel=1e-4)


# --- structure --------------------------------------------------------------------


def test_scalar_eta_interval_is_a_point_at_the_dense_references_boundary():
    """In 1-D the send boundary is two points +-e*, so eta_low = eta_high = M e*^2.

    e* is located independently: the root of the dense reference's own VoI.
    """
    model = model_of("scalar")
    theta = 1.0
    solution = solve(Problem(model, theta))
    assert solution.eta_low <= solution.eta_high
    assert solution.eta_high - solution.eta_low <= 1e-9 * solution.eta_high
    weight, std = model.M.item(), math.sqrt(model.Xi.item())
    _, voi = dense_scalar_reference(model.plant.A.item(), weight, std, theta, cells=2001)
    boundary = scipy.optimize.brentq(lambda e: voi(e).item(), 0.1 * std, 10 * std, xtol=1e-12)
    assert solution.eta_low == pytest.approx(weight * boundary**2, rel=2e-3)


def boundary_radius(solution, direction):
    """s > 0 with VoI(s direction) = 0 (brentq on the continuous VoI), NaN when VoI stays
    negative up to the edge of the box."""
    limit = 0.999 / np.max(np.abs(direction) / np.asarray(solution.half_width))
    along = lambda s: solution.value_of_information(s * direction).item()  # noqa: E731
    if along(limit) < 0:
        return math.nan
    return scipy.optimize.brentq(along, 1e-9, limit, xtol=1e-14)


def extremes_over_rays(score, rays=360):
    """The least and the largest of score(angle) over [0, pi) (VoI(-e) = VoI(e)): over
    ``rays`` angles, each extreme then refined by bounded minimization between the
    neighbours of its ray."""
    angles = np.linspace(0, np.pi, rays, endpoint=False)
    values = np.array([score(angle) for angle in angles])
    extremes = []
    for sign in (1.0, -1.0):
        best = int(np.nanargmin(sign * values))
        refined = scipy.optimize.minimize_scalar(
            lambda angle: sign * score(angle), method="bounded", options={"xatol": 1e-12},
            bounds=(angles[best] - np.pi / rays, angles[best] + np.pi / rays))
        extremes.append(sign * min(sign * values[best], refined.fun))
    return tuple(extremes)


def direction(angle):
    return np.array([np.cos(angle), np.sin(angle)])


@pytest.mark.parametrize("theta", [0.2, 1.0])
def test_paper_eta_interval_is_the_range_of_e_M_e_on_the_voi_boundary(paper, paper_solutions, theta):
    """[eta_low, eta_high] against the extremes of e'Me along the boundary, found along
    360 rays (brentq on VoI) and refined between rays.

    Measured: eta_low to 2e-13, eta_high to 8.6e-7 and 1.0e-5 (theta = 0.2, 1). Without
    the search on the 8 times finer lattice, eta_high is 1.6e-4 and 6.6e-4 low.
    """
    solution = paper_solutions[theta]

    def eta(angle):
        return boundary_radius(solution, direction(angle)) ** 2 * direction(angle) @ paper.M @ direction(angle)

    eta_low, eta_high = extremes_over_rays(eta)
    assert solution.eta_low <= solution.eta_high
    assert solution.eta_low == pytest.approx(eta_low, rel=5e-5)
    assert solution.eta_high == pytest.approx(eta_high, rel=5e-5)


NARROW_THETA = 0.02
"""For the paper's plant, a theta at which the no-send region is 0.38 noise sd across at
its narrowest: the resolving rule (RESOLVE), not the noise (AUTO_SPACING), sets the spacing."""


def test_a_narrow_no_send_region_sets_the_spacing_from_its_inradius(paper):
    """The spacing against RESOLVE[2] nodes per inradius of the no-send region (in
    whitened coordinates z = Xi^-1/2 e), the inradius found here along 360 rays from 0
    (brentq on VoI) and refined between rays.

    Measured: inradius 0.3773 sd, which the solver's boundary points (on grid edges) put
    0.45% higher; spacing 1.024 times inradius / 3, within the solver's slack of 1.25.
    Taken from the largest boundary radius instead, the spacing stays at 0.4 sd and J*
    moves by 1.1e-4 (test_dense_references.py has J* against a dense reference).
    """
    from workers.value_iteration import AUTO_SPACING, RESOLVE

    solution = solve(Problem(paper, NARROW_THETA))
    eigenvalues, vectors = np.linalg.eigh(paper.Xi)
    root = (vectors * np.sqrt(eigenvalues)) @ vectors.T  # e = root z

    inradius, _ = extremes_over_rays(lambda angle: boundary_radius(solution, root @ direction(angle)))
    resolving = inradius / RESOLVE[2]
    assert solution.resolved
    assert np.asarray(solution.wanted_spacing) == pytest.approx(resolving, rel=1e-2)
    assert max(solution.spacing) <= 1.25 * resolving
    assert resolving < 0.5 * AUTO_SPACING[2]  # the case has teeth: the region, not the noise, decides


def test_paper_law_is_not_a_quadratic_threshold(paper_solutions):
    """docs/model.md section 4: the VoI law is not a level set of e'Me for the paper's example."""
    solution = paper_solutions[1.0]
    assert solution.eta_low < 0.95 * solution.eta_high


@pytest.mark.parametrize("name", PLANTS)
def test_every_system_solves(name):
    model = model_of(name)
    theta = 0.5
    solution = solve(Problem(model, theta))
    assert solution.converged
    assert 0 < solution.J <= theta
    assert np.all(np.isfinite(solution.h)) and np.all(np.isfinite(solution.voi))
    assert solution.h.shape == tuple(len(axis) for axis in solution.grid)
    assert solution.edge_mass * theta <= 1e-6 * solution.J


@pytest.mark.parametrize("name", ["coupled", "three_state"])
def test_general_systems_agree_with_monte_carlo(name):
    """Non-diagonal A with complex eigenvalues and correlated Xi (2-D), and a 3-D system."""
    model = model_of(name)
    theta = 0.5
    solution = solve(Problem(model, theta))
    costs = simulate(model, theta, solution.policy, trials=300, horizon=1000, seed=3, burn_in=30)
    standard_error = costs.std(ddof=1) / math.sqrt(costs.size)
    assert abs(costs.mean() - solution.J) < 3 * standard_error


# --- refusals ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "keywords, field",
    [
        (dict(theta=0.0), "theta"),
        (dict(theta=-1.0), "theta"),
        (dict(theta=math.nan), "theta"),
        (dict(theta=math.inf), "theta"),
        (dict(delay="two-step"), "delay"),
        (dict(points_per_dim=40), "points_per_dim"),
        (dict(points_per_dim=3), "points_per_dim"),
        (dict(points_per_dim=(41, 41, 41)), "points_per_dim"),
        (dict(half_width=-1.0), "half_width"),
        (dict(half_width=(1.0, 2.0, 3.0)), "half_width"),
        (dict(tol=0.0), "tol"),
        (dict(max_iter=0), "max_iter"),
    ],
)
def test_solve_refuses_bad_arguments_naming_the_field(paper, keywords, field):
    arguments = {"theta": 1.0, "delay": "one-step", **keywords}
    theta, delay = arguments.pop("theta"), arguments.pop("delay")
    with pytest.raises(ValueError, match=f"^{field}: "):
        solve(Problem(paper, theta, delay), **arguments)


def test_grid_too_large_is_refused_with_size_and_memory(paper):
    with pytest.raises(GridTooLargeError) as caught:
        solve(Problem(paper, 1.0), points_per_dim=4001, half_width=10.0)
    message = str(caught.value)
    assert "4001 x 4001" in message and "16,008,001 points" in message and "GB" in message


NEAR_THE_LIMIT = [
    pytest.param(Plant(A=1.2, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0), 500.0, id="scalar, its box grows"),
    pytest.param(Plant(A=[[1.1, 0.1], [0.0, 0.5]], B=[[1.0], [0.1]], C=np.eye(2), W=0.01 * np.eye(2),
                       V=0.01 * np.eye(2), Q=np.eye(2), R=1.0), 5.0, id="2-D"),
    pytest.param(paper_plant(), 5.0, id="paper"),
]


@pytest.mark.parametrize("plant, theta", NEAR_THE_LIMIT)
@pytest.mark.parametrize("fraction", [0.8, 1.0, 1.1, 2.0])
def test_a_cell_whose_least_grid_fits_never_runs_out_of_memory_and_one_that_does_is_refused(
        plant, theta, fraction):
    """The sweep file's check (``least_grid``) against what ``solve`` does, with the memory
    limit set about the least grid's figure: a cell whose figure fits never fails with
    GridTooLargeError (its box grows only while it fits); a solve that fails had a figure
    over the limit, so its sweep would have been refused."""
    from workers.value_iteration import least_grid

    model = derive(plant)
    least = least_grid(model, theta)
    limit = int(fraction * least.bytes)
    try:
        solution = solve(Problem(model, theta), max_memory=limit)
    except GridTooLargeError:
        assert least.bytes > limit
    else:
        assert math.isfinite(solution.J) and solution.converged


def test_the_least_grid_is_close_to_what_solve_needs(paper):
    """Not far above it: 5% under its figure, the paper's plant at theta = 5 does not fit,
    and ``solve`` refuses with the sweep file's sentence (the same figure and advice)."""
    from workers.value_iteration import least_grid

    limit = int(0.95 * least_grid(paper, 5.0).bytes)
    with pytest.raises(GridTooLargeError) as refused:
        solve(Problem(paper, 5.0), max_memory=limit)
    assert str(refused.value) == least_grid(paper, 5.0, max_memory=limit).refusal(limit)
    assert "over its limit of" in str(refused.value) and "try theta <= " in str(refused.value)


def test_the_least_grid_of_a_fixed_box_is_its_grid_exactly(paper):
    from workers.value_iteration import least_grid, memory_estimate

    least = least_grid(paper, 1.0, half_width=2.0)
    op = solve(Problem(paper, 1.0), half_width=2.0)._operator
    assert least.exact and least.shape == op.shape
    assert least.bytes == memory_estimate(op.shape, op.out_shape, op.spacing, krylov=False)  # as grids are sized


def test_zero_mismatch_noise_is_refused_with_a_reason():
    """W = 0 on a stable plant: the filter is exact, Xi = 0, e never leaves 0."""
    model = derive(Plant(A=0.5, B=1.0, C=1.0, W=0.0, V=0.01, Q=1.0, R=1.0))
    with pytest.raises(SingularNoiseError, match="^Xi: zero"):
        solve(Problem(model, 1.0))


# --- the grid's cost: bounded, and as estimated ------------------------------------

UNSTABLE_SCALARS = [pytest.param(a, theta, id=f"a={a:g},theta={theta:g}")
                    for a in (1.1, 1.5, 1.8, 2.2) for theta in (0.5, 2.0, 5.0)]


@pytest.mark.parametrize("a, theta", UNSTABLE_SCALARS)
def test_unstable_scalar_with_a_narrow_no_send_region_solves_fast_and_resolved(a, theta):
    """The plants of the service tests (W = V = 1): the no-send region is down to 0.03
    noise standard deviations wide, and once made the grid 17,000 points and 5 GB."""
    model = derive(Plant(A=a, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0))
    solution = solve(Problem(model, theta))
    assert solution.resolved and solution.converged
    assert solution.solve_time < 2.0  # a guard against the blow-up, not a benchmark
    assert solution.points_per_dim[0] <= 20_001


def test_a_grid_the_budget_cannot_refine_says_it_is_not_resolved():
    """Under memory limits below what the resolving grid needs, the grid is coarsened to
    fit (or refused, when not even the pilot fits), and ``resolved`` says whether it is
    still within 1.25 times the spacing it wanted; a tight enough limit makes it False."""
    from workers.value_iteration import memory_estimate

    model = derive(Plant(A=2.2, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0))
    full = solve(Problem(model, 0.5), method="grid")
    op = full._operator
    need = memory_estimate(op.shape, op.out_shape, op.spacing, krylov=False)  # as grids are sized
    assert full.resolved
    unresolved = 0
    for fraction in (0.95, 0.9, 0.85, 0.8, 0.75, 0.7, 0.65):  # of what it needs beyond the fixed 1 MB
        try:
            capped = solve(Problem(model, 0.5), max_memory=int(2**20 + fraction * (need - 2**20)), method="grid")
        except GridTooLargeError:
            continue
        assert capped.points_per_dim[0] < full.points_per_dim[0]
        assert capped.resolved == (capped.spacing[0] <= 1.25 * capped.wanted_spacing[0])
        unresolved += not capped.resolved
    assert unresolved


def test_a_no_send_region_finer_than_the_refinement_bound_is_not_resolved():
    model = derive(Plant(A=2.2, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0))
    solution = solve(Problem(model, 1e-5), method="grid")  # the no-send region is 5e-6 sd wide
    assert not solution.resolved
    assert solution.spacing[0] == pytest.approx(0.001, rel=0.01)  # 0.1 sd / MAX_REFINEMENT[1]


def test_a_box_grown_under_the_node_budget_keeps_every_grid_within_it(paper, monkeypatch):
    """The paper's plant at theta 20 grows its box once after the pilot, from 61 x 157 to
    89 x 157 nodes at the same spacing. Under a budget of 12,000 nodes the finer of the
    two spacings, kept on the wider box, once gave 13,973; the wider box is coarsened to fit."""
    import workers.value_iteration as value_iteration

    monkeypatch.setitem(value_iteration.MAX_POINTS, 2, 12_000)
    solved = []
    truncation = value_iteration._Truncation

    def recorded(coordinates, theta, widths, shape, *args, **kwargs):
        solved.append(shape)
        return truncation(coordinates, theta, widths, shape, *args, **kwargs)

    monkeypatch.setattr(value_iteration.solver, "_Truncation", recorded)  # where solve looks it up
    solution = solve(Problem(paper, 20.0))
    assert len(solved) >= 3  # the pilot, and two boxes after it: the case has teeth
    assert max(math.prod(shape) for shape in solved) <= 12_000
    assert math.prod(solution.points_per_dim) <= 12_000

def _peak_bytes(function):
    """(function(), the peak of the allocations while it ran, as tracemalloc counts them)."""
    import tracemalloc

    import scipy.signal  # noqa: F401 (a large 1-D grid imports it when first needed: 3.7 MB of modules)
    tracemalloc.start()
    try:
        result = function()
        return result, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


MEMORY_CASES = [
    *[pytest.param(lambda a=a: derive(Plant(A=a, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0)), theta, None,
                   id=f"scalar a={a:g} theta={theta:g}")
      for a in (1.1, 1.5, 2.2) for theta in (0.5, 5.0)],
    pytest.param(lambda: derive(Plant(A=0.8, B=1.0, C=1.0, W=0.01, V=0.01, Q=1.0, R=1.0)), 0.05, None,
                 id="stable scalar"),
    pytest.param(lambda: model_of("paper"), 1.0, None, id="paper"),
    pytest.param(lambda: model_of("coupled"), 1.0, None, id="coupled"),
    pytest.param(lambda: model_of("three_state"), 1.0, 21, id="three state"),
]


@pytest.mark.parametrize("make_model, theta, points", MEMORY_CASES)
def test_memory_estimate_bounds_what_the_solver_allocates(make_model, theta, points, monkeypatch):
    """The estimate the memory limit is checked against, against the peak of numpy
    allocations of a whole solve (tracemalloc); its last grid is the largest. The
    estimate holds GMRES's vectors, which a fixed law's chain that mixes slowly needs
    (``affine_fixed_point``): GMRES from the first step here, as for such a chain."""
    import workers.value_iteration.fixed_point as fixed_point
    from workers.value_iteration import memory_estimate

    monkeypatch.setattr(fixed_point, "_PLAIN_STEPS", 0)
    model = make_model()
    solution, peak = _peak_bytes(lambda: solve(Problem(model, theta), points_per_dim=points, method="grid"))
    op = solution._operator
    estimate = memory_estimate(op.shape, op.out_shape, op.spacing)
    assert peak <= estimate <= 1.6 * peak + 2**20


def test_a_grid_that_fits_only_without_gmres_vectors_steps_its_chains_within_that_estimate(monkeypatch):
    """A grid whose estimate fits the memory limit only without GMRES's vectors
    (``memory_estimate(krylov=False)``, by which grids are sized) is solved, with its fixed
    law's chains stepped only (``_Operator.krylov`` False), and its numpy peak stays under
    that estimate. The coupled plant's 111 x 161 grid at a limit between its two estimates
    (7.9 and 10.3 MB): 5.7 MB, where GMRES from the first step took 8.1 MB; the same grid
    and J*, and the rate within 2e-7 of GMRES's."""
    import workers.value_iteration.fixed_point as fixed_point
    from workers.value_iteration import memory_estimate

    monkeypatch.setattr(fixed_point, "_PLAIN_STEPS", 0)
    model, theta = model_of("coupled"), 1.0
    solved, gmres_peak = _peak_bytes(lambda: solve(Problem(model, theta)))
    op = solved._operator
    least = memory_estimate(op.shape, op.out_shape, op.spacing, krylov=False)
    limit = (least + memory_estimate(op.shape, op.out_shape, op.spacing)) // 2
    assert op.krylov and gmres_peak > least  # the case has teeth: GMRES's vectors would not fit
    stepped, peak = _peak_bytes(lambda: solve(Problem(model, theta), max_memory=limit))
    assert stepped.points_per_dim == solved.points_per_dim and not stepped._operator.krylov
    assert peak <= least
    assert stepped.J == pytest.approx(solved.J, rel=1e-12)
    assert stepped.rate == pytest.approx(solved.rate, rel=1e-6)


@pytest.mark.parametrize("nodes, outputs, spacing, smoothed", [
    (41, 61, 0.25, True), (1201, 2653, 0.01, True), (743, 607, 0.02, True), (21, 33, 0.3, False)])
def test_axis_map_is_the_trapezoid_rule_then_the_spline_prefilter(nodes, outputs, spacing, smoothed):
    """Each axis map (dense or by FFT) against its definition: weights spacing * phi(o - x)
    on nodes x and outputs o (a shift without smoothing), then scipy's spline prefilter;
    and its adjoint is its transpose."""
    from scipy import ndimage
    from workers.value_iteration import _AxisMap

    x = (np.arange(nodes) - nodes // 2) * spacing
    o = (np.arange(outputs) - outputs // 2) * spacing
    offset = x[None, :] - o[:, None]
    if smoothed:
        weights = np.where(np.abs(offset) <= 9.0, spacing * scipy.stats.norm.pdf(offset), 0.0)
    else:
        weights = (np.abs(offset) < spacing / 2).astype(float)
    expected = ndimage.spline_filter1d(weights, order=3, axis=0, mode="mirror")
    axis_map = _AxisMap(nodes, outputs, spacing, smoothed)
    rng = np.random.default_rng(5)
    values, adjoint_values = rng.standard_normal((nodes, 3)), rng.standard_normal((outputs, 3))
    for use_dense in (True, False):
        if not use_dense:
            axis_map.dense = None
        np.testing.assert_allclose(axis_map.forward(values, 0), expected @ values, atol=1e-12)
        np.testing.assert_allclose(axis_map.adjoint(adjoint_values, 0), expected.T @ adjoint_values,
                                   atol=1e-12)
        np.testing.assert_allclose(axis_map.forward(values.T, 1), (expected @ values).T, atol=1e-12)


# --- 1-D: one matrix, the boundary from the cubic, the cut cells' known roots -------------


def _one_d_truncation(loss=0.0, theta=2.0):
    """A 1-D grid solved on its own (the plant a = 0.9 of the tiny sweep)."""
    from workers.value_iteration.coordinates import _Coordinates
    from workers.value_iteration.solver import _Truncation

    model = derive(Plant(A=0.9, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0))
    coordinates = _Coordinates(model, "one-step", loss)
    return _Truncation(coordinates, theta, np.array([7.0]), (141,), 1e-10, 10_000, 2**30)


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_the_1d_operator_is_one_matrix_the_smoothing_then_the_interpolation(loss):
    """In 1-D, ``expected_h_from`` is one matrix from h on the nodes to E h at Az on half
    of them (mirrored): for a symmetric h it is the axis map's spline coefficients read at
    Az (``expected_h_on_grid``, whose 4 weights a node are scipy's spline at the same
    points), and the stationary pass's ``_expected_adjoint`` is its transpose, on
    symmetric mass."""
    op = _one_d_truncation(loss).op
    assert op._expected is not None  # the 1-D matrix, not the sparse interpolation
    rng = np.random.default_rng(11)
    h, mass = rng.standard_normal(op.shape), rng.random(op.shape)
    h, mass = h + h[::-1], mass + mass[::-1]
    coefficients = op.coefficients(h, 0.7)
    on_grid = op.expected_h_on_grid(coefficients)
    nodes = op.axes[0][:, None] @ op.T.T  # the nodes in e
    np.testing.assert_allclose(on_grid, op.expected_h_at(coefficients, nodes), rtol=0, atol=1e-12)
    np.testing.assert_allclose(op.expected_h_from(h, 0.7, symmetric=True), on_grid, rtol=0, atol=1e-12)
    linear = op.expected_h_from(h, 0.0, symmetric=True) - op.expected_h_from(np.zeros(op.shape), 0.0)
    adjoint = op._expected_adjoint(mass, symmetric=True)
    assert abs(mass @ linear - adjoint @ h) <= 1e-12 * np.abs(mass) @ np.abs(linear)


@pytest.mark.parametrize("value", [1.0, 0.1, 1 / 3, 3.7e-9, 2.5e7, 0.0, -1e-20])
def test_a_1_by_1_eigendecomposition_is_lapack_s_bit_for_bit(value):
    """The coordinates' ``_eigh`` takes a 1 x 1 matrix's entry and 1 for its eigenvalue and
    vector, without LAPACK: the same arrays, bit for bit, as ``np.linalg.eigh``."""
    from workers.value_iteration.coordinates import _eigh

    ours, theirs = _eigh(np.array([[value]])), np.linalg.eigh(np.array([[value]]))
    for mine, lapack in zip(ours, theirs):
        assert mine.dtype == lapack.dtype and mine.shape == lapack.shape and np.array_equal(mine, lapack)


@pytest.mark.parametrize("loss, theta", [(0.0, 2.0), (0.0, 0.3), (0.3, 2.0)])
def test_the_1d_stationary_law_solved_directly_is_the_chain_s_fixed_point(monkeypatch, loss, theta):
    """In 1-D the stationary pass solves for the law on half of the nodes directly: it is a
    fixed point of the chain's own step to rounding, and the law that the iteration of the
    other dimensions reaches on the same grid and law (its operator made without the one
    matrix) to 1e-12 in L1, with its out-of-box mass and attempt rate."""
    import workers.value_iteration.bellman as bellman
    from workers.value_iteration.solver import _send_share

    truncation = _one_d_truncation(loss, theta)
    op, send = truncation.op, truncation.send
    share = _send_share(truncation.voi) if loss else None
    out = op.stationary_out_mass(send, iterations=10, share=share)
    mass, rate = op.stationary, op.rate
    moving = mass * (1.0 - (1.0 - loss) * share) if loss else np.where(send, 0.0, mass)
    restarting = 1.0 - moving.sum() - loss * out
    stepped = restarting * op.restart + op._expected_adjoint(moving, symmetric=True)
    assert np.abs(stepped - mass).sum() <= 1e-13 and 0 < out < 1e-4

    monkeypatch.setattr(bellman, "_DENSE_NODES", 0)  # the FFT's maps, and the chain iterated
    iterated = bellman._Operator(op.coordinates, op.half_width, op.shape, 2**30)
    assert iterated._expected is None
    iterated_out = iterated.stationary_out_mass(send, iterations=2000, tol=1e-14, share=share)
    assert np.abs(iterated.stationary - mass).sum() <= 1e-12
    assert abs(iterated_out - out) <= 1e-12 and abs(iterated.rate - rate) <= 1e-12 * rate


def test_the_1d_boundary_starts_from_the_cubic_through_the_nodes():
    """The send boundary's points in 1-D start from the root of the cubic through the
    four nearest nodes: 3 or 4 evaluations of VoI a root (false position from the edges'
    linear roots took 5 to 7), and the same roots, to 1e-12, as the general lattice's
    search on the vectorized VoI."""
    from workers.value_iteration.boundary import _line_crossings, _line_voi, _roots

    truncation = _one_d_truncation()
    op, voi = truncation.op, truncation.voi
    voi_at = _line_voi(op, truncation.coefficients, truncation.theta, truncation.J)
    calls = []

    def counted(z):
        calls.append(z)
        return voi_at(z)

    points = _line_crossings(op.axes[0], voi, counted)
    left = np.flatnonzero((voi[:-1] >= 0) != (voi[1:] >= 0))
    assert len(points) == len(left) == 2 and len(calls) <= 2 * 4
    scale = np.abs(voi[np.concatenate([left, left + 1])]).max()
    assert max(abs(voi_at(float(point))) for point in points[:, 0]) <= 1e-13 * scale  # roots, not near them
    z = op.axes[0][:, None]
    from_the_edges = _roots(z[left], z[left + 1], voi[left], voi[left + 1], truncation.voi_at)
    np.testing.assert_allclose(points, from_the_edges, rtol=0, atol=1e-12)


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_the_1d_voi_at_a_point_is_the_spline_s_voi(loss):
    """``_line_voi`` (VoI at one point, in Python floats) is ``_voi_function``'s VoI, through
    ``map_coordinates``, to rounding: inside the box, beyond it (read at the output grid's
    edge) and on the nodes, with a loss's tail."""
    from workers.value_iteration.boundary import _line_voi, _voi_function

    truncation = _one_d_truncation(loss)
    op = truncation.op
    args = (op, truncation.coefficients, truncation.theta, truncation.J)
    z = np.concatenate([np.linspace(-3 * op.half_width[0], 3 * op.half_width[0], 301), op.axes[0]])
    vectorized = _voi_function(*args)(z[:, None])
    at_points = np.array([_line_voi(*args)(point) for point in z.tolist()])
    np.testing.assert_allclose(at_points, vectorized, rtol=0, atol=1e-14 * np.abs(vectorized).max())


def test_the_1d_crossings_are_the_lattice_s_bit_for_bit():
    """``_Crossings`` in 1-D (in Python floats) is the general lattice's on the same VoI as a
    column (a second, unsmoothed axis of one node), attribute for attribute and bit for bit:
    random VoIs with isolated waiting nodes, several crossings, unresolved kinks, edges given,
    and the spacing given or not."""
    from workers.value_iteration.kink import _Crossings

    rng = np.random.default_rng(7)
    isolated = crossings = 0
    for trial in range(300):
        z = np.linspace(-1.0, 1.0, int(rng.integers(5, 60)))
        voi = (z**2 * rng.uniform(1, 50) - rng.uniform(0, 2), rng.normal(size=z.size),
               np.cos(z * rng.uniform(1, 30)) + rng.normal(scale=0.1, size=z.size))[trial % 3]
        spacing = None if trial % 5 == 0 else (float(z[1] - z[0]),)
        column = None if spacing is None else (spacing[0], 1.0)
        line, lattice = _Crossings(voi, (True,), spacing), _Crossings(voi[:, None], (True, False), column)
        if trial % 4 == 0 and line.edges.size:  # a column's edge ids are twice a line's (left * ndim)
            given = line.edges[::2]
            line = _Crossings(voi, (True,), spacing, edges=given)
            lattice = _Crossings(voi[:, None], (True, False), column, edges=2 * given)
        lattice.edges = lattice.edges // 2
        for name in ("left", "stride", "first", "x", "t", "slope", "curvature", "sign", "edges"):
            ours, theirs = getattr(line, name), getattr(lattice, name)
            assert ours.dtype == theirs.dtype and np.array_equal(ours, theirs), (trial, name)
        for name in ("isolated_delta", "isolated_share"):
            assert np.array_equal(getattr(line, name), getattr(lattice, name).ravel()), (trial, name)
        isolated += np.count_nonzero(line.isolated_delta)
        crossings += line.left.size
    assert isolated > 50 and crossings > 1000  # the cases are there


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_the_1d_rate_takes_the_boundary_points_as_its_cut_cells_roots(loss):
    """In 1-D the no-send region's quadrature (``_waiting_weights``) is given the send
    boundary's points as its cut cells' roots: the weights are those it finds itself."""
    from workers.value_iteration.region import _waiting_weights

    truncation = _one_d_truncation(loss)
    axes, voi, voi_at = truncation.op.axes, truncation.voi, truncation.voi_at
    np.testing.assert_allclose(_waiting_weights(axes, voi, voi_at, roots=truncation.boundary),
                               _waiting_weights(axes, voi, voi_at), rtol=0, atol=1e-12)


# --- the kink correction ---------------------------------------------------------------


def _kinked_integrals(spacing, offset, voi, weight, d):
    """The trapezoid rule of min(0, voi) * weight on a lattice of ``spacing`` shifted by
    ``offset``, plain and with the kink correction, in d dimensions."""
    from workers.value_iteration import _kink_correction

    axis = np.arange(-6.0, 6.0 + 1e-9, spacing) + offset
    mesh = np.meshgrid(*(axis,) * d, indexing="ij")
    values = voi(*mesh)
    plain = np.minimum(values, 0.0) * weight(*mesh)
    corrected = (np.minimum(values, 0.0) + _kink_correction(values, (True,) * d)) * weight(*mesh)
    return spacing**d * plain.sum(), spacing**d * corrected.sum()


def test_kink_correction_makes_the_1d_trapezoid_rule_third_order():
    """h = const + min(0, VoI) is kinked where VoI = 0. Against scipy's adaptive
    quadrature split at the roots: plain, the error is O(spacing^2) and erratic; with the
    correction it is 100 times smaller at every spacing and offset tried, and falls at
    least 6-fold per halving (measured: 180-840 times smaller than plain, and its largest
    16 times smaller per halving, as O(spacing^4))."""
    def voi(x):
        return (x - 0.37) * (x + 1.21) * (1 + 0.1 * x)

    def weight(x):
        return scipy.stats.norm.pdf(x, loc=0.3)

    exact = scipy.integrate.quad(lambda x: voi(x) * weight(x), -1.21, 0.37, epsabs=1e-15)[0]
    errors = {}
    for spacing in (0.2, 0.1, 0.05):
        for offset in (0.0, 0.31 * spacing, 0.77 * spacing):
            plain, corrected = _kinked_integrals(spacing, offset, voi, weight, 1)
            assert abs(corrected - exact) <= 1e-2 * abs(plain - exact) or abs(corrected - exact) < 1e-9
            errors.setdefault(spacing, []).append(abs(corrected - exact))
    assert max(errors[0.1]) * 6 <= max(errors[0.2]) and max(errors[0.05]) * 6 <= max(errors[0.1])


@pytest.mark.slow
def test_kink_correction_brings_coarse_2d_grids_within_3e5():
    """The coupled system (complex eigenvalues, correlated Xi) at theta = 3 E xi'M xi:
    on the automatic box, J* at 0.4, 0.3 and 0.25 sd against a grid of 0.15 sd.
    Measured: 2.5e-6 to 2.8e-5 with the correction; without it 1e-4 to 1e-3, erratic (it
    jumps with where the send boundary falls between nodes)."""
    from workers.value_iteration import _Coordinates, _odd_points, _Truncation

    model = model_of("coupled")
    theta = 3 * float(np.trace(model.M @ model.Xi))
    widths = np.asarray(solve(Problem(model, theta)).box)
    coordinates = _Coordinates(model, "one-step")

    def J(spacing, corrected=True):
        shape = tuple(_odd_points(w, spacing) for w in widths)
        return _Truncation(coordinates, theta, widths, shape, 1e-10, 10_000, 2**31, corrected=corrected).J

    reference = J(0.15)
    corrected = [abs(J(spacing) / reference - 1) for spacing in (0.4, 0.3, 0.25)]
    plain = [abs(J(spacing, corrected=False) / reference - 1) for spacing in (0.4, 0.3, 0.25)]
    assert max(corrected) < 3e-5
    assert max(plain) > 10 * max(corrected)
