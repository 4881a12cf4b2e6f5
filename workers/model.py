"""The plant and the matrices derived from it once per system (docs/model.md sections 1-2).

``Plant`` validates its matrices when it is built; ``derive`` turns a valid plant into a
``Model`` carrying every matrix the scheduling problem needs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from workers.errors import ArgumentError, WorkersError

__all__ = [
    "PlantError",
    "ShapeError",
    "NotFiniteError",
    "TooLargeError",
    "NotSymmetricError",
    "NotPositiveSemidefiniteError",
    "NotPositiveDefiniteError",
    "NotStabilizableError",
    "NotDetectableError",
    "Plant",
    "Model",
    "derive",
    "DELAYS",
    "PLANT_MATRICES",
    "DERIVED_MATRICES",
    "MATRICES",
]

PLANT_MATRICES = ("A", "B", "C", "W", "V", "Q", "R")
"""The matrices of a ``Plant`` (docs/model.md section 1), in the sweep file's order."""

DERIVED_MATRICES = ("S", "L", "Sigma", "M", "P_prior", "P_post", "K", "Xi")
"""The matrices ``derive`` adds in a ``Model`` (docs/model.md section 2)."""

MATRICES = PLANT_MATRICES + DERIVED_MATRICES
"""Every matrix a sweep stores per system."""

# Relative tolerances for the numerical tests of symmetry, definiteness and rank.
_SYMMETRY_RTOL = 1e-9
_EIGEN_RTOL = 1e-10
_RANK_RTOL = 1e-9
# PBH tests look at the eigenvalues with |lambda| >= 1 - _UNIT_CIRCLE_TOL.
_UNIT_CIRCLE_TOL = 1e-9

MAX_ENTRY = 1e100
"""The largest magnitude of a plant matrix's entry: the derivation multiplies a few
matrices together, and beyond this their products overflow float64 (about 1.8e308)."""


class PlantError(WorkersError):
    """A plant matrix is refused. ``matrix`` names it, ``reason`` says why."""

    def __init__(self, matrix: str, reason: str):
        super().__init__(f"{matrix}: {reason}")
        self.matrix = matrix
        self.reason = reason


class ShapeError(PlantError):
    """The matrix does not have the shape the others imply."""


class NotFiniteError(PlantError):
    """The matrix has NaN, infinite or complex entries."""


class TooLargeError(PlantError):
    """The matrix has entries over ``MAX_ENTRY`` in magnitude."""


class NotSymmetricError(PlantError):
    """A covariance or weight matrix is not symmetric."""


class NotPositiveSemidefiniteError(PlantError):
    """A covariance or weight matrix has a negative eigenvalue."""


class NotPositiveDefiniteError(PlantError):
    """R has an eigenvalue that is not positive."""


class NotStabilizableError(PlantError):
    """(A, B) is not stabilizable."""


class NotDetectableError(PlantError):
    """(A, C) or (A, Q^1/2) is not detectable."""


def _as_matrix(name: str, value) -> np.ndarray:
    """A 2-D float array; a scalar or a 1-element list becomes 1x1."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        raise ShapeError(name, "not a matrix: rows of unequal length or non-numeric entries") from None
    if array.dtype == object:
        raise ShapeError(name, "rows of unequal length or non-numeric entries")
    if np.iscomplexobj(array):
        raise NotFiniteError(name, "complex entries are not allowed")
    if not (np.issubdtype(array.dtype, np.number) or array.dtype == bool):
        raise ShapeError(name, f"non-numeric entries (dtype {array.dtype})")
    array = array.astype(float)
    if array.ndim == 0:
        array = array.reshape(1, 1)
    if array.ndim != 2:
        raise ShapeError(name, f"must be 2-D, got {array.ndim}-D")
    if array.size == 0:
        raise ShapeError(name, "is empty")
    if not np.all(np.isfinite(array)):
        raise NotFiniteError(name, "has NaN or infinite entries")
    if np.max(np.abs(array)) > MAX_ENTRY:
        raise TooLargeError(name, f"has an entry of magnitude {np.max(np.abs(array)):.3g}, over {MAX_ENTRY:.0e} "
                                  "(the products the derivation takes would overflow)")
    return array


def _check_shape(name: str, array: np.ndarray, shape: tuple[int, int]) -> None:
    if array.shape != shape:
        raise ShapeError(name, f"shape {array.shape}, expected {shape}")


def _check_psd(name: str, array: np.ndarray, *, definite: bool = False) -> None:
    scale = max(np.max(np.abs(array)), 1.0)
    if not np.allclose(array, array.T, rtol=0, atol=_SYMMETRY_RTOL * scale):
        raise NotSymmetricError(name, "not symmetric")
    eigenvalues = np.linalg.eigvalsh((array + array.T) / 2)
    if definite and eigenvalues[0] <= _EIGEN_RTOL * scale:
        raise NotPositiveDefiniteError(
            name, f"not positive definite (smallest eigenvalue {eigenvalues[0]:.3g})"
        )
    if eigenvalues[0] < -_EIGEN_RTOL * scale:
        raise NotPositiveSemidefiniteError(
            name, f"not positive semidefinite (smallest eigenvalue {eigenvalues[0]:.3g})"
        )


def _full_rank(matrix: np.ndarray, n: int, name: str) -> bool:
    """Whether ``matrix`` has rank ``n``; a failed SVD is a refusal of ``name``."""
    try:
        singular_values = np.linalg.svd(matrix, compute_uv=False)
    except np.linalg.LinAlgError as error:
        raise PlantError(name, f"the rank test of a matrix built from it failed ({error})") from None
    return singular_values.size >= n and singular_values[n - 1] > _RANK_RTOL * max(
        singular_values[0], 1.0
    )


def _unstable_modes(A: np.ndarray) -> np.ndarray:
    eigenvalues = np.linalg.eigvals(A)
    return eigenvalues[np.abs(eigenvalues) >= 1 - _UNIT_CIRCLE_TOL]


def _psd_sqrt(array: np.ndarray) -> np.ndarray:
    eigenvalues, vectors = np.linalg.eigh((array + array.T) / 2)
    return (vectors * np.sqrt(np.clip(eigenvalues, 0, None))) @ vectors.T


@dataclass(frozen=True)
class Plant:
    """The networked control loop of docs/model.md section 1.

    x[k+1] = A x[k] + B u[k] + w[k],  w ~ N(0, W);  y[k] = C x[k] + v[k],  v ~ N(0, V),
    with stage cost x'Qx + u'Ru.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    C : array_like, shape (p, n)
    W : array_like, shape (n, n), symmetric positive semidefinite
    V : array_like, shape (p, p), symmetric positive semidefinite
    Q : array_like, shape (n, n), symmetric positive semidefinite
    R : array_like, shape (m, m), symmetric positive definite

    Scalars are accepted for 1x1 matrices. Every fault raises a subclass of
    ``PlantError`` (a ``ValueError``) that names the matrix and the reason.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    W: np.ndarray
    V: np.ndarray
    Q: np.ndarray
    R: np.ndarray

    def __post_init__(self):
        names = ("A", "B", "C", "W", "V", "Q", "R")
        matrices = {name: _as_matrix(name, getattr(self, name)) for name in names}
        for name, array in matrices.items():
            array.setflags(write=False)
            object.__setattr__(self, name, array)
        A, B, C = matrices["A"], matrices["B"], matrices["C"]
        n = A.shape[0]
        _check_shape("A", A, (n, n))
        if B.shape[0] != n:
            raise ShapeError("B", f"shape {B.shape}, expected {n} rows to match A")
        m = B.shape[1]
        if C.shape[1] != n:
            raise ShapeError("C", f"shape {C.shape}, expected {n} columns to match A")
        p = C.shape[0]
        for name, size in (("W", n), ("V", p), ("Q", n), ("R", m)):
            _check_shape(name, matrices[name], (size, size))
        for name in ("W", "V", "Q"):
            _check_psd(name, matrices[name])
        _check_psd("R", matrices["R"], definite=True)

        identity = np.eye(n)
        Q_half = _psd_sqrt(matrices["Q"])
        for eigenvalue in _unstable_modes(A):
            shifted = A - eigenvalue * identity
            if not _full_rank(np.hstack([shifted, B]), n, "B"):
                raise NotStabilizableError(
                    "B", f"(A, B) is not stabilizable: mode {eigenvalue:.4g} is uncontrollable"
                )
            if not _full_rank(np.vstack([shifted, C]), n, "C"):
                raise NotDetectableError(
                    "C", f"(A, C) is not detectable: mode {eigenvalue:.4g} is unobservable"
                )
            if not _full_rank(np.vstack([shifted, Q_half]), n, "Q"):
                raise NotDetectableError(
                    "Q", f"(A, Q^1/2) is not detectable: mode {eigenvalue:.4g} is unpenalized"
                )

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[1]

    @property
    def p(self) -> int:
        """Output dimension."""
        return self.C.shape[0]


@dataclass(frozen=True)
class Model:
    """Every matrix of docs/model.md section 2, derived once per plant.

    Attributes
    ----------
    plant : Plant
    S : ndarray, shape (n, n)        LQR Riccati solution
    G : ndarray, shape (m, m)        R + B'SB
    L : ndarray, shape (m, n)        LQR gain, u = -L xc
    Sigma : ndarray, shape (n, n)    L'GL, the stage weight of the delay-free variant
    M : ndarray, shape (n, n)        A' Sigma A, the stage weight with the one-step delay
    P_prior : ndarray, shape (n, n)  Kalman prediction covariance
    K : ndarray, shape (n, p)        steady Kalman gain
    P_post : ndarray, shape (n, n)   (I - KC) P_prior, covariance of x - xs
    Xi : ndarray, shape (n, n)       covariance of the mismatch noise xi
    base : float                     tr(SW) + tr(M P_post) + tr(Sigma W); Psi = base + J
    base_none : float                tr(SW) + tr(Sigma P_post), the same for delay "none"
    """

    plant: Plant
    S: np.ndarray
    G: np.ndarray
    L: np.ndarray
    Sigma: np.ndarray
    M: np.ndarray
    P_prior: np.ndarray
    K: np.ndarray
    P_post: np.ndarray
    Xi: np.ndarray
    base: float
    base_none: float

    @property
    def n(self) -> int:
        return self.plant.n

    def weight(self, delay: str = "one-step") -> np.ndarray:
        """The stage weight of e: M with the one-step delay, Sigma without it."""
        return {"one-step": self.M, "none": self.Sigma}[_check_delay(delay)]

    def base_for(self, delay: str = "one-step") -> float:
        """The schedule-independent part of Psi for this delay."""
        return {"one-step": self.base, "none": self.base_none}[_check_delay(delay)]


DELAYS = ("one-step", "none")


def _check_delay(delay: str) -> str:
    if delay not in DELAYS:
        raise ArgumentError(f"delay: must be one of {DELAYS}, got {delay!r}")
    return delay


def _symmetric(array: np.ndarray) -> np.ndarray:
    return (array + array.T) / 2


def derive(plant: Plant) -> Model:
    """Compute S, G, L, Sigma, M, P_prior, K, P_post, Xi and base for ``plant``.

    Raises
    ------
    PlantError
        If a Riccati equation has no finite stabilizing solution.
    """
    A, B, C, W, V, Q, R = (plant.A, plant.B, plant.C, plant.W, plant.V, plant.Q, plant.R)
    try:
        S = _symmetric(scipy.linalg.solve_discrete_are(A, B, Q, R))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise PlantError("Q", f"the LQR Riccati equation has no solution ({exc})") from None
    try:
        P_prior = _symmetric(scipy.linalg.solve_discrete_are(A.T, C.T, W, V))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise PlantError("V", f"the Kalman Riccati equation has no solution ({exc})") from None
    G = _symmetric(R + B.T @ S @ B)
    L = np.linalg.solve(G, B.T @ S @ A)
    Sigma = _symmetric(L.T @ G @ L)
    M = _symmetric(A.T @ Sigma @ A)
    innovation = C @ P_prior @ C.T + V
    if not _full_rank(innovation, innovation.shape[0], "V"):
        raise PlantError("V", "the innovation covariance C P C' + V is singular")
    K = np.linalg.solve(innovation, C @ P_prior).T
    P_post = _symmetric((np.eye(plant.n) - K @ C) @ P_prior)
    Xi = _symmetric(K @ innovation @ K.T)
    base = float(np.trace(S @ W) + np.trace(M @ P_post) + np.trace(Sigma @ W))
    base_none = float(np.trace(S @ W) + np.trace(Sigma @ P_post))
    derived = dict(S=S, G=G, L=L, Sigma=Sigma, M=M, P_prior=P_prior, K=K, P_post=P_post, Xi=Xi)
    for name, array in derived.items():
        if not np.all(np.isfinite(array)):
            raise PlantError(name, "the derivation produced non-finite entries")
        array.setflags(write=False)
    return Model(plant=plant, base=base, base_none=base_none, **derived)
