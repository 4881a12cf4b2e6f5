"""Relative value iteration for the average-cost scheduling problem (docs/model.md sections 3-4).

The Bellman operator is

    (T h)(e) = min{ theta + E h(xi),  e'We + E h(Ae + xi) },    xi ~ N(0, Xi),

with W = M (one-step delay) or Sigma (delay "none"). It is applied matrix-free:

1. The grid lives in whitened coordinates z = Xi^-1/2 e, where the noise is N(0, I)
   and the Gaussian convolution F = h * N(0, I) is separable. Along each axis it is
   computed by the trapezoid rule, whose error is spectrally small on the smooth
   parts of h and O(spacing^2) only at its kink (the send boundary); that part is
   cancelled by node values from the Euler-Maclaurin formula, shared among the axes by
   the send boundary's normal (``_kink_correction``).
2. F is smooth, so E h(Ae + xi) = F(Ae) is read off a cubic spline of F on an output
   grid that covers A applied to the box.
3. Outside the box the law sends: its value is the value of sending, kept as one
   extra state, so the truncated problem is itself an average-cost problem and the
   span bracket min(Th - h) <= J* <= max(Th - h) applies to it.

The box and the spacing are chosen automatically when not given: the spacing follows
the spread of xi, the box grows until the stationary probability of leaving it
(``edge_mass``) is negligible against J*/theta.

Singular Xi (rank r < n: p < n, or singular W, V). Without a send e moves in the
reachable subspace R of (A, Xi^1/2), and a send restarts it in range(Xi), so only R is
visited. When dim R = d < n the problem is solved exactly on R (coordinates a = V'e for
an orthonormal basis V of R). On R, the grid coordinates z have their first r axes
along range(Xi), whitened, and the other d - r axes along a complement, scaled by the
spread that A carries into them (the d-step reachability Gramian); the convolution
smooths the first r axes only, and E h(Ae + xi) is still a spline of it at Ae.

Four dimensions (docs/model.md section 10; d in BLOCK_DIMS). z are
block coordinates instead (``grid_maps.real_block_form``): A_white is block diagonal, so
the spline at Az is a product of 1-D and 2-D maps (``grid_maps.BlockInterpolation``: 4
or 16 weights a node per block, not 256). Where xi is correlated across the blocks, the
smoothing is one convolution with the correlated density by FFT
(``grid_maps.CorrelatedSmoothing``), else it stays separable. Two nearly parallel real
eigenvectors, which xi spans only together, make one 2-D block. For a singular Xi (r < d)
z are triangular coordinates (``grid_maps.triangular_form``): A's eigenvectors sheared so
that xi is white on the first r axes and 0 on the others, which span an A-invariant
subspace; A_white is then block lower triangular, each block's map also spans the axes
before it, and the smoothing is separable along the noise axes only, as in 2-D and 3-D. A
defective or ill-conditioned A keeps the whitened coordinates.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from workers.errors import ArgumentError, WorkersError
from workers.grid_maps import (BlockInterpolation, CorrelatedSmoothing, SeparableExpectation, along_axis,
                               correlated_lengths, interpolation_matrix, linear_on, prefilter_adjoint,
                               real_block_form, triangular_form)
from workers.model import Model, _check_delay
from workers.problem import Problem, problem_of, tail_weight
from workers.stopping import checkpoint

__all__ = ["Solution", "solve", "least_grid", "LeastGrid", "memory_estimate", "GridTooLargeError",
           "SingularNoiseError", "DimensionError", "MAX_MEMORY_BYTES", "MAX_REACHABLE_DIM", "BLOCK_DIMS"]

MAX_MEMORY_BYTES = 2**30
"""Refuse grids whose operator would need more memory than this (bytes)."""

MAX_REACHABLE_DIM = 4
"""The largest dimension of the visited subspace R that the solver's rules are set for
(AUTO_SPACING, RESOLVE, ...): n <= 4, or a larger plant whose noise reaches at most 4."""

BLOCK_DIMS = (4,)
"""Dimensions d solved in block coordinates (``grid_maps.real_block_form``): 4^d weights
a node of a general cubic interpolation at Ae become 4 to 16 per block."""

AUTO_SPACING = {1: 0.1, 2: 0.4, 3: 0.5, 4: 0.5}
"""Grid spacing, in standard deviations of xi per whitened axis, by solved dimension d.
With the kink correction (``_kink_correction``) J* is within 7e-5 of a grid 4 to 5
times finer at this spacing where the no-send region's inradius is above 1 sd
(measured on the systems of tests/test_regimes.py and the paper's example). In 4-D
(block coordinates, the normal's kink shares) on the isotropic plant a = 0.9, theta = 1
(inradius 1.4 sd), box +-6 sd: 5.8e-5 off the radial reference at 0.5 sd, 4.5e-5 at
0.4, 2.4e-5 at 0.33, for 1, 2 and 5 times the work."""

RESOLVE = {1: 5, 2: 3, 3: 3, 4: 3}
"""Nodes per inradius of the no-send region (noise axes), by d. Where the region
spans few nodes the kink, not the noise, sets the error (docs/model.md section 4); with the
correction, at this many nodes J* is within 6e-5 of a grid 4 to 5 times finer down to
an inradius of 0.2 standard deviations (measured as above). In 3-D (the normal's kink
shares) the rotated isotropic plants a = 1.2, theta = 3 and a = 1.1, theta = 1 were 1.0e-3
and 2.0e-4 off the radial reference at 2 nodes per inradius, 1.4e-4 and 5.1e-6 at 3, and
tests/systems.py three_state kept its grids (the same J* and time), so 3. In 4-D the isotropic plant
a = 1.2, theta = 3 (inradius 0.93 sd) was 2.8e-4 off the radial reference at 2 nodes per
inradius and 7.4e-5 at 0.42 sd (the finest MAX_POINTS allowed), so 3. An inradius of
0.3 sd (a = 1.2, theta = 0.3) holds the origin node alone at any spacing MAX_POINTS allows,
and the whole region moves J* by 3.1e-4: on a box of +-5 sd J* swings from +5.7e-6 to
-2.8e-4, -1.7e-4, -8.5e-5 and +1.7e-5 at 0.5, 0.4, 0.33, 0.29 and 0.25 sd, and the solve,
its box grown to +-7.5 sd by an edge mass at the tolerance, is 2.8e-4 off at 0.42 sd
(``resolved`` False)."""

MAX_REFINEMENT = {1: 100, 2: 6, 3: 2, 4: 2}
"""The resolving spacing is at most this many times finer than the automatic one, by d."""

MAX_POINTS = {1: 20_001, 2: 250_000, 3: 250_000, 4: 2_000_000}
"""Nodes an automatic grid may have, by d (the memory limit applies as well). Where the
rules above ask for more, the grid is coarsened to fit and ``Solution.resolved`` is False.
In 4-D a 37^4 grid (1.9 million nodes, separable smoothing) took 14-19 s of CPU a solve
and about 0.5 GB by memory_estimate; 2 million keeps the batch reactor's correlated grid under 1 GB."""

SINGULAR_SPACING = {2: (0.1, 0.25), 3: (0.25, 0.5), 4: (0.35, 0.28)}
"""(noise axes, unsmoothed axes) spacing when Xi is singular on R, by d: in standard
deviations of xi along the noise axes and of the reachability Gramian along the others.
The noise axes need the finer spacing: h keeps its kink along the unsmoothed axes.
In 4-D (triangular coordinates), measured on the batch reactor with its two outputs (Xi of
rank 2 on R of dimension 4) at theta 0.1, box fixed: J* settled at 0.3 sd on the noise
axes (0.21 moved it by 1e-5) and 0.56 Gramian sd on the others (0.4 moved it by 1.6e-5),
but was 6e-4 low at 0.8 Gramian sd, so the unsmoothed axes need about as fine a spacing
as the noise axes. Such a grid has 7 million nodes (2.3 GB); within MAX_POINTS the
automatic one is coarsened by a common factor to at most twice this spacing, which
0.28 keeps at 0.56 on the unsmoothed axes (0.35 on the noise axes leaves their
refinement for the no-send region to RESOLVE): J* is then 7e-4 (theta 0.05) and 1.1e-3
(theta 0.1) above that finer grid, and the law simulates to it within 1 se
(tests/test_four_states.py)."""

_DENSE_ENTRIES = 2**20  # an axis map with at most this many entries (and nodes) is a matrix
_DENSE_NODES = 256
_KERNEL_REACH = 9.0  # standard deviations; the normal tail beyond is below 1e-18
_FFT_ARRAYS = 3  # the correlated smoothing's kernel transform and FFT arrays, in real arrays of its grid
_SPLINE_MARGIN = 6  # output nodes beyond A(box); the spline's boundary effect decays as 0.27^k
_EDGE_TOLERANCE = 1e-6  # edge_mass * theta / J* must stay below this
# With losses the quadratic tail is the value of sending beyond the box, exact but for
# the rare return of an undelivered state into the box: at an edge mass of 7e-4, J* moved
# by under 1e-8 (relative) when the box tripled (a scalar and a 2-D plant with a stable
# mode, the coupled plant; theta 0.1 and 1, loss 0.3). At this tolerance (edge masses up
# to 8.5e-3) J* moved by at most 2e-6 when the box doubled (the paper's and the coupled
# plant, three thetas each, loss 0.1 and 0.3), and the solve took 2-3 boxes, not 6.
_EDGE_TOLERANCE_TAIL = 1e-2
_BOX_GROWTH = 1.5  # per round of the final grid (whose solves cost)
_PILOT_GROWTH = 1.2  # per round of the pilot (which costs little): a box little larger than needed
_MAX_BOX_ROUNDS = 6
_MAX_PILOT_ROUNDS = 12
_PILOT_SPACING = 1.0
_BOX_MARGIN = 3.0  # standard deviations of xi beyond where the stationary law lives
_XI_RANK_RTOL = 1e-9
_KINK_RESOLVED = 2.0  # the kink correction needs |VoI''| <= this * |VoI'| (per node) at the root
_KINK_EVERY = 3  # iterations per recomputation of the kink correction
_KINK_DIVERGING = 4.0  # VoI's range over its first, beyond which the correction is dropped (``_iterate``)
_KINK_STALL = 20  # recomputations of the correction without halving the span, after which it is frozen
_SPACING_SLACK = 1.25  # re-solve only when the resolving spacing is this much finer
_RATE_RTOL = 1e-6  # the attempt rate's bracket, relative (``_attempt_rate``): its error is 1e-7 or less
_REACH_RTOL = 1e-9  # singular values of the reachability matrix below this (relative) are 0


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


class GridTooLargeError(WorkersError):
    """The requested or automatically chosen grid does not fit in memory."""


class SingularNoiseError(WorkersError):
    """Xi = 0: the mismatch never leaves 0, so there is nothing to schedule."""


class DimensionError(WorkersError):
    """e moves in more than MAX_REACHABLE_DIM dimensions: no grid rules are set for it."""


def dimension_refusal(reachable_dim: int, n: int) -> str | None:
    """Why a plant whose error moves in ``reachable_dim`` dimensions (of n) is refused;
    None when it is not."""
    if reachable_dim <= MAX_REACHABLE_DIM:
        return None
    return (f"its estimation error moves in {reachable_dim} dimensions (n = {n}); value iteration "
            f"supports at most {MAX_REACHABLE_DIM}: n = 1 to {MAX_REACHABLE_DIM}, or a larger plant whose "
            f"noise reaches a subspace of dimension <= {MAX_REACHABLE_DIM} (docs/model.md section 10)")


@dataclass(frozen=True)
class Solution:
    """The solved average-cost problem for one system and one theta.

    Attributes
    ----------
    J, J_low, J_high : float
        J* and the bracket J_low <= J* <= J_high of the grid's problem (span stopping
        rule): they bound the J* of the truncated, discretized problem solved, not the
        plant's, from which the grid's error (within 1e-4 where ``resolved``) sets it apart.
    iterations : int
    converged : bool
        Whether the bracket width fell below ``tol`` within ``max_iter`` iterations.
    theta : float
    delay : str
    tol : float
    max_iter : int
    grid : tuple of ndarray
        The axes e_0, ..., e_{n-1} of the grid on which ``h``, ``Eh`` and ``voi`` are given.
    h, Eh, voi : ndarray, shape (len(grid[0]), ..., len(grid[n-1]))
        The relative value h(e), E h(Ae + xi) and VoI(e) on ``grid``, an axis-aligned box
        inside the solved one (the same box when Xi is diagonal).
    eta_low, eta_high : float
        The smallest and the largest e'We on the send boundary VoI(e) = 0, located by
        false position on the spline VoI along every grid edge it crosses. Always
        eta_low <= eta_high; they agree (up to interpolation) exactly when the law is a
        quadratic threshold, and in 1-D. NaN when the boundary does not cross the box.
    edge_mass : float
        Stationary probability, under the computed law, of leaving the solved box.
    points_per_dim : tuple of int
        Nodes per axis of z, length d (and per axis of ``grid`` when d = n).
    half_width : tuple of float
        Half-widths of ``grid`` per axis of e.
    box : tuple of float
        Half-widths of the solved box per axis of z, in standard deviations of xi (along
        the unsmoothed axes of a singular Xi: of the reachability Gramian).
    spacing : tuple of float
        Node spacing per axis of z, in the same units.
    box_rounds : int
        How many boxes the automatic choice solved.
    solve_time : float
        Seconds of wall time.
    xi_rank : int
        r, the rank of Xi: the first r axes of z carry noise and are smoothed.
    reachable_dim : int
        d, the dimension of the subspace R that e visits; the problem is solved on R.
    resolved : bool
        Whether the automatic grid is as fine as its accuracy rules ask (the noise, and
        the no-send region: RESOLVE). False when MAX_REFINEMENT, MAX_POINTS
        or the memory limit stopped the refinement, or when the automatic box ended
        before ``edge_mass`` was negligible (the memory limit kept it from growing, or
        its rounds ran out): J* may then be off by more than 1e-4. Always True for a
        box given by ``half_width``, and for a grid given by ``points_per_dim`` whose box
        grew enough.
    wanted_spacing : tuple of float
        The spacing per axis of z that the rules asked for (in the units of ``spacing``).
    loss : float
        The drop probability of the link (docs/model.md section 8); theta is paid per attempt.
    rate : float
        The stationary attempt rate of the computed law (sends, and every step outside
        the box): the law's own average-cost equation with stage cost 1 an attempt,
        under the same corrected quadrature as J* (``_attempt_rate``). Continuous in
        theta on a fixed grid; it agrees with dJ*/dtheta (the envelope theorem). Measured
        within 2e-5 of an independent reference in 1-D (tests/rate_reference.py), and
        within 4e-4 of dJ*/dtheta in 2-D to 4-D (the stationary pass's rate was 0.2-3.7%
        off in 1-D).
    regulation : float
        The law's regulation cost, the average of (1 - delta gamma) e'We: the distortion
        D = J* - theta rate (docs/model.md section 11).
    tail : ndarray, shape (n, n)
        H = loss (W + A'HA): beyond the box h(e) = const + e'He (0 without loss).
    coordinates : ndarray, shape (n, d)
        e = coordinates @ z: the grid's axes in e (the symmetric square root of Xi when
        Xi is nonsingular). A point e off R is read at its orthogonal projection on R.
    """

    J: float
    J_low: float
    J_high: float
    iterations: int
    converged: bool
    theta: float
    delay: str
    tol: float
    max_iter: int
    grid: tuple
    h: np.ndarray
    Eh: np.ndarray
    voi: np.ndarray
    eta_low: float
    eta_high: float
    edge_mass: float
    points_per_dim: tuple
    half_width: tuple
    box: tuple
    spacing: tuple
    box_rounds: int
    solve_time: float
    xi_rank: int
    reachable_dim: int
    coordinates: np.ndarray
    resolved: bool = True
    wanted_spacing: tuple = ()
    loss: float = 0.0
    rate: float = math.nan
    regulation: float = math.nan
    tail: np.ndarray | None = None
    method: str = (
        "relative value iteration on a whitened grid; separable Gaussian convolution of h "
        "by the trapezoid rule with its kink at the send boundary corrected "
        "(Euler-Maclaurin, the axes' corrections shared by the boundary's normal), "
        "cubic-spline interpolation of E h at Ae; "
        "the law sends outside the box; its attempt rate the fixed law's average attempt count "
        "under the same quadrature, the send indicator's jump corrected as the kink is"
    )
    _operator: "_Operator" = field(repr=False, default=None)
    _coefficients: np.ndarray = field(repr=False, default=None)
    _tail_constant: float = field(repr=False, default=math.nan)

    def expected_h(self, e: np.ndarray) -> np.ndarray:
        """E h(Ae + xi) at points ``e`` of shape (..., n); NaN beyond the output grid."""
        return self._operator.expected_h_at(self._coefficients, np.asarray(e, dtype=float))

    def value_of_information(self, e: np.ndarray) -> np.ndarray:
        """VoI(e) = (1 - loss) (e'We + E h(Ae + xi) - J*) - theta at points of shape (..., n)."""
        e = np.asarray(e, dtype=float)
        _, voi = self._operator.inside_and_voi(self._coefficients, e, self.theta, self.J)
        return voi

    def on_grid(self, grid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """h, E h(Ae + xi) and VoI on the axis-aligned grid with axes ``grid`` (n 1-D arrays).

        Points outside the solved box get h = theta (the law sends there; with losses
        the quadratic tail const + e'He) and NaN for E h and VoI.

        Returns
        -------
        h, Eh, voi : ndarray, shape (len(grid[0]), ..., len(grid[n-1]))
        """
        mesh = np.stack(np.meshgrid(*grid, indexing="ij"), axis=-1)
        inside = self._operator.inside(mesh)
        Eh = np.where(inside, self.expected_h(mesh), np.nan)
        quad = self._operator.coordinates.quadratic(mesh)
        # h = min(N - J, theta - loss J + loss N) with N = e'We + E h(Ae + xi) (docs/model.md
        # section 8): flat at theta on the send region without losses.
        waiting = quad + Eh - self.J
        outside = self.theta if not self.loss else self._tail_constant + self._operator.tail_at(mesh)
        h = np.where(inside, np.minimum(self.theta + self.loss * waiting, waiting), outside)
        keep = 1.0 - self.loss
        return h, Eh, keep * (quad + Eh) - self.theta - keep * self.J

    def policy(self, e: np.ndarray) -> np.ndarray:
        """Whether to send at ``e`` (shape (..., n)): VoI(e) >= 0, and always outside the box.

        Returns
        -------
        ndarray of bool, shape (...)
        """
        e = np.asarray(e, dtype=float)
        inside, voi = self._operator.inside_and_voi(self._coefficients, e, self.theta, self.J)
        with np.errstate(invalid="ignore"):
            return ~inside | (voi >= 0)


class _AxisMap:
    """One axis of the separable map from h on the nodes to the spline coefficients of
    F = h * N(0, 1) on the output grid (of h itself along an unsmoothed axis).

    Both grids are multiples of ``spacing`` centred at 0, so the trapezoid rule is a
    discrete convolution with the sampled normal density (done by FFT, so a fine 1-D
    grid costs N log N, not N^2), and an unsmoothed axis is a shift. h is taken as 0
    beyond the nodes. The cubic-spline prefilter (mirror boundary) follows
    (``grid_maps.prefilter_adjoint`` gives its transpose).
    """

    def __init__(self, nodes: int, outputs: int, spacing: float, smoothed: bool):
        self.nodes, self.outputs = nodes, outputs
        reach = int(math.floor(_KERNEL_REACH / spacing + 1e-9)) if smoothed else 0
        offsets = np.arange(-reach, reach + 1) * spacing
        self.kernel = spacing * np.exp(-0.5 * offsets**2) / math.sqrt(2 * math.pi) if smoothed else np.ones(1)
        self.reach = reach
        # output j is entry j + shift of the full convolution with the nodes
        self.shift = (nodes - 1) // 2 - (outputs - 1) // 2 + reach
        # F(0) (the output at z = 0), from the same weights, by node
        index = np.arange(nodes) - (nodes - 1) // 2 + reach
        valid = (index >= 0) & (index <= 2 * reach)
        self.at_zero = np.where(valid, self.kernel[np.clip(index, 0, 2 * reach)], 0.0)
        # A small axis is faster as a dense matrix product than as an FFT.
        self.dense = None
        if nodes * outputs <= _DENSE_ENTRIES and nodes <= _DENSE_NODES:
            index = np.arange(outputs)[:, None] + self.shift - np.arange(nodes)[None, :]
            weights = np.where((index >= 0) & (index <= 2 * reach), self.kernel[np.clip(index, 0, 2 * reach)], 0.0)
            self.dense = ndimage.spline_filter1d(weights, order=3, axis=0, mode="mirror")
            self.dense_T = self.dense.T.copy()

    def _convolved(self, array: np.ndarray, axis: int, start: int, length: int) -> np.ndarray:
        """Entries start .. start + length - 1 along ``axis`` of the full convolution of
        ``array`` with the kernel (0 where they fall outside it)."""
        if self.kernel.size == 1:
            full = array
        else:
            shape = [1] * array.ndim
            shape[axis] = self.kernel.size
            import scipy.signal  # here: its import is most of a worker's start, and a small grid never needs it

            full = scipy.signal.oaconvolve(array, self.kernel.reshape(shape), mode="full", axes=axis)
        size = full.shape[axis]
        low, high = max(start, 0), min(start + length, size)
        if low == start and high == start + length:
            return full[(slice(None),) * axis + (slice(low, high),)]
        result_shape = list(array.shape)
        result_shape[axis] = length
        result = np.zeros(result_shape)
        if high > low:
            result[(slice(None),) * axis + (slice(low - start, high - start),)] = \
                full[(slice(None),) * axis + (slice(low, high),)]
        return result

    def forward(self, array: np.ndarray, axis: int) -> np.ndarray:
        """Node values along ``axis`` to spline coefficients on the output grid."""
        if self.dense is not None:
            return along_axis(self.dense, array, axis)
        return self._forward(array, axis)

    def _forward(self, array: np.ndarray, axis: int) -> np.ndarray:
        convolved = self._convolved(array, axis, self.shift, self.outputs)
        return ndimage.spline_filter1d(convolved, order=3, axis=axis, mode="mirror")

    def adjoint(self, array: np.ndarray, axis: int) -> np.ndarray:
        """The transpose of ``forward``: output-grid values along ``axis`` to the nodes."""
        if self.dense is not None:
            return along_axis(self.dense_T, array, axis)
        return self._convolved(prefilter_adjoint(array, axis), axis, 2 * self.reach - self.shift, self.nodes)


def _symmetric_sqrt(matrix: np.ndarray) -> np.ndarray:
    eigenvalues, vectors = np.linalg.eigh(matrix)
    return (vectors * np.sqrt(np.clip(eigenvalues, 0, None))) @ vectors.T


def _positive_eigenspace(matrix: np.ndarray):
    """Eigenvalues above _XI_RANK_RTOL of the largest, and their eigenvectors (columns)."""
    eigenvalues, vectors = np.linalg.eigh((matrix + matrix.T) / 2)
    keep = eigenvalues > _XI_RANK_RTOL * max(eigenvalues[-1], 0.0)
    return eigenvalues[keep], vectors[:, keep], vectors[:, ~keep]


class _Coordinates:
    """The coordinates the grid lives in: e = coordinates @ z on the visited subspace R.

    Attributes
    ----------
    xi_rank : int
        r, the rank of Xi.
    reachable_dim : int
        d = dim R, R = span{Xi^1/2, A Xi^1/2, ..., A^(n-1) Xi^1/2}.
    basis : ndarray, shape (n, d)
        Orthonormal basis V of R (the identity when d = n).
    A, Xi, weight : ndarray, shape (d, d)
        The problem restricted to R: V'AV, V'XiV, V'WV.
    T, T_inv : ndarray, shape (d, d)
        a = V'e = T z. The first r columns of T span range(Xi) with T_r T_r' = Xi (so xi
        is N(0, I) on the first r axes of z and 0 on the others); the symmetric square
        root of Xi when r = d.
    to_z : ndarray, shape (d, n)
        T^-1 V': z of a point e (of its projection on R).
    loss : float
    tail_white : ndarray, shape (d, d), or None
        H in z: beyond the box h = const + z'Hz; None without losses.
    from_z : ndarray, shape (n, d)
        V T: e of a point z.
    blocks : tuple of tuple of int, or None
        For d in BLOCK_DIMS: the blocks of A_white = T^-1 A T (``real_block_form``).
    triangular : bool
        Whether A_white is block lower triangular (``triangular_form``, for r < d), not
        block diagonal.
    noise_white : ndarray, shape (d, d)
        The covariance of xi in z; ``correlated`` says whether it is not diagonal.
    """

    def __init__(self, model: Model, delay: str, loss: float = 0.0):
        A = model.plant.A
        weight = model.weight(delay)
        n = model.n
        eigenvalues, range_vectors, _ = _positive_eigenspace(model.Xi)
        self.xi_rank = r = len(eigenvalues)
        if r == 0:
            raise SingularNoiseError(
                "Xi: zero (no process or measurement noise reaches the estimate), so e stays "
                "at 0 and J* = 0: there is nothing to schedule"
            )
        if r == n:
            self.basis = np.eye(n)
        else:
            noise = range_vectors * np.sqrt(eigenvalues)
            blocks = [noise]
            for _ in range(n - 1):
                blocks.append(A @ blocks[-1])
            left, singular_values, _ = np.linalg.svd(np.hstack(blocks), full_matrices=False)
            d = int(np.sum(singular_values > _REACH_RTOL * singular_values[0]))
            self.basis = left[:, :d] if d < n else np.eye(n)
        V = self.basis
        self.reachable_dim = d = V.shape[1]
        self.A = V.T @ A @ V
        self.Xi = V.T @ model.Xi @ V
        self.Xi = (self.Xi + self.Xi.T) / 2
        self.weight = V.T @ weight @ V
        self.weight = (self.weight + self.weight.T) / 2
        # Block coordinates (``real_block_form``; for a singular Xi ``triangular_form``)
        # when d is in BLOCK_DIMS; else, and for a defective A, the whitened ones.
        self.blocks, self.triangular = None, False
        if r < d:
            # The d-step reachability Gramian: the spread of e after d steps of waiting.
            gramian = np.zeros((d, d))
            term = self.Xi.copy()
            for _ in range(d):
                gramian += term
                term = self.A @ term @ self.A.T
        form = None
        if d in BLOCK_DIMS:
            form = real_block_form(self.A, self.Xi) if r == d else triangular_form(self.A, self.Xi, r, gramian)
        if form is not None:
            (self.T, self.blocks), self.triangular = form, r < d
        elif r == d:
            self.T = _symmetric_sqrt(self.Xi)
        else:
            eigenvalues, range_vectors, null_vectors = _positive_eigenspace(self.Xi)
            # The complement is Gramian-orthogonal to range(Xi), and whitened: under
            # N(0, gramian) its coordinates are uncorrelated with the noise axes'.
            spread = null_vectors.T @ gramian @ null_vectors
            complement = gramian @ null_vectors @ np.linalg.inv(_symmetric_sqrt(spread))
            self.T = np.hstack([range_vectors * np.sqrt(eigenvalues), complement])
        self.T_inv = np.linalg.inv(self.T)
        self.to_z = self.T_inv @ V.T
        self.from_z = V @ self.T
        self.A_white = self.T_inv @ self.A @ self.T
        # the covariance of xi in z: I on the first r axes, 0 on the others (whitened), or
        # correlated across the blocks (block coordinates)
        self.noise_white = np.diag(np.asarray(self.smoothed, dtype=float))
        if self.blocks is not None:
            within = np.tril(np.ones((d, d), dtype=bool)) if self.triangular else np.zeros((d, d), dtype=bool)
            for block in self.blocks:
                within[np.ix_(block, block)] = True
            self.A_white = np.where(within, self.A_white, 0.0)  # exact, but for rounding
        if self.blocks is not None and not self.triangular:
            noise = self.T_inv @ self.Xi @ self.T_inv.T
            self.noise_white = (noise + noise.T) / 2
        off_diagonal = self.noise_white - np.diag(np.diag(self.noise_white))
        self.correlated = bool(np.abs(off_diagonal).max() > 1e-12)
        self.weight_white = self.T.T @ self.weight @ self.T
        self.weight_white = (self.weight_white + self.weight_white.T) / 2
        # Beyond the box h = const + z'Hz (docs/model.md section 8); R is A-invariant, so H
        # solved on R is H restricted to it. None without losses (h is constant there).
        self.loss = float(loss)
        self.tail_white = None
        if self.loss:
            tail = self.T.T @ tail_weight(self.A, self.weight, self.loss) @ self.T
            self.tail_white = (tail + tail.T) / 2

    @property
    def smoothed(self) -> tuple:
        """Whether each axis of z carries noise (the convolution smooths along it)."""
        return tuple(axis < self.xi_rank for axis in range(self.reachable_dim))

    @property
    def kernel_reach(self) -> np.ndarray:
        """Per axis of z, how far the smoothing carries h: _KERNEL_REACH standard
        deviations of xi along it (0 along an unsmoothed axis, where xi is 0)."""
        return _KERNEL_REACH * np.sqrt(np.clip(np.diag(self.noise_white), 0.0, None))

    def quadratic(self, e: np.ndarray) -> np.ndarray:
        """e'We of the projection of e (shape (..., n)) on R."""
        z = e @ self.to_z.T
        return np.einsum("...i,ij,...j->...", z, self.weight_white, z)


def memory_estimate(shape: tuple, out_shape: tuple, spacing: tuple, *, blocks=None, correlated=False,
                    triangular=False) -> int:
    """Bytes that value iteration on this grid allocates at its peak (numpy arrays, as
    tracemalloc counts them): 1 to 1.6 times what was measured, plus 1 MB, in 1-D to 4-D
    (tests/test_value_iteration.py and tests/test_four_states.py check it).

    ``blocks`` (of ``real_block_form``) for block coordinates, ``triangular`` for their
    block lower triangular form, ``correlated`` for the correlated smoothing by FFT."""
    d = len(shape)
    nodes, outputs = math.prod(shape), math.prod(out_shape)
    arrays = nodes * 8 * 12 + outputs * 8 * 4
    if blocks is None:
        interpolation = (nodes + 1) // 2 * 4**d * 14  # CSR values and int32 indices, and the weights while built
    else:  # the blocks' matrices (CSR and its transpose for a plane), and the products' intermediates
        interpolation = 2 * outputs * 8
        for block in blocks:
            span = range(block[-1] + 1) if triangular else block
            rows = math.prod(shape[i] for i in span)
            interpolation += rows * 4 ** len(block) * (16 if len(span) == 1 else 24)
    if correlated:
        _, lengths = correlated_lengths(shape, out_shape, spacing, (1.0,) * d)  # unit marginals (whitened)
        if all(len(block) == 1 for block in blocks):  # the prefilter inside the 1-D maps: no intermediates
            interpolation -= 2 * outputs * 8  # (1.2 to 1.3 times the batch reactor's peaks at 17^4 to 25^4)
        return interpolation + arrays + math.prod(lengths) * 8 * _FFT_ARRAYS + 2**20
    if blocks is not None and not triangular and all(k * out <= _DENSE_ENTRIES and k <= _DENSE_NODES for k, out in zip(shape, out_shape)):
        # grid_maps.SeparableExpectation: the iterations form no array of the output grid,
        # only the solve's end does (1.2 to 1.45 times the peaks at 21^4 to 31^4 nodes)
        arrays, interpolation = nodes * 8 * 24 + outputs * 8 * 2, interpolation - 2 * outputs * 8
    axes = 0
    for k, out, step in zip(shape, out_shape, spacing):
        if k * out <= _DENSE_ENTRIES and k <= _DENSE_NODES:
            axes += k * out * 8 * 5  # the matrix, its transpose, the weights and their index
        else:  # the FFT's padded complex arrays, along this axis
            axes += outputs // out * (out + k + 2 * int(_KERNEL_REACH / step)) * 16
    return interpolation + arrays + axes + 2**20  # and about 1 MB whatever the grid


def _out_center(A_white: np.ndarray, half_width, spacing, kernel_reach=None) -> tuple:
    """Index of z = 0 on the output grid, per axis: it covers A applied to the box, but
    no further than the box and the kernel's reach (``_Coordinates.kernel_reach``), beyond
    which F = h_out (the law sends outside the box), and a point Az there is read at the
    grid's edge. A non-normal A_white (noise spread over 1e-4 to 1e1) carried the box
    hundreds of times beyond itself: a 27 x 29 grid asked for 359 GB of outputs."""
    half_width = np.asarray(half_width, dtype=float)
    reach = np.abs(A_white) @ half_width
    if kernel_reach is not None:
        reach = np.minimum(reach, half_width + np.asarray(kernel_reach))
    return tuple(int(math.ceil(r / d)) + _SPLINE_MARGIN for r, d in zip(reach, spacing))


def _format_box(half_width) -> str:
    return " x ".join(f"+-{w:.3g}" for w in half_width)


def _format_bytes(count: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if count < 1024 or unit == "TB":
            return f"{count:.3g} {unit}"
        count /= 1024


class _Operator:
    """The Bellman operator on one box in whitened coordinates, and its transpose."""

    def __init__(self, coordinates: _Coordinates, half_width, points_per_dim, max_memory: int):
        self.coordinates = coordinates
        self.T, self.T_inv = coordinates.from_z, coordinates.to_z
        n = coordinates.reachable_dim
        self.half_width = tuple(float(w) for w in half_width)
        self.shape = tuple(int(k) for k in points_per_dim)
        self.spacing = tuple(2 * w / (k - 1) for w, k in zip(self.half_width, self.shape))
        self.axes = tuple(np.linspace(-w, w, k) for w, k in zip(self.half_width, self.shape))
        A_white = coordinates.A_white
        self.out_center = _out_center(A_white, self.half_width, self.spacing, coordinates.kernel_reach)
        self.out_shape = tuple(2 * c + 1 for c in self.out_center)
        need = memory_estimate(self.shape, self.out_shape, self.spacing, blocks=coordinates.blocks,
                               correlated=coordinates.correlated, triangular=coordinates.triangular)
        if need > max_memory:
            nodes = " x ".join(str(k) for k in self.shape)
            raise GridTooLargeError(
                f"a grid of {nodes} = {math.prod(self.shape):,} points (a box of "
                f"{_format_box(self.half_width)} sd of xi) needs about {_format_bytes(need)}, "
                f"over the limit of {_format_bytes(max_memory)}"
            )
        # The smoothing: separable (axis maps) when xi's axes are uncorrelated in z, else
        # one correlated convolution (block coordinates).
        self.maps, self.smoothing = [], None
        if coordinates.correlated:
            self.smoothing = CorrelatedSmoothing(self.shape, self.out_shape, self.spacing, coordinates.noise_white)
            # F(0): the output at z = 0, exact (no interpolation needed there), by node
            self.restart = self.smoothing.at_zero
        else:
            self.maps = [
                _AxisMap(k, out, d, smoothed)
                for k, out, d, smoothed in zip(self.shape, self.out_shape, self.spacing, coordinates.smoothed)
            ]
            # F(0) as above, per axis
            self.at_zero = [m.at_zero for m in self.maps]
            self.restart = functools.reduce(np.multiply.outer, self.at_zero)
        mesh = np.stack(np.meshgrid(*self.axes, indexing="ij"), axis=0).reshape(n, -1)
        self.quad = np.einsum(
            "iq,ij,jq->q", mesh, coordinates.weight_white, mesh
        ).reshape(self.shape)
        # With losses h = h_out + z'Hz beyond the nodes: the convolution takes h minus
        # that tail (0 beyond the nodes), and E of the tail at Az, (Az)'H(Az) + tr H on
        # the noise axes, is added back exactly.
        self.tail = coordinates.tail_white
        if self.tail is not None:
            moved = A_white @ mesh
            self.tail_nodes = np.einsum("iq,ij,jq->q", mesh, self.tail, mesh).reshape(self.shape)
            self.tail_noise = float(np.trace(self.tail[:coordinates.xi_rank, :coordinates.xi_rank])
                                    if not coordinates.correlated else np.trace(self.tail @ coordinates.noise_white))
            self.tail_moved = np.einsum("iq,ij,jq->q", moved, self.tail, moved).reshape(self.shape) \
                + self.tail_noise
        self.center = tuple(k // 2 for k in self.shape)
        # h(-z) = h(z) (docs/model.md section 4), and the grids are symmetric: the node of flat
        # index N - 1 - i is node i reflected, as is the output of flat index O - 1 - o.
        # So E h is interpolated at the first half of the nodes only, and mirrored.
        self.half = (mesh.shape[1] + 1) // 2
        self.blocks = self.expectation = None
        if coordinates.blocks is not None:  # a product of 1-D and 2-D maps, on every node
            self.blocks = BlockInterpolation(A_white, coordinates.blocks, self.axes, self.spacing,
                                             self.out_center, self.out_shape, coordinates.triangular)
            separable = not coordinates.triangular  # a triangular A's maps span the axes before their block
            if separable and self.maps and all(m.dense is not None for m in self.maps):
                # the iteration's smoothing and interpolation block by block (37^4 nodes:
                # 0.6 of the time of the one then the other, 1 x 1 blocks 0.25)
                self.expectation = SeparableExpectation(self.blocks, [m.dense for m in self.maps])
            elif separable and self.smoothing is not None:  # the convolution, then the prefilter inside the maps
                prefilters = [ndimage.spline_filter1d(np.eye(o), order=3, axis=0, mode="mirror")
                              for o in self.out_shape]
                self.expectation = SeparableExpectation(self.blocks, prefilters, self.smoothing)
        else:
            self.interpolation = interpolation_matrix(self._positions(A_white @ mesh[:, :self.half]),
                                                      self.out_shape)
            self.interpolation_T = self.interpolation.T
            self._centre_row = self.interpolation[self.half - 1].toarray().ravel()
        # For points e off the grid: output-grid positions straight from e, and the
        # spline's valid range (its 4 x ... x 4 support inside the output grid).
        self._e_to_positions = (A_white / np.asarray(self.spacing)[:, None]) @ self.T_inv
        self._e_to_moved = A_white @ self.T_inv
        self._position_offset = np.asarray(self.out_center, dtype=float)[:, None]
        self._last_valid = np.asarray(self.out_shape, dtype=float)[:, None] - 3
        # the axes whose output grid ends where F = h_out (``_out_center``): beyond, it is read at the edge
        reach = np.abs(A_white) @ np.asarray(self.half_width)
        self._constant_beyond = (reach > np.asarray(self.half_width) + coordinates.kernel_reach)[:, None]
        self._bound = np.asarray(self.half_width)[:, None] * (1 + 1e-12)

    def _positions(self, z: np.ndarray) -> np.ndarray:
        """Fractional output-grid indices of whitened points z, shape (n, count), kept on
        the spline's support (beyond it F = h_out: ``_out_center``)."""
        spacing = np.asarray(self.spacing)[:, None]
        positions = z / spacing + np.asarray(self.out_center)[:, None]
        return np.clip(positions, 1.0, np.asarray(self.out_shape, dtype=float)[:, None] - 3.0)

    def coefficients(self, h: np.ndarray, h_out: float) -> np.ndarray:
        """Spline coefficients of F = E h(. + xi) on the output grid (without the tail's
        quadratic part, which ``tail_expected`` adds)."""
        array = h - h_out
        if self.tail is not None:
            array = array - self.tail_nodes
        if self.smoothing is not None:
            return h_out + self.smoothing.forward(array)
        for axis, axis_map in enumerate(self.maps):
            array = axis_map.forward(array, axis)
        return h_out + array

    def expected_h_at_zero(self, h: np.ndarray, h_out: float) -> float:
        value = h - h_out
        if self.tail is not None:
            value = value - self.tail_nodes
        if self.smoothing is not None:
            value = np.vdot(self.restart, value)
        for weights in reversed(self.at_zero if self.smoothing is None else ()):  # the last axis each time
            value = value @ weights
        if self.tail is not None:
            return float(h_out + value + self.tail_noise)
        return float(h_out + value)

    def tail_expected(self, moved: np.ndarray) -> np.ndarray:
        """E z'Hz at z = moved + xi, for whitened points ``moved`` of shape (d, count)."""
        return np.sum(moved * (self.tail @ moved), axis=0) + self.tail_noise

    def tail_at(self, e: np.ndarray) -> np.ndarray:
        """e'He (of e's projection on R) at points of shape (..., n)."""
        z = e @ self.T_inv.T
        return np.einsum("...i,ij,...j->...", z, self.tail, z)

    def expected_h_on_grid(self, coefficients: np.ndarray) -> np.ndarray:
        """F(Az) at every node z of the box (F is symmetric: mirrored from half of them,
        but for block coordinates, whose maps are cheap)."""
        if self.blocks is not None:
            values = self.blocks.values(coefficients)
            return values if self.tail is None else values + self.tail_moved
        half = self.interpolation @ coefficients.ravel()
        values = np.concatenate([half, half[-2::-1]]).reshape(self.shape)
        return values if self.tail is None else values + self.tail_moved

    def expected_h_from(self, h: np.ndarray, h_out: float) -> np.ndarray:
        """``expected_h_on_grid(coefficients(h, h_out))``, in one pass where the maps allow
        (``grid_maps.SeparableExpectation``: the spline of a constant is that constant)."""
        if self.expectation is None:
            return self.expected_h_on_grid(self.coefficients(h, h_out))
        array = h - h_out if self.tail is None else h - h_out - self.tail_nodes
        values = h_out + self.expectation.values(array)
        return values if self.tail is None else values + self.tail_moved

    def _expected_adjoint(self, mass: np.ndarray) -> np.ndarray:
        """The transpose of ``expected_h_from`` (its part linear in h): where the mass on
        the nodes moves."""
        if self.expectation is not None:
            return self.expectation.adjoint(mass)
        adjoint = self._spread(mass)
        if self.smoothing is not None:
            adjoint = self.smoothing.adjoint(adjoint)
        for axis, axis_map in enumerate(self.maps):
            adjoint = axis_map.adjoint(adjoint, axis)
        return adjoint

    def _spread(self, mass: np.ndarray) -> np.ndarray:
        """The transpose of ``expected_h_on_grid`` (without the spline) for a symmetric
        ``mass`` on the nodes: where it lands on the output grid."""
        if self.blocks is not None:
            return self.blocks.spread(mass)
        landed = self.interpolation_T @ mass.ravel()[:self.half]
        # The mirrored nodes land mirrored; the centre is its own mirror.
        mirrored = (landed - mass.flat[self.half - 1] * self._centre_row)[::-1]
        return (landed + mirrored).reshape(self.out_shape)

    def inside(self, e: np.ndarray) -> np.ndarray:
        z = e @ self.T_inv.T
        bound = np.asarray(self.half_width) * (1 + 1e-12)
        return np.all(np.abs(z) <= bound, axis=-1)

    def expected_h_at(self, coefficients: np.ndarray, e: np.ndarray) -> np.ndarray:
        """F(Ae) at arbitrary points e of shape (..., n); NaN where Ae leaves the output grid."""
        columns = e.reshape(-1, e.shape[-1]).T
        return self._spline_at(coefficients, columns).reshape(e.shape[:-1])

    def inside_and_voi(self, coefficients: np.ndarray, e: np.ndarray, theta: float, J: float) -> tuple:
        """Whether points e of shape (..., n) lie in the box, and VoI there:
        (1 - loss) (e'We + F(Ae)) - (theta + (1 - loss) J).

        The same as ``inside``, ``coordinates.quadratic`` and ``expected_h_at`` (to
        rounding), with z computed once: the voi law calls this at every step.
        """
        columns = e.reshape(-1, e.shape[-1]).T
        z = self.T_inv @ columns
        inside = np.all(np.abs(z) <= self._bound, axis=0)
        quad = np.sum(z * (self.coordinates.weight_white @ z), axis=0)
        keep = 1.0 - self.coordinates.loss
        voi = keep * (quad + self._spline_at(coefficients, columns)) - (theta + keep * J)
        return inside.reshape(e.shape[:-1]), voi.reshape(e.shape[:-1])

    def inside_and_voi_on(self, coefficients: np.ndarray, axes, theta: float, J: float) -> tuple:
        """``inside_and_voi`` at the nodes of another grid of these coordinates, with ``axes``
        (z), shape of its nodes; VoI NaN beyond this box.

        In block coordinates by the blocks' maps at those nodes (4 to 16 weights a node,
        not 4^d: on 37^4 nodes 0.4 s, not 2.9 s).
        """
        if self.blocks is None:
            mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
            return self.inside_and_voi(coefficients, mesh @ self.coordinates.from_z.T, theta, J)
        coordinates = self.coordinates
        inside = functools.reduce(np.logical_and.outer,
                                  [np.abs(z) <= bound for z, bound in zip(axes, self._bound[:, 0])])
        expected = BlockInterpolation(coordinates.A_white, coordinates.blocks, axes, self.spacing, self.out_center,
                                      self.out_shape, coordinates.triangular).values(coefficients)
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=0).reshape(len(axes), -1)
        quad = np.einsum("iq,ij,jq->q", mesh, coordinates.weight_white, mesh).reshape(inside.shape)
        if self.tail is not None:
            expected = expected + self.tail_expected(coordinates.A_white @ mesh).reshape(inside.shape)
        keep = 1.0 - coordinates.loss
        voi = keep * (quad + expected) - (theta + keep * J)
        return inside, np.where(inside, voi, np.nan)

    def _spline_at(self, coefficients: np.ndarray, columns: np.ndarray) -> np.ndarray:
        """F(Ae) at the points e that are the columns of ``columns`` (n, count)."""
        positions = self._e_to_positions @ columns + self._position_offset
        within = (positions >= 1) & (positions <= self._last_valid)
        valid = np.all(within, axis=0) | np.any(~within & self._constant_beyond, axis=0)
        positions = np.clip(positions, 1.0, self._last_valid)
        values = ndimage.map_coordinates(
            coefficients, positions, order=3, prefilter=False, mode="mirror"
        )
        if self.tail is not None:
            values = values + self.tail_expected(self._e_to_moved @ columns)
        return np.where(valid, values, np.nan)

    def stationary_out_mass(self, send: np.ndarray, iterations: int, tol: float = 1e-9,
                            start: np.ndarray | None = None, share: np.ndarray | None = None) -> float:
        """Stationary probability of the out-of-box state under the law ``send`` (on nodes).

        The chain is the transpose of the value operator: mass at a sending node or
        outside the box restarts at xi (with losses: a fraction 1 - loss of it; the rest
        of a sending node's moves to Az + xi, and of the outside stays out); mass at a
        waiting node moves to Az + xi. With ``share`` (``_send_share``: the fraction of
        each node's cell that sends) a node's mass is split by it instead. The iteration
        starts from ``start`` (mass on the nodes, the rest out of the box), or from the
        restart law. The stationary law is kept in ``stationary``, and its attempt rate
        in ``rate``.
        """
        restart = self.restart
        mass = restart.copy() if start is None else start
        out = 1.0 - mass.sum()
        waiting = ~send
        loss = self.coordinates.loss
        for _ in range(iterations):
            if share is not None:
                moving = mass * (1.0 - (1.0 - loss) * share)
                restarting = mass.sum() - moving.sum() + (1.0 - loss) * out
            elif loss:
                moving = np.where(waiting, mass, loss * mass)
                restarting = mass.sum() - moving.sum() + (1.0 - loss) * out
            else:
                moving = np.where(waiting, mass, 0.0)
                restarting = mass.sum() - moving.sum() + out
            new_mass = restarting * restart + self._expected_adjoint(moving)
            new_out = 1.0 - new_mass.sum()
            change = np.abs(new_mass - mass).sum() + abs(new_out - out)
            mass, out = new_mass, new_out
            if change < tol:
                break
        self.stationary = mass
        sending = mass[send].sum() if share is None else (mass * share).sum()
        self.rate = float(sending) + max(out, 0.0)
        return max(out, 0.0)


def _kink_correction(voi: np.ndarray, smoothed: tuple, spacing: tuple | None = None) -> np.ndarray:
    """Node values to add to h so that the trapezoid rule integrates its kink.

    h = const + min(0, VoI) is kinked where VoI crosses 0, and there the trapezoid rule
    of the convolution is only O(spacing^2) accurate, with an error that jumps with
    where the kink falls between nodes. Along one axis, for a kink at fraction t of a
    cell from its left node, the generalized Euler-Maclaurin formula gives

        trapezoid - integral = s^2 B2(t)/2 [f'] - s^3 B3(t)/6 [f''] + O(s^4),

    with f = h times the kernel, [g] = g(left of the kink) - g(right of it), and the
    Bernoulli polynomials B2(t) = t^2 - t + 1/6, B3(t) = t^3 - 3t^2/2 + t/2. Two node
    values on the cell, matching the formula's weight and first moment, cancel it for
    every output point. VoI is smooth, so t and its derivatives come from the cubic
    through the four nearest nodes. In d > 1 the tensor rule's kink error is, to leading
    order, that of the 1-D rule along any one axis (the others then integrate a smooth
    function, but for the boundary's tangencies to their grid lines), so the axes'
    corrections are combined with shares that sum to one at each crossing:

    - ``spacing`` given (the nodes' spacing per axis; the solver's rule): n_a^2, the
      squared component along the crossing's axis of the boundary's unit normal in z
      (over the smoothed axes). The lines of the axis the boundary runs across cross it
      steeply and resolved; those of an axis it runs along cross it shallowly, near
      tangency, where the 1-D expansion fails. Equal shares then halved the error only:
      on the paper's plant at loss 0.3 (a no-send ellipse of 1.3 x 6.5 sd, its tips much
      sharper than a node) J* was 4e-4 off at 0.4 sd, 3e-5 with the normal's shares. On
      a round region equal shares do not even converge: the isotropic plant a = 0.9,
      theta = 1 in 2-D was 1.7e-4, 1.3e-4, 4.2e-5 off the radial reference at 0.2, 0.15,
      0.1 sd, and 1.1e-6, 8.4e-6, 1.9e-6 with the normal's;
    - ``spacing`` None: one over the number of smoothed axes (the rule before, kept as
      the tests' foil).
    """
    crossings = _Crossings(voi, smoothed, spacing)
    t, slope, curvature, sign = crossings.t, crossings.slope, crossings.curvature, crossings.sign
    # [f'] = sign * slope, [f''] = sign * curvature (per node spacing): h follows
    # VoI on the waiting side (VoI < 0) and is flat on the other.
    b2, b3 = t * t - t + 1 / 6, t**3 - 1.5 * t * t + 0.5 * t
    weight = sign * (b3 / 6 * curvature - b2 / 2 * slope)
    right_value = sign * b3 / 3 * slope + t * weight
    return crossings.on_nodes(weight, right_value) + crossings.isolated_delta


def _isolated_correction(voi: np.ndarray, axes: list, spacing: tuple | None) -> tuple:
    """(isolated, delta): the waiting nodes whose every neighbour along the smoothed
    ``axes`` sends, and the node values that make the trapezoid rule integrate the no-send
    region around each of them, flat arrays of ``voi.size``.

    Such a region lies within about a cell of its node (the theta -> 0 and W -> inf limits
    of docs/model.md section 4, where sending always is optimal; or a coarse grid at the
    origin): the trapezoid rule takes the dip min(0, VoI) of h at the node over its whole
    cell, sum_a s_a (a product, the node's weight) times VoI(node), and the Euler-Maclaurin
    expansion of ``_kink_correction`` does not apply (the kink is not resolved). With VoI
    quadratic there, v0 + sum_a c_a (z_a - node_a)^2 / 2 (c_a its second differences along
    the axes), the region is the ellipsoid of semi-axes r_a = sqrt(-2 v0 / c_a) and the
    integral of VoI over it is v0 * 2 / (k + 2) times its volume (k smoothed axes); so

        delta = v0 (2 / (k + 2) * vol(ellipsoid) / prod_a s_a - 1).

    In the always-send limit r_a -> 0, the dip vanishes, and J* -> theta exactly (with the
    trapezoid's dip alone, J* was theta times 1 - 4e-4, 7e-4 and 1e-3 in 1-D, 2-D, 3-D).
    """
    values = voi.ravel()
    isolated = values < 0
    if not axes:
        return np.zeros(values.size, dtype=bool), np.zeros(values.size)
    curvatures = []
    nodes = np.arange(values.size)
    for axis in axes:
        length, stride = voi.shape[axis], math.prod(voi.shape[axis + 1:])
        position = nodes // stride % length
        inner = (position > 0) & (position < length - 1)  # a node on a face has no neighbour beyond it
        ahead = values[np.where(inner, nodes + stride, nodes)]
        behind = values[np.where(inner, nodes - stride, nodes)]
        isolated &= inner & (ahead >= 0) & (behind >= 0)
        step = 1.0 if spacing is None else spacing[axis]
        curvatures.append((ahead + behind - 2 * values) / step**2)
    delta = np.zeros(values.size)
    if not isolated.any():
        return isolated, delta
    k = len(axes)
    v0 = values[isolated]
    # the semi-axes over the cell's widths: r_a / s_a = sqrt(-2 v0 / (c_a s_a^2))
    relative = np.ones(v0.size)
    for axis, curvature in zip(axes, curvatures):
        step = 1.0 if spacing is None else spacing[axis]
        relative *= np.sqrt(-2 * v0 / (curvature[isolated] * step**2))
    ball = math.pi ** (k / 2) / math.gamma(k / 2 + 1)  # the unit ball's volume
    delta[isolated] = v0 * (2 / (k + 2) * ball * relative - 1)
    return isolated, delta


class _Crossings:
    """Where the send boundary crosses the grid's edges along the smoothed axes (see
    ``_kink_correction``), the kink and jump corrections' common geometry.

    Attributes
    ----------
    left, stride : ndarray of int
        Each crossed edge's left node (flat index) and the stride of its axis.
    first, x : ndarray
        The first of the four nodes of the edge's cubic (flat index), and the root of
        the cubic of VoI in node units from it.
    t : ndarray
        The root's fraction of the edge from its left node.
    slope, curvature : ndarray
        VoI's first and second derivatives at the root (per node spacing).
    sign : ndarray
        +1 where the left node waits, -1 where it sends, times the crossing's share
        (its axis's part of the boundary's normal).
    """

    def __init__(self, voi: np.ndarray, smoothed: tuple, spacing: tuple | None):
        values = voi.ravel()
        self.shape, self.size = voi.shape, values.size
        waiting = values < 0
        axes = [axis for axis, smooth in enumerate(smoothed) if smooth]
        # The crossed edges of every smoothed axis, together: left node, stride, position.
        lefts, strides, positions, lengths, crossed_axes = [], [], [], [], []
        for axis in axes:
            length, stride = voi.shape[axis], math.prod(voi.shape[axis + 1:])
            ahead = [slice(None)] * voi.ndim
            ahead[axis] = slice(None, -1)
            crossing = np.zeros(voi.shape, dtype=bool)
            crossing[tuple(ahead)] = np.diff(waiting.reshape(voi.shape), axis=axis)
            left = np.flatnonzero(crossing)
            lefts.append(left)
            strides.append(np.full(left.size, stride))
            positions.append(left // stride % length)
            lengths.append(np.full(left.size, length))
            crossed_axes.append(np.full(left.size, axis))
        left, stride, position, length, crossed_axis = (
            np.concatenate(a) for a in (lefts, strides, positions, lengths, crossed_axes))
        # The cubic through the nodes start .. start + 3 (Newton form, in node units).
        low = position - np.clip(position - 1, 0, length - 4)
        first = left - low * stride
        p0, p1, p2, p3 = (values[first + k * stride] for k in range(4))
        d1, d2, d3 = p1 - p0, (p2 - 2 * p1 + p0) / 2, (p3 - 3 * p2 + 3 * p1 - p0) / 6
        v_left, v_right = values[left], values[left + stride]
        x = low + v_left / (v_left - v_right)
        for _ in range(2):  # Newton's method from the linear root (quadratic convergence)
            slope = d1 + (2 * x - 1) * d2 + (3 * x * x - 6 * x + 2) * d3
            value = p0 + x * d1 + x * (x - 1) * d2 + x * (x - 1) * (x - 2) * d3
            x = np.clip(x - value / np.where(slope == 0, 1.0, slope), low, low + 1)
        slope = d1 + (2 * x - 1) * d2 + (3 * x * x - 6 * x + 2) * d3
        curvature = 2 * d2 + (6 * x - 6) * d3
        # The expansion needs the kink resolved: a root that the cubic places well, in a
        # region at least about a node wide (curvature / slope is 1 / its half-width).
        resolved = np.abs(curvature) <= _KINK_RESOLVED * np.abs(slope)
        # an isolated waiting node's edges are corrected by its region's integral instead
        isolated, isolated_delta = _isolated_correction(voi, axes, spacing)
        resolved &= ~(isolated[left] | isolated[left + stride])
        left, stride, low, first, x, slope, curvature, crossed_axis = (
            a[resolved] for a in (left, stride, low, first, x, slope, curvature, crossed_axis))
        t = x - low
        if spacing is None:
            share = 1.0 / len(axes)
        else:
            share = _normal_share(voi, axes, spacing, left, stride, t, slope, crossed_axis)
        self.left, self.stride, self.first, self.x, self.t = left, stride, first, x, t
        self.slope, self.curvature = slope, curvature
        self.sign = np.where(waiting[left], 1.0, -1.0) * share
        # the isolated waiting nodes: J*'s node values (``_isolated_correction``), and the
        # share of their cell that waits, less the whole cell the trapezoid rule takes
        self.isolated_delta = isolated_delta.reshape(voi.shape)
        self.isolated_share = np.divide(isolated_delta, values, out=np.zeros(values.size),
                                        where=isolated).reshape(voi.shape)

    def on_nodes(self, weight: np.ndarray, right_value: np.ndarray) -> np.ndarray:
        """Node values: ``weight - right_value`` at each crossing's left node and
        ``right_value`` at its right one (edges of different axes may share a node)."""
        delta = np.bincount(self.left, weight - right_value, minlength=self.size)
        delta += np.bincount(self.left + self.stride, right_value, minlength=self.size)
        return delta.reshape(self.shape)


class _JumpCorrection:
    """Node values to add to a function u = s + 1{VoI < 0} jump, with s and ``jump``
    smooth (on the nodes), so that the trapezoid rule integrates its jump at the send
    boundary: the kink correction's expansion (``_kink_correction``) one order lower,

        trapezoid - integral = sum_k (-1)^k s^k B_k(t)/k! [f^(k-1)],   k = 1 .. 4,

    f = u times the kernel, with [u^(j)] = sign jump^(j) at the root. The kernel's
    derivatives in [f^(k-1)] are taken up by the moments of the node values: four, on
    the nodes of the crossing's cubic, matching the expansion's moments 0 to 3 (two,
    as for the kink, leave an O(s^2) error of the jump's size).

    The correction is linear in ``jump``'s values on each crossing's four nodes: a 4 x 4
    matrix a crossing, made once for a law (``_attempt_rate`` applies it every iteration).
    """

    def __init__(self, crossings: _Crossings):
        t, x, count = crossings.t, crossings.x, crossings.t.size
        b1, b2, b3 = t - 0.5, t * t - t + 1 / 6, t**3 - 1.5 * t * t + 0.5 * t
        b4 = t**4 - 2 * t**3 + t * t - 1 / 30
        # the cubic's value and derivatives at the root from its four node values (Newton
        # form in node units: rows value, slope, curvature, third; columns p0 .. p3)
        newton = np.array([[1, 0, 0, 0], [-1, 1, 0, 0], [0.5, -1, 0.5, 0], [-1 / 6, 0.5, -0.5, 1 / 6]])
        basis = np.stack([np.ones_like(x), x, x * (x - 1), x * (x - 1) * (x - 2)], axis=-1)
        slope = np.stack([np.zeros_like(x), np.ones_like(x), 2 * x - 1, 3 * x * x - 6 * x + 2], axis=-1)
        curvature = np.stack([np.zeros_like(x), np.zeros_like(x), 2 * np.ones_like(x), 6 * x - 6], axis=-1)
        third = np.stack([np.zeros_like(x)] * 3 + [6 * np.ones_like(x)], axis=-1)
        # (count, 4 derivatives, 4 nodes), times the crossing's sign
        derivatives = np.stack([basis, slope, curvature, third], axis=1) @ newton * crossings.sign[:, None, None]
        # the expansion's coefficient of the kernel's m-th derivative at the root, m = 0 .. 3,
        # from the jump's value and derivatives there
        zero = np.zeros_like(t)
        moments = np.stack([
            np.stack([-b1, b2 / 2, -b3 / 6, b4 / 24], axis=-1),
            np.stack([b2 / 2, -b3 / 3, b4 / 8, zero], axis=-1),
            np.stack([-b3 / 6, b4 / 8, zero, zero], axis=-1),
            np.stack([b4 / 24, zero, zero, zero], axis=-1),
        ], axis=1) @ derivatives  # (count, 4 moments, 4 nodes)
        # node values delta_j on the cubic's nodes j = 0 .. 3 with sum_j delta_j (j - x)^m / m! = -moment m
        offsets = np.arange(4)[None, :] - x[:, None]
        powers = np.stack([offsets**m / math.factorial(m) for m in range(4)], axis=1)
        self.matrix = -np.linalg.solve(powers, moments) if count else np.zeros((0, 4, 4))
        self.nodes = crossings.first[:, None] + np.arange(4)[None, :] * crossings.stride[:, None]
        self.shape, self.size = crossings.shape, crossings.size

    def __call__(self, jump: np.ndarray) -> np.ndarray:
        values = jump.ravel()[self.nodes]  # (count, 4)
        delta = np.einsum("cij,cj->ci", self.matrix, values)
        return np.bincount(self.nodes.ravel(), delta.ravel(), minlength=self.size).reshape(self.shape)


def _normal_share(voi: np.ndarray, axes: list, spacing: tuple, left: np.ndarray, stride: np.ndarray,
                  t: np.ndarray, slope: np.ndarray, crossed_axis: np.ndarray) -> np.ndarray:
    """n_a^2 at each crossing (see ``_kink_correction``): the squared share of the crossed
    axis a in the gradient of VoI over the smoothed ``axes``, in z units.

    Along a its derivative is the cubic's ``slope``; along another axis it is the
    central difference (one-sided at the grid's faces) at the edge's two nodes,
    interpolated at the crossing's fraction ``t``.
    """
    values = voi.ravel()
    own = slope / np.asarray(spacing)[crossed_axis]
    squares = np.zeros(left.size)
    for axis in axes:
        length, axis_stride = voi.shape[axis], math.prod(voi.shape[axis + 1:])

        def derivative(node):
            position = node // axis_stride % length
            ahead = np.where(position < length - 1, node + axis_stride, node)
            behind = np.where(position > 0, node - axis_stride, node)
            return (values[ahead] - values[behind]) / ((ahead - behind) // axis_stride * spacing[axis])

        across = (1 - t) * derivative(left) + t * derivative(left + stride)
        squares += np.where(crossed_axis == axis, own, across) ** 2
    return own**2 / np.where(squares > 0, squares, 1.0)


def _iterate(op: _Operator, theta: float, tol: float, max_iter: int, start=None, corrected=True):
    """Relative value iteration, with the kink correction of the current law (unless
    ``corrected`` is False).

    The correction delta enters as h + delta in the expectations, so each iteration is
    the Bellman operator of the grid problem with the stage costs corrected by a recent
    law's kink, and its span bounds that problem's J*. It is recomputed after every
    _KINK_EVERY-th iteration (it costs as much as an iteration), and the iteration
    stops only on a span below ``tol`` with the correction of the iteration before.

    On a grid too coarse for its no-send region the correction and h can feed each
    other without settling: the span stalls (not halved over ``_KINK_STALL``
    recomputations), or VoI's range grows (``_KINK_DIVERGING`` times its first). The
    correction is then frozen, at the mean of its last two values for a stall, and at
    0 for a divergence (which starts again from ``start``), and the iteration goes on
    as that of a fixed problem (``converged`` then means that problem's). Measured on
    the batch reactor (4-D, correlated noise) at 9 and 11 nodes an axis (1-5.7 sd): at
    theta 0.05 the law wandered among a few for 300 iterations (span 1e-2), or stayed
    one with the span at 3.5e-3 for 1000; at theta 0.1 VoI's range grew tenfold every
    three iterations.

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
    fresh = not corrected  # whether delta is the correction of the last iteration's law
    record, stalled, first_range = math.inf, 0, None  # the span and VoI's range at recomputations
    for iteration in range(1, max_iter + 1):
        checkpoint()
        send_value = theta + keep * op.expected_h_at_zero(h + delta, h_out)
        wait_value = op.quad + op.expected_h_from(h + delta, h_out)
        if loss:
            send_nodes = send_value + loss * wait_value
            out_value = send_value + loss * (h_out + op.tail_noise)
        else:
            send_nodes = out_value = send_value
        Th = np.minimum(send_nodes, wait_value)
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
                correction = _kink_correction(voi, smoothed, op.spacing)
                if np.ptp(voi) > _KINK_DIVERGING * first_range:  # from where it started, uncorrected
                    (h, h_out), delta, corrected = started, np.zeros(op.shape), False
                elif stalled >= _KINK_STALL:
                    delta, corrected = (delta + correction) / 2, False
                else:
                    delta = correction
    return h, h_out, delta, J, J_low, J_high, iteration, converged


def _attempt_rate(op: _Operator, send: np.ndarray, voi: np.ndarray, tol: float, max_iter: int) -> tuple:
    """The stationary attempt rate of the law ``send`` (on the nodes; VoI ``voi``), with
    the same corrected quadrature as J* (docs/model.md section 11).

    The rate is the average cost of the fixed law with stage cost 1 on an attempt. Its
    relative value u solves

        r + u(z) = 1 + (1 - loss) E u(xi) + loss E u(Az + xi)    where the law sends,
        r + u(z) = E u(Az + xi)                                  where it waits,

    and is constant beyond the box (where the law always sends). u jumps at the send
    boundary, by 1 + (1 - loss) (E u(xi) - E u(Az + xi)), so the trapezoid rule of the
    convolution is first-order there; ``_JumpCorrection`` makes it as exact as the
    kink's for J*. Relative value iteration on v = u + correction (linear in v), stopped
    when the span bracketing r is below ``tol`` relative to r (at 1e-6 r was 4e-9 to
    1e-7 off its converged value on the paper's plant, the coupled plant at loss 0.2
    and three_state: noise beside the quadrature's 1e-5, at 0.65-0.8 of the iterations
    of 1e-8).

    Returns (rate, iterations, converged).
    """
    crossings = _Crossings(voi, op.coordinates.smoothed, op.spacing)
    correction = _JumpCorrection(crossings)
    loss = op.coordinates.loss
    keep = 1.0 - loss
    v, v_out = np.zeros(op.shape), 0.0
    # the convolution takes h - (h_out + the tail) beyond the nodes: u has no tail
    tail_nodes, tail_moved, tail_noise = (0.0, 0.0, 0.0) if op.tail is None else (
        op.tail_nodes, op.tail_moved, op.tail_noise)
    rate, converged, iteration = math.nan, False, 0
    for iteration in range(1, max_iter + 1):
        checkpoint()
        restart = op.expected_h_at_zero(v + tail_nodes, v_out) - tail_noise
        moved = op.expected_h_from(v + tail_nodes, v_out) - tail_moved
        sending = 1.0 + keep * restart + loss * moved
        out = 1.0 + keep * restart + loss * v_out
        # the waiting side's value less the sending side's (the kink correction's sign)
        Tv = np.where(send, sending, moved) + correction(moved - sending) + (
            crossings.isolated_share * (moved - sending))
        difference = Tv - v
        low = min(float(difference.min()), out - v_out)
        high = max(float(difference.max()), out - v_out)
        rate = float(Tv[op.center])
        v, v_out = Tv - rate, out - rate
        if high - low < tol * max(abs(rate), 1e-300):
            converged = True
            break
    return rate, iteration, converged


def _initial_half_width(coordinates: _Coordinates, theta: float) -> np.ndarray:
    """A first box in whitened units: where d steps of waiting cost less than theta."""
    weight, A = coordinates.weight, coordinates.A
    d = coordinates.reachable_dim
    horizon_weight = np.zeros((d, d))
    power = np.eye(d)
    for _ in range(d):
        horizon_weight += power.T @ weight @ power
        power = A @ power
    white = coordinates.T.T @ horizon_weight @ coordinates.T
    # Regularized: along a direction no stage ever weighs, the box is capped instead.
    inverse = np.linalg.inv(white + 1e-3 * np.trace(white) / d * np.eye(d))
    half_width = np.sqrt(theta * np.clip(np.diag(inverse), 0, None)) + 4.0
    return np.clip(half_width, 5.0, 40.0)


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


def _odd_points(half_width: float, spacing: float) -> int:
    points = int(math.ceil(2 * half_width / spacing)) + 1
    return points if points % 2 else points + 1


def _check_points(points_per_dim, n: int) -> tuple:
    points = (points_per_dim,) * n if np.isscalar(points_per_dim) else tuple(points_per_dim)
    if len(points) != n or any(int(k) != k or k < 5 or k % 2 == 0 for k in points):
        raise ArgumentError(
            f"points_per_dim: must be an odd integer >= 5 (so that e = 0 is a node), "
            f"or one per axis, got {points_per_dim!r}"
        )
    return tuple(int(k) for k in points)


def _check_half_width(half_width, n: int) -> np.ndarray:
    widths = np.asarray(half_width, dtype=float)
    if widths.ndim == 0:
        widths = np.full(n, float(widths))
    if widths.shape != (n,) or not np.all(np.isfinite(widths)) or np.any(widths <= 0):
        raise ArgumentError(
            f"half_width: must be positive and finite, one value or {n}, got {half_width!r}"
        )
    return widths


class _Truncation:
    """Solve on one box, then measure the stationary mass that leaves it.

    ``start``, (h, h_out, stationary mass) on its nodes, starts the iterations
    (``_warm_start``). A pilot solve, which only has to find where the stationary law
    lives, goes without the kink correction (``corrected=False``).
    """

    def __init__(self, coordinates, theta, widths, shape, tol, max_iter, max_memory, start=None,
                 corrected=True):
        self.theta = theta
        self.op = _Operator(coordinates, widths, shape, max_memory)
        h_start, mass_start = (None, None) if start is None else (start[:2], start[2])
        (self.h, self.h_out, delta, self.J, self.J_low, self.J_high, self.iterations,
         self.converged) = _iterate(self.op, theta, tol, max_iter, h_start, corrected)
        self.coefficients = self.op.coefficients(self.h + delta, self.h_out)
        self.wait_value = self.op.quad + self.op.expected_h_on_grid(self.coefficients)
        keep = 1.0 - coordinates.loss
        self.voi = keep * self.wait_value - theta - keep * self.J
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
    problem: Problem | Model,
    theta: float | None = None,
    *,
    delay: str | None = None,
    loss: float | None = None,
    points_per_dim=None,
    half_width=None,
    tol: float = 1e-9,
    max_iter: int = 10_000,
    max_memory: int = MAX_MEMORY_BYTES,
) -> Solution:
    """Solve the average-cost scheduling problem by relative value iteration.

    Parameters
    ----------
    problem : Problem, or Model
        The problem (model, theta, delay, loss). The older form ``solve(model, theta,
        delay=..., loss=...)`` builds it (delay "one-step" and loss 0 by default).
    theta, delay, loss
        Only with a Model: see ``Problem``.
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

    Returns
    -------
    Solution

    Raises
    ------
    ValueError
        For a bad theta, delay, loss, points_per_dim, half_width, tol or max_iter;
        ``CriticalLossError`` for loss * rho(A)^2 >= 1; ``SingularNoiseError`` for a
        singular Xi; ``GridTooLargeError`` for a grid over ``max_memory``;
        ``DimensionError`` when e moves in more than MAX_REACHABLE_DIM dimensions.
    """
    started = time.perf_counter()
    problem = problem_of(problem, theta, delay, loss)
    model, theta, delay = problem.model, problem.theta, problem.delay
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
        raise ArgumentError(f"tol: must be finite and > 0, got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ArgumentError(f"max_iter: must be a positive integer, got {max_iter!r}")
    coordinates = _Coordinates(model, delay, problem.loss)
    d = coordinates.reachable_dim
    refusal = dimension_refusal(d, model.n)
    if refusal:
        raise DimensionError(refusal)
    points = None if points_per_dim is None else _check_points(points_per_dim, d)
    spacing = _auto_spacing(coordinates)

    def shape_of(widths, spacing_used):
        return points or tuple(_odd_points(w, s) for w, s in zip(widths, spacing_used))

    coarsest = 2 * spacing  # _affordable_spacing coarsens no further

    def fits(widths) -> bool:
        return _grid_bytes(coordinates, widths, points or coarsest) <= max_memory

    rounds = 0
    pilot = None
    capped = False  # whether the memory limit stopped a box from growing
    if half_width is None and not fits(_initial_half_width(coordinates, theta)):
        # the sweep file's check (``least_grid``): the same figure and advice
        raise GridTooLargeError(_least_grid(coordinates, theta, points, None, max_memory).refusal(max_memory))
    if half_width is not None:
        # The smallest whitened box that holds (the projection on R of) the box in e.
        widths = np.abs(coordinates.to_z) @ _check_half_width(half_width, model.n)
    else:
        # Pilot: coarse, to find where the stationary law lives.
        widths = _initial_half_width(coordinates, theta)
        for rounds in range(1, _MAX_PILOT_ROUNDS + 1):
            coarse = np.maximum(spacing, _PILOT_SPACING)
            coarse = _affordable_spacing(coordinates, widths, coarse, coarse, max_memory)
            shape = shape_of(widths, coarse)
            start = _warm_start(pilot, coordinates, widths, shape, theta)
            pilot = _Truncation(coordinates, theta, widths, shape, max(tol, 1e-7), max_iter, max_memory,
                                start, corrected=False)
            if pilot.box_is_enough():
                break
            wider = _grown(pilot.op, widths, _PILOT_GROWTH)
            grown = _within(widths, wider, fits)
            capped = not np.array_equal(grown, wider)
            if np.array_equal(grown, widths):
                break
            widths = grown
        extent = _stationary_extent(pilot.op, pilot.edge_tolerance * 1e-3)
        widths = np.minimum(widths, extent + _BOX_MARGIN)

    pilot_rounds = rounds
    automatic = wanted = spacing
    finest = automatic / MAX_REFINEMENT.get(d, MAX_REFINEMENT[max(MAX_REFINEMENT)])
    if points is None and half_width is None:
        spacing = _affordable_spacing(coordinates, widths, spacing, automatic, max_memory)
    truncation = None
    while True:
        rounds += 1
        shape = shape_of(widths, spacing)
        start = _warm_start(truncation or pilot, coordinates, widths, shape, theta)
        truncation = pilot = None  # the last grid's memory is free for the next
        truncation = _Truncation(coordinates, theta, widths, shape, tol, max_iter, max_memory, start)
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
    return _assemble(truncation, problem, tol, max_iter, rounds, time.perf_counter() - started, resolved,
                     wanted)


def _auto_spacing(coordinates: _Coordinates) -> np.ndarray:
    """The automatic spacing per axis of z (see AUTO_SPACING and SINGULAR_SPACING)."""
    d, r = coordinates.reachable_dim, coordinates.xi_rank
    if r == d:
        return np.full(d, AUTO_SPACING.get(d, AUTO_SPACING[max(AUTO_SPACING)]))
    noise, unsmoothed = SINGULAR_SPACING.get(d, SINGULAR_SPACING[max(SINGULAR_SPACING)])
    return np.where(np.asarray(coordinates.smoothed), noise, unsmoothed)


def _resolving_spacing(coordinates: _Coordinates, boundary: np.ndarray, automatic: np.ndarray) -> np.ndarray:
    """The spacing that resolves the no-send region (RESOLVE), along the
    noise axes only (the unsmoothed axes keep theirs), never coarser than ``automatic``."""
    if not len(boundary):
        return automatic
    d = coordinates.reachable_dim
    inradius = float(np.min(np.linalg.norm(boundary, axis=1)))
    resolving = inradius / RESOLVE.get(d, RESOLVE[max(RESOLVE)])
    smoothed = np.asarray(coordinates.smoothed)
    return np.where(smoothed, np.minimum(resolving, automatic), automatic)


def _affordable_spacing(coordinates: _Coordinates, widths: np.ndarray, spacing: np.ndarray,
                        automatic: np.ndarray, max_memory: int) -> np.ndarray:
    """``spacing``, coarsened by a common factor until the grid fits MAX_POINTS and
    ``max_memory``. For the memory never beyond twice the automatic spacing (a grid that
    does not fit then is refused by the operator); for MAX_POINTS alone further (the grid
    is then coarser than its rules ask, and not ``resolved``): at twice the automatic
    spacing a wide box overshot MAX_POINTS."""
    spacing = np.asarray(spacing, dtype=float)
    for _ in range(400):
        if _fits(coordinates, widths, spacing, max_memory):
            break
        if np.all(spacing >= 2 * automatic):
            if _grid_bytes(coordinates, widths, spacing) > max_memory:
                break
            spacing = spacing * 1.05
            continue
        spacing = np.minimum(spacing * 1.05, np.maximum(spacing, 2 * automatic))
    return spacing


def _fits(coordinates: _Coordinates, widths: np.ndarray, spacing: np.ndarray, max_memory: int) -> bool:
    """Whether the grid of nodes at most ``spacing`` apart on the box ``widths`` has at
    most MAX_POINTS nodes and fits ``max_memory``."""
    d = coordinates.reachable_dim
    shape = tuple(_odd_points(w, s) for w, s in zip(widths, spacing))
    return (math.prod(shape) <= MAX_POINTS.get(d, MAX_POINTS[max(MAX_POINTS)])
            and _grid_bytes(coordinates, widths, spacing) <= max_memory)


def _grid_bytes(coordinates: _Coordinates, widths, spacing_or_points) -> float:
    """``memory_estimate`` of the grid on the box ``widths`` (z units) with nodes at most
    ``spacing_or_points`` apart (a float array), or that many nodes per axis (a tuple of
    int); inf for a grid too large to count."""
    widths = np.asarray(widths, dtype=float)
    if isinstance(spacing_or_points, tuple):
        shape = spacing_or_points
    else:
        with np.errstate(over="ignore", invalid="ignore"):
            counts = 2 * widths / np.asarray(spacing_or_points, dtype=float)
        if not np.all(np.isfinite(counts)) or np.any(counts > 2**40):
            return math.inf
        shape = tuple(_odd_points(w, s) for w, s in zip(widths, spacing_or_points))
    used = tuple(2 * w / (k - 1) for w, k in zip(widths, shape))
    out_shape = tuple(2 * c + 1 for c in _out_center(coordinates.A_white, widths, used, coordinates.kernel_reach))
    return memory_estimate(shape, out_shape, used, blocks=coordinates.blocks, correlated=coordinates.correlated,
                           triangular=coordinates.triangular)


def _within(widths: np.ndarray, grown: np.ndarray, fits) -> np.ndarray:
    """``grown``, or the widest box between ``widths`` (which fits) and it that ``fits``."""
    if fits(grown):
        return grown
    low, high = 0.0, 1.0
    for _ in range(20):
        middle = (low + high) / 2
        low, high = (middle, high) if fits(widths + middle * (grown - widths)) else (low, middle)
    return widths + low * (grown - widths)


@dataclass(frozen=True)
class LeastGrid:
    """The smallest grid ``solve`` allocates for one cell (see ``least_grid``).

    Attributes
    ----------
    shape : tuple of int
        Nodes per axis of z (inf for a grid too large to count).
    box : tuple of float
        Half-widths of the box per axis of z, in standard deviations of xi.
    bytes : float
        ``memory_estimate`` of that grid; inf when too large to count.
    reachable_dim : int
        d, the dimension of the subspace the problem is solved on.
    exact : bool
        True when ``half_width`` fixes the grid (it is then the only one solved).
    fitting_theta : float
        The largest theta whose least grid fits ``max_memory`` (the first box shrinks
        with theta), to 2%; NaN when ``points_per_dim`` or ``half_width`` fix the grid
        whatever theta, or when even the smallest first box does not fit.
    fitting_half_width : float
        The largest ``half_width`` (one value, units of e) whose grid at the automatic
        spacing fits ``max_memory``, to 2%; NaN with ``points_per_dim``.
    """

    shape: tuple
    box: tuple
    bytes: float
    reachable_dim: int
    exact: bool
    fitting_theta: float = math.nan
    fitting_half_width: float = math.nan
    points_fixed: bool = False

    def describe(self) -> str:
        """e.g. "a grid of 81 x 81 x 81 = 531,441 points (a box of +-40 sd of xi), about 1.2 GB"."""
        box = f"a box of {_format_box(self.box)} sd of xi"
        if not math.isfinite(self.bytes):
            return f"a grid of more points than can be counted ({box})"
        nodes = " x ".join(f"{k:.0f}" for k in self.shape)
        return f"a grid of {nodes} = {math.prod(self.shape):,.0f} points ({box}), about {_format_bytes(self.bytes)}"

    def advice(self) -> str:
        """What fits instead, e.g. "theta <= 0.42 (the first box grows with theta), or
        half_width <= 3.1 (units of e)"; "fewer points_per_dim" when they fix the grid."""
        if self.points_fixed:
            return "fewer points_per_dim"
        choices = []
        if math.isfinite(self.fitting_theta):
            choices.append(f"theta <= {self.fitting_theta:.3g} (the first box grows with theta)")
        if math.isfinite(self.fitting_half_width):
            choices.append(f"half_width <= {self.fitting_half_width:.3g} (units of e)")
        return ", or ".join(choices) or ("a smaller half_width" if self.exact else "a smaller theta, or a half_width")

    def refusal(self, max_memory: int = MAX_MEMORY_BYTES) -> str:
        """The sentence of a refusal for memory, the same in the library and the sweep file's check."""
        asked = "asks for" if self.exact else "needs at least"
        limit = f"{max_memory / 2**30:.3g} GiB" if max_memory >= 2**30 else _format_bytes(max_memory)
        return f"value iteration {asked} {self.describe()}, over its limit of {limit}; try {self.advice()}"


def least_grid(model: Model, theta: float, *, delay: str = "one-step", points_per_dim=None,
               half_width=None, max_memory: int = MAX_MEMORY_BYTES) -> LeastGrid:
    """The smallest grid ``solve(model, theta, ...)`` allocates, and its memory.

    With ``half_width`` the grid is fixed, and this is it. Without, the solver starts
    on the box of ``_initial_half_width`` and grows it only while its grid fits
    ``max_memory`` at the coarsest spacing (twice the automatic one), so this figure,
    the first box at that spacing, is what must fit: when it does, ``solve`` never
    raises ``GridTooLargeError``. When it does not, the sweep file is refused, and
    ``solve`` refuses alike, with the same sentence (``LeastGrid.refusal``), though its
    pilot might have fitted (it is coarser, and its final box may be smaller): within
    5% of the figure on the paper's plant. The first box grows with
    theta, so the largest theta of a sweep bounds the others.

    ``fitting_theta`` and ``fitting_half_width`` say what fits ``max_memory`` instead
    (``LeastGrid.advice``).

    Raises
    ------
    SingularNoiseError
        For Xi = 0, as ``solve``.
    """
    coordinates = _Coordinates(model, _check_delay(delay))
    return _least_grid(coordinates, float(theta), points_per_dim, half_width, max_memory)


def _largest_fitting(fits, high: float) -> float:
    """The largest x in (0, high] with fits(x), fits monotone (true below some x), to 2%
    on a log scale; NaN when none down to 1e-12 high."""
    if fits(high):
        return high
    low = high * 1e-12
    if not fits(low):
        return math.nan
    while high / low > 1.02:
        middle = math.sqrt(low * high)
        low, high = (middle, high) if fits(middle) else (low, middle)
    return low


def _least_grid(coordinates: _Coordinates, theta: float, points_per_dim, half_width, max_memory: int) -> LeastGrid:
    """``least_grid`` in these coordinates."""
    model_n = coordinates.to_z.shape[1]
    d = coordinates.reachable_dim
    automatic = _auto_spacing(coordinates)
    if half_width is not None:
        with np.errstate(over="ignore", invalid="ignore"):
            widths = np.abs(coordinates.to_z) @ _check_half_width(half_width, model_n)
        spacing = automatic
    else:
        widths = _initial_half_width(coordinates, theta)
        spacing = 2 * automatic
    points = None if points_per_dim is None else _check_points(points_per_dim, d)
    bytes_needed = _grid_bytes(coordinates, widths, points or spacing)
    if points is not None:
        shape = points
    elif math.isfinite(bytes_needed):
        shape = tuple(_odd_points(w, s) for w, s in zip(widths, spacing))
    else:
        shape = (math.inf,) * d
    fitting_theta = fitting_half_width = math.nan
    if bytes_needed > max_memory and points is None:
        if half_width is None:
            fitting_theta = _largest_fitting(
                lambda t: _grid_bytes(coordinates, _initial_half_width(coordinates, t), spacing) <= max_memory, theta)
        # a box of one half-width in e, at the automatic spacing (``solve`` with ``half_width``)
        to_z = np.abs(coordinates.to_z).sum(axis=1)
        fitting_half_width = _largest_fitting(
            lambda w: _grid_bytes(coordinates, to_z * w, automatic) <= max_memory,
            float(np.max(np.minimum(widths, 40.0) / to_z)))  # at most the largest first box
    return LeastGrid(shape=tuple(float(k) for k in shape), box=tuple(float(w) for w in widths),
                     bytes=float(bytes_needed), reachable_dim=d, exact=half_width is not None,
                     fitting_theta=float(fitting_theta), fitting_half_width=float(fitting_half_width),
                     points_fixed=points is not None)


def _grown(op: _Operator, widths: np.ndarray, factor: float) -> np.ndarray:
    """Grow by ``factor`` the axes whose outer band holds stationary mass."""
    bands = []
    for axis, (w, z) in enumerate(zip(op.half_width, op.axes)):
        marginal = op.stationary.sum(axis=tuple(a for a in range(op.stationary.ndim) if a != axis))
        bands.append(marginal[np.abs(z) >= w - 1.5].sum())
    bands = np.asarray(bands)
    grow = bands >= 0.1 * bands.max() if bands.max() > 0 else np.ones(len(widths), dtype=bool)
    return np.where(grow, widths * factor, widths)


def _boundary_points(op: _Operator, coefficients: np.ndarray, voi: np.ndarray, theta: float, J: float):
    """Points z of the send boundary VoI = 0, shape (count, d); count = 0 when none.

    The boundary crosses every grid edge whose two nodes disagree on sending. On each
    such edge the root of the (spline) VoI is found by false position, so the points
    are on the interpolated boundary, not at the nodes next to it.
    """
    return _crossings(op.axes, voi, _voi_function(op, coefficients, theta, J))


def _voi_function(op: _Operator, coefficients: np.ndarray, theta: float, J: float):
    """VoI at points z of shape (count, d), from the spline of E h."""
    weight = op.coordinates.weight_white
    keep = 1.0 - op.coordinates.loss

    def voi_at(z):
        moved = op.coordinates.A_white @ z.T
        expected = ndimage.map_coordinates(coefficients, op._positions(moved), order=3, prefilter=False,
                                           mode="mirror")
        if op.tail is not None:
            expected = expected + op.tail_expected(moved)
        return keep * (np.einsum("qi,ij,qj->q", z, weight, z) + expected) - theta - keep * J

    return voi_at


def _crossings(axes: tuple, voi: np.ndarray, voi_at) -> np.ndarray:
    """Roots of ``voi_at`` on the edges of the lattice with ``axes`` whose two nodes
    (values ``voi``, NaN for none) disagree on its sign, shape (count, d)."""
    low_voi, high_voi, lows, highs = [], [], [], []
    axes_mesh = np.meshgrid(*axes, indexing="ij")
    for axis in range(voi.ndim):
        first = [slice(None)] * voi.ndim
        second = [slice(None)] * voi.ndim
        first[axis], second[axis] = slice(None, -1), slice(1, None)
        a, b = voi[tuple(first)], voi[tuple(second)]
        crossing = ((a >= 0) != (b >= 0)) & np.isfinite(a) & np.isfinite(b)
        if not crossing.any():
            continue
        lows.append(np.stack([m[tuple(first)][crossing] for m in axes_mesh], axis=-1))
        highs.append(np.stack([m[tuple(second)][crossing] for m in axes_mesh], axis=-1))
        low_voi.append(a[crossing])
        high_voi.append(b[crossing])
    if not lows:
        return np.empty((0, voi.ndim))
    z_low, z_high = np.concatenate(lows), np.concatenate(highs)
    v_low, v_high = np.concatenate(low_voi), np.concatenate(high_voi)
    scale = max(np.abs(v_low).max(), np.abs(v_high).max())
    kept = np.zeros(len(v_low))  # +1 (-1): the last step kept the high (low) end
    for _ in range(30):  # Illinois false position: superlinear on a smooth VoI
        t = v_low / (v_low - v_high)
        z = z_low + t[:, None] * (z_high - z_low)
        v = voi_at(z)
        same = (v >= 0) == (v_low >= 0)  # z replaces the low end
        # The end kept twice in a row has its value halved, so that it moves too.
        v_high = np.where(same & (kept > 0), v_high / 2, v_high)
        v_low = np.where(~same & (kept < 0), v_low / 2, v_low)
        z_low, v_low = np.where(same[:, None], z, z_low), np.where(same, v, v_low)
        z_high, v_high = np.where(same[:, None], z_high, z), np.where(same, v_high, v)
        kept = np.where(same, 1.0, -1.0)
        if np.all(np.abs(v) <= 1e-13 * scale):
            break
    t = v_low / (v_low - v_high)
    return z_low + t[:, None] * (z_high - z_low)


def _boundary_eta(op: _Operator, coefficients: np.ndarray, theta: float, J: float, boundary: np.ndarray):
    """(min, max) of e'We on the send boundary; NaN when it does not cross the box.

    From the boundary's crossings of the grid's edges; then each extreme is sought
    again on a lattice 8 times finer than the grid, one spacing either side of it:
    grid edges sample the boundary only every spacing, so the extremes of e'We along
    it would be missed by up to about 1e-3 of eta (J* needs no finer grid there).
    """
    if not len(boundary):
        return math.nan, math.nan
    weight = op.coordinates.weight_white
    voi_at = _voi_function(op, coefficients, theta, J)

    def eta(z):
        return np.einsum("qi,ij,qj->q", z, weight, z)

    values = eta(boundary)
    extremes = []
    for pick, extreme in ((np.argmin, np.min), (np.argmax, np.max)):
        best = boundary[pick(values)]
        step = np.asarray(op.spacing) / 8
        axes = tuple(centre + step_i * np.arange(-8, 9) for centre, step_i in zip(best, step))
        mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        inside = np.all(np.abs(mesh) <= np.asarray(op.half_width), axis=-1)
        local_voi = voi_at(mesh.reshape(-1, len(axes))).reshape(mesh.shape[:-1])
        points = _crossings(axes, np.where(inside, local_voi, np.nan), voi_at)
        candidates = np.vstack([best[None, :], points])
        extremes.append(float(extreme(eta(candidates))))
    return extremes[0], extremes[1]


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
    rate, _, _ = _attempt_rate(op, truncation.send, truncation.voi, _RATE_RTOL, max_iter)
    solution = Solution(
        J=truncation.J, J_low=truncation.J_low, J_high=truncation.J_high,
        iterations=truncation.iterations, converged=truncation.converged,
        theta=theta, delay=delay, tol=tol, max_iter=max_iter, grid=grid,
        h=np.empty(0), Eh=np.empty(0), voi=np.empty(0),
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
    for name, values in zip(("h", "Eh", "voi"), solution.on_grid(grid)):
        object.__setattr__(solution, name, values)
    return solution
