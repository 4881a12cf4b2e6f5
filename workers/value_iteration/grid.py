"""Grid rules: the box, the spacing and the node counts the solver chooses, their memory
(``memory_estimate``), and the least grid a cell allocates (``least_grid``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workers.errors import ArgumentError
from workers.grid_maps import correlated_lengths
from workers.model import Model, _check_delay
from workers.value_iteration.coordinates import _Coordinates
from workers.value_iteration.rules import (AUTO_SPACING, MAX_MEMORY_BYTES, MAX_POINTS, REGION_KINK_DIMS, REGION_RESOLVE,
                                           RESOLVE, SINGULAR_SPACING, _DENSE_ENTRIES, _DENSE_NODES, _FFT_ARRAYS,
                                           _KERNEL_REACH, _KRYLOV, _SPLINE_MARGIN, by_dimension)


def memory_estimate(shape: tuple, out_shape: tuple, spacing: tuple, *, blocks=None, correlated=False,
                    triangular=False, krylov=True) -> int:
    """Bytes that value iteration on this grid allocates at its peak (numpy arrays, as
    tracemalloc counts them): 1 to 1.6 times what was measured, plus 1 MB, in 1-D to 4-D
    (tests/test_value_iteration.py and tests/test_four_states.py check it).

    ``blocks`` (of ``real_block_form``) for block coordinates, ``triangular`` for their
    block lower triangular form, ``correlated`` for the correlated smoothing by FFT;
    ``krylov`` False for a grid whose fixed law's chains are stepped only, not solved by
    GMRES (``fixed_point.affine_fixed_point``): the least the grid needs, by which the
    solver sizes its grids (GMRES runs where its vectors fit as well: ``_Operator.krylov``)."""
    d = len(shape)
    nodes, outputs = math.prod(shape), math.prod(out_shape)
    arrays = nodes * 8 * 12 + outputs * 8 * 4
    # the fixed points of the law's chain (``fixed_point.affine_fixed_point``): GMRES's
    # vectors and its operands, beside the solve's arrays (14-17 node arrays measured)
    vectors = nodes * 8 * (_KRYLOV + 7) if krylov else 0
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
        return interpolation + arrays + vectors + math.prod(lengths) * 8 * _FFT_ARRAYS + 2**20
    if blocks is not None and not triangular and all(k * out <= _DENSE_ENTRIES and k <= _DENSE_NODES for k, out in zip(shape, out_shape)):
        # grid_maps.SeparableExpectation: the iterations form no array of the output grid,
        # only the solve's end does (1.2 to 1.45 times the peaks at 21^4 to 31^4 nodes)
        arrays, interpolation = nodes * 8 * 24 + outputs * 8 * 2, interpolation - 2 * outputs * 8
    axes = 0
    for k, out, step in zip(shape, out_shape, spacing):
        if d == 1 and blocks is None and k * out <= _DENSE_ENTRIES and k <= _DENSE_NODES:
            # 1-D: the matrix and its filtered half, and the one matrix of half the nodes
            # (``bellman._Operator``) with its sum's temporaries; no sparse interpolation
            # (1.3 to 1.45 times the peaks at 121 to 171 nodes)
            axes += k * out * 8 * 2 + k * k * 8 * 2
            interpolation = (nodes + 1) // 2 * 8 * 5
        elif k * out <= _DENSE_ENTRIES and k <= _DENSE_NODES:
            axes += k * out * 8 * 5  # the matrix, its transpose, the weights and their index
        else:  # the FFT's padded complex arrays, along this axis
            axes += outputs // out * (out + k + 2 * int(_KERNEL_REACH / step)) * 16
    return interpolation + arrays + vectors + axes + 2**20  # and about 1 MB whatever the grid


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


def _auto_spacing(coordinates: _Coordinates) -> np.ndarray:
    """The automatic spacing per axis of z (see AUTO_SPACING and SINGULAR_SPACING)."""
    d, r = coordinates.reachable_dim, coordinates.xi_rank
    if r == d:
        return np.full(d, by_dimension(AUTO_SPACING, d))
    noise, unsmoothed = by_dimension(SINGULAR_SPACING, d)
    return np.where(np.asarray(coordinates.smoothed), noise, unsmoothed)


def _resolving_spacing(coordinates: _Coordinates, boundary: np.ndarray, automatic: np.ndarray) -> np.ndarray:
    """The spacing that resolves the no-send region (RESOLVE, or REGION_RESOLVE), along the
    noise axes only (the unsmoothed axes keep theirs), never coarser than ``automatic``."""
    if not len(boundary):
        return automatic
    d = coordinates.reachable_dim
    inradius = float(np.min(np.linalg.norm(boundary, axis=1)))
    region = all(coordinates.smoothed) and d in REGION_KINK_DIMS  # the kink integrated over the region
    resolving = inradius / (REGION_RESOLVE if region else by_dimension(RESOLVE, d))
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
            if _within_budget(coordinates, widths, spacing):
                break  # the memory alone binds
            spacing = spacing * 1.05
            continue
        spacing = np.minimum(spacing * 1.05, np.maximum(spacing, 2 * automatic))
    return spacing


def _coarsest_spacing(coordinates: _Coordinates, widths: np.ndarray, automatic: np.ndarray) -> np.ndarray:
    """The coarsest spacing ``_affordable_spacing`` takes on the box ``widths``: twice the
    automatic one, or coarser where that grid is over MAX_POINTS. The first box's memory is
    judged at it (``least_grid``): judged at twice the automatic spacing, a random 4-D plant
    was refused for a grid of 17.6 million nodes (4.3 GB), where MAX_POINTS made the solve's
    1.8 million (0.4 GB)."""
    spacing = 2 * np.asarray(automatic, dtype=float)
    while not _within_budget(coordinates, widths, spacing):
        spacing = spacing * 1.05
    return spacing


def _first_box_bytes(coordinates: _Coordinates, box: np.ndarray, automatic: np.ndarray, points=None) -> float:
    """The memory of the first box's grid as ``solve`` makes it (``points``, or at
    ``_coarsest_spacing``): what ``least_grid`` and ``solve`` judge before solving."""
    return _grid_bytes(coordinates, box, points or _coarsest_spacing(coordinates, box, automatic))


def _within_budget(coordinates: _Coordinates, widths, spacing) -> bool:
    """Whether the grid of nodes at most ``spacing`` apart on the box ``widths`` has at
    most MAX_POINTS nodes."""
    points = math.prod(_odd_points(w, s) for w, s in zip(widths, spacing))
    return points <= by_dimension(MAX_POINTS, coordinates.reachable_dim)


def _fits(coordinates: _Coordinates, widths: np.ndarray, spacing: np.ndarray, max_memory: int) -> bool:
    """Whether the grid of nodes at most ``spacing`` apart on the box ``widths`` has at
    most MAX_POINTS nodes and fits ``max_memory``."""
    return _within_budget(coordinates, widths, spacing) and _grid_bytes(coordinates, widths, spacing) <= max_memory


def _grid_bytes(coordinates: _Coordinates, widths, spacing_or_points) -> float:
    """``memory_estimate``, without GMRES's vectors, of the grid on the box ``widths`` (z
    units) with nodes at most ``spacing_or_points`` apart (a float array), or that many
    nodes per axis (a tuple of int); inf for a grid too large to count."""
    # in Python floats: numpy's overhead on arrays of d <= 4 entries was most of this,
    # which a solve asks 5 to 10 times
    widths = [float(w) for w in np.ravel(widths)]
    if isinstance(spacing_or_points, tuple):
        shape = spacing_or_points
    else:
        spacing = [float(s) for s in np.ravel(spacing_or_points)]
        counts = [2 * w / s if s else math.inf for w, s in zip(widths, spacing)]
        if not all(math.isfinite(k) and k <= 2**40 for k in counts):
            return math.inf
        shape = tuple(_odd_points(w, s) for w, s in zip(widths, spacing))
    used = tuple(2 * w / (k - 1) for w, k in zip(widths, shape))
    out_shape = tuple(2 * c + 1 for c in _out_center(coordinates.A_white, widths, used, coordinates.kernel_reach))
    return memory_estimate(shape, out_shape, used, blocks=coordinates.blocks, correlated=coordinates.correlated,
                           triangular=coordinates.triangular, krylov=False)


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
    """The smallest grid ``solve(Problem(model, theta), ...)`` allocates, and its memory.

    With ``half_width`` the grid is fixed, and this is it. Without, the solver starts
    on the box of ``_initial_half_width``, at spacings no coarser than
    ``_coarsest_spacing`` (twice the automatic one, or coarser where that grid is over
    MAX_POINTS), and grows it only while its grid fits ``max_memory`` at twice the
    automatic spacing, so this figure, the first box at that coarsest spacing, is what
    must fit: when it does, ``solve`` never raises ``GridTooLargeError``. When it does
    not, the sweep file is refused, and ``solve`` refuses alike, with the same sentence
    (``LeastGrid.refusal``), though its pilot might have fitted (it is coarser, and its
    final box may be smaller): within 5% of the figure on the paper's plant. The first box
    grows with theta, so the largest theta of a sweep bounds the others.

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
        spacing = _coarsest_spacing(coordinates, widths, automatic)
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
                lambda t: _first_box_bytes(coordinates, _initial_half_width(coordinates, t), automatic) <= max_memory,
                theta)
        # a box of one half-width in e, at the automatic spacing (``solve`` with ``half_width``)
        to_z = np.abs(coordinates.to_z).sum(axis=1)
        fitting_half_width = _largest_fitting(
            lambda w: _grid_bytes(coordinates, to_z * w, automatic) <= max_memory,
            float(np.max(np.minimum(widths, 40.0) / to_z)))  # at most the largest first box
    return LeastGrid(shape=tuple(float(k) for k in shape), box=tuple(float(w) for w in widths),
                     bytes=float(bytes_needed), reachable_dim=d, exact=half_width is not None,
                     fitting_theta=float(fitting_theta), fitting_half_width=float(fitting_half_width),
                     points_fixed=points is not None)
