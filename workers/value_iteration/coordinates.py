"""The coordinates the grid lives in (``_Coordinates``): the visited subspace R, whitened
or block coordinates, and the problem restricted to them."""

from __future__ import annotations

import functools

import numpy as np

from workers.grid_maps import real_block_form, triangular_form
from workers.model import Model
from workers.problem import tail_weight
from workers.value_iteration.rules import BLOCK_DIMS, _KERNEL_REACH, _REACH_RTOL, _XI_RANK_RTOL
from workers.value_iteration.solution import SingularNoiseError


def _eigh(matrix: np.ndarray) -> tuple:
    """``np.linalg.eigh``, a 1 x 1 matrix's (its entry, and 1) without LAPACK's overhead,
    which was a quarter of a scalar plant's coordinates (two calls)."""
    if matrix.shape == (1, 1):
        return matrix[0].copy(), np.ones((1, 1))
    return np.linalg.eigh(matrix)


def _symmetric_sqrt(matrix: np.ndarray) -> np.ndarray:
    eigenvalues, vectors = _eigh(matrix)
    return (vectors * np.sqrt(np.clip(eigenvalues, 0, None))) @ vectors.T


def _positive_eigenspace(matrix: np.ndarray):
    """Eigenvalues above _XI_RANK_RTOL of the largest, and their eigenvectors (columns)."""
    eigenvalues, vectors = _eigh((matrix + matrix.T) / 2)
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

    @functools.cached_property
    def kernel_reach(self) -> np.ndarray:
        """Per axis of z, how far the smoothing carries h: _KERNEL_REACH standard
        deviations of xi along it (0 along an unsmoothed axis, where xi is 0). Computed
        once: the grid rules ask for it at every box and spacing they try."""
        return _KERNEL_REACH * np.sqrt(np.clip(np.diag(self.noise_white), 0.0, None))

    def quadratic(self, e: np.ndarray) -> np.ndarray:
        """e'We of the projection of e (shape (..., n)) on R."""
        z = e @ self.to_z.T
        return np.einsum("...i,ij,...j->...", z, self.weight_white, z)
