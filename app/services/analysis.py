"""Controller views: how a fit's gain behaves on its model and on models sampled from its set,
beside the expert's gain when the dataset has one, as JSON (`of_fit`) and as plots (`plot`).

Everything is computed on request from the stored result (robustlqr.closed_loop), deterministic
(sampled models from a fixed seed) and bounded: at most MAX_SAMPLES models, MAX_HORIZON steps,
and at most MAX_WORK for the two together at the fit's size (`work`).
"""

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import torch
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Dataset, Fit, FitMetric, Tenant
from app.schemas import AnalysisOut, ExpertOut, ResponseSeriesOut, ResponsesOut, SpreadOut
from app.services import fits
from app.services.errors import InvalidError
from app.services.pyplot_lock import log_scale, one_at_a_time
from robustlqr import F64, closed_loop

SEED = 0
DEFAULT_SAMPLES, MAX_SAMPLES = 100, 200
DEFAULT_HORIZON, MAX_HORIZON = 50, 500
# About half a second of the API's CPU (2-core machine): a 20-state, 20-input fit at the largest
# samples and horizon took 2-3 s for its analysis or a plot here, and 11-31 s on a slower one.
# Fits of up to 10 states and 5 inputs take every samples and horizon within the bounds above.
MAX_WORK = 2 * 10**8


def work(samples: int, horizon: int, n: int, m: int) -> int:
    """What the views cost, in multiply-adds: the responses to each of the n + m unit inputs,
    horizon steps of an n x n closed loop, on the fit's model and on `samples` drawn ones."""
    return (samples + 1) * horizon * (n + m) * n * n


class PlotKind(StrEnum):
    """The plots of a fit: its loss curves, its model errors per iteration (ground truth only),
    its closed-loop responses, its closed-loop poles."""

    LOSSES = "losses"
    MODEL_ERRORS = "model_errors"
    RESPONSE = "response"
    POLES = "poles"


@dataclass(frozen=True)
class Views:
    """What `of_fit` and the plots show, as tensors (see AnalysisOut for the meanings)."""

    fit_id: str
    layer: str
    partial: bool
    K: torch.Tensor
    poles: torch.Tensor
    response: closed_loop.Response  # unit responses on (A_bar, B_bar): (n+m, T+1, n), (n+m, T, m)
    spread: closed_loop.Spread | None
    K_expert: torch.Tensor | None
    expert_poles: torch.Tensor | None
    poles_on_true_model: torch.Tensor | None

    @property
    def n(self) -> int:
        return int(self.K.shape[1])

    @property
    def horizon(self) -> int:
        return int(self.response.actions.shape[-2])


def bounded(name: str, value: int, high: int) -> int:
    if not 1 <= value <= high:
        raise InvalidError(f"{name} must be between 1 and {high}, got {value}", name)
    return value


def views(
    session: Session,
    tenant: Tenant,
    fit_id: str,
    samples: int = DEFAULT_SAMPLES,
    horizon: int = DEFAULT_HORIZON,
) -> Views:
    """The fit's controller (404 for no such fit of this tenant, 409 without a controller) and
    its closed loops."""
    samples, horizon = bounded("samples", samples, MAX_SAMPLES), bounded("horizon", horizon, MAX_HORIZON)
    row = fits.controller(session, tenant, fit_id)
    p = row.parameters
    K = torch.tensor(row.K, dtype=F64)
    m, n = K.shape
    if work(samples, horizon, n, m) > MAX_WORK:
        most = MAX_WORK // work(0, 1, n, m)
        raise InvalidError(
            f"samples: (samples + 1) x horizon may be at most {most} for this fit's n = {n}, m = {m};"
            f" {samples} samples and {horizon} steps are {(samples + 1) * horizon}",
            "samples",
        )
    A_bar, B_bar = torch.tensor(p["A_bar"], dtype=F64), torch.tensor(p["B_bar"], dtype=F64)
    spread = None
    if p.get("D") is not None:
        generator = torch.Generator().manual_seed(SEED)
        D = torch.tensor(p["D"], dtype=F64)
        spread = closed_loop.spread(A_bar, B_bar, K, D, samples, horizon, generator=generator)
    truth = session.scalar(
        select(Dataset.ground_truth).join(Fit, Fit.dataset_id == Dataset.id).where(Fit.id == fit_id)
    )
    K_expert = expert_poles = on_truth = None
    if truth is not None and truth.get("K") is not None:
        K_expert = torch.tensor(truth["K"], dtype=F64)
        A_true, B_true = torch.tensor(truth["A_bar"], dtype=F64), torch.tensor(truth["B_bar"], dtype=F64)
        expert_poles = closed_loop.closed_loop_poles(A_true, B_true, K_expert)
        on_truth = closed_loop.closed_loop_poles(A_true, B_true, K)
    return Views(
        fit_id=fit_id,
        layer=row.layer,
        partial=bool(row._mapping.get("partial") or False),
        K=K,
        poles=closed_loop.closed_loop_poles(A_bar, B_bar, K),
        response=closed_loop.unit_responses(A_bar, B_bar, K, horizon),
        spread=spread,
        K_expert=K_expert,
        expert_poles=expert_poles,
        poles_on_true_model=on_truth,
    )


def of_fit(
    session: Session,
    tenant: Tenant,
    fit_id: str,
    samples: int = DEFAULT_SAMPLES,
    horizon: int = DEFAULT_HORIZON,
) -> AnalysisOut:
    """The fit's controller views as AnalysisOut."""
    return analysis_out(views(session, tenant, fit_id, samples, horizon))


def analysis_out(v: Views) -> AnalysisOut:
    radius = float(v.poles.abs()[0])
    nominal = torch.linalg.vector_norm(v.response.states, dim=-1)  # (E, T+1)
    inputs = torch.linalg.vector_norm(v.response.actions, dim=-1)  # (E, T)

    def series(e: int, index: int) -> ResponseSeriesOut:
        bands = [None] * 3 if v.spread is None else [_numbers(band[e]) for band in v.spread.state_norms]
        p5, p50, p95 = bands
        return ResponseSeriesOut(
            index=index,
            nominal=_numbers(nominal[e]),
            nominal_input=_numbers(inputs[e]),
            p5=p5,
            p50=p50,
            p95=p95,
        )

    n, m = v.n, v.K.shape[0]
    expert = None
    if v.K_expert is not None and v.expert_poles is not None and v.poles_on_true_model is not None:
        expert = ExpertOut(
            K_expert=v.K_expert.tolist(),
            relative_error=closed_loop.relative_error(v.K, v.K_expert),
            expert_poles=_pairs(v.expert_poles),
            poles_on_true_model=_pairs(v.poles_on_true_model),
            spectral_radius_on_true_model=float(v.poles_on_true_model.abs()[0]),
        )
    spread = None
    if v.spread is not None:
        spread = SpreadOut(
            samples=v.spread.samples,
            seed=SEED,
            fraction_stable=v.spread.fraction_stable,
            spectral_radius_min=v.spread.radius_min,
            spectral_radius_median=v.spread.radius_median,
            spectral_radius_max=v.spread.radius_max,
        )
    return AnalysisOut(
        fit_id=v.fit_id,
        layer=v.layer,
        partial=v.partial,
        K=v.K.tolist(),
        poles=_pairs(v.poles),
        spectral_radius=radius,
        stable=radius < 1,
        horizon=v.horizon,
        responses=ResponsesOut(
            initial_state=[series(i, i) for i in range(n)], input_step=[series(n + j, j) for j in range(m)]
        ),
        spread=spread,
        expert=expert,
    )


def _pairs(poles: torch.Tensor) -> list[list[float]]:
    return [[float(z.real), float(z.imag)] for z in poles.tolist()]


def _numbers(values: torch.Tensor) -> list[float | None]:
    """Finite numbers, None where a diverging run overflowed (JSON has no infinity)."""
    return [x if math.isfinite(x) else None for x in values.tolist()]


def plot(
    session: Session,
    tenant: Tenant,
    fit_id: str,
    kind: PlotKind,
    samples: int = DEFAULT_SAMPLES,
    horizon: int = DEFAULT_HORIZON,
) -> bytes:
    """A PNG of the fit. `losses` and `model_errors` exist for every fit (so far, while it
    runs); `response` and `poles` need its controller (409 before it has one)."""
    kind = PlotKind(kind)
    if kind in (PlotKind.LOSSES, PlotKind.MODEL_ERRORS):
        bounded("samples", samples, MAX_SAMPLES)
        bounded("horizon", horizon, MAX_HORIZON)
        fit = fits.owned_fit(session, tenant, fit_id)
        rows = fits.metrics(session, fit_id)
        return fits.loss_plot(fit, rows) if kind == PlotKind.LOSSES else model_error_plot(fit, rows)
    v = views(session, tenant, fit_id, samples, horizon)
    return response_plot(v) if kind == PlotKind.RESPONSE else pole_plot(v)


def _figure(columns: int = 1, width: float = 6.0) -> tuple[Any, Any]:
    import matplotlib.pyplot as plt  # with the Agg backend: every plot is drawn `one_at_a_time`

    return plt.subplots(1, columns, figsize=(width, 3.5), squeeze=False)


def _png(figure: Any) -> bytes:
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    return buffer.getvalue()


def _message(axis: Any, text: str) -> None:
    axis.text(0.5, 0.5, text, ha="center", va="center", transform=axis.transAxes, fontsize=10, wrap=True)
    axis.set_xticks([])
    axis.set_yticks([])


@one_at_a_time
def model_error_plot(fit: Fit, rows: Sequence[FitMetric]) -> bytes:
    """Each model error of the metrics rows (the fit's parameters' and gain's distances to the
    dataset's ground truth, relative to its norm) per iteration, one curve each."""
    figure, axes = _figure()
    axis = axes[0][0]
    names = list(dict.fromkeys(name for r in rows for name in (r.model_losses or {})))
    if not names:
        reason = "no iterations yet" if not rows else "no model errors: the dataset has no ground truth"
        _message(axis, reason)
    else:
        values: list[float] = []
        for name in names:
            points = [(r.iteration, r.model_losses[name]) for r in rows if name in (r.model_losses or {})]
            axis.plot(*zip(*points, strict=True), label=f"{name} vs truth")
            values += [value for _, value in points]
        if max(values) > 0:  # a relative error of 0 (a parameter found exactly) is not drawn
            log_scale(axis)
        axis.set_xlabel("iteration")
        axis.set_ylabel("|X - X*| / |X*|")
        axis.legend()
    axis.set_title(f"{fit.id}: model errors ({fit.layer}, {fit.state})", fontsize=9)
    return _png(figure)


@one_at_a_time
def response_plot(v: Views) -> bytes:
    """|x_t| from each unit initial state and for each unit input step on the fit's model
    (solid), with the 5-95 % band and the median (dashed) over the sampled models."""
    n, m = v.n, int(v.K.shape[0])
    figure, axes = _figure(2, width=10.0)
    nominal = torch.linalg.vector_norm(v.response.states, dim=-1)  # (E, T+1)
    steps = list(range(v.horizon + 1))
    unstable = float(v.poles.abs()[0]) >= 1
    panels = (
        (axes[0][0], list(range(n)), "from x_0 = e_i", "x_0 = e_{}"),
        (axes[0][1], list(range(n, n + m)), "to a unit step d = e_j on the inputs", "d = e_{}"),
    )
    for axis, experiments, title, label in panels:
        peak = _finite_max(nominal[experiments])
        # Sampled runs are drawn up to a few times the nominal peak (a diverging model would
        # otherwise flatten every other curve); beyond, the axis cuts them.
        top = (
            1.05 * max(peak, min(_finite_max(v.spread.state_norms[-1, experiments]), 3 * peak))
            if v.spread
            else 1.05 * peak
        )
        for index, e in enumerate(experiments):
            colour = f"C{index % 10}"
            axis.plot(steps, nominal[e].tolist(), color=colour, label=label.format(index))
            if v.spread is not None:
                low, median, high = (band[e].clamp(max=1e3 * top) for band in v.spread.state_norms)
                axis.fill_between(steps, low.tolist(), high.tolist(), color=colour, alpha=0.2, linewidth=0)
                axis.plot(steps, median.tolist(), color=colour, linestyle="--", linewidth=0.9)
        if unstable:  # the nominal loop grows: a log scale shows its rate
            log_scale(axis, "symlog", linthresh=1e-3)
        else:
            axis.set_ylim(0.0, top if top > 0 else 1.0)
        axis.set_xlabel("step t")
        axis.set_ylabel("|x_t|")
        axis.set_title(title, fontsize=9)
        axis.legend(fontsize=7, ncol=2)
    band = "; band: 5-95 % of the sampled models, dashed: their median" if v.spread is not None else ""
    figure.suptitle(f"{v.fit_id}: closed-loop response on the fit's model{band}", fontsize=9)
    return _png(figure)


def _finite_max(values: torch.Tensor) -> float:
    """The largest finite value (0 if there is none)."""
    finite = values[torch.isfinite(values)]
    return float(finite.max()) if finite.numel() else 0.0


@one_at_a_time
def pole_plot(v: Views) -> bytes:
    """The closed-loop poles in the complex plane with the unit circle: the fit's model's, the
    sampled models', and (with ground truth) the expert's and the learned gain's on the true
    model."""
    figure, axes = _figure(width=5.0)
    axis = axes[0][0]
    angles = torch.linspace(0, 2 * math.pi, 361, dtype=F64)
    axis.plot(torch.cos(angles).tolist(), torch.sin(angles).tolist(), color="0.5", linewidth=0.8)
    extent = 1.0
    if v.spread is not None:
        sampled = v.spread.poles.flatten()
        label = f"{v.spread.samples} sampled models"
        axis.scatter(sampled.real.tolist(), sampled.imag.tolist(), s=6, color="0.6", alpha=0.4, label=label)
        extent = max(extent, float(sampled.abs().max()))
    layers = [(v.poles, "x", "C3", "fit's model")]
    if v.expert_poles is not None and v.poles_on_true_model is not None:
        layers += [
            (v.expert_poles, "+", "C2", "expert on true model"),
            (v.poles_on_true_model, "1", "C0", "K on true model"),
        ]
    for poles, marker, colour, label in layers:
        axis.scatter(poles.real.tolist(), poles.imag.tolist(), marker=marker, s=70, color=colour, label=label)
        extent = max(extent, float(poles.abs().max()))
    extent *= 1.1
    axis.set_xlim(-extent, extent)
    axis.set_ylim(-extent, extent)
    axis.set_aspect("equal")
    axis.axhline(0, color="0.85", linewidth=0.6, zorder=0)
    axis.axvline(0, color="0.85", linewidth=0.6, zorder=0)
    axis.set_xlabel("real")
    axis.set_ylabel("imaginary")
    axis.set_title(f"{v.fit_id}: poles of A + B K (radius {float(v.poles.abs()[0]):.4g})", fontsize=9)
    axis.legend(fontsize=7, loc="upper right")
    return _png(figure)
