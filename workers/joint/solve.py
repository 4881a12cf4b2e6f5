"""Two loops on one slot, solved exactly: the joint average-cost problem (docs/model.md section 12).

The Lagrangian bound of the channel (``workers.channel``) lets two loops send in the same
step. The exact optimum of one slot is the joint problem on e = (e1, e2):

    J + h(e) = min over a in {0, 1, 2} of Q_a(e),
    Q_0(e) = e1'W1 e1 + e2'W2 e2 + E h(A1 e1 + xi1, A2 e2 + xi2)                       (nobody)
    Q_1(e) = theta + e2'W2 e2 + (1 - q1) E h(xi1, A2 e2 + xi2) + q1 (e1'W1 e1 + E h(A e + xi))
    Q_2(e) = theta + e1'W1 e1 + (1 - q2) E h(A1 e1 + xi1, xi2) + q2 (e2'W2 e2 + E h(A e + xi))

with q_i loop i's drop probability and theta the price of a send (theta = 0: a free single
slot, whose optimum is work-conserving). The solver is the single loop's machinery on the
joint plant blockdiag(A1, A2) (``value_iteration._Operator``): with block-diagonal
coordinates z the Gaussian convolution F = h * N(0, Xi) is computed once per iteration,
E h(Ae + xi) = F(Ae) is its spline at Az as for one loop, and the expectation after a send
of loop 1 is the same spline at (0, A2 z2): a function of z2 alone, read on loop 2's own
sub-grid and broadcast (and the same for loop 2).

Beyond the box is one more state, which pays the largest stage cost on the box's faces
and restarts at (xi1, xi2); the box (7.5 sd of xi in 2-D, 10 sd in 3-D, 9 sd in 4-D at first)
is grown per axis from the stationary law until the probability of leaving it is below
1e-7 (or the grown box is over MAX_POINTS: then the last box stays, with its edge_mass). The truncated operator is monotone and commutes with constants, so the span of
Th - h still brackets its own J. The joint h = min(Q_0, Q_1, Q_2) has a kink wherever two
actions tie: the single loop's kink correction (``value_iteration._kink_correction``) is
applied along the sends' switching curve and, with theta > 0, along the idle region's
boundary. At theta = 0 the law is work-conserving (nobody ties with loop i's send where
e_i = 0, and is never chosen).

The joint law is simulated, and compared with the schedulers, in ``workers.joint.runs``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import scipy.linalg

from workers.errors import ArgumentError, WorkersError
from workers.grid_maps import interpolation_matrix
from workers.model import Plant, derive
from workers.problem import Problem
from workers.stopping import checkpoint
from workers.value_iteration import (MAX_MEMORY_BYTES, MAX_POINTS, DimensionError, GridTooLargeError,
                                     _Coordinates, _format_box, _format_bytes, _initial_half_width, _odd_points,
                                     _kink_correction, _Operator, _send_share, _out_center, memory_estimate)

__all__ = ["JointSolution", "solve_joint", "joint_refusal", "joint_memory", "JointError", "JOINT_SPACING",
           "MAX_JOINT_DIM", "NOBODY"]

MAX_JOINT_DIM = 4
"""The joint state's largest dimension n1 + n2 (the grid machinery's, docs/model.md section 10)."""

JOINT_SPACING = {2: 0.1, 3: 0.4, 4: 0.5}
"""Grid spacing of the joint grid, in standard deviations of xi per whitened axis, by n1 + n2."""

NOBODY = 0
"""The action "nobody sends"; 1 and 2 are the loops."""

_EDGE_TOLERANCE = 1e-7  # the stationary probability of leaving the box, at most
_BOX_GROWTH = 1.5
_FIRST_BOX = {2: 7.5, 3: 10.0, 4: 9.0}  # 4-D: 37^4 nodes at 0.5 sd, within MAX_POINTS[4]
_BOX_MARGIN = 3.0  # sd of xi beyond where the stationary law lives
_MAX_BOX_ROUNDS = 5
_PILOT_COARSENING = {2: 4.0, 3: 2.0, 4: 2.0}  # the pilot's spacing over JOINT_SPACING, by n1 + n2
_PILOT_TOL = 1e-7  # the pilot's span (its J is not kept: only its box)
_EXTRA_ARRAYS = 8  # the three actions' values and their minimum, in arrays of the nodes
_BLOCK_RTOL = 1e-12
_TIE_RTOL = 1e-12
_KINK_EVERY = 3  # iterations per recomputation of the kink correction


class JointError(WorkersError):
    """A joint problem the solver does not take (the message says why)."""


@dataclass(frozen=True)
class JointSolution:
    """The joint optimum of two loops on one slot.

    Attributes
    ----------
    J, J_low, J_high : float
        J_joint and its bracket (span stopping rule).
    theta : float
        The price of a send (0: a free single slot).
    losses : tuple of float
        (q1, q2).
    iterations : int
    converged : bool
    tol : float
    rates : ndarray, shape (2,)
        Each loop's stationary attempt rate under the joint law.
    idle : float
        The stationary probability that nobody sends.
    regulation : float
        J - theta (rate1 + rate2): the total regulation, sum_i E (1 - delta_i gamma_i) e_i'W_i e_i.
    edge_mass : float
        The stationary probability of leaving the box.
    grid : tuple of ndarray
        The axes of z (n1 + n2 of them); e = coordinates @ z.
    coordinates : ndarray, shape (n1 + n2, n1 + n2)
        Block diagonal: e_i depends on loop i's axes only.
    h : ndarray, shape of the grid
    action : ndarray of int, shape of the grid
        The law on the nodes: 0 nobody, 1 or 2 the loop that sends.
    points_per_dim, box, spacing : tuple
        Nodes per axis, half-widths and spacing in sd of xi (z units).
    box_rounds, pilot_rounds : int
        The final grid's rounds of box growth (1: the pilot's box held) and the pilot's
        (0 when the box or the points were given).
    solve_time : float
    sizes : tuple of int
        (n1, n2).
    """

    J: float
    J_low: float
    J_high: float
    theta: float
    losses: tuple
    iterations: int
    converged: bool
    tol: float
    rates: np.ndarray
    idle: float
    regulation: float
    edge_mass: float
    grid: tuple
    coordinates: np.ndarray
    h: np.ndarray
    action: np.ndarray
    points_per_dim: tuple
    box: tuple
    spacing: tuple
    box_rounds: int
    pilot_rounds: int
    solve_time: float
    sizes: tuple
    method: str = ("relative value iteration on the joint grid of two loops (block-diagonal whitened "
                   "coordinates) over nobody, loop 1, loop 2; one Gaussian convolution of h per iteration "
                   "by the trapezoid rule, cubic-spline interpolation at (A1 z1, A2 z2), (0, A2 z2) and "
                   "(A1 z1, 0); beyond the box h is the largest value on its faces")
    _operator: "_JointOperator" = field(repr=False, default=None)
    _coefficients: np.ndarray = field(repr=False, default=None)

    def values(self, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
        """Q_a(e) - J for a = 0, 1, 2 at points e1 (..., n1), e2 (..., n2): shape (3, ...);
        NaN where a spline point leaves the output grid."""
        return self._operator.values_at(self._coefficients, e1, e2, self.J)

    def policy(self, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
        """The joint law at points e1 (..., n1), e2 (..., n2): 0 (nobody), 1 or 2.

        Beyond the box (and where a value is NaN) the loop with the larger e_i'W_i e_i sends.
        At theta = 0 nobody is never chosen.

        Returns
        -------
        ndarray of int, shape (...)
        """
        op = self._operator
        e1, e2 = np.asarray(e1, dtype=float), np.asarray(e2, dtype=float)
        values = self.values(e1, e2)
        with np.errstate(invalid="ignore"):
            ranked = np.where(np.isfinite(values), values, np.inf)
            if self.theta == 0:
                ranked[0] = np.inf  # work-conserving (``_choose``)
            chosen = np.argmin(ranked, axis=0)
        inside = op.inside(e1, e2) & np.all(np.isfinite(values), axis=0)
        fallback = np.where(op.quadratic(0, e1) >= op.quadratic(1, e2), 1, 2)
        return np.where(inside, chosen, fallback)


def _block_diagonal(*matrices) -> np.ndarray:
    return scipy.linalg.block_diag(*[np.atleast_2d(m) for m in matrices])


def _joint_model(problems):
    """The derived model of the plant blockdiag(loop 1, loop 2): its matrices are the loops' side by side."""
    plants = [p.model.plant for p in problems]
    joint = Plant(**{name: _block_diagonal(*[getattr(plant, name) for plant in plants])
                     for name in ("A", "B", "C", "W", "V", "Q", "R")})
    return derive(joint)


def _check_problems(problems) -> tuple:
    problems = tuple(problems)
    if len(problems) != 2 or not all(isinstance(p, Problem) for p in problems):
        raise ArgumentError("problems: must be exactly two workers.problem.Problem (the two loops)")
    if problems[0].delay != problems[1].delay:
        raise ArgumentError("problems: the two loops must have the same delay")
    return problems


def _check_theta(theta) -> float:
    value = float(theta) if isinstance(theta, (int, float, np.integer, np.floating)) and not isinstance(
        theta, (bool, np.bool_)) else math.nan
    if not (math.isfinite(value) and value >= 0):
        raise ArgumentError(f"theta: must be a finite number >= 0, got {theta!r}")
    return value


def dimension_refusal(sizes) -> str | None:
    """Why two loops of ``sizes`` states are refused; None when they are not."""
    total = sum(sizes)
    if total <= MAX_JOINT_DIM:
        return None
    return (f"the two loops have {' + '.join(str(n) for n in sizes)} = {total} joint states; the joint "
            f"solver supports at most {MAX_JOINT_DIM} (docs/model.md section 12)")


class _JointCoordinates:
    """The joint plant's coordinates, checked block diagonal (loop 1's axes first)."""

    def __init__(self, problems):
        self.sizes = tuple(p.n for p in problems)
        refusal = dimension_refusal(self.sizes)
        if refusal:
            raise DimensionError(refusal)
        self.coordinates = _Coordinates(_joint_model(problems), problems[0].delay, 0.0)
        n1, d = self.sizes[0], sum(self.sizes)
        if self.coordinates.reachable_dim != d:
            raise JointError(f"the loops' noise reaches {self.coordinates.reachable_dim} of their {d} joint "
                             f"states; the joint solver needs each loop's noise to reach all its states")
        T = self.coordinates.from_z
        scale = np.abs(T).max()
        if np.abs(T[:n1, n1:]).max() > _BLOCK_RTOL * scale or np.abs(T[n1:, :n1]).max() > _BLOCK_RTOL * scale:
            raise JointError("the joint grid's coordinates mix the two loops (their plants share a mode the "
                             "block coordinates cannot separate); the joint solver needs them apart")
        self.slices = (slice(0, n1), slice(n1, d))


def _shape(widths, spacing) -> tuple:
    return tuple(_odd_points(w, s) for w, s in zip(widths, spacing))


def joint_memory(shape, out_shape, spacing, coordinates) -> int:
    """Bytes the joint solve allocates on this grid: the single loop's estimate of the same
    grid (``value_iteration.memory_estimate``) and the joint actions' arrays."""
    return memory_estimate(shape, out_shape, spacing, blocks=coordinates.blocks, correlated=coordinates.correlated,
                           triangular=coordinates.triangular) + _EXTRA_ARRAYS * 8 * math.prod(shape)


def _grid_bytes(coordinates, widths, spacing) -> tuple:
    shape = _shape(widths, spacing)
    used = tuple(2 * w / (k - 1) for w, k in zip(widths, shape))
    out_shape = tuple(2 * c + 1 for c in _out_center(coordinates.A_white, widths, used))
    return shape, joint_memory(shape, out_shape, used, coordinates)


def _first_box(coordinates, theta: float) -> np.ndarray:
    """The single loop's first box rule on the joint plant, at least _FIRST_BOX sd: one
    slot leaves each loop waiting about every other step, and its stationary law reaches
    further than a lone loop's. Two unstable scalar loops leave 4e-9 beyond 7.5 sd; the
    paper's plant with the scalar one 5e-7 beyond 8 sd and 3e-9 beyond 10 sd (J moved
    by 8e-6 from 8 to 10 sd, by 7e-8 from 10 to 12). Two of the paper's plants (4 joint
    states) leave 4.7e-7 beyond 9 sd, and the next box is over MAX_POINTS[4]: that solve
    keeps its 9 sd box and reports its edge_mass."""
    d = coordinates.reachable_dim
    return np.maximum(_initial_half_width(coordinates, max(theta, 1e-12)), _FIRST_BOX[d])


def joint_refusal(problems, theta: float = 0.0, max_memory: int = MAX_MEMORY_BYTES) -> str | None:
    """Why ``solve_joint(problems, theta)`` would be refused before it runs; None when it
    would not: more than MAX_JOINT_DIM joint states, coordinates that mix the loops, or
    a first grid over ``max_memory`` or MAX_POINTS."""
    problems = _check_problems(problems)
    try:
        joint = _JointCoordinates(problems)
    except (DimensionError, JointError) as error:
        return str(error)
    coordinates = joint.coordinates
    d = coordinates.reachable_dim
    widths = _first_box(coordinates, _check_theta(theta))
    shape, need = _grid_bytes(coordinates, widths, np.full(d, JOINT_SPACING[d]))
    nodes = " x ".join(str(k) for k in shape)
    grid = f"the joint grid of {nodes} = {math.prod(shape):,} points (a box of {_format_box(widths)} sd of xi)"
    if need > max_memory:
        return f"{grid} needs about {_format_bytes(need)}, over the limit of {_format_bytes(max_memory)}"
    if math.prod(shape) > MAX_POINTS[d]:
        return f"{grid} is over the limit of {MAX_POINTS[d]:,} points of a {d}-D grid"
    return None


class _JointOperator:
    """The joint Bellman operator on one box: the single loop's operator on the joint
    plant, and the spline maps of the two sends on each loop's sub-grid."""

    def __init__(self, joint: _JointCoordinates, problems, widths, shape, max_memory):
        self.joint = joint
        coordinates = joint.coordinates
        self.op = op = _Operator(coordinates, widths, shape, max_memory)
        need = joint_memory(op.shape, op.out_shape, op.spacing, coordinates)
        if need > max_memory:
            raise GridTooLargeError(f"the joint grid of {' x '.join(map(str, op.shape))} points needs about "
                                    f"{_format_bytes(need)}, over the limit of {_format_bytes(max_memory)}")
        self.shape, d = op.shape, len(op.shape)
        self.losses = tuple(p.loss for p in problems)
        weight = coordinates.weight_white
        self.quad = []  # loop i's e_i'W_i e_i, broadcast over the joint grid
        self.sends = []  # loop i sends: the spline at (0, A_j z_j) on loop j's sub-grid
        for i, own in enumerate(joint.slices):
            other = joint.slices[1 - i]
            self.quad.append(self._on_own(own, weight[own, own]))
            mesh = np.stack(np.meshgrid(*op.axes[other], indexing="ij"), axis=0).reshape(other.stop - other.start, -1)
            z = np.zeros((d, mesh.shape[1]))
            z[other] = mesh
            matrix = interpolation_matrix(op._positions(coordinates.A_white @ z), op.out_shape)
            broadcast = [1] * d
            broadcast[other] = self.shape[other]
            self.sends.append((matrix, tuple(broadcast)))
        # the sends' transposes (``stationary``): views in CSC, no copy (a CSR copy's row
        # pointers run over the output grid: 88 MiB more at 4 joint states)
        self.landings = [matrix.T for matrix, _ in self.sends]
        self.center = op.center

    def _on_own(self, own: slice, weight: np.ndarray) -> np.ndarray:
        d = len(self.shape)
        mesh = np.stack(np.meshgrid(*self.op.axes[own], indexing="ij"), axis=0).reshape(own.stop - own.start, -1)
        values = np.einsum("iq,ij,jq->q", mesh, weight, mesh)
        broadcast = [1] * d
        broadcast[own] = self.shape[own]
        return values.reshape(broadcast)

    def action_values(self, h: np.ndarray, h_out: float, theta: float):
        """(coefficients, Q_0, Q_1, Q_2) on the nodes for the relative value h (h_out beyond the box)."""
        op = self.op
        coefficients = op.coefficients(h, h_out)
        waiting = op.expected_h_on_grid(coefficients)
        flat = coefficients.ravel()
        sent = [(matrix @ flat).reshape(shape) for matrix, shape in self.sends]
        quad1, quad2 = self.quad
        q1, q2 = self.losses
        nobody = quad1 + quad2 + waiting
        first = theta + quad2 + (1 - q1) * sent[0] + q1 * (quad1 + waiting)
        second = theta + quad1 + (1 - q2) * sent[1] + q2 * (quad2 + waiting)
        return coefficients, nobody, first, second

    def _landed(self, on_output: np.ndarray) -> np.ndarray:
        """The transpose of the smoothing and prefilter: output-grid weights to the nodes."""
        op = self.op
        if op.smoothing is not None:
            return op.smoothing.adjoint(on_output)
        for axis, axis_map in enumerate(op.maps):
            on_output = axis_map.adjoint(on_output, axis)
        return on_output

    def stationary(self, shares, iterations: int, tol: float = 1e-10):
        """The stationary law on the nodes under the law's ``shares`` (of nobody, loop 1
        and loop 2 in each node's cell, ``_shares``), and the mass out of the box (which
        restarts at (xi1, xi2))."""
        op = self.op
        restart = op.restart
        q1, q2 = self.losses
        mass = restart.copy()
        out = 1.0 - mass.sum()
        d = len(self.shape)
        # Where the mass lands on the output grid, summed over the three moves before the one
        # transpose of the smoothing (``_landed``): a third of the axis maps of three transposes.
        spread = op.expectation is None
        for _ in range(iterations):
            idle, first, second = (mass * share for share in shares)
            moving = idle + q1 * first + q2 * second
            landed = op._spread(moving) if spread else None
            new = 0.0 if spread else op._expected_adjoint(moving)
            for i, (weights, landing) in enumerate(zip(((1 - q1) * first, (1 - q2) * second), self.landings)):
                own = self.joint.slices[i]
                summed = weights.sum(axis=tuple(range(own.start, own.stop)))
                arrived = (landing @ summed.ravel()).reshape(op.out_shape)
                if spread:
                    landed += arrived
                else:
                    new = new + self._landed(arrived)
            if spread:
                new = self._landed(landed)
            new = new + out * restart
            new = (new + new[(slice(None, None, -1),) * d]) / 2  # the law is symmetric: so is its mass
            new = (new + mass) / 2  # the lazy chain: the same stationary law, without the period of alternation
            new_out = 1.0 - new.sum()
            change = np.abs(new - mass).sum() + abs(new_out - out)
            mass, out = new, new_out
            if change < tol:
                break
        return mass, max(out, 0.0)

    def inside(self, e1, e2) -> np.ndarray:
        e = np.concatenate([e1, e2], axis=-1)
        return self.op.inside(e)

    def quadratic(self, loop: int, e_loop: np.ndarray) -> np.ndarray:
        coordinates = self.joint.coordinates
        own = self.joint.slices[loop]
        weight = coordinates.weight[own, own]
        return np.einsum("...i,ij,...j->...", e_loop, weight, e_loop)

    def values_at(self, coefficients, e1, e2, J) -> np.ndarray:
        e1, e2 = np.asarray(e1, dtype=float), np.asarray(e2, dtype=float)
        shape = np.broadcast_shapes(e1.shape[:-1], e2.shape[:-1])
        e1 = np.broadcast_to(e1, shape + e1.shape[-1:]).reshape(-1, e1.shape[-1])
        e2 = np.broadcast_to(e2, shape + e2.shape[-1:]).reshape(-1, e2.shape[-1])
        op = self.op
        columns = np.concatenate([e1, e2], axis=1).T
        zeros1, zeros2 = np.zeros_like(e1.T), np.zeros_like(e2.T)
        waiting = op._spline_at(coefficients, columns)
        sent1 = op._spline_at(coefficients, np.concatenate([zeros1, e2.T], axis=0))
        sent2 = op._spline_at(coefficients, np.concatenate([e1.T, zeros2], axis=0))
        quad1, quad2 = self.quadratic(0, e1), self.quadratic(1, e2)
        q1, q2 = self.losses
        nobody = quad1 + quad2 + waiting
        first = self._theta + quad2 + (1 - q1) * sent1 + q1 * (quad1 + waiting)
        second = self._theta + quad1 + (1 - q2) * sent2 + q2 * (quad2 + waiting)
        return (np.stack([nobody, first, second]) - J).reshape((3,) + shape)


def _kink(operator: "_JointOperator", nobody, first, second, theta: float) -> np.ndarray:
    """Node values to add to h so that the trapezoid rule integrates its kinks
    (``value_iteration._kink_correction``): h = min(Q_1, Q_2) is Q_1 + min(0, Q_2 - Q_1)
    along the switching curve of the sends; with theta > 0, h = S + min(0, Q_0 - S) with
    S = min(Q_1, Q_2) along the boundary of the idle region, and the sends' curve only
    counts where a loop sends."""
    smoothed, spacing = operator.op.coordinates.smoothed, operator.op.spacing
    correction = _kink_correction(second - first, smoothed, spacing)
    if theta > 0:
        sending = np.minimum(first, second)
        idle = nobody < sending
        correction = np.where(idle, 0.0, correction)
        if idle.any():
            correction = correction + _kink_correction(nobody - sending, smoothed, spacing)
    return correction


def _iterate(operator: "_JointOperator", theta: float, tol: float, max_iter: int):
    """Relative value iteration with the kink correction of the current law, recomputed
    every _KINK_EVERY iterations (as ``value_iteration._iterate``), averaged with the
    identity: h <- (h + Th) / 2. Alternating sends make the joint chain nearly periodic,
    and the plain iteration's span then falls slowly; the average has the same fixed point.

    Beyond the box is one more state: it pays the largest stage cost on the box's faces
    (and theta) and restarts at (xi1, xi2), as if both loops sent; the box is grown until
    its stationary probability is negligible.

    Returns (h, h_out, delta, J, J_low, J_high, iterations, converged).
    """
    h = np.zeros(operator.shape)
    delta = np.zeros(operator.shape)
    h_out = 0.0
    J = J_low = J_high = math.nan
    converged = False
    iteration = 0
    op = operator.op
    quad1, quad2 = operator.quad
    out_cost = theta + float((quad1 + quad2)[_faces(operator.shape)].max())
    fresh = False
    for iteration in range(1, max_iter + 1):
        checkpoint()
        _, nobody, first, second = operator.action_values(h + delta, h_out, theta)
        Th = np.minimum(np.minimum(nobody, first), second)
        out_value = out_cost + op.expected_h_at_zero(h + delta, h_out)
        difference = Th - h
        J_low = min(float(difference.min()), out_value - h_out)
        J_high = max(float(difference.max()), out_value - h_out)
        if J_high - J_low < tol and fresh:
            converged = True
            J = float(Th[operator.center] - h[operator.center])
            h, h_out = Th - Th[operator.center], out_value - Th[operator.center]
            break
        h, h_out = (h + Th) / 2, (h_out + out_value) / 2
        J = float(h[operator.center])
        h, h_out = h - J, h_out - J
        fresh = J_high - J_low < tol or iteration % _KINK_EVERY == 1
        if fresh:
            delta = _kink(operator, nobody, first, second, theta)
    return h, h_out, delta, J, J_low, J_high, iteration, converged


def _faces(shape) -> np.ndarray:
    """The nodes on the box's faces, as a boolean mask."""
    mask = np.zeros(shape, dtype=bool)
    for axis in range(len(shape)):
        index = [slice(None)] * len(shape)
        for end in (0, -1):
            index[axis] = end
            mask[tuple(index)] = True
    return mask


def _grown_box(op, mass: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """The next box: each axis reaches _BOX_MARGIN sd beyond where the stationary law
    puts less than _EDGE_TOLERANCE of its mass (the axes of an unstable mode need far
    more than the others); every axis grown by _BOX_GROWTH when none needs more."""
    needed = []
    for axis, z in enumerate(op.axes):
        marginal = np.clip(mass.sum(axis=tuple(a for a in range(mass.ndim) if a != axis)), 0, None)
        folded = np.abs(z)
        order = np.argsort(-folded)
        outer = np.cumsum(marginal[order])
        needed.append(folded[order][min(np.searchsorted(outer, _EDGE_TOLERANCE), len(z) - 1)] + _BOX_MARGIN)
    needed = np.asarray(needed)
    if np.all(needed <= widths):
        return widths * _BOX_GROWTH
    return np.where(needed > widths, np.maximum(needed, widths * 1.2), widths)


def _choose(nobody, first, second, theta: float) -> np.ndarray:
    """The law on the nodes: the argmin of the three actions, a send preferred to nobody
    and loop 1 to loop 2 within rounding. At theta = 0 the law is work-conserving (the
    channel's one slot, used every step): nobody ties with loop i's send wherever e_i = 0,
    and is never chosen."""
    tie = _TIE_RTOL * float(np.abs(nobody).max())
    sending = np.minimum(first, second)
    action = np.where(second < first - tie, 2, 1)
    if theta == 0:
        return action
    return np.where(nobody < sending - tie, 0, action)


def _shares(nobody, first, second, theta: float) -> tuple:
    """The fractions of each node's cell where nobody, loop 1 and loop 2 send, the
    differences of the actions' values taken linear across the cell
    (``value_iteration._send_share``): 0 or 1 but for the cells a boundary crosses.
    Classifying whole cells by their node puts the rates off at first order in the
    spacing (two identical loops: 0.49 and 0.51 at 0.1 sd)."""
    sending = np.minimum(first, second)
    if theta == 0:
        idle = np.zeros_like(nobody)  # work-conserving (``_choose``)
    else:
        idle = 1.0 - _send_share(nobody - sending - _TIE_RTOL * float(np.abs(nobody).max()))
    loop1 = _send_share(second - first)
    return idle, (1 - idle) * loop1, (1 - idle) * (1 - loop1)


def _box_rounds(joint, problems, widths, spacing, theta, tol, max_iter, max_memory, *, points_per_dim=None,
                fixed=False, fine=None):
    """Solve on the box ``widths``, grown (``_grown_box``) until the stationary probability
    of leaving it is below _EDGE_TOLERANCE, the rounds run out, or the grid of the grown box
    at ``fine`` spacing (the final grid's: ``spacing`` itself but for the pilot) is over
    MAX_POINTS. Returns (widths, rounds, the last round's solve)."""
    d = len(widths)
    fine = spacing if fine is None else fine
    rounds = 0
    while True:
        rounds += 1
        if points_per_dim is None:
            shape = _shape(widths, spacing)
        else:
            shape = (int(points_per_dim),) * d if np.isscalar(points_per_dim) else tuple(map(int, points_per_dim))
            if len(shape) != d or any(k < 5 or k % 2 == 0 for k in shape):
                raise ArgumentError(f"points_per_dim: must be odd integers >= 5, one or {d}, got {points_per_dim!r}")
        if math.prod(shape) > MAX_POINTS[d] and not fixed:
            raise GridTooLargeError(f"the joint grid of {' x '.join(map(str, shape))} points is over "
                                    f"{MAX_POINTS[d]:,} points")
        operator = _JointOperator(joint, problems, widths, shape, max_memory)
        operator._theta = theta
        h, h_out, delta, J, J_low, J_high, iterations, converged = _iterate(operator, theta, tol, max_iter)
        coefficients, nobody, first, second = operator.action_values(h + delta, h_out, theta)
        action = _choose(nobody, first, second, theta)
        shares = _shares(nobody, first, second, theta)
        mass, edge_mass = operator.stationary(shares, iterations=2 * iterations + 200)
        if fixed or edge_mass <= _EDGE_TOLERANCE or rounds >= _MAX_BOX_ROUNDS:
            break
        grown = _grown_box(operator.op, mass, widths)
        if points_per_dim is None and math.prod(_shape(grown, fine)) > MAX_POINTS[d]:
            break  # the last box is the largest that fits: its edge_mass says what was left out
        widths = grown
    return widths, rounds, (operator, h, J, J_low, J_high, iterations, converged, coefficients, action, shares, mass,
                            edge_mass)


def solve_joint(problems: Sequence[Problem], theta: float = 0.0, *, points_per_dim=None, half_width=None,
                tol: float = 1e-9, max_iter: int = 10_000, max_memory: int = MAX_MEMORY_BYTES) -> JointSolution:
    """Solve the joint problem of two loops on one slot (see the module docstring).

    Parameters
    ----------
    problems : sequence of two Problem
        The loops (their model, delay and loss; their theta is not used).
    theta : float >= 0
        The price of a send; 0 is a free single slot (the channel's one slot).
    points_per_dim : int or sequence of int, optional
        Odd nodes per whitened axis; None: JOINT_SPACING.
    half_width : float or sequence of float, optional
        Half-widths of the box per whitened axis, in sd of xi; None: grown until the
        stationary probability of leaving it is below _EDGE_TOLERANCE.
    tol : float
        Stop when J_high - J_low < tol.
    max_iter : int
    max_memory : int

    Returns
    -------
    JointSolution

    Raises
    ------
    ArgumentError, DimensionError (n1 + n2 > 4), JointError, GridTooLargeError
    """
    started = time.perf_counter()
    problems = _check_problems(problems)
    theta = _check_theta(theta)
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
        raise ArgumentError(f"tol: must be finite and > 0, got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ArgumentError(f"max_iter: must be a positive integer, got {max_iter!r}")
    joint = _JointCoordinates(problems)
    coordinates = joint.coordinates
    d = coordinates.reachable_dim
    spacing = np.full(d, JOINT_SPACING[d])
    fixed = half_width is not None or points_per_dim is not None
    widths = _first_box(coordinates, theta) if half_width is None else np.broadcast_to(
        np.asarray(half_width, dtype=float), (d,)).copy()
    if np.any(~np.isfinite(widths)) or np.any(widths <= 0):
        raise ArgumentError(f"half_width: must be positive and finite, got {half_width!r}")
    pilot_rounds = 0
    if not fixed:
        # The pilot: the same rounds on a coarse grid, to find the box the stationary law
        # needs (a loss makes the waits, and the tails, longer than the first box's rule).
        # Only its box is kept: its operator and arrays are freed before the fine grid's.
        widths, pilot_rounds = _box_rounds(joint, problems, widths, spacing * _PILOT_COARSENING[d], theta,
                                           max(tol, _PILOT_TOL), max_iter, max_memory, fine=spacing)[:2]
    widths, rounds, (operator, h, J, J_low, J_high, iterations, converged, coefficients, action, shares, mass,
                     edge_mass) = _box_rounds(joint, problems, widths, spacing, theta, tol, max_iter, max_memory,
                                              points_per_dim=points_per_dim, fixed=fixed)
    rates = np.array([(mass * shares[1]).sum(), (mass * shares[2]).sum()])
    op = operator.op
    return JointSolution(
        J=J, J_low=J_low, J_high=J_high, theta=theta, losses=operator.losses, iterations=iterations,
        converged=converged, tol=tol, rates=rates, idle=float((mass * shares[0]).sum()),
        regulation=float(J - theta * rates.sum()), edge_mass=float(edge_mass), grid=op.axes,
        coordinates=coordinates.from_z.copy(), h=h, action=action, points_per_dim=op.shape,
        box=op.half_width, spacing=op.spacing, box_rounds=rounds, pilot_rounds=pilot_rounds,
        solve_time=time.perf_counter() - started, sizes=joint.sizes, _operator=operator, _coefficients=coefficients,
    )
