"""A native solver's crash (Clarabel's Rust panic reaches Python as pyo3's PanicException, a
BaseException that passes every `except Exception`) is the failure of that solve alone: a typed
SolverCrashedError, which a fit meets as a failed step; the process's own exits pass."""

import pytest
import torch

from robustlqr.errors import SolverCrashedError, SolverError, solver_crashes_as_errors
from robustlqr.experiments.systems import double_integrator, expert_demonstrations
from robustlqr.imitation import FitOutcome, FitSpec, fit_group
from robustlqr.layers import lmi_lqr, sdp

F64 = torch.float64


class PanicException(BaseException):
    """What pyo3 raises for a Rust panic (its own class is not importable)."""


def panicking(monkeypatch, when):
    """The LMI-LQR layer, crashing natively on the calls `when(call, batch)` picks."""
    program = sdp.lmi_lqr_program
    calls = []

    def crashing_program(n, m):
        layer, problem = program(n, m)

        def call(*inputs, **kwargs):
            calls.append(len(inputs[0]))
            if when(len(calls), len(inputs[0])):
                raise PanicException("Eigval error")
            return layer(*inputs, **kwargs)

        return call, problem

    monkeypatch.setattr(sdp, "lmi_lqr_program", crashing_program)
    return calls


def test_a_panic_inside_a_solve_is_a_typed_solver_error(monkeypatch):
    panicking(monkeypatch, lambda call, batch: True)
    A = torch.tensor([[1.0, 0.1], [0.0, 1.0]], dtype=F64)
    B = torch.tensor([[0.0], [0.1]], dtype=F64)
    with pytest.raises(
        SolverCrashedError, match="LMI-LQR: the solver crashed .PanicException: Eigval error"
    ) as caught:
        lmi_lqr(A, B, torch.eye(2, dtype=F64), torch.eye(1, dtype=F64))
    assert isinstance(caught.value, SolverError) and isinstance(caught.value.__cause__, PanicException)


@pytest.mark.parametrize("exit_", [SystemExit(3), KeyboardInterrupt()])
def test_the_processs_own_exits_pass(exit_):
    with pytest.raises(type(exit_)), solver_crashes_as_errors("a solve"):
        raise exit_


def test_a_panic_in_a_groups_stacked_solve_costs_no_fit(monkeypatch):
    """The stacked call of iteration 2 crashes: each fit takes that step alone, and goes on."""
    calls = panicking(monkeypatch, lambda call, batch: batch > 1 and call == 2)
    system = double_integrator()
    trajectories = expert_demonstrations(system, count=8, horizon=20)
    specs = [FitSpec(layer="lmi", iterations=3, seed=seed) for seed in (0, 1)]
    outcomes = fit_group(specs, trajectories)
    assert all(isinstance(outcome, FitOutcome) for outcome in outcomes), outcomes
    assert [o.iterations for o in outcomes] == [3, 3] and calls[1] == 2 and calls[2:4] == [1, 1]
