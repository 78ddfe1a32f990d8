"""Fit a controller to demonstrations through a differentiable LQR layer: the loop.

    result = fit(spec, trajectories, ground_truth=None, callback=None)

1. The demonstrations are put in internal units (`scaling`: states and actions divided by their
   RMS, an exact change of coordinates, so the units of the data do not change K).
2. A model is identified from the training demonstrations by least squares (`identify`):
   A_hat, B_hat, sigma_hat and the confidence set D_hat. Every parameter that is not given
   starts there (Q and R: the identity; `starting`). For the robust layer, a D_hat so large that
   no gain is robustly stabilising is shrunk (multiplied by 4 until the program solves) and the
   result says so, with the confidence of the smaller set.
3. Per iteration: the layer (`params.LAYER_FUNCTIONS`, looked up once) turns the current
   parameters into gains, the loss compares them with a minibatch of demonstrations, backward,
   one optimizer step, and a report to the callback (which may stop the fit). A step whose next
   parameters make the layer fail (an infeasible SDP, a non-finite loss) is taken again from the
   previous parameters with half the learning rate, up to `spec.max_step_retries` times; then it
   is rejected: the fit stays at the previous parameters, which the layer solved, with the
   optimizer's momentum reset. So a fit that started never dies of a step, and parameters are
   never left NaN. The fit keeps the iterate with the lowest validation loss (training loss
   without validation data). A validation loss past DIVERGENCE_FACTOR times the best so far is
   divergence: the fit goes back to the best iterate with half the learning rate and fresh
   optimizer state, up to MAX_BACKOFFS times (`Backoff`s, reported).
4. The result (`outcome`) has the gain and parameters in the user's units, the identification,
   every candidate gain judged on the evaluation set with the one to deploy (`candidates`), and
   `warnings` (`fit_warnings`) for a gain that is worse than another candidate, destabilises the
   identified model, never moved, diverged or had not converged.

The same spec, data and seed give the same result.

    results = fit_group(specs, trajectories, ground_truth=None, callbacks=None, on_outcomes=None)

trains several specs on the same demonstrations side by side: step 3's layer call is made once
for all of them (their parameters stacked on the layer's batch dimension), those that differ
only in values are stepped as one (`Cohort`: one stacked tensor per parameter, one optimizer,
one loss call), and what depends only on the data's split is prepared once (`Shared`);
everything else is each fit's own (`Run`), so each result is the one `fit` gives for its spec,
to rounding.
"""

import contextlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import cast

import torch

from robustlqr._checks import ArrayLike
from robustlqr.errors import ArgumentError, LinAlgError, RobustLQRError
from robustlqr.imitation.cohort import Attempted, Cohort, Piece, gather
from robustlqr.imitation.data import Trajectory
from robustlqr.imitation.expert import UncertainSystem
from robustlqr.imitation.outcome import (
    FitOutcome,
    judge_together,
)
from robustlqr.imitation.phases import phase
from robustlqr.imitation.run import Callback, FitError, Objective, Run, Shared, group_key, require_finite
from robustlqr.imitation.spec import FitSpec
from robustlqr.layers import RobustLQRSolution, compile_kernels


def fit(
    spec: FitSpec,
    trajectories: Iterable[Trajectory | Mapping[str, ArrayLike]],
    ground_truth: UncertainSystem | None = None,
    callback: Callback | None = None,
    threads: int = 1,
) -> FitOutcome:
    """The fit of `spec` to the demonstrations (module docstring): a group of one
    (`fit_group`), so that it is the same fit, to the last bit, as in any group. It runs with
    `threads` torch threads (the setting is restored after): the layers' matrices are small,
    and a second thread per process made fits 3 x slower on a 2-core machine
    (docs/performance.md)."""
    (outcome,) = fit_group([spec], trajectories, ground_truth, [callback], threads)
    if isinstance(outcome, RobustLQRError):
        raise outcome
    return outcome


def fit_group(
    specs: Sequence[FitSpec],
    trajectories: Iterable[Trajectory | Mapping[str, ArrayLike]],
    ground_truth: UncertainSystem | None = None,
    callbacks: Sequence[Callback | None] | None = None,
    threads: int = 1,
    on_outcomes: Callable[[Sequence[tuple[int, FitOutcome | RobustLQRError]]], None] | None = None,
) -> list[FitOutcome | RobustLQRError]:
    """The fits of several specs to the same demonstrations, trained side by side: each
    iteration solves the layer once for all of them, their parameters stacked on its batch
    dimension (`group_key` says which specs can be). Everything else is each fit's own: its
    minibatches, optimizer, retaken and rejected steps, back-offs, best iterate, callback and
    end; so each outcome is the one `fit` gives for that spec alone (to rounding: a batched
    solve's arithmetic is not bit for bit a single one's). A fit that fails gives its error in
    its place; the others go on. `on_outcomes([(i, outcome), ...])` hands over the fits that
    ended, as soon as they have (the others may still be training), those that ended together
    at once."""
    specs = list(specs)
    keys = {group_key(spec) for spec in specs}
    if len(keys) > 1:
        raise ArgumentError(f"fit_group: specs that cannot share a layer call ({len(keys)} kinds)", "specs")
    callbacks = list(callbacks) if callbacks is not None else [None] * len(specs)
    trajectories = list(trajectories)
    outcomes: list[FitOutcome | RobustLQRError | None] = [None] * len(specs)
    shared = Shared()
    runs: dict[int, Run] = {}

    just_ended: list[tuple[int, FitOutcome | RobustLQRError]] = []

    def ended(i: int, outcome: FitOutcome | RobustLQRError) -> None:
        outcomes[i] = outcome
        runs.pop(i, None)
        just_ended.append((i, outcome))

    def hand_over() -> None:
        if just_ended and on_outcomes is not None:
            on_outcomes(list(just_ended))
        just_ended.clear()

    with _torch_threads(threads):
        for i, (spec, callback) in enumerate(zip(specs, callbacks, strict=True)):
            phase("preparing", i + 1, len(specs))
            try:
                runs[i] = Run(spec, trajectories, ground_truth, callback, shared)
            except RobustLQRError as error:
                ended(i, error)
        for i, gains in _stacked_starts(runs).items():
            try:
                runs[i].start(gains)
            except RobustLQRError as error:
                ended(i, error)
        cohorts: list[Cohort] = []
        while True:
            in_cohorts = {i for cohort in cohorts for i in cohort.indices}
            finished = {i: run for i, run in runs.items() if not run.going and i not in in_cohorts}
            for i, outcome in _outcomes(finished, shared).items():
                ended(i, outcome)
            hand_over()
            if not runs:
                break
            # Runs on their own (new, or out of a cohort) stacked where they agree.
            cohorts = gather(cohorts, {i: run for i, run in runs.items() if i not in in_cohorts})
            in_cohorts = {i for cohort in cohorts for i in cohort.indices}
            alone = [(i, run) for i, run in runs.items() if i not in in_cohorts]
            steps = _iteration(cohorts, alone)
            cohorts = [cohort for cohort in cohorts if cohort.runs]
            for i, run, step in steps:
                try:
                    if step is None:  # a stacked call that failed: the run's first attempt, alone
                        step = _attempt_error(run)
                    gains, loss = run.attempts(after=step) if isinstance(step, Exception) else step
                    run.end_iteration(gains, loss)
                except RobustLQRError as error:
                    ended(i, error)
    assert all(outcome is not None for outcome in outcomes)  # every run ended above
    return cast(list[FitOutcome | RobustLQRError], outcomes)


@contextlib.contextmanager
def _torch_threads(threads: int) -> Iterator[None]:
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous_threads)


def warm_up(progress: Callable[[str], None] | None = None) -> None:
    """Load what a process's first fit would, which a worker pays at its start instead, not
    inside a user's fit: torch's first optimizer imports torch._dynamo (2-4 s here), and the
    robust layer's kernels are loaded from numba's cache (about a second), or compiled once per
    install (about 4 minutes; `progress` told every 10 s) where no process has yet."""
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])
    compile_kernels(progress)


def _solve_together(
    objective: Objective, pieces: Sequence[Piece]
) -> list[tuple[torch.Tensor, RobustLQRSolution | None]]:
    """One call of the (common) layer on every piece's parameters, one after another on its
    batch dimension (`objective`: any of theirs); each piece's gains, and its part of the
    solution where it is the robust layer's (the next call's warm start)."""
    shared = set.intersection(*(set(piece.values) for piece in pieces))  # a layer takes only what it needs
    values = {
        name: torch.cat([piece.values[name] for piece in pieces])
        for name in pieces[0].values
        if name in shared
    }
    sizes = [piece.size for piece in pieces]
    warm = RobustLQRSolution.concatenate([piece.warm for piece in pieces], sizes)
    solution = objective.layer(values, x0=objective.x0, horizon=objective.horizon, warm_start=warm)
    parts, start = [], 0
    for size in sizes:
        robust = (
            solution.select(range(start, start + size)) if isinstance(solution, RobustLQRSolution) else None
        )
        parts.append((solution.K[start : start + size], robust))
        start += size
    return parts


def _iteration(cohorts: list["Cohort"], alone: list[tuple[int, "Run"]]) -> list[tuple[int, "Run", Attempted]]:
    """Every run's first attempt at this iteration's step, from one layer call on all their
    parameters (the cohorts' stacked tensors and the others' values) and one backward pass; the
    cohorts end their runs' iterations themselves. Returns the runs for the group to end the
    iteration of, each with its attempt: the runs on their own and those that left a cohort. A
    layer call that fails does not say for which problem: the runs on their own then make their
    first attempt alone (as they would have in the call), and each cohort row is solved alone,
    so that only the rows whose own problem fails leave their cohort; the call is made again for
    the others."""
    for _, run in alone:
        run.begin_iteration()
    pieces = [cohort.begin() for cohort in cohorts] + [Piece.of(run.objective) for _, run in alone]
    objective = cohorts[0].objective if cohorts else alone[0][1].objective
    left: list[tuple[int, Run, Attempted]] = []
    while True:
        try:
            solutions = _solve_together(objective, pieces)
            break
        except (RobustLQRError, LinAlgError):
            left += [(i, run, None) for i, run in alone]
            alone = []
            failing = [_failing_rows(objective, cohort) for cohort in cohorts]
            if not any(failing):  # the call fails, and no row alone: each run makes its attempt alone
                return left + [attempt for cohort in cohorts for attempt in cohort.fail()]
            pieces = []
            for cohort, failures in zip(cohorts, failing, strict=True):
                dropped, piece = cohort.drop(failures)
                left += dropped
                pieces.append(piece)
            cohorts = [cohort for cohort, piece in zip(cohorts, pieces, strict=True) if piece.size]
            pieces = [piece for piece in pieces if piece.size]
            if not pieces:
                return left
    total: list[torch.Tensor] = []
    for cohort, (gains, robust) in zip(cohorts, solutions, strict=False):
        total.append(cohort.losses(gains, robust).sum())
    attempts: list[tuple[int, Run, Attempted]] = []
    for (i, run), (stacked, robust) in zip(alone, solutions[len(cohorts) :], strict=True):
        if robust is not None:
            run.objective.warm_start = robust.part(0)
        gains = stacked[0]
        try:
            loss = run.objective.loss(gains, run.batch)
            require_finite(loss, "training loss")
            attempts.append((i, run, (gains, loss)))
            total.append(loss)
        except RobustLQRError as error:
            attempts.append((i, run, error))
    if total:
        cast(torch.Tensor, sum(total)).backward()  # type: ignore[no-untyped-call]  # each fit's own gradients
    for k, (i, run, step) in enumerate(attempts):
        if not isinstance(step, Exception):
            try:
                run.require_finite_gradients()
            except RobustLQRError as error:
                attempts[k] = (i, run, error)
    for cohort in cohorts:
        attempts += cohort.end()
    return attempts + left


def _failing_rows(objective: Objective, cohort: Cohort) -> dict[int, Attempted]:
    """The cohort's rows whose layer call fails alone, with the error each meets."""
    failures: dict[int, Attempted] = {}
    for r, row in enumerate(cohort.rows()):
        try:
            with torch.no_grad():
                _solve_together(objective, [row])
        except (RobustLQRError, LinAlgError) as error:
            failures[r] = error if isinstance(error, RobustLQRError) else FitError(str(error))
    return failures


def _stacked_starts(runs: dict[int, "Run"]) -> dict[int, torch.Tensor | None]:
    """Each run's gains at its starting values from one layer call, or None for each (each
    solves its own) where there is one run or that call fails."""
    if len(runs) > 1:
        try:
            with torch.no_grad():
                objectives = [run.objective for run in runs.values()]
                solutions = _solve_together(objectives[0], [Piece.of(o) for o in objectives])
            gains: dict[int, torch.Tensor | None] = {}
            for (i, run), (stacked, robust) in zip(runs.items(), solutions, strict=True):
                if robust is not None:
                    run.objective.warm_start = robust.part(0)
                gains[i] = stacked[0]
            return gains
        except (RobustLQRError, LinAlgError):
            pass
    return dict.fromkeys(runs)


def _outcomes(ending: dict[int, "Run"], shared: "Shared") -> dict[int, FitOutcome | RobustLQRError]:
    """The outcomes (or errors) of runs that ended together, their learned gains judged stacked
    (`outcome.judge_together`) where they are several."""
    if not ending:
        return {}
    finals = {i: run.final_state() for i, run in ending.items()}
    # Judged stacked however many ended together (one too), so that a fit's figures are the same
    # alone as in a group.
    phase("judging the gain" if len(finals) == 1 else f"judging the {len(finals)} gains that ended together")
    truth = next(iter(ending.values())).truth
    with contextlib.suppress(RobustLQRError):  # then each judges its own, and meets its own error
        judge_together(list(finals.values()), truth, shared.judged)
    outcomes: dict[int, FitOutcome | RobustLQRError] = {}
    for k, (i, final) in enumerate(finals.items()):
        phase("judging candidates: outcome", k + 1, len(finals))
        try:
            outcomes[i] = ending[i].outcome(final, shared.judged)
        except RobustLQRError as error:
            outcomes[i] = error
    return outcomes


def _attempt_error(run: "Run") -> tuple[torch.Tensor, torch.Tensor] | RobustLQRError:
    try:
        return run.attempt()
    except (RobustLQRError, LinAlgError) as error:
        return error if isinstance(error, RobustLQRError) else FitError(str(error))
