"""The compiled regime-2 residual and Jacobian (`_kernel_singular`) against torch's
(`robust_kkt.residual`, `robust_kkt.singular_jacobian`, the reference) at random points, and a
singular inverse reported as a NaN residual rather than raised."""

import numpy as np
import pytest
import torch

from robustlqr.layers import _kernel_singular, robust_kkt

POINTS = 20
TOLERANCE = 1e-12


def _relative_error(a, b):
    return float(np.abs(a - b).max() / (1 + np.abs(b).max()))


def _spd(rng, size, low, high):
    """A random symmetric positive definite matrix with eigenvalues in [low, high]."""
    U, _ = np.linalg.qr(rng.standard_normal((size, size)))
    return U @ np.diag(rng.uniform(low, high, size)) @ U.T


def _random_point(rng, n, m, lam=None, K=None):
    """(z, mu, D, Q, R): a random problem and regime-2 unknowns with W > 0 and lambda > 0; no
    optimum, the formulas hold at any point."""
    iu = np.triu_indices(n)
    mu = 0.5 * rng.standard_normal((n, n + m))
    D, Q, R = _spd(rng, n + m, 5.0, 20.0), _spd(rng, n, 0.5, 2.0), _spd(rng, m, 0.5, 2.0)
    K = 0.5 * rng.standard_normal((m, n)) if K is None else K
    W, P = _spd(rng, n, 1.0, 3.0), _spd(rng, n, 1.0, 3.0)
    lam = rng.uniform(0.5, 2.0) if lam is None else lam
    x, p, tau = rng.standard_normal(n), 0.3 * rng.standard_normal(n), rng.uniform(0.1, 1.0)
    z = np.concatenate([K.ravel(), W[iu], P[iu], [lam], x, p, [tau]])
    return z, mu, D, Q, R


@pytest.mark.parametrize("n,m", [(2, 1), (3, 3), (4, 2), (6, 3)])
def test_the_compiled_residual_and_jacobian_equal_torchs(n, m):
    rng = np.random.default_rng(10 * n + m)
    for _ in range(POINTS):
        arrays = _random_point(rng, n, m)
        tensors = [torch.from_numpy(a)[None] for a in arrays]
        F_torch = robust_kkt.residual(*tensors, robust_kkt.SINGULAR)[0].numpy()
        J_torch = robust_kkt.singular_jacobian(*tensors)[1][0].numpy()
        F, J = _kernel_singular.singular_jacobian(*arrays)
        assert J.shape == J_torch.shape and J.flags.c_contiguous
        assert _relative_error(_kernel_singular.singular_residual(*arrays), F_torch) <= TOLERANCE
        assert _relative_error(F, F_torch) <= TOLERANCE
        assert _relative_error(J, J_torch) <= TOLERANCE


def test_a_singular_inverse_gives_a_nan_residual_instead_of_raising():
    """With K = 0 and lambda = 0, lambda D - Xi + w w^T = blkdiag(x x^T - W, 0) is singular
    exactly; torch's residual is NaN in the rows that need its inverse."""
    n, m = 3, 2
    arrays = _random_point(np.random.default_rng(0), n, m, lam=0.0, K=np.zeros((m, n)))
    assert np.isnan(_kernel_singular.singular_residual(*arrays)).all()
    F, J = _kernel_singular.singular_jacobian(*arrays)
    assert np.isnan(F).all() and np.isnan(J).all()
