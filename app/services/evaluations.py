"""Evaluations: how a given gain behaves on a given system, answered at once.

The checks that need no numerics (which model was given, the size limits) run where the
request is; the numerics run in `EvaluationPool`, a small pool of processes of their own, at
the workers' lower CPU priority. A certificate at n = 20 takes seconds of solver time, which
there is off the API's GIL and cores (docs/reliability.md, "Evaluations", has the
measurements: with n <= 20 a single thread already kept the API answering; the process
cuts what four evaluations at once add to others' latency).
"""

import asyncio
import math
import multiprocessing
import os
from collections import Counter
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

import torch
from sqlalchemy import Select, select
from sqlalchemy.orm import Session

from app.core.config import Settings
from app.core.processes import exit_when_orphaned
from app.models import Evaluation, Fit, Tenant
from app.schemas import ControllerOut, EvaluationCreate, EvaluationOut, EvaluationResult, Matrix
from app.services.errors import BusyError, InvalidError, TooManyError
from app.services.ownership import owned
from robustlqr import assessment
from robustlqr.errors import RobustLQRError, SolverError

RETRY_AFTER_SECONDS = 5


@dataclass(frozen=True)
class Model:
    """What an evaluation computes on: the model, the gain, the weights, and D if given."""

    A: Matrix
    B: Matrix
    K: Matrix
    Q: Matrix
    R: Matrix
    D: Matrix | None
    sigma: float
    nominal: bool  # given as A_bar, B_bar (and D): errors name those fields


def checked_model(body: EvaluationCreate, settings: Settings, fit: ControllerOut | None = None) -> Model:
    """The model of the request, with what it leaves out taken from `fit` (the controller of
    its fit_id) if given; sizes held to the same limits as a dataset's (n, m)."""
    single = body.A is not None or body.B is not None
    nominal = body.A_bar is not None or body.B_bar is not None
    if single and nominal:
        raise InvalidError("give either A and B, or A_bar, B_bar and D: not both", "A")
    if single and body.D is not None:
        detail = "D is the uncertainty set of a nominal model: give it with A_bar and B_bar, not with A and B"
        raise InvalidError(detail, "D")
    if single and (body.A is None or body.B is None):
        raise InvalidError("a model needs both A and B", "A" if body.A is None else "B")
    K = body.K if body.K is not None else (fit.K if fit else None)
    if K is None:
        raise InvalidError("give the gain K, or the fit_id of a fit whose gain to evaluate", "K")
    if single:
        A, B, D = body.A, body.B, None
    else:
        A = body.A_bar if body.A_bar is not None else (fit.A_bar if fit else None)
        B = body.B_bar if body.B_bar is not None else (fit.B_bar if fit else None)
        D = body.D if body.D is not None else (fit.D if fit and not nominal else None)
        if A is None or B is None:
            detail = "give A and B, or A_bar and B_bar (optionally with D), or the fit_id of a fit"
            raise InvalidError(detail, "A_bar" if nominal else "A")
    assert A is not None and B is not None  # the checks above: the model given has both
    n, m = len(A), len(K)
    if n > settings.max_state_dim:
        raise InvalidError(f"at most {settings.max_state_dim} states, got {n}", "A" if single else "A_bar")
    if m > settings.max_action_dim:
        raise InvalidError(f"at most {settings.max_action_dim} inputs (rows of K), got {m}", "K")
    Q = body.Q if body.Q is not None else (fit.Q if fit else _identity(n))
    R = body.R if body.R is not None else (fit.R if fit else _identity(m))
    sigma = body.sigma if body.sigma is not None else (fit.sigma if fit and fit.sigma else 1.0)
    return Model(A, B, K, Q, R, D, sigma, nominal=not single)


def _identity(size: int) -> Matrix:
    return [[float(i == j) for j in range(size)] for i in range(size)]


def stored(
    session: Session, tenant: Tenant, fit_id: str | None, model: Model, result: EvaluationResult
) -> EvaluationOut:
    """Keep the evaluation (what was evaluated, and the answer); the caller commits. A fit
    deleted while it was evaluated is not found (404), its evaluation not kept."""
    if fit_id is not None:
        owned(session, tenant, Fit, fit_id, "fit", "fit_id", lock="share")
    names = ("A_bar", "B_bar") if model.nominal else ("A", "B")
    request = {names[0]: model.A, names[1]: model.B, "K": model.K, "Q": model.Q, "R": model.R}
    request |= {"D": model.D} if model.D is not None else {}
    row = Evaluation(
        tenant_id=tenant.id,
        fit_id=fit_id,
        request=request | {"sigma": model.sigma},
        result=result.model_dump(),
    )
    session.add(row)
    session.flush()
    return evaluation_out(row)


def evaluation_out(row: Evaluation) -> EvaluationOut:
    return EvaluationOut(
        **row.result, id=row.id, fit_id=row.fit_id, created_at=row.created_at, request=row.request
    )


def owned_evaluation(session: Session, tenant: Tenant, evaluation_id: str) -> Evaluation:
    return owned(session, tenant, Evaluation, evaluation_id, "evaluation")


def listing(tenant: Tenant, fit_id: str | None = None) -> Select[Evaluation]:
    """The tenant's evaluations (of one fit, if given), oldest first."""
    query = select(Evaluation).where(Evaluation.tenant_id == tenant.id)
    if fit_id is not None:
        query = query.where(Evaluation.fit_id == fit_id)
    return query.order_by(Evaluation.created_at, Evaluation.id)


def evaluated(model: Model) -> EvaluationResult:
    """Spectral radius, stationary cost and (given D) the worst-case bound. A certificate the
    solver cannot settle is reported in `worst_case_error`, beside the rest, not as a refusal:
    the request was valid."""
    A, B, K, Q, R = model.A, model.B, model.K, model.Q, model.R
    try:
        radius = float(assessment.spectral_radius(A, B, K))
        cost = float(assessment.stationary_cost(A, B, K, Q, R, model.sigma))
        bound, certificate_error = None, None
        if model.D is not None:
            try:
                bound = float(assessment.worst_case_bound(A, B, K, Q, R, model.D, model.sigma))
            except SolverError as unsettled:
                certificate_error = str(unsettled)
    except RobustLQRError as invalid:
        field = invalid.field
        if model.nominal and field is not None:
            field = {"A": "A_bar", "B": "B_bar"}.get(field, field)
        raise InvalidError(str(invalid), field) from None
    return EvaluationResult(
        spectral_radius=radius,
        stable=radius < 1,
        stationary_cost=_finite(cost),
        worst_case_bound=_finite(bound),
        worst_case_error=certificate_error,
    )


def _finite(value: float | None) -> float | None:
    return value if value is not None and not math.isinf(value) else None


def _start_evaluator(parent: int, niceness: int, threads: int) -> None:
    exit_when_orphaned(parent)  # an API killed outright leaves no evaluation process behind
    os.nice(niceness)
    torch.set_num_threads(threads)


class EvaluationPool:
    """Runs `evaluated` in `evaluation_processes` processes of their own (0: in a thread of
    this one, for an embedded use that wants no extra process), with at most
    `evaluation_queue` evaluations queued or running per API process; past that a BusyError
    (503, Retry-After). A process starts with the first evaluation, not with the API: it holds
    torch and cvxpy (some 650 MB), which an API whose users never evaluate need not pay for;
    that first evaluation waits for the imports (8 s on the 2-core machine)."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.in_flight = 0
        self.in_flight_of: Counter[str] = Counter()  # by tenant
        self.executor = self._new_executor()

    def _new_executor(self) -> Executor:
        if self.settings.evaluation_processes == 0:
            return ThreadPoolExecutor(max_workers=1, thread_name_prefix="evaluation")
        return ProcessPoolExecutor(
            max_workers=self.settings.evaluation_processes,
            # spawn, not fork: a fork of a process running threads (uvicorn's, torch's) can hang
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_start_evaluator,
            initargs=(os.getpid(), self.settings.worker_niceness, self.settings.worker_threads),
        )

    async def run(self, model: Model, tenant_id: str) -> EvaluationResult:
        """`evaluated(model)` for the tenant: TooManyError (429) past its own share of places,
        BusyError (503) past the process's."""
        if self.in_flight_of[tenant_id] >= self.settings.max_evaluations_per_tenant:
            raise TooManyError(
                f"this tenant has {self.in_flight_of[tenant_id]} evaluations queued or running here,"
                " the most it may; retry later",
                RETRY_AFTER_SECONDS,
            )
        if self.in_flight >= self.settings.evaluation_queue:
            raise BusyError(
                f"{self.in_flight} evaluations are queued or running here; retry later", RETRY_AFTER_SECONDS
            )
        self.in_flight += 1
        self.in_flight_of[tenant_id] += 1
        try:
            for _ in range(2):
                executor = self.executor
                try:
                    return await asyncio.get_running_loop().run_in_executor(executor, evaluated, model)
                except BrokenProcessPool:
                    # A process of the pool died (the OOM killer, a signal), before this
                    # evaluation or during it: a new pool, and this evaluation once more there.
                    # Every evaluation in flight meets the same broken pool; the first replaces
                    # it, the others use the replacement (each making its own started as many
                    # pools, of 700 MB each, as there were evaluations).
                    if self.executor is executor:
                        self.executor = self._new_executor()
            raise BusyError("the evaluation's process died twice; retry later", RETRY_AFTER_SECONDS)
        finally:
            self.in_flight -= 1
            self.in_flight_of[tenant_id] -= 1
            if not self.in_flight_of[tenant_id]:
                del self.in_flight_of[tenant_id]

    async def close(self) -> None:
        """Queued evaluations dropped, the running one finished (the API's graceful time covers
        it), the processes joined."""
        await asyncio.to_thread(self.executor.shutdown, wait=True, cancel_futures=True)
