"""The compiled Newton kernel (`_kernel_newton` on `_kernel_regular`, `_kernel_singular`) against
the torch path it replaces on the CPU: the same residuals and Jacobians, the same Newton
iterates, and the same solutions, regimes and fallbacks on the problems of the SDP comparison."""

import functools

import numpy as np
import pytest
import torch

from robustlqr import assessment
from robustlqr.layers import (
    _kernel_algebra,
    _kernel_fixed_gain,
    _kernel_lapack,
    _kernel_regular,
    _kernel_singular,
    _robust_newton,
    dare_lqr,
    robust_kkt,
    robust_lqr,
)
from robustlqr.programs import ROBUST_PARAMETERS, robust_program_inputs
from tests.library.test_robust_kkt import _families, _point_near_the_start
from tests.systems import paper_setting_problem, robust_batch


def _theta(problem):
    mu = torch.cat([problem["A_bar"], problem["B_bar"]], -1)
    batch = len(mu)
    n, m = problem["Q"].shape[-1], problem["R"].shape[-1]
    return (
        mu.contiguous(),
        problem["D"].expand(batch, n + m, n + m).contiguous(),
        problem["Q"].expand(batch, n, n).contiguous(),
        problem["R"].expand(batch, m, m).contiguous(),
    )


def _relative_error(a, b):
    return float(np.abs(a - b).max() / (1 + np.abs(b).max()))


@pytest.mark.parametrize("n,m", [(3, 3), (4, 2), (2, 1), (6, 3)])
def test_the_compiled_regime_one_residual_and_jacobian_equal_torchs(n, m):
    theta = _theta(robust_batch(8, seed=20 + n + m, n=n, m=m))
    z = _point_near_the_start(theta, robust_kkt.REGULAR)
    F_torch, J_torch = robust_kkt.regular_jacobian(z, *theta)
    for b in range(len(z)):
        arrays = [t[b].numpy() for t in (z, *theta)]
        F, J = _kernel_regular.jacobian(*arrays)
        assert _relative_error(F, F_torch[b].numpy()) <= 1e-13
        assert _relative_error(J, J_torch[b].numpy()) <= 1e-13
        assert _relative_error(_kernel_regular.residual(*arrays), F_torch[b].numpy()) <= 1e-13


def test_the_lapack_helpers_report_failure_instead_of_raising():
    singular = np.array([[1.0, 2.0], [2.0, 4.0]])
    assert not _kernel_lapack.inverse(singular)[1]
    assert not _kernel_lapack.inverse(np.array([[np.nan, 0.0], [0.0, 1.0]]))[1]
    inverse, ok = _kernel_lapack.inverse(np.array([[2.0, 1.0], [1.0, 3.0]]))
    assert ok and np.allclose(inverse @ np.array([[2.0, 1.0], [1.0, 3.0]]), np.eye(2), atol=1e-15)
    assert not _kernel_lapack.positive_definite(np.array([[1.0, 2.0], [2.0, 1.0]]))
    assert _kernel_lapack.positive_definite(np.array([[2.0, 1.0], [1.0, 3.0]]))
    assert np.isnan(_kernel_lapack.symmetric_eigenvalues(np.array([[np.inf, 0.0], [0.0, 1.0]]))).all()


def _symmetric_matrices():
    """Symmetric matrices on both sides of definiteness: well and badly conditioned positive
    definite ones, indefinite and singular ones, and ones with a non-finite entry."""
    generator = np.random.default_rng(11)
    for size in (1, 2, 5, 9, 14):
        root = generator.standard_normal((size, size))
        positive = root @ root.T + 1e-3 * np.eye(size)
        yield positive
        yield positive + 1e6 * np.outer(root[0], root[0])
        yield positive - (np.linalg.eigvalsh(positive)[size // 2] + 1e-9) * np.eye(size)
        singular = positive.copy()
        singular[:, 0] = singular[0, :] = 0.0
        yield singular
        broken = positive.copy()
        broken[size - 1, size - 1] = np.nan
        yield broken


def test_the_loop_algebra_decides_and_inverts_as_lapack_does():
    for matrix in _symmetric_matrices():
        assert _kernel_algebra.positive_definite(matrix) == _kernel_lapack.positive_definite(matrix)
        inverse, ok = _kernel_algebra.symmetric_inverse(matrix)
        lapack_inverse, lapack_ok = _kernel_lapack.inverse(matrix)
        assert ok == lapack_ok
        if ok:
            assert np.array_equal(inverse, inverse.T)
            assert _relative_error(inverse, lapack_inverse) <= 1e-8 * np.linalg.cond(matrix)


@pytest.mark.parametrize("rows,inner,columns", [(3, 2, 4), (8, 8, 8), (9, 8, 8), (30, 30, 30)])
def test_the_loop_products_equal_numpys_on_both_sides_of_the_blas_size(rows, inner, columns):
    generator = np.random.default_rng(rows + inner + columns)
    A, B = generator.standard_normal((rows, inner)), generator.standard_normal((inner, columns))
    assert np.allclose(_kernel_algebra.ab(A, B), A @ B, rtol=1e-14, atol=1e-13)
    assert np.allclose(_kernel_algebra.atb(A.T.copy(), B), A @ B, rtol=1e-14, atol=1e-13)
    assert np.allclose(_kernel_algebra.abt(A, B.T.copy()), A @ B, rtol=1e-14, atol=1e-13)


def test_lu_factors_are_torchs_and_solve_as_torch_does():
    matrix = torch.randn(7, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    lu, pivots = np.zeros((7, 7)), np.zeros(7, np.int32)
    assert _kernel_lapack.lu_factor(matrix.numpy(), lu, pivots)
    torch_lu, torch_pivots = torch.linalg.lu_factor(matrix)
    assert torch.allclose(torch.from_numpy(lu).mT, torch_lu, atol=1e-14)
    assert torch.equal(torch.from_numpy(pivots), torch_pivots)
    rhs = np.arange(7.0)
    assert np.allclose(matrix.numpy() @ _kernel_lapack.lu_solve(lu, pivots, rhs), rhs, atol=1e-12)
    assert not _kernel_lapack.lu_factor(np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3, np.int32))


def _compare_points(compiled, reference, name):
    """Two KKTPoints of the same problems: the same regimes and Jacobian counts, and the same
    certified unknowns to rounding."""
    assert torch.equal(compiled.regime, reference.regime), name
    assert torch.equal(compiled.iterations, reference.iterations), name
    for regime in (robust_kkt.REGULAR, robust_kkt.SINGULAR):
        rows = compiled.regime == regime
        if bool(rows.any()):
            difference = (compiled.z[regime][rows] - reference.z[regime][rows]).abs().amax()
            assert difference <= 1e-9 * (1 + reference.z[regime][rows].abs().amax()), name


@pytest.mark.parametrize("name,problem", list(_families()), ids=lambda x: x if isinstance(x, str) else "")
def test_the_compiled_solve_equals_torchs_on_the_comparison(name, problem):
    theta = _theta(problem)
    compiled = _robust_newton.solve(*theta, compiled=True)
    reference = _robust_newton.solve(*theta, compiled=False)
    _compare_points(compiled, reference, name)
    nearby = (theta[0] * (1 + 1e-3), *theta[1:])
    _compare_points(
        _robust_newton.solve(*nearby, warm=compiled, compiled=True),
        _robust_newton.solve(*nearby, warm=reference, compiled=False),
        f"{name}, warm-started",
    )


def test_the_layers_gradients_through_the_compiled_kernel_equal_torchs(monkeypatch):
    """The backward pass solves with the kernel's LU factors as with torch's."""
    problem = robust_batch(8, seed=21)
    solve = _robust_newton.solve
    gradients = []
    for compiled in (True, False):
        monkeypatch.setattr(_robust_newton, "solve", functools.partial(solve, compiled=compiled))
        A = problem["A_bar"].clone().requires_grad_()
        s = robust_lqr(**(problem | {"A_bar": A}), sigma=0.1)
        (s.K.square().sum() + s.cost.sum()).backward()
        gradients.append(A.grad)
    assert torch.allclose(gradients[0], gradients[1], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("regime", [1, 2])
def test_the_compiled_certificate_accepts_an_optimum_and_rejects_it_perturbed(regime):
    p = paper_setting_problem(regime)
    mu = torch.cat([p["A_bar"], p["B_bar"]], -1)[None]
    theta = (mu, p["D"][None], p["Q"][None].contiguous(), p["R"][None].contiguous())
    point = _robust_newton.solve(*theta, compiled=True)
    assert int(point.regime) == regime
    z = point.z[regime][0].numpy()
    arrays = [t[0].numpy() for t in theta]
    certify = _kernel_regular.certify if regime == 1 else _kernel_singular.certify
    assert certify(z, *arrays)
    for index in (0, len(z) // 2, len(z) - 1):
        perturbed = z.copy()
        perturbed[index] += 1e-6 * (1 + abs(perturbed[index]))
        assert not certify(perturbed, *arrays)
        assert not bool(robust_kkt.certify(torch.from_numpy(perturbed)[None], *theta, regime))
    nan = z.copy()
    nan[0] = np.nan
    assert not certify(nan, *arrays)


def _fixed_gain_cases():
    """(problems, gains): the robust layer's own gains, the nominal LQR gains and a mix of the two,
    on batches of the paper's setting and of other shapes."""
    for seed, (n, m, D_range) in enumerate([(3, 3, (8.0, 20.0)), (2, 1, (8.0, 20.0)), (4, 2, (20.0, 60.0))]):
        problem = robust_batch(8, seed=30 + seed, n=n, m=m, D_range=D_range)
        robust = robust_lqr(**problem, sigma=1.0).K
        nominal = dare_lqr(problem["A_bar"], problem["B_bar"], problem["Q"], problem["R"]).K
        for K in (robust, nominal, 0.9 * robust + 0.1 * nominal):
            yield problem, K.detach()


def test_the_compiled_fixed_gain_bound_equals_the_certificate_sdps():
    """Newton's certified value of the robust program with K fixed against the SDP's (Clarabel,
    whose own accuracy is about 1e-8 relative here)."""
    certified_count = total = 0
    for problem, K in _fixed_gain_cases():
        theta = _theta(problem)
        n, m = theta[2].shape[-1], theta[3].shape[-1]
        values, certified = _kernel_fixed_gain.bounds(K.contiguous().numpy(), *(t.numpy() for t in theta))
        inputs = dict(zip(ROBUST_PARAMETERS, robust_program_inputs(*theta), strict=True))
        for b in range(len(K)):
            total += 1
            if not certified[b]:
                continue
            certified_count += 1
            reference = assessment._certificate_value(
                {k: v[b].numpy() for k, v in inputs.items()}, K[b].numpy(), ""
            )
            assert abs(values[b] - reference) <= 1e-6 * reference, (n, m, b)
    assert certified_count >= 0.9 * total


def test_a_fixed_gain_that_does_not_stabilise_the_nominal_model_has_an_infinite_bound():
    problem = robust_batch(2, seed=33)
    theta = _theta(problem)
    K = torch.zeros(2, 3, 3, dtype=torch.float64)
    A = theta[0][:, :, :3] * 3.0  # spectral radius 2.4 with K = 0
    mu = torch.cat([A, theta[0][:, :, 3:]], -1).contiguous()
    values, certified = _kernel_fixed_gain.bounds(K.numpy(), mu.numpy(), *(t.numpy() for t in theta[1:]))
    assert certified.all() and np.isinf(values).all()
    reference = assessment.worst_case_bound(
        A[0], theta[0][0, :, 3:], K[0], theta[2][0], theta[3][0], theta[1][0]
    )
    assert torch.isinf(reference)
