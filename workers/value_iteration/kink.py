"""The trapezoid rule's corrections at the send boundary: the kink of h
(``_kink_correction``) and the jump of the attempt count (``_JumpCorrection``), on the
crossings of the grid's edges (``_Crossings``)."""

from __future__ import annotations

import math

import numpy as np

from workers.value_iteration.rules import _KINK_RESOLVED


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
    return _kink_on(_Crossings(voi, smoothed, spacing))


def _kink_on(crossings: "_Crossings") -> np.ndarray:
    """``_kink_correction`` on ``crossings`` (their corrected edges perhaps fixed: ``edges``)."""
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
    if not axes:
        return np.zeros(values.size, dtype=bool), np.zeros(values.size)
    isolated = voi < 0
    for axis in axes:  # a node on a face has no neighbour beyond it
        inner, ahead, behind = ([slice(None)] * voi.ndim for _ in range(3))
        inner[axis], ahead[axis], behind[axis] = slice(1, -1), slice(2, None), slice(None, -2)
        neighbours = np.zeros(voi.shape, dtype=bool)
        neighbours[tuple(inner)] = (voi[tuple(ahead)] >= 0) & (voi[tuple(behind)] >= 0)
        isolated &= neighbours
    isolated = isolated.ravel()
    delta = np.zeros(values.size)
    if not isolated.any():
        return isolated, delta
    k = len(axes)
    nodes = np.flatnonzero(isolated)
    v0 = values[nodes]
    # the semi-axes over the cell's widths: r_a / s_a = sqrt(-2 v0 / (c_a s_a^2)), c_a the second
    # difference at the node (only the isolated nodes': on 37^4 nodes the whole grid's took 0.3 s)
    relative = np.ones(v0.size)
    for axis in axes:
        stride = math.prod(voi.shape[axis + 1:])
        step = 1.0 if spacing is None else spacing[axis]
        curvature = (values[nodes + stride] + values[nodes - stride] - 2 * v0) / step**2
        relative *= np.sqrt(-2 * v0 / (curvature * step**2))
    ball = math.pi ** (k / 2) / math.gamma(k / 2 + 1)  # the unit ball's volume
    delta[isolated] = v0 * (2 / (k + 2) * ball * relative - 1)
    return isolated, delta


def _cubic_root(values: np.ndarray, left: np.ndarray) -> np.ndarray:
    """On each edge left .. left + 1 of a 1-D array of node ``values`` (4 or more, finite
    around the edges) that they cross 0 on, the root of the cubic through the four nearest
    nodes, as its fraction of the edge (``_Crossings``' Newton's method from the linear root,
    bit for bit). In Python floats: a 1-D VoI crosses 0 on a few edges, where numpy's
    overhead on arrays of two was most of the time."""
    fractions = []
    for edge in left.tolist():
        low = edge - min(max(edge - 1, 0), values.size - 4)  # the edge's place among the cubic's nodes
        p0, p1, p2, p3 = values[edge - low:edge - low + 4].tolist()
        d1, d2, d3 = p1 - p0, (p2 - 2 * p1 + p0) / 2, (p3 - 3 * p2 + 3 * p1 - p0) / 6
        x = low + values[edge] / (values[edge] - values[edge + 1])
        for _ in range(2):
            slope = d1 + (2 * x - 1) * d2 + (3 * x * x - 6 * x + 2) * d3
            value = p0 + x * d1 + x * (x - 1) * d2 + x * (x - 1) * (x - 2) * d3
            x = min(max(x - value / (slope if slope != 0 else 1.0), low), low + 1)
        fractions.append(x - low)
    return np.asarray(fractions, dtype=float)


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

    edges : ndarray of int
        The corrected crossings' edges, ``left * ndim + axis``.

    ``edges`` given (``_iterate``'s, once the corrected crossings cycle): the crossings
    corrected are those of these edges, whatever ``_KINK_RESOLVED`` says (an isolated
    waiting node's edges excepted).

    ``roots`` (the attempt rate's): (points, axes), the send boundary's points on every
    crossed edge of every axis (``_boundary_points``: the spline VoI's roots, in its
    order) and the nodes' coordinates; the crossings are then placed there, not at the
    cubic's roots. The jump's correction is first order in where the jump falls (the
    kink's second): on the paper's plant at theta 1 and 0.39 sd the cubic's roots, up to
    1.8e-3 of a cell off, put the rate -1.5e-4 off a grid twice as fine, the spline's
    -2.4e-5 (measured).
    """

    def __init__(self, voi: np.ndarray, smoothed: tuple, spacing: tuple | None, roots: tuple | None = None,
                 edges: np.ndarray | None = None):
        values = voi.ravel()
        self.shape, self.size = voi.shape, values.size
        if voi.ndim == 1 and smoothed[0] and roots is None:
            self._along_a_line(values, spacing, edges)
            return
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
        if voi.ndim == 1:  # a few crossings: the same steps in Python floats
            x = low + _cubic_root(values, left)
        else:
            x = low + v_left / (v_left - v_right)
            for _ in range(2):  # Newton's method from the linear root (quadratic convergence)
                slope = d1 + (2 * x - 1) * d2 + (3 * x * x - 6 * x + 2) * d3
                value = p0 + x * d1 + x * (x - 1) * d2 + x * (x - 1) * (x - 2) * d3
                x = np.clip(x - value / np.where(slope == 0, 1.0, slope), low, low + 1)
        if roots is not None:
            x = low + _root_fractions(voi, axes, roots, left, position, crossed_axis)
        slope = d1 + (2 * x - 1) * d2 + (3 * x * x - 6 * x + 2) * d3
        curvature = 2 * d2 + (6 * x - 6) * d3
        # The expansion needs the kink resolved: a root that the cubic places well, in a
        # region at least about a node wide (curvature / slope is 1 / its half-width).
        resolved = np.abs(curvature) <= _KINK_RESOLVED * np.abs(slope)
        ids = left * voi.ndim + crossed_axis
        if edges is not None:
            resolved = np.isin(ids, edges)
        # an isolated waiting node's edges are corrected by its region's integral instead
        isolated, isolated_delta = _isolated_correction(voi, axes, spacing)
        resolved &= ~(isolated[left] | isolated[left + stride])
        left, stride, low, first, x, slope, curvature, crossed_axis, self.edges = (
            a[resolved] for a in (left, stride, low, first, x, slope, curvature, crossed_axis, ids))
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

    def _along_a_line(self, values: np.ndarray, spacing: tuple | None, edges: np.ndarray | None):
        """The same geometry in 1-D, in Python floats, bit for bit: a 1-D VoI crosses 0 on a
        few edges, where numpy's overhead on arrays of two was most of the set-up (two of
        them a solve at tol 1e-4 took a seventh of it)."""
        waiting = values < 0
        crossed = np.flatnonzero(waiting[1:] != waiting[:-1]).tolist()
        voi, size = values.tolist(), values.size
        step = 1.0 if spacing is None else spacing[0]
        # an isolated waiting node (both its edges crossed): its region's integral (``_isolated_correction``)
        isolated = [node for node in crossed if node - 1 in crossed and voi[node] < 0]
        self.isolated_delta = np.zeros(size)
        self.isolated_share = np.zeros(size)
        ball = math.pi ** 0.5 / math.gamma(1.5)
        for node in isolated:
            v0 = voi[node]
            curvature = (voi[node + 1] + voi[node - 1] - 2 * v0) / step**2
            self.isolated_delta[node] = delta = v0 * (2 / 3 * ball * math.sqrt(-2 * v0 / (curvature * step**2)) - 1)
            self.isolated_share[node] = delta / v0
        kept = []  # (left, low, x, slope, curvature) of the corrected crossings
        for left, fraction in zip(crossed, _cubic_root(values, np.asarray(crossed, dtype=int)).tolist()):
            low = left - min(max(left - 1, 0), size - 4)
            p0, p1, p2, p3 = voi[left - low:left - low + 4]
            d1, d2, d3 = p1 - p0, (p2 - 2 * p1 + p0) / 2, (p3 - 3 * p2 + 3 * p1 - p0) / 6
            x = low + fraction
            slope = d1 + (2 * x - 1) * d2 + (3 * x * x - 6 * x + 2) * d3
            curvature = 2 * d2 + (6 * x - 6) * d3
            resolved = abs(curvature) <= _KINK_RESOLVED * abs(slope) if edges is None else left in edges
            if resolved and left not in isolated and left + 1 not in isolated:
                kept.append((left, low, x, slope, curvature))
        left, low, x, slope, curvature = (np.array(column, dtype=float) for column in zip(*kept)) if kept else \
            (np.zeros(0) for _ in range(5))
        self.left = self.edges = left.astype(int)
        self.stride = np.ones(left.size, dtype=int)
        self.first, self.x, self.t = self.left - low.astype(int), x, x - low
        self.slope, self.curvature = slope, curvature
        own = slope / step
        share = np.ones(left.size) if spacing is None else own**2 / np.where(own**2 > 0, own**2, 1.0)
        self.sign = np.where(waiting[self.left], 1.0, -1.0) * share

    def on_nodes(self, weight: np.ndarray, right_value: np.ndarray) -> np.ndarray:
        """Node values: ``weight - right_value`` at each crossing's left node and
        ``right_value`` at its right one (edges of different axes may share a node)."""
        delta = np.bincount(self.left, weight - right_value, minlength=self.size)
        delta += np.bincount(self.left + self.stride, right_value, minlength=self.size)
        return delta.reshape(self.shape)


def _root_fractions(voi: np.ndarray, axes: list, roots: tuple, left: np.ndarray, position: np.ndarray,
                    crossed_axis: np.ndarray) -> np.ndarray:
    """Each crossed edge's boundary point (``roots``: points on the crossed edges of every
    axis, axis by axis and in C order within one, and the nodes' coordinates) as its
    fraction of the edge from its left node; ``left``, ``position`` and ``crossed_axis``
    those of the smoothed ``axes``' edges, in the same order."""
    points, coordinates = roots
    waiting = voi < 0
    counts = [int(np.count_nonzero(np.diff(waiting, axis=axis))) for axis in range(voi.ndim)]
    starts = np.concatenate([[0], np.cumsum(counts)])
    fractions = np.empty(left.size)
    for axis in axes:
        mine = np.flatnonzero(crossed_axis == axis)
        nodes = np.asarray(coordinates[axis], dtype=float)
        found = points[starts[axis]:starts[axis] + counts[axis], axis]
        step = nodes[position[mine] + 1] - nodes[position[mine]]
        fractions[mine] = np.clip((found - nodes[position[mine]]) / step, 0.0, 1.0)
    return fractions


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
    if len(axes) == 1:  # the gradient is ``own``: the loop's sum, without its differences
        squares = own**2
    else:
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
