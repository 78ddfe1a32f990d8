"""Where a fit's parameters start (`starting_values`): the given values, else the identified
model, else Q = R = I; A_bar and B_bar possibly from the model whose LQR gain is the
behaviour-cloned one."""

import torch

from robustlqr import F64
from robustlqr.errors import LinAlgError, RobustLQRError
from robustlqr.imitation.actions import action_error
from robustlqr.imitation.data import Trajectory
from robustlqr.imitation.identify import Identification
from robustlqr.imitation.scaling import Scaling
from robustlqr.imitation.spec import FitSpec
from robustlqr.implicit import stein
from robustlqr.layers import dare_lqr


def starting_values(
    spec: FitSpec,
    given: dict[str, torch.Tensor],
    identification: Identification,
    K_cloned: torch.Tensor,
    held_out: list[Trajectory],
    scaling: Scaling,
    n: int,
) -> tuple[dict[str, torch.Tensor], str]:
    """Internal-unit values of every parameter: the given ones (known, init), else the
    identified ones (A_bar, B_bar, sigma, D), else Q = R = I in the user's units. A learned
    diagonal D that starts from the identified (full) D_hat starts from the largest multiple of
    diag(D_hat) below D_hat, so its set still contains the confidence set.

    A_bar, B_bar (when neither is given) may start instead from the model that makes the
    behaviour-cloned gain K_cloned optimal (`_model_of_the_cloned_gain`): always when the data do
    not identify [A, B]; for the nominal layers also when its LQR gain has the lower action error
    on `held_out` than the identified model's. (Q = I in the data's units need not be the
    expert's cost: in millimetres and degrees the identified model's LQR gain is far from the
    expert's, while the cloned gain's model reproduces the expert's gain and the identified
    closed loop. The robust layer keeps the identified model, the centre of the data's set.)
    Also returns where A_bar, B_bar started, in words."""
    m = identification.B_hat.shape[1]
    identified = {
        "A_bar": identification.A_hat,
        "B_bar": identification.B_hat,
        "D": identification.D_hat,
        "sigma": identification.sigma_hat,
    }
    assert spec.learn is not None  # FitSpec's validation fills it in
    if "D" in spec.learn and spec.D_structure == "diagonal":
        identified["D"] = _diagonal_inside(identification.D_hat)
    values = {
        "Q": scaling.to_internal("Q", torch.eye(n, dtype=F64), n),
        "R": scaling.to_internal("R", torch.eye(m, dtype=F64), n),
    } | identified
    values |= {name: scaling.to_internal(name, value, n) for name, value in given.items()}
    if {"A_bar", "B_bar"} & set(given):
        return values, "the given values"
    cloned = _model_of_the_cloned_gain(identification, K_cloned, values["Q"], values["R"])
    if cloned and (not identification.identifiable or _fits_better(spec, K_cloned, values, held_out)):
        return values | cloned, "the model whose LQR gain is the behaviour-cloned one"
    return values, "the identified model"


def _fits_better(
    spec: FitSpec, K_cloned: torch.Tensor, values: dict[str, torch.Tensor], held_out: list[Trajectory]
) -> bool:
    """Whether, for a nominal layer, the cloned gain (the LQR gain of its model) has a lower
    action error on `held_out` than the LQR gain of the identified model in `values`."""
    if spec.layer == "robust":
        return False
    try:
        identified = dare_lqr(values["A_bar"], values["B_bar"], values["Q"], values["R"]).K
    except RobustLQRError:
        return True
    return action_error(K_cloned, held_out) < action_error(identified, held_out)


def _model_of_the_cloned_gain(
    identification: Identification, K: torch.Tensor, Q: torch.Tensor, R: torch.Tensor
) -> dict[str, torch.Tensor]:
    """Among the models the data cannot tell apart (those with the identified closed loop
    A_cl = A_hat + B_hat K), the one whose LQR gain for (Q, R) is K, when it exists.

    With P = A_cl^T P A_cl + Q + K^T R K (the closed loop's cost-to-go), K is the LQR gain of
    (A, B) = (A_cl - B K, B) exactly when R K = -B^T P A_cl, so B = -(P A_cl)^-T K^T R. For the
    data of a noiseless LQR expert with these Q and R this is the true model. Nothing (the
    minimum-norm model stays) if A_cl is unstable or P A_cl singular."""
    A_cl = identification.A_hat + identification.B_hat @ K
    try:
        P = stein(A_cl.mT, Q + K.mT @ R @ K)
        B: torch.Tensor = -torch.linalg.solve((P @ A_cl).mT, K.mT @ R)
    except (RobustLQRError, LinAlgError):
        return {}
    A = A_cl - B @ K
    if not (bool(torch.isfinite(A).all()) and bool(torch.isfinite(B).all())):
        return {}
    return {"A_bar": A, "B_bar": B}


def _diagonal_inside(D: torch.Tensor) -> torch.Tensor:
    """lambda_min(S^-1 D S^-1) S^2 with S^2 = diag(D): a diagonal matrix below D."""
    scale = D.diagonal().rsqrt()
    correlation = scale[:, None] * D * scale[None, :]
    smallest: torch.Tensor = torch.linalg.eigvalsh(correlation)[0]
    return smallest * torch.diag(D.diagonal())
