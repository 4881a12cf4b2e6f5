"""The no-send region's quadrature: node weights with which the trapezoid rule integrates
a smooth function over W = {VoI < 0} (``_waiting_weights``), for the attempt rate, whose
relative value jumps at the send boundary, and in 3-D for the kink of h there."""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
from scipy import ndimage

from workers.grid_maps import SOLVE_THREADS, _in_parts
from workers.value_iteration.boundary import _roots
from workers.value_iteration.rules import (_CHUNK_BYTES, _CUBIC_MARGIN, _FACE_CLEARANCE, _ROOT_STEP, _SECANT_STEPS,
                                           _SHARE_POWER, _THREADED_BYTES, _WAITING_GAUSS, _WAITING_ORDER)


def _waiting_weights(axes: tuple, voi: np.ndarray, voi_at=None, gauss: int = _WAITING_GAUSS,
                     roots: np.ndarray | None = None) -> np.ndarray:
    """Node weights c, shape voi.shape, with which sum_i c_i f(z_i) prod(spacing) is the
    integral over W = {voi_at < 0} of the spline of order ``_WAITING_ORDER`` of f through
    the nodes: it errs as that spline does, O(s^6) locally and of zero mean over each cell, not
    as W cuts the cells (the trapezoid rule's indicator of W errs there at O(s)).

    ``axes``: the nodes' coordinates per axis; ``voi``: VoI at the nodes; ``voi_at``: VoI
    at points z, shape (count, d) (the law's own, ``boundary._voi_function``), or None for
    W's boundary at the roots of VoI's cubic spline through the nodes (about 1e-3 of a cell
    off it: enough for an integrand that vanishes there, the kink's); ``gauss``: Gauss points
    per axis of a cut cell.

    The spline of f is sum_k b_k B_k with b = P f (P the spline's prefilter, symmetric but
    within a few nodes of the grid's faces: ``_within_the_faces``), so its integral over W
    is sum_i f_i (P m)_i, with m_k the integral over W of node k's B-spline (in cell units).
    On the cells whose corners all wait m is the B-spline's integral; a cell none of whose
    corners waits counts as sending (W's caps through its faces, about 1e-5 of a ball's
    volume a few nodes across, are left out). On a cell the boundary cuts, W is integrated
    along lines: axis a takes a
    share w_a = |d_a VoI|^p / sum_b |d_b VoI|^p (p = ``_SHARE_POWER``; VoI's cubic spline
    through the nodes) of the cell, which sums to 1 over the axes and vanishes where a's
    lines graze the boundary, so that the lines it weighs cross it steeply. On each line
    of a, at Gauss points across the other axes, the waiting part ends at the root of
    ``voi_at``, and along it Gauss points integrate w_a times the B-splines. In 1-D the
    cut is the root itself.

    ``roots`` (1-D only): the send boundary's points on the crossed edges (``_boundary_points``,
    in the order of the edges), which are the cut cells' roots: taken, not sought again, and
    the B-splines integrated on the cells' known parts directly (VoI's spline unused).

    ``voi`` and ``voi_at`` are even, VoI(-z) = VoI(z), as the law's is (docs/model.md section
    4), and the nodes centred at 0: where the cut cells come in mirrored pairs
    (``_is_mirrored``), half of them are integrated and the other half's moments are
    theirs reflected (a region that is not mirrored takes every cell).

    On the isotropic plants, whose no-send region is a round ball a few nodes across, the
    rate of the law with this quadrature is within 4e-5 of the radial reference's, 2-D to
    4-D, where the jump corrected along the grid's axes (``kink._JumpCorrection``) was up
    to 1.9e-3 off (docs/accuracy.md, "Rates").
    """
    d, shape = voi.ndim, voi.shape
    waiting = voi < 0
    spacing = np.array([a[1] - a[0] for a in axes])
    corners = _over_corners(waiting.astype(int))
    full = np.zeros(shape)
    full[tuple(slice(0, k - 1) for k in shape)] = corners == 2**d
    order, count = _WAITING_ORDER, _WAITING_ORDER + 1
    m = full
    for axis in range(d):  # node k takes its B-spline's integrals over cells k - 3 .. k + 2
        m = ndimage.correlate1d(m, _cell_integrals(order), axis=axis, mode="constant")
    corner = np.argwhere((corners > 0) & (corners < 2**d))  # (K, d) the cut cells' lowest nodes
    mirrored = roots is None and _is_mirrored(corner, corners.shape)
    if mirrored:  # VoI(-z) = VoI(z): half of the cut cells, the others' moments reflected
        corner = corner[:len(corner) // 2]
    if roots is not None:  # 1-D: each cut cell waits from its root to its waiting node
        root = np.clip((roots[:, 0] - axes[0][corner[:, 0]]) / spacing[0], 0.0, 1.0)
        before = waiting[corner[:, 0]]
        low, length = np.where(before, 0.0, root), np.where(before, root, 1.0 - root)
        # their B-splines' integrals over those parts, added at their nodes (beyond the grid dropped)
        gauss_points, gauss_weights = _gauss(gauss)
        moments = _spline_sums(low[:, None] + gauss_points * length[:, None], length[:, None] * gauss_weights)
        nodes = corner + np.arange(count) - (count // 2 - 1)
        on_grid = (nodes >= 0) & (nodes < shape[0])
        np.add.at(m, nodes[on_grid], moments[on_grid])
        return ndimage.spline_filter1d(m, order=order, mode="mirror")
    # VoI's cubic spline (its coefficients; edge values beyond the grid), whose gradient sets the axes' shares
    coefficients = voi
    for axis in range(d):
        coefficients = ndimage.spline_filter1d(coefficients, order=3, axis=axis, mode="mirror")
    coefficients = np.pad(coefficients, [(1, 2)] * d, mode="edge")
    # the moments land on the grid padded by the cut cells' nodes beyond it, then dropped
    low = count // 2 - 1  # a cell's nodes run from -low (-2) to count - 1 - low (3) along each axis
    padded_shape = tuple(k + count - 1 for k in shape)
    # a cut cell's arrays: its moments and their indices, and about 20 of its lines' points'
    cell_bytes = 8 * (2 * count**d + 20 * gauss**d)
    # in chunks, whose arrays on all the threads together stay about _CHUNK_BYTES (or a node array's size)
    threads = SOLVE_THREADS.get() if len(corner) * cell_bytes >= _THREADED_BYTES else 1
    cells = max(1, max(_CHUNK_BYTES, voi.nbytes) // (cell_bytes * threads))
    starts = range(0, len(corner), cells)
    sums = {}

    def accumulate(first: int, last: int) -> None:  # the chunks first .. last - 1, on one thread
        padded = np.zeros(padded_shape)
        for start in starts[first:last]:
            chunk = corner[start:start + cells]
            local = coefficients.ravel()[_flat(chunk, coefficients.shape, 4)]  # (k, 4^d): nodes -1 .. 2
            moments = _cut_moments(chunk, axes, spacing, local.reshape((len(chunk),) + (4,) * d), voi_at, gauss)
            np.add.at(padded.ravel(), _flat(chunk, padded_shape, count), moments.reshape(len(chunk), -1))
        sums[first] = padded

    _in_parts(accumulate, len(starts), threads)
    padded = sum(sums[first] for first in sorted(sums))
    padded = padded[tuple(slice(low, low + k) for k in shape)]
    m = m + (padded + padded[(slice(None, None, -1),) * d] if mirrored else padded)
    for axis in range(d):
        m = ndimage.spline_filter1d(m, order=order, axis=axis, mode="mirror")
    return m


def _is_mirrored(corner: np.ndarray, cells: tuple) -> bool:
    """Whether the cells with lowest nodes ``corner`` (rows in C order, of a grid of ``cells``
    cells a side, each an even count: odd nodes) are those reflected through the centre,
    z -> -z, as those that VoI's boundary cuts are (VoI(-z) = VoI(z), docs/model.md section 4).
    Reflection reverses a cell's flat index, and no cell is its own reflection, so the first
    half of the rows are the reflections of the second, in reverse."""
    if len(corner) % 2 or any(k % 2 for k in cells):
        return False
    flat = np.ravel_multi_index(corner.T, cells)
    return bool(np.array_equal(flat, math.prod(cells) - 1 - flat[::-1]))


def _flat(corner: np.ndarray, shape: tuple, count: int) -> np.ndarray:
    """Flat indices in an array of ``shape`` of the count^d nodes corner + (0 .. count - 1)
    along each axis, per corner (rows of ``corner``, indices in that array): (K, count^d),
    in C order."""
    strides = np.array([math.prod(shape[axis + 1:]) for axis in range(len(shape))])
    offsets = np.array(list(itertools.product(range(count), repeat=len(shape)))) @ strides
    return (corner @ strides)[:, None] + offsets[None, :]


def _within_the_faces(shape: tuple) -> np.ndarray:
    """The nodes at least ``_FACE_CLEARANCE`` nodes inside the grid's faces, shape ``shape``:
    those whose weights (``_waiting_weights``) the box's faces leave alone. Beyond the box
    the law sends, so a no-send region that reaches it is cut by its faces, which the
    spline does not see (the cut cells' nodes beyond the grid are dropped)."""
    inside = np.zeros(shape, dtype=bool)
    inside[tuple(slice(_FACE_CLEARANCE, length - _FACE_CLEARANCE) for length in shape)] = True
    return inside


def _cut_moments(corner: np.ndarray, axes, spacing: np.ndarray, coefficients: np.ndarray, voi_at,
                 points: int = _WAITING_GAUSS) -> np.ndarray:
    """The integrals over W of the B-splines of each cut cell's 6^d nodes (``_waiting_weights``),
    shape (K, 6, ..., 6), on the cells with lowest nodes ``corner`` (K, d); ``coefficients``
    (K, 4, ..., 4): VoI's cubic spline on each (its nodes -1 .. 2 along each axis).

    Every factor is a tensor product over the axes, and on the lines of axis a the points
    are a tensor grid across the others, the same in every cell: a factor's sum over the
    cell's nodes is contracted axis by axis (``_along``)."""
    K, d = corner.shape
    gauss, gauss_weights = _gauss(points)
    cubic, cubic_slope = _bsplines(gauss, 3), _bsplines(gauss, 3, slope=True)  # (G, 4) at the Gauss points
    basis = _bsplines(gauss, _WAITING_ORDER)  # (G, 6)
    origin = np.stack([np.asarray(axes[a])[corner[:, a]] for a in range(d)], axis=-1)  # (K, d)
    lines = len(gauss) ** (d - 1)
    across = np.array(list(itertools.product(gauss, repeat=d - 1))).reshape(lines, d - 1)  # C order
    across_weights = np.array([math.prod(w) for w in itertools.product(gauss_weights, repeat=d - 1)])
    moments = np.zeros((K,) + (_WAITING_ORDER + 1,) * d)
    for a in range(d):
        others = [b for b in range(d) if b != a]
        start = np.repeat(origin[:, None, :], lines, axis=1)  # (K, lines, d): each line's start
        start[:, :, others] += across[None] * spacing[others]
        # VoI's cubic contracted along the other axes one by one: after the last, (K, lines, 4) on each line
        prefixes = _prefixes(coefficients, others, cubic)
        line_voi = _along(prefixes[-1], {}, a)
        low, length = _waiting_part(start, a, spacing[a], line_voi, voi_at)
        u = low[..., None] + gauss * length[..., None]  # (K, lines, G) along a
        share = 1.0  # in 1-D the one axis takes the whole cell
        if d > 1:
            # the gradient of VoI's cubic at the points, in cell units, axis by axis: on each
            # line a polynomial in u. Along b != a, the slope's contraction starts from the
            # cubic's before b (``prefixes``), and along a the line's cubic is differentiated.
            gradients = []
            for b in range(d):
                if b == a:
                    partial = line_voi
                else:
                    place = others.index(b)
                    partial = _along(prefixes[place], {b: cubic_slope} | {c: cubic for c in others[place + 1:]}, a)
                gradients.append(np.abs(_horner(partial @ _bspline_polynomials(3, b == a).T, u)))
            # over the largest component, so that the powers do not overflow (W = 1e99 I)
            largest = np.maximum.reduce(gradients)
            largest[largest == 0] = 1.0
            powers = [(gradient / largest) ** _SHARE_POWER for gradient in gradients]
            total = sum(powers)
            share = np.divide(powers[a], total, out=np.full(total.shape, 1.0 / d), where=total > 0)
        weight = across_weights[None, :, None] * length[..., None] * gauss_weights * share  # (K, lines, G)
        on_lines = _spline_sums(u, weight)  # (K, lines, 6)
        moments += _along(on_lines, {c: basis.T for c in others}, a, back=True)
    return moments


def _spline_sums(u: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """sum_g weight_g B_k(u_g) over the last axis of ``u`` and ``weight`` (..., G), for the
    B-splines of order ``_WAITING_ORDER`` of a cell's 6 nodes k (``_bsplines``' order),
    at the cell's local coordinates u: shape (..., 6). Through the monomials' sums, which
    each point's B-splines share."""
    monomials = np.empty(weight.shape[:-1] + (_WAITING_ORDER + 1,))  # sum_g weight u^p, p = 0 .. 5
    for power in range(_WAITING_ORDER + 1):
        monomials[..., power] = weight.sum(axis=-1)
        weight = weight * u
    return monomials @ _bspline_polynomials(_WAITING_ORDER, False)


def _waiting_part(start: np.ndarray, a: int, step: float, line_voi: np.ndarray, voi_at) -> tuple:
    """(low, length), each (K, lines): the part [low, low + length] of each line of a cut
    cell where ``voi_at`` waits (< 0), in cell units along axis a from its ``start`` (K,
    lines, d); ``step`` the spacing along a.

    ``voi_at`` is sought only near the boundary: ``line_voi`` (K, lines, 4), VoI's cubic
    spline through the nodes on each line (the B-spline coefficients of its cell's nodes
    -1 .. 2 along a), places each line's root to about 1e-3 of a cell, and voi_at's root
    is found from there by the secant method (its first step Newton's, with the cubic's
    slope), until VoI vanishes to rounding or a step is below ``_ROOT_STEP``, which is taken
    without evaluating VoI at it (the secant's error after it is smaller again by about as
    much as the step): mostly 2 evaluations, a third fewer than to VoI's rounding, for roots
    within about 1e-8 of a cell; ``voi_at`` None: the cubic's root. A line on which the cubic
    has no root within ``_CUBIC_MARGIN`` of the cell takes the cubic's sign; one on which
    the secant does not settle within ``_SECANT_STEPS``, false position on the whole line
    (``boundary._roots``).
    """
    polynomial = line_voi @ _bspline_polynomials(3, False).T  # (K, lines, power)

    def cubic(t):
        return ((polynomial[..., 3] * t + polynomial[..., 2]) * t + polynomial[..., 1]) * t + polynomial[..., 0]

    def slope(t):
        return (3 * polynomial[..., 3] * t + 2 * polynomial[..., 2]) * t + polynomial[..., 1]

    edges = (-_CUBIC_MARGIN, 1.0 + _CUBIC_MARGIN)
    v_low, v_high = cubic(edges[0]), cubic(edges[1])
    near = (v_low < 0) != (v_high < 0)
    t = np.where(near, edges[0] + (edges[1] - edges[0]) * v_low / np.where(near, v_low - v_high, 1.0), 0.5)
    for _ in range(4):  # Newton's method on the cubic
        rate = slope(t)
        t = np.clip(t - cubic(t) / np.where(rate == 0, 1.0, rate), *edges)
    waiting_before = cubic(0.5) < 0  # the line's side where no root is near
    root = np.ones(waiting_before.shape)  # a line without a root: [0, 1] waits, or [1, 1]
    if voi_at is None:
        root[near], waiting_before[near] = t[near], slope(t)[near] > 0
        return _part(root, waiting_before)
    near_start, rate, t = start[near], slope(t)[near], t[near]

    def on_line(fraction, which=slice(None)):
        z = near_start[which].copy()
        z[:, a] += fraction * step
        return z

    # the secant method on voi_at from the cubic's root and its Newton step (superlinear)
    scale = float(np.abs(polynomial[..., 0]).max())  # VoI's size on the lines, as on the grid's edges
    tolerance = 1e-13 * scale
    previous, v_previous = t, voi_at(on_line(t))
    t = np.clip(previous - v_previous / np.where(rate == 0, 1.0, rate), *edges)
    v = voi_at(on_line(t))
    active = np.flatnonzero(np.abs(v) > tolerance)
    for _ in range(_SECANT_STEPS):
        if not active.size:
            break
        change = v[active] - v_previous[active]
        step_to = t[active] - v[active] * (t[active] - previous[active]) / np.where(change == 0, 1.0, change)
        # a step inside the line below _ROOT_STEP is taken unevaluated (see above)
        settled = (np.abs(step_to - t[active]) < _ROOT_STEP) & (step_to > edges[0]) & (step_to < edges[1])
        previous[active], v_previous[active] = t[active], v[active]
        t[active] = np.clip(step_to, *edges)
        active = active[~settled]
        v[active] = voi_at(on_line(t[active], active))
        active = active[np.abs(v[active]) > tolerance]
    found, below = t, rate > 0  # VoI rises through its root: the line waits below it
    if active.size:  # the secant has not settled: bracketed false position on the whole line
        v_low, v_high = voi_at(on_line(0.0, active)), voi_at(on_line(1.0, active))
        crossing = (v_low < 0) != (v_high < 0)
        found[active], below[active] = 1.0, v_low < 0
        mine = active[crossing]
        found[mine] = (_roots(on_line(0.0, mine), on_line(1.0, mine), v_low[crossing], v_high[crossing], voi_at,
                              scale)[:, a] - near_start[mine, a]) / step
    root[near], waiting_before[near] = found, below
    return _part(root, waiting_before)


def _part(root: np.ndarray, waiting_before: np.ndarray) -> tuple:
    """(low, length) of a line's waiting part, from its root and the side that waits."""
    root = np.clip(root, 0.0, 1.0)
    return np.where(waiting_before, 0.0, root), np.where(waiting_before, root, 1.0 - root)


def _along(tensor: np.ndarray, matrices: dict, a: int, back: bool = False) -> np.ndarray:
    """Contract a cell's tensor product over the axes other than a.

    Forward: ``tensor`` (K, n_0, ..., n_{d-1}) with ``matrices[c]`` (G, n_c) along each
    axis c != a gives (K, G^(d-1) lines, n_a); an axis c != a that ``matrices`` leaves out is
    one already contracted (``_prefixes``). ``back``: the transpose, ``tensor`` (K,
    G^(d-1) lines, n_a) with ``matrices[c]`` (n_c, G) gives (K, n_0, ..., n_{d-1})."""
    others = sorted(matrices)
    if back:
        points = [matrices[c].shape[1] for c in others]
        tensor = np.moveaxis(tensor.reshape([tensor.shape[0]] + points + [tensor.shape[-1]]), -1, 1 + a)
    for c in others:
        tensor = _along_one(tensor, matrices[c], c)
    if back:
        return tensor
    lines = math.prod(tensor.shape[1 + c] for c in range(tensor.ndim - 1) if c != a)
    return np.moveaxis(tensor, 1 + a, -1).reshape(tensor.shape[0], lines, tensor.shape[1 + a])


def _along_one(tensor: np.ndarray, matrix: np.ndarray, c: int) -> np.ndarray:
    """``tensor`` (K, ...) contracted with ``matrix`` (G, n_c) along its axis 1 + c."""
    letters = "abcdefgh"[:tensor.ndim]  # einsum, not tensordot: the tensors are small, BLAS's overhead is not
    return np.einsum(f"{letters},z{letters[1 + c]}->{letters.replace(letters[1 + c], 'z')}", tensor, matrix)


def _prefixes(tensor: np.ndarray, axes: list, matrix: np.ndarray) -> list:
    """``tensor`` (K, n_0, ..., n_{d-1}) contracted with ``matrix`` (G, n_c) along the first
    j of ``axes``, for j = 0 .. len(axes), as ``_along`` contracts them (axis c's nodes
    become its G points, in place)."""
    prefixes = [tensor]
    for c in axes:
        prefixes.append(_along_one(prefixes[-1], matrix, c))
    return prefixes


def _horner(polynomial: np.ndarray, u: np.ndarray) -> np.ndarray:
    """sum_p polynomial[..., p] u^p, shape u.shape: ``polynomial`` (..., powers), one per
    line, at the points ``u`` (..., G) on it."""
    values = polynomial[..., -1, None] + 0 * u
    for power in range(polynomial.shape[-1] - 2, -1, -1):
        values = values * u + polynomial[..., power, None]
    return values


def _bsplines(u: np.ndarray, order: int, slope: bool = False) -> np.ndarray:
    """The cardinal B-splines of odd ``order`` of a cell's nodes -(order - 1)/2 .. (order + 1)/2
    (from its lowest node) at the cell's local coordinates ``u`` in [0, 1], or their
    derivatives in u (``slope``): shape u.shape + (order + 1,)."""
    return (np.asarray(u)[..., None] ** np.arange(order + 1)) @ _bspline_polynomials(order, slope)


@functools.cache
def _bspline_polynomials(order: int, slope: bool) -> np.ndarray:
    """Each B-spline of ``_bsplines`` on the cell as a polynomial in u: (power, node), from the
    truncated-power form B(x) = sum_j (-1)^j C(order + 1, j) (x - j)_+^order / order!."""
    nodes = np.arange(order + 1) - (order - 1) // 2
    u = np.linspace(0.0, 1.0, order + 1)
    x = u[:, None] - nodes + (order + 1) / 2  # the argument of the B-spline on [0, order + 1]
    values = sum((-1) ** j * math.comb(order + 1, j) * np.clip(x - j, 0.0, None) ** order
                 for j in range(order + 2)) / math.factorial(order)
    coefficients = np.linalg.solve(u[:, None] ** np.arange(order + 1), values)  # (power, node)
    if slope:
        coefficients = np.vstack([coefficients[1:] * np.arange(1, order + 1)[:, None], np.zeros(order + 1)])
    return coefficients


@functools.cache
def _gauss(count: int) -> tuple:
    """Gauss-Legendre points and weights on [0, 1]."""
    points, weights = np.polynomial.legendre.leggauss(count)
    return (points + 1) / 2, weights / 2


@functools.cache
def _cell_integrals(order: int) -> np.ndarray:
    """The integral of a B-spline of ``order`` over each of its order + 1 cells."""
    points, weights = _gauss(order + 1)
    on_cell = _bsplines(points, order)  # (G, nodes): node j's B-spline on the cell [0, 1]
    return weights @ on_cell[:, ::-1]  # node j's integral over the cell is its cell order - j


def _over_corners(array: np.ndarray) -> np.ndarray:
    """The sum of ``array`` over each cell's 2^d corners, per cell (indexed by its lowest node)."""
    total = array
    for axis in range(array.ndim):
        low = [slice(None)] * array.ndim
        high = [slice(None)] * array.ndim
        low[axis], high[axis] = slice(None, -1), slice(1, None)
        total = total[tuple(low)] + total[tuple(high)]
    return total
