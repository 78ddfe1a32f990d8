"""dare_lqr and lmi_lqr against scipy's DARE solver."""

import numpy as np
import pytest
import scipy.linalg
import torch

from robustlqr.implicit import stein_doubling
from robustlqr.layers import dare_lqr, lmi_lqr
from tests.systems import F64, random_system, spd

SIZES = [(2, 1), (3, 3), (4, 2), (6, 3)]
LAYERS = [dare_lqr, lmi_lqr]


def scipy_lqr(A, B, Q, R):
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return P, K


def relative(a, b) -> float:
    return float(np.abs(np.asarray(a) - b).max() / np.abs(b).max())


@pytest.mark.parametrize("layer", LAYERS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("n,m", SIZES)
def test_unbatched_matches_scipy(layer, n, m):
    A, B = random_system(n, m, seed=n * 7 + m)
    Q, R = spd(n, 1), spd(m, 2)
    solution = layer(A, B, Q, R, sigma=0.5)
    P, K = scipy_lqr(A.numpy(), B.numpy(), Q.numpy(), R.numpy())
    assert solution.P.shape == (n, n) and solution.K.shape == (m, n) and solution.cost.shape == ()
    assert relative(solution.P, P) <= 1e-6
    assert relative(solution.K, K) <= 1e-6
    assert float(solution.cost) == pytest.approx(0.25 * np.trace(P), rel=1e-6)


@pytest.mark.parametrize("layer", LAYERS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("n,m", SIZES)
def test_batched_matches_scipy(layer, n, m):
    A, B = random_system(n, m, seed=n * 11 + m, batch=(2, 3))
    Q, R = spd(n, 3), spd(m, 4)
    sigma = torch.tensor([0.1, 1.0, 2.0], dtype=F64)
    solution = layer(A, B, Q, R, sigma)
    assert solution.P.shape == (2, 3, n, n) and solution.K.shape == (2, 3, m, n)
    assert solution.cost.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            P, K = scipy_lqr(A[i, j].numpy(), B[i, j].numpy(), Q.numpy(), R.numpy())
            assert relative(solution.P[i, j], P) <= 1e-6
            assert relative(solution.K[i, j], K) <= 1e-6
            assert float(solution.cost[i, j]) == pytest.approx(float(sigma[j]) ** 2 * np.trace(P), rel=1e-6)


def test_lmi_lqr_agrees_with_dare_lqr_on_a_batch():
    A, B = random_system(3, 3, seed=5, batch=(16,))
    Q, R = spd(3, 1), spd(3, 2)
    exact, sdp = dare_lqr(A, B, Q, R), lmi_lqr(A, B, Q, R)
    assert relative(sdp.P, exact.P.numpy()) <= 1e-7
    assert relative(sdp.K, exact.K.numpy()) <= 1e-7


def test_closed_loop_of_the_gain_is_stable():
    A, B = random_system(4, 2, seed=9, batch=(32,))
    K = dare_lqr(A, B, spd(4, 1), spd(2, 2)).K
    assert float(torch.linalg.eigvals(A + B @ K).abs().max()) < 1


def test_each_element_of_a_batch_is_summed_as_it_would_be_alone():
    # One element's series never converges (NaN): the others still sum to their own answers,
    # as they would in batches of their own.
    F = torch.stack(
        [
            torch.full((2, 2), float("nan"), dtype=F64),
            0.5 * torch.eye(2, dtype=F64),
            0.9 * torch.eye(2, dtype=F64),
        ]
    )
    C = torch.eye(2, dtype=F64).expand(3, 2, 2)
    X, converged = stein_doubling(F, C)
    assert converged.tolist() == [False, True, True]
    for i in (1, 2):
        alone, _ = stein_doubling(F[i], C[i])
        assert torch.equal(X[i], alone)
        assert torch.allclose(X[i], torch.eye(2, dtype=F64) / (1 - F[i, 0, 0] ** 2), rtol=1e-12)


def test_a_series_that_overflows_stops_without_holding_up_a_slow_one():
    # 2 [[1, 1], [1, 1]]'s powers overflow to inf (never NaN); 0.999 I's series takes ~13
    # doublings: the first is reported diverged, the second summed.
    F = torch.stack([2 * torch.ones(2, 2, dtype=F64), 0.999 * torch.eye(2, dtype=F64)])
    X, converged = stein_doubling(F, torch.eye(2, dtype=F64).expand(2, 2, 2))
    assert converged.tolist() == [False, True]
    assert torch.allclose(X[1], torch.eye(2, dtype=F64) / (1 - 0.999**2), rtol=1e-9)
