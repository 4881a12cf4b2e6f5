"""A scalar plant's law on a lossless link, solved on its no-send interval (docs/model.md section 11).

Without loss the optimal law of a 1-D plant is a threshold: in the whitened error z
(noise xi ~ N(0, 1), z' = a z + xi while waiting, z' = xi after a send) it waits while
|z| < k and sends beyond. For one threshold k a renewal cycle starts at z = xi after a
send and ends at the next one. From z in (-k, k) its expected remaining length L(z)
and distortion D(z) solve Fredholm equations of the second kind on [-k, k],

    L(z) = 1 + int_{-k}^{k} L(y) p(y | a z) dy + P_out(a z),
    D(z) = w z^2 + int_{-k}^{k} D(y) p(y | a z) dy,

with L = 1 and D = 0 where the law sends, p(y | m) the N(m, 1) density, P_out(m) the
chance that m + xi leaves [-k, k] and w the stage weight in z. The renewal-reward
theorem gives the law's cost J(k) = (theta + E D(xi)) / E L(xi) and its send rate
1 / E L(xi). Its relative value, normalized as the grid solver's (h = theta where the
law sends), is h = theta + D - J (L - 1) inside.

The optimal k is where waiting and sending are worth the same at the boundary,
h(k-) = theta (VoI(k) = 0: the smooth fit). It is found by inverse interpolation on two
batches of thresholds, each batch one stacked solve.

Nystrom's method: Gauss-Legendre panels of [0, k] at most ``PANEL`` wide (L and D are
even and smooth inside the interval, so each panel converges spectrally), the integrals
beyond [-k, k] in closed form (the normal's CDF). E h(a z + xi) anywhere is the same
quadrature at that point (Nystrom's interpolation), so the law's VoI is known on the
whole line: nothing is truncated.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from workers.problem import Problem
from workers.value_iteration.solution import Solution, voi_of_waiting

PANEL = 2.0
"""The widest Gauss-Legendre panel of [0, k], in standard deviations of xi."""

ORDER = 10
"""Gauss-Legendre nodes a panel. J was within 3.1e-14 relative, and the rate within 1.2e-10,
of the same equations on half the panels' width and twice their nodes (docs/accuracy.md,
"Scalar plants")."""

_CHECK_ORDER = 8  # the quadrature's error is estimated against this rule (J_low, J_high)
_ROUNDING = 128  # ulps of J added to that estimate: J was within it of a rule of four times the nodes over 264 plants
_FIRST = np.linspace(0.2, 1.02, 9)  # the first batch, in units of sqrt(theta / w): k* was 0.09-1 of it over 569 plants
_SECOND = 1e-3 * np.array([-1.5, -0.5, 0.0, 0.5, 1.5])  # the second batch, about the first batch's root
_MAX_HALVINGS = 3  # the panels halved at most this often for a bracket within tol
_MAX_SECOND = 4  # second batches, each about the last one's root, before the root is given up on
_MAX_SHIFTS = 8  # windows of the first batch's span tried before the root is given up on
_RATE_FLOOR = 1e-7  # a law sending more rarely is left to the grid: the equations' condition grows as 1 / rate
_DISPLAY_MARGIN = 5.0  # sd of xi that the display box extends beyond a k (where the law's states end)
_DISPLAY_POINTS = 101
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)

METHOD = (
    "the threshold law's renewal equations on its no-send interval [-k, k], by Nystrom's method "
    "on Gauss-Legendre panels; k where h(k-) = theta (VoI(k) = 0), by inverse interpolation; "
    "J_low and J_high the quadrature's error estimated against a coarser rule"
)


def solve_threshold(problem: Problem, coordinates, tol: float, max_iter: int, started: float) -> Solution | None:
    """``solve`` for a scalar plant on a lossless link: the optimal threshold law and its
    renewal equations (the module docstring). None when the law sends too rarely for
    them (a rate under 1e-7) or its threshold is not found: the grid solves it then.

    The bracket is J less and plus the difference from a coarser rule and 128 ulps, about
    1e-13 of J on panels of ``PANEL``. Where it is not within ``tol`` (J in the thousands),
    the panels are halved, up to ``_MAX_HALVINGS`` times, while the coarser rule's
    difference is more than the rounding: ``converged`` says whether it then is.
    """
    theta = problem.theta
    a, w = float(coordinates.A_white[0, 0]), float(coordinates.weight_white[0, 0])
    solved = 0
    for halvings in range(_MAX_HALVINGS + 1):
        law = _optimal_threshold(a, w, theta, PANEL / 2**halvings)
        if law is None:
            return None
        solved += law.solved
        if 2 * law.error < tol or law.error <= 2 * _rounding(law.J):
            break
    k, J, rate = law.k, law.J, law.rate
    display = max(1.0, abs(a)) * k + _DISPLAY_MARGIN
    half_width = float(abs(coordinates.from_z[0, 0])) * display
    nodes = 2 * law.nodes.size
    spacing = (2 * k / nodes,)
    return Solution(
        J=J, J_low=J - law.error, J_high=J + law.error, iterations=solved, converged=2 * law.error < tol,
        theta=theta, delay=problem.delay, tol=tol, max_iter=max_iter,
        grid=(np.linspace(-half_width, half_width, _DISPLAY_POINTS),),
        eta_low=w * k * k, eta_high=w * k * k, edge_mass=0.0, points_per_dim=(nodes,),
        half_width=(half_width,), box=(display,), spacing=spacing, box_rounds=1,
        solve_time=time.perf_counter() - started, xi_rank=1, reachable_dim=1,
        coordinates=coordinates.from_z.copy(), resolved=True, wanted_spacing=spacing,
        loss=0.0, rate=rate, regulation=J - theta * rate, tail=problem.tail, method=METHOD,
        _operator=_ThresholdLaw(coordinates, law, theta), _coefficients=law.h,
    )


@functools.cache
def _rule(order: int, panels: int, size: int) -> tuple:
    """Gauss-Legendre nodes and weights of ``panels`` equal panels of [0, 1], padded to
    ``size`` with nodes of weight 0 (at 0: they take no part in any integral)."""
    x, weights = np.polynomial.legendre.leggauss(order)
    half = 0.5 / panels
    middles = (np.arange(panels) + 0.5) / panels
    nodes, node_weights = np.zeros(size), np.zeros(size)
    nodes[:order * panels] = (middles[:, None] + half * x).ravel()
    node_weights[:order * panels] = np.tile(half * weights, panels)
    return nodes, node_weights


class _Renewal:
    """The renewal equations of the thresholds ``ks`` (shape (B,)), solved at once.

    ``orders``: the Gauss-Legendre rule of each (default ``ORDER``); every threshold
    has as many panels, at most ``panel`` sd wide at the largest k.

    Attributes
    ----------
    ks : ndarray, shape (B,)
    nodes, weights : ndarray, shape (B, q)
        The quadrature of each [0, k] (L and D are even: [-k, 0] is its mirror image).
    h : ndarray, shape (B, q)
        The relative value at the nodes.
    J, rate, smooth_fit : ndarray, shape (B,)
        The law's cost, its send rate and h(k-) - theta.
    """

    def __init__(self, a: float, w: float, theta: float, ks, orders=None, panel: float = PANEL):
        self.ks = ks = np.asarray(ks, dtype=float)
        orders = [ORDER] * ks.size if orders is None else orders
        panels = max(1, math.ceil(ks.max() / panel))
        q = max(orders) * panels
        rules = [_rule(order, panels, q) for order in orders]
        self.nodes = ks[:, None] * np.array([nodes for nodes, _ in rules])
        self.weights = ks[:, None] * np.array([weights for _, weights in rules])
        # the rows: each node, then the cycle's start z = 0 and the boundary z = k
        means = np.zeros((ks.size, q + 2))
        means[:, :q] = a * self.nodes
        means[:, q + 1] = a * ks
        kernel = _kernel(self.nodes, self.weights, means)
        leave = _leaving(means, ks[:, None])
        system = -kernel[:, :q]
        system.reshape(ks.size, -1)[:, ::q + 1] += 1.0
        right = np.empty((ks.size, q, 2))
        right[..., 0] = 1.0 + leave[:, :q]
        right[..., 1] = w * self.nodes * self.nodes
        length_distortion = np.linalg.solve(system, right)
        ends = kernel[:, q:] @ length_distortion  # (B, start and boundary, length and distortion)
        cycle = ends[:, 0, 0] + leave[:, q]  # E L(xi)
        self.J = (theta + ends[:, 0, 1]) / cycle
        self.rate = 1.0 / cycle
        self.smooth_fit = w * ks * ks + ends[:, 1, 1] - self.J * (ends[:, 1, 0] + leave[:, q + 1])
        self.h = theta + length_distortion[..., 1] - self.J[:, None] * (length_distortion[..., 0] - 1.0)


def _kernel(nodes: np.ndarray, weights: np.ndarray, means: np.ndarray) -> np.ndarray:
    """(p(y | m) + p(-y | m)) times y's quadrature weight, for nodes y (B, q) and means m
    (B, rows): shape (B, rows, q)."""
    near = nodes[:, None, :] - means[:, :, None]
    far = nodes[:, None, :] + means[:, :, None]
    return (np.exp(-0.5 * near * near) + np.exp(-0.5 * far * far)) * (weights[:, None, :] * _INV_SQRT_2PI)


def _leaving(means, k):
    """P(|m + xi| > k), xi ~ N(0, 1), for means m (and k) that broadcast."""
    return ndtr(means - k) + ndtr(-k - means)


def _lagrange(points, at: float) -> np.ndarray:
    """The weights l of the polynomial through ``points`` at ``at``: p(at) = sum_i l_i p(points_i)."""
    points = [float(x) for x in points]
    weights = []
    for i, x in enumerate(points):
        weight = 1.0
        for j, y in enumerate(points):
            if j != i:
                weight *= (at - y) / (x - y)
        weights.append(weight)
    return np.array(weights)


def _rounding(J: float) -> float:
    """The rounding allowed for in J's bracket: ``_ROUNDING`` ulps."""
    return _ROUNDING * sys.float_info.epsilon * J


def _increasing(values: np.ndarray) -> bool:
    """Whether ``values`` increase strictly, as h(k-) - theta must for its inverse to be
    interpolated (it is flat in rounding where the law almost never sends)."""
    return bool(np.all(np.diff(values) > 0))


@dataclass(frozen=True)
class _Threshold:
    """The optimal threshold law: k, its cost, its send rate, the relative value at the
    quadrature's nodes of [0, k], the quadrature's estimated error in J, and how many
    thresholds were solved."""

    k: float
    J: float
    rate: float
    nodes: np.ndarray
    weights: np.ndarray
    h: np.ndarray
    error: float
    solved: int


def _optimal_threshold(a: float, w: float, theta: float, panel: float = PANEL) -> _Threshold | None:
    """The root k* of h(k-) = theta, from two batches: ``_FIRST`` about sqrt(theta / w),
    moved until it holds a change of sign, then ``_SECOND`` about the root of the cubic
    through its four nearest points (again about the root it gives, until that lies
    within it). The law at k* is the polynomial through the second batch. None when no
    window holds the root, or no second batch does."""
    ks = math.sqrt(theta / w) * _FIRST
    solved = 0
    with np.errstate(all="ignore"):
        for _ in range(_MAX_SHIFTS):
            smooth_fit = _Renewal(a, w, theta, ks, panel=panel).smooth_fit
            solved += ks.size
            above = np.flatnonzero(smooth_fit > 0)
            if not np.all(np.isfinite(smooth_fit)):
                return None
            if above.size and above[0] > 0:
                break
            # all above: k* is below the window; none: beyond it
            ks = ks * (_FIRST[0] / _FIRST[-1]) if above.size else ks * (_FIRST[-1] / _FIRST[0])
        else:
            return None
        first = min(max(above[0] - 2, 0), ks.size - 4)
        if not _increasing(smooth_fit[first:first + 4]):
            return None
        estimate = float(_lagrange(smooth_fit[first:first + 4], 0.0) @ ks[first:first + 4])
        if not ks[above[0] - 1] <= estimate <= ks[above[0]]:  # too bent for the cubic
            return None
        for _ in range(_MAX_SECOND):
            ks = estimate * (1.0 + _SECOND)
            batch = _Renewal(a, w, theta, np.append(ks, estimate), [ORDER] * ks.size + [_CHECK_ORDER], panel)
            solved += ks.size + 1
            if not (np.all(np.isfinite(batch.J)) and _increasing(batch.smooth_fit[:-1])):
                return None
            k = float(_lagrange(batch.smooth_fit[:-1], 0.0) @ ks)
            if ks[0] <= k <= ks[-1]:
                break
            estimate = k  # the first batch's cubic was off by more than the second's span: again about k
        else:
            return None
    middle = _SECOND.size // 2
    at_k = _lagrange(ks, k)
    J, rate = float(at_k @ batch.J[:-1]), float(at_k @ batch.rate[:-1])
    if not rate >= _RATE_FLOOR:
        return None
    q = ORDER * math.ceil(ks.max() / panel)  # every node of the ORDER rule: none of its padding
    unit_nodes, unit_weights = batch.nodes[middle, :q] / ks[middle], batch.weights[middle, :q] / ks[middle]
    error = abs(float(batch.J[middle] - batch.J[-1])) + _rounding(J)
    return _Threshold(k=k, J=J, rate=rate, nodes=k * unit_nodes, weights=k * unit_weights,
                      h=at_k @ batch.h[:-1, :q], error=error, solved=solved)


class _ThresholdLaw:
    """What ``Solution`` reads of a threshold solve, as of the grid solver's ``_Operator``:
    E h(Az + xi) and VoI at any point, from h at the quadrature's nodes."""

    def __init__(self, coordinates, law: _Threshold, theta: float):
        self.coordinates = coordinates
        self.a = float(coordinates.A_white[0, 0])
        self.k, self.nodes, self.weights = law.k, law.nodes, law.weights
        self.theta = theta

    def inside(self, e: np.ndarray) -> np.ndarray:
        """True everywhere: the problem is solved on the whole line."""
        return np.ones(np.shape(e)[:-1], dtype=bool)

    def expected_h_at(self, h: np.ndarray, e: np.ndarray) -> np.ndarray:
        """E h(Az + xi) at points e of shape (..., 1), from h at the nodes (h = theta beyond k)."""
        e = np.asarray(e, dtype=float)
        means = self.a * (e.reshape(-1, 1) @ self.coordinates.to_z.T)
        inside = _kernel(self.nodes[None], self.weights[None], means.T)[0] @ h
        return (inside + self.theta * _leaving(means[:, 0], self.k)).reshape(e.shape[:-1])

    def sends(self, h: np.ndarray, e: np.ndarray, theta: float, J: float) -> np.ndarray:
        """Whether the law sends at points e of shape (..., 1): |z| >= k, where VoI(z) >= 0."""
        return np.abs(e @ self.coordinates.to_z[0]) >= self.k

    def inside_and_voi(self, h: np.ndarray, e: np.ndarray, theta: float, J: float) -> tuple:
        """``inside``, and VoI = e'We + E h(Az + xi) - J - theta, at points e of shape (..., 1)."""
        e = np.asarray(e, dtype=float)
        waiting = self.coordinates.quadratic(e) + self.expected_h_at(h, e)
        return self.inside(e), voi_of_waiting(waiting, theta, J, 0.0)
