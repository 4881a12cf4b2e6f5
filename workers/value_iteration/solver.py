"""``solve``: relative value iteration with the kink correction, the box and spacing
rounds, the attempt rate, and the assembled ``Solution``."""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from workers.errors import ArgumentError
from workers.grid_maps import linear_on
from workers.problem import Problem, check_problem
from workers.stopping import checkpoint
from workers.value_iteration.bellman import _Operator
from workers.value_iteration.boundary import _boundary_eta, _boundary_points, _voi_function
from workers.value_iteration.coordinates import _Coordinates
from workers.value_iteration.fixed_point import affine_fixed_point
from workers.value_iteration.grid import (_affordable_spacing, _auto_spacing, _check_half_width, _check_points,
                                          _first_box_bytes, _fits, _grid_bytes, _initial_half_width, _least_grid,
                                          _odd_points, _resolving_spacing, _within)
from workers.value_iteration.kink import _Crossings, _JumpCorrection, _kink_on
from workers.value_iteration.region import _waiting_weights, _within_the_faces
from workers.value_iteration.reuse import Reuse
from workers.value_iteration.rules import (MAX_MEMORY_BYTES, MAX_REFINEMENT, REGION_KINK_DIMS, _BOX_GROWTH,
                                           _BOX_MARGIN, _EDGE_TOLERANCE, _EDGE_TOLERANCE_TAIL, _FINE_PILOT_MARGIN,
                                           _FINE_PILOT_TOL, _KINK_CYCLE, _KINK_DIVERGING, _KINK_EVERY, _KINK_GAUSS,
                                           _KINK_REFRESH, _KINK_STALL, _MAX_BOX_ROUNDS, _MAX_PILOT_ROUNDS,
                                           _PILOT_GROWTH, _PILOT_SPACING, _RATE_ROUNDING, _RATE_RTOL, _REGION_SPACING,
                                           _SPACING_SLACK, by_dimension)
from workers.value_iteration.solution import (DimensionError, GridTooLargeError, Solution, dimension_refusal,
                                              theta_refusal, voi_of_waiting)
from workers.value_iteration.threshold import solve_threshold

_LOSS_METHOD = (
    "; a lossy link: the send branch is the mixture theta + (1 - loss) E h(xi) + loss N(e), "
    "and beyond the box h = const + e'He with H = loss (M + A'HA); the cells the send boundary "
    "crosses shared in the stationary pass (the edge mass)"
)


_BLOCK_METHOD = (
    "; in block coordinates (A's real eigenvectors, 2x2 blocks for complex pairs and for real pairs "
    "the noise spans only together): the interpolation "
    "at Ae a product of 1-D and 2-D maps{correlated}"
)

_TRIANGULAR_METHOD = (
    "; Xi singular: in triangular coordinates (A's eigenvectors, sheared so that the noise lies on "
    "the first axes, white there): A block lower triangular, the interpolation at Ae a product of "
    "maps in the blocks' order, the noise axes smoothed only, their kink corrections shared by the "
    "send boundary's normal"
)


def _iterate(op: _Operator, theta: float, tol: float, max_iter: int, start=None, corrected=True):
    """Relative value iteration, with the kink correction of the current law (unless
    ``corrected`` is False).

    In REGION_KINK_DIMS, where every axis carries noise and the spacing is at most
    ``_REGION_SPACING``, the correction integrates the kink over the no-send region as a
    whole (``_region_kink``), its weights made again for another law or once the span has
    fallen ``_KINK_REFRESH`` times. On a coarser grid (one coarsened to fit MAX_POINTS or
    the memory) the weights, which integrate the spline of VoI times the kernel, do not
    hold: on random 3-D plants with noise over 1e-4 to 1e1, at 0.8 to 1.8 sd and no-send
    regions a fifth of a node across, they put J* at 1.4 to 2.4 times theta, which sending
    always costs; along the axes it is below theta.

    The correction delta enters as h + delta in the expectations, so each iteration is
    the Bellman operator of the grid problem with the stage costs corrected by a recent
    law's kink, and its span bounds that problem's J*. It is recomputed after every
    _KINK_EVERY-th iteration (it costs as much as an iteration), and the iteration
    stops only on a span below ``tol`` with the correction of the iteration before.

    On a grid too coarse for its no-send region the correction and h can feed each
    other without settling. Under one law, crossings at the bound of ``_KINK_RESOLVED``
    can be corrected and not in turn: the correction on one set of corrected crossings
    makes VoI that asks for another, and back (``_cycle``: a return, within the last
    ``_KINK_CYCLE`` recomputations, to an earlier set). The corrected crossings are then
    fixed, to those common to every set of the cycle, for as long as the law stays; the
    correction, recomputed on them, is continuous in h and settles. Measured on the
    rotated isotropic 4-D plant a = 0.9, theta 3 on 9 nodes of |z| <= 5: 52 and 48
    corrected crossings in turn, the span at 1.4e-3 for 600 iterations; fixed, converged
    in 31. Beyond that, the span stalls (not halved over ``_KINK_STALL``
    recomputations), or VoI's range grows (``_KINK_DIVERGING`` times its first). The
    correction is then frozen, at the mean of its last two values for a stall, and at
    0 for a divergence (which starts again from ``start``), and the iteration goes on
    as that of a fixed problem (``converged`` then means that problem's). Measured on
    the batch reactor (4-D, correlated noise) at 9 and 11 nodes an axis (1-5.7 sd): at
    theta 0.05 the law wandered among a few for 300 iterations (span 1e-2), or stayed
    one with the span at 3.5e-3 for 1000; at theta 0.1 VoI's range grew tenfold every
    three iterations. With the corrected crossings fixed once they cycle, these converge
    in 25-46 iterations at 9 to 13 nodes an axis, the stall rule unused.

    With losses (docs/model.md section 8) the send branch is the mixture theta + (1 - loss)
    E h(xi) + loss N(e), N(e) = e'We + E h(Ae + xi), and h_out is the constant of the
    tail h = h_out + z'Hz beyond the box, whose quadratic part H is exact there.

    Returns (h, h_out, delta, J, J_low, J_high, iterations, converged).
    """
    h, h_out = started = (np.zeros(op.shape), 0.0) if start is None else start
    delta = np.zeros(op.shape)
    J = J_low = J_high = math.nan
    converged = False
    iteration = 0
    smoothed = op.coordinates.smoothed
    loss = op.coordinates.loss
    keep = 1.0 - loss
    # the kink over W as a whole, on a grid fine enough for the spline of VoI times the kernel
    region = (all(smoothed) and op.coordinates.reachable_dim in REGION_KINK_DIMS
              and max(op.spacing) <= _REGION_SPACING)
    fresh = not corrected  # whether delta is the correction of the last iteration's law
    record, stalled, first_range = math.inf, 0, None  # the span and VoI's range at recomputations
    seen, frozen = [], None  # the last recomputations' (law, corrected edges); (law, edges) once they cycle
    weights = weights_law = weights_span = None  # the region's weights (``_region_kink``): their law and span
    for iteration in range(1, max_iter + 1):
        checkpoint()
        corrected_h = h + delta
        send_value = theta + keep * op.expected_h_at_zero(corrected_h, h_out)
        wait_value = op.quad + op.expected_h_from(corrected_h, h_out, symmetric=True)
        if loss:
            send_nodes = send_value + loss * wait_value
            out_value = send_value + loss * (h_out + op.tail_noise)
        else:
            send_nodes = out_value = send_value
        Th = np.minimum(wait_value, send_nodes)  # the array first: numpy's minimum is 2.5x slower with a scalar first
        difference = Th - h
        J_low = min(float(difference.min()), out_value - h_out)
        J_high = max(float(difference.max()), out_value - h_out)
        J = float(Th[op.center])
        h = Th - J
        h_out = out_value - J
        if J_high - J_low < tol and fresh:
            converged = True
            break
        if corrected:
            fresh = J_high - J_low < tol or iteration % _KINK_EVERY == 1
            if fresh:
                # h = send_nodes + min(0, wait_value - send_nodes): the kink's jump is the VoI's
                voi = wait_value - send_nodes
                record, stalled = (J_high - J_low, 0) if J_high - J_low < record / 2 else (record, stalled + 1)
                first_range = first_range or float(np.ptp(voi))
                waiting = voi < 0
                if frozen is not None and not np.array_equal(waiting, frozen[0]):
                    frozen = None  # another law: its crossings are decided again
                crossings = _Crossings(voi, smoothed, op.spacing, edges=None if frozen is None else frozen[1])
                cycle = None if frozen is not None else _cycle(seen, waiting, crossings.edges)
                if cycle is not None:  # corrected from now on: the edges common to every state of the cycle
                    frozen = (waiting, cycle)
                    crossings = _Crossings(voi, smoothed, op.spacing, edges=cycle)
                seen = (seen + [(waiting, crossings.edges)])[-_KINK_CYCLE:]
                correction = _kink_on(crossings)
                if region:  # the region's weights again for another law, and once the span has fallen
                    if (weights is None or J_high - J_low < weights_span / _KINK_REFRESH
                            or not np.array_equal(waiting, weights_law)):
                        weights, weights_law = _waiting_weights(op.axes, voi, gauss=_KINK_GAUSS), waiting
                        weights_span = J_high - J_low
                    correction = _region_kink(voi, weights, correction)
                if np.ptp(voi) > _KINK_DIVERGING * first_range:  # from where it started, uncorrected
                    (h, h_out), delta, corrected = started, np.zeros(op.shape), False
                elif stalled >= _KINK_STALL:
                    delta, corrected = (delta + correction) / 2, False
                else:
                    delta = correction
    return h, h_out, delta, J, J_low, J_high, iteration, converged


def _region_kink(voi: np.ndarray, weights: np.ndarray, along_axes: np.ndarray) -> np.ndarray:
    """Node values to add to h so that the trapezoid rule integrates its dip min(0, VoI) over
    the no-send region W = {VoI < 0} as a whole (REGION_KINK_DIMS).

    The waiting part of h is VoI times the indicator of W, and VoI times the kernel is
    smooth, so with the region's node weights c (``weights``, ``region._waiting_weights`` with
    W ending at the roots of VoI's cubic spline through the nodes) the dip at node i is
    c_i VoI_i instead of 1{VoI_i < 0} VoI_i. VoI vanishes on W's boundary, so an error there
    enters at second order: the cubic's roots (about 1e-3 of a cell off the law's own), and
    the weights of an earlier iterate of the same law (``_iterate`` makes them again for
    another law, and once the span has fallen ``_KINK_REFRESH`` times since: J* the same
    to 1e-11 as with weights made at every recomputation, in 2 to 5 computations a solve,
    not 3 to 10; made only once, J* moved by up to 1.4e-7 from the solver's warm starts,
    and by 1.2e-4 from h = 0). Within ``_FACE_CLEARANCE`` nodes of the box's faces, whose
    cut the weights do not see, the correction along the axes, ``along_axes``.

    On the rotated isotropic 3-D plant a = 0.9, theta 2 on its automatic box, J* is
    2.6e-5, 1.8e-5, 1.2e-5, 6.9e-6 and 1.9e-6 off the radial reference at 0.49, 0.44, 0.39,
    0.34 and 0.25 sd (as s^4), where the correction along the axes was 3.3e-4, 7.5e-5,
    1.1e-4, 8.0e-6 and 5.9e-6 (docs/accuracy.md, "The kink over the no-send region").
    """
    return np.where(_within_the_faces(voi.shape), (weights - (voi < 0)) * voi, along_axes)


def _cycle(seen: list, waiting: np.ndarray, edges: np.ndarray) -> np.ndarray | None:
    """The edges corrected in every state of a cycle that ``edges`` closes, or None.

    ``seen``: the last recomputations' (waiting nodes, corrected edges), oldest first. A
    cycle is a return, under one law, to the corrected edges of an earlier recomputation
    than the last one (which has others).
    """
    if not seen or not np.array_equal(seen[-1][0], waiting) or np.array_equal(seen[-1][1], edges):
        return None
    for back in range(2, len(seen) + 1):
        law, corrected = seen[-back]
        if not np.array_equal(law, waiting):
            return None
        if np.array_equal(corrected, edges):
            common = edges
            for _, others in seen[-back:]:
                common = np.intersect1d(common, others)
            return common
    return None


def _attempt_rate(op: _Operator, send: np.ndarray, voi: np.ndarray, tol: float, max_iter: int,
                  boundary: np.ndarray | None = None, voi_at=None) -> tuple:
    """The stationary attempt rate of the law ``send`` (on the nodes; VoI ``voi``), with
    the same corrected quadrature as J* (docs/model.md section 11).

    The rate is the average cost of the fixed law with stage cost 1 on an attempt. Its
    relative value u solves

        r + u(z) = 1 + (1 - loss) E u(xi) + loss E u(Az + xi)    where the law sends,
        r + u(z) = E u(Az + xi)                                  where it waits,

    and is constant beyond the box (where the law always sends). u jumps at the send
    boundary, by 1 + (1 - loss) (E u(xi) - E u(Az + xi)), so the trapezoid rule of the
    convolution is first-order there. Two corrections make it as exact as the kink's for
    J*:

    - ``voi_at`` given (the solver's: VoI at points, the law's own) and every axis
      smoothed: the waiting side is integrated over the no-send region as a whole
      (``_waiting_weights``), whatever the grid lines' angles to the boundary, but within
      a few nodes of the box's faces, whose cut the spline does not see
      (``_within_the_faces``: there the trapezoid rule's own). On the isotropic plants,
      whose round region a few nodes across meets the lines of every axis near tangency,
      the rate is within 4e-5 of the radial reference in 2-D to 4-D (docs/accuracy.md,
      "Rates");
    - else the jump along the axes (``_JumpCorrection``), at ``boundary`` (the send
      boundary's points on the crossed edges, ``_boundary_points``; without it, at the
      roots of VoI's cubic through the nodes): up to 1.9e-3 off on the isotropic plants.

    v = u + correction is the fixed point of relative value iteration's map, which is
    affine in v (``affine_fixed_point``: GMRES, with a step of the map after each cycle,
    whose span T v - v brackets r; in 1-D solved directly instead, ``_solved_rate``). It
    stops when the span is below ``tol`` relative to r
    (at 1e-6 r was 4e-9 to 1e-7 off its converged value on the paper's plant, the coupled
    plant at loss 0.2 and three_state: noise beside the quadrature's 1e-5), or below the
    rounding of the map (``_RATE_ROUNDING`` ulps of its largest value), which a rate near
    0 reaches first: a law that sends at a rate of 1e-10 (the 3-D isotropic plant a = 0.5
    at theta 2) ran to ``max_iter``, 10,000 iterations and 90 s, its rate settled after
    100. ``max_iter`` counts the map's calls.

    Returns (rate, iterations, converged).
    """
    if voi_at is not None and all(op.coordinates.smoothed):
        # in 1-D the boundary's points are the cut cells' roots
        weights = _waiting_weights(op.axes, voi, voi_at, roots=boundary if voi.ndim == 1 else None)
        waiting_share = np.where(_within_the_faces(voi.shape), weights - (voi < 0), 0.0)
        maps = op.symmetric_maps()
        if maps is not None:
            return _solved_rate(op, send, waiting_share, *maps)

        def correction(jump):
            return waiting_share * jump
    else:
        roots = None if boundary is None else (boundary, op.axes)
        crossings = _Crossings(voi, op.coordinates.smoothed, op.spacing, roots)
        jump_correction = _JumpCorrection(crossings)
        # the isolated waiting nodes' share, added at them only (it is 0 elsewhere)
        isolated = np.flatnonzero(crossings.isolated_share)
        isolated_share = crossings.isolated_share.ravel()[isolated]

        def correction(jump):
            delta = jump_correction(jump)
            delta.ravel()[isolated] += isolated_share * jump.ravel()[isolated]
            return delta
    loss = op.coordinates.loss
    keep = 1.0 - loss
    # the convolution takes h - (h_out + the tail) beyond the nodes: u has no tail
    tail_nodes, tail_moved, tail_noise = (0.0, 0.0, 0.0) if op.tail is None else (
        op.tail_nodes, op.tail_moved, op.tail_noise)

    def image(x: np.ndarray) -> np.ndarray:
        """The law's operator on x = (v on the nodes, flattened, then v_out)."""
        checkpoint()
        v, v_out = x[:-1].reshape(op.shape), x[-1]
        shifted = v if op.tail is None else v + tail_nodes  # the same values: tail_nodes is 0 without a tail
        restart = op.expected_h_at_zero(shifted, v_out) - tail_noise
        moved = op.expected_h_from(shifted, v_out, symmetric=True)
        if op.tail is not None:
            moved -= tail_moved
        # without a loss the sending side is one number (loss * moved is 0)
        sending = 1.0 + keep * restart + loss * moved if loss else 1.0 + keep * restart
        # the waiting side's value less the sending side's (the kink correction's sign)
        Tv = np.where(send, sending, moved)
        Tv += correction(moved - sending)
        return np.append(Tv.ravel(), 1.0 + keep * restart + loss * v_out)

    center = int(np.ravel_multi_index(op.center, op.shape))
    rate = math.nan

    def relative(x: np.ndarray) -> np.ndarray:  # relative value iteration's map: T x less its centre's, r
        nonlocal rate
        Tx = image(x)
        rate = float(Tx[center])
        return Tx - rate

    def goal(x: np.ndarray, stepped: np.ndarray) -> tuple:
        # a rate near 0 (a law that almost never sends) stops at the map's rounding
        rounding = _RATE_ROUNDING * np.finfo(float).eps * max(1.0, float(np.abs(stepped[:-1] + rate).max()))
        target = max(tol * abs(rate), rounding)
        # the span of T x - x brackets r, and is at most twice the 2-norm of stepped - x
        return float(np.ptp(stepped - x)) < target, target / 2

    _, calls, converged = affine_fixed_point(relative, np.zeros(voi.size + 1), goal, max_iter, krylov=op.krylov)
    return max(rate, 0.0), calls, converged  # below 0 only by rounding


def _solved_rate(op: _Operator, send: np.ndarray, waiting_share: np.ndarray, restart: np.ndarray,
                 moved: np.ndarray) -> tuple:
    """``_attempt_rate`` in 1-D: its average-cost equations r + u = T u + b, u = 0 at the
    centre, solved directly on the symmetric u's half of the nodes and u_out
    (``_Operator.symmetric_maps``): (nodes + 1) / 2 + 1 unknowns, 52 to 84 on the scalar
    plants' grids of 101 to 165 nodes. Exact to rounding, where the fixed-point iteration
    stops at a span of 1e-6 r (the two within 1.3e-7 r)."""
    half, loss = op.half, op.coordinates.loss
    sends = send.ravel()[:half].astype(float)
    share = waiting_share.ravel()[:half]
    sending = (1.0 - loss) * restart + loss * moved  # the sending side's part linear in u, by node
    # T u = where(send, sending, moved) + share (moved - sending), and u_out's own row
    linear = np.vstack([(1.0 - sends + share)[:, None] * moved + (sends - share)[:, None] * sending,
                        (1.0 - loss) * restart])
    linear[half, half] += loss
    system = np.eye(half + 1) - linear
    system[:, half - 1] = 1.0  # u is 0 at the centre, whose column carries r instead
    solved = np.linalg.solve(system, np.append(sends - share, 1.0))
    return max(float(solved[half - 1]), 0.0), 1, True  # below 0 only by rounding


def _stationary_extent(op: _Operator, tail: float) -> np.ndarray:
    """Per whitened axis, the |z| beyond which the stationary law puts less than ``tail``."""
    extents = []
    for axis, z in enumerate(op.axes):
        marginal = op.stationary.sum(axis=tuple(a for a in range(op.stationary.ndim) if a != axis))
        folded = np.abs(z)
        order = np.argsort(-folded)
        outer_mass = np.cumsum(np.clip(marginal[order], 0, None))
        extents.append(folded[order][np.searchsorted(outer_mass, tail)])
    return np.asarray(extents)


class _Truncation:
    """Solve on one box, then measure the stationary mass that leaves it.

    ``start``, (h, h_out, stationary mass) on its nodes, starts the iterations
    (``_warm_start``). A pilot solve, which only has to find where the stationary law
    lives, goes without the kink correction (``corrected=False``), but where its grid is the
    final one (``solve``).
    """

    def __init__(self, coordinates, theta, widths, shape, tol, max_iter, max_memory, start=None,
                 corrected=True, reuse: Reuse | None = None):
        self.theta = theta
        self.op = (reuse.operator if reuse is not None else _Operator)(coordinates, widths, shape, max_memory)
        h_start, mass_start = (None, None) if start is None else (start[:2], start[2])
        (self.h, self.h_out, delta, self.J, self.J_low, self.J_high, self.iterations,
         self.converged) = _iterate(self.op, theta, tol, max_iter, h_start, corrected)
        self.coefficients = self.op.coefficients(self.h + delta, self.h_out)
        self.wait_value = self.op.quad + self.op.expected_h_on_grid(self.coefficients)
        self.voi = voi_of_waiting(self.wait_value, theta, self.J, coordinates.loss)
        self.send = self.voi >= 0
        # With losses the nodes' cells are shared at the boundary (loss 0 keeps the
        # lossless pass bit for bit)
        share = _send_share(self.voi) if coordinates.loss else None
        self.edge_mass = self.op.stationary_out_mass(self.send, iterations=2 * self.iterations + 50,
                                                     start=mass_start, share=share)
        self.rate = self.op.rate

    @functools.cached_property
    def boundary(self) -> np.ndarray:
        return _boundary_points(self.op, self.coefficients, self.voi, self.theta, self.J)

    @functools.cached_property
    def voi_at(self):
        """VoI at points z, shape (count, d): the law's own, from the spline of E h."""
        return _voi_function(self.op, self.coefficients, self.theta, self.J)

    @property
    def edge_tolerance(self) -> float:
        return _EDGE_TOLERANCE_TAIL if self.op.coordinates.loss else _EDGE_TOLERANCE

    def box_is_enough(self) -> bool:
        return self.edge_mass * self.theta <= self.edge_tolerance * abs(self.J)


def _send_share(voi: np.ndarray) -> np.ndarray:
    """The fraction of each node's cell where VoI >= 0, VoI taken linear across the cell
    (its central differences): 0 or 1 but for the cells the boundary crosses.

    Classifying whole cells by their node puts the stationary attempt rate off at first
    order in the spacing, erratically: on the paper's plant at loss 0.3, theta 0.2, by
    -2.6% to +3.9% at 0.3 to 0.4 sd, and by at most 0.4% with the cells shared.
    """
    width = sum(np.abs(np.gradient(voi, axis=axis)) for axis in range(voi.ndim))
    # a node where VoI is flat (the centre, where its central differences cancel) is
    # its node's decision, not 0.5 + VoI
    linear = np.clip(0.5 + voi / np.where(width > 0, width, 1.0), 0.0, 1.0)
    return np.where(width > 0, linear, (voi >= 0).astype(float))


def _warm_start(previous: _Truncation | None, coordinates: _Coordinates, widths, shape, theta: float):
    """(h, h_out, stationary mass) on the nodes of a new grid from a solve on another
    one: h = h_out + min(0, VoI) with its VoI (h_out beyond its box), and its stationary
    law's density, interpolated linearly. Started there, relative value iteration takes
    15-40% fewer iterations than from 0, the stationary pass 7-25% (measured on the
    paper's example and the coupled system). None without a previous solve."""
    if previous is None:
        return None
    axes = [np.linspace(-w, w, k) for w, k in zip(widths, shape)]
    inside, voi = previous.op.inside_and_voi_on(previous.coefficients, axes, theta, previous.J)
    waiting = inside & (voi < 0)  # False where voi is NaN
    old = previous.op
    if old.shape == tuple(shape) and all(np.array_equal(a, b) for a, b in zip(old.axes, axes)):
        density = old.stationary.copy()  # the same nodes
    else:
        density = linear_on(old.axes, old.stationary, axes)
    mass = density * (old.stationary.sum() / density.sum()) if density.sum() > 0 else None
    if not coordinates.loss:
        return previous.h_out + np.where(waiting, voi, 0.0), previous.h_out, mass
    # h = N - J - max(0, VoI) with N - J = (VoI + theta) / (1 - loss); the tail beyond the box
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    tail = np.einsum("...i,ij,...j->...", mesh, coordinates.tail_white, mesh)
    inside_value = (voi + theta) / (1.0 - coordinates.loss) - np.maximum(voi, 0.0)
    h = np.where(inside & np.isfinite(voi), inside_value, previous.h_out + tail)
    return h, previous.h_out, mass


def solve(
    problem: Problem,
    *,
    points_per_dim=None,
    half_width=None,
    tol: float = 1e-9,
    max_iter: int = 10_000,
    max_memory: int = MAX_MEMORY_BYTES,
    reuse: Reuse | None = None,
    method: str = "auto",
) -> Solution:
    """Solve the average-cost scheduling problem: by relative value iteration on a grid,
    or, for a scalar plant on a lossless link, by its threshold law's renewal equations.

    Parameters
    ----------
    problem : Problem
        The problem (model, theta, delay, loss).
    points_per_dim : int or sequence of int, optional
        Odd number of nodes per whitened axis. None: from a spacing of
        ``AUTO_SPACING[n]`` standard deviations of xi.
    half_width : float or sequence of float, optional
        Half-width of the box |e_i| <= half_width_i, in units of e. The solver works on
        the smallest box of whitened coordinates that holds it. None: a coarse pilot
        solve finds where the stationary law lives, and the box grows until
        ``edge_mass`` is negligible.
    tol : float
        Stop when J_high - J_low < tol.
    max_iter : int
    max_memory : int
        Refuse grids whose operator would need more bytes than this.
    reuse : Reuse, optional
        Shared by a run of solves of one system (a block's thetas, in order): its
        coordinates and small grids' operators are built once, and each solve starts
        from the last one's law (``Reuse``). The grid and the rounds are as without it.
    method : {"auto", "grid"}
        "auto": a scalar plant (n = 1) on a lossless link whose grid is not given
        (``points_per_dim`` and ``half_width`` None) is solved as its optimal threshold
        law, |e| < k waits, by the law's renewal equations on [-k, k]
        (``threshold.solve_threshold``: J within 1e-13 and the rate within 1e-10 of a finer
        rule, in a fraction of a millisecond), unless it almost never sends (rate under
        1e-7); every other problem by value iteration. "grid": by value iteration
        whatever the problem. ``Solution.method`` says which.

    Returns
    -------
    Solution

    Raises
    ------
    ValueError
        For a bad theta (one over ``largest_theta`` among them), delay, loss, points_per_dim, half_width, tol,
        max_iter or method;
        ``CriticalLossError`` for loss * rho(A)^2 >= 1; ``SingularNoiseError`` for a
        singular Xi; ``GridTooLargeError`` for a grid over ``max_memory``;
        ``DimensionError`` when e moves in more than MAX_REACHABLE_DIM dimensions.
    """
    started = time.perf_counter()
    problem = check_problem(problem)
    model, theta, delay = problem.model, problem.theta, problem.delay
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
        raise ArgumentError(f"tol: must be finite and > 0, got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ArgumentError(f"max_iter: must be a positive integer, got {max_iter!r}")
    if method not in ("auto", "grid"):
        raise ArgumentError(f"method: must be 'auto' or 'grid', got {method!r}")
    # the coordinates first: a zero Xi is refused as such (SingularNoiseError), before the price
    # scale tr(M Xi) = 0 that the theta refusal divides by
    coordinates = _Coordinates(model, delay, problem.loss) if reuse is None else \
        reuse.coordinates(model, delay, problem.loss)
    refusal = theta_refusal(problem)
    if refusal:
        raise ArgumentError(f"theta: {refusal}")
    warm = None if reuse is None else reuse.warm(coordinates)  # the last solve's, of this system only
    d = coordinates.reachable_dim
    refusal = dimension_refusal(d, model.n)
    if refusal:
        raise DimensionError(refusal)
    if method == "auto" and model.n == 1 and not problem.loss and points_per_dim is None and half_width is None:
        solution = solve_threshold(problem, coordinates, tol, max_iter, started)
        if solution is not None:
            return solution
    points = None if points_per_dim is None else _check_points(points_per_dim, d)
    spacing = _auto_spacing(coordinates)

    def shape_of(widths, spacing_used):
        return points or tuple(_odd_points(w, s) for w, s in zip(widths, spacing_used))

    coarsest = 2 * spacing

    def fits(widths) -> bool:  # a box grows only while its grid fits at twice the automatic spacing
        return _grid_bytes(coordinates, widths, points or coarsest) <= max_memory

    rounds = 0
    pilot, final = None, False  # final: the pilot's grid is the final one (see the pilot's rounds)
    capped = False  # whether the memory limit stopped a box from growing
    first_box = None if half_width is not None else _initial_half_width(coordinates, theta)
    if half_width is None and _first_box_bytes(coordinates, first_box, spacing, points) > max_memory:
        # the sweep file's check (``least_grid``, on the grid MAX_POINTS makes of the first box):
        # the same figure and advice. Beyond the first box, a box grows only while its grid fits
        # at twice the automatic spacing: grown further on grids coarsened to fit MAX_POINTS,
        # random 3-state plant 26 of the thirty reached 3.2 sd and J* < 0
        raise GridTooLargeError(_least_grid(coordinates, theta, points, None, max_memory).refusal(max_memory))
    if half_width is not None:
        # The smallest whitened box that holds (the projection on R of) the box in e.
        widths = np.abs(coordinates.to_z) @ _check_half_width(half_width, model.n)
    else:
        # Pilot: coarse, to find where the stationary law lives; in 1-D at a loose tol on the
        # automatic spacing, taken for the final grid, and on a box a little wider (a round
        # of growth is a whole solve there)
        fine_pilot = d == 1 and tol >= _FINE_PILOT_TOL and points is None
        widths = first_box + _FINE_PILOT_MARGIN if fine_pilot else first_box
        for rounds in range(1, _MAX_PILOT_ROUNDS + 1):
            coarse = spacing if fine_pilot else np.maximum(spacing, _PILOT_SPACING)
            coarse = _affordable_spacing(coordinates, widths, coarse, coarse, max_memory)
            shape = shape_of(widths, coarse)
            # no finer grid fits this box (the node budget or the memory binds), or the pilot is
            # fine: its grid is the final one, so it is solved as that would be, and taken for it
            final = points is None and (fine_pilot or shape == shape_of(
                widths, _affordable_spacing(coordinates, widths, spacing, spacing, max_memory)))
            start = _warm_start(pilot, coordinates, widths, shape, theta)
            pilot = _Truncation(coordinates, theta, widths, shape, tol if final else max(tol, 1e-7), max_iter,
                                max_memory, start, corrected=final, reuse=reuse)
            if pilot.box_is_enough():
                break
            wider = _grown(pilot.op, widths, _PILOT_GROWTH)
            grown = _within(widths, wider, fits)
            capped = not np.array_equal(grown, wider)
            if np.array_equal(grown, widths):
                break
            widths = grown
        if not fine_pilot:  # a fine pilot, taken for the final grid, keeps its box
            extent = _stationary_extent(pilot.op, pilot.edge_tolerance * 1e-3)
            widths = np.minimum(widths, extent + _BOX_MARGIN)

    pilot_rounds = rounds
    automatic = wanted = spacing
    finest = automatic / by_dimension(MAX_REFINEMENT, d)
    if points is None and half_width is None:
        spacing = _affordable_spacing(coordinates, widths, spacing, automatic, max_memory)
    truncation = None
    while True:
        rounds += 1
        shape = shape_of(widths, spacing)
        if warm is not None and not _on_grid(warm.op, shape, widths):
            warm = None  # another grid: the pilot's start is as good, and costs no interpolation from it
        # the pilot solved as the final grid, if this is its grid (its box not cut since)
        taken = final and _on_grid(pilot.op, shape, widths)
        final = False
        if taken:
            truncation, pilot, warm = pilot, None, None
        else:
            start = _warm_start(truncation or warm or pilot, coordinates, widths, shape, theta)
            truncation = pilot = warm = None  # the last grid's memory is free for the next
            truncation = _Truncation(coordinates, theta, widths, shape, tol, max_iter, max_memory, start,
                                     reuse=reuse)
        if points is not None or half_width is not None:
            break
        box_is_enough = truncation.box_is_enough()
        wanted = np.minimum(spacing, _resolving_spacing(coordinates, truncation.boundary, automatic))
        next_widths = widths
        if not box_is_enough:
            wider = _grown(truncation.op, widths, _BOX_GROWTH)
            next_widths = _within(widths, wider, fits)
            capped = not np.array_equal(next_widths, wider)
        affordable = _affordable_spacing(coordinates, next_widths, np.maximum(wanted, finest), automatic,
                                         max_memory)
        fine_enough = np.all(affordable >= spacing / _SPACING_SLACK)
        stuck = np.array_equal(next_widths, widths)  # enough, or as wide as memory allows
        if (stuck and fine_enough) or rounds >= pilot_rounds + _MAX_BOX_ROUNDS:
            break
        refined = np.minimum(spacing, affordable)
        # a finer spacing kept on a wider box may not fit (MAX_POINTS or the memory): the affordable one does
        widths, spacing = next_widths, refined if _fits(coordinates, next_widths, refined, max_memory) else affordable
    # memory, or the rounds, stopped the box short: edge_mass is not negligible against J*/theta
    box_short = half_width is None and not truncation.box_is_enough()
    resolved = half_width is not None or (not box_short and (
        points is not None or bool(np.all(np.asarray(truncation.op.spacing) <= wanted * _SPACING_SLACK))))
    if reuse is not None:
        reuse.keep(coordinates, truncation)
    return _assemble(truncation, problem, tol, max_iter, rounds, time.perf_counter() - started, resolved,
                     wanted)


def _on_grid(op: _Operator, shape: tuple, widths) -> bool:
    """Whether ``op`` is the operator of the grid of ``shape`` on the box ``widths``."""
    return op.shape == shape and op.half_width == tuple(float(w) for w in widths)


def _grown(op: _Operator, widths: np.ndarray, factor: float) -> np.ndarray:
    """Grow by ``factor`` the axes whose outer band holds stationary mass."""
    bands = []
    for axis, (w, z) in enumerate(zip(op.half_width, op.axes)):
        marginal = op.stationary.sum(axis=tuple(a for a in range(op.stationary.ndim) if a != axis))
        bands.append(marginal[np.abs(z) >= w - 1.5].sum())
    bands = np.asarray(bands)
    grow = bands >= 0.1 * bands.max() if bands.max() > 0 else np.ones(len(widths), dtype=bool)
    return np.where(grow, widths * factor, widths)


def _display_grid(op: _Operator, n: int) -> tuple:
    """The largest axis-aligned box in e, of the solved box's bounding proportions, that
    lies inside the solved box (all of it when Xi is diagonal), with its nodes.

    When R is a proper subspace, an axis of e orthogonal to R gets the largest width
    of the others (the solution is constant along it), and every axis max(points), or
    fewer, so that the grid has no more points than the solver's (or 101^2).
    """
    bounding = np.abs(op.T) @ np.asarray(op.half_width)
    bounding = np.where(bounding > 1e-12 * bounding.max(), bounding, bounding.max())
    e_half_width = bounding * np.min(np.asarray(op.half_width) / (np.abs(op.T_inv) @ bounding))
    if len(op.shape) == n:
        shape = op.shape
    else:  # no more points than the solver's nodes (35^5 for a 35^4 grid took 70 s to fill)
        points = min(max(op.shape), 101)
        points += 1 - points % 2
        while points > 5 and points**n > max(math.prod(op.shape), 101**2):
            points -= 2
        shape = (points,) * n
    return tuple(np.linspace(-w, w, k) for w, k in zip(e_half_width, shape)), e_half_width


def _method(coordinates: _Coordinates, loss: float) -> str:
    """``Solution.method``: how the solve was made."""
    method = Solution.method
    if coordinates.triangular:
        method += _TRIANGULAR_METHOD
    elif coordinates.blocks is not None:
        correlated = ", the noise correlated across them: smoothed by FFT" if coordinates.correlated else ""
        method += _BLOCK_METHOD.format(correlated=correlated)
    return method + (_LOSS_METHOD if loss else "")


def _assemble(truncation: _Truncation, problem: Problem, tol, max_iter, rounds, seconds, resolved,
              wanted) -> Solution:
    theta, delay, n = problem.theta, problem.delay, problem.n
    op = truncation.op
    eta_low, eta_high = _boundary_eta(op, truncation.coefficients, theta, truncation.J, truncation.boundary)
    grid, e_half_width = _display_grid(op, n)
    coordinates = op.coordinates
    rate, _, _ = _attempt_rate(op, truncation.send, truncation.voi, _RATE_RTOL, max_iter, truncation.boundary,
                               truncation.voi_at)
    solution = Solution(
        J=truncation.J, J_low=truncation.J_low, J_high=truncation.J_high,
        iterations=truncation.iterations, converged=truncation.converged,
        theta=theta, delay=delay, tol=tol, max_iter=max_iter, grid=grid,
        eta_low=eta_low, eta_high=eta_high,
        edge_mass=float(truncation.edge_mass), points_per_dim=op.shape,
        half_width=tuple(float(w) for w in e_half_width), box=op.half_width, spacing=op.spacing,
        box_rounds=rounds, solve_time=seconds, xi_rank=coordinates.xi_rank,
        reachable_dim=coordinates.reachable_dim, coordinates=coordinates.from_z.copy(),
        resolved=resolved, wanted_spacing=tuple(float(w) for w in wanted),
        loss=problem.loss, rate=rate, regulation=truncation.J - theta * rate, tail=problem.tail,
        method=_method(coordinates, problem.loss),
        _operator=op, _coefficients=truncation.coefficients, _tail_constant=truncation.h_out,
    )
    return solution  # h, Eh and voi on ``grid`` when first read
