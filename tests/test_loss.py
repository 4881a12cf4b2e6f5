"""A lossy link (docs/model.md section 8): the problem's refusals, value iteration with losses
against independent references, and the Monte Carlo laws on the lossy link."""
import math

import numpy as np
import pytest
import scipy.stats

from workers.errors import ArgumentError
from workers.model import Plant, derive
from workers.problem import CriticalLossError, Problem
from workers.value_iteration import solve

from independent import dense_lossy_scalar, richardson, simulate
from references import refined_J
from systems import model_of, one_output_plant


def scalar_model(a: float):
    return derive(Plant(A=a, B=1.0, C=1.0, W=0.01, V=0.01, Q=1.0, R=1.0))


@pytest.fixture(scope="module")
def paper():
    return model_of("paper")


# --- the problem -------------------------------------------------------------------


def test_critical_loss_is_refused_naming_both_numbers(paper):
    """rho(A) = 1.3: the critical drop probability is 1/1.69 = 0.592."""
    with pytest.raises(CriticalLossError, match=r"^loss: 0\.6 reaches the critical drop probability "
                                                r"1/rho\(A\)\^2 = 0\.592"):
        Problem(paper, 1.0, loss=0.6)
    with pytest.raises(CriticalLossError, match="0.592"):
        solve(Problem(paper, 1.0, loss=0.6))
    assert Problem(paper, 1.0, loss=0.59).loss == 0.59  # just below it: accepted


def test_a_stable_plant_has_no_critical_loss():
    assert Problem(scalar_model(0.9), 1.0, loss=0.99).loss == 0.99


@pytest.mark.parametrize("loss", [-0.1, 1.0, 1.5, math.nan, True, "0.1", None])
def test_a_bad_loss_is_refused_naming_the_field(paper, loss):
    with pytest.raises(ArgumentError, match="^loss: "):
        Problem(paper, 1.0, loss=loss)


def test_the_numerics_take_only_a_problem(paper):
    from workers.monte_carlo import best_costs, closed_loop, closed_loops, curves, evaluate, periodic_curve

    message = (r"^problem: must be a workers\.problem\.Problem \(build one with Problem\(derive\(plant\), "
               r"theta=\.\.\.\)\), got Model$")
    run = dict(trials=2, horizon=5, seed=0)
    for call in (lambda: solve(paper), lambda: curves(paper, [1.0], ("quadratic",), seed=0),
                 lambda: periodic_curve(paper, [1, 2]), lambda: evaluate(paper, "greedy", **run),
                 lambda: closed_loop(paper, "greedy", **run), lambda: closed_loops(paper, ["greedy"], **run),
                 lambda: best_costs(paper, None, thetas=[1.0], policies=("greedy",), **run)):
        with pytest.raises(ArgumentError, match=message):
            call()
    with pytest.raises(ArgumentError, match="^model: must be a derived Model"):
        Problem(Problem(paper, 1.0), 2.0)


# --- value iteration: loss 0 is the lossless solver -------------------------------------

# main's solver before the loss was added (commit 7d31044), on this machine: J, eta_low,
# eta_high, and the sums of voi and h on the solution's grid.
LOSSLESS = {
    ("scalar", 0.5): ("0x1.ec97535a36b1ap-4", "0x1.6bf9499873cb2p-3", "0x1.6bf9499873cb4p-3",
                      "0x1.499395b403bfcp+6", "0x1.07621bbfb159cp+6"),
    # stored again when the lossless 2-D kink correction took the normal's shares (J* moved
    # by 3.5e-5, from 1.7e-5 below the dense reference to 1.9e-5 above it)
    ("paper", 1.0): ("0x1.5404241a23bbap-2", "0x1.5404241a23ba0p-2", "0x1.3ffedd072ee2cp-1",
                     "0x1.2c675071fbf3bp+13", "0x1.5aa0dee7d5944p+11"),
    ("one_output", 1.0): ("0x1.7069129845bf9p-2", "0x1.7069129a08660p-2", "0x1.4662c600b7a35p-1",
                          "0x1.dba42a5a9605fp+14", "0x1.060344f1f2b2ap+13"),
}


@pytest.mark.parametrize("name, theta", [
    pytest.param(*case, marks=pytest.mark.slow) if case[0] == "one_output" else case for case in sorted(LOSSLESS)])
def test_loss_zero_gives_the_lossless_results_bit_for_bit(name, theta):
    model = derive(one_output_plant()) if name == "one_output" else model_of(name)
    lossless = solve(Problem(model, theta), method="grid")
    lossy = solve(Problem(model, theta, loss=0.0), method="grid")
    for field in ("J", "J_low", "J_high", "eta_low", "eta_high", "edge_mass", "iterations"):
        assert getattr(lossy, field) == getattr(lossless, field), field
    for field in ("h", "Eh", "voi"):
        np.testing.assert_array_equal(getattr(lossy, field), getattr(lossless, field))
    stored = [float.fromhex(value) for value in LOSSLESS[name, theta]]
    found = [lossy.J, lossy.eta_low, lossy.eta_high, float(np.nansum(lossy.voi)), float(np.nansum(lossy.h))]
    # Exact on the machine that stored them; another BLAS may round a few ulps apart.
    np.testing.assert_allclose(found, stored, rtol=1e-12, atol=0)
    assert not lossless.tail.any() and lossless.loss == 0.0


# --- value iteration with losses against a dense 1-D reference ---------------------------

REFERENCE_WIDTHS = (0.05, 0.025)  # cells, in noise sd


def scalar_reference(a, theta, loss, box, delay="one-step"):
    """Richardson's extrapolation of the dense J* from cells of ``REFERENCE_WIDTHS``.

    Cells of 0.1 sd are not yet asymptotic: at a = 1.5, loss 0.1, theta 0.5 the
    extrapolation from 0.1 and 0.05 sd was 1.4e-4 below the solver, and the cells of
    0.05 .. 0.01 sd then put J* within +-2e-5 of the solver (not monotonically: the
    cell-wise law puts the boundary on a cell edge). Growing the box by half moved it
    by under 1e-5.
    """
    model = scalar_model(a)
    std, weight = math.sqrt(model.Xi[0, 0]), model.weight(delay)[0, 0]
    J = [dense_lossy_scalar(a, weight, std, theta, loss, half_width_sd=box, width_sd=width)
         for width in REFERENCE_WIDTHS]
    return model, richardson(*J)


SCALAR_CASES = [  # (a, loss, theta, box of the reference in sd)
    pytest.param(a, loss, theta, box, id=f"a={a},loss={loss},theta={theta}", marks=pytest.mark.slow)
    for a, box in ((1.2, 45), (0.9, 15), (1.5, 30)) for loss in (0.1, 0.3) for theta in (0.5, 2.0)
    # a = 1.5 at loss 0.3: the stationary e^2 has an infinite variance, and the
    # reference's box (whose edge cells take what leaves it) does not converge.
    if not (a == 1.5 and loss == 0.3)
]


@pytest.mark.parametrize("a, loss, theta, box", SCALAR_CASES)
def test_scalar_lossy_J_is_within_1e4_of_the_dense_reference(a, loss, theta, box):
    model, reference = scalar_reference(a, theta, loss, box)
    solution = solve(Problem(model, theta, loss=loss))
    assert solution.converged and solution.resolved
    assert abs(solution.J - reference) <= 1e-4 * reference


# The dense references of the default tests (scalar_reference, as hex), recomputed by
# test_the_stored_references_are_the_dense_references: (a, theta, loss, box, delay).
STORED = {
    (1.2, 0.5, 0.1, 20, "one-step"): "0x1.0f9d945d6da31p-3",
    (0.9, 0.5, 0.3, 12, "one-step"): "0x1.a667d3381d904p-6",
    (1.2, 0.5, 0.3, 45, "one-step"): "0x1.5c92ff341097fp-3",
    (1.2, 0.5, 0.3, 45, "none"): "0x1.3293e0f78583ep-3",
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(STORED))
def test_the_stored_references_are_the_dense_references(case):
    assert scalar_reference(*case)[1] == pytest.approx(float.fromhex(STORED[case]), rel=1e-12)


@pytest.mark.parametrize("a, theta, loss, box", [(1.2, 0.5, 0.1, 20), (0.9, 0.5, 0.3, 12)])
def test_scalar_lossy_J_is_within_1e4_of_the_stored_dense_reference(a, theta, loss, box):
    solution = solve(Problem(scalar_model(a), theta, loss=loss))
    reference = float.fromhex(STORED[a, theta, loss, box, "one-step"])
    assert solution.converged and solution.resolved
    assert abs(solution.J - reference) <= 1e-4 * reference


@pytest.mark.parametrize("delay", ["one-step", "none"])
def test_the_quadratic_tail_makes_a_box_of_4_sd_enough(delay):
    """With a constant beyond the box, a box of 4 sd was 2.4% off (the issue's figure).
    The tail's weight is the delay's stage weight (Sigma without the delay): with M
    instead, the box of 4 sd was 2.6% off without the delay."""
    model = scalar_model(1.2)
    reference = float.fromhex(STORED[1.2, 0.5, 0.3, 45, delay])
    std = math.sqrt(model.Xi[0, 0])
    solution = solve(Problem(model, 0.5, delay=delay, loss=0.3), half_width=4 * std, points_per_dim=81)
    assert solution.edge_mass > 1e-2  # much of the law lives beyond the box
    assert abs(solution.J - reference) <= 1e-4 * reference  # measured: 2.5e-5 and 4.7e-5


@pytest.mark.parametrize("delay", ["one-step", "none"])
def test_the_tail_solves_its_lyapunov_equation_with_the_delays_stage_weight(paper, delay):
    problem = Problem(paper, 1.0, delay=delay, loss=0.3)
    H, A, W = problem.tail, paper.plant.A, paper.M if delay == "one-step" else paper.Sigma
    np.testing.assert_allclose(H, 0.3 * (W + A.T @ H @ A), rtol=1e-10, atol=1e-14)


# --- the bound, and the law's structure --------------------------------------------------

@pytest.mark.parametrize("loss, theta", [(0.1, 0.2)] + [
    pytest.param(loss, theta, marks=pytest.mark.slow)
    for loss, theta in ((0.1, 1.0), (0.1, 5.0), (0.3, 0.2), (0.3, 1.0), (0.3, 5.0))])
def test_lossy_J_is_above_the_lossless_J_at_theta_over_1_minus_loss(paper, loss, theta):
    """Any lossy law is a randomised lossless law with reset delta gamma: J*_lossy(theta)
    >= J*_lossless(theta / (1 - loss)), and far from tight (2-65% on the paper's plant)."""
    lossy = solve(Problem(paper, theta, loss=loss)).J
    bound = solve(Problem(paper, theta / (1 - loss))).J
    assert bound < (1 - 0.01) * lossy


def test_with_losses_the_law_sends_near_the_null_direction_of_M(paper):
    """eta_low can be 0 (docs/model.md section 8): the no-send region is bounded along M's null
    direction, which the lossless law never sends along."""
    lossless, lossy = solve(Problem(paper, 0.2)), solve(Problem(paper, 0.2, loss=0.1))
    assert lossless.eta_low > 0.5 * lossless.J
    assert lossy.eta_low < 1e-3 * lossy.eta_high


# --- 2-D and 3-D: refinement and simulation ------------------------------------------------


def test_the_kink_correction_shares_by_the_normal_integrate_a_narrow_no_send_region():
    """With losses the paper's no-send region is an ellipse of about 1.3 x 6.5 sd, its tips
    far sharper than a node. The trapezoid rule of min(0, VoI) times a normal density on
    it, against scipy's quadrature over the ellipse: equal shares of the axes'
    corrections only halve the plain rule's error; the normal's shares leave 4 to 30
    times less than equal shares (measured, the largest over three offsets of the
    lattice: 3.2e-6, 6.6e-7, 1.1e-7 at 0.4, 0.3, 0.2 sd, against 1.4e-5, 1.6e-5, 3.2e-6)."""
    from workers.value_iteration import _kink_correction

    a, b, angle, centre = 1.3, 6.5, 0.1, (0.4, 1.1)
    cos, sin = math.cos(angle), math.sin(angle)

    def voi(x, y):
        u, w = cos * x + sin * y, -sin * x + cos * y
        return 0.1 * (u**2 / a**2 + w**2 / b**2 - 1)

    def weight(x, y):
        return scipy.stats.norm.pdf(x, loc=centre[0]) * scipy.stats.norm.pdf(y, loc=centre[1])

    # Exact: in the ellipse's polar coordinates (u, w) = (a r cos phi, b r sin phi), dA = a b r dr dphi,
    # the integrand is smooth and periodic in phi (the trapezoid rule) and smooth in r (Gauss).
    radii, radius_weights = np.polynomial.legendre.leggauss(60)
    radii, radius_weights = (radii + 1) / 2, radius_weights / 2
    phi = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    r, p = np.meshgrid(radii, phi, indexing="ij")
    u, w = a * r * np.cos(p), b * r * np.sin(p)
    x, y = cos * u - sin * w, sin * u + cos * w
    exact = a * b * (2 * np.pi / phi.size) * np.sum(radius_weights[:, None] * r * voi(x, y) * weight(x, y))
    for spacing, factor in ((0.4, 4), (0.3, 10), (0.2, 10)):
        errors = {"equal": [], "normal": []}
        for offset in (0.0, 0.31, 0.77):
            axis = np.arange(-9, 9 + 1e-9, spacing) + offset * spacing
            mesh = np.meshgrid(axis, axis, indexing="ij")
            values, weights = voi(*mesh), weight(*mesh)
            for name, shares in (("equal", None), ("normal", (spacing, spacing))):
                corrected = np.minimum(values, 0.0) + _kink_correction(values, (True, True), shares)
                errors[name].append(abs(spacing**2 * (corrected * weights).sum() - exact))
        assert max(errors["normal"]) * factor <= max(errors["equal"])
        assert max(errors["normal"]) <= 1e-4 * abs(exact)

# J* and the attempt rate of the paper's plant at loss 0.3, theta 1 on a fine grid (box
# |e_i| <= 0.45, 235 x 269 nodes: 0.1 sd), recomputed by test_the_stored_fine_grid_is_the_fine_grids.
# The rate stored again when its relative values were solved by GMRES (``affine_fixed_point``):
# 1e-11 from the rate at a bracket of 1e-11, where the plain iteration's (0x1.3ff9653129093p-2)
# was 7.3e-7 below it, within its bracket of 1e-6.
FINE_PAPER = {"J": "0x1.066eace69c137p-1", "rate": "0x1.3ff97465d4f3ap-2"}


@pytest.mark.slow
def test_the_stored_fine_grid_is_the_fine_grids(paper):
    fine = solve(Problem(paper, 1.0, loss=0.3), half_width=0.45, points_per_dim=(235, 269))
    for field, stored in FINE_PAPER.items():
        assert getattr(fine, field) == pytest.approx(float.fromhex(stored), rel=1e-12), field


@pytest.fixture(scope="module")
def paper_at_loss_03(paper):
    return solve(Problem(paper, 1.0, loss=0.3))


def test_lossy_2d_J_at_the_automatic_grid_is_within_1e4_of_a_fine_grid(paper_at_loss_03):
    """With equal shares of the kink correction J* was 4.4e-4 below (measured: 1.8e-5 above
    with the normal's shares; 181 x 201 nodes moves the fine J by 1.3e-7)."""
    reference = float.fromhex(FINE_PAPER["J"])
    assert paper_at_loss_03.converged and paper_at_loss_03.resolved
    assert abs(paper_at_loss_03.J - reference) <= 1e-4 * reference


def test_the_attempt_rate_at_coarse_grids_is_within_1e4_of_the_fine_grids(paper):
    """On the fine grid's box at 0.4 to 0.33 sd: the stationary pass, classifying whole
    cells by their node, put the rate off the fine grid's by -2.0%, +1.1% and -1.5%,
    erratically, and by 0.28% to 0.41% with the cells shared; the corrected quadrature
    (``_attempt_rate``) by -1.4e-4, -3.0e-5 and -5.4e-5 with the jump at the roots of VoI's
    cubic, and by -3.7e-6, +3.6e-5 and +6.7e-6 at the boundary points (measured)."""
    reference = float.fromhex(FINE_PAPER["rate"])
    for points in ((59, 67), (67, 77), (71, 81)):
        solution = solve(Problem(paper, 1.0, loss=0.3), half_width=0.45, points_per_dim=points)
        assert abs(solution.rate - reference) <= 1e-4 * reference, points


def test_a_lossy_solve_grows_its_box_no_more_than_a_lossless_one(paper, paper_at_loss_03):
    """The quadratic tail makes the mass beyond the box harmless (_EDGE_TOLERANCE_TAIL):
    at an edge tolerance of 1e-3 the box grew for 6 rounds, not 4 (3 now), and a solve at
    loss 0.3 took 1.9-2.4 times the lossless one (benchmarks/value_iteration.py --loss)."""
    lossless = solve(Problem(paper, 1.0))
    assert paper_at_loss_03.box_rounds <= lossless.box_rounds
    assert math.prod(paper_at_loss_03.points_per_dim) <= 1.5 * math.prod(lossless.points_per_dim)


REFINED_CASES = [
    pytest.param(name, loss, theta, id=f"{name},loss={loss},theta={theta}", marks=pytest.mark.slow)
    for name, thetas in (("paper", (0.2, 1.0, 5.0)), ("coupled", (0.1, 0.3, 1.0)), ("three_state", (0.3, 1.0, 3.0)))
    for loss in (0.1, 0.3) for theta in thetas
]


@pytest.mark.parametrize("name, loss, theta", REFINED_CASES)
def test_lossy_J_does_not_move_when_the_grid_is_refined_or_the_box_grown(name, loss, theta):
    model = model_of(name)
    solution = solve(Problem(model, theta, loss=loss))
    assert solution.converged
    finer = refined_J(model, theta, solution, spacing=0.5, loss=loss)
    larger = refined_J(model, theta, solution, box=1.5, loss=loss)
    assert abs(finer - solution.J) <= 1e-4 * solution.J
    assert abs(larger - solution.J) <= 1e-4 * solution.J


SIMULATED_CASES = [pytest.param("paper", 0.3, 1.0, id="paper,loss=0.3,theta=1")] + [
    pytest.param(name, loss, theta, id=f"{name},loss={loss},theta={theta}", marks=pytest.mark.slow)
    for name, thetas in (("paper", (0.2, 1.0, 5.0)), ("three_state", (0.3, 1.0, 3.0)))
    for loss in (0.1, 0.3) for theta in thetas
    if (name, loss, theta) != ("paper", 0.3, 1.0)
]


@pytest.mark.parametrize("name, loss, theta", SIMULATED_CASES)
def test_the_lossy_law_simulated_costs_J_within_3_se(name, loss, theta):
    model = model_of(name)
    solution = solve(Problem(model, theta, loss=loss))
    trials, horizon = (200, 2000) if (name, loss, theta) != ("paper", 0.3, 1.0) else (100, 1000)
    simulated = simulate(model, theta, lambda e: solution.policy(e), trials=trials, horizon=horizon, seed=15,
                         burn_in=100, loss=loss)
    cost, se = simulated.mean_and_se(simulated.cost)
    rate, rate_se = simulated.mean_and_se(simulated.rate)
    assert abs(cost - solution.J) <= 3 * se
    # The attempt rate under the corrected quadrature (docs/model.md section 11).
    assert abs(rate - solution.rate) <= 3 * rate_se + 1e-2 * rate


# --- Monte Carlo on the lossy link ----------------------------------------------------------

from workers.monte_carlo import best_costs, closed_loop, curves, evaluate, periodic_curve  # noqa: E402


def test_a_lost_slot_waits_for_the_next_one_and_rate_counts_attempts(paper):
    """Periodic N = 2 at loss 0.1: one attempt every other step whatever arrives, and the
    time domain agrees with the exact cost (cycles of G N steps, G geometric). (At loss
    0.3, 0.3 rho(A)^4 = 0.86: the cycle costs are too heavy-tailed to simulate.)"""
    problem = Problem(paper, 1.0, loss=0.1)
    exact, rate, _ = periodic_curve(problem, [2])
    simulated = evaluate(problem, ("periodic", 2), trials=200, horizon=2000, seed=3)
    assert rate[0] == 0.5 and simulated.rate == 0.5
    assert abs(simulated.cost - exact[0]) <= 3 * simulated.cost_se
    lossless = periodic_curve(Problem(paper, 1.0), [2])[0][0]
    assert exact[0] > lossless * 1.1  # the lost slots cost measurably
    # N = 3 at loss 0.3: 0.3 rho(A)^6 = 1.45 >= 1, an unbounded cost
    assert periodic_curve(Problem(paper, 1.0, loss=0.3), [3])[0][0] == math.inf


def test_renewal_cycles_end_at_a_delivery(paper):
    """The renewal estimate of a threshold law (the coins integrated out) against the
    same law run on the lossy link in the time domain."""
    problem = Problem(paper, 1.0, loss=0.3)
    eta = 0.4
    renewal = curves(problem, families=("quadratic",), grids={"quadratic": [eta]}, seed=4, excursions=20_000)
    direct = evaluate(problem, ("quadratic", eta), trials=100, horizon=2000, seed=5)
    se = math.hypot(renewal.se[0, 0, 0], direct.cost_se)
    assert abs(renewal.cost[0, 0, 0] - direct.cost) <= 3 * se
    assert abs(renewal.rate[0, 0, 0] - direct.rate) <= 0.02 * direct.rate


def test_closed_loop_with_losses_costs_base_plus_J(paper):
    problem = Problem(paper, 1.0, loss=0.3)
    solution = solve(problem)
    loop = closed_loop(problem, solution, trials=20, horizon=1000, seed=2)
    assert loop.loss == 0.3 and loop.base == paper.base
    assert abs(loop.psi - (loop.base + solution.J)) <= 3 * loop.psi_se


# --- what ignoring the loss costs: voi_lossless ---------------------------------------------


def test_voi_lossless_is_the_voi_law_on_a_lossless_link(paper):
    problem = Problem(paper, 1.0)
    solution = solve(problem)
    lossless = evaluate(problem, ("voi_lossless", solve(problem.lossless())), trials=20, horizon=300, seed=8)
    voi = evaluate(problem, solution, trials=20, horizon=300, seed=8)
    assert (lossless.cost, lossless.rate, lossless.policy) == (voi.cost, voi.rate, "voi_lossless")


def test_voi_lossless_takes_only_the_lossless_solution_at_theta_over_1_minus_loss(paper):
    problem = Problem(paper, 1.0, loss=0.2)
    for wrong in (solve(problem), solve(Problem(paper, 1.0))):
        with pytest.raises(ArgumentError, match=r"^policy: 'voi_lossless' needs a Solution of the lossless "
                                                r"link at theta / \(1 - loss\) = 1\.25"):
            evaluate(problem, ("voi_lossless", wrong), trials=2, horizon=10, seed=1)
    with pytest.raises(ArgumentError, match=r"^lossless_solutions\[0\]: solved for theta=1\.0"):
        best_costs(problem, None, trials=2, horizon=10, seed=1, thetas=[1.0], policies=("voi_lossless",),
                   lossless_solutions=[solve(Problem(paper, 1.0))])
    with pytest.raises(ArgumentError, match=r"^lossless_solutions: the voi_lossless law needs a Solution"):
        best_costs(problem, None, trials=2, horizon=10, seed=1, thetas=[1.0], policies=("voi_lossless",))


@pytest.mark.slow
def test_ignoring_the_loss_costs_many_standard_errors_above_J(paper):
    """Paper's plant, loss 0.1, theta 0.2: voi_lossless costs 0.94% above J* (docs/model.md
    section 8 says 0.2-5.9% over its range). 800 trials: since the Monte Carlo keeps to its
    budget, 200 gave a standard error twice as large, and 4.5 of them."""
    problem = Problem(paper, 0.2, loss=0.1)
    lossy, lossless = solve(problem), solve(problem.lossless())
    costs = best_costs(problem, None, trials=800, horizon=2000, seed=9, thetas=[0.2], solutions=[lossy],
                       lossless_solutions=[lossless], policies=("voi", "voi_lossless"))
    (voi, ignoring), (voi_se, ignoring_se) = costs.cost[:, 0], costs.cost_se[:, 0]
    assert abs(voi - lossy.J) <= 3 * voi_se
    assert ignoring - lossy.J > 6 * ignoring_se  # measured: 8.2 se, 0.94% (voi at -2.7 se)
    assert 0.003 < ignoring / lossy.J - 1 < 0.012
