"""How a gain behaves: stability, stationary cost, the robust certificate, sampled models, rollouts.

Every function takes a gain K from any layer (u = K x), so gains learned in different ways are
judged the same way. Unstable closed loops have infinite stationary cost: the functions return
+inf for them (a true value, not a failure), never NaN.
"""

import functools
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import torch
from cvxpy.atoms.affine.reshape import reshape
from cvxpy.atoms.affine.vec import vec

from robustlqr import _checks
from robustlqr._checks import ArrayLike
from robustlqr.errors import (
    InaccurateSolutionError,
    NotPositiveError,
    ShapeError,
    SolverCrashedError,
    solver_crashes_as_errors,
)
from robustlqr.implicit import stein, stein_doubling
from robustlqr.layers import _blas_threads, _kernel_cache, _kernel_fixed_gain
from robustlqr.layers._robust_newton import compile_kernels
from robustlqr.programs import (
    ROBUST_PARAMETERS,
    robust_lmi,
    robust_objective,
    robust_parameters,
    robust_program_inputs,
)

CERTIFICATE_FEASIBILITY_TOLERANCE = 1e-7


def spectral_radius(A: ArrayLike, B: ArrayLike, K: ArrayLike) -> torch.Tensor:
    """Spectral radius of the closed loop A + B K, shape (...)."""
    A, B, n, m = _checks.system(A, B)
    K = _checks.matrix("K", K, rows=m, cols=n)
    _checks.batch_shape(A=(A, 2), B=(B, 2), K=(K, 2))
    eigenvalues: torch.Tensor = torch.linalg.eigvals(A + B @ K)
    return eigenvalues.abs().amax(dim=-1)


def stationary_cost(
    A: ArrayLike, B: ArrayLike, K: ArrayLike, Q: ArrayLike, R: ArrayLike, sigma: ArrayLike = 1.0
) -> torch.Tensor:
    """Average cost per step of u = K x on x' = A x + B u + w, w ~ N(0, sigma^2 I):

        trace((Q + K^T R K) W),   W = (A + B K) W (A + B K)^T + sigma^2 I,

    (+inf where the closed loop is unstable), differentiable where it is stable.
    """
    A, B, n, m = _checks.system(A, B)
    K = _checks.matrix("K", K, rows=m, cols=n)
    Q = _checks.positive_definite("Q", Q, n)
    R = _checks.positive_definite("R", R, m)
    sigma = _checks.positive_scalar("sigma", sigma)
    batch = _checks.batch_shape(A=(A, 2), B=(B, 2), K=(K, 2), Q=(Q, 2), R=(R, 2), sigma=(sigma, 0))
    F = (A + B @ K).expand(*batch, n, n)
    noise = (sigma**2).expand(batch)[..., None, None] * torch.eye(n, dtype=F.dtype)
    # Stable exactly where the Lyapunov series converges; the others cost +inf.
    _, stable = stein_doubling(F.detach(), noise.detach())
    F_stable = torch.where(stable[..., None, None], F, torch.zeros_like(F))
    W = stein(F_stable, noise)
    cost = ((Q + K.mT @ R @ K) * W).sum(dim=(-2, -1))
    return torch.where(stable, cost, torch.full_like(cost, float("inf")))


def uncertainty_set(
    A_bar: ArrayLike, B_bar: ArrayLike, D: ArrayLike
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int, int]:
    """Checked (A_bar, B_bar, D, n, m) of the set {[A, B] : (X^T - mu^T)^T D (X^T - mu^T) <= I}."""
    A_bar, B_bar, n, m = _checks.system(A_bar, B_bar)
    D = _checks.positive_definite("D", D, n + m)
    return A_bar, B_bar, D, n, m


@functools.cache
def _certificate_problem(n: int, m: int) -> cp.Problem:
    """The robust SDP of `robust_lqr` (its congruence form, sigma = 1) with K fixed:
    Xi = [[W, W K^T], [K W, K W K^T]] is affine in W once K is data, written as equalities so
    that the program is DPP and re-solves fast."""
    parameters = robust_parameters(n, m)
    K = cp.Parameter((m, n), name="K")
    Xi = cp.Variable((n + m, n + m), symmetric=True)
    lam = cp.Variable(nonneg=True)
    W, Z, Y = Xi[:n, :n], Xi[:n, n:], Xi[n:, n:]
    constraints = [Z.T == K @ W, Y == K @ Z, robust_lmi(parameters, Xi, lam), W >> 0]
    return cp.Problem(robust_objective(parameters, Xi), constraints)


def _lifted_certificate_problem(inputs: dict[str, np.ndarray], K: np.ndarray) -> cp.Problem:
    """The same program over W alone, Xi = L W L^T with L = [I; K] as vec(Xi) = (L kron L)
    vec(W), built from constants (a parameter lift would not be DPP). Clarabel solves it where
    the equality form fails (n = 10, m = 5 and n = 20, m = 10 experts: Xi = L W L^T has rank n
    of n + m, and the equality form has no interior), at several times the cost."""
    m, n = K.shape
    L = np.vstack([np.eye(n), K])
    W = cp.Variable((n, n), symmetric=True)
    lam = cp.Variable(nonneg=True)
    Xi = reshape(cp.Constant(np.kron(L, L)) @ vec(W, order="F"), (n + m, n + m), order="F")
    constants = {name: cp.Constant(value) for name, value in inputs.items()}
    return cp.Problem(robust_objective(constants, Xi), [robust_lmi(constants, Xi, lam), W >> 0])


def worst_case_bound(
    A_bar: ArrayLike,
    B_bar: ArrayLike,
    K: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    D: ArrayLike,
    sigma: ArrayLike = 1.0,
) -> torch.Tensor:
    """Certified bound on the stationary cost of the fixed gain K over every [A, B] in the set.

    The optimal value of the robust SDP with K fixed (sigma^2 times the sigma = 1 value, which
    is exact). +inf where the program is infeasible: then no quadratic certificate exists, and
    the set may contain models that the gain does not stabilise. A certificate, not a layer:
    the result carries no gradient. Shape (...). Solved by Newton on the program's optimality
    conditions with a certificate (`robustlqr.layers._kernel_fixed_gain`, compiled; not without
    numba's JIT), and where
    that finds no certified point, as an SDP: in the fast equality form first, in the lifted
    form where that fails; InaccurateSolutionError where both do.
    """
    A_bar, B_bar, D, n, m = uncertainty_set(A_bar, B_bar, D)
    K = _checks.matrix("K", K, rows=m, cols=n)
    Q = _checks.positive_definite("Q", Q, n)
    R = _checks.positive_definite("R", R, m)
    sigma = _checks.positive_scalar("sigma", sigma)
    batch = _checks.batch_shape(
        A_bar=(A_bar, 2), B_bar=(B_bar, 2), K=(K, 2), Q=(Q, 2), R=(R, 2), D=(D, 2), sigma=(sigma, 0)
    )
    mu = torch.cat([A_bar.expand(*batch, n, n), B_bar.expand(*batch, n, m)], dim=-1).detach()
    flat = {
        "mu": mu.reshape(-1, n, n + m),
        "D": D.detach().expand(*batch, n + m, n + m).reshape(-1, n + m, n + m),
        "Q": Q.detach().expand(*batch, n, n).reshape(-1, n, n),
        "R": R.detach().expand(*batch, m, m).reshape(-1, m, m),
    }
    data = dict(zip(ROBUST_PARAMETERS, robust_program_inputs(**flat), strict=True))
    gains = K.detach().expand(*batch, m, n).reshape(-1, m, n)
    if _kernel_cache.COMPILED:
        compile_kernels()
        with _blas_threads.single_threaded():
            by_newton, certified = _kernel_fixed_gain.bounds(
                *(t.contiguous().numpy() for t in (gains, flat["mu"], flat["D"], flat["Q"], flat["R"]))
            )
    else:  # no compiled Newton: the SDP certifies every gain
        by_newton, certified = np.zeros(len(gains)), np.zeros(len(gains), dtype=bool)
    bounds = [
        float(by_newton[index])
        if certified[index]
        else _certificate_value(
            {name: values[index].numpy() for name, values in data.items()},
            gains[index].numpy(),
            _checks.at_flat_index(index, batch),
        )
        for index in range(gains.shape[0])
    ]
    unit = torch.tensor(bounds, dtype=torch.float64).reshape(batch)
    return (sigma.detach() ** 2).expand(batch) * unit


def _certificate_value(inputs: dict[str, np.ndarray], K: np.ndarray, where: str) -> float:
    """The certificate program's value for one gain: the equality form, else the lifted one."""
    m, n = K.shape
    fast = _solve_certificate(_certificate_problem(n, m), inputs | {"K": K}, _equality_form_violation)
    if isinstance(fast, float):
        return fast
    lifted = _solve_certificate(_lifted_certificate_problem(inputs, K), {}, _relative_violation)
    if isinstance(lifted, float):
        return lifted
    raise InaccurateSolutionError(
        f"the certificate SDP could not be solved{where}: in the equality form Clarabel {fast};"
        f" in the lifted form it {lifted}"
    )


def _solve_certificate(
    problem: cp.Problem, values: dict[str, np.ndarray], violation_of: Callable[[cp.Problem], float]
) -> float | str:
    """The program's optimal value (+inf if infeasible), or what went wrong, in words; a
    solution is checked by `violation_of` (its constraints' largest relative violation)."""
    for parameter in problem.parameters():
        parameter.value = values[parameter.name()]
    try:
        with warnings.catch_warnings():
            # cvxpy warns on OPTIMAL_INACCURATE; such a solution is checked below instead.
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            with solver_crashes_as_errors("Clarabel"):
                problem.solve(solver=cp.CLARABEL)  # type: ignore[no-untyped-call]
    except cp.error.SolverError:
        return "stopped on a numerical error"
    except SolverCrashedError as crash:
        return f"crashed ({crash.__cause__})"
    if problem.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return float("inf")
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        return f"ended with status {problem.status}"
    violation = violation_of(problem)
    if violation > CERTIFICATE_FEASIBILITY_TOLERANCE:
        return (
            f"returned a point violating its constraints by {violation:.1e} of their scale"
            f" (above {CERTIFICATE_FEASIBILITY_TOLERANCE:.0e}; status {problem.status})"
        )
    return float(problem.value)


def _equality_form_violation(problem: cp.Problem) -> float:
    """`_relative_violation` of the equality form (`_certificate_problem`), computed from the
    solution's values directly (cvxpy's own evaluation of the constraints' expressions took
    half of a certificate's time): Z^T = K W and Y = K Z elementwise, the LMI's matrix and W
    by their smallest eigenvalues, each relative to its largest entry."""
    data = {p.name(): p.value for p in problem.parameters()}
    Xi = np.asarray(next(v for v in problem.variables() if v.shape != ()).value)
    lam = float(np.asarray(next(v for v in problem.variables() if v.shape == ()).value))
    K, n = data["K"], data["Q"].shape[0]
    W, Z, Y = Xi[:n, :n], Xi[:n, n:], Xi[n:, n:]
    M = np.block(
        [
            [W - (lam + 1) * np.eye(n) + lam * data["muDmu"], lam * data["muD"]],
            [lam * data["muD"].T, lam * data["D"] - Xi],
        ]
    )
    worst = 0.0
    for lhs, rhs in ((Z.T, K @ W), (Y, K @ Z)):
        scale = max(float(np.max(np.abs(lhs))), float(np.max(np.abs(rhs))))
        worst = max(worst, float(np.max(np.abs(lhs - rhs))) / max(scale, np.finfo(float).tiny))
    for matrix in ((M + M.T) / 2, W):
        smallest = float(np.linalg.eigvalsh(matrix)[0])
        worst = max(worst, max(-smallest, 0.0) / max(float(np.max(np.abs(matrix))), np.finfo(float).tiny))
    return worst


def _relative_violation(problem: cp.Problem) -> float:
    """The largest constraint violation relative to the size of its own terms (the LMI's
    entries grow like lambda D, so an absolute tolerance would reject small sets)."""
    worst = 0.0
    for constraint in problem.constraints:
        scale = max(float(np.max(np.abs(arg.value))) for arg in constraint.args)
        violation = float(np.max(np.abs(constraint.violation())))  # type: ignore[no-untyped-call]
        worst = max(worst, violation / max(scale, np.finfo(float).tiny))
    return worst


def sample_models(
    A_bar: ArrayLike,
    B_bar: ArrayLike,
    D: ArrayLike,
    count: int,
    boundary: bool = False,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """`count` models [A, B] from the set {X : (X^T - mu^T)^T D (X^T - mu^T) <= I}.

    Each model is X^T = mu^T + D^{-1/2} F with F ((n+m) x n) a standard Gaussian matrix scaled
    to spectral norm r, so F^T F <= r^2 I. boundary=False: r = U^{1/(n(n+m))}, U ~ Uniform(0, 1)
    (more mass near the edge, as volume has); boundary=True: r = 1, models on the set's edge.
    Unbatched A_bar, B_bar, D; returns A (count, n, n) and B (count, n, m).
    """
    A_bar, B_bar, D, n, m = uncertainty_set(A_bar, B_bar, D)
    if A_bar.ndim != 2 or B_bar.ndim != 2 or D.ndim != 2:
        raise ShapeError("sample_models takes one nominal model and one D (no batch)")
    count = _checks.positive_int("count", count)
    F = torch.randn(count, n + m, n, dtype=torch.float64, generator=generator)
    F = F / torch.linalg.matrix_norm(F, ord=2)[:, None, None]
    if not boundary:
        radius = torch.rand(count, dtype=torch.float64, generator=generator) ** (1.0 / (n * (n + m)))
        F = radius[:, None, None] * F
    eigenvalues, eigenvectors = torch.linalg.eigh(D)
    D_inv_sqrt = eigenvectors @ torch.diag(eigenvalues.rsqrt()) @ eigenvectors.mT
    X = torch.cat([A_bar, B_bar], dim=-1) + (D_inv_sqrt @ F).mT
    return X[..., :n], X[..., n:]


@dataclass(frozen=True)
class Rollout:
    """states (..., T+1, n), actions (..., T, m), costs (..., T) with
    costs[t] = x_t^T Q x_t + u_t^T R u_t."""

    states: torch.Tensor
    actions: torch.Tensor
    costs: torch.Tensor


def rollout(
    A: ArrayLike,
    B: ArrayLike,
    K: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    x0: ArrayLike,
    horizon: int,
    sigma: ArrayLike = 0.0,
    generator: torch.Generator | None = None,
    noise: torch.Tensor | None = None,
) -> Rollout:
    """Simulate u_t = K x_t on x_{t+1} = A x_t + B u_t + sigma w_t, w_t ~ N(0, I).

    A, B may carry a batch of models (e.g. from `sample_models`) and x0 (..., n) a batch of
    initial states; they broadcast. sigma = 0 gives the noise-free rollout. The w_t are drawn
    from `generator`, or given: `noise` (horizon, ..., n), broadcast against the batch (so that
    several gains can be run on the same draws). Differentiable.
    """
    A, B, n, m = _checks.system(A, B)
    K = _checks.matrix("K", K, rows=m, cols=n)
    Q = _checks.positive_definite("Q", Q, n)
    R = _checks.positive_definite("R", R, m)
    x0 = _checks.as_float64("x0", x0)
    sigma = _checks.as_float64("sigma", sigma)
    if x0.ndim < 1 or x0.shape[-1] != n:
        raise ShapeError(f"x0 must have shape (..., {n}), got {tuple(x0.shape)}", "x0")
    if bool((sigma < 0).any()):
        raise NotPositiveError("sigma must be non-negative", "sigma")
    horizon = _checks.positive_int("horizon", horizon)
    batch = _checks.batch_shape(
        A=(A, 2), B=(B, 2), K=(K, 2), Q=(Q, 2), R=(R, 2), x0=(x0, 1), sigma=(sigma, 0)
    )
    if noise is not None and (noise.ndim < 2 or len(noise) != horizon or noise.shape[-1] != n):
        raise ShapeError(f"noise must have shape ({horizon}, ..., {n}), got {tuple(noise.shape)}", "noise")
    closed_loop = A + B @ K
    x = x0.expand(*batch, n)
    states, actions, costs = [x], [], []
    for t in range(horizon):
        u = (K @ x[..., None])[..., 0]
        costs.append((x * (Q @ x[..., None])[..., 0]).sum(-1) + (u * (R @ u[..., None])[..., 0]).sum(-1))
        w = torch.randn(*batch, n, dtype=torch.float64, generator=generator) if noise is None else noise[t]
        x = (closed_loop @ x[..., None])[..., 0] + sigma[..., None] * w
        actions.append(u)
        states.append(x)
    return Rollout(
        torch.stack(states, -2),
        torch.stack(actions, -2),
        # A diverging run overflows to inf, and inf - inf to NaN; its cost is +inf either way.
        torch.nan_to_num(torch.stack(costs, -1), nan=float("inf")),
    )


@dataclass(frozen=True)
class SampledWorstCase:
    """The stationary costs of a gain on sampled models; `worst` is their maximum."""

    worst: torch.Tensor
    costs: torch.Tensor
    A: torch.Tensor
    B: torch.Tensor


def sampled_worst_case(
    A_bar: ArrayLike,
    B_bar: ArrayLike,
    K: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    D: ArrayLike,
    sigma: ArrayLike,
    count: int,
    generator: torch.Generator | None = None,
) -> SampledWorstCase:
    """Stationary cost of K on `count` models from the set, half inside and half on the edge."""
    inside = sample_models(A_bar, B_bar, D, count - count // 2, boundary=False, generator=generator)
    edge = (
        sample_models(A_bar, B_bar, D, count // 2, boundary=True, generator=generator) if count > 1 else None
    )
    A = torch.cat([inside[0], edge[0]]) if edge else inside[0]
    B = torch.cat([inside[1], edge[1]]) if edge else inside[1]
    costs = stationary_cost(A, B, K, Q, R, sigma)
    return SampledWorstCase(worst=costs.max(), costs=costs, A=A, B=B)
