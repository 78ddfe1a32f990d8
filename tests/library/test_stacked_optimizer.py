"""The optimizers of a cohort's fits as one (`StackedOptimizer`): each row steps as the fit's own
torch optimizer would, whatever step it is at, and converts back to one."""

import pytest
import torch

from robustlqr.imitation.run import make_optimizer
from robustlqr.imitation.spec import FitSpec
from robustlqr.imitation.stacked_optimizer import StackedOptimizer

OPTIMIZERS = [
    {"name": "adam"},
    {"name": "sgd", "momentum": 0.5},
    {"name": "sgd", "momentum": 0.0},
    {"name": "rmsprop", "momentum": 0.3},
    {"name": "rmsprop", "momentum": 0.0},
]


@pytest.mark.parametrize("optimizer", OPTIMIZERS, ids=lambda o: f"{o['name']}-{o.get('momentum', '')}")
def test_each_row_steps_as_its_own_torch_optimizer_from_any_step(optimizer):
    generator = torch.Generator().manual_seed(0)
    shapes = [(2, 3), (3,)]
    rates, steps_before = [0.1, 0.01, 0.3], [0, 3, 7]  # a fresh optimizer beside older ones
    specs = [FitSpec(optimizer=optimizer | {"lr": lr}) for lr in rates]

    def gradients():
        return [torch.randn(shape, generator=generator, dtype=torch.float64) for shape in shapes]

    fits = []
    for spec, lr, before in zip(specs, rates, steps_before, strict=True):
        parameters = [torch.randn(shape, generator=generator, dtype=torch.float64) for shape in shapes]
        for p in parameters:
            p.requires_grad_()
        own = make_optimizer(spec, parameters, lr)
        for _ in range(before):
            for p, g in zip(parameters, gradients(), strict=True):
                p.grad = g
            own.step()
        fits.append((parameters, own))

    leaves = [torch.stack([f[0][k].detach() for f in fits]) for k in range(len(shapes))]
    stacked = StackedOptimizer.of_fits(specs[0].optimizer, leaves, [own for _, own in fits])
    for _ in range(5):
        grads = [gradients() for _ in fits]
        for (parameters, own), gs in zip(fits, grads, strict=True):
            for p, g in zip(parameters, gs, strict=True):
                p.grad = g
            own.step()
        for k, leaf in enumerate(leaves):
            leaf.grad = torch.stack([gs[k] for gs in grads])
        stacked.step(leaves)
        for row, (parameters, _) in enumerate(fits):
            for k, p in enumerate(parameters):
                assert torch.allclose(leaves[k][row], p.detach(), rtol=1e-14, atol=1e-14)

    # Back to a fit's own optimizer: the next steps are the ones it takes.
    row = 1
    parameters, own = fits[row]
    mine = [leaf[row].clone().requires_grad_() for leaf in leaves]
    back = make_optimizer(specs[row], mine, rates[row])
    back.load_state_dict(stacked.row(row, back))
    for _ in range(3):
        for p, q, g in zip(parameters, mine, gradients(), strict=True):
            p.grad, q.grad = g, g.clone()
        own.step()
        back.step()
    for p, q in zip(parameters, mine, strict=True):
        assert torch.allclose(p.detach(), q.detach(), rtol=1e-14, atol=1e-14)
