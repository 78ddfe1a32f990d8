"""The validation cost (the paper's Table 2 measure) is the mean summed cost of `rollout` on the
true system's draws, for every gain at once, and +inf, never NaN, for a gain that diverges."""

import math

import torch

from robustlqr.assessment import rollout, sample_models
from robustlqr.imitation import synthetic_expert, validation_cost
from robustlqr.imitation.expert import validation_costs


def test_each_gains_validation_cost_is_the_mean_cost_of_its_rollouts_on_the_same_draws():
    system = synthetic_expert(3, 2, seed=3, D_range=(20.0, 40.0))
    generator = torch.Generator().manual_seed(1)
    gains = torch.stack(
        [
            system.K + 0.1 * torch.randn(system.K.shape, generator=generator, dtype=torch.float64)
            for _ in range(5)
        ]
    )
    draws, horizon, seed = 30, 20, 7
    costs = validation_costs(gains, system, draws, horizon, seed)
    drawn = torch.Generator().manual_seed(seed)  # the draws, in validation_costs' order
    A, B = sample_models(system.A_bar, system.B_bar, system.D, draws, generator=drawn)
    x0 = torch.randn(draws, 3, dtype=torch.float64, generator=drawn)
    noise = torch.randn(horizon, draws, 3, dtype=torch.float64, generator=drawn)
    for K, cost in zip(gains, costs, strict=True):
        run = rollout(A, B, K, system.Q, system.R, x0, horizon, system.sigma, noise=noise)
        expected = float(run.costs.sum(-1).mean())
        assert abs(cost - expected) <= 1e-12 * expected
        assert cost == validation_cost(K, system, draws, horizon, seed)


def test_a_gain_whose_runs_overflow_costs_infinity():
    system = synthetic_expert(2, 1, seed=3, D_range=(20.0, 40.0))
    (cost,) = validation_costs(torch.full((1, 1, 2), 1e6, dtype=torch.float64), system, horizon=200)
    assert cost == math.inf
