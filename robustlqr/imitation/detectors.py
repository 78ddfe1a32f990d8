"""Detectors of demonstrations that mislead an imitation learner: actions clipped at an
actuator's bound, an expert that acts on an old state, and recorded states that carry
measurement noise. Each fits u = K x or x' = A x + B u to data that do not obey it, and least
squares then returns a wrong gain or model without complaint.

Each detector is a pure, deterministic function of the trajectories that returns a frozen
dataclass: whether the defect is `found`, the figures behind the verdict, a stable `code` (the
warning's code) and a `message` in words, figures included.

- `saturation` ("saturated_actions"): a channel that sits at its largest (or smallest) value in
  more than `SATURATION_FRACTION` of the steps, while taking many other values below it, is
  clipped there. Those steps are censored: the expert asked for an action beyond the bound, by
  an amount the data do not show, and fitting u = K x to them pulls K toward zero.
  `Saturation.censor` marks them on the trajectories (`Trajectory.censored`), and the action
  loss, behaviour cloning and action errors leave them out. Leaving them out removes most of
  the clipping's bias, not all: near a bound only the steps whose action noise pointed inward
  are kept, so the gain fitted to them is still a little small when that noise is large beside
  the distance to the bound (a censored-regression fit, Tobit, would remove that too).
- `expert_delay` ("delayed_expert"): u_t is fitted by least squares on each of x_t, x_{t-1},
  ... and on all of them together; the actions of an expert that acts k steps late are explained
  by older states beyond x_t, and best by x_{t-k}. The spec's `action_delay` then pairs each
  state with the action taken in answer to it (`actions.policy_pairs`).
- `measurement_noise` ("noisy_states"): with noisy recorded states the regressor x_t of
  x_{t+1} = A x_t + B u_t is noisy, and least squares is biased (errors in variables). An
  instrumental-variable estimate, consistent either way, is compared with it (a Hausman test).

Where a test decides, its statistic is given in standard errors (a normal deviate) and the
threshold is 5: on the clean demonstrations of the tests (five textbook systems, 1 to 8
trajectories, 100 seeds each) none came above 4.
"""

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import torch

from robustlqr.errors import ArgumentError
from robustlqr.imitation.data import Trajectory

RANK_TOLERANCE = 1e-8  # singular values below this times the largest are taken as zero

# Saturation: a side of a channel is a bound when more than this fraction of the steps sit on it
# (a clipped linear expert puts a fraction of its steps there, a smooth one about 1 / steps) ...
SATURATION_FRACTION = 0.05
# ... and the channel takes at least this many other values: a constant channel, a relay
# (bang-bang) or an actuator with a few levels has nothing below its extremes that a linear
# expert would have asked for, and censoring it would leave no steps to fit.
MIN_DISTINCT_OTHERS = 10
TIE_TOLERANCE = 1e-9  # values this close to an extreme, relative to the channel's range, tie it

# Delay: the expert is late when older states explain its actions better than x_t by more than
# DELAY_STANDARD_ERRORS (a chance this large is below 1e-6), and the best of them leaves a
# relative residual lower than x_t's by at least DELAY_MARGIN (2 % of the actions' RMS: less
# changes the fitted gain too little to matter).
DELAY_STANDARD_ERRORS = 5.0
DELAY_MARGIN = 0.02
# A verdict needs this many steps per regressor (of the largest regression a detector runs).
MIN_ROWS_PER_REGRESSOR = 5
RESIDUAL_FLOOR = 1e-10  # residuals below this relative to the data's RMS are rounding

# Measurement noise: flagged when least squares and the instrumental estimate differ by more than
# NOISE_STANDARD_ERRORS (the Hausman statistic's normal equivalent) and by more than
# NOISE_RELATIVE_DIFFERENCE of the instrumental estimate's norm (a difference that matters).
NOISE_STANDARD_ERRORS = 5.0
NOISE_RELATIVE_DIFFERENCE = 0.05
# Below this first-stage F the instruments are weak (Staiger and Stock's rule of thumb): a
# difference too small to be significant may then be hidden in the instrumental estimate's noise.
WEAK_INSTRUMENTS = 10.0


@dataclass(frozen=True)
class Extreme:
    """The smallest or largest value of an action channel: its `value`, the `fraction` of the
    steps at it (to within TIE_TOLERANCE times the channel's range), and how many
    `distinct_others` values the channel takes at the other steps."""

    value: float
    fraction: float
    distinct_others: int

    @property
    def saturated(self) -> bool:
        """Whether the channel is clipped here: many steps on it, many values off it."""
        return self.fraction > SATURATION_FRACTION and self.distinct_others >= MIN_DISTINCT_OTHERS


@dataclass(frozen=True)
class ChannelExtremes:
    """Action channel `channel`'s smallest and largest values over every step, and the
    `tolerance` within which a value ties them."""

    channel: int
    lower: Extreme
    upper: Extreme
    tolerance: float

    def at_saturated_bound(self, values: torch.Tensor) -> torch.Tensor:
        """Which of this channel's `values` sit on a bound where the channel saturates."""
        at = torch.zeros_like(values, dtype=torch.bool)
        for extreme in (self.lower, self.upper):
            if extreme.saturated:
                at |= (values - extreme.value).abs() <= self.tolerance
        return at


@dataclass(frozen=True)
class Saturation:
    """Each action channel's extremes, and `censored`: per trajectory a (T,) mask, True at the
    steps where some channel sits on a bound it saturates at (the expert's action there is
    beyond the bound, unknown)."""

    code: ClassVar[str] = "saturated_actions"
    channels: tuple[ChannelExtremes, ...]
    censored: list[torch.Tensor]

    @property
    def found(self) -> bool:
        return any(c.lower.saturated or c.upper.saturated for c in self.channels)

    def censor(self, trajectories: list[Trajectory]) -> list[Trajectory]:
        """The trajectories this was found on, their censored steps marked."""
        return [
            dataclasses.replace(t, censored=mask) for t, mask in zip(trajectories, self.censored, strict=True)
        ]

    @property
    def censored_fraction(self) -> float:
        steps = sum(mask.numel() for mask in self.censored)
        return sum(int(mask.sum()) for mask in self.censored) / max(steps, 1)

    @property
    def message(self) -> str:
        if not self.found:
            largest = max(max(c.lower.fraction, c.upper.fraction) for c in self.channels)
            return (
                "no action channel is clipped at a bound: no extreme with more than"
                f" {SATURATION_FRACTION:.0%} of the steps and at least {MIN_DISTINCT_OTHERS} other"
                f" values (the most at any channel's extreme: {largest:.1%})"
            )
        clipped = "; ".join(
            f"channel {c.channel} at its {side} bound {extreme.value:.4g} in {extreme.fraction:.1%}"
            " of the steps"
            for c in self.channels
            for side, extreme in (("lower", c.lower), ("upper", c.upper))
            if extreme.saturated
        )
        return (
            f"the actions are clipped by the actuator: {clipped}. At those steps"
            f" ({self.censored_fraction:.1%} of all) the expert asked for an action beyond the bound,"
            " by an amount the data do not show; a gain fitted to them as recorded is pulled toward"
            " zero, so they are left out of behaviour cloning"
        )


def saturation(trajectories: list[Trajectory]) -> Saturation:
    """Each action channel's extremes over every step, and the steps censored by a channel that
    saturates. Each side is judged alone: it saturates when more than SATURATION_FRACTION of the
    steps sit on it and the channel takes at least MIN_DISTINCT_OTHERS other values. So a
    constant channel, or one with only two values (bang-bang), is not saturated: it is no
    clipped linear expert, and censoring all its steps would leave nothing to learn from. (A
    bang-bang expert is a wrong model for u = K x altogether, which this does not judge.)"""
    actions = torch.cat([t.actions for t in trajectories])
    channels = tuple(_extremes(j, actions[:, j]) for j in range(actions.shape[1]))
    censored = torch.zeros(actions.shape[0], dtype=torch.bool)
    for channel in channels:
        censored |= channel.at_saturated_bound(actions[:, channel.channel])
    return Saturation(channels, list(torch.split(censored, [t.length for t in trajectories])))


def _extremes(channel: int, values: torch.Tensor) -> ChannelExtremes:
    lowest, highest = float(values.min()), float(values.max())
    tolerance = TIE_TOLERANCE * (highest - lowest)

    def extreme(value: float) -> Extreme:
        at = (values - value).abs() <= tolerance
        return Extreme(value, float(at.double().mean()), int(torch.unique(values[~at]).numel()))

    return ChannelExtremes(channel, extreme(lowest), extreme(highest), tolerance)


@dataclass(frozen=True)
class Delay:
    """Over the same `samples` steps t >= `max_delay` (`needed` for a verdict; below it the
    figures are empty), for k = 0..max_delay:

    - `relative_residuals[k]`: sqrt(sum |u_t - K_k x_{t-k}|^2 / sum |u_t|^2), K_k by least squares;
    - `standard_errors[k]`: how much better u_t is fitted by all of x_t..x_{t-max_delay} together
      than by x_{t-k} alone (`_improvement`: a few at most when x_{t-k} is all the expert used);

    and `delay`, the lateness found (0: none, or no verdict)."""

    code: ClassVar[str] = "delayed_expert"
    max_delay: int
    relative_residuals: tuple[float, ...]
    standard_errors: tuple[float, ...]
    delay: int
    samples: int
    needed: int

    @property
    def conclusive(self) -> bool:
        return self.samples >= self.needed

    @property
    def found(self) -> bool:
        return self.delay > 0

    @property
    def message(self) -> str:
        r, k = self.relative_residuals, self.delay
        if not self.conclusive:
            return (
                f"cannot tell whether the expert acts late: {self.samples} steps past the first"
                f" {self.max_delay} of the trajectories, at least {self.needed} needed"
            )
        if not self.found:
            later = min(range(1, len(r)), key=r.__getitem__)
            return (
                f"no sign of a late expert: u_t fits x_t with a relative residual of {r[0]:.3g}, the"
                f" best earlier state x_(t-{later}) with {r[later]:.3g} (older states improve on x_t's"
                f" fit by {self.standard_errors[0]:.3g} standard errors)"
            )
        steps = f"{k} step{'s' if k > 1 else ''}"
        return (
            f"the expert appears to act {steps} late: u_t fits the state x_(t-{k}) with a relative"
            f" residual of {r[k]:.3g}, against {r[0]:.3g} for x_t ({self.standard_errors[0]:.3g}"
            " standard errors). A gain fitted to the state and action of the same step imitates a"
            f" controller the expert never used; pair each state with the action {steps} later"
        )


def expert_delay(trajectories: list[Trajectory], max_delay: int = 3) -> Delay:
    """Least squares of u_t on x_{t-k}, k = 0..max_delay, on the steps t >= max_delay of every
    trajectory so that each k explains the same actions, and of u_t on all of them together.

    The expert is late by the k >= 1 of the smallest residual when (1) the older states improve
    the fit of x_t alone by more than DELAY_STANDARD_ERRORS (an expert acting on x_t, noisy or
    not, leaves nothing in u_t that older states explain: its residual is its own noise, or
    zero), and (2) that k's residual is below x_t's by at least DELAY_MARGIN. A late expert whose
    actions are mostly noise, on a system that hardly moves in a step, passes (1) with enough
    data but not (2): a gain fitted without the shift is then about as good. A verdict needs
    MIN_ROWS_PER_REGRESSOR steps per regressor of the joint fit."""
    if max_delay < 1:
        raise ArgumentError(f"max_delay must be at least 1, got {max_delay}", "max_delay")
    n = trajectories[0].states.shape[1]
    kept = [t for t in trajectories if t.length > max_delay]
    samples = sum(t.length - max_delay for t in kept)
    needed = MIN_ROWS_PER_REGRESSOR * n * (max_delay + 1)
    if samples < needed:
        return Delay(max_delay, (), (), 0, samples, needed)
    U = torch.cat([t.actions[max_delay:] for t in kept])
    earlier = [
        torch.cat([t.states[max_delay - k : t.length - k] for t in kept]) for k in range(max_delay + 1)
    ]
    bases = [_basis(X) for X in earlier]
    every = _basis(torch.cat(earlier, dim=-1))
    residuals = tuple(_relative_residual(U, Q) for Q in bases)
    errors = tuple(_improvement(U, Q, every) for Q in bases)
    best = min(range(1, max_delay + 1), key=residuals.__getitem__)
    late = errors[0] > DELAY_STANDARD_ERRORS and residuals[0] - residuals[best] >= DELAY_MARGIN
    return Delay(max_delay, residuals, errors, best if late else 0, samples, needed)


def _relative_residual(U: torch.Tensor, Q: torch.Tensor) -> float:
    """sqrt(|U - X K^T|^2 / |U|^2) for the least-squares K, X's column space spanned by the
    orthonormal Q (0 for actions all zero)."""
    scale = float(U.square().sum())
    if scale == 0:
        return 0.0
    return math.sqrt(float(_residual(U, Q).square().sum()) / scale)


@dataclass(frozen=True)
class NoiseFigures:
    """The two estimates of [A, B] in x_{t+1} = A x_t + B u_t over the steps t >= 1: least squares
    (`A_least_squares`, `B_least_squares`) and two-stage least squares with the instruments
    x_{t-1}, u_{t-1}, u_t (`A_instrumental`, `B_instrumental`), and how they compare:

    - `relative_difference`: |Theta_LS - Theta_IV|_F / |Theta_IV|_F, Theta = [A, B];
    - `standard_errors`: the Hausman test of that difference as a normal deviate (a few at most
      without measurement noise, large with it);
    - `instrument_strength`: the first-stage F of the direction of z_t = [x_t; u_t] the instruments
      predict worst (below WEAK_INSTRUMENTS the instrumental estimate is imprecise along it);
    - `noise_rms`: the RMS measurement noise per state coordinate that the instrumental residuals'
      lag-1 autocovariance implies (-A Sigma_v for white noise Sigma_v; about 0 without it), and
      `state_rms`, the recorded states' RMS, to compare it with;
    - `residual_autocorrelation`: the lag-1 autocorrelation of the least-squares residuals within
      the trajectories (about 0 for process noise alone, negative with measurement noise)."""

    A_least_squares: torch.Tensor
    B_least_squares: torch.Tensor
    A_instrumental: torch.Tensor
    B_instrumental: torch.Tensor
    relative_difference: float
    standard_errors: float
    instrument_strength: float
    noise_rms: float
    state_rms: float
    residual_autocorrelation: float


@dataclass(frozen=True)
class MeasurementNoise:
    """`samples` steps with a predecessor (t >= 1), `needed` for a verdict, and the `figures`
    (None below `needed`).

    `found` when the estimates differ by more than NOISE_STANDARD_ERRORS and by more than
    NOISE_RELATIVE_DIFFERENCE. A finding is always `conclusive` (the test holds whatever the
    instruments' strength); its absence only with instruments of strength WEAK_INSTRUMENTS or
    more, since weak instruments may hide a material difference in sampling noise."""

    code: ClassVar[str] = "noisy_states"
    samples: int
    needed: int
    figures: NoiseFigures | None

    @property
    def found(self) -> bool:
        f = self.figures
        return (
            f is not None
            and f.standard_errors > NOISE_STANDARD_ERRORS
            and f.relative_difference > NOISE_RELATIVE_DIFFERENCE
        )

    @property
    def conclusive(self) -> bool:
        f = self.figures
        return self.found or (f is not None and f.instrument_strength >= WEAK_INSTRUMENTS)

    @property
    def message(self) -> str:
        f = self.figures
        if f is None:
            return (
                f"cannot tell whether the recorded states are noisy: {self.samples} steps with a"
                f" predecessor, at least {self.needed} needed"
            )
        compared = (
            "least squares and an instrumental-variable estimate of [A, B] differ by"
            f" {f.relative_difference:.1%} ({f.standard_errors:.3g} standard errors), and the"
            f" one-step prediction errors have lag-1 autocorrelation {f.residual_autocorrelation:.2f}"
        )
        if self.found:
            return (
                f"the recorded states appear to carry measurement noise of RMS about {f.noise_rms:.3g}"
                f" (the states' RMS is {f.state_rms:.3g}): {compared}. Least squares on noisy states"
                " shrinks [A, B] toward zero, so the identified model and its confidence set are biased"
            )
        if not self.conclusive:
            return (
                f"cannot tell whether the recorded states are noisy: {compared}, but the previous"
                " step predicts some direction of the state too poorly to check least squares"
                f" against (instrument F {f.instrument_strength:.3g}, below {WEAK_INSTRUMENTS:g})"
            )
        return f"no sign of measurement noise that biases the model: {compared}"


def measurement_noise(trajectories: list[Trajectory]) -> MeasurementNoise:
    """Least squares against two-stage least squares of x_{t+1} on z_t = [x_t; u_t].

    A recorded state y_t = x_t + v_t with white measurement noise v makes the error of
    y_{t+1} = A y_t + B u_t + (w_t + v_{t+1} - A v_t) correlated with the regressor y_t: least
    squares is biased toward zero, and its residuals are autocorrelated (v_t is in two of them).
    The instruments y_{t-1}, u_{t-1} (older noise) and u_t (recorded exactly) are uncorrelated
    with that error and predict y_t through the dynamics, so two-stage least squares is
    consistent with or without v. (The past alone predicts only K x_t of a linear expert's
    action, not its fresh exploration, hence u_t among the instruments; strictly that needs an
    expert that acts on the true state, and with one that acts on the noisy record the two
    estimates still part.) Without measurement noise both are consistent, and their difference
    is sampling noise, which the Hausman test measures: by the control-function regression of
    y_{t+1} on z_t and the first-stage residuals z_t - P_W z_t, whose coefficient is zero
    without measurement noise (`_improvement`).

    No verdict with fewer than MIN_ROWS_PER_REGRESSOR steps per regressor of that regression."""
    n, m = trajectories[0].states.shape[1], trajectories[0].actions.shape[1]
    needed = MIN_ROWS_PER_REGRESSOR * (2 * n + m)
    samples = sum(t.length - 1 for t in trajectories)
    if samples < needed:
        return MeasurementNoise(samples, needed, None)
    Y, Z, W, previous = _lagged_regression(trajectories)
    Q_z, Q_w = _basis(Z), _basis(W)
    Z_predicted = Q_w @ (Q_w.mT @ Z)
    Theta_ls = torch.linalg.pinv(Z, rtol=RANK_TOLERANCE) @ Y
    Theta_iv = torch.linalg.pinv(Z_predicted, rtol=RANK_TOLERANCE) @ Y
    control_function = _basis(torch.cat([Z, Z - Z_predicted], dim=-1))
    figures = NoiseFigures(
        A_least_squares=Theta_ls[:n].mT.contiguous(),
        B_least_squares=Theta_ls[n:].mT.contiguous(),
        A_instrumental=Theta_iv[:n].mT.contiguous(),
        B_instrumental=Theta_iv[n:].mT.contiguous(),
        relative_difference=float((Theta_ls - Theta_iv).norm() / Theta_iv.norm().clamp(min=1e-300)),
        standard_errors=_improvement(Y, Q_z, control_function),
        instrument_strength=_instrument_strength(Q_z, Q_w),
        noise_rms=_noise_rms(Y - Z @ Theta_iv, Theta_iv[:n].mT, previous),
        state_rms=float(Y.square().mean().sqrt()),
        residual_autocorrelation=_lag_one_autocorrelation(_residual(Y, Q_z), previous),
    )
    return MeasurementNoise(samples, needed, figures)


def _lagged_regression(
    trajectories: list[Trajectory],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Over the steps t = 1..T-1 of every trajectory: Y = x_{t+1}, Z = [x_t; u_t], the
    instruments W = [x_{t-1}; u_{t-1}; u_t], and `previous`, the pairs (row of step t, row of
    step t-1) of consecutive steps of one trajectory."""
    Y, Z, W, previous = [], [], [], []
    start = 0
    for t in trajectories:
        x, u = t.states, t.actions
        steps = t.length - 1
        Y.append(x[2:])
        Z.append(torch.cat([x[1:-1], u[1:]], dim=-1))
        W.append(torch.cat([x[:-2], u[:-1], u[1:]], dim=-1))
        rows = torch.arange(start + 1, start + steps)
        previous.append(torch.stack([rows, rows - 1], dim=-1))
        start += steps
    return torch.cat(Y), torch.cat(Z), torch.cat(W), torch.cat(previous)


def _basis(X: torch.Tensor) -> torch.Tensor:
    """An orthonormal basis (N, rank) of X's column space."""
    U: torch.Tensor
    singular: torch.Tensor
    U, singular, _ = torch.linalg.svd(X, full_matrices=False)
    if singular.numel() == 0:
        return U
    return U[:, singular > RANK_TOLERANCE * singular[0]]


def _residual(Y: torch.Tensor, Q: torch.Tensor) -> torch.Tensor:
    """Y less its projection on the orthonormal columns Q: the residual of the least-squares fit
    of Y by any regressors that Q spans."""
    return Y - Q @ (Q.mT @ Y)


def _improvement(Y: torch.Tensor, Q_restricted: torch.Tensor, Q_full: torch.Tensor) -> float:
    """How much better regressors spanned by the orthonormal Q_full fit Y than those spanned by
    Q_restricted (a subspace of it), in standard errors: the Lawley-Hotelling trace
    (N - rank) tr(E_f^-1 (E_r - E_f)) of the residual sums of squares and products E_r, E_f, about
    chi-square with (Y's columns x the rank Q_full adds) degrees of freedom when the added
    regressors are unrelated to Y's errors, as a normal deviate (`_normal_equivalent`).
    Residuals below RESIDUAL_FLOOR of Y's RMS count as rounding: an exact fit is not improved
    on, and improving on one is infinitely significant."""
    added = Q_full.shape[1] - Q_restricted.shape[1]
    floor = RESIDUAL_FLOOR**2 * float(Y.square().sum()) / Y.shape[1]
    if added <= 0 or floor == 0:
        return 0.0
    R_restricted, R_full = _residual(Y, Q_restricted), _residual(Y, Q_full)
    E_restricted, E_full = R_restricted.mT @ R_restricted, R_full.mT @ R_full
    floored = E_full + floor * torch.eye(Y.shape[1], dtype=Y.dtype)
    trace = float(torch.trace(torch.linalg.solve(floored, E_restricted - E_full)))
    return _normal_equivalent((Y.shape[0] - Q_full.shape[1]) * trace, Y.shape[1] * added)


def _normal_equivalent(statistic: float, dof: int) -> float:
    """The Wilson-Hilferty normal deviate of a chi-square `statistic` with `dof` degrees of
    freedom, at least 0: (s / dof)^(1/3) is close to normal, so this is about N(0, 1) under the
    chi-square (its lower half at 0: only a statistic larger than usual tells something) and
    grows with the statistic without the tail probability's underflow."""
    spread = 2 / (9 * dof)
    return max((math.cbrt(max(statistic, 0.0) / dof) - (1 - spread)) / math.sqrt(spread), 0.0)


def _instrument_strength(Q_z: torch.Tensor, Q_w: torch.Tensor) -> float:
    """The first-stage F statistic rho^2 / (1 - rho^2) (N - q) / q of the direction of the
    regressors' column space (orthonormal basis Q_z) that the instruments' (Q_w, rank q) predict
    worst, rho its canonical correlation with them (the smallest): how well the weakest
    regressor is instrumented. +inf when the instruments predict the regressors exactly."""
    correlations = torch.linalg.svdvals(Q_w.mT @ Q_z)
    weakest = float(correlations.min()) ** 2 if correlations.numel() else 0.0
    if weakest >= 1:
        return math.inf
    q = Q_w.shape[1]
    return weakest / (1 - weakest) * (Q_z.shape[0] - q) / q


def _noise_rms(residual: torch.Tensor, A: torch.Tensor, previous: torch.Tensor) -> float:
    """sqrt(tr(Sigma_v) / n) for Sigma_v = -A^+ Gamma_1, Gamma_1 the residuals' lag-1
    autocovariance: with white measurement noise the error w_t + v_{t+1} - A v_t of consecutive
    steps shares v_t, so Gamma_1 = -A Sigma_v (0 when the states are recorded exactly)."""
    lag_one = residual[previous[:, 0]].mT @ residual[previous[:, 1]] / max(previous.shape[0], 1)
    covariance = -torch.linalg.pinv(A, rtol=RANK_TOLERANCE) @ lag_one
    return math.sqrt(max(float(torch.trace(covariance)), 0.0) / A.shape[0])


def _lag_one_autocorrelation(residual: torch.Tensor, previous: torch.Tensor) -> float:
    """sum r_t . r_{t-1} / sqrt(sum |r_t|^2 sum |r_{t-1}|^2) over the consecutive pairs."""
    now, before = residual[previous[:, 0]], residual[previous[:, 1]]
    scale = math.sqrt(float(now.square().sum() * before.square().sum()))
    return float((now * before).sum()) / scale if scale > 0 else 0.0


@dataclass(frozen=True)
class DataChecks:
    """What the detectors found on a fit's demonstrations, and the spec's `action_delay`."""

    saturation: Saturation
    delay: Delay
    noise: MeasurementNoise
    applied_delay: int

    @property
    def model_biased(self) -> bool:
        """Whether the identified model is not to be trusted (noisy state measurements)."""
        return self.noise.found

    def findings(self) -> list[tuple[str, str]]:
        """(code, message) of each defect found; a delay the spec already applies is none."""
        messages = [(d.code, d.message) for d in (self.saturation, self.noise) if d.found]
        if self.delay.found and self.delay.delay != self.applied_delay:
            messages.append(
                (self.delay.code, f"{self.delay.message} (set action_delay: {self.delay.delay} in the spec)")
            )
        return messages

    def as_dict(self) -> dict[str, object]:
        return {
            "saturated_actions": {
                "found": self.saturation.found,
                "censored_fraction": self.saturation.censored_fraction,
                "message": self.saturation.message,
            },
            "delayed_expert": {
                "found": self.delay.found,
                "delay": self.delay.delay,
                "conclusive": self.delay.conclusive,
                "message": self.delay.message,
            },
            "noisy_states": {
                "found": self.noise.found,
                "conclusive": self.noise.conclusive,
                "message": self.noise.message,
            },
            "action_delay": self.applied_delay,
        }
