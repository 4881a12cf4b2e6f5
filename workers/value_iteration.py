"""Relative value iteration for the average-cost scheduling problem (MODEL.md sections 3-4).

The Bellman operator is

    (T h)(e) = min{ theta + E h(xi),  e'We + E h(Ae + xi) },    xi ~ N(0, Xi),

with W = M (one-step delay) or Sigma (delay "none"). It is applied matrix-free:

1. The grid lives in whitened coordinates z = Xi^-1/2 e, where the noise is N(0, I)
   and the Gaussian convolution F = h * N(0, I) is separable. Along each axis it is
   computed by the trapezoid rule, whose error is spectrally small on the smooth
   parts of h and O(spacing^2) only at its kink (the send boundary).
2. F is smooth, so E h(Ae + xi) = F(Ae) is read off a cubic spline of F on an output
   grid that covers A applied to the box.
3. Outside the box the law sends: its value is the value of sending, kept as one
   extra state, so the truncated problem is itself an average-cost problem and the
   span bracket min(Th - h) <= J* <= max(Th - h) applies to it.

The box and the spacing are chosen automatically when not given: the spacing follows
the spread of xi, the box grows until the stationary probability of leaving it
(``edge_mass``) is negligible against J*/theta.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
from scipy import ndimage

from workers.errors import ArgumentError, WorkersError
from workers.model import Model, _check_delay

__all__ = ["Solution", "solve", "GridTooLargeError", "SingularNoiseError", "MAX_MEMORY_BYTES"]

MAX_MEMORY_BYTES = 2**30
"""Refuse grids whose operator would need more memory than this (bytes)."""

AUTO_SPACING = {1: 0.1, 2: 0.25, 3: 0.5}
"""Grid spacing, in standard deviations of xi per whitened axis, by state dimension."""

_KERNEL_REACH = 9.0  # standard deviations; the normal tail beyond is below 1e-18
_SPLINE_MARGIN = 6  # output nodes beyond A(box); the spline's boundary effect decays as 0.27^k
_EDGE_TOLERANCE = 1e-6  # edge_mass * theta / J* must stay below this
_BOX_GROWTH = 1.5
_MAX_BOX_ROUNDS = 6
_PILOT_SPACING = 1.0
_BOX_MARGIN = 3.0  # standard deviations of xi beyond where the stationary law lives
_XI_RANK_RTOL = 1e-9


class GridTooLargeError(WorkersError):
    """The requested or automatically chosen grid does not fit in memory."""


class SingularNoiseError(WorkersError):
    """Xi is singular; the matrix-free expectation needs noise in every direction."""


@dataclass(frozen=True)
class Solution:
    """The solved average-cost problem for one system and one theta.

    Attributes
    ----------
    J, J_low, J_high : float
        J* and its bracket J_low <= J* <= J_high (span stopping rule).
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
        min e'We over the send region and max e'We over the no-send region of the solved
        grid; eta_low >= eta_high (up to the grid) exactly when the law is a threshold.
    edge_mass : float
        Stationary probability, under the computed law, of leaving the solved box.
    points_per_dim : tuple of int
        Nodes per whitened axis (and per axis of ``grid``).
    half_width : tuple of float
        Half-widths of ``grid`` per axis of e.
    box : tuple of float
        Half-widths of the solved box per whitened axis, in standard deviations of xi.
    spacing : tuple of float
        Node spacing per whitened axis, in standard deviations of xi.
    box_rounds : int
        How many boxes the automatic choice solved.
    solve_time : float
        Seconds of wall time.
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
    method: str = (
        "relative value iteration on a whitened grid; separable Gaussian convolution of h "
        "by the trapezoid rule, cubic-spline interpolation of E h at Ae; "
        "the law sends outside the box"
    )
    _operator: "_Operator" = field(repr=False, default=None)
    _coefficients: np.ndarray = field(repr=False, default=None)

    def expected_h(self, e: np.ndarray) -> np.ndarray:
        """E h(Ae + xi) at points ``e`` of shape (..., n); NaN beyond the output grid."""
        return self._operator.expected_h_at(self._coefficients, np.asarray(e, dtype=float))

    def value_of_information(self, e: np.ndarray) -> np.ndarray:
        """VoI(e) = e'We + E h(Ae + xi) - theta - J* at points of shape (..., n)."""
        e = np.asarray(e, dtype=float)
        quad = np.einsum("...i,ij,...j->...", e, self._operator.weight, e)
        return quad + self.expected_h(e) - self.theta - self.J

    def on_grid(self, grid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """h, E h(Ae + xi) and VoI on the axis-aligned grid with axes ``grid`` (n 1-D arrays).

        Points outside the solved box get h = theta (the law sends there) and NaN for
        E h and VoI.

        Returns
        -------
        h, Eh, voi : ndarray, shape (len(grid[0]), ..., len(grid[n-1]))
        """
        mesh = np.stack(np.meshgrid(*grid, indexing="ij"), axis=-1)
        inside = self._operator.inside(mesh)
        Eh = np.where(inside, self.expected_h(mesh), np.nan)
        quad = np.einsum("...i,ij,...j->...", mesh, self._operator.weight, mesh)
        h = np.where(inside, np.minimum(self.theta, quad + Eh - self.J), self.theta)
        return h, Eh, quad + Eh - self.theta - self.J

    def policy(self, e: np.ndarray) -> np.ndarray:
        """Whether to send at ``e`` (shape (..., n)): VoI(e) >= 0, and always outside the box.

        Returns
        -------
        ndarray of bool, shape (...)
        """
        e = np.asarray(e, dtype=float)
        inside = self._operator.inside(e)
        with np.errstate(invalid="ignore"):
            return ~inside | (self.value_of_information(e) >= 0)


def _convolution_weights(outputs: np.ndarray, nodes: np.ndarray, spacing: float) -> np.ndarray:
    """Weights w[j, i] with (f * N(0, 1))(outputs[j]) ~= sum_i w[j, i] f(nodes[i]).

    The trapezoid rule on the uniform nodes: for the smooth parts of f its error falls
    faster than any power of ``spacing``; only the kink of h costs O(spacing^2), and
    only near the send boundary. f is taken as 0 beyond the nodes.
    """
    a = nodes[None, :] - outputs[:, None]
    weights = spacing * np.exp(-0.5 * a * a) / math.sqrt(2 * math.pi)
    weights[np.abs(a) > _KERNEL_REACH] = 0.0
    return weights


def _cubic_bspline(t: np.ndarray) -> np.ndarray:
    t = np.abs(t)
    return np.where(t < 1, 2 / 3 - t**2 + t**3 / 2, np.where(t < 2, (2 - t) ** 3 / 6, 0.0))


def _interpolation_matrix(positions: np.ndarray, out_shape: tuple) -> scipy.sparse.csr_matrix:
    """Sparse B with (B c)[q] = the cubic B-spline with coefficients c at positions[:, q].

    ``positions`` are fractional indices into an array of ``out_shape``, at least two
    nodes inside it, so no boundary rule is needed.
    """
    n, count = positions.shape
    base = np.floor(positions).astype(np.int64) - 1
    columns = np.zeros((count, 1), dtype=np.int64)
    values = np.ones((count, 1))
    for axis in range(n):
        offsets = np.arange(4)
        index = base[axis][:, None] + offsets[None, :]
        weight = _cubic_bspline(positions[axis][:, None] - index)
        columns = (columns[:, :, None] * out_shape[axis] + index[:, None, :]).reshape(count, -1)
        values = (values[:, :, None] * weight[:, None, :]).reshape(count, -1)
    rows = np.repeat(np.arange(count), columns.shape[1])
    return scipy.sparse.csr_matrix(
        (values.ravel(), (rows, columns.ravel())), shape=(count, math.prod(out_shape))
    )


def _apply_along_axes(matrices, array: np.ndarray) -> np.ndarray:
    """Multiply ``array`` by matrices[i] along each axis i (a separable linear map)."""
    last = array.ndim - 1
    for axis, matrix in enumerate(matrices):
        if axis == last:
            array = array @ matrix.T
        else:
            array = np.moveaxis(matrix @ np.moveaxis(array, axis, -2), -2, axis)
    return array


def _whitening(Xi: np.ndarray) -> np.ndarray:
    """T with T T' = Xi (the symmetric square root); refuses a singular Xi."""
    eigenvalues, vectors = np.linalg.eigh(Xi)
    if eigenvalues[0] <= _XI_RANK_RTOL * eigenvalues[-1]:
        rank = int(np.sum(eigenvalues > _XI_RANK_RTOL * eigenvalues[-1]))
        raise SingularNoiseError(
            f"Xi: singular (rank {rank} < n = {len(eigenvalues)}, from p < n or singular W, V); "
            "the mismatch noise must reach every direction for this solver"
        )
    return (vectors * np.sqrt(eigenvalues)) @ vectors.T


def _memory_estimate(shape: tuple, out_shape: tuple) -> int:
    """Bytes the operator and the iteration need for this grid, roughly."""
    nodes = math.prod(shape)
    interpolation = nodes * 4 ** len(shape) * 36  # CSR values and indices, COO while built
    arrays = nodes * 8 * 12 + math.prod(out_shape) * 8 * 4
    return interpolation + arrays


def _format_bytes(count: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if count < 1024 or unit == "TB":
            return f"{count:.3g} {unit}"
        count /= 1024


class _Operator:
    """The Bellman operator on one box in whitened coordinates, and its transpose."""

    def __init__(self, model: Model, delay: str, half_width, points_per_dim, max_memory: int):
        self.weight = model.weight(delay)
        self.A = model.plant.A
        self.T = _whitening(model.Xi)
        self.T_inv = np.linalg.inv(self.T)
        n = model.n
        self.half_width = tuple(float(w) for w in half_width)
        self.shape = tuple(int(k) for k in points_per_dim)
        self.spacing = tuple(2 * w / (k - 1) for w, k in zip(self.half_width, self.shape))
        self.axes = tuple(np.linspace(-w, w, k) for w, k in zip(self.half_width, self.shape))
        A_white = self.T_inv @ self.A @ self.T
        reach = np.abs(A_white) @ np.asarray(self.half_width)
        self.out_center = tuple(
            int(math.ceil(r / d)) + _SPLINE_MARGIN for r, d in zip(reach, self.spacing)
        )
        self.out_shape = tuple(2 * c + 1 for c in self.out_center)
        need = _memory_estimate(self.shape, self.out_shape)
        if need > max_memory:
            nodes = " x ".join(str(k) for k in self.shape)
            raise GridTooLargeError(
                f"points_per_dim: a grid of {nodes} = {math.prod(self.shape):,} points "
                f"needs about {_format_bytes(need)}, over the limit of {_format_bytes(max_memory)}"
            )
        outputs = [(np.arange(k) - c) * d for k, c, d in zip(self.out_shape, self.out_center, self.spacing)]
        to_outputs = [_convolution_weights(o, x, d) for o, x, d in zip(outputs, self.axes, self.spacing)]
        prefilters = [
            ndimage.spline_filter1d(np.eye(k), order=3, axis=0, mode="mirror") for k in self.out_shape
        ]
        # Spline coefficients of F on the output grid, as one matrix per axis.
        self.to_coefficients = [p @ w for p, w in zip(prefilters, to_outputs)]
        self.from_coefficients_T = [m.T.copy() for m in self.to_coefficients]
        # F(0): the output row at z = 0, exact (no interpolation needed there).
        self.at_zero = [w[c] for w, c in zip(to_outputs, self.out_center)]
        mesh = np.stack(np.meshgrid(*self.axes, indexing="ij"), axis=0).reshape(n, -1)
        self.quad = np.einsum(
            "iq,ij,jq->q", self.T @ mesh, self.weight, self.T @ mesh
        ).reshape(self.shape)
        self.center = tuple(k // 2 for k in self.shape)
        self.interpolation = _interpolation_matrix(self._positions(A_white @ mesh), self.out_shape)
        self.interpolation_T = self.interpolation.T

    def _positions(self, z: np.ndarray) -> np.ndarray:
        """Fractional output-grid indices of whitened points z, shape (n, count)."""
        spacing = np.asarray(self.spacing)[:, None]
        return z / spacing + np.asarray(self.out_center)[:, None]

    def coefficients(self, h: np.ndarray, h_out: float) -> np.ndarray:
        """Spline coefficients of F = E h(. + xi) on the output grid."""
        return h_out + _apply_along_axes(self.to_coefficients, h - h_out)

    def expected_h_at_zero(self, h: np.ndarray, h_out: float) -> float:
        return float(h_out + _apply_along_axes([w[None, :] for w in self.at_zero], h - h_out).item())

    def expected_h_on_grid(self, coefficients: np.ndarray) -> np.ndarray:
        """F(Az) at every node z of the box."""
        return (self.interpolation @ coefficients.ravel()).reshape(self.shape)

    def inside(self, e: np.ndarray) -> np.ndarray:
        z = e @ self.T_inv.T
        bound = np.asarray(self.half_width) * (1 + 1e-12)
        return np.all(np.abs(z) <= bound, axis=-1)

    def expected_h_at(self, coefficients: np.ndarray, e: np.ndarray) -> np.ndarray:
        """F(Ae) at arbitrary points e of shape (..., n); NaN where Ae leaves the output grid."""
        flat = e.reshape(-1, e.shape[-1])
        positions = self._positions(self.T_inv @ self.A @ flat.T)
        upper = np.asarray(self.out_shape)[:, None] - 1
        valid = np.all((positions >= 1) & (positions <= upper - 2), axis=0)
        values = ndimage.map_coordinates(
            coefficients, positions, order=3, prefilter=False, mode="mirror"
        )
        return np.where(valid, values, np.nan).reshape(e.shape[:-1])

    def stationary_out_mass(self, send: np.ndarray, iterations: int, tol: float = 1e-9) -> float:
        """Stationary probability of the out-of-box state under the law ``send`` (on nodes).

        The chain is the transpose of the value operator: mass at a sending node or
        outside the box restarts at xi; mass at a waiting node moves to Az + xi.
        """
        restart = self.at_zero[0]
        for w in self.at_zero[1:]:
            restart = np.multiply.outer(restart, w)
        mass = restart.copy()
        out = 1.0 - mass.sum()
        waiting = ~send
        for _ in range(iterations):
            moving = np.where(waiting, mass, 0.0)
            restarting = mass.sum() - moving.sum() + out
            adjoint = (self.interpolation_T @ moving.ravel()).reshape(self.out_shape)
            new_mass = restarting * restart + _apply_along_axes(self.from_coefficients_T, adjoint)
            new_out = 1.0 - new_mass.sum()
            change = np.abs(new_mass - mass).sum() + abs(new_out - out)
            mass, out = new_mass, new_out
            if change < tol:
                break
        self.stationary = mass
        return max(out, 0.0)


def _iterate(op: _Operator, theta: float, tol: float, max_iter: int):
    """Relative value iteration; returns (h, h_out, J, J_low, J_high, iterations, converged)."""
    h = np.zeros(op.shape)
    h_out = 0.0
    J = J_low = J_high = math.nan
    converged = False
    iteration = 0
    for iteration in range(1, max_iter + 1):
        coefficients = op.coefficients(h, h_out)
        send_value = theta + op.expected_h_at_zero(h, h_out)
        wait_value = op.quad + op.expected_h_on_grid(coefficients)
        Th = np.minimum(send_value, wait_value)
        difference = Th - h
        J_low = min(float(difference.min()), send_value - h_out)
        J_high = max(float(difference.max()), send_value - h_out)
        J = float(Th[op.center])
        h = Th - J
        h_out = send_value - J
        if J_high - J_low < tol:
            converged = True
            break
    return h, h_out, J, J_low, J_high, iteration, converged


def _initial_half_width(model: Model, delay: str, theta: float, T: np.ndarray) -> np.ndarray:
    """A first box in whitened units: where n steps of waiting cost less than theta."""
    weight = model.weight(delay)
    A = model.plant.A
    n = model.n
    horizon_weight = np.zeros((n, n))
    power = np.eye(n)
    for _ in range(n):
        horizon_weight += power.T @ weight @ power
        power = A @ power
    white = T.T @ horizon_weight @ T
    # Regularized: along a direction no stage ever weighs, the box is capped instead.
    inverse = np.linalg.inv(white + 1e-3 * np.trace(white) / n * np.eye(n))
    half_width = np.sqrt(theta * np.clip(np.diag(inverse), 0, None)) + 3.0
    return np.clip(half_width, 4.0, 40.0)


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
    """Solve on one box, then measure the stationary mass that leaves it."""

    def __init__(self, model, delay, theta, widths, shape, tol, max_iter, max_memory):
        self.op = _Operator(model, delay, widths, shape, max_memory)
        (self.h, self.h_out, self.J, self.J_low, self.J_high, self.iterations,
         self.converged) = _iterate(self.op, theta, tol, max_iter)
        self.coefficients = self.op.coefficients(self.h, self.h_out)
        wait_value = self.op.quad + self.op.expected_h_on_grid(self.coefficients)
        self.send = wait_value - theta - self.J >= 0
        self.edge_mass = self.op.stationary_out_mass(self.send, iterations=2 * self.iterations + 50)

    def box_is_enough(self, theta: float) -> bool:
        return self.edge_mass * theta <= _EDGE_TOLERANCE * abs(self.J)


def solve(
    model: Model,
    theta: float,
    *,
    delay: str = "one-step",
    points_per_dim=None,
    half_width=None,
    tol: float = 1e-9,
    max_iter: int = 10_000,
    max_memory: int = MAX_MEMORY_BYTES,
) -> Solution:
    """Solve the average-cost scheduling problem by relative value iteration.

    Parameters
    ----------
    model : Model
    theta : float
        Price of one transmission, > 0.
    delay : {"one-step", "none"}
        The stage weight is M with the one-step delay, Sigma without it.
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
        For a bad theta, delay, points_per_dim, half_width, tol or max_iter;
        ``SingularNoiseError`` for a singular Xi; ``GridTooLargeError`` for a grid
        over ``max_memory``.
    """
    started = time.perf_counter()
    _check_delay(delay)
    if isinstance(theta, bool) or not isinstance(theta, (int, float, np.floating, np.integer)) or not (
        math.isfinite(theta) and theta > 0
    ):
        raise ArgumentError(f"theta: must be finite and > 0, got {theta!r}")
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol > 0):
        raise ArgumentError(f"tol: must be finite and > 0, got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ArgumentError(f"max_iter: must be a positive integer, got {max_iter!r}")
    theta = float(theta)
    n = model.n
    T = _whitening(model.Xi)
    points = None if points_per_dim is None else _check_points(points_per_dim, n)
    spacing = AUTO_SPACING.get(n, AUTO_SPACING[max(AUTO_SPACING)])

    def attempt(widths, spacing_used, tol_used):
        shape = points or tuple(_odd_points(w, spacing_used) for w in widths)
        return _Truncation(model, delay, theta, widths, shape, tol_used, max_iter, max_memory)

    rounds = 0
    if half_width is not None:
        # The smallest whitened box that holds the requested box in e.
        widths = np.abs(np.linalg.inv(T)) @ _check_half_width(half_width, n)
    else:
        # Pilot: coarse, to find where the stationary law lives.
        widths = _initial_half_width(model, delay, theta, T)
        for rounds in range(1, _MAX_BOX_ROUNDS + 1):
            pilot = attempt(widths, max(spacing, _PILOT_SPACING), max(tol, 1e-7))
            if pilot.box_is_enough(theta):
                break
            widths = _grown(pilot.op, widths)
        extent = _stationary_extent(pilot.op, _EDGE_TOLERANCE * 1e-3)
        widths = np.minimum(widths, extent + _BOX_MARGIN)

    while True:
        rounds += 1
        truncation = attempt(widths, spacing, tol)
        if half_width is not None or rounds >= 2 * _MAX_BOX_ROUNDS or truncation.box_is_enough(theta):
            break
        widths = _grown(truncation.op, widths)
    return _assemble(truncation, theta, delay, tol, max_iter, rounds, time.perf_counter() - started)


def _grown(op: _Operator, widths: np.ndarray) -> np.ndarray:
    """Grow the axes whose outer band holds stationary mass."""
    bands = []
    for axis, (w, z) in enumerate(zip(op.half_width, op.axes)):
        marginal = op.stationary.sum(axis=tuple(a for a in range(op.stationary.ndim) if a != axis))
        bands.append(marginal[np.abs(z) >= w - 1.5].sum())
    bands = np.asarray(bands)
    grow = bands >= 0.1 * bands.max() if bands.max() > 0 else np.ones(len(widths), dtype=bool)
    return np.where(grow, widths * _BOX_GROWTH, widths)


def _assemble(truncation: _Truncation, theta, delay, tol, max_iter, rounds, seconds) -> Solution:
    op = truncation.op
    quad_send = op.quad[truncation.send]
    quad_wait = op.quad[~truncation.send]
    # The display grid: the largest axis-aligned box in e, of the solved box's bounding
    # proportions, that lies inside the solved box (all of it when Xi is diagonal).
    bounding = np.abs(op.T) @ np.asarray(op.half_width)
    e_half_width = bounding * np.min(np.asarray(op.half_width) / (np.abs(op.T_inv) @ bounding))
    grid = tuple(np.linspace(-w, w, k) for w, k in zip(e_half_width, op.shape))
    solution = Solution(
        J=truncation.J, J_low=truncation.J_low, J_high=truncation.J_high,
        iterations=truncation.iterations, converged=truncation.converged,
        theta=theta, delay=delay, tol=tol, max_iter=max_iter, grid=grid,
        h=np.empty(0), Eh=np.empty(0), voi=np.empty(0),
        eta_low=float(quad_send.min()) if quad_send.size else math.inf,
        eta_high=float(quad_wait.max()) if quad_wait.size else -math.inf,
        edge_mass=float(truncation.edge_mass), points_per_dim=op.shape,
        half_width=tuple(float(w) for w in e_half_width), box=op.half_width, spacing=op.spacing, box_rounds=rounds, solve_time=seconds,
        _operator=op, _coefficients=truncation.coefficients,
    )
    for name, values in zip(("h", "Eh", "voi"), solution.on_grid(grid)):
        object.__setattr__(solution, name, values)
    return solution
