"""Controller views: closed-loop poles, responses, and their spread over sampled models."""

import math

import numpy as np
import pytest
import torch

from robustlqr import assessment, closed_loop
from robustlqr.errors import ArgumentError, ShapeError
from robustlqr.layers import dare_lqr
from tests.systems import F64, eye, random_system

DT = 0.1


def euler_double_integrator():
    """x = (position, velocity), x' = [[1, dt], [0, 1]] x + [[0], [dt]] u."""
    A = torch.tensor([[1.0, DT], [0.0, 1.0]], dtype=F64)
    B = torch.tensor([[0.0], [DT]], dtype=F64)
    return A, B


def test_poles_of_a_double_integrator_with_a_known_gain_are_the_roots_of_its_polynomial():
    A, B = euler_double_integrator()
    a, b = 4.0, 3.0
    K = torch.tensor([[-a, -b]], dtype=F64)
    poles = closed_loop.closed_loop_poles(A, B, K)
    # A + B K = [[1, dt], [-a dt, 1 - b dt]]: lambda^2 - (2 - b dt) lambda + (1 - b dt + a dt^2).
    trace, determinant = 2 - b * DT, 1 - b * DT + a * DT**2
    discriminant = trace**2 - 4 * determinant
    assert discriminant < 0  # a complex pair, of modulus sqrt(determinant)
    root = complex(trace / 2, math.sqrt(-discriminant) / 2)
    assert poles.dtype == torch.complex128 and poles.shape == (2,)
    assert sorted(poles.tolist(), key=lambda z: z.imag) == pytest.approx([root.conjugate(), root], abs=1e-14)
    assert poles.abs().tolist() == pytest.approx([math.sqrt(determinant)] * 2, rel=1e-14)
    expected = np.linalg.eigvals(A.numpy() + B.numpy() @ K.numpy())
    assert sorted(poles.tolist(), key=lambda z: z.imag) == pytest.approx(
        sorted(expected, key=lambda z: z.imag)
    )


def test_poles_are_batched_and_sorted_largest_modulus_first():
    A, B = random_system(4, 2, seed=3, batch=(5,))
    K = dare_lqr(A, B, eye(4), eye(2)).K
    poles = closed_loop.closed_loop_poles(A, B, K)
    assert poles.shape == (5, 4)
    moduli = poles.abs()
    assert bool((moduli[:, :-1] >= moduli[:, 1:]).all())
    assert torch.allclose(moduli[:, 0], assessment.spectral_radius(A, B, K), rtol=1e-12)
    for i in range(5):
        expected = np.linalg.eigvals((A[i] + B[i] @ K[i]).numpy())
        assert sorted(np.abs(expected)) == pytest.approx(sorted(moduli[i].tolist()), rel=1e-10)


def test_a_response_matches_an_explicit_loop():
    A, B = random_system(3, 2, seed=4)
    K = dare_lqr(A, B, eye(3), eye(2)).K
    x0 = torch.tensor([1.0, -2.0, 0.5], dtype=F64)
    d = torch.tensor([0.3, -0.7], dtype=F64)
    response = closed_loop.closed_loop_response(A, B, K, x0, 12, disturbance=d)
    assert response.states.shape == (13, 3) and response.actions.shape == (12, 2)
    x = x0.numpy()
    An, Bn, Kn, dn = A.numpy(), B.numpy(), K.numpy(), d.numpy()
    for t in range(12):
        u = Kn @ x + dn
        assert response.actions[t].numpy() == pytest.approx(u, rel=1e-12, abs=1e-14)
        x = An @ x + Bn @ u
        assert response.states[t + 1].numpy() == pytest.approx(x, rel=1e-12, abs=1e-14)
    assert torch.equal(response.states[0], x0)
    # Without a disturbance: u = K x, x' = (A + B K) x.
    free = closed_loop.closed_loop_response(A, B, K, x0, 3)
    F = (A + B @ K).numpy()
    assert free.states[3].numpy() == pytest.approx(F @ F @ F @ x0.numpy(), rel=1e-12)
    assert free.actions[1].numpy() == pytest.approx(Kn @ F @ x0.numpy(), rel=1e-12)


def test_a_step_response_settles_where_the_closed_loop_balances_the_disturbance():
    A, B = euler_double_integrator()
    K = dare_lqr(A, B, eye(2), eye(1)).K
    d = torch.tensor([1.0], dtype=F64)
    response = closed_loop.closed_loop_response(A, B, K, torch.zeros(2, dtype=F64), 400, disturbance=d)
    # x = (A + B K) x + B d at rest: x = (I - A - B K)^-1 B d.
    steady = torch.linalg.solve(eye(2) - A - B @ K, B @ d)
    assert torch.allclose(response.states[-1], steady, rtol=1e-9)
    assert torch.allclose(response.actions[-1], K @ steady + d, atol=1e-9)


def test_responses_broadcast_over_sampled_models_and_initial_states():
    A, B = random_system(3, 1, seed=5, batch=(4, 1))
    K = torch.zeros(1, 3, dtype=F64)
    x0 = torch.randn(2, 3, dtype=F64, generator=torch.Generator().manual_seed(0))
    response = closed_loop.closed_loop_response(A, B, K, x0, 5)
    assert response.states.shape == (4, 2, 6, 3) and response.actions.shape == (4, 2, 5, 1)
    one = closed_loop.closed_loop_response(A[2, 0], B[2, 0], K, x0[1], 5)
    assert torch.allclose(response.states[2, 1], one.states, rtol=1e-14)


def test_an_unstable_closed_loop_grows_and_diverges_to_infinity_not_nan():
    A = 1.1 * eye(2)
    B = torch.zeros(2, 1, dtype=F64)
    K = torch.zeros(1, 2, dtype=F64)
    response = closed_loop.closed_loop_response(A, B, K, torch.tensor([1.0, 0.0], dtype=F64), 30)
    norms = torch.linalg.vector_norm(response.states, dim=-1)
    assert norms.tolist() == pytest.approx([1.1**t for t in range(31)], rel=1e-12)
    assert closed_loop.closed_loop_poles(A, B, K).abs().tolist() == pytest.approx([1.1, 1.1])
    # 1e10^40 overflows float64: +inf, and no NaN from inf - inf along the way.
    A = torch.tensor([[1e10, -1e10], [1e10, 1e10]], dtype=F64)
    diverged = closed_loop.closed_loop_response(A, B, K, torch.tensor([1.0, 1.0], dtype=F64), 40)
    assert not bool(diverged.states.isnan().any()) and bool(diverged.states[-1].isinf().all())


def test_unit_responses_run_each_state_coordinate_then_each_input_step():
    A, B = random_system(3, 2, seed=6)
    K = dare_lqr(A, B, eye(3), eye(2)).K
    responses = closed_loop.unit_responses(A, B, K, 7)
    assert responses.states.shape == (5, 8, 3) and responses.actions.shape == (5, 7, 2)
    for i in range(3):
        x0 = eye(3)[i]
        expected = closed_loop.closed_loop_response(A, B, K, x0, 7)
        assert torch.allclose(responses.states[i], expected.states, rtol=1e-14)
    for j in range(2):
        step = closed_loop.closed_loop_response(A, B, K, torch.zeros(3, dtype=F64), 7, disturbance=eye(2)[j])
        assert torch.allclose(responses.states[3 + j], step.states, rtol=1e-14)
        assert torch.allclose(responses.actions[3 + j], step.actions, rtol=1e-14)
    batched = closed_loop.unit_responses(torch.stack([A, A]), torch.stack([B, B]), K, 7)
    assert batched.states.shape == (2, 5, 8, 3) and torch.equal(batched.states[1], responses.states)


def test_the_spread_over_a_tiny_set_is_the_nominal_loop():
    A, B = euler_double_integrator()
    K = dare_lqr(A, B, eye(2), eye(1)).K
    D = 1e16 * eye(3)  # radius 1e-8
    spread = closed_loop.spread(A, B, K, D, 20, 30, generator=torch.Generator().manual_seed(1))
    assert spread.samples == 20 and spread.A.shape == (20, 2, 2) and spread.poles.shape == (20, 2)
    radius = float(assessment.spectral_radius(A, B, K))
    assert spread.fraction_stable == 1.0
    for value in (spread.radius_min, spread.radius_median, spread.radius_max):
        assert value == pytest.approx(radius, rel=1e-6)
    nominal = torch.linalg.vector_norm(closed_loop.unit_responses(A, B, K, 30).states, dim=-1)
    assert spread.state_norms.shape == (3, 3, 31)
    for band in spread.state_norms:
        assert torch.allclose(band, nominal, rtol=1e-5, atol=1e-10)


def test_the_spread_is_the_percentiles_of_the_sampled_models_responses():
    A, B = random_system(2, 1, seed=7)
    K = dare_lqr(A, B, eye(2), eye(1)).K
    D = 30.0 * eye(3)
    spread = closed_loop.spread(A, B, K, D, 41, 15, generator=torch.Generator().manual_seed(2))
    again = closed_loop.spread(A, B, K, D, 41, 15, generator=torch.Generator().manual_seed(2))
    assert torch.equal(spread.state_norms, again.state_norms)  # a fixed seed: the same models
    # The models are sample_models' own draws from the same generator.
    A_s, B_s = assessment.sample_models(A, B, D, 41, generator=torch.Generator().manual_seed(2))
    assert torch.equal(spread.A, A_s) and torch.equal(spread.B, B_s)
    radii = assessment.spectral_radius(A_s, B_s, K)
    assert torch.allclose(spread.spectral_radii, radii, rtol=1e-12)
    assert spread.fraction_stable == pytest.approx(float((radii < 1).to(F64).mean()))
    assert spread.radius_min == pytest.approx(float(radii.min()))
    assert spread.radius_max == pytest.approx(float(radii.max()))
    assert spread.radius_median == pytest.approx(float(np.sort(radii.numpy())[20]))  # 21st of 41
    norms = torch.linalg.vector_norm(closed_loop.unit_responses(A_s, B_s, K, 15).states, dim=-1).numpy()
    for p, band in zip(closed_loop.PERCENTILES, spread.state_norms, strict=True):
        expected = np.percentile(norms, p, axis=0, method="lower")
        assert band.numpy() == pytest.approx(expected, rel=1e-10)
    assert bool((spread.state_norms[0] <= spread.state_norms[1]).all())
    assert bool((spread.state_norms[1] <= spread.state_norms[2]).all())


def test_a_wide_set_has_unstable_models_and_infinite_upper_bands():
    A, B = euler_double_integrator()
    K = dare_lqr(A, B, eye(2), eye(1)).K
    spread = closed_loop.spread(A, B, K, eye(3), 60, 500, generator=torch.Generator().manual_seed(3))
    assert 0 < spread.fraction_stable < 1 and spread.radius_max > 1
    assert not bool(spread.state_norms.isnan().any())
    assert spread.state_norms[-1, 0, -1] > 1e6 and spread.state_norms[0, 0, -1] < 1


def test_relative_error_and_argument_checks():
    K_star = torch.tensor([[3.0, 4.0]], dtype=F64)
    assert closed_loop.relative_error(torch.tensor([[3.0, 5.0]], dtype=F64), K_star) == pytest.approx(0.2)
    assert closed_loop.relative_error([[1.0, 0.0]], [[0.0, 0.0]]) == pytest.approx(1.0)
    with pytest.raises(ShapeError) as error:
        closed_loop.relative_error([[1.0, 2.0, 3.0]], K_star)
    assert error.value.field == "K"
    A, B = euler_double_integrator()
    with pytest.raises(ShapeError) as error:
        closed_loop.closed_loop_response(A, B, [[0.0, 0.0]], [1.0, 0.0, 0.0], 3)
    assert error.value.field == "x0"
    with pytest.raises(ShapeError) as error:
        closed_loop.closed_loop_response(A, B, [[0.0, 0.0]], [1.0, 0.0], 3, disturbance=[1.0, 2.0])
    assert error.value.field == "disturbance"
    with pytest.raises(ShapeError) as error:
        closed_loop.closed_loop_response(A, B, [[0.0, 0.0]], [1.0, 0.0], 0)
    assert error.value.field == "steps"
    with pytest.raises(ShapeError) as error:
        closed_loop.spread(A, B, [[0.0, 0.0]], eye(3), 0, 5)
    assert error.value.field == "samples"
    with pytest.raises(ArgumentError) as error:
        closed_loop.spread(A, B, [[0.0, 0.0]], eye(3), 5, 5, percentiles=(50.0, 101.0))
    assert error.value.field == "percentiles"
