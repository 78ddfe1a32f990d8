"""LAPACK for the compiled kernels (`_kernel_newton`): factorisations that report failure as a
status instead of raising, as numba's np.linalg does, and LU factors laid out as
torch.linalg.lu_factor returns them, so the backward pass (torch) solves with them directly.

LAPACK is reached through numba's own bindings (the ones its np.linalg uses), not through
ctypes pointers to SciPy's: numba cannot cache a function that holds a ctypes pointer on disk,
and the kernels must not be compiled again in every process.
"""

import numpy as np
from numba import types
from numba.np.linalg import _LAPACK, ensure_lapack

from robustlqr.layers._kernel_cache import kernel

ensure_lapack()
_GETRF = _LAPACK().numba_xxgetrf(types.float64)
_GETRI = _LAPACK().numba_ez_xxgetri(types.float64)
_POTRF = _LAPACK().numba_xxpotrf(types.float64)
_EVD = _LAPACK().numba_ez_xxxevd(types.float64)
_DOUBLE = ord("d")


@kernel
def lu_factor(matrix, lu, pivots):
    """LU factors of the square `matrix` (C order) into `lu` (C order, holding the factors'
    transpose: its memory is the factors in column-major order, torch's layout) and `pivots`
    (int32, 1-based, LAPACK's); True where the matrix is not singular."""
    n = matrix.shape[0]
    lu[:, :] = matrix.T
    return _GETRF(_DOUBLE, n, n, lu.ctypes, n, pivots.ctypes) == 0


@kernel
def lu_solve(lu, pivots, rhs):
    """matrix^-1 rhs from `lu_factor`'s output (lu holds the factors transposed)."""
    n = rhs.shape[0]
    x = rhs.copy()
    for i in range(n):
        j = pivots[i] - 1
        if j != i:
            x[i], x[j] = x[j], x[i]
    for i in range(n):  # unit lower triangle: L[i, k] = lu[k, i]
        total = x[i]
        for k in range(i):
            total -= lu[k, i] * x[k]
        x[i] = total
    for i in range(n - 1, -1, -1):
        total = x[i]
        for k in range(i + 1, n):
            total -= lu[k, i] * x[k]
        x[i] = total / lu[i, i]
    return x


@kernel
def inverse(matrix):
    """(matrix^-1, True), or (garbage, False) where the matrix is singular or not finite."""
    n = matrix.shape[0]
    if not np.all(np.isfinite(matrix)):
        return matrix.copy(), False
    factors = matrix.T.copy()
    pivots = np.empty(n, np.int32)
    if _GETRF(_DOUBLE, n, n, factors.ctypes, n, pivots.ctypes) != 0:
        return factors, False
    if _GETRI(_DOUBLE, n, factors.ctypes, n, pivots.ctypes) != 0:
        return factors, False
    return factors.T.copy(), True


@kernel
def positive_definite(matrix):
    """Whether the symmetric `matrix` has a Cholesky factor (torch.linalg.cholesky_ex's test)."""
    n = matrix.shape[0]
    if not np.all(np.isfinite(matrix)):
        return False
    factors = matrix.copy()
    return _POTRF(_DOUBLE, ord("L"), n, factors.ctypes, n) == 0


@kernel
def symmetric_eigenvalues(matrix):
    """Ascending eigenvalues of the symmetric `matrix` (its lower triangle read); NaN where
    LAPACK does not converge or the matrix is not finite."""
    n = matrix.shape[0]
    values = np.empty(n)
    if not np.all(np.isfinite(matrix)):
        values[:] = np.nan
        return values
    factors = matrix.copy()
    if _EVD(_DOUBLE, ord("N"), ord("L"), n, factors.ctypes, n, values.ctypes) != 0:
        values[:] = np.nan
    return values
