"""The robust layer's Newton method (method="kkt") against the SDP (method="sdp"), its certificate,
its fallback, warm starts and the closed-form Jacobian."""

import functools

import pytest
import torch

from robustlqr.experiments.problems import feasible_problems, stable_system
from robustlqr.layers import _newton, _robust_newton, robust_kkt, robust_lqr
from tests.systems import F64, eye, paper_setting_problem, robust_batch, spd

COST_TOLERANCE = 1e-8
GAIN_TOLERANCE = 1e-6


def _families():
    """(name, robust_lqr arguments) of the comparison, 232 problems in all."""
    yield "paper setting n=m=3", robust_batch(96, seed=1)
    yield "Table 1 setting (D in [20, 60])", robust_batch(32, seed=2, D_range=(20.0, 60.0))
    for d in (15.0, 50.0, 400.0):
        A, B = stable_system(3, 2, seed=int(d), batch=(32,))
        draws = {"A_bar": A, "B_bar": B, "Q": eye(3), "R": eye(2), "D": d * eye(5).expand(32, 5, 5)}
        yield f"D = {d:g} I, n=3 m=2", feasible_problems(draws, 16)
    A, B = stable_system(4, 2, seed=7, batch=(48,))
    D = torch.stack([spd(6, seed, 15.0, 60.0) for seed in range(48)])
    draws = {"A_bar": A, "B_bar": B, "Q": spd(4, 1), "R": spd(2, 2), "D": D}
    yield "random full D, n=4 m=2", feasible_problems(draws, 24)
    yield "n=6 m=3", robust_batch(16, seed=3, n=6, m=3, D_range=(30.0, 80.0))
    yield "n=2 m=1", robust_batch(16, seed=4, n=2, m=1)


def _relative(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a - b).flatten(1).abs().amax(1) / b.flatten(1).abs().amax(1)


@pytest.mark.parametrize("name,problem", list(_families()), ids=lambda x: x if isinstance(x, str) else "")
def test_newton_agrees_with_the_sdp(name, problem):
    kkt = robust_lqr(**problem, sigma=0.1)
    sdp = robust_lqr(**problem, sigma=0.1, method="sdp")
    certified = ~kkt.fell_back
    assert certified.float().mean() >= 0.85, (
        f"{name}: only {int(certified.sum())} of {len(certified)} certified"
    )
    cost_error = ((kkt.cost - sdp.cost).abs() / sdp.cost)[certified].max()
    gain_error = _relative(kkt.K, sdp.K)[certified].max()
    assert cost_error <= COST_TOLERANCE
    assert gain_error <= GAIN_TOLERANCE
    # Where the SDP solved it, the element is the SDP's answer exactly.
    assert torch.equal(kkt.K[~certified], sdp.K[~certified])


def test_both_regimes_occur_in_the_papers_setting():
    regimes = robust_lqr(**robust_batch(96, seed=1), sigma=0.1).regime
    assert int((regimes == robust_kkt.REGULAR).sum()) > 48
    assert int((regimes == robust_kkt.SINGULAR).sum()) > 0


def test_regime_two_is_singular_and_regime_one_is_not():
    for regime in (1, 2):
        p = paper_setting_problem(regime)
        s = robust_lqr(**p)
        block = s.lam / p["sigma"] ** 2 * p["D"] - s.Xi / p["sigma"] ** 2
        smallest = torch.linalg.eigvalsh(block)[0] / torch.linalg.eigvalsh(block)[-1]
        assert (smallest < 1e-9) == (regime == 2)


def _certified_point(regime):
    p = paper_setting_problem(regime)
    mu = torch.cat([p["A_bar"], p["B_bar"]], -1)[None]
    theta = (mu, p["D"][None], p["Q"][None].contiguous(), p["R"][None].contiguous())
    point = _robust_newton.solve(*theta)
    assert int(point.regime) == regime
    return point.z[regime], theta


@pytest.mark.parametrize("regime", [1, 2])
def test_the_certificate_rejects_a_perturbed_solution(regime):
    z, theta = _certified_point(regime)
    assert bool(robust_kkt.certify(z, *theta, regime))
    for index in (0, z.shape[-1] // 2, z.shape[-1] - 1):  # a gain entry, a W or P entry, the last
        perturbed = z.clone()
        perturbed[:, index] += 1e-6 * (1 + perturbed[:, index].abs())
        assert not bool(robust_kkt.certify(perturbed, *theta, regime))


def test_a_rejected_element_falls_back_to_the_sdp(monkeypatch):
    """A Newton answer spoilt after the fact (for one problem of the batch, in every attempt) is
    caught by the certificate; the SDP solves that element and the solution says so; the others
    keep Newton's answer. (On the torch path, where Newton's answer can be reached from here; the
    compiled path's certificate is the one tested in test_kernel.)"""
    problem = robust_batch(4, seed=5, D_range=(30.0, 60.0))
    spoilt_D = problem["D"][1]
    solve = _newton.solve

    def spoilt(fun, jacobian, z0, theta, *args, **kwargs):
        result = solve(fun, jacobian, z0, theta, *args, **kwargs)
        rows = (theta[1] == spoilt_D).flatten(1).all(1)
        result.z[rows, 0] += 1e-5
        return result

    monkeypatch.setattr(_newton, "solve", spoilt)
    monkeypatch.setattr(_robust_newton, "solve", functools.partial(_robust_newton.solve, compiled=False))
    kkt = robust_lqr(**problem, sigma=0.1)
    sdp = robust_lqr(**problem, sigma=0.1, method="sdp")
    assert kkt.fell_back.tolist() == [False, True, False, False]
    assert kkt.regime[1] == 0
    assert torch.equal(kkt.K[1], sdp.K[1])
    assert _relative(kkt.K, sdp.K).max() <= GAIN_TOLERANCE


def test_gradients_flow_through_fallen_back_elements(monkeypatch):
    monkeypatch.setattr(_robust_newton, "MAX_ITERATIONS", {1: 0, 2: 0})
    problem = robust_batch(2, seed=6, D_range=(30.0, 60.0))
    A = problem["A_bar"].clone().requires_grad_()
    s = robust_lqr(**(problem | {"A_bar": A}), sigma=0.1)
    assert bool(s.fell_back.all())
    (s.K.sum() + s.cost.sum()).backward()
    assert torch.isfinite(A.grad).all() and bool(A.grad.abs().sum() > 0)


def test_a_warm_start_takes_fewer_jacobians_and_gives_the_same_answer():
    problem = robust_batch(32, seed=8)
    first = robust_lqr(**problem, sigma=0.1)
    nearby = problem | {"A_bar": problem["A_bar"] * (1 + 1e-3)}
    cold = robust_lqr(**nearby, sigma=0.1)
    warm = robust_lqr(**nearby, sigma=0.1, warm_start=first)
    assert warm.iterations.sum() < 0.7 * cold.iterations.sum()
    assert bool(((cold.regime != 0) <= (warm.regime != 0)).all())  # nothing certified is lost
    both = ~warm.fell_back & ~cold.fell_back
    assert _relative(warm.K, cold.K)[both].max() <= 1e-10


def test_a_warm_start_from_the_sdps_answer_is_certified_in_fewer_jacobians(monkeypatch):
    """Elements the SDP solved (here all: Newton given no iterations) restart Newton next time
    from the SDP's answer, with the duals fitted to it."""
    problem = robust_batch(16, seed=11)
    with monkeypatch.context() as patch:
        patch.setattr(_robust_newton, "MAX_ITERATIONS", {1: 0, 2: 0})
        first = robust_lqr(**problem, sigma=0.1)
    assert bool(first.fell_back.all())
    cold = robust_lqr(**problem, sigma=0.1)
    warm = robust_lqr(**problem, sigma=0.1, warm_start=first)
    assert int((~warm.fell_back).sum()) >= int((~cold.fell_back).sum())
    assert warm.iterations.sum() < 0.7 * cold.iterations.sum()
    both = ~warm.fell_back & ~cold.fell_back
    assert _relative(warm.K, cold.K)[both].max() <= 1e-10


def test_a_warm_start_of_another_batch_shape_is_refused():
    first = robust_lqr(**robust_batch(2, seed=9), sigma=0.1)
    with pytest.raises(ValueError, match="warm_start has batch shape"):
        robust_lqr(**robust_batch(3, seed=9), sigma=0.1, warm_start=first)


def _forward_mode_jacobian(z, theta, regime):
    """dF/dz by torch's forward-mode differentiation of robust_kkt.residual, one unit tangent of z
    at a time: the reference the closed forms are checked against."""
    columns = [
        torch.func.jvp(
            lambda point: robust_kkt.residual(point, *theta, regime), (z,), (tangent.expand_as(z),)
        )[1]
        for tangent in torch.eye(z.shape[-1], dtype=z.dtype)
    ]
    return torch.stack(columns, dim=-1)


def _point_near_the_start(theta, regime):
    z = _robust_newton.start_at_margin(
        _robust_newton.nominal_parts(*theta), theta[1], _robust_newton.START_MARGIN
    )
    if regime == robust_kkt.SINGULAR:
        z = _robust_newton.switch_to_singular(z, *theta)
    return z + 1e-2 * torch.randn(z.shape, dtype=F64, generator=torch.Generator().manual_seed(regime))


@pytest.mark.parametrize("regime", [1, 2])
@pytest.mark.parametrize("n,m", [(3, 3), (4, 2), (2, 1)])
def test_the_closed_form_jacobian_equals_forward_mode_differentiation(n, m, regime):
    problem = robust_batch(8, seed=10 * n + m, n=n, m=m)
    mu = torch.cat([problem["A_bar"], problem["B_bar"]], -1)
    theta = (mu, problem["D"], problem["Q"].contiguous(), problem["R"].contiguous())
    z = _point_near_the_start(theta, regime)
    reference = _forward_mode_jacobian(z, theta, regime)
    F, J = robust_kkt.jacobian(z, *theta, regime)
    assert torch.allclose(F, robust_kkt.residual(z, *theta, regime), rtol=1e-12, atol=1e-12)
    assert ((J - reference).abs().amax((-2, -1)) <= 1e-11 * reference.abs().amax((-2, -1))).all()


@pytest.mark.parametrize("regime", [1, 2])
def test_the_envelope_gradient_of_the_bound_equals_the_implicit_one(regime):
    """d cost / d theta by the envelope theorem (no solve) against the same cost computed from K
    and W, whose gradients come from the implicit function theorem."""
    p = paper_setting_problem(regime)
    leaves = {k: v.clone().requires_grad_() for k, v in p.items() if k != "sigma"}
    s = robust_lqr(**leaves, sigma=p["sigma"])
    n = p["Q"].shape[-1]
    through_gain = (leaves["Q"] * s.Xi[:n, :n]).sum() + (leaves["R"] * s.Xi[n:, n:]).sum()
    envelope = torch.autograd.grad(s.cost, list(leaves.values()), retain_graph=True)
    implicit = torch.autograd.grad(through_gain, list(leaves.values()))
    for name, a, b in zip(leaves, envelope, implicit, strict=True):
        assert torch.allclose(a, b, rtol=1e-8, atol=1e-10), name
