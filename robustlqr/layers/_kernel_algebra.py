"""Small dense algebra for the compiled kernels: products, sums, blocks, and the positive
definite test and inverse, on C-ordered float64 numpy arrays.

These are loops rather than numpy expressions. At the kernels' sizes (n = m = 3 has 6 x 6
matrices) each numpy expression allocates its result and numba's call into BLAS or LAPACK costs
more than the arithmetic, so the time went there; each expression also adds to the first
compilation. Products above `_BLAS_SIZE` multiply-adds still go to BLAS, which is faster there.
"""

import numpy as np

from robustlqr.layers import _kernel_lapack
from robustlqr.layers._kernel_cache import kernel

_BLAS_SIZE = 512
"""Multiply-adds above which a product goes to BLAS: there the loops are slower (measured: equal at
about 8 x 8 x 8, half BLAS's speed at 30 x 30 x 30)."""


@kernel
def ab(A, B):
    """A B."""
    if A.shape[0] * A.shape[1] * B.shape[1] > _BLAS_SIZE:
        return A @ B
    out = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for q in range(A.shape[1]):
            a = A[i, q]
            for j in range(B.shape[1]):
                out[i, j] += a * B[q, j]
    return out


@kernel
def atb(A, B):
    """A^T B."""
    if A.shape[0] * A.shape[1] * B.shape[1] > _BLAS_SIZE:
        return A.T @ B
    out = np.zeros((A.shape[1], B.shape[1]))
    for q in range(A.shape[0]):
        for i in range(A.shape[1]):
            a = A[q, i]
            for j in range(B.shape[1]):
                out[i, j] += a * B[q, j]
    return out


@kernel
def abt(A, B):
    """A B^T."""
    if A.shape[0] * A.shape[1] * B.shape[0] > _BLAS_SIZE:
        return A @ B.T
    out = np.empty((A.shape[0], B.shape[0]))
    for i in range(A.shape[0]):
        for j in range(B.shape[0]):
            total = 0.0
            for q in range(A.shape[1]):
                total += A[i, q] * B[j, q]
            out[i, j] = total
    return out


@kernel
def block_from(matrix, first_row, first_column):
    """matrix[first_row:, first_column:], C order."""
    out = np.empty((matrix.shape[0] - first_row, matrix.shape[1] - first_column))
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = matrix[first_row + i, first_column + j]
    return out


@kernel
def transpose(matrix):
    """matrix^T, C order."""
    out = np.empty((matrix.shape[1], matrix.shape[0]))
    for i in range(matrix.shape[0]):
        for j in range(matrix.shape[1]):
            out[j, i] = matrix[i, j]
    return out


@kernel
def inner(A, B):
    """<A, B> = trace(A^T B)."""
    total = 0.0
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            total += A[i, j] * B[i, j]
    return total


@kernel
def all_finite(x):
    for value in x.flat:
        if not np.isfinite(value):
            return False
    return True


@kernel
def max_abs(x):
    largest = 0.0
    for value in x.flat:
        largest = max(largest, abs(value))
    return largest


@kernel
def positive_definite(matrix):
    """`_kernel_lapack.positive_definite` (LAPACK's potrf succeeds) for a symmetric matrix, by
    potrf's own algorithm at these sizes (OpenBLAS's unblocked potf2, in its order of operations,
    the upper triangle read) without the call and its copy: a pivot that is not positive and
    finite fails, which a non-finite entry always causes (it reaches a pivot squared)."""
    n = matrix.shape[0]
    factor = np.empty((n, n))  # upper triangular, matrix = factor^T factor
    for j in range(n):
        squares = 0.0
        for k in range(j):
            squares += factor[k, j] * factor[k, j]
        pivot = matrix[j, j] - squares
        if not 0.0 < pivot < np.inf:
            return False
        root = np.sqrt(pivot)
        factor[j, j] = root
        reciprocal = 1.0 / root
        for i in range(j + 1, n):
            value = matrix[j, i]
            for k in range(j):
                value -= factor[k, j] * factor[k, i]
            factor[j, i] = value * reciprocal
    return True


@kernel
def positive_definite_inverse(matrix):
    """(matrix^-1, True) by Gauss-Jordan elimination in place without pivoting, stable where the
    matrix is positive definite (its pivots are positive); (garbage, False) where a pivot is
    not."""
    n = matrix.shape[0]
    inverse = matrix.copy()
    for c in range(n):
        pivot = inverse[c, c]
        if not 0.0 < pivot < np.inf:
            return inverse, False
        # column c, reduced to the unit vector, becomes the inverse's column c
        reciprocal = 1.0 / pivot
        inverse[c, c] = 1.0
        for j in range(n):
            inverse[c, j] *= reciprocal
        for r in range(n):
            factor = inverse[r, c]
            if r != c and factor != 0.0:
                inverse[r, c] = 0.0
                for j in range(n):
                    inverse[r, j] -= factor * inverse[c, j]
    return inverse, True


@kernel
def symmetric_inverse(matrix):
    """(matrix^-1, True) for the symmetric `matrix`, symmetric, or (garbage, False) where it is
    singular or not finite (`_kernel_lapack.inverse`'s contract). Where it is positive definite,
    as lambda D - Xi is wherever Newton goes, by `_positive_definite_inverse`, which at these
    sizes costs a fraction of LAPACK's getrf and getri calls; by them elsewhere."""
    if not all_finite(matrix):
        return matrix.copy(), False
    inverse, ok = positive_definite_inverse(matrix)
    if not ok:
        inverse, ok = _kernel_lapack.inverse(matrix)
    for i in range(matrix.shape[0]):
        for j in range(i + 1, matrix.shape[0]):
            inverse[i, j] = inverse[j, i] = (inverse[i, j] + inverse[j, i]) / 2
    return inverse, ok


@kernel
def ax(A, x):
    """A x."""
    out = np.zeros(A.shape[0])
    for i in range(A.shape[0]):
        for q in range(A.shape[1]):
            out[i] += A[i, q] * x[q]
    return out


@kernel
def atx(A, x):
    """A^T x."""
    out = np.zeros(A.shape[1])
    for q in range(A.shape[0]):
        for i in range(A.shape[1]):
            out[i] += A[q, i] * x[q]
    return out


@kernel
def dot(a, b):
    """a . b for vectors."""
    total = 0.0
    for i in range(a.shape[0]):
        total += a[i] * b[i]
    return total


@kernel
def add_to(out, term, scale):
    """out += scale term, in place (matrices)."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] += scale * term[i, j]


@kernel
def plus(A, B, scale):
    """A + scale B (matrices)."""
    total = A.copy()
    add_to(total, B, scale)
    return total


@kernel
def scaled(A, scale):
    """scale A (matrices)."""
    return plus(np.zeros_like(A), A, scale)


@kernel
def combination(a, alpha, b, beta):
    """alpha a + beta b (vectors)."""
    total = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        total[i] = alpha * a[i] + beta * b[i]
    return total


@kernel
def add_outer_to(out, a, b, scale):
    """out += scale a b^T, in place."""
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            out[i, j] += scale * a[i] * b[j]


@kernel
def outer(a, b):
    """a b^T."""
    out = np.zeros((a.shape[0], b.shape[0]))
    add_outer_to(out, a, b, 1.0)
    return out
