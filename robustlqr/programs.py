"""The paper's SDP programs as cvxpy problems and cvxpylayers layers: LMI-LQR, and the corrected
LMI-Robust-LQR (the erratum's - lambda I term) with its pieces (parameters, objective, LMI),
which the certificate of `robustlqr.assessment` reuses with the gain fixed. Built once per size.
Solving and checking them is the layers' work (`robustlqr.layers.sdp`)."""

import functools
from collections.abc import Mapping
from typing import cast

import cvxpy as cp
import numpy as np
import torch

# From the modules that define them: mypy sees no re-export of them in cvxpy (a star import) or
# cvxpylayers.torch (an implicit one). bmat and trace are untyped (hence the ignores where called).
from cvxpy.atoms.affine.bmat import bmat
from cvxpy.atoms.affine.trace import trace
from cvxpylayers.torch.cvxpylayer import CvxpyLayer


@functools.cache
def lmi_lqr_program(n: int, m: int) -> tuple[CvxpyLayer, cp.Problem]:
    """The LMI-LQR SDP as a cvxpylayers layer (parameters A, B, Q, R; variable P) and its cvxpy
    problem: max trace(P) s.t. [[R + B^T P B, B^T P A], [A^T P B, A^T P A + Q - P]] >= 0,
    P >= 0, in DPP form with S1 = P B and S2 = P A."""
    A, B = cp.Parameter((n, n), name="A"), cp.Parameter((n, m), name="B")
    Q, R = cp.Parameter((n, n), name="Q"), cp.Parameter((m, m), name="R")
    P = cp.Variable((n, n), symmetric=True)
    S1, S2 = cp.Variable((n, m)), cp.Variable((n, n))
    M = bmat([[R + B.T @ S1, B.T @ S2], [S2.T @ B, A.T @ S2 + Q - P]])  # type: ignore[no-untyped-call]
    constraints = [S1 == P @ B, S2 == P @ A, (M + M.T) / 2 >> 0, P >> 0]
    problem = cp.Problem(cp.Maximize(trace(P)), constraints)  # type: ignore[no-untyped-call]
    return CvxpyLayer(problem, parameters=[A, B, Q, R], variables=[P]), problem


ROBUST_PARAMETERS = ("D", "muD", "muDmu", "Q", "R")


@functools.cache
def robust_program(n: int, m: int) -> tuple[CvxpyLayer, cp.Problem]:
    """The corrected robust SDP of `docs/robust-program.md` (the - lambda I term), for sigma = 1, as a
    cvxpylayers layer (parameters ROBUST_PARAMETERS, from `robust_program_inputs`; variables Xi,
    lambda) and its cvxpy problem. `robust_lqr` calls it with checks; comparisons of solver
    settings call it directly.

    The program, with the paper's leading [[I, sigma I], [sigma I, .]] block
    eliminated by its Schur complement (exact: it subtracts sigma^2 I = I), is

        min trace(blkdiag(Q, R) Xi) s.t. Xi >= 0, lambda >= 0,
            [[W - mu Xi mu^T - (lambda + 1) I, mu Xi], [Xi mu^T, lambda D - Xi]] >= 0.

    The congruence E M E^T with E = [[I, mu], [0, I]] (invertible) turns the LMI into

            [[W - (lambda + 1) I + lambda mu D mu^T, lambda mu D], [lambda D mu^T, lambda D - Xi]] >= 0,

    where the data enter only through D, mu D and mu D mu^T. Passed as parameters (computed,
    and differentiated, in torch), they make the program DPP without the auxiliary variable
    S = Xi mu^T and its n (n + m) equality constraints of the paper's form.
    """
    parameters = robust_parameters(n, m)
    Xi = cp.Variable((n + m, n + m), PSD=True)
    lam = cp.Variable(nonneg=True)
    problem = cp.Problem(robust_objective(parameters, Xi), [robust_lmi(parameters, Xi, lam)])
    layer = CvxpyLayer(problem, parameters=list(parameters.values()), variables=[Xi, lam])
    return layer, problem


def robust_parameters(n: int, m: int) -> dict[str, cp.Parameter]:
    """The data of the robust program, named and ordered as ROBUST_PARAMETERS."""
    k = n + m
    shapes = {"D": (k, k), "muD": (n, k), "muDmu": (n, n), "Q": (n, n), "R": (m, m)}
    return {name: cp.Parameter(shapes[name], name=name) for name in ROBUST_PARAMETERS}


def robust_objective(parameters: Mapping[str, cp.Expression], Xi: cp.Expression) -> cp.Minimize:
    """trace(blkdiag(Q, R) Xi)."""
    n = parameters["Q"].shape[0]
    return cp.Minimize(trace(parameters["Q"] @ Xi[:n, :n]) + trace(parameters["R"] @ Xi[n:, n:]))  # type: ignore[no-untyped-call]


def robust_lmi(parameters: Mapping[str, cp.Expression], Xi: cp.Expression, lam: cp.Variable) -> cp.Constraint:
    """The robust LMI in congruence form (see `robust_program`), for sigma = 1."""
    D, muD, muDmu = parameters["D"], parameters["muD"], parameters["muDmu"]
    n = muD.shape[0]
    M = bmat([[Xi[:n, :n] - (lam + 1) * np.eye(n) + lam * muDmu, lam * muD], [lam * muD.T, lam * D - Xi]])  # type: ignore[no-untyped-call]
    return cast(cp.Constraint, (M + M.T) / 2 >> 0)


def robust_program_inputs(
    mu: torch.Tensor, D: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> list[torch.Tensor]:
    """The parameters of `robust_program`, in its order, from mu = [A_bar, B_bar], D, Q, R."""
    muD = mu @ D
    return [D, muD, muD @ mu.mT, Q, R]
