"""The linear maps of the value-iteration grid that do not depend on the plant's size:
cubic B-spline interpolation, and the four-state maps of docs/model.md section 10.

In 4-D a general cubic interpolation at Ae needs 4^4 = 256 weights a node. In
coordinates where A is block diagonal (``real_block_form``: its real eigenvectors, and
2 x 2 blocks for complex pairs) Ae acts block by block, so the interpolation is a
product of 1-D maps (4 weights a node) and 2-D maps (16): ``BlockInterpolation``. The
noise is in general correlated in those coordinates, so the Gaussian smoothing is one
convolution with the sampled correlated density, by FFT: ``CorrelatedSmoothing``. Where
it is not, the separable smoothing and the block maps go block by block
(``SeparableExpectation``). All keep the conventions of ``value_iteration._AxisMap``:
nodes and outputs are multiples of the spacing centred at 0, h is 0 beyond the nodes,
and the smoothing ends with the cubic-spline prefilter (mirror boundary).
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import contextvars
import functools
import itertools
import math
import os

import numpy as np
import scipy.fft
import scipy.sparse
from scipy import ndimage

__all__ = ["real_block_form", "triangular_form", "BlockInterpolation", "SeparableExpectation", "CorrelatedSmoothing",
           "correlated_lengths", "correlated_starts", "interpolation_matrix", "prefilter_adjoint", "along_axis", "linear_on",
           "SOLVE_THREADS", "solve_threads"]

SOLVE_THREADS: contextvars.ContextVar[int] = contextvars.ContextVar("SOLVE_THREADS", default=os.cpu_count() or 1)
"""Threads one solve uses: its FFTs' (``scipy.fft``'s ``workers``), and the parts of the
block maps' products run at once (``_symmetric``). Every core by default (a script's
``solve``, ``voi-sweep solve``), 1 in a sweep's Dask tasks, whose worker holds one core
(``solve_threads``). The transforms are the same, axis by axis, whatever the count, and the
products' parts the same rows and columns: the results agree to rounding."""


@contextlib.contextmanager
def solve_threads(count: int):
    """``SOLVE_THREADS`` set to ``count`` inside the block (this thread's context only)."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"solve_threads: a positive integer, got {count!r}")
    token = SOLVE_THREADS.set(count)
    try:
        yield
    finally:
        SOLVE_THREADS.reset(token)

_BLOCK_CONDITION = 1e6  # eigenvector bases worse conditioned than this are not used
_NARROWEST_NOISE = 0.35  # the least standard deviation of xi in block coordinates, in units of the marginal
# ones: narrower, the density sampled at AUTO_SPACING[4] = 0.5 has a mass off 1. Measured on a 2 x 2 correlation:
# 7e-9 off at 0.35, 1.3e-6 at 0.3, 0.42 at 0.1. The pendulum on a cart (eigenvalues 1 and 0.993) has 0.1 across
# its eigenvectors (its iteration, on a kernel of mass 1.34, did not finish), 0.96 with two planes; the batch
# reactor 0.44 with its eigenvectors
_PIVOT_RTOL = 1e-9  # a pivot of xi's elimination below this (relative) is 0: that axis carries no noise
_IMAGINARY_RTOL = 1e-9  # an eigenvalue with |imag| below this (relative) is real
_CORRELATED_REACH = 6.0  # marginal standard deviations per axis: the kernel's box (J* of the batch reactor
# at theta 0.1 agreed to 9 digits with 8, in 0.87 of the time)


def along_axis(matrix, array: np.ndarray, axis: int) -> np.ndarray:
    """``matrix`` (dense, or sparse) applied along ``axis`` of ``array``."""
    if isinstance(matrix, np.ndarray):
        if axis == array.ndim - 1:
            return array @ matrix.T
        # as (before, k, after), not with the axis moved: contiguous operands and result,
        # which the next axis's product reads faster (4 axes of 37 -> 57: 0.84 of the time)
        shape = array.shape
        result = matrix @ array.reshape(math.prod(shape[:axis]), shape[axis], -1)
        return result.reshape(shape[:axis] + (matrix.shape[0],) + shape[axis + 1:])
    # sparse: its rows contract the leading axis
    moved = np.moveaxis(array, axis, 0)
    result = matrix @ moved.reshape(moved.shape[0], -1)
    return np.moveaxis(result.reshape((matrix.shape[0],) + moved.shape[1:]), 0, axis)


def linear_on(axes, values: np.ndarray, new_axes) -> np.ndarray:
    """``values`` on the lattice of ``axes``, interpolated (multi)linearly at the lattice of
    ``new_axes``, 0 beyond ``axes``: one 1-D map per axis (2 weights a node), not 2^d
    weights a node at once."""
    if len(axes) == 1:  # np.interp: the same interpolation (to rounding), without a sparse matrix's set-up
        return np.interp(new_axes[0], axes[0], values, left=0.0, right=0.0)
    for axis, (old, new) in enumerate(zip(axes, new_axes)):
        cell = np.clip(np.searchsorted(old, new) - 1, 0, len(old) - 2)
        t = (new - old[cell]) / (old[cell + 1] - old[cell])
        inside = (new >= old[0]) & (new <= old[-1])
        weights = np.where(inside[:, None], np.stack([1.0 - t, t], axis=1), 0.0)
        columns = cell[:, None] + np.arange(2)
        matrix = scipy.sparse.csr_matrix((weights.ravel(), columns.ravel(), np.arange(0, 2 * len(new) + 1, 2)),
                                         shape=(len(new), len(old)))
        values = along_axis(matrix, values, axis)
    return values


def cubic_bspline(t: np.ndarray) -> np.ndarray:
    t = np.abs(t)
    return np.where(t < 1, 2 / 3 - t**2 + t**3 / 2, np.where(t < 2, (2 - t) ** 3 / 6, 0.0))


def interpolation_matrix(positions: np.ndarray, out_shape: tuple) -> scipy.sparse.csr_matrix:
    """Sparse B with (B c)[q] = the cubic B-spline with coefficients c at positions[:, q].

    ``positions`` are fractional indices into an array of ``out_shape``, at least two
    nodes inside it, so no boundary rule is needed.
    """
    n, count = positions.shape
    size = math.prod(out_shape)
    index_type = np.int32 if max(size, count) * 4**n < 2**31 else np.int64
    base = np.floor(positions).astype(index_type) - 1
    columns = np.zeros((count, 1), dtype=index_type)
    values = np.ones((count, 1))
    offsets = np.arange(4, dtype=index_type)
    for axis in range(n):
        index = base[axis][:, None] + offsets[None, :]
        weight = cubic_bspline(positions[axis][:, None] - index)
        columns = (columns[:, :, None] * index_type(out_shape[axis]) + index[:, None, :]).reshape(count, -1)
        values = (values[:, :, None] * weight[:, None, :]).reshape(count, -1)
    # Every row has 4^n entries, already in column order: the CSR arrays directly.
    row_starts = np.arange(0, columns.size + 1, columns.shape[1], dtype=index_type)
    return scipy.sparse.csr_matrix((values.ravel(), columns.ravel(), row_starts), shape=(count, size))


def prefilter_adjoint(array: np.ndarray, axis: int | None = None) -> np.ndarray:
    """The transpose of the cubic-spline prefilter (mirror boundary) along ``axis`` (all
    axes when None): D P D^-1 with D = diag(1/2, 1, ..., 1, 1/2), as D times the
    collocation matrix is symmetric (on all axes, D is the axes' D's product)."""
    axes = range(array.ndim) if axis is None else (axis,)
    scaled = np.array(array, dtype=float)
    for each in axes:
        scaled[(slice(None),) * each + ([0, -1],)] *= 2.0
    if axis is None:
        filtered = ndimage.spline_filter(scaled, order=3, mode="mirror")
    else:
        filtered = ndimage.spline_filter1d(scaled, order=3, axis=axis, mode="mirror")
    for each in axes:
        filtered[(slice(None),) * each + ([0, -1],)] *= 0.5
    return filtered


def real_block_form(A: np.ndarray, Xi: np.ndarray):
    """Coordinates e = T z in which A is block diagonal and xi has unit variance.

    T's columns are A's real eigenvectors (1 x 1 blocks) and, for a complex pair, the
    real and imaginary parts of its eigenvector (a 2 x 2 block), each block then
    whitened by the marginal covariance of xi on it: T^-1 Xi T^-T has identity blocks
    on the diagonal (the noise is correlated only across blocks), and T^-1 A T is block
    diagonal with the same blocks (a block's basis may change freely inside it).

    Where xi is narrower than ``_NARROWEST_NOISE`` in these coordinates (nearly equal
    eigenvalues leave nearly parallel eigenvectors, which the noise spans only together),
    the two real eigenvectors it is most correlated across become one 2 x 2 block,
    whitened in its turn, until it is wide enough.

    Returns
    -------
    (T, blocks), or None
        ``blocks`` is a tuple of tuples of consecutive axes (length 1 or 2). None when
        A is defective, its eigenvectors are too ill-conditioned to use, or xi stays too
        narrow.
    """
    eigen = _eigen_basis(A)
    if eigen is None:
        return None
    basis, groups = eigen
    while True:
        T, blocks = _whitened_blocks(basis, groups, Xi)
        inverse = np.linalg.inv(T)
        noise = inverse @ Xi @ inverse.T
        if np.linalg.eigvalsh(noise)[0] >= _NARROWEST_NOISE**2:
            return T, blocks
        singles = [k for k, block in enumerate(blocks) if len(block) == 1]
        if len(singles) < 2:
            return None
        first, second = max(itertools.combinations(singles, 2),
                            key=lambda pair: abs(noise[blocks[pair[0]][0], blocks[pair[1]][0]]))
        merged = groups[first] + groups[second]
        groups = [merged if k == first else group for k, group in enumerate(groups) if k != second]


def _eigen_basis(A: np.ndarray):
    """(basis, groups): A's real eigenvectors, and the real and imaginary parts of a
    complex pair's, as columns; a group lists the columns of one block. None when A is
    defective or its eigenvectors are worse conditioned than ``_BLOCK_CONDITION``."""
    eigenvalues, vectors = np.linalg.eig(A)
    scale = max(float(np.abs(eigenvalues).max()), 1.0)
    columns, groups = [], []  # a group: the columns of one block
    for value, vector in zip(eigenvalues, vectors.T):
        if abs(value.imag) <= _IMAGINARY_RTOL * scale:
            groups.append([len(columns)])
            columns.append(vector.real / np.linalg.norm(vector.real))
        elif value.imag > 0:  # its conjugate's eigenvector gives the same plane
            groups.append([len(columns), len(columns) + 1])
            columns.extend([vector.real, vector.imag])
    if len(columns) != len(A):
        return None
    basis = np.column_stack(columns)
    if np.linalg.cond(basis) > _BLOCK_CONDITION:
        return None
    return basis, groups


def triangular_form(A: np.ndarray, Xi: np.ndarray, rank: int, gramian: np.ndarray):
    """Coordinates e = T z in which A is block lower triangular and xi, of rank r < d,
    lives on the first r axes, white there: for a singular Xi (docs/model.md section 4).

    From the eigenvector basis S of ``_eigen_basis`` (A block diagonal, xi correlated
    and singular), e = S L z with L unit lower triangular from xi's covariance
    S^-1 Xi S^-T = L D L' (elimination from the first axis): xi is then N(0, D), D
    diagonal with r nonzero pivots, and L^-1 (S^-1 A S) L is still block lower
    triangular with the same diagonal blocks. A noise axis is then whitened by its
    pivot, and an unsmoothed axis scaled by the spread of ``gramian`` (the d-step
    reachability Gramian) along it. Of the orders of A's blocks whose first r pivots
    carry the noise, the one whose noise axes the Gramian spreads least (so whose box
    has the fewest nodes) is kept.

    Returns
    -------
    (T, blocks), or None
        As ``real_block_form``; None when A is defective or ill-conditioned, or no order
        of its blocks puts the noise on the first r axes.
    """
    eigen = _eigen_basis(A)
    if eigen is None:
        return None
    basis, groups = eigen
    best, best_spread = None, math.inf
    for order in itertools.permutations(groups):
        ordered = basis[:, [column for group in order for column in group]]
        inverse = np.linalg.inv(ordered)
        residual = inverse @ Xi @ inverse.T
        lower, pivots = np.eye(len(A)), np.zeros(len(A))
        threshold = _PIVOT_RTOL * np.abs(np.diag(residual)).max()
        for k in range(len(A)):
            pivots[k] = residual[k, k]
            if pivots[k] <= threshold:  # no noise left along this axis
                pivots[k] = 0.0
                continue
            lower[k + 1:, k] = residual[k + 1:, k] / pivots[k]
            residual[k + 1:, k + 1:] -= np.outer(lower[k + 1:, k], residual[k, k + 1:])
        if np.count_nonzero(pivots[:rank]) < rank or np.count_nonzero(pivots) > rank:
            continue
        T = ordered @ lower
        T[:, :rank] *= np.sqrt(pivots[:rank])
        inverse = np.linalg.inv(T)
        spread = np.diag(inverse @ gramian @ inverse.T)
        T[:, rank:] *= np.sqrt(spread[rank:])
        if np.linalg.cond(T) > _BLOCK_CONDITION or np.prod(spread[:rank]) >= best_spread:
            continue
        start, blocks = 0, []
        for group in order:
            blocks.append(tuple(range(start, start + len(group))))
            start += len(group)
        best, best_spread = (T, tuple(blocks)), float(np.prod(spread[:rank]))
    return best


def _whitened_blocks(basis: np.ndarray, groups: list, Xi: np.ndarray):
    """(T, blocks): ``basis``'s columns in the order of ``groups``, each group's span
    whitened by the marginal covariance of xi on it, and its consecutive axes."""
    ordered = basis[:, [column for group in groups for column in group]]
    inverse = np.linalg.inv(ordered)
    noise = inverse @ Xi @ inverse.T
    T = ordered.copy()
    blocks, start = [], 0
    for group in groups:
        index = list(range(start, start + len(group)))
        values, vectors = np.linalg.eigh(noise[np.ix_(index, index)])
        T[:, index] = ordered[:, index] @ (vectors * np.sqrt(values)) @ vectors.T
        blocks.append(tuple(index))
        start += len(group)
    return T, tuple(blocks)


class BlockInterpolation:
    """F(Az) at every node z from F's spline coefficients on the output grid, for a
    block diagonal A: the product of one map per block (4 weights a node along a 1 x 1
    block's axis, 16 on a 2 x 2 block's plane), and its transpose.

    For a block lower triangular A (``triangular``: ``triangular_form``) a block's rows
    of Az also move with the axes before it, so its map, taken in the blocks' order,
    spans them too: from their nodes and its outputs to the nodes of them all (still 4
    or 16 weights a node). The cubic spline is the tensor product, so the maps in turn
    give it exactly, as they do for a block diagonal A.

    Parameters
    ----------
    A : ndarray, shape (d, d)
        Block diagonal (block lower triangular), with ``blocks``.
    blocks : tuple of tuple of int
    axes : tuple of ndarray
        The nodes per axis.
    spacing, out_center, out_shape : tuple
        The output grid: node o of axis i is at (o - out_center[i]) * spacing[i]. A node
        whose Az leaves it (less 1 output before, 2 after, the spline's support) is read
        at its edge, per block.
    triangular : bool
    """

    def __init__(self, A, blocks, axes, spacing, out_center, out_shape, triangular=False):
        # (first axis of the map, block, matrix, sizes of the axes first .. block's last after it)
        self.forward, self.backward = [], []
        for block in blocks:
            index = list(block)
            first = 0 if triangular else block[0]
            span = list(range(first, block[-1] + 1))
            nodes = np.stack(np.meshgrid(*(axes[i] for i in span), indexing="ij"), axis=0).reshape(len(span), -1)
            moved = A[np.ix_(index, span)] @ nodes
            del nodes
            positions = moved / np.asarray(spacing)[index, None] + np.asarray(out_center)[index, None]
            # the spline's support kept on the output grid (the operator's own nodes are inside it)
            positions = np.clip(positions, 1.0, np.asarray(out_shape, dtype=float)[index, None] - 3.0)
            block_out = tuple(out_shape[i] for i in index)
            matrix = interpolation_matrix(positions, block_out)
            before = tuple(len(axes[i]) for i in span[:len(span) - len(index)])
            if before:  # a row's column also names its node on the axes before the block
                prefix = np.arange(matrix.shape[0]) // math.prod(len(axes[i]) for i in index)
                columns = matrix.indices.astype(np.int64) + np.repeat(prefix * math.prod(block_out), 4 ** len(index))
                if columns.max() < 2**31:  # int32 indices: a third less memory
                    columns = columns.astype(np.int32)
                matrix = scipy.sparse.csr_matrix((matrix.data, columns, matrix.indptr),
                                                 shape=(matrix.shape[0], math.prod(before + block_out)))
            if len(span) == 1:  # a small dense matrix is faster than a sparse one
                matrix = matrix.toarray()
                transpose = matrix.T.copy()
            else:
                transpose = matrix.T.tocsr()
            self.forward.append((first, block, matrix, tuple(len(axes[i]) for i in span)))
            self.backward.append((first, block, transpose, before + block_out))

    @staticmethod
    def _apply(array: np.ndarray, steps) -> np.ndarray:
        for first, block, matrix, sizes in steps:
            last = block[-1]
            if first == last:
                array = along_axis(matrix, array, first)
                continue
            shape = array.shape  # the map's axes as one
            merged = array.reshape(shape[:first] + (math.prod(shape[first:last + 1]),) + shape[last + 1:])
            array = along_axis(matrix, merged, first).reshape(shape[:first] + sizes + shape[last + 1:])
        return array

    def values(self, coefficients: np.ndarray) -> np.ndarray:
        """F(Az) on the nodes, shape of the nodes."""
        return self._apply(coefficients, self.forward)

    def spread(self, mass: np.ndarray) -> np.ndarray:
        """The transpose of ``values``: where mass on the nodes lands on the output grid."""
        return self._apply(mass, self.backward[::-1])


class SeparableExpectation:
    """F(Az) at every node z straight from h on the nodes, for a separable smoothing (one
    dense matrix per axis, from h's nodes to F's spline coefficients on the output grid)
    and a block diagonal A (``BlockInterpolation``); and its transpose.

    A block's maps act on its own axes only, so its axes' smoothing is followed at once
    by its interpolation, and no array of the whole output grid is formed: a 1 x 1
    block's two maps are one k x k matrix, and a plane grows to the output grid on its
    two axes only.

    With a ``convolution`` (``CorrelatedSmoothing``) first, ``smoothing`` is the spline
    prefilter's matrix per axis instead, and it goes into the 1 x 1 blocks' maps: the
    batch reactor's iterations then need no prefilter pass (of 0.7 s an iteration, 0.2).

    Parameters
    ----------
    interpolation : BlockInterpolation
    smoothing : sequence of ndarray, shape (out_shape[i], shape[i]), or (out_shape[i],) * 2
    convolution : CorrelatedSmoothing, optional
    """

    def __init__(self, interpolation: BlockInterpolation, smoothing, convolution=None):
        self.convolution = convolution
        self.steps = []  # (block, its axes' matrices, its interpolation step and the transpose's)
        for step, back in zip(interpolation.forward, interpolation.backward):
            _, block, matrix, _ = step
            if len(block) == 1:
                self.steps.append((block, [matrix @ smoothing[block[0]]], None, None))
            else:
                self.steps.append((block, [smoothing[i] for i in block], step, back))

    def values(self, h: np.ndarray, symmetric: bool = False) -> np.ndarray:
        """F(Az) on the nodes for h on them (h taken as 0 beyond), shape of the nodes.

        ``symmetric``: h(-z) = h(z) (docs/model.md section 4), and so is F(Az): each map
        then runs on half of the nodes (``_symmetric``), and the result is symmetric exactly.
        """
        if self.convolution is not None:
            h = self.convolution.convolved(h)
        elif symmetric and len(self.steps) > 1:
            return _symmetric(h, len(self.steps[0][0]), functools.partial(self._forward, self.steps[:1]),
                              functools.partial(self._forward, self.steps[1:]), first_on_columns=True)
        return self._forward(self.steps, h)

    def adjoint(self, mass: np.ndarray, symmetric: bool = False) -> np.ndarray:
        """The transpose of ``values`` (``symmetric`` as there, for a symmetric ``mass``)."""
        if self.convolution is None and symmetric and len(self.steps) > 1:
            return _symmetric(mass, len(self.steps[0][0]), functools.partial(self._backward, self.steps[:1]),
                              functools.partial(self._backward, self.steps[1:]), first_on_columns=False)
        mass = self._backward(self.steps, mass)
        return mass if self.convolution is None else self.convolution.convolved_adjoint(mass)

    @staticmethod
    def _forward(steps, h: np.ndarray, shift: int = 0) -> np.ndarray:
        """The blocks' maps of ``steps`` on ``h``, whose axis a + ``shift`` is axis a of the nodes."""
        for block, matrices, step, _ in steps:
            for axis, matrix in zip(block, matrices):
                h = along_axis(matrix, h, axis + shift)
            if step is not None:
                h = BlockInterpolation._apply(h, [_shifted(step, shift)])
        return h

    @staticmethod
    def _backward(steps, mass: np.ndarray, shift: int = 0) -> np.ndarray:
        for block, matrices, _, back in steps:
            if back is not None:
                mass = BlockInterpolation._apply(mass, [_shifted(back, shift)])
            for axis, matrix in zip(block, matrices):
                mass = along_axis(matrix.T, mass, axis + shift)
        return mass


def _shifted(step, shift: int):
    first, block, matrix, sizes = step
    return first + shift, tuple(axis + shift for axis in block), matrix, sizes


def _symmetric(array: np.ndarray, leading: int, first, rest, first_on_columns: bool) -> np.ndarray:
    """``rest(first(array))`` (or ``first(rest(array))``) for a symmetric ``array``
    (x(-z) = x(z), on nodes centred at 0), with maps that keep the nodes and commute with
    z -> -z: ``first`` acts on the ``leading`` axes only, ``rest`` on the others, each
    called as ``map(x, shift)`` on an array x whose axis a + shift is axis a of the nodes.

    As a P x Q matrix (the leading axes' nodes by the others'), z -> -z reverses both
    indices, so a symmetric X is given by its first H = (Q + 1)/2 columns, or its first
    H1 = (P + 1)/2 rows. ``first`` runs on the columns [:H] and ``rest`` on the rows
    [:H1] (half the nodes each, against the whole grid: on the issue 26 plant's 37^4
    nodes, 0.55 of the time of the expectation), and the rest of each comes from the symmetry.
    The rows go to ``rest`` transposed (Q x H1: its axes leading, as ``first``'s are), so
    that no map transposes its operand (a plane's sparse map contracts leading axes):
    0.8 of the time of the rows as they lie, on those nodes.
    """
    shape = array.shape
    head, tail = shape[:leading], shape[leading:]
    P, Q = math.prod(head), math.prod(tail)
    H, H1 = (Q + 1) // 2, (P + 1) // 2
    threads = SOLVE_THREADS.get() if P * Q >= _THREADED_NODES else 1

    def on_columns(function, axes: tuple, shift: int, matrix: np.ndarray, write) -> None:
        """``function`` on the leading ``axes`` of ``matrix`` (their nodes by columns), in
        ``threads`` parts of its columns at once, each part's result (columns ``low`` to
        ``high``) given to ``write(low, high, result)`` in its thread."""
        def part(low, high):
            columns = np.ascontiguousarray(matrix[:, low:high]).reshape(axes + (high - low,))
            write(low, high, function(columns, shift).reshape(matrix.shape[0], -1))
        _in_parts(part, matrix.shape[1], threads)

    # Each writer takes the columns [low, high) of the first H of a symmetric P x Q matrix X
    # (P x w), or its rows [low, high) of the first H1, transposed (Q x w), and writes them
    # and their mirror images (column Q - 1 - c is column c reversed, row P - 1 - p row p)
    # where the next pass reads them, or into the result.
    def rows_from_columns(low: int, high: int, part: np.ndarray) -> None:
        """Into ``rows``: X's first H1 rows, transposed (Q x H1)."""
        rows[low:high] = part[:H1].T
        mirrored = min(high, H - 1)  # column H - 1 is its own mirror image
        if mirrored > low:
            rows[Q - mirrored:Q - low] = part[::-1][:H1, :mirrored - low][:, ::-1].T

    def columns_from_rows(low: int, high: int, part: np.ndarray) -> None:
        """Into ``left``: X's first H columns (P x H)."""
        left[low:high] = part[:H].T
        mirrored = min(high, H1 - 1)
        if mirrored > low:
            left[P - mirrored:P - low] = part[::-1][:H, :mirrored - low][:, ::-1].T

    def whole_from_rows(low: int, high: int, part: np.ndarray) -> None:
        whole[low:high] = part.T
        mirrored = min(high, H1 - 1)
        if mirrored > low:
            whole[P - mirrored:P - low] = part[::-1, :mirrored - low][:, ::-1].T

    def whole_from_columns(low: int, high: int, part: np.ndarray) -> None:
        whole[:, low:high] = part
        mirrored = min(high, H - 1)
        if mirrored > low:
            whole[:, Q - mirrored:Q - low] = part[::-1, :mirrored - low][:, ::-1]

    matrix = array.reshape(P, Q)
    whole = np.empty((P, Q))
    if first_on_columns:
        rows = np.empty((Q, H1))
        on_columns(first, head, 0, matrix[:, :H], rows_from_columns)
        on_columns(rest, tail, -leading, rows, whole_from_rows)
    else:
        left = np.empty((P, H))
        on_columns(rest, tail, -leading, matrix[:H1].T, columns_from_rows)
        on_columns(first, head, 0, left, whole_from_columns)
    return whole.reshape(shape)


_THREADED_NODES = 2**16  # a smaller grid's maps go on one thread (a thread's start and join cost more)
_POOLS: dict = {}


def _in_parts(part, size: int, threads: int) -> None:
    """``part(low, high)`` for ``threads`` consecutive ranges of 0 .. ``size``, on as many
    threads (numpy's and scipy.sparse's products and copies let go of the GIL)."""
    if threads <= 1 or size < 2 * threads:
        part(0, size)
        return
    cuts = np.linspace(0, size, threads + 1).round().astype(int)
    if threads not in _POOLS:
        _POOLS[threads] = concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="voi-sweep-maps")
    for done in [_POOLS[threads].submit(part, low, high) for low, high in zip(cuts[:-1], cuts[1:])]:
        done.result()  # a part's exception raised here


def correlated_lengths(shape, out_shape, spacing, deviations) -> tuple:
    """(reach, lengths) of ``CorrelatedSmoothing``: per axis, the kernel's reach in nodes
    (``_CORRELATED_REACH`` marginal standard deviations ``deviations``), and the length of
    the circular grid its convolution is done on.

    The length is decided from where the nodes and the outputs are placed on it
    (``correlated_starts``), on both sides of the convolution: both must fit whichever is
    wider (a contracting axis has fewer outputs than nodes, an expanding one more), and no
    output may be reached from a node by wrapping around. Then the next length that
    factors into small primes (``scipy.fft.next_fast_len``: 2, 3 and 5 on the last axis,
    real-to-complex; 7 and 11 as well on the others, complex), from the widest of all
    those bounds; the forward transform, the kernel's and the inverse all use it."""
    reach = tuple(int(math.ceil(_CORRELATED_REACH * deviation / step - 1e-9))  # 6 sd at 0.5 sd: 12, not 13
                  for deviation, step in zip(deviations, spacing))
    node_start, out_start = correlated_starts(shape, out_shape)
    lengths = []
    for axis, (k, o, r, p, q) in enumerate(zip(shape, out_shape, reach, node_start, out_start)):
        fit = max(p + k, q + o)  # the nodes (from p) and the outputs (from q) inside the grid
        # node n and kernel offset m land on n + m, so an output must be nearer than L - r to every
        # node, and the kernel's offsets -r .. r must not share a residue mod L
        apart = max(q + o - 1 - p, p + k - 1 - q)  # the largest |output index - node index|
        lengths.append(scipy.fft.next_fast_len(max(fit, apart + r + 1, 2 * r + 1), real=axis == len(shape) - 1))
    return reach, tuple(lengths)


def correlated_starts(shape, out_shape) -> tuple:
    """(node_start, out_start) of ``CorrelatedSmoothing``: node n (centred, in node units)
    at index n + (k - 1)/2 + p of the circular grid, and output o then at o + (k - 1)/2 + p,
    that is from index p + (k - o)/2: with p = max(0, (o - k)/2) both are slices from 0 up.
    Node and output counts are odd (centred at 0)."""
    low = [max(0, (o - k) // 2) for k, o in zip(shape, out_shape)]
    return tuple(low), tuple(p + (k - o) // 2 for p, k, o in zip(low, shape, out_shape))


class CorrelatedSmoothing:
    """h on the nodes to the spline coefficients of F = h * N(0, noise) on the output
    grid, for a correlated ``noise``: the trapezoid rule with the sampled density, one
    circular convolution by FFT on a grid large enough that nothing wraps around, then
    the spline prefilter; and its transpose.

    The transforms go one axis at a time, each over the part of the grid that is not
    zero (the nodes' rows, before the other axes are transformed) or that is kept (the
    outputs' rows, after): on the batch reactor's 31 x 35 x 53 x 53 nodes, 0.64 of the
    time of whole-grid transforms.

    Parameters
    ----------
    shape, out_shape : tuple of int
        Nodes and outputs per axis (odd, centred at 0).
    spacing : tuple of float
    noise : ndarray, shape (d, d)
        The covariance of xi in these coordinates (positive definite).
    """

    def __init__(self, shape, out_shape, spacing, noise):
        self.shape, self.out_shape = tuple(shape), tuple(out_shape)
        spacing = np.asarray(spacing, dtype=float)
        reach, self.lengths = correlated_lengths(shape, out_shape, spacing, np.sqrt(np.diag(noise)))
        offsets = [np.arange(-r, r + 1) for r in reach]
        kernel = _density(offsets, spacing, noise, reach)
        placed = np.zeros(self.lengths)
        placed[np.ix_(*(o % L for o, L in zip(offsets, self.lengths)))] = kernel
        del kernel
        self.kernel_hat = scipy.fft.rfftn(placed, workers=SOLVE_THREADS.get()).real  # the kernel is even: its transform is real
        del placed
        self.node_start, self.out_start = correlated_starts(self.shape, self.out_shape)
        self.at_zero = _density([np.arange(k) - (k - 1) // 2 for k in shape], spacing, noise, reach)

    def _convolved(self, array: np.ndarray, start: tuple, kept_start: tuple, kept: tuple) -> np.ndarray:
        """The circular convolution with the kernel of ``array`` placed from index
        ``start``, the block of shape ``kept`` from ``kept_start``."""
        last = array.ndim - 1
        workers = SOLVE_THREADS.get()
        transformed = scipy.fft.rfft(_placed(array, last, self.lengths[last], start[last]), axis=last,
                                     workers=workers)
        for axis in range(last - 1, -1, -1):
            transformed = scipy.fft.fft(_placed(transformed, axis, self.lengths[axis], start[axis]), axis=axis,
                                        overwrite_x=True, workers=workers)
        transformed *= self.kernel_hat
        for axis in range(last):
            transformed = _slab(scipy.fft.ifft(transformed, axis=axis, overwrite_x=True, workers=workers), axis,
                                kept_start[axis], kept[axis])
        return _slab(scipy.fft.irfft(transformed, n=self.lengths[last], axis=last, workers=workers), last,
                     kept_start[last], kept[last])

    def convolved(self, h: np.ndarray) -> np.ndarray:
        """The trapezoid rule of F on the output grid (``forward`` before the prefilter)."""
        return self._convolved(h, self.node_start, self.out_start, self.out_shape)

    def convolved_adjoint(self, values: np.ndarray) -> np.ndarray:
        """The transpose of ``convolved``."""
        return np.ascontiguousarray(self._convolved(values, self.out_start, self.node_start, self.shape))

    def forward(self, h: np.ndarray) -> np.ndarray:
        return ndimage.spline_filter(self.convolved(h), order=3, mode="mirror")

    def adjoint(self, values: np.ndarray) -> np.ndarray:
        return self.convolved_adjoint(prefilter_adjoint(values))


def _placed(array: np.ndarray, axis: int, length: int, start: int) -> np.ndarray:
    """``array`` inside zeros of ``length`` along ``axis``, from index ``start``."""
    placed = np.zeros(array.shape[:axis] + (length,) + array.shape[axis + 1:], dtype=array.dtype)
    placed[_slab_index(axis, start, array.shape[axis])] = array
    return placed


def _slab(array: np.ndarray, axis: int, start: int, size: int) -> np.ndarray:
    return array[_slab_index(axis, start, size)]


def _slab_index(axis: int, start: int, size: int) -> tuple:
    return (slice(None),) * axis + (slice(start, start + size),)


def _density(offsets, spacing, noise, reach) -> np.ndarray:
    """spacing^d times the N(0, noise) density at the lattice ``offsets`` (node units per
    axis), 0 beyond ``reach`` nodes on any axis."""
    precision = np.linalg.inv(noise)
    points = [o * s for o, s in zip(offsets, spacing)]
    exponent = np.zeros(tuple(len(p) for p in points))
    d = len(points)
    for i in range(d):
        for j in range(d):
            shape_i = [1] * d
            shape_i[i] = -1
            shape_j = [1] * d
            shape_j[j] = -1
            exponent = exponent + precision[i, j] * points[i].reshape(shape_i) * points[j].reshape(shape_j)
    inside = np.ones(exponent.shape, dtype=bool)
    for i, (o, r) in enumerate(zip(offsets, reach)):
        shape_i = [1] * d
        shape_i[i] = -1
        inside = inside & (np.abs(o) <= r).reshape(shape_i)
    volume = float(np.prod(spacing)) / math.sqrt((2 * math.pi) ** d * np.linalg.det(noise))
    return np.where(inside, volume * np.exp(-0.5 * exponent), 0.0)
