"""The send boundary VoI = 0: its points on the grid's edges (``_boundary_points``) and the
extremes of e'We on it (``_boundary_eta``)."""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from workers.value_iteration.bellman import _Operator
from workers.value_iteration.kink import _cubic_root
from workers.value_iteration.solution import voi_of_waiting


def _boundary_points(op: _Operator, coefficients: np.ndarray, voi: np.ndarray, theta: float, J: float):
    """Points z of the send boundary VoI = 0, shape (count, d); count = 0 when none.

    The boundary crosses every grid edge whose two nodes disagree on sending. On each
    such edge the root of the (spline) VoI is found by false position, so the points
    are on the interpolated boundary, not at the nodes next to it.
    """
    if voi.ndim == 1:
        return _line_crossings(op.axes[0], voi, _line_voi(op, coefficients, theta, J))
    return _crossings(op.axes, voi, _voi_function(op, coefficients, theta, J))


def _voi_function(op: _Operator, coefficients: np.ndarray, theta: float, J: float):
    """VoI at points z of shape (count, d), from the spline of E h."""
    weight = op.coordinates.weight_white

    def voi_at(z):
        moved = op.coordinates.A_white @ z.T
        expected = ndimage.map_coordinates(coefficients, op._positions(moved), order=3, prefilter=False,
                                           mode="mirror")
        if op.tail is not None:
            expected = expected + op.tail_expected(moved)
        return voi_of_waiting(np.einsum("qi,ij,qj->q", z, weight, z) + expected, theta, J, op.coordinates.loss)

    return voi_at


def _line_voi(op: _Operator, coefficients: np.ndarray, theta: float, J: float):
    """``_voi_function`` in 1-D, at one point z (a float), in Python floats: the spline's
    four weights as ``_Operator``'s (to rounding the same values as ``map_coordinates``'),
    a handful of evaluations a solve, where numpy's overhead on arrays of one was most of
    the boundary's cost."""
    coordinates = op.coordinates
    a, weight, spacing = float(coordinates.A_white[0, 0]), float(coordinates.weight_white[0, 0]), op.spacing[0]
    center, last = float(op.out_center[0]), float(op._last_valid[0, 0])
    tail = None if op.tail is None else (float(op.tail[0, 0]), op.tail_noise)
    values = coefficients.tolist()
    keep = 1.0 - coordinates.loss

    def voi_at(z: float) -> float:
        moved = a * z
        position = min(max(moved / spacing + center, 1.0), last)
        base = math.floor(position)
        f = position - base
        g = 1.0 - f
        c0, c1, c2, c3 = values[base - 1:base + 3]
        expected = (g**3 / 6 * c0 + (2 / 3 - f**2 + f**3 / 2) * c1
                    + (2 / 3 - g**2 + g**3 / 2 if f > 0 else 1 / 6) * c2 + f**3 / 6 * c3)
        if tail is not None:
            expected += tail[0] * moved * moved + tail[1]
        return keep * (z * weight * z + expected) - theta - keep * J

    return voi_at


def _line_crossings(z: np.ndarray, voi: np.ndarray, voi_at) -> np.ndarray:
    """``_crossings`` in 1-D, with ``voi_at`` at one point (``_line_voi``): each root by
    ``_roots``' Illinois false position in Python floats, from the root of the cubic through
    the four nearest nodes (3 or 4 evaluations, not 5 to 7 from the edge's linear root).
    Shape (count, 1)."""
    low_voi, high_voi = voi[:-1], voi[1:]
    left = np.flatnonzero(((low_voi >= 0) != (high_voi >= 0)) & np.isfinite(low_voi) & np.isfinite(high_voi))
    if not left.size:
        return np.empty((0, 1))
    nodes, values = z.tolist(), voi.tolist()
    starts = _cubic_root(voi, left).tolist() if voi.size >= 4 else [None] * left.size
    scale = max(abs(values[edge]) for edges in (left, left + 1) for edge in edges.tolist())
    roots = []
    for edge, start in zip(left.tolist(), starts):
        z_low, z_high, v_low, v_high = nodes[edge], nodes[edge + 1], values[edge], values[edge + 1]
        point = None if start is None else z_low + start * (z_high - z_low)
        kept = 0  # +1 (-1): the last step kept the high (low) end
        for _ in range(30):
            if point is None:
                point = z_low + v_low / (v_low - v_high) * (z_high - z_low)
            v = voi_at(point)
            if (v >= 0) == (v_low >= 0):  # the point replaces the low end; a high end kept twice is halved
                v_high = v_high / 2 if kept > 0 else v_high
                z_low, v_low, kept = point, v, 1
            else:
                v_low = v_low / 2 if kept < 0 else v_low
                z_high, v_high, kept = point, v, -1
            point = None
            if abs(v) <= 1e-13 * scale:
                break
        roots.append(z_low + v_low / (v_low - v_high) * (z_high - z_low))
    return np.asarray(roots)[:, None]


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
    return _roots(np.concatenate(lows), np.concatenate(highs), np.concatenate(low_voi), np.concatenate(high_voi),
                  voi_at)


def _roots(z_low: np.ndarray, z_high: np.ndarray, v_low: np.ndarray, v_high: np.ndarray, voi_at,
           scale: float | None = None, start: np.ndarray | None = None) -> np.ndarray:
    """The roots of ``voi_at`` on the segments z_low .. z_high (shape (count, d)), whose
    ends' values ``v_low`` and ``v_high`` differ in sign: Illinois false position,
    superlinear on a smooth VoI, until |VoI| <= 1e-13 ``scale`` (by default the largest
    |VoI| at the ends), its first point ``start`` if given (on the segments, near the
    roots), else the linear root. Shape (count, d)."""
    if not len(v_low):
        return z_low
    scale = max(np.abs(v_low).max(), np.abs(v_high).max()) if scale is None else scale
    z_low, z_high, v_low, v_high = z_low.copy(), z_high.copy(), v_low.copy(), v_high.copy()
    kept = np.zeros(len(v_low))  # +1 (-1): the last step kept the high (low) end
    active = np.arange(len(v_low))  # the segments whose last point missed the tolerance
    for iteration in range(30):
        a, b = v_low[active], v_high[active]
        if iteration == 0 and start is not None:
            z = start
        else:
            z = z_low[active] + (a / (a - b))[:, None] * (z_high[active] - z_low[active])
        v = voi_at(z)
        same = (v >= 0) == (a >= 0)  # z replaces the low end
        # The end kept twice in a row has its value halved, so that it moves too.
        b = np.where(same & (kept[active] > 0), b / 2, b)
        a = np.where(~same & (kept[active] < 0), a / 2, a)
        z_low[active] = np.where(same[:, None], z, z_low[active])
        z_high[active] = np.where(same[:, None], z_high[active], z)
        v_low[active], v_high[active] = np.where(same, v, a), np.where(same, b, v)
        kept[active] = np.where(same, 1.0, -1.0)
        active = active[np.abs(v) > 1e-13 * scale]
        if not active.size:
            break
    t = v_low / (v_low - v_high)
    return z_low + t[:, None] * (z_high - z_low)


def _boundary_eta(op: _Operator, coefficients: np.ndarray, theta: float, J: float, boundary: np.ndarray):
    """(min, max) of e'We on the send boundary; NaN when it does not cross the box.

    From the boundary's crossings of the grid's edges; then each extreme is sought
    again on a lattice 8 times finer than the grid, one spacing either side of it:
    grid edges sample the boundary only every spacing, so the extremes of e'We along
    it would be missed by up to about 1e-3 of eta (J* needs no finer grid there). In 1-D
    the boundary is the crossings themselves.
    """
    if not len(boundary):
        return math.nan, math.nan
    weight = op.coordinates.weight_white
    voi_at = _voi_function(op, coefficients, theta, J)

    def eta(z):
        return np.einsum("qi,ij,qj->q", z, weight, z)

    values = eta(boundary)
    if boundary.shape[1] == 1:  # the boundary is its points, roots of the spline's VoI already: nothing between
        return float(values.min()), float(values.max())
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
