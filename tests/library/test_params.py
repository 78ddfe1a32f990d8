"""Parameterisations keep their constraints for any raw values, and start at the given value."""

import pytest
import torch

from robustlqr.errors import ShapeError
from robustlqr.experiments.problems import stable_system
from robustlqr.params import LQRParameters, PositiveDefinite, PositiveScalar
from tests.systems import F64, eye, spd


@pytest.mark.parametrize("structure", ["full", "diagonal"])
def test_positive_definite_starts_at_its_initial_value_and_stays_definite(structure):
    initial = spd(4, 1) if structure == "full" else torch.diag(torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=F64))
    parameter = PositiveDefinite(initial, structure)
    assert torch.allclose(parameter(), initial)
    with torch.no_grad():
        for raw in parameter.parameters():
            raw.copy_(torch.randn(raw.shape, dtype=F64, generator=torch.Generator().manual_seed(0)) * 2)
    value = parameter().detach()
    assert torch.equal(value, value.mT)
    assert int(torch.linalg.cholesky_ex(value).info) == 0


def test_diagonal_needs_a_diagonal_initial_value():
    with pytest.raises(ShapeError):
        PositiveDefinite(spd(3, 2), "diagonal")


def test_positive_scalar():
    sigma = PositiveScalar(0.1)
    assert float(sigma().detach()) == pytest.approx(0.1)
    with torch.no_grad():
        sigma.log_value.fill_(-50.0)
    assert float(sigma().detach()) > 0


def test_lqr_parameters_learn_only_what_is_asked():
    A, B = stable_system(2, 1, seed=0)
    module = LQRParameters(A, B, eye(2), eye(1), D=50 * eye(3), sigma=0.1, learn={"D", "A_bar"})
    names = {name for name, _ in module.named_parameters()}
    assert names == {"parameters_by_name.A_bar.value", "parameters_by_name.D.log_diagonal"}
    solution = module("robust")
    solution.cost.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in module.parameters())


@pytest.mark.parametrize("layer", ["dare", "lmi", "robust", "finite_horizon"])
def test_every_layer_runs_from_the_module_and_reaches_every_learned_parameter(layer):
    A, B = stable_system(2, 1, seed=1)
    learn = {"B_bar", "Q", "R"} | ({"sigma"} if layer != "finite_horizon" else set())
    module = LQRParameters(A, B, eye(2), eye(1), D=50 * eye(3), sigma=0.1, learn=learn)
    solution = module(layer, x0=torch.ones(2, dtype=F64), horizon=5)
    (solution.K.sum() + solution.cost.sum()).backward()
    for name in learn:
        grads = [raw.grad for raw in module.parameters_by_name[name].parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads), name
        assert any(g.abs().sum() > 0 for g in grads), name


def test_bad_learn_sets_are_refused():
    A, B = stable_system(2, 1, seed=2)
    with pytest.raises(ValueError, match="unknown parameters"):
        LQRParameters(A, B, eye(2), eye(1), learn={"K"})
    with pytest.raises(ValueError, match="D is learned but has no initial value"):
        LQRParameters(A, B, eye(2), eye(1), learn={"D"})
