"""Every layer's gradients, for every input and the outputs cost, K and P / W, against central
finite differences (tests/gradcheck.py), on problems with n + m >= 6 (PSD blocks above 3)."""

import pytest
import torch

from robustlqr.assessment import stationary_cost
from robustlqr.experiments.problems import stable_system
from robustlqr.layers import (
    _clarabel_fix,
    _diffcp_corrections,
    _refinement,
    dare_lqr,
    finite_horizon_lqr,
    lmi_lqr,
    robust_lqr,
)
from robustlqr.programs import robust_program, robust_program_inputs
from tests.gradcheck import assert_gradients_match, directional_errors
from tests.systems import F64, paper_setting_problem, random_system, spd

TOLERANCE = 1e-4
SIZES = [(2, 1), (3, 3), (4, 2)]


def directions_for(inputs: dict, seed: int, symmetric=("Q", "R", "D")) -> dict:
    g = torch.Generator().manual_seed(seed)
    directions = {}
    for name, value in inputs.items():
        V = torch.randn(value.shape, dtype=F64, generator=g)
        if name in symmetric:
            V = (V + V.mT) / 2
        directions[name] = V / V.norm() * value.norm().clamp_min(1.0)
    return directions


def lqr_outputs(layer):
    def fn(A, B, Q, R, sigma):
        solution = layer(A, B, Q, R, sigma)
        return {"cost": solution.cost, "K": solution.K, "P": solution.P}

    return fn


def robust_outputs_by(method):
    def fn(A_bar, B_bar, Q, R, D, sigma):
        solution = robust_lqr(A_bar, B_bar, Q, R, D, sigma, method=method)
        return {"cost": solution.cost, "K": solution.K, "W": solution.W, "lam": solution.lam}

    return fn


robust_outputs = robust_outputs_by("sdp")


def nominal_problem(n, m, seed):
    A, B = random_system(n, m, seed)
    return {
        "A": A,
        "B": B,
        "Q": spd(n, seed + 1),
        "R": spd(m, seed + 2),
        "sigma": torch.tensor(0.3, dtype=F64),
    }


def robust_problem(n, m, seed, full_D=False):
    A, B = stable_system(n, m, seed)
    g = torch.Generator().manual_seed(seed)
    D = (
        spd(n + m, seed + 3, 40.0, 80.0)
        if full_D
        else torch.diag(40 + 40 * torch.rand(n + m, dtype=F64, generator=g))
    )
    return {
        "A_bar": A,
        "B_bar": B,
        "Q": spd(n, seed + 1),
        "R": spd(m, seed + 2),
        "D": D,
        "sigma": torch.tensor(0.1, dtype=F64),
    }


@pytest.mark.parametrize("n,m", SIZES)
def test_dare_lqr_gradients(n, m):
    inputs = nominal_problem(n, m, seed=10 * n + m)
    assert_gradients_match(
        f"dare_lqr n={n} m={m}", lqr_outputs(dare_lqr), inputs, directions_for(inputs, 1), 1e-4, TOLERANCE
    )


@pytest.mark.parametrize("n,m", SIZES)
def test_lmi_lqr_gradients(n, m):
    inputs = nominal_problem(n, m, seed=10 * n + m)
    assert_gradients_match(
        f"lmi_lqr n={n} m={m}", lqr_outputs(lmi_lqr), inputs, directions_for(inputs, 2), 1e-4, TOLERANCE
    )


@pytest.mark.parametrize("method", ["kkt", "sdp"])
@pytest.mark.parametrize("n,m,full_D", [(2, 1, False), (3, 3, False), (4, 2, False), (3, 3, True)])
def test_robust_lqr_gradients(n, m, full_D, method):
    inputs = robust_problem(n, m, seed=10 * n + m, full_D=full_D)
    label = f"robust_lqr ({method}) n={n} m={m} {'full' if full_D else 'diagonal'} D"
    fn = robust_outputs_by(method)
    assert_gradients_match(label, fn, inputs, directions_for(inputs, 3), 1e-3, TOLERANCE)


@pytest.mark.parametrize("regime", [1, 2])
def test_robust_lqr_kkt_gradients_in_each_regime(regime):
    """Problems of the paper's setting (D diagonal in [8, 20]) whose optimum is in each regime;
    the step stays small enough that no perturbed problem changes regime."""
    inputs = paper_setting_problem(regime)
    label = f"robust_lqr (kkt) regime {regime}"
    fn = robust_outputs_by("kkt")
    assert_gradients_match(label, fn, inputs, directions_for(inputs, 4), 1e-5, TOLERANCE)


@pytest.mark.parametrize("n,m", [(3, 3), (4, 2)])
def test_finite_horizon_lqr_gradients(n, m):
    problem = nominal_problem(n, m, seed=7)
    inputs = {k: problem[k] for k in "ABQR"}
    inputs["x0"] = torch.randn(n, dtype=F64, generator=torch.Generator().manual_seed(0))

    def fn(A, B, Q, R, x0):
        solution = finite_horizon_lqr(A, B, Q, R, x0, horizon=6)
        return {
            "cost": solution.cost,
            "K": solution.K,
            "states": solution.states,
            "actions": solution.actions,
        }

    assert_gradients_match(
        f"finite_horizon_lqr n={n} m={m}", fn, inputs, directions_for(inputs, 4), 1e-4, TOLERANCE
    )


def test_stationary_cost_gradients():
    A, B = stable_system(4, 2, seed=5)
    # away from the LQR gain, where dcost/dK would vanish and test nothing
    K = dare_lqr(A, B, spd(4, 1), spd(2, 2)).K + 0.05 * torch.randn(
        2, 4, dtype=F64, generator=torch.Generator().manual_seed(1)
    )
    assert float(torch.linalg.eigvals(A + B @ K).abs().max()) < 1
    inputs = {"A": A, "B": B, "K": K, "Q": spd(4, 1), "R": spd(2, 2), "sigma": torch.tensor(0.2, dtype=F64)}

    def fn(A, B, K, Q, R, sigma):
        return {"cost": stationary_cost(A, B, K, Q, R, sigma)}

    assert_gradients_match("stationary_cost", fn, inputs, directions_for(inputs, 5), 1e-4, TOLERANCE)


def _robust_outputs_through(solver_args):
    """The robust layer's outputs with the cvxpylayers layer called directly with these
    solver settings (no checks), for comparisons of settings."""

    def fn(A_bar, B_bar, Q, R, D, sigma):
        n, m = B_bar.shape[-2:]
        layer, _ = robust_program(n, m)
        inputs = robust_program_inputs(torch.cat([A_bar, B_bar], dim=-1), D, Q, R)
        Xi, lam = layer(*inputs, solver_args=solver_args)
        Xi = sigma[..., None, None] ** 2 * (Xi + Xi.mT) / 2
        W, Z = Xi[..., :n, :n], Xi[..., :n, n:]
        cost = (Q * W).sum((-2, -1)) + (R * Xi[..., n:, n:]).sum((-2, -1))
        return {"cost": cost, "K": torch.linalg.solve(W, Z).mT, "W": W, "lam": sigma**2 * lam}

    return fn


def test_default_cvxpylayers_settings_give_wrong_robust_gradients():
    """Guards the solver choice: SCS with the lsqr derivative (cvxpylayers' defaults) misses the
    true derivative of K by far more than the tolerance that the chosen settings meet."""
    inputs = robust_problem(3, 3, seed=33)
    errors = directional_errors(
        _robust_outputs_through({}), inputs, directions_for(inputs, 3), 1e-3, robust_outputs
    )
    worst_K = max(error for (_, out), error in errors.items() if out == "K")
    assert worst_K > 10 * TOLERANCE


def test_uncorrected_clarabel_duals_give_wrong_gradients(monkeypatch):
    """Guards the diffcp fix: with diffcp's own PSD inverse permutation, Clarabel's gradients
    are wrong (the LMI blocks have size > 3). Refinement is off here: it starts from the duals,
    and from scrambled ones it spoils the primal too, which the layer's checks then reject."""
    if not _clarabel_fix.original_is_broken():
        pytest.skip("this diffcp inverts the PSD permutation correctly")
    inputs = robust_problem(3, 3, seed=33)
    monkeypatch.setattr(_diffcp_corrections, "FIX_PERMUTATION", False)
    monkeypatch.setattr(_refinement, "MAX_NEWTON_STEPS", 0)
    errors = directional_errors(robust_outputs, inputs, directions_for(inputs, 3), 1e-3)
    assert max(errors.values()) > 100 * TOLERANCE
