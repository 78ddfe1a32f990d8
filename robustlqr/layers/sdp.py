"""The SDP layers: LMI-LQR and the robust program (`robustlqr.programs`) solved, checked and
differentiated through cvxpylayers.

Solver choice: Clarabel (an interior-point method) through diffcp, derivatives in diffcp's
`dense` mode, with diffcp's PSD-permutation bug corrected (`_clarabel_fix`; both corrections
are in force only around the solves, `_diffcp_corrections.corrected`). Measured on a
2-core machine (`docs/robust-program.md` and `rlqr experiment table1`):

- SCS, cvxpylayers' default, with the default `lsqr` derivative: directional derivatives of the
  robust cost 30 % off, derivatives of K with the wrong sign; the robust layer takes about 6 s
  forward on a batch of 128. SCS's tolerance (1e-4) caps the accuracy of everything downstream.
- `mode="dense"` solves the derivative's linear system exactly: gradients agree with central
  finite differences (the tests check 1e-4 relative); it is what lsqr only approximates.
- Clarabel is about 10 to 30 times faster than SCS here, but diffcp 1.1.9 scrambles its duals
  for PSD cones of size >= 4, which both layers have. `_clarabel_fix` detects that by behaviour
  and corrects it; a diffcp without the bug is left alone.
- Clarabel's answer determines K only to about 1e-6 on some problems (its final residuals stall
  near 1e-8 whatever the tolerances), too coarse for finite-difference checks and for a
  learner's steps. `_refinement` polishes each solution with Newton steps on diffcp's residual
  map, to about 1e-13, at a third of the forward time; Clarabel itself then runs at its default
  tolerance 1e-8.
- The tests keep comparisons showing that the uncorrected permutation and cvxpylayers' default
  settings give wrong gradients.

`mode` is passed only when a gradient is needed: diffcp's solve-only path hands unknown keys to
the cone solver, which rejects `mode`.

Clarabel reports no status through cvxpylayers, so each solution is checked here: constraint
residuals, and a bound against the exact DARE (the nominal LQR cost is a lower bound on the
robust cost; P of LMI-LQR must solve the DARE). A solution that fails is solved again by cvxpy
alone to read the solver's status, which decides between `InfeasibleError` and
`InaccurateSolutionError`.

`robust_sdp` solves the robust program for sigma = 1 (the layer, `robust.robust_lqr`, scales by
sigma^2 after): the reference for the Newton method of `robust_kkt` and its fallback.
"""

from collections.abc import Callable
from typing import NoReturn

import cvxpy as cp
import numpy as np
import numpy.typing as npt
import torch

from robustlqr import _checks
from robustlqr._checks import ArrayLike
from robustlqr.errors import (
    InaccurateSolutionError,
    InfeasibleError,
    NotStabilizableError,
    SolverCrashedError,
    solver_crashes_as_errors,
)
from robustlqr.layers._diffcp_corrections import corrected
from robustlqr.layers.dare import LQRSolution, dare_lqr, dare_residual, is_stabilisable, lqr_gain
from robustlqr.layers.robust_kkt import lmi_matrix, min_eigenvalue_relative
from robustlqr.programs import ROBUST_PARAMETERS, lmi_lqr_program, robust_program, robust_program_inputs

SOLVER_ARGS = {
    "solve_method": "Clarabel",
    "tol_gap_abs": 1e-8,
    "tol_gap_rel": 1e-8,
    "tol_feas": 1e-8,
    "max_iter": 200,
    # One problem after another, not diffcp's thread per core: the layers run on one thread (a
    # worker per core), and for the few elements the robust layer hands over, starting the pool
    # and limiting its BLAS threads cost more than the solves (about 10 of 19 ms for 3 problems).
    "n_jobs_forward": 1,
}
GRADIENT_ARGS = {"mode": "dense", "n_jobs_backward": 1}
LMI_LQR_RESIDUAL_TOLERANCE = 1e-6
ROBUST_FEASIBILITY_TOLERANCE = 1e-7
NOMINAL_BOUND_TOLERANCE = 1e-6


def _solve_args(inputs: list[torch.Tensor]) -> dict[str, object]:
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in inputs)
    return {**SOLVER_ARGS, **GRADIENT_ARGS} if needs_grad else dict(SOLVER_ARGS)


def _flat(tensor: torch.Tensor, batch: torch.Size, core: int) -> torch.Tensor:
    """Broadcast to the batch and flatten the batch into one dimension, as cvxpylayers wants."""
    shape = tensor.shape[tensor.ndim - core :]
    return tensor.expand(*batch, *shape).reshape(-1, *shape)


def _status_of(problem: cp.Problem, values: dict[str, npt.NDArray[np.float64]]) -> str:
    """The status Clarabel reports for the problem alone, at the layer's tolerances."""
    for parameter in problem.parameters():
        parameter.value = values[parameter.name()]
    tolerances = {key: value for key, value in SOLVER_ARGS.items() if key.startswith("tol_")}
    try:
        with solver_crashes_as_errors("Clarabel"):
            problem.solve(solver=cp.CLARABEL, **tolerances)  # type: ignore[no-untyped-call]
    except (cp.error.SolverError, SolverCrashedError) as error:
        return f"solver error ({error})"
    return problem.status


def _raise_for(
    problem: cp.Problem, values: dict[str, npt.NDArray[np.float64]], where: str, what: str
) -> NoReturn:
    """Raise the typed error for a solution that failed its checks, by the solver's own
    verdict on the problem alone."""
    status = _status_of(problem, values)
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise InfeasibleError(f"{what}: the SDP is infeasible{where}")
    raise InaccurateSolutionError(
        f"{what}: the layer's solution failed its checks{where}; solved alone, the SDP's status is {status}"
    )


# --- LMI-LQR ---------------------------------------------------------------------------------


def lmi_lqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, sigma: ArrayLike = 1.0) -> LQRSolution:
    """The paper's LMI-LQR layer: P from the SDP, K and cost as in `dare_lqr` (which it must
    agree with). Same arguments and batching as `dare_lqr`."""
    A, B, n, m = _checks.system(A, B)
    Q = _checks.positive_definite("Q", Q, n)
    R = _checks.positive_definite("R", R, m)
    sigma = _checks.positive_scalar("sigma", sigma)
    batch = _checks.batch_shape(A=(A, 2), B=(B, 2), Q=(Q, 2), R=(R, 2), sigma=(sigma, 0))
    inputs = [_flat(A, batch, 2), _flat(B, batch, 2), _flat(Q, batch, 2), _flat(R, batch, 2)]
    layer, problem = lmi_lqr_program(n, m)
    with corrected(), solver_crashes_as_errors("LMI-LQR"):
        (P,) = layer(*inputs, solver_args=_solve_args(inputs))
    P = (P + P.mT) / 2
    residual = dare_residual(P.detach(), *(t.detach() for t in inputs))
    bad = ~(residual <= LMI_LQR_RESIDUAL_TOLERANCE)
    if bool(bad.any()):
        index = int(torch.nonzero(bad)[0])
        if not is_stabilisable(inputs[0][index].detach(), inputs[1][index].detach()):
            raise NotStabilizableError(
                f"(A, B) is not stabilisable{_checks.at_flat_index(index, batch)}: no LQR gain exists"
            )
        values = {name: t[index].detach().numpy() for name, t in zip("ABQR", inputs, strict=True)}
        _raise_for(
            problem,
            values,
            _checks.at_flat_index(index, batch),
            f"LMI-LQR (DARE residual {float(residual[index]):.1e})",
        )
    A_, B_, _, R_ = inputs
    P = P.reshape(*batch, n, n)
    K = lqr_gain(P, A_.reshape(*batch, n, n), B_.reshape(*batch, n, m), R_.reshape(*batch, m, m))
    cost = sigma**2 * P.diagonal(dim1=-2, dim2=-1).sum(-1)
    return LQRSolution(K=K, P=P, cost=cost)


# --- LMI-Robust-LQR --------------------------------------------------------------------------


def robust_sdp(
    mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor, positions: Callable[[int], str]
) -> tuple[torch.Tensor, ...]:
    """The robust program for sigma = 1 on a flat batch, solved by Clarabel through cvxpylayers
    and checked: (K, W, Xi, lambda, cost), differentiable in mu = [A_bar, B_bar], D, Q, R.
    `positions(i)` words where element i sits in the caller's batch, for error messages."""
    n, m = Q.shape[-1], R.shape[-1]
    with torch.no_grad():
        nominal_cost = dare_lqr(mu[..., :n], mu[..., n:], Q, R, 1.0).cost
    inputs = robust_program_inputs(mu, D, Q, R)
    layer, problem = robust_program(n, m)
    with corrected(), solver_crashes_as_errors("the robust SDP"):
        Xi, lam = layer(*inputs, solver_args=_solve_args(inputs))
    Xi = (Xi + Xi.mT) / 2
    cost = (Q * Xi[:, :n, :n]).sum((-2, -1)) + (R * Xi[:, n:, n:]).sum((-2, -1))
    with torch.no_grad():
        _check_robust_solution(problem, mu, inputs, Xi, lam, cost, nominal_cost, positions)
    K = torch.linalg.solve(Xi[:, :n, :n], Xi[:, :n, n:]).mT
    return K, Xi[:, :n, :n], Xi, lam, cost


def _check_robust_solution(
    problem: cp.Problem,
    mu: torch.Tensor,
    inputs: list[torch.Tensor],
    Xi: torch.Tensor,
    lam: torch.Tensor,
    unit_cost: torch.Tensor,
    nominal_cost: torch.Tensor,
    positions: Callable[[int], str],
) -> None:
    """Feasibility (the LMI in the form of `docs/robust-program.md`, Xi, lambda, W > 0) and the
    nominal lower bound, per batch element."""
    D = inputs[0]
    n = mu.shape[-2]
    finite = torch.isfinite(Xi).all(dim=-1).all(dim=-1) & torch.isfinite(lam)
    Xi = torch.where(finite[:, None, None], Xi, torch.zeros_like(Xi))
    lam = torch.where(finite, lam, torch.zeros_like(lam))
    tol = ROBUST_FEASIBILITY_TOLERANCE
    checks = {
        "finite solution": finite,
        "LMI residual": min_eigenvalue_relative(lmi_matrix(mu, D, Xi, lam)) >= -tol,
        "Xi >= 0": min_eigenvalue_relative(Xi) >= -tol,
        "lambda >= 0": lam >= -tol,
        "W > 0": min_eigenvalue_relative(Xi[:, :n, :n]) > tol,
        "bound >= nominal LQR cost": unit_cost >= nominal_cost * (1 - NOMINAL_BOUND_TOLERANCE),
    }
    for what, ok in checks.items():
        if not bool(ok.all()):
            index = int(torch.nonzero(~ok)[0])
            values = {
                name: t[index].detach().numpy() for name, t in zip(ROBUST_PARAMETERS, inputs, strict=True)
            }
            _raise_for(problem, values, positions(index), f"LMI-Robust-LQR ({what} failed)")
