"""Each typed error, raised by the input that should raise it, from every entry point."""

import math

import numpy as np
import pytest
import torch

from robustlqr import assessment, errors
from robustlqr.experiments.problems import stable_system
from robustlqr.implicit import stein
from robustlqr.layers import (
    _refinement,
    _robust_newton,
    dare_lqr,
    finite_horizon_lqr,
    lmi_lqr,
    robust_lqr,
    sdp,
)
from tests.systems import F64, eye

A, B = stable_system(2, 1, seed=0)
Q, R, D = eye(2), eye(1), 50.0 * eye(3)
NOMINAL = [dare_lqr, lmi_lqr]


def robust(**changes):
    arguments = {"A_bar": A, "B_bar": B, "Q": Q, "R": R, "D": D, "sigma": 0.1} | changes
    return robust_lqr(**arguments)


@pytest.mark.parametrize("layer", NOMINAL, ids=lambda f: f.__name__)
@pytest.mark.parametrize(
    "arguments, match",
    [
        ((torch.ones(2, 3, dtype=F64), B, Q, R), "A must be square"),
        ((A, torch.ones(3, 1, dtype=F64), Q, R), "B must have shape"),
        ((A, B, eye(3), R), "Q must have shape"),
        ((A, B, Q, eye(2)), "R must have shape"),
        ((torch.ones(2, dtype=F64), B, Q, R), "A must be a matrix"),
        ((A.expand(3, 2, 2), B.expand(4, 2, 1), Q, R), "batch dimensions do not broadcast"),
        (("not a matrix", B, Q, R), "not a numeric array"),
    ],
)
def test_shape_errors(layer, arguments, match):
    with pytest.raises(errors.ShapeError, match=match):
        layer(*arguments)


@pytest.mark.parametrize("layer", NOMINAL, ids=lambda f: f.__name__)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs(layer, bad):
    A_bad = A.clone()
    A_bad[0, 1] = bad
    with pytest.raises(errors.NonFiniteError, match="A contains NaN or infinity"):
        layer(A_bad, B, Q, R)
    Q_bad = Q.clone()
    Q_bad[1, 1] = bad
    with pytest.raises(errors.NonFiniteError, match="Q contains"):
        layer(A, B, Q_bad, R)


@pytest.mark.parametrize("layer", NOMINAL, ids=lambda f: f.__name__)
def test_definiteness_errors(layer):
    with pytest.raises(errors.NotPositiveDefiniteError, match="Q is not symmetric"):
        layer(A, B, torch.tensor([[1.0, 0.5], [0.0, 1.0]], dtype=F64), R)
    with pytest.raises(errors.NotPositiveDefiniteError, match="Q is not positive definite"):
        layer(A, B, torch.diag(torch.tensor([1.0, -1.0], dtype=F64)), R)
    with pytest.raises(errors.NotPositiveDefiniteError, match="R is not positive definite"):
        layer(A, B, Q, torch.zeros(1, 1, dtype=F64))
    with pytest.raises(errors.NotPositiveError, match=r"sigma must be positive at batch index \(1,\)"):
        layer(A, B, Q, R, torch.tensor([0.1, 0.0], dtype=F64))


@pytest.mark.parametrize("layer", NOMINAL, ids=lambda f: f.__name__)
def test_errors_name_the_argument_at_fault(layer):
    for arguments, field in (
        ((A, B, -Q, R), "Q"),
        ((A, B[:1], Q, R), "B"),
        ((A * math.inf, B, Q, R), "A"),
        ((A, B, Q, R, -1.0), "sigma"),
    ):
        with pytest.raises(errors.RobustLQRError) as raised:
            layer(*arguments)
        assert raised.value.field == field


def test_batch_index_is_reported():
    Qs = torch.stack([eye(2), -eye(2), eye(2)])
    with pytest.raises(errors.NotPositiveDefiniteError, match=r"batch index \(1,\)"):
        dare_lqr(A, B, Qs, R)


def test_robust_input_errors():
    with pytest.raises(errors.ShapeError, match="D must have shape"):
        robust(D=eye(2))
    with pytest.raises(errors.NotPositiveDefiniteError, match="D is not positive definite"):
        robust(D=torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=F64)))
    with pytest.raises(errors.NotPositiveError, match="sigma must be positive"):
        robust(sigma=-0.1)
    with pytest.raises(errors.NonFiniteError, match="D contains"):
        robust(D=D * math.nan)


UNSTABILISABLE = (torch.diag(torch.tensor([1.5, 0.5], dtype=F64)), torch.tensor([[0.0], [1.0]], dtype=F64))


@pytest.mark.parametrize("layer", NOMINAL, ids=lambda f: f.__name__)
def test_unstabilisable_system(layer):
    with pytest.raises(errors.NotStabilizableError, match="not stabilisable"):
        layer(*UNSTABILISABLE, Q, R)


@pytest.mark.parametrize("method", ["kkt", "sdp"])
def test_unstabilisable_nominal_model_in_the_robust_program(method):
    with pytest.raises(errors.NotStabilizableError):
        robust(A_bar=UNSTABILISABLE[0], B_bar=UNSTABILISABLE[1], method=method)


@pytest.mark.parametrize("method", ["kkt", "sdp"])
def test_infeasible_robust_problem(method):
    with pytest.raises(errors.InfeasibleError, match=r"the SDP is infeasible at batch index \(1,\)"):
        robust(D=torch.stack([D, 0.05 * eye(3)]), method=method)


@pytest.mark.parametrize("method", ["kkt", "sdp"])
def test_solver_stopped_early_is_an_inaccurate_solution(monkeypatch, method):
    """For "kkt": Newton given no iterations certifies nothing, so the SDP fallback runs (and,
    stopped early too, fails its checks)."""
    monkeypatch.setattr(_robust_newton, "MAX_ITERATIONS", {1: 0, 2: 0})
    monkeypatch.setitem(sdp.SOLVER_ARGS, "max_iter", 2)
    monkeypatch.setattr(_refinement, "MAX_NEWTON_STEPS", 0)
    with pytest.raises(errors.InaccurateSolutionError, match="failed its checks"):
        robust(method=method)
    with pytest.raises(errors.InaccurateSolutionError, match="failed its checks"):
        lmi_lqr(A, B, Q, R)


def test_unstable_closed_loop_in_a_stein_equation():
    with pytest.raises(errors.UnstableClosedLoopError):
        stein(1.1 * eye(2), eye(2))


def test_evaluation_input_errors():
    K = torch.zeros(1, 2, dtype=F64)
    with pytest.raises(errors.ShapeError, match="K must have shape"):
        assessment.stationary_cost(A, B, torch.zeros(2, 2, dtype=F64), Q, R)
    with pytest.raises(errors.NotPositiveDefiniteError, match="D is not symmetric"):
        assessment.worst_case_bound(A, B, K, Q, R, torch.triu(torch.ones(3, 3, dtype=F64)) + eye(3))
    with pytest.raises(errors.ShapeError, match="x0 must have shape"):
        finite_horizon_lqr(A, B, Q, R, torch.zeros(3, dtype=F64), horizon=5)
    with pytest.raises(errors.ShapeError, match="horizon must be a positive integer"):
        finite_horizon_lqr(A, B, Q, R, torch.zeros(2, dtype=F64), horizon=0)


def test_second_derivatives_through_a_fixed_point_are_refused():
    Q_leaf = Q.clone().requires_grad_(True)
    (gradient,) = torch.autograd.grad(dare_lqr(A, B, Q_leaf, R).cost, Q_leaf, create_graph=False)
    assert torch.isfinite(gradient).all()
    with pytest.raises(NotImplementedError, match="first derivatives only"):
        torch.autograd.grad(dare_lqr(A, B, Q_leaf, R).cost, Q_leaf, create_graph=True)


def test_empty_batches_and_bad_horizons_and_counts():
    with pytest.raises(errors.ShapeError, match="batch is empty"):
        dare_lqr(A.expand(0, 2, 2), B, Q, R)
    with pytest.raises(errors.ShapeError, match="horizon must be a positive integer"):
        assessment.rollout(A, B, torch.zeros(1, 2, dtype=F64), Q, R, torch.zeros(2, dtype=F64), horizon=2.5)
    with pytest.raises(errors.ShapeError, match="count must be a positive integer"):
        assessment.sample_models(A, B, D, 2.5)
    with pytest.raises(errors.ShapeError, match="batch dimensions do not broadcast"):
        assessment.spectral_radius(A.expand(3, 2, 2), B.expand(4, 2, 1), torch.zeros(1, 2, dtype=F64))
    with pytest.raises(errors.ShapeError, match="complex"):
        dare_lqr(A.to(torch.complex128), B, Q, R)
    with pytest.raises(errors.ShapeError, match="K is not a numeric array"):
        assessment.spectral_radius(A, B, [[0.0], [0.0, 0.0]])  # ragged, found by the API fuzzer
    with pytest.raises(errors.ShapeError, match="complex"):
        assessment.spectral_radius(A, B, [[1j, 0.0]])
    assert finite_horizon_lqr(A, B, Q, R, torch.zeros(2, dtype=F64), horizon=np.int64(3)).K.shape == (3, 1, 2)


def test_diverging_plans_and_rollouts_are_not_nan():
    growing = torch.diag(torch.tensor([2.0, 0.5], dtype=F64))
    with pytest.raises(errors.InaccurateSolutionError, match="overflowed"):
        finite_horizon_lqr(growing, UNSTABILISABLE[1], Q, R, torch.ones(2, dtype=F64), horizon=600)
    K = torch.zeros(1, 2, dtype=F64)
    run = assessment.rollout(growing, UNSTABILISABLE[1], K, Q, R, torch.ones(2, dtype=F64), horizon=1100)
    assert not torch.isnan(run.costs).any() and run.costs[-1] == float("inf")


def test_extreme_sigma_gives_the_same_gain_or_a_typed_error():
    K = robust(sigma=1.0).K
    assert torch.allclose(robust(sigma=1e-150).K, K)
    with pytest.raises(errors.NonFiniteError, match="rescale sigma"):
        robust(sigma=1e160)


def test_small_asymmetry_of_a_small_matrix_is_refused():
    with pytest.raises(errors.NotPositiveDefiniteError, match="Q is not symmetric"):
        dare_lqr(A, B, 1e-9 * torch.tensor([[1.0, 1.0], [0.0, 1.0]], dtype=F64), R)
