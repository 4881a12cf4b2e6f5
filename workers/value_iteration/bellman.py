"""The Bellman operator on one box (``_Operator``), matrix-free, and its transpose (the
stationary pass)."""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import ndimage

from workers.grid_maps import (BlockInterpolation, CorrelatedSmoothing, SeparableExpectation, along_axis,
                               interpolation_matrix, prefilter_adjoint)
from workers.value_iteration.coordinates import _Coordinates
from workers.value_iteration.fixed_point import affine_fixed_point
from workers.value_iteration.grid import _format_box, _format_bytes, _out_center, memory_estimate
from workers.value_iteration.rules import _DENSE_ENTRIES, _DENSE_NODES, _KERNEL_REACH
from workers.value_iteration.solution import GridTooLargeError, voi_of_waiting


def _folded(matrix: np.ndarray, nodes: int) -> np.ndarray:
    """``matrix``'s last axis, over a centred grid's ``nodes``, onto the first half of them:
    entry j and its mirror image nodes - 1 - j summed, the centre's once (the map of a
    symmetric array from its first half)."""
    half = (nodes + 1) // 2
    result = matrix[..., :half].copy()
    result[..., :half - 1] += matrix[..., nodes - 1:half - 1:-1]
    return result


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
        # F(0) (the output at z = 0), from the same weights, by node: the kernel on the nodes
        # within its reach of the centre
        centre = (nodes - 1) // 2
        self.at_zero = np.zeros(nodes)
        reached = self.kernel[max(reach - centre, 0):reach + nodes - centre]
        self.at_zero[max(centre - reach, 0):centre + reach + 1] = reached
        # A small axis is faster as a dense matrix product than as an FFT.
        self.dense = None
        if nodes * outputs <= _DENSE_ENTRIES and nodes <= _DENSE_NODES:
            # weights[j, k] = kernel[j + shift - k] (0 beyond it): windows of the kernel padded
            # with zeros, not an index array of the matrix's size (a fifth of a 1-D grid's set-up)
            first = max(nodes - 1 - self.shift, 0)  # the kernel's place in the padded array
            start = first + self.shift - (nodes - 1)  # the window of output 0
            padded = np.zeros(max(first + 2 * reach + 1, start + outputs + nodes - 1))
            padded[first:first + 2 * reach + 1] = self.kernel
            weights = sliding_window_view(padded, nodes)[start:start + outputs, ::-1]
            # both grids are centred and the kernel symmetric: column nodes - 1 - k is column k
            # reversed, so only half of the columns are filtered (the filter was most of the set-up)
            half = (nodes + 1) // 2
            left = ndimage.spline_filter1d(weights[:, :half], order=3, axis=0, mode="mirror")
            self.dense = np.concatenate([left, left[::-1, nodes - 1 - half::-1]], axis=1)

    @functools.cached_property
    def dense_T(self) -> np.ndarray:
        """The dense matrix's transpose, contiguous (for ``adjoint``; a 1-D operator never asks)."""
        return self.dense.T.copy()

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
        # the spline's valid range: its 4 x ... x 4 support inside the output grid
        self._last_valid = np.asarray(self.out_shape, dtype=float)[:, None] - 3
        layout = dict(blocks=coordinates.blocks, correlated=coordinates.correlated, triangular=coordinates.triangular)
        need = memory_estimate(self.shape, self.out_shape, self.spacing, krylov=False, **layout)
        if need > max_memory:
            nodes = " x ".join(str(k) for k in self.shape)
            raise GridTooLargeError(
                f"a grid of {nodes} = {math.prod(self.shape):,} points (a box of "
                f"{_format_box(self.half_width)} sd of xi) needs about {_format_bytes(need)}, "
                f"over the limit of {_format_bytes(max_memory)}"
            )
        # whether a fixed law's chain is solved by GMRES (its vectors fit too), or stepped only
        self.krylov = memory_estimate(self.shape, self.out_shape, self.spacing, **layout) <= max_memory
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
        mesh = self.axes[0][None, :] if n == 1 else np.stack(np.meshgrid(*self.axes, indexing="ij")).reshape(n, -1)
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
        self.blocks = self.expectation = self._expected = None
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
        elif n == 1 and self.maps[0].dense is not None:
            # 1-D: the interpolation at Az as its 4 weights a node (4 gathers, not a sparse
            # matrix), and with the smoothing one matrix from h on the first half of the nodes
            # to E h there (``expected_h_from``; h is symmetric): a sparse matrix's set-up and
            # products were a third of a 1-D solve at tol 1e-4
            self.interpolation = None
            positions = self._positions(A_white @ mesh[:, :self.half])[0]
            self._base = np.floor(positions).astype(int) - 1
            # the cubic B-spline at the 4 nodes around each position, from its fraction f of a
            # cell: ``cubic_bspline``'s own branches (bit for bit), without its np.where on each
            f = positions - np.floor(positions)
            g = 1.0 - f
            self._weights = [g**3 / 6, 2 / 3 - f**2 + f**3 / 2,
                             np.where(f > 0, 2 / 3 - g**2 + g**3 / 2, 1 / 6), f**3 / 6]  # on a node: B(1)
            dense = _folded(self.maps[0].dense, self.shape[0])
            self._expected = sum(weight[:, None] * dense[self._base + k] for k, weight in enumerate(self._weights))
        else:
            self.interpolation = interpolation_matrix(self._positions(A_white @ mesh[:, :self.half]),
                                                      self.out_shape)
            self.interpolation_T = self.interpolation.T
            # the row of the centre node, read off the CSR arrays (indexing a sparse row was
            # a fifth of a small grid's set-up)
            start, stop = self.interpolation.indptr[self.half - 1:self.half + 1]
            self._centre_row = np.zeros(self.interpolation.shape[1])
            np.add.at(self._centre_row, self.interpolation.indices[start:stop], self.interpolation.data[start:stop])
        # For points e off the grid: output-grid positions straight from e.
        self._e_to_positions = (A_white / np.asarray(self.spacing)[:, None]) @ self.T_inv
        self._e_to_moved = A_white @ self.T_inv
        self._position_offset = np.asarray(self.out_center, dtype=float)[:, None]
        # the axes whose output grid ends where F = h_out (``_out_center``): beyond, it is read at the edge
        reach = np.abs(A_white) @ np.asarray(self.half_width)
        self._constant_beyond = (reach > np.asarray(self.half_width) + coordinates.kernel_reach)[:, None]
        self._bound = np.asarray(self.half_width)[:, None] * (1 + 1e-12)

    def _positions(self, z: np.ndarray) -> np.ndarray:
        """Fractional output-grid indices of whitened points z, shape (n, count), kept on
        the spline's support (beyond it F = h_out: ``_out_center``)."""
        spacing = np.asarray(self.spacing)[:, None]
        positions = z / spacing + np.asarray(self.out_center)[:, None]
        # minimum and maximum, not np.clip: the same values, at a fraction of its overhead
        return np.minimum(np.maximum(positions, 1.0), self._last_valid)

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
        if self._expected is not None:  # 1-D: its 4 weights a node, in the sparse product's order
            half = sum(weight * coefficients[self._base + k] for k, weight in enumerate(self._weights))
        else:
            half = self.interpolation @ coefficients.ravel()
        values = np.concatenate([half, half[-2::-1]]).reshape(self.shape)
        return values if self.tail is None else values + self.tail_moved

    def expected_h_from(self, h: np.ndarray, h_out: float, symmetric: bool = False) -> np.ndarray:
        """``expected_h_on_grid(coefficients(h, h_out))``, in one pass where the maps allow
        (``grid_maps.SeparableExpectation``: the spline of a constant is that constant).

        ``symmetric``: h(-z) = h(z), as the solver's iterates are (docs/model.md section 4):
        the block maps then run on half of the nodes (``SeparableExpectation.values``)."""
        if self._expected is not None:  # 1-D: one matrix (the spline of h_out is h_out)
            array = h[:self.half] - h_out if self.tail is None else h[:self.half] - h_out - self.tail_nodes[:self.half]
            half = h_out + self._expected @ array
            values = np.concatenate([half, half[-2::-1]])
            return values if self.tail is None else values + self.tail_moved
        if self.expectation is None:
            return self.expected_h_on_grid(self.coefficients(h, h_out))
        array = h - h_out if self.tail is None else h - h_out - self.tail_nodes
        values = h_out + self.expectation.values(array, symmetric)
        return values if self.tail is None else values + self.tail_moved

    def symmetric_maps(self) -> tuple | None:
        """1-D (``_expected``): ``expected_h_at_zero`` and ``expected_h_from`` of a symmetric v
        as matrices on x = (v on the first half of the nodes, v_out): (r, R) with
        expected_h_at_zero(v, v_out) = r @ x and expected_h_from(v, v_out) = R @ x on the first
        half of the nodes, but for the tail's terms with losses (constants, which cancel in the
        attempt rate's map: ``solver._solved_rate``). None elsewhere."""
        if self._expected is None:
            return None
        at_zero = self.at_zero[0]
        restart = np.append(_folded(at_zero, self.shape[0]), 1.0 - at_zero.sum())
        moved = np.hstack([self._expected, 1.0 - self._expected.sum(axis=1, keepdims=True)])
        return restart, moved

    @functools.cached_property
    def _landing(self) -> np.ndarray:
        """1-D (``_expected``): where a symmetric mass on the first half of the nodes lands
        there, (half, half): node i's with its mirror image's, the centre's alone (the
        transpose of ``_expected``, but for the centre: its column is reached from both
        sides, and its mass has no mirror image)."""
        landing = self._expected.copy()
        landing[:, -1] *= 2
        landing[-1] /= 2
        return landing

    def _expected_adjoint(self, mass: np.ndarray, symmetric: bool = False) -> np.ndarray:
        """The transpose of ``expected_h_from`` (its part linear in h): where the mass on
        the nodes moves (``symmetric`` as there, for a symmetric ``mass``)."""
        if self.expectation is not None:
            return self.expectation.adjoint(mass, symmetric)
        if self._expected is not None:  # 1-D: the mass on the first half of the nodes, mirrored
            landed = mass[:self.half] @ self._landing
            return np.concatenate([landed, landed[-2::-1]])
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

    def sends(self, coefficients: np.ndarray, e: np.ndarray, theta: float, J: float) -> np.ndarray:
        """Whether the law sends at points e of shape (..., n): VoI(e) >= 0, and always outside the box."""
        inside, voi = self.inside_and_voi(coefficients, e, theta, J)
        with np.errstate(invalid="ignore"):
            return ~inside | (voi >= 0)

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
        voi = voi_of_waiting(quad + self._spline_at(coefficients, columns), theta, J, self.coordinates.loss)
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
        voi = voi_of_waiting(quad + expected, theta, J, coordinates.loss)
        return inside, np.where(inside, voi, np.nan)

    def _spline_at(self, coefficients: np.ndarray, columns: np.ndarray) -> np.ndarray:
        """F(Ae) at the points e that are the columns of ``columns`` (n, count)."""
        positions = self._e_to_positions @ columns + self._position_offset
        within = (positions >= 1) & (positions <= self._last_valid)
        valid = np.all(within, axis=0) | np.any(~within & self._constant_beyond, axis=0)
        positions = np.minimum(np.maximum(positions, 1.0), self._last_valid)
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
        each node's cell that sends) a node's mass is split by it instead. The stationary
        law is the fixed point of that (affine) step, solved from ``start`` (mass on the
        nodes, the rest out of the box), or from the restart law, until a step changes the
        mass by less than ``tol`` (in L1), within ``iterations`` steps
        (``affine_fixed_point``); in 1-D it is solved directly instead (``_solved_stationary``:
        ``iterations``, ``tol`` and ``start`` unused). It is kept in ``stationary``, and its
        attempt rate in ``rate``.
        """
        restart = self.restart
        waiting = ~send
        loss = self.coordinates.loss
        if self._expected is not None:  # 1-D: solved directly
            moving = np.where(waiting, 1.0, loss) if share is None else 1.0 - (1.0 - loss) * share
            return self._keep_stationary(self._solved_stationary(moving), send, share)

        def step(flat: np.ndarray) -> np.ndarray:  # one step of the chain, on the nodes' mass
            mass = flat.reshape(self.shape)
            out = 1.0 - mass.sum()
            if share is not None:
                moving = mass * (1.0 - (1.0 - loss) * share)
                restarting = mass.sum() - moving.sum() + (1.0 - loss) * out
            elif loss:
                moving = np.where(waiting, mass, loss * mass)
                restarting = mass.sum() - moving.sum() + (1.0 - loss) * out
            else:
                moving = np.where(waiting, mass, 0.0)
                restarting = mass.sum() - moving.sum() + out
            return (restarting * restart + self._expected_adjoint(moving, symmetric=True)).ravel()

        def goal(flat: np.ndarray, stepped: np.ndarray) -> tuple:
            change = stepped - flat  # and the out-of-box state's, -change.sum()
            # the L1 change is at most 2 sqrt(nodes) times its 2-norm
            return np.abs(change).sum() + abs(change.sum()) < tol, tol / (2 * math.sqrt(flat.size))

        mass = restart.copy() if start is None else start
        stepped, _, _ = affine_fixed_point(step, mass.ravel(), goal, iterations, krylov=self.krylov)
        return self._keep_stationary(stepped.reshape(self.shape), send, share)

    def _keep_stationary(self, mass: np.ndarray, send: np.ndarray, share: np.ndarray | None) -> float:
        """``stationary_out_mass``'s end: the stationary law on the nodes kept, with its attempt
        rate; the mass out of the box returned."""
        out = 1.0 - mass.sum()
        self.stationary = mass
        sending = mass[send].sum() if share is None else (mass * share).sum()
        self.rate = float(sending) + max(out, 0.0)
        return max(out, 0.0)

    def _solved_stationary(self, moving: np.ndarray) -> np.ndarray:
        """1-D (``_expected``): the stationary law on the nodes, the fixed point of
        ``stationary_out_mass``'s step, solved directly on the symmetric mass's first half of
        the nodes (every node there but the centre stands for itself and its mirror image).
        ``moving``: the share of each node's mass that moves to Az + xi (the rest, and 1 - loss
        of the mass out of the box, restarts at xi). Exact to rounding, where the iteration
        stops at an L1 step of 1e-9."""
        half, loss = self.half, self.coordinates.loss
        counted = np.full(half, 2.0)
        counted[-1] = 1.0
        restart = self.restart[:half]
        # y = restart ((1 - loss) + sum (loss - moving) m) + _landing' (moving y), m the whole mass
        system = np.eye(half) - np.outer(restart, counted * (loss - moving[:half])) - self._landing.T * moving[:half]
        mass = np.linalg.solve(system, (1.0 - loss) * restart)
        return np.concatenate([mass, mass[-2::-1]])
