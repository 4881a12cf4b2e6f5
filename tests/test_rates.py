"""The optimal law's attempt rate as exact as J* (docs/model.md section 11).

``Solution.rate`` is the fixed law's average attempt count under the same corrected
quadrature as J* (the send indicator's jump at the boundary corrected as the kink is
for J*). Checked here against

- an independent 1-D reference (tests/rate_reference.py): the renewal (Fredholm)
  equations of the symmetric threshold law, solved by Nystrom quadrature, and their
  form in the radius |e| of the isotropic plants in 2-D to 4-D;
- the envelope theorem, rate = dJ*/dtheta, by central differences on refined grids;
- the law's own simulation on a narrow box (the mass leaving the box sends).

And ``Solution.regulation`` = J* - theta rate, the distortion, against the reference's.
"""
import math

import numpy as np
import pytest

from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import _attempt_rate, _Coordinates, _odd_points, _Truncation, solve

from independent import simulate
from rate_reference import optimal_threshold, radial_threshold_law, threshold_law
from references import isotropic_plant, radial_J
from systems import model_of


def unit_scalar(a: float):
    """e[k+1] = a e + xi with A = B = C = W = V = Q = R = 1 (a = 1: the peers' random walk)."""
    return derive(Plant(A=a, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0))


def law_of(model, solution) -> tuple:
    """(a, weight, std, threshold) of a 1-D solution's law, its threshold from eta_low."""
    weight, std = float(model.M[0, 0]), math.sqrt(float(model.Xi[0, 0]))
    return float(model.plant.A[0, 0]), weight, std, math.sqrt(solution.eta_low / weight)


# --- the reference itself -------------------------------------------------------------


@pytest.mark.parametrize("threshold, peer", [(4.34466, 0.040770), (4.87450, 0.033300), (5.28416, 0.028844)])
def test_the_reference_gives_the_peers_rates_of_the_random_walk(threshold, peer):
    """Chakravorty and Mahajan's frontier (IEEE TAC 2017), given to five figures."""
    rate, _ = threshold_law(1.0, 1.0, 1.0, threshold)
    assert abs(rate - peer) <= 1e-6  # half a unit of the fifth figure, and the threshold's six figures


def test_the_reference_converges_and_a_lossless_law_is_its_lossy_form_at_loss_0():
    coarse = threshold_law(0.9, 1.0, 1.0, 1.5, loss=0.2, panel=0.5, order=8)
    fine = threshold_law(0.9, 1.0, 1.0, 1.5, loss=0.2, panel=0.2, order=12, reach=60.0)
    assert np.allclose(coarse, fine, rtol=1e-10)
    lossless = threshold_law(1.2, 1.0, 1.0, 2.0)
    assert np.allclose(threshold_law(1.2, 1.0, 1.0, 2.0, loss=1e-12), lossless, rtol=1e-8)


def test_the_radial_reference_is_the_1_d_one_at_n_1_and_its_optimum_is_the_radial_J():
    """The radial renewal equations in 1-D are the 1-D ones; in 2-D and 4-D their best
    threshold's cost is the radial J* (an MDP on cells of |e|, extrapolated), and their
    rate its dJ*/dtheta (central, +-1%; measured 9.8e-6 and 2.4e-6 off)."""
    assert np.allclose(radial_threshold_law(1, 0.9, 1.0, 1.0, 1.5), threshold_law(0.9, 1.0, 1.0, 1.5), rtol=1e-12)
    for n in (2, 4):
        model = derive(isotropic_plant(n, 0.9))
        weight, std = float(model.M[0, 0]), math.sqrt(float(model.Xi[0, 0]))
        _, rate, _, cost = optimal_threshold(0.9, weight, std, 1.0, n=n, tol=1e-10)
        assert abs(cost - radial_J(n, 0.9, weight, std, 1.0)) <= 1e-7 * cost
        J = [radial_J(n, 0.9, weight, std, 1.0 + step) for step in (0.01, -0.01)]
        assert abs((J[0] - J[1]) / 0.02 - rate) <= 3e-5 * rate


# --- 1-D: the solver against the reference -------------------------------------------------

# (a, theta): thresholds from 0.3 to 6 sd (measured: 0.30-3.7 sd at a = 0.5, 0.44-2.2 at
# 0.9, 0.32-5.9 at 1.0, 0.53-2.8 at 1.2)
ONE_D = [(0.5, 0.002), (0.5, 0.1), (0.5, 0.4), (0.9, 0.1), (0.9, 1.0), (0.9, 5.0), (1.0, 0.1), (1.0, 1.0),
         (1.0, 10.0), (1.0, 100.0), (1.0, 300.0), (1.2, 1.0), (1.2, 10.0), (1.2, 100.0)]


@pytest.mark.parametrize("method", ["auto", "grid"])
@pytest.mark.parametrize("loss", [0.0, 0.2])
@pytest.mark.parametrize("a, theta", ONE_D)
def test_a_1_d_rate_and_regulation_are_within_1e4_of_the_renewal_reference(a, theta, loss, method):
    """Measured on the grid: within 9.5e-6 (lossless 5.7e-6), the regulation within 2.7e-5.
    The rate of the stationary pass (whole cells, or cells shared by a linear VoI) was
    0.2-3.7% off. Lossless, "auto" is the threshold law's solve (within 1e-9:
    test_threshold.py); with loss both are the grid's."""
    model = unit_scalar(a)
    solution = solve(Problem(model, theta, loss=loss), method=method)
    a, weight, std, threshold = law_of(model, solution)
    assert 0.29 * std <= threshold <= 6.2 * std
    rate, regulation = threshold_law(a, weight, std, threshold, loss=loss)
    assert abs(solution.rate - rate) <= 1e-4 * rate
    assert abs(solution.regulation - regulation) <= 1e-4 * regulation
    # J* is the law's cost: D + theta rate, from the reference at the solver's threshold
    assert abs(solution.J - (regulation + theta * rate)) <= 1e-5 * solution.J
    assert solution.regulation == solution.J - theta * solution.rate


@pytest.mark.parametrize("a, theta, loss, method", [(1.0, 100.0, 0.0, "auto"), (1.0, 100.0, 0.0, "grid"),
                                                   (1.2, 10.0, 0.2, "auto")])
def test_the_optimal_threshold_of_the_reference_is_the_solvers_law(a, theta, loss, method):
    """The reference minimised over the threshold on its own: its cost is J*, its rate the
    solver's (the threshold is flat at the optimum, the rate is not: 1e-4 of it)."""
    model = unit_scalar(a)
    solution = solve(Problem(model, theta, loss=loss), method=method)
    _, weight, std, _ = law_of(model, solution)
    k, rate, regulation, cost = optimal_threshold(a, weight, std, theta, loss=loss, tol=1e-7)
    assert abs(cost - solution.J) <= 1e-6 * cost
    assert abs(math.sqrt(solution.eta_low / weight) - k) <= 1e-3 * k
    assert abs(solution.rate - rate) <= 1e-4 * rate
    assert abs(solution.regulation - regulation) <= 1e-4 * regulation



def test_a_lossy_cells_stored_rate_and_regulation_are_its_own_law_s():
    """The task layer's rate_opt and regulation_opt of a lossy cell (a = 0.9, loss 0.2,
    theta 1) against the reference at the cell's threshold: the regulation is J_opt -
    theta rate_opt with the lossy law's rate. Computed from the lossless law's rate (the
    one voi_lossless runs, at theta / (1 - loss): 0.239 against 0.283) it was 0.330 where
    the reference gives 0.286 (measured)."""
    from service.sweepfile import load_spec
    from workers.tasks import cell_values, system_task

    document = {"name": "lossy-rate", "theta": [1.0],
                "systems": [{"label": "scalar", "A": 0.9, "B": 1, "C": 1, "W": 1, "V": 1, "Q": 1, "R": 1,
                             "loss": 0.2}],
                "monte_carlo": {"policies": ["voi"], "trials": 20, "horizon": 50, "parameters": 4, "seed": 1},
                "closed_loop": None}
    spec = load_spec(document)
    settings = spec.settings()
    system = system_task(settings, 0, spec.plants()[0])
    values = cell_values(settings, system, 0)
    model = system.model
    weight, std = float(model.M[0, 0]), math.sqrt(float(model.Xi[0, 0]))
    rate, regulation = threshold_law(0.9, weight, std, math.sqrt(values["eta_low"] / weight), loss=0.2)
    assert abs(values["rate_opt"] - rate) <= 1e-4 * rate
    assert abs(values["regulation_opt"] - regulation) <= 1e-4 * regulation
    assert values["regulation_opt"] == pytest.approx(values["J_opt"] - 1.0 * values["rate_opt"], rel=1e-12)


# --- the envelope theorem: rate = dJ*/dtheta in 2-D to 4-D ------------------------------------


def envelope_rate(model, theta, solution, *, refine=0.5, step=0.01, loss=0.0) -> float:
    """(J*(theta (1 + step)) - J*(theta (1 - step))) / (2 step theta) on the solution's box
    with its spacing times ``refine``."""
    widths = np.asarray(solution.box)
    shape = tuple(_odd_points(w, s * refine) for w, s in zip(widths, solution.spacing))
    coordinates = _Coordinates(model, "one-step", loss)
    J = [_Truncation(coordinates, theta * (1 + sign * step), widths, shape, 1e-10, solution.max_iter,
                     2**33).J for sign in (1, -1)]
    return (J[0] - J[1]) / (2 * step * theta)


@pytest.mark.parametrize("name, theta, loss", [("paper", 0.2, 0.0), ("paper", 1.0, 0.0), ("paper", 5.0, 0.0),
                                               ("paper", 0.2, 0.3), ("paper", 1.0, 0.3), ("paper", 5.0, 0.3),
                                               ("coupled", 0.5, 0.0), ("coupled", 0.5, 0.2)])
def test_a_2_d_rate_is_the_derivative_of_J_on_a_refined_grid(name, theta, loss):
    """Against dJ*/dtheta on the box at half the spacing, within 1e-4. Measured: -2.8e-5,
    -9.8e-6, -3.8e-6 (lossless, theta 0.2, 1, 5), +1.8e-5, -2.1e-5, -6.0e-6 (loss 0.3),
    +1.1e-6 and -1.4e-5 (coupled); with the jump corrected along the axes up to -6.7e-5,
    and with it at the roots of VoI's cubic -8.4e-5 to -2.1e-4. The refined dJ*/dtheta has about 1e-4 of its own (J* on a fixed grid steps
    with theta: ``test_in_2_d_the_rate_places_its_jump_at_the_spline_boundary``)."""
    model = model_of(name)
    solution = solve(Problem(model, theta, loss=loss))
    derivative = envelope_rate(model, theta, solution, loss=loss)
    assert abs(solution.rate - derivative) <= 1e-4 * derivative



def test_in_2_d_the_rate_places_its_jump_at_the_spline_boundary():
    """The paper's plant at theta 1 in its automatic box (8.24 x 13.37 in z; 43 x 69 nodes
    is its automatic spacing, 0.39 sd), against the grid at half the spacing:

    - J* is 1.8e-5 off; the rate with its jump at the spline VoI's roots (the solver's
      boundary points) -2.4e-5, at the roots of VoI's cubic through the nodes (up to 1.8e-3
      of a cell off) -1.5e-4 (measured): the jump's correction is first order in where the
      jump falls, the kink's second;
    - the grid problem's own dJ*/dtheta is no sharper a target: J* on a fixed grid steps
      as nodes change sides, and its central differences at steps of 1% and 0.1% differ by
      2.2e-4 (measured), so no rate can equal them to 1e-6."""
    model = model_of("paper")
    coordinates = _Coordinates(model, "one-step", 0.0)
    widths = (8.24, 13.37)

    def at(shape, theta=1.0):
        return _Truncation(coordinates, theta, widths, shape, 1e-10, 50_000, 2**33)

    def rate_of(truncation, boundary=True):
        return _attempt_rate(truncation.op, truncation.send, truncation.voi, 1e-10, 50_000,
                             truncation.boundary if boundary else None)[0]

    coarse, finer, fine = (at(shape) for shape in ((43, 69), (63, 99), (85, 137)))
    exact = rate_of(fine)
    assert abs(coarse.J - fine.J) <= 3e-5 * fine.J and abs(finer.J - fine.J) <= 1e-5 * fine.J
    assert abs(rate_of(coarse) - exact) <= 4e-5 * exact
    assert abs(rate_of(finer) - exact) <= 1e-5 * exact
    assert 1e-4 * exact <= exact - rate_of(coarse, boundary=False) <= 2e-4 * exact  # the cubic's roots
    derivatives = [(at((43, 69), 1 + step).J - at((43, 69), 1 - step).J) / (2 * step) for step in (1e-2, 1e-3)]
    assert abs(derivatives[1] - derivatives[0]) >= 1e-4 * exact


@pytest.mark.parametrize("name, theta, loss, refine", [("paper", 0.2, 0.0, 0.5), ("paper", 1.0, 0.0, 0.5),
                                                       ("paper", 0.2, 0.3, 0.5), ("paper", 1.0, 0.3, 0.5),
                                                       ("coupled", 0.5, 0.0, 0.7), ("coupled", 0.5, 0.2, 0.7)])
def test_a_2_d_rate_is_within_1e4_of_the_rate_on_a_refined_grid(name, theta, loss, refine):
    """Against the law's rate on the box at ``refine`` of the spacing, whose J* moves by
    at most 1.9e-5. Measured: -7.7e-6, -8.5e-6, -2.1e-6, -1.2e-5, -3.7e-7, -1.5e-6 (and at
    theta 5: +6.9e-7, -8.6e-7); with the jump corrected along the axes up to -6.0e-5, and
    with it at the roots of VoI's cubic the automatic grid's rate was -1.5e-4 off at theta
    1 (-8.4e-5 .. -2.1e-4 off refined dJ*/dtheta)."""
    model = model_of(name)
    solution = solve(Problem(model, theta, loss=loss))
    widths = np.asarray(solution.box)
    shape = tuple(_odd_points(w, s * refine) for w, s in zip(widths, solution.spacing))
    truncation = _Truncation(_Coordinates(model, "one-step", loss), theta, widths, shape, 1e-10, 50_000, 2**33)
    refined = _attempt_rate(truncation.op, truncation.send, truncation.voi, 1e-9, 50_000, truncation.boundary,
                            truncation.voi_at)[0]
    assert abs(solution.rate - refined) <= 1e-4 * refined

@pytest.mark.slow
@pytest.mark.parametrize("loss", [0.0, 0.2])
def test_a_3_d_rate_is_the_derivative_of_J_on_a_refined_grid(loss):
    """Measured (three_state): -9.4e-6 and -1.1e-5 (loss 0.2) off dJ*/dtheta at 0.7 of the
    spacing (with the jump corrected along the axes -7.1e-5 and -1.1e-4; with it at the
    roots of VoI's cubic: -1.65e-4)."""
    model = model_of("three_state")
    solution = solve(Problem(model, 1.0, loss=loss))
    derivative = envelope_rate(model, 1.0, solution, refine=0.7, loss=loss)
    assert abs(solution.rate - derivative) <= 1e-4 * derivative


ISOTROPIC = [(2, 0.9, 1.0), (2, 0.9, 0.2), (2, 0.9, 3.0), (2, 1.1, 1.0), (3, 0.9, 1.0), (3, 0.9, 3.0),
             pytest.param(3, 1.1, 1.0, marks=pytest.mark.slow), pytest.param(4, 0.9, 1.0, marks=pytest.mark.slow),
             pytest.param(4, 1.1, 1.0, marks=pytest.mark.slow)]


@pytest.mark.parametrize("n, a, theta", ISOTROPIC)
def test_an_isotropic_rate_is_within_1e4_of_the_radial_reference(n, a, theta):
    """The isotropic plants' no-send region is a ball 3-7 nodes across, which the lines of
    every axis meet near tangency: against the best radial law's rate (tests/rate_reference.py),
    on the automatic grid. Measured (this order): -2.9e-5, +1.4e-6, -6.8e-6, +3.6e-6, -1.4e-5,
    -3.9e-5, +4.1e-7, +1.0e-5, +3.0e-6; with the jump corrected along the axes +4.1e-4,
    +9.6e-4, -9.7e-5, +1.5e-3, +1.7e-4, +7.2e-4, -3.2e-4, -2.7e-4 and -1.9e-3 (and not
    converging as the grid is refined: +1.6e-4, +1.2e-3, -4.6e-4, +7.6e-4 in 3-D at 25, 29,
    33, 37 nodes an axis)."""
    model = derive(isotropic_plant(n, a))
    weight, std = float(model.M[0, 0]), math.sqrt(float(model.Xi[0, 0]))
    _, rate, _, _ = optimal_threshold(a, weight, std, theta, n=n, tol=1e-10)
    solution = solve(Problem(model, theta))
    assert abs(solution.rate - rate) <= 1e-4 * rate


@pytest.mark.parametrize("d, spacing", [(1, 0.1), (2, 0.4), (3, 0.5)])
def test_the_waiting_weights_integrate_a_normal_density_over_a_ball(d, spacing):
    """The no-send region's quadrature (``_waiting_weights``) on a ball of radius 1.3 (2.6
    to 13 nodes), the grid shifted at random, against P(|N(m, I)| <= 1.3) (noncentral
    chi-square) for |m| = 0, 0.7, 1.5: measured within 1.0e-10, 1.1e-5 and 1.3e-5 in
    1-D, 2-D and 3-D (with cubic B-splines 1.2e-7, 8.4e-5 and 4.3e-4); the waiting nodes'
    trapezoid rule, 4.5e-2, 4.1e-2 and 6.6e-2."""
    import scipy.stats

    from workers.value_iteration.region import _waiting_weights

    radius, rng = 1.3, np.random.default_rng(1)
    worst, worst_indicator = 0.0, 0.0
    for _ in range(3):
        shift = rng.uniform(-0.5, 0.5, d) * spacing
        axes = tuple(shift[a] + spacing * np.arange(-round(6 / spacing), round(6 / spacing) + 1) for a in range(d))
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        voi = (mesh**2).sum(axis=-1) - radius**2
        weights = _waiting_weights(axes, voi, lambda z: (z**2).sum(axis=-1) - radius**2)
        for distance in (0.0, 0.7, 1.5):
            mean = rng.standard_normal(d)
            mean *= distance / np.linalg.norm(mean)
            density = np.exp(-0.5 * ((mesh - mean) ** 2).sum(axis=-1)) / (2 * math.pi) ** (d / 2)
            exact = scipy.stats.ncx2.cdf(radius**2, d, distance**2) if distance else scipy.stats.chi2.cdf(radius**2, d)
            worst = max(worst, abs((weights * density).sum() * spacing**d / exact - 1))
            trapezoid = ((voi < 0) * density).sum() * spacing**d
            worst_indicator = max(worst_indicator, abs(trapezoid / exact - 1))
    assert worst <= 3e-5
    assert worst_indicator >= 1e-2


def test_the_1_d_waiting_weights_on_known_roots_are_those_of_the_root_search():
    """In 1-D the solver passes the send boundary's points, the cut cells' roots, and their
    B-splines are integrated on the known parts directly; against the general path, which
    seeks the roots of ``voi_at`` on the cut cells' lines (a quadratic VoI: to rounding):
    measured within 1.1e-15, on a grid shifted at random and an interval off the centre."""
    from workers.value_iteration.region import _waiting_weights

    rng = np.random.default_rng(4)
    for low, high in ((-1.3, 1.3), (-0.4, 2.05)):
        axes = (rng.uniform(-0.05, 0.05) + 0.1 * np.arange(-60, 61),)
        voi = (axes[0] - low) * (axes[0] - high)

        def voi_at(z, low=low, high=high):
            return (z[:, 0] - low) * (z[:, 0] - high)

        known = _waiting_weights(axes, voi, voi_at, roots=np.array([[low], [high]]))
        sought = _waiting_weights(axes, voi, voi_at)
        assert np.abs(known - sought).max() <= 1e-12
        assert np.abs(known - (voi < 0)).max() >= 0.1  # the cut cells' nodes are not the indicator's


@pytest.mark.parametrize("a, theta, loss", [(0.5, 0.1, 0.0), (0.9, 1.0, 0.0), (0.9, 1.0, 0.3), (1.2, 10.0, 0.2)])
def test_the_1_d_rate_solved_directly_is_the_fixed_point_of_the_rate_iteration(monkeypatch, a, theta, loss):
    """``_solved_rate`` (1-D: the average-cost equations on the symmetric half of the nodes)
    against the fixed-point iteration the other dimensions take, run to a span of 1e-12 r on
    the same grid and law: measured within 1.3e-15."""
    from workers.value_iteration import solver
    from workers.value_iteration.bellman import _Operator

    solution = solve(Problem(unit_scalar(a), theta, loss=loss), method="grid")
    op = solution._operator
    truncation = _Truncation(op.coordinates, theta, op.half_width, op.shape, 1e-9, 10_000, 2**30)
    arguments = (truncation.send, truncation.voi)
    keywords = dict(boundary=truncation.boundary, voi_at=truncation.voi_at)
    direct, _, _ = _attempt_rate(truncation.op, *arguments, 1e-6, 10_000, **keywords)
    monkeypatch.setattr(_Operator, "symmetric_maps", lambda self: None)
    iterated, _, converged = solver._attempt_rate(truncation.op, *arguments, 1e-12, 10_000, **keywords)
    assert converged
    assert abs(direct - iterated) <= 1e-12 * iterated


@pytest.mark.parametrize("d", [2, 3, 4])
def test_the_waiting_weights_of_a_region_mirrored_through_the_centre_are_those_of_all_its_cut_cells(
        monkeypatch, d):
    """On a grid centred at 0, a no-send region with VoI(-z) = VoI(z) (an ellipsoid) has its
    cut cells in mirrored pairs: the weights come from half of them, reflected, and are
    those of every cut cell to rounding. A region off the centre is not mirrored, and its
    weights are every cut cell's too (reflecting it would be wrong)."""
    import workers.value_iteration.region as region

    axes = (0.5 * np.arange(-6, 7),) * d
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    scales = np.linspace(1.0, 1.6, d)
    for centre in (np.zeros(d), np.full(d, 0.3)):
        def voi_at(z):
            return (((z - centre) / scales) ** 2).sum(axis=-1) - 1.3**2

        voi = voi_at(mesh)
        corners = region._over_corners((voi < 0).astype(int))
        cut = np.argwhere((corners > 0) & (corners < 2**d))
        assert region._is_mirrored(cut, corners.shape) == (not centre.any())
        weights = region._waiting_weights(axes, voi, voi_at)
        with monkeypatch.context() as patched:
            patched.setattr(region, "_is_mirrored", lambda *_: False)
            every_cell = region._waiting_weights(axes, voi, voi_at)
        assert np.abs(weights - every_cell).max() <= 1e-12
        volume = math.pi ** (d / 2) / math.gamma(d / 2 + 1) * 1.3**d * scales.prod()
        assert weights.sum() * 0.5**d == pytest.approx(volume, rel=1e-2)  # measured within 4e-3


def test_a_lines_root_search_ended_by_a_small_secant_step_finds_the_roots_evaluated_to_the_end(monkeypatch):
    """``_waiting_part`` takes a secant step below ``_ROOT_STEP`` without evaluating VoI at
    it, nor after it. On a ball cut by a 3-D grid, made wavy (a sine across it, so that
    VoI's cubic through the nodes starts the search poorly), the weights are within 3e-8 of
    those of the search evaluated until VoI itself vanishes (measured 0 to 8.5e-9 for waves
    of 0, 0.05 and 0.2), from 29% to 37% fewer evaluations. Stopped after any first secant
    step, they were 1e-6 to 5.9e-3 off."""
    import workers.value_iteration.region as region

    axes = (0.4 * np.arange(-6, 7) + 0.07,) * 3
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    for wave in (0.0, 0.05, 0.2):
        points = []

        def voi(z):
            return (z**2).sum(axis=-1) * (1 + 0.1 * z[..., 0]) - 1.3**2 + wave * np.sin(7 * z[..., 1])

        def voi_at(z):
            points.append(len(z))
            return voi(z)

        with monkeypatch.context() as patched:
            weights = region._waiting_weights(axes, voi(mesh), voi_at)
            stepped = sum(points)
            points.clear()
            patched.setattr(region, "_ROOT_STEP", 0.0)
            evaluated = region._waiting_weights(axes, voi(mesh), voi_at)
        assert np.abs(weights - evaluated).max() <= 3e-8
        assert stepped <= 0.75 * sum(points)


# --- continuity in theta on a fixed grid ----------------------------------------------------------


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_the_rate_on_a_fixed_grid_is_smooth_in_theta(loss):
    """On one grid the rate at theta (1 + j 1e-3) is a smooth decreasing curve: its second
    differences are a small part of its first. Without loss the stationary pass's rate
    was a step function of theta on a fixed grid (flat over 7 of these 8 steps, measured);
    with loss its shared cells made it smooth too, but 0.3-0.4% off."""
    model = model_of("paper")
    coordinates = _Coordinates(model, "one-step", loss)
    widths, shape = (0.35 / 0.0316, 0.6 / 0.0316), (41, 61)
    rates = []
    for j in range(-4, 5):
        truncation = _Truncation(coordinates, 1.0 + 1e-3 * j, widths, shape, 1e-10, 10_000, 2**33)
        rates.append(_attempt_rate(truncation.op, truncation.send, truncation.voi, 1e-10, 10_000,
                                   truncation.boundary, truncation.voi_at)[0])
    first, second = np.diff(rates), np.diff(rates, 2)
    assert np.all(first < 0)
    assert np.max(np.abs(second)) <= 0.05 * np.min(np.abs(first))


# --- the law's rate against its own simulation on a narrow box -------------------------------------


@pytest.mark.parametrize("loss", [0.0, 0.2])
def test_the_rate_on_a_narrow_box_counts_the_sends_beyond_it_as_simulated(loss):
    """On a box narrower than the no-send region the law sends wherever e leaves it: the
    rate counts those steps (dropping them gave 0 where 0.17 is simulated), and with losses
    the attempts that fail (the lossless rate was 0.17 where 0.22 is simulated). The
    box's edge is a jump of the law that no node resolves (the trapezoid rule's edge node
    holds a full cell, half of it beyond the box): measured -2.3% (lossless) and -0.6%
    off the simulated rate, the regulation +5.1% and +3.2%, at 0.05 sd."""
    model = model_of("paper")
    solution = solve(Problem(model, 5.0, loss=loss), half_width=(0.06, 0.1), points_per_dim=(41, 61))
    assert solution.edge_mass > 0.05  # the box is narrow: much of the law is beyond it
    simulated = simulate(model, 5.0, solution.policy, trials=2000, horizon=300, seed=7, burn_in=50, loss=loss)
    rate, se = simulated.mean_and_se(simulated.rate)
    regulation, regulation_se = simulated.mean_and_se(simulated.regulation)
    assert abs(solution.rate - rate) <= 3 * se + 0.04 * rate
    assert abs(solution.regulation - regulation) <= 3 * regulation_se + 0.08 * regulation


# --- the channel on exact rates (docs/model.md section 9) -------------------------------------------


def test_the_channels_price_meets_the_budget_on_refined_rates():
    """theta*(R) of the three loops (the paper's plant, the scalar plant, the paper's
    plant with 3 W) at R = 1: the refined grids' dJ*/dtheta at theta* sum to R, and theta*
    is within 1e-4 of where they do. Measured: 1.2e-5 (5.3e-5 at R = 0.5,
    benchmarks/channel_price.py; with the rate's jump at the roots of VoI's cubic 1.0e-4 and
    2.7e-4); on the stationary pass's rates theta* was 6.1e-4 off (4.9e-3 at R = 0.5)."""
    from systems import paper_plant, scalar_plant
    from workers.channel import BudgetSolver
    from workers.problem import Problem

    paper = paper_plant()
    noisy = Plant(A=paper.A, B=paper.B, C=paper.C, W=3 * paper.W, V=paper.V, Q=paper.Q, R=paper.R)
    models = [derive(plant) for plant in (paper, scalar_plant(), noisy)]
    budget = 1.0
    solution = BudgetSolver([Problem(model, 1.0) for model in models]).solve(budget)
    assert abs(solution.rates.sum() - budget) <= 1e-6
    theta = solution.theta
    refined = [sum(envelope_rate(model, t, solve(Problem(model, t))) for model in models)
               for t in (theta, 1.01 * theta)]
    slope = (refined[1] - refined[0]) / (0.01 * theta)
    meets = theta + (budget - refined[0]) / slope
    assert abs(theta - meets) <= 1e-4 * meets


# --- a law that almost never sends ----------------------------------------------------------------


def _rate_runs(monkeypatch):
    """The attempt rate's calls during a solve: (arguments, (rate, iterations, converged))."""
    import workers.value_iteration.solver as solver

    runs, inner = [], solver._attempt_rate

    def recorded(*args, **kwargs):
        result = inner(*args, **kwargs)
        runs.append((args, result))
        return result
    monkeypatch.setattr(solver, "_attempt_rate", recorded)
    return runs, inner


@pytest.mark.parametrize("n", [1, 2])
def test_a_law_that_never_sends_in_its_box_has_rate_0_in_a_few_iterations(monkeypatch, n):
    """a = 0.5 at theta 20: VoI < 0 on the whole box, and the rate is rounding. Measured:
    -2.4e-16 and -2.2e-16 after max_iter (10,000) iterations without the rounding floor; 0
    after 3 with it."""
    runs, _ = _rate_runs(monkeypatch)
    solution = solve(Problem(derive(Plant(A=0.5 * np.eye(n), B=np.eye(n), C=np.eye(n), W=np.eye(n),
                                          V=np.eye(n), Q=np.eye(n), R=np.eye(n))), 20.0))
    (_, (rate, iterations, converged)), = runs
    assert converged and iterations < 50
    assert 0.0 <= solution.rate < 1e-12 and solution.rate == rate


def test_a_3_d_rate_of_1e_10_stops_at_its_rounding_within_1e4_of_its_settled_value(monkeypatch):
    """The rotated isotropic 3-D plant a = 0.5 at theta 2 sends at a rate of 1.2e-10: its
    bracket cannot reach 1e-6 of it in double precision, and the solve ran its 10,000
    iterations (90 s) for a rate settled after 100. Measured: 5.6e-6 off the rate after
    200 iterations, in 12."""
    from test_four_states import _rotation

    runs, inner = _rate_runs(monkeypatch)
    solution = solve(Problem(derive(isotropic_plant(3, 0.5, _rotation(3))), 2.0))
    (args, (rate, iterations, converged)), = runs
    assert converged and iterations < 100
    settled, _, _ = inner(*args[:3], 0.0, 200, *args[5:])
    assert 1e-11 < settled < 1e-9
    assert abs(solution.rate - settled) <= 1e-4 * settled


def test_the_no_send_regions_quadrature_on_two_threads_is_the_one_threads_to_rounding(monkeypatch):
    """The rotated isotropic 4-D plant a = 0.9 at theta 1: its cut cells' moments on two
    threads (a solve alone) and on one (a Dask task) give the same rate to rounding."""
    import workers.value_iteration.region as region
    from test_four_states import _rotation
    from workers.grid_maps import solve_threads

    threads, inner = [], region._in_parts

    def recorded(part, size, count):
        threads.append(count)
        return inner(part, size, count)
    monkeypatch.setattr(region, "_in_parts", recorded)
    problem = Problem(derive(isotropic_plant(4, 0.9, _rotation(4))), 1.0)
    rates = {}
    for count in (1, 2):
        with solve_threads(count):
            rates[count] = solve(problem).rate
    assert threads == [1, 2]
    assert rates[2] == pytest.approx(rates[1], rel=1e-12)


def test_a_slowly_mixing_laws_rate_and_stationary_law_take_a_few_dozen_maps(monkeypatch):
    """The rotated isotropic 3-D plant a = 1.1, W = V = 1e-3 I at theta 2: its no-send
    region is many noise deviations across, so its chain mixes slowly. Measured: the
    stationary passes of the pilot's grid and the final one took 128 and 85 steps, and
    the rate 98 maps, by plain iteration; solved as fixed points by GMRES after 8 plain
    steps (``affine_fixed_point``), 44, 44 and 31. The rate is where a bracket of 1e-10
    puts it."""
    import workers.value_iteration.bellman as bellman
    import workers.value_iteration.solver as solver
    from test_four_states import _rotation

    calls, inner = [], solver.affine_fixed_point

    def recorded(*args, **kwargs):
        result = inner(*args, **kwargs)
        calls.append(result[1:])
        return result
    for module in (bellman, solver):
        monkeypatch.setattr(module, "affine_fixed_point", recorded)
    runs, rate_inner = _rate_runs(monkeypatch)
    solution = solve(Problem(derive(isotropic_plant(3, 1.1, _rotation(3), noise=1e-3)), 2.0))
    assert len(calls) == 3 and all(met for _, met in calls)  # the pilot's pass, the grid's, the rate
    assert all(count <= 60 for count, _ in calls), calls
    (args, _), = runs
    settled, _, converged = rate_inner(*args[:3], 1e-10, 10_000, *args[5:])
    assert converged and solution.rate == pytest.approx(settled, rel=1e-6)
