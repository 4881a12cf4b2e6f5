"""References written from docs/model.md alone: nothing here imports the code under test.

``dense_reference`` solves the scheduling problem of docs/model.md section 3 as a dense,
cell-based MDP, for a diagonal A and a diagonal Xi: then the waiting transition is a
product of one 1-D matrix per axis, so a fine 2-D grid costs two small matrix
products per iteration (no 13 GB transition matrix). Each cell carries the exact
Gaussian mass of landing in it; h is constant on cells. Its error falls as the cell
width squared, so ``richardson`` of two widths (one twice the other) is accurate far
below the 1e-4 the solver claims.

``simulate`` is the plain time-domain Monte Carlo of the mismatch, with the cost split
spelled out from the stage cost g(e, delta) = theta delta + (1 - delta) e'We.

``riccati_gains`` iterates the Riccati recursions of docs/model.md section 2 (the code solves
them with scipy), and ``loop_cost`` simulates the whole loop of section 1 with them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr


PAPER_BOXES = {0.2: (8, 13), 1.0: (7, 14), 5.0: (10, 18)}
"""theta: half-width of the dense box per axis, in noise sd, for the paper's example. Each
holds the stationary law: growing it by 2-4 sd (to 10 x 15, 9 x 17, 12 x 21) moved the
dense J by under 1e-15."""


@dataclass(frozen=True)
class DenseSolution:
    J: float
    J_low: float
    J_high: float
    iterations: int
    centers: tuple
    """Cell centres per axis of e."""
    h: np.ndarray
    """h on the cells, h(0) = 0 (the centre cell is centred at e = 0)."""
    send: np.ndarray
    """The optimal decision on the cells: waiting costs at least as much as sending."""


def _axis(a: float, std: float, half_width_sd: float, width_sd: float):
    """Cell centres, waiting masses wait[i, j] = P(a c_i + xi in cell j), restart masses."""
    count = 2 * int(math.ceil(half_width_sd / width_sd)) + 1
    edges = (np.arange(count + 1) - count / 2) * width_sd * std
    centers = (edges[1:] + edges[:-1]) / 2
    wait = np.diff(ndtr((edges[None, :] - a * centers[:, None]) / std), axis=1)
    restart = np.diff(ndtr(edges / std))
    return centers, wait, restart


def dense_reference(model, theta: float, half_width_sd, width_sd: float, *, tol: float = 1e-10,
                    max_iter: int = 5000, weight=None) -> DenseSolution:
    """Relative value iteration on cells of ``width_sd`` noise standard deviations.

    Parameters
    ----------
    model : workers.model.Model
        Only its A, Xi and M (or ``weight``) are read; A and Xi must be diagonal.
    half_width_sd : sequence of float
        Half-width of the box per axis, in standard deviations of xi. Mass that leaves
        the box is one more state, which sends.
    """
    A, Xi = np.asarray(model.plant.A, float), np.asarray(model.Xi, float)
    n = A.shape[0]
    if np.any(A != np.diag(np.diag(A))) or np.any(Xi != np.diag(np.diag(Xi))):
        raise ValueError("dense_reference: A and Xi must be diagonal")
    weight = np.asarray(model.M if weight is None else weight, float)
    std = np.sqrt(np.diag(Xi))
    axes = [_axis(A[i, i], std[i], half_width_sd[i], width_sd) for i in range(n)]
    centers = tuple(axis[0] for axis in axes)
    mesh = np.stack(np.meshgrid(*centers, indexing="ij"), axis=-1)
    stage = np.einsum("...i,ij,...j->...", mesh, weight, mesh)
    restart = axes[0][2]
    stays = axes[0][1].sum(axis=1)
    for _, wait, mass in axes[1:]:
        restart = np.multiply.outer(restart, mass)
        stays = np.multiply.outer(stays, wait.sum(axis=1))
    center = tuple(len(c) // 2 for c in centers)

    def expected_on_cells(h):
        for axis, (_, wait, _) in enumerate(axes):
            h = np.moveaxis(np.tensordot(wait, h, axes=([1], [axis])), 0, axis)
        return h

    h = np.zeros(stage.shape)
    h_out = 0.0
    for iteration in range(1, max_iter + 1):
        send_value = theta + float(np.sum(restart * h)) + (1 - restart.sum()) * h_out
        wait_value = stage + expected_on_cells(h) + (1 - stays) * h_out
        Th = np.minimum(send_value, wait_value)
        difference = Th - h
        J_low = min(float(difference.min()), send_value - h_out)
        J_high = max(float(difference.max()), send_value - h_out)
        h, h_out = Th - Th[center], send_value - Th[center]
        if J_high - J_low < tol:
            break
    J = float(np.sum(restart * h)) + (1 - restart.sum()) * h_out  # E h(xi), with h(0) = 0
    send = wait_value >= send_value
    return DenseSolution(J=J, J_low=J_low, J_high=J_high, iterations=iteration, centers=centers,
                         h=h, send=send)


def richardson(coarse: float, fine: float) -> float:
    """The limit of a quantity with an error ~ width^2, from widths 2w and w."""
    return fine + (fine - coarse) / 3


@dataclass(frozen=True)
class Simulated:
    """Per-trial averages, shape (trials,): cost, rate (of delta) and regulation."""

    cost: np.ndarray
    rate: np.ndarray
    regulation: np.ndarray

    @staticmethod
    def mean_and_se(values: np.ndarray) -> tuple[float, float]:
        return float(values.mean()), float(values.std(ddof=1) / math.sqrt(values.size))


def simulate(model, theta: float, send_rule, *, trials: int, horizon: int, seed: int,
             burn_in: int = 0, weight=None, observe=None, loss: float = 0.0) -> Simulated:
    """e[k+1] = (1 - delta gamma) A e + xi from e = 0; g = theta delta + (1 - delta gamma) e'We.

    gamma = 1 but with probability ``loss`` (docs/model.md section 8; its coins from a stream
    of their own); ``rate`` counts attempts (delta). ``observe(e, delta)``, if given, is
    called at every measured step.
    """
    rng = np.random.default_rng(seed)
    coins = np.random.default_rng([seed, 1])
    A = np.asarray(model.plant.A, float)
    weight = np.asarray(model.M if weight is None else weight, float)
    noise = _psd_factor(model.Xi)
    e = np.zeros((trials, model.n))
    sends = np.zeros(trials)
    regulation = np.zeros(trials)
    for step in range(burn_in + horizon):
        delta = np.asarray(send_rule(e), dtype=bool)
        delivered = delta & (coins.random(trials) >= loss) if loss else delta
        if step >= burn_in:
            sends += delta
            regulation += np.where(delivered, 0.0, np.einsum("ti,ij,tj->t", e, weight, e))
            if observe is not None:
                observe(e, delta)
        e = np.where(delivered[:, None], 0.0, e @ A.T) + rng.standard_normal(e.shape) @ noise.T
    rate, regulation = sends / horizon, regulation / horizon
    return Simulated(cost=theta * rate + regulation, rate=rate, regulation=regulation)


@dataclass(frozen=True)
class Gains:
    """The fixed points of the Riccati recursions and the gains they give."""

    S: np.ndarray
    L: np.ndarray
    P_prior: np.ndarray
    K: np.ndarray
    iterations: int


def riccati_gains(plant, *, max_iter: int = 100_000, rtol: float = 1e-15) -> Gains:
    """S and P_prior by iterating the LQR and Kalman Riccati recursions from S = Q and
    P = W until they stop moving; L = (R + B'SB)^-1 B'SA and K = P C'(C P C' + V)^-1."""
    A, B, C, W, V, Q, R = (np.asarray(getattr(plant, name), float) for name in "ABCWVQR")
    S, P = Q.copy(), W.copy()
    for iteration in range(1, max_iter + 1):
        S_next = Q + A.T @ S @ A - A.T @ S @ B @ np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
        P_next = W + A @ P @ A.T - A @ P @ C.T @ np.linalg.solve(C @ P @ C.T + V, C @ P @ A.T)
        moved = max(np.abs(new - old).max() / np.abs(new).max() for new, old in ((S_next, S), (P_next, P)))
        S, P = (S_next + S_next.T) / 2, (P_next + P_next.T) / 2
        if moved < rtol:
            break
    L = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
    K = np.linalg.solve(C @ P @ C.T + V, C @ P).T
    return Gains(S=S, L=L, P_prior=P, K=K, iterations=iteration)


def loop_cost(plant, gains: Gains, sends, *, delay: str, x, error, steps: int, burn_in: int = 0,
              rng=None) -> np.ndarray:
    """The sum of x'Qx + u'Ru over ``steps`` steps (after ``burn_in``) of the loop of docs/model.md
    section 1, per trial.

    Parameters
    ----------
    x, error : ndarray, shape (trials, n)
        The plant's start, and the remote predictor's error: xc = xs + error, with the
        sensor's estimate xs starting at x.
    sends : callable
        sends(k) is delta[k], the same for every trial.
    delay : {"one-step", "none"}
        u = -L xc with the one-step delay; u = -L xs at a send and -L xc otherwise without it.
        Either way the remote then predicts xc = A (xs if delta else xc) + B u.
    rng : numpy.random.Generator, optional
        The source of w and v; None for a loop without noise.
    """
    A, B, C, W, V, Q, R = (np.asarray(getattr(plant, name), float) for name in "ABCWVQR")
    L, K = gains.L, gains.K
    w_factor, v_factor = (_psd_factor(W), _psd_factor(V)) if rng is not None else (None, None)
    x = np.array(x, dtype=float)
    xs = x.copy()
    xc = xs + error
    total = np.zeros(len(x))
    for k in range(burn_in + steps):
        delta = bool(sends(k))
        held = xs if delta else xc
        u = -(xc if delay == "one-step" else held) @ L.T
        if k >= burn_in:
            total += np.einsum("ti,ij,tj->t", x, Q, x) + np.einsum("ti,ij,tj->t", u, R, u)
        x = x @ A.T + u @ B.T
        if rng is not None:
            x += rng.standard_normal(x.shape) @ w_factor.T
        y = x @ C.T
        if rng is not None:
            y += rng.standard_normal(y.shape) @ v_factor.T
        predicted = xs @ A.T + u @ B.T
        xs = predicted + (y - predicted @ C.T) @ K.T
        xc = held @ A.T + u @ B.T
    return total


def _psd_factor(covariance: np.ndarray) -> np.ndarray:
    """F with F F' = covariance (which may be singular)."""
    eigenvalues, vectors = np.linalg.eigh(covariance)
    return vectors * np.sqrt(np.clip(eigenvalues, 0, None))


def dense_lossy_scalar(a: float, weight: float, std: float, theta: float, loss: float, *,
                       half_width_sd: float, width_sd: float, tol: float = 1e-12,
                       max_iter: int = 20_000) -> float:
    """J* of the scalar lossy problem of docs/model.md section 8, as a dense cell MDP.

    e[k+1] = (1 - delta gamma) a e + xi, xi ~ N(0, std^2), gamma ~ Bernoulli(1 - loss);
    stage cost theta delta + (1 - delta gamma) weight e^2. The Bellman operator is

        (T h)(e) = min{ N(e), theta + (1 - loss) E h(xi) + loss N(e) },  N(e) = weight e^2 + E h(a e + xi),

    on cells of ``width_sd`` noise sd over |e| <= ``half_width_sd`` sd, each cell carrying
    the exact Gaussian mass of landing in it; mass beyond the box lands in the edge
    cells (the box must be wide enough for that not to matter: check by growing it).
    """
    count = 2 * int(math.ceil(half_width_sd / width_sd)) + 1
    edges = (np.arange(count + 1) - count / 2) * width_sd * std
    centers = (edges[1:] + edges[:-1]) / 2
    bounds = edges.copy()
    bounds[0], bounds[-1] = -np.inf, np.inf
    wait = np.diff(ndtr((bounds[None, :] - a * centers[:, None]) / std), axis=1)
    restart = np.diff(ndtr(bounds / std))
    stage = weight * centers**2
    h = np.zeros(count)
    for _ in range(max_iter):
        expected_restart = restart @ h
        waiting = stage + wait @ h
        Th = np.minimum(waiting, theta + (1 - loss) * expected_restart + loss * waiting)
        difference = Th - h
        h = Th - Th[count // 2]
        if np.ptp(difference) < tol:
            break
    return float(restart @ h)  # J* = E h(xi), with h(0) = 0


def dense_joint_reference(models, theta: float, half_width_sd, width_sd: float, *, losses=(0.0, 0.0),
                          tol: float = 1e-11, max_iter: int = 20_000) -> DenseSolution:
    """The joint problem of two scalar loops on one slot (docs/model.md section 12), as a dense
    cell-based MDP: relative value iteration over nobody, loop 1, loop 2 on cells of
    ``width_sd`` noise standard deviations, exact Gaussian cell masses, h constant on cells.

    The joint transitions are products of the loops' 1-D ones: waiting moves e to
    (a1 e1 + xi1, a2 e2 + xi2), a delivered send of loop 1 to (xi1, a2 e2 + xi2). Mass that
    leaves the box stays in its edge cell (the edge cells reach to infinity). The operator
    is averaged with the identity (h <- (h + Th) / 2), which removes the period two of
    alternating sends without moving J. ``send`` holds the action (0, 1, 2) on the cells.
    """
    axes, weights = [], []
    for model, half_width in zip(models, half_width_sd):
        a, std = float(model.plant.A[0, 0]), math.sqrt(float(model.Xi[0, 0]))
        count = 2 * int(math.ceil(half_width / width_sd)) + 1
        edges = (np.arange(count + 1) - count / 2) * width_sd * std
        centers = (edges[1:] + edges[:-1]) / 2
        edges[0], edges[-1] = -np.inf, np.inf
        wait = np.diff(ndtr((edges[None, :] - a * centers[:, None]) / std), axis=1)
        restart = np.diff(ndtr(edges / std))
        axes.append((centers, wait, restart))
        weights.append(float(model.M[0, 0]) * centers**2)
    return _joint_iteration(axes, weights, theta, losses, tuple(len(c) // 2 for c, _, _ in axes), tol, max_iter)


def radial_joint_reference(loops, theta: float, reach_sd, width_sd: float, *, losses=(0.0, 0.0),
                           tol: float = 1e-11, max_iter: int = 20_000) -> DenseSolution:
    """The joint problem of two isotropic loops on one slot (docs/model.md sections 10 and
    12) as a dense MDP over their radii (r1, r2) = (|e1|, |e2|).

    Each loop is (n, a, weight, std): A = a U with U orthogonal, the stage cost
    weight |e|^2 and xi ~ N(0, std^2 I_n). |a U e + xi|^2 / std^2 is noncentral chi-square
    with n degrees of freedom and noncentrality (a |e| / std)^2 whatever the direction of
    e (the Rice distribution of |.| for n = 2, the folded normal for n = 1), and a reset
    leaves |xi|, chi with n degrees of freedom: so the joint Bellman equation keeps
    h(e1, e2) = h(|e1|, |e2|), and the joint problem is this 2-D one. Cells of
    ``width_sd`` noise sd in r_i on [0, reach_sd[i]] (the last cell reaches to infinity),
    exact cell masses from those distributions, h constant on cells, the same relative
    value iteration as ``dense_joint_reference`` (h(0, 0) = 0 in the first cell).
    ``centers`` are the radii of the cells' midpoints.
    """
    from scipy.stats import chi2, ncx2

    axes, weights = [], []
    for (n, a, weight, std), reach in zip(loops, reach_sd):
        count = int(math.ceil(reach / width_sd))
        edges = np.arange(count + 1) * width_sd * std
        centers = (edges[1:] + edges[:-1]) / 2
        squared = (edges / std) ** 2
        squared[-1] = np.inf
        wait = np.diff(ncx2.cdf(squared[None, :], n, (a * centers[:, None] / std) ** 2), axis=1)
        restart = np.diff(chi2.cdf(squared, n))
        axes.append((centers, wait, restart))
        weights.append(weight * centers**2)
    return _joint_iteration(axes, weights, theta, losses, (0, 0), tol, max_iter)


def _joint_iteration(axes, weights, theta, losses, center, tol, max_iter) -> DenseSolution:
    """Relative value iteration of the joint problem over nobody, loop 1, loop 2 on product
    cells: ``axes`` holds each loop's (centres, waiting masses, reset masses)."""
    (c1, wait1, restart1), (c2, wait2, restart2) = axes
    stage1, stage2 = weights[0][:, None], weights[1][None, :]
    q1, q2 = losses
    h = np.zeros((len(c1), len(c2)))
    for iteration in range(1, max_iter + 1):
        waiting = wait1 @ h @ wait2.T
        first = (restart1 @ h @ wait2.T)[None, :]
        second = (wait1 @ h @ restart2)[:, None]
        values = np.stack([stage1 + stage2 + waiting,
                           theta + stage2 + (1 - q1) * first + q1 * (stage1 + waiting),
                           theta + stage1 + (1 - q2) * second + q2 * (stage2 + waiting)])
        Th = values.min(axis=0)
        difference = Th - h
        J_low, J_high = float(difference.min()), float(difference.max())
        if J_high - J_low < tol:
            break
        h = (h + Th) / 2
        h = h - h[center]
    return DenseSolution(J=(J_low + J_high) / 2, J_low=J_low, J_high=J_high, iterations=iteration,
                         centers=(c1, c2), h=h, send=values.argmin(axis=0))
