"""The arithmetic of the simulation loops, on states held as columns, shape (n, B).

Products are written out entry by entry instead of with matmul: BLAS may round a row
differently depending on where it sits in the array, and a trial's numbers must not
depend on which chunk it was simulated in. Columns (n, B) run faster in numpy than
rows (B, n); a callable law still sees rows, as the transposed view ``e.T``.
"""
from __future__ import annotations

import numpy as np


def apply(matrix: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """matrix @ columns for states of shape (n, B), each entry summed in the order j = 0, 1, ..."""
    out = np.empty((matrix.shape[0],) + columns.shape[1:])
    for i in range(matrix.shape[0]):
        row = out[i]
        np.multiply(columns[0], matrix[i, 0], out=row)
        for j in range(1, columns.shape[0]):
            row += columns[j] * matrix[i, j]
    return out


def column_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """sum_j a[j] * b[j] for columns of shape (n, B); shape (B,)."""
    out = a[0] * b[0]
    for j in range(1, a.shape[0]):
        out += a[j] * b[j]
    return out


def quadratic(columns: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """e'We for states of shape (n, B); shape (B,)."""
    return column_dot(columns, apply(weight, columns))


def norm(columns: np.ndarray) -> np.ndarray:
    """||e|| for states of shape (n, B); shape (B,)."""
    return np.sqrt(column_dot(columns, columns))


def psd_sqrt(matrix: np.ndarray) -> np.ndarray:
    """F with F F' = matrix for a symmetric positive semidefinite (possibly singular) matrix."""
    eigenvalues, vectors = np.linalg.eigh((matrix + matrix.T) / 2)
    return (vectors * np.sqrt(np.clip(eigenvalues, 0.0, None))) @ vectors.T


def score(family: str, e: np.ndarray, quadratic_form: np.ndarray, moved: np.ndarray) -> np.ndarray:
    """What a threshold family compares with eta (docs/model.md section 5), shape (B,).

    Parameters
    ----------
    family : {"quadratic", "norm_Ae", "norm_e"}
    e : ndarray, shape (n, B)
        The states, as columns.
    quadratic_form : ndarray, shape (B,)
        e'We, which every loop needs for the waiting cost anyway.
    moved : ndarray, shape (n, B)
        Ae, which every loop needs for the next state anyway.
    """
    if family == "quadratic":
        return quadratic_form
    if family == "norm_Ae":
        return norm(moved)
    return norm(e)
