"""The set a fit's gains are judged on, fixed by the data or named by the user, never learned.

A robust layer's bound holds over its own D, which imitation moves like any other parameter: it
says nothing about the system that made the data. `EvaluationSet` is the set the certificates
and the sampled figures of `candidates` are over, whatever D a fit learned (`RobustnessSpec`):

- confidence: the identified model and its confidence set D_hat (identify.py) at a confidence;
- relative: every entry of [A, B] within +-p |entry| of the identified one (p for A, q for B). A
  box is not of the D form, so it is certified through the diagonal D that contains it,
      d_j = 1 / ((n + m) sum_i r_ij^2),   r_ij the half-widths,
  because |Delta D^(1/2)|_2 <= |Delta D^(1/2)|_F and sum_ij d_j Delta_ij^2 <= sum_j d_j sum_i r_ij^2
  = 1 on the box: a conservative certificate. Its samples are drawn on the box itself. An entry
  that is exactly zero would have no width: it gets RELATIVE_FLOOR times the largest entry of its
  matrix (A or B) as its base, and the set's description says so;
- ellipsoid: the user's A_bar, B_bar, D.

Everything here is in the engine's internal units (scaling.py); `as_dict` gives the user's.
"""

from collections.abc import Callable
from dataclasses import dataclass

import torch
from scipy.stats import chi2

from robustlqr import F64
from robustlqr.assessment import sample_models
from robustlqr.errors import InfeasibleError, SolverError
from robustlqr.imitation.identify import MAX_D_EIGENVALUE, Identification
from robustlqr.imitation.scaling import Scaling
from robustlqr.imitation.spec import ConfidenceSet, EllipsoidSet, RelativeSet, RobustnessSetSpec
from robustlqr.layers import robust_lqr

RELATIVE_FLOOR = 1e-2
HALVINGS = 12


@dataclass(frozen=True)
class EvaluationSet:
    """The ellipsoid {X : (X - [A_bar, B_bar]) D (X - [A_bar, B_bar])^T <= I} certificates are
    over; for the relative kind also the box (`half_widths`, n x (n+m)) it contains, where the
    samples are drawn. `confidence` for the confidence kind; `relative` the (p, q) asked for."""

    kind: str
    A_bar: torch.Tensor
    B_bar: torch.Tensor
    D: torch.Tensor
    confidence: float | None = None
    relative: tuple[float, float] | None = None
    half_widths: torch.Tensor | None = None
    floored_entries: int = 0

    def sample(self, count: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """`count` models from the set: uniform on the box for the relative kind, otherwise
        inside the ellipsoid (`assessment.sample_models`)."""
        if self.half_widths is None:
            return sample_models(self.A_bar, self.B_bar, self.D, count, generator=generator)
        n = self.A_bar.shape[0]
        uniform = torch.rand(count, *self.half_widths.shape, dtype=F64, generator=generator)
        X = torch.cat([self.A_bar, self.B_bar], -1) + (2 * uniform - 1) * self.half_widths
        return X[..., :n], X[..., n:]

    def scaled(self, radius: float) -> "EvaluationSet":
        """The same centre with every deviation `radius` times as large (D / radius^2); for the
        confidence kind, at the confidence that has that radius."""
        confidence = None
        if self.confidence is not None:
            dof = self.D.shape[0] * self.A_bar.shape[0]
            confidence = float(chi2.cdf(radius**2 * chi2.ppf(self.confidence, dof), dof))
        return EvaluationSet(
            self.kind,
            self.A_bar,
            self.B_bar,
            self.D / radius**2,
            confidence=confidence,
            relative=None if self.relative is None else _times(radius, self.relative),
            half_widths=None if self.half_widths is None else radius * self.half_widths,
            floored_entries=self.floored_entries,
        )

    def description(self) -> str:
        if self.kind == "confidence":
            return f"the data's {self.confidence:.4g} confidence set around the identified model"
        if self.kind == "relative":
            assert self.relative is not None
            p, q = self.relative
            floor = (
                f"; {self.floored_entries} entries identified as exactly zero get +-{p:.3g} x"
                f" {RELATIVE_FLOOR:g} of their matrix's largest entry"
                if self.floored_entries
                else ""
            )
            return (
                f"every entry of A within +-{p:.3g} and of B within +-{q:.3g} (relative) of the identified"
                f" model: sampled on that box, certified on an ellipsoid that contains it{floor}"
            )
        return "the ellipsoid given in the spec"

    def as_dict(self, scaling: Scaling) -> dict[str, object]:
        n = self.A_bar.shape[0]
        return {
            "kind": self.kind,
            "description": self.description(),
            "A_bar": self.A_bar.tolist(),
            "B_bar": scaling.to_user("B_bar", self.B_bar, n).tolist(),
            "D": scaling.to_user("D", self.D, n).tolist(),
            "confidence": self.confidence,
            "relative": None if self.relative is None else {"A": self.relative[0], "B": self.relative[1]},
            "certified_on": "an ellipsoid that contains the box" if self.kind == "relative" else "the set",
            "sampled_on": "the box" if self.kind == "relative" else "the set",
        }


def evaluation_set(
    asked: RobustnessSetSpec, identification: Identification, scaling: Scaling
) -> EvaluationSet:
    """The set `asked` for, in internal units; `identification` is the training data's, in
    internal units."""
    i = identification
    n = i.A_hat.shape[0]
    if isinstance(asked, ConfidenceSet):
        confidence = asked.confidence if asked.confidence is not None else i.confidence
        return EvaluationSet("confidence", i.A_hat, i.B_hat, i.at_confidence(confidence).D_hat, confidence)
    if isinstance(asked, RelativeSet):
        return _relative(i.A_hat, i.B_hat, asked.A, asked.B)
    assert isinstance(asked, EllipsoidSet)
    given = {
        name: scaling.to_internal(name, torch.tensor(value, dtype=F64), n)
        for name, value in (("A_bar", asked.A_bar), ("B_bar", asked.B_bar), ("D", asked.D))
    }
    D = (given["D"] + given["D"].mT) / 2
    return EvaluationSet("ellipsoid", given["A_bar"], given["B_bar"], D)


def _relative(A: torch.Tensor, B: torch.Tensor, p: float, q: float) -> EvaluationSet:
    floored = 0
    widths = []
    for matrix, fraction in ((A, p), (B, q)):
        base = matrix.abs()
        zero = base == 0
        floored += int(zero.sum())
        base = torch.where(zero, RELATIVE_FLOOR * base.max(), base)
        widths.append(fraction * base)
    half_widths = torch.cat(widths, -1)
    column_sums = half_widths.square().sum(0)
    # A column of zero width (p or q zero) is known exactly: its d_j gets the identification's cap.
    d = torch.where(
        column_sums > 0,
        1.0 / (half_widths.shape[1] * column_sums.clamp_min(torch.finfo(F64).tiny)),
        torch.full_like(column_sums, float("inf")),
    )
    d = d.clamp(max=MAX_D_EIGENVALUE)
    return EvaluationSet(
        "relative", A, B, torch.diag(d), relative=(p, q), half_widths=half_widths, floored_entries=floored
    )


def _times(factor: float, pair: tuple[float, float]) -> tuple[float, float]:
    return factor * pair[0], factor * pair[1]


def robust_solvable(
    A_bar: torch.Tensor,
    B_bar: torch.Tensor,
    Q: torch.Tensor,
    R: torch.Tensor,
    D: torch.Tensor,
    sigma: torch.Tensor,
) -> bool:
    """Whether the robust program has a solution: Newton's certificate proves it where Newton finds
    one (a few milliseconds, compiled), and the layer's fallback, the SDP, decides elsewhere (it
    proves infeasibility); an SDP that fails numerically (a D whose eigenvalues span 1e6 and
    more, as thin data give) counts as no solution."""
    with torch.no_grad():
        try:
            robust_lqr(A_bar, B_bar, Q, R, D, sigma)
            return True
        except (InfeasibleError, SolverError):
            return False


def largest_solvable_radius(
    solvable: Callable[[float], bool], halvings: int = HALVINGS, refinements: int = 0
) -> float | None:
    """The largest radius r in 1, 1/2, 1/4, ... (`halvings` halvings; D / r^2 multiplies D by 4
    each time) at which `solvable(r)`, then `refinements` geometric bisections between it and
    the next larger one (3 give it to 9 %); None if none of them is. `solvable` is tried at 1
    first, so a set solvable as it is costs one call."""
    for k in range(halvings + 1):
        radius = 0.5**k
        if solvable(radius):
            break
    else:
        return None
    if k == 0:
        return 1.0
    low, high = radius, 2 * radius
    for _ in range(refinements):
        middle = (low * high) ** 0.5
        low, high = (middle, high) if solvable(middle) else (low, middle)
    return low
