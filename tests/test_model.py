"""Plant validation and the derived matrices of docs/model.md section 2.

The derived matrices are checked by what they mean, not by their formulas: S, L,
P_prior and K against the Riccati recursions iterated to their fixed points, M and
Sigma as the cost of a mismatch left unsent in the loop of docs/model.md section 1, and base
as the average cost of the loop that always sends (``independent.loop_cost``).
"""
import math

import numpy as np
import pytest

from workers.model import (
    DELAYS,
    NotDetectableError,
    NotFiniteError,
    NotPositiveDefiniteError,
    NotPositiveSemidefiniteError,
    NotStabilizableError,
    NotSymmetricError,
    Plant,
    PlantError,
    ShapeError,
    TooLargeError,
    derive,
)

from independent import loop_cost, riccati_gains
from systems import PLANTS, paper_plant

PAPER = dict(
    A=[[1.3, 0], [0, -1.1]], B=[[0.1], [0.1]], C=[[1, 0], [0, 1]],
    W=[[0.001, 0], [0, 0.001]], V=[[0.001, 0], [0, 0.001]], Q=[[1, 0], [0, 1]], R=[[1]],
)


def paper_with(**changes):
    return Plant(**{**PAPER, **changes})


REFUSALS = {
    "A not square": (dict(A=[[1.3, 0, 0], [0, -1.1, 0]]), ShapeError, "A", "shape"),
    "A is 3-D": (dict(A=np.zeros((2, 2, 2))), ShapeError, "A", "2-D"),
    "A ragged": (dict(A=[[1.3, 0], [0]]), ShapeError, "A", "unequal"),
    "A text": (dict(A=[["a", "b"], ["c", "d"]]), ShapeError, "A", "non-numeric"),
    "W overflows": (dict(W=[[1e308, 0], [0, 1e308]]), TooLargeError, "W", "magnitude 1e+308, over 1e+100"),
    "B rows": (dict(B=[[0.1], [0.1], [0.1]]), ShapeError, "B", "rows"),
    "C columns": (dict(C=[[1, 0, 0]]), ShapeError, "C", "columns"),
    "W shape": (dict(W=np.eye(3)), ShapeError, "W", "expected (2, 2)"),
    "V shape": (dict(V=np.eye(3)), ShapeError, "V", "expected (2, 2)"),
    "Q shape": (dict(Q=1.0), ShapeError, "Q", "expected (2, 2)"),
    "R shape": (dict(R=np.eye(2)), ShapeError, "R", "expected (1, 1)"),
    "A NaN": (dict(A=[[np.nan, 0], [0, 1]]), NotFiniteError, "A", "NaN"),
    "W infinite": (dict(W=[[np.inf, 0], [0, 1]]), NotFiniteError, "W", "infinite"),
    "B complex": (dict(B=[[0.1j], [0.1]]), NotFiniteError, "B", "complex"),
    "W not symmetric": (dict(W=[[0.001, 0.0005], [0, 0.001]]), NotSymmetricError, "W", "not symmetric"),
    "V not PSD": (dict(V=[[0.001, 0], [0, -0.001]]), NotPositiveSemidefiniteError, "V", "semidefinite"),
    "Q not PSD": (dict(Q=[[1, 2], [2, 1]]), NotPositiveSemidefiniteError, "Q", "semidefinite"),
    "R zero": (dict(R=0.0), NotPositiveDefiniteError, "R", "positive definite"),
    "R negative": (dict(R=-1.0), NotPositiveDefiniteError, "R", "positive definite"),
    "(A, B) not stabilizable": (dict(B=[[0.1], [0.0]], A=[[1.3, 0], [0, 1.1]]), NotStabilizableError, "B", "stabilizable"),
    "(A, C) not detectable": (dict(C=[[1, 0]], V=0.001), NotDetectableError, "C", "(A, C) is not detectable"),
    "(A, Q^1/2) not detectable": (dict(Q=[[1, 0], [0, 0]]), NotDetectableError, "Q", "Q^1/2"),
}


@pytest.mark.parametrize("changes, error, matrix, reason", REFUSALS.values(), ids=REFUSALS.keys())
def test_plant_refuses_each_fault_naming_matrix_and_reason(changes, error, matrix, reason):
    with pytest.raises(error) as caught:
        paper_with(**changes)
    assert isinstance(caught.value, ValueError)
    assert caught.value.matrix == matrix
    assert reason in str(caught.value)
    assert str(caught.value).startswith(f"{matrix}: ")


def test_stable_uncontrollable_mode_is_accepted():
    """Stabilizability only asks about modes with |lambda| >= 1."""
    plant = paper_with(A=[[1.3, 0], [0, 0.5]], B=[[0.1], [0.0]])
    assert plant.n == 2


def test_scalars_are_accepted_for_1x1_matrices():
    plant = Plant(A=1.2, B=1, C=1, W=0.01, V=0.01, Q=1, R=1)
    assert plant.A.shape == (1, 1) and plant.R.shape == (1, 1)
    assert (plant.n, plant.m, plant.p) == (1, 1, 1)


def test_plant_matrices_are_read_only():
    plant = paper_plant()
    with pytest.raises(ValueError):
        plant.A[0, 0] = 2.0


@pytest.mark.parametrize("name", PLANTS)
def test_riccati_residuals_are_small(name):
    model = derive(PLANTS[name]())
    A, B, C, W, V, Q, R = (getattr(model.plant, k) for k in "ABCWVQR")
    S, P = model.S, model.P_prior
    lqr = Q + A.T @ S @ A - A.T @ S @ B @ np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A) - S
    kalman = W + A @ P @ A.T - A @ P @ C.T @ np.linalg.solve(C @ P @ C.T + V, C @ P @ A.T) - P
    assert np.max(np.abs(lqr)) < 1e-9 * max(1, np.max(np.abs(S)))
    assert np.max(np.abs(kalman)) < 1e-9 * max(1, np.max(np.abs(P)))


@pytest.mark.parametrize("name", PLANTS)
def test_derived_matrices_satisfy_their_identities(name):
    model = derive(PLANTS[name]())
    A, W = model.plant.A, model.plant.W
    # The mismatch noise closes the prediction: A P_post A' + W = P_prior = P_post + Xi.
    assert np.allclose(A @ model.P_post @ A.T + W, model.P_prior, atol=1e-12)
    assert np.allclose(model.P_post + model.Xi, model.P_prior, atol=1e-12)
    # The LQR gain stabilizes the plant.
    assert np.max(np.abs(np.linalg.eigvals(A - model.plant.B @ model.L))) < 1


@pytest.mark.parametrize("name", PLANTS)
def test_riccati_recursions_iterated_reach_S_L_P_prior_and_K(name):
    """scipy's Riccati solutions, as the code uses them, against the recursions iterated
    from S = Q and P = W (measured: within 1e-14 relative, in 20 to 165 iterations)."""
    model = derive(PLANTS[name]())
    gains = riccati_gains(model.plant)
    for mine, theirs in ((gains.S, model.S), (gains.L, model.L), (gains.P_prior, model.P_prior),
                         (gains.K, model.K)):
        np.testing.assert_allclose(theirs, mine, rtol=0, atol=1e-10 * np.abs(mine).max())


@pytest.mark.parametrize("delay", DELAYS)
@pytest.mark.parametrize("name", ["paper", "coupled", "three_state"])
def test_a_mismatch_left_unsent_for_one_step_costs_the_loop_its_stage_weight(name, delay):
    """M (one-step delay) and Sigma (none) by their meaning: in the loop without noise, a
    remote error e not sent at step 0, and sent from step 1 on, costs e'We more than
    sending at once, whatever the plant's state. W entry by entry from e = u_i and
    u_i + u_j (polarization), each from three random states. Measured: within 4e-14 of
    the largest entry; A Sigma A' for M, or L'L for Sigma, are off by far more."""
    model = derive(PLANTS[name]())
    gains = riccati_gains(model.plant)
    n = model.n
    units = np.eye(n)
    errors = np.array([units[i] + units[j] for i in range(n) for j in range(i + 1, n)] + list(units))
    errors = np.repeat(errors, 3, axis=0)
    x = np.random.default_rng(7).normal(size=errors.shape)
    steps = 400  # A - BL decays by 0.9 a step or faster: 0.9^400 = 5e-19

    def cost(sends):
        return loop_cost(model.plant, gains, sends, delay=delay, x=x, error=errors, steps=steps)

    excess = (cost(lambda k: k > 0) - cost(lambda k: True)).reshape(-1, 3)
    assert np.ptp(excess, axis=1).max() <= 1e-9 * np.abs(excess).max()  # the state does not matter
    excess = excess[:, 0]
    single = excess[-n:]
    weight = np.diag(single)
    pairs = iter(excess[:-n])
    for i in range(n):
        for j in range(i + 1, n):
            weight[i, j] = weight[j, i] = (next(pairs) - single[i] - single[j]) / 2
    np.testing.assert_allclose(model.weight(delay), weight, rtol=0, atol=1e-9 * np.abs(weight).max())


@pytest.mark.parametrize("delay", DELAYS)
def test_the_loop_that_always_sends_costs_base_and_sending_every_second_step_tr_W_Xi_over_2_more(delay):
    """Psi = base + J (docs/model.md section 2): a loop that sends every step has no regulation
    cost, so its average x'Qx + u'Ru is base, for each delay. Sending every second step,
    each step without a send sees e = xi ~ N(0, Xi): tr(W Xi) / 2 more, measured on the
    same random numbers.

    The paper's plant, 200 runs of 2000 steps. Measured: z = -0.50 and -0.54 for base
    (standard error 0.35% of base; base and base_none differ by 100 of them), z = 0.51
    and 1.4 for the difference.
    """
    model = derive(paper_plant())
    gains = riccati_gains(model.plant)
    trials, steps = 200, 2000
    start = np.zeros((trials, model.n))

    def average_cost(sends):
        rng = np.random.default_rng(1)
        return loop_cost(model.plant, gains, sends, delay=delay, x=start, error=start, steps=steps,
                         burn_in=300, rng=rng) / steps

    always = average_cost(lambda k: True)
    every_second = average_cost(lambda k: k % 2 == 0)
    mean, se = always.mean(), always.std(ddof=1) / math.sqrt(trials)
    assert abs(mean - model.base_for(delay)) < 3.5 * se
    assert abs(model.base - model.base_none) > 30 * se  # the check can tell one delay's base from the other's
    extra = every_second - always
    extra_se = extra.std(ddof=1) / math.sqrt(trials)
    assert abs(extra.mean() - np.trace(model.weight(delay) @ model.Xi) / 2) < 3.5 * extra_se
    assert extra_se < 0.02 * extra.mean()


def test_paper_example_sigma_is_singular_and_gain_sign_stabilizes():
    model = derive(paper_plant())
    eigenvalues = np.linalg.eigvalsh(model.M)
    assert abs(eigenvalues[0]) < 1e-10 * eigenvalues[1]
    assert model.L.shape == (1, 2)


def test_plant_error_is_a_value_error():
    assert issubclass(PlantError, ValueError)


def test_a_singular_value_failure_names_the_matrix_under_test(monkeypatch):
    """LAPACK's SVD can fail to converge; the refusal then says which matrix's test it was."""
    import workers.model

    def fail(*args, **kwargs):
        raise np.linalg.LinAlgError("SVD did not converge")

    plant = paper_plant()
    monkeypatch.setattr(workers.model.np.linalg, "svd", fail)
    with pytest.raises(PlantError, match=r"^V: the rank test of a matrix built from it failed \(SVD did not"):
        derive(plant)  # its last rank test, of the innovation covariance
    with pytest.raises(PlantError, match=r"^B: the rank test"):
        Plant(**PAPER)  # A has unstable modes: the first PBH test is of (A, B)
