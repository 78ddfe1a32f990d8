"""Imitation of an LQR expert on textbook systems: what a user's first fits look like.

    rlqr experiment systems --out results/systems

Each system is a continuous-time model from a textbook, with constants of our own, discretised
by zero-order hold (except the random one, drawn in discrete time). The expert is the nominal LQR
gain of the true system for Q = R = I; its demonstrations (32 of 60 steps by default) start at
x_0 ~ N(0, I), with process noise N(0, 0.02^2 I) and action noise N(0, 0.1^2 I) on the applied
action (the recorded one). Every fit is judged on the true system: the stationary cost of its gain
(Q = R = I, unit process noise) against the expert's, and closed-loop stability.

Rows per system and layer: the minimal spec (only the layer; everything else the defaults),
and the minimal spec with the paper's trajectory loss, or with the paper's optimizer (RMSprop,
lr 0.01, momentum 0.5).
"""

import argparse
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from robustlqr import F64
from robustlqr.assessment import spectral_radius, stationary_cost
from robustlqr.imitation import FitSpec, Trajectory, fit
from robustlqr.layers import dare_lqr

PROCESS_NOISE = 0.02
ACTION_NOISE = 0.1


@dataclass(frozen=True)
class TextbookSystem:
    """A discrete-time system x' = A x + B u and the description of where it comes from."""

    name: str
    A: torch.Tensor
    B: torch.Tensor
    description: str
    data_scale: float = 1.0  # the demonstrations' numbers are this many times the model's

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    def expert_gain(self) -> torch.Tensor:
        """The nominal LQR gain for Q = R = I (u = K x)."""
        return dare_lqr(self.A, self.B, torch.eye(self.n, dtype=F64), torch.eye(self.m, dtype=F64)).K

    def cost(self, K: torch.Tensor) -> float:
        """Stationary cost per step of u = K x on the true system, Q = R = I, unit noise (+inf if
        the closed loop is unstable)."""
        eye_n, eye_m = torch.eye(self.n, dtype=F64), torch.eye(self.m, dtype=F64)
        return float(stationary_cost(self.A, self.B, K, eye_n, eye_m, 1.0))


def zero_order_hold(
    A_c: torch.Tensor | list[list[float]], B_c: torch.Tensor | list[list[float]], dt: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact discretisation of x_dot = A_c x + B_c u with u held constant over each step."""
    A_c, B_c = torch.as_tensor(A_c, dtype=F64), torch.as_tensor(B_c, dtype=F64)
    n, m = B_c.shape
    block = torch.zeros(n + m, n + m, dtype=F64)
    block[:n, :n], block[:n, n:] = A_c, B_c
    exponential = torch.linalg.matrix_exp(block * dt)
    return exponential[:n, :n], exponential[:n, n:]


def double_integrator(dt: float = 0.1) -> TextbookSystem:
    A, B = zero_order_hold([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], dt)
    return TextbookSystem("double integrator", A, B, f"position and velocity of a unit mass, dt = {dt}")


def dc_motor(dt: float = 0.02) -> TextbookSystem:
    """Angle, angular velocity and current of a DC motor driven by its voltage."""
    inertia, friction, torque_constant, resistance, inductance = 0.02, 0.05, 0.08, 1.5, 0.05
    A_c = [
        [0.0, 1.0, 0.0],
        [0.0, -friction / inertia, torque_constant / inertia],
        [0.0, -torque_constant / inductance, -resistance / inductance],
    ]
    A, B = zero_order_hold(A_c, [[0.0], [0.0], [1.0 / inductance]], dt)
    return TextbookSystem("DC motor", A, B, f"angle, speed, current; voltage input; dt = {dt}")


def cart_pole(dt: float = 0.02) -> TextbookSystem:
    """A pole (point mass on a massless rod) on a cart, linearised about upright; force input."""
    cart, pole, length, g = 1.0, 0.1, 0.5, 9.81
    A_c = [
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, -pole * g / cart, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, (cart + pole) * g / (cart * length), 0.0],
    ]
    A, B = zero_order_hold(A_c, [[0.0], [1.0 / cart], [0.0], [-1.0 / (cart * length)]], dt)
    return TextbookSystem("cart-pole", A, B, f"cart position, speed, pole angle, rate; dt = {dt}")


def batch_reactor(dt: float = 0.1) -> TextbookSystem:
    """Rosenbrock's unstable batch reactor, the classic two-input benchmark of robust control."""
    A_c = [
        [1.38, -0.2077, 6.715, -5.676],
        [-0.5814, -4.29, 0.0, 0.675],
        [1.067, 4.273, -6.654, 5.893],
        [0.048, 4.273, 1.343, -2.104],
    ]
    B_c = [[0.0, 0.0], [5.679, 0.0], [1.136, -3.146], [1.136, 0.0]]
    A, B = zero_order_hold(A_c, B_c, dt)
    return TextbookSystem("batch reactor", A, B, f"open-loop unstable, two inputs; dt = {dt}")


def mass_spring_chain(
    masses: tuple[float, ...] = (1.0, 0.5, 2.0),
    springs: tuple[float, ...] = (4.0, 2.0, 3.0),
    damping: float = 0.02,
    dt: float = 0.1,
    forced: tuple[int, ...] = (0, 2),
) -> TextbookSystem:
    """Masses in a row joined by springs, the first tied to a wall; lightly damped; forces on
    the masses in `forced`. State: positions, then velocities."""
    count = len(masses)
    stiffness = torch.zeros(count, count, dtype=F64)
    for i, k in enumerate(springs):
        stiffness[i, i] += k
        if i > 0:
            stiffness[i - 1, i - 1] += k
            stiffness[i - 1, i] -= k
            stiffness[i, i - 1] -= k
    inverse_mass = torch.diag(1.0 / torch.tensor(masses, dtype=F64))
    A_c = torch.zeros(2 * count, 2 * count, dtype=F64)
    A_c[:count, count:] = torch.eye(count, dtype=F64)
    A_c[count:, :count] = -inverse_mass @ stiffness
    A_c[count:, count:] = -damping * inverse_mass @ stiffness
    B_c = torch.zeros(2 * count, len(forced), dtype=F64)
    for j, i in enumerate(forced):
        B_c[count + i, j] = 1.0 / masses[i]
    A, B = zero_order_hold(A_c, B_c, dt)
    name = f"mass-spring chain ({count} masses)"
    return TextbookSystem(name, A, B, f"lightly damped, forces on masses {list(forced)}; dt = {dt}")


def random_system(n: int = 10, m: int = 3, radius: float = 1.05, seed: int = 0) -> TextbookSystem:
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(n, n, dtype=F64, generator=g)
    A = radius * A / torch.linalg.eigvals(A).abs().max()
    B = torch.randn(n, m, dtype=F64, generator=g) / math.sqrt(n)
    return TextbookSystem(f"random {n}-state", A, B, f"Gaussian, spectral radius {radius} (unstable)")


def systems() -> list[TextbookSystem]:
    """The experiment's systems, sizes 2 to 12."""
    return [
        double_integrator(),
        dc_motor(),
        cart_pole(),
        batch_reactor(),
        mass_spring_chain(),
        random_system(),
        mass_spring_chain(
            masses=(1.0, 0.5, 2.0, 1.0, 1.5, 0.8), springs=(4.0, 2.0, 3.0, 1.0, 2.5, 1.5), forced=(0, 2, 5)
        ),
        in_units(double_integrator(), 1000.0),
        in_units(double_integrator(), 0.001),
    ]


def in_units(system: TextbookSystem, scale: float) -> TextbookSystem:
    """The same system, its demonstrations recorded with numbers `scale` times larger."""
    name = f"{system.name}, data x {scale:g}"
    return TextbookSystem(name, system.A, system.B, system.description, data_scale=scale)


def expert_demonstrations(
    system: TextbookSystem,
    count: int = 32,
    horizon: int = 60,
    seed: int = 0,
    process_noise: float = PROCESS_NOISE,
    action_noise: float = ACTION_NOISE,
    K: torch.Tensor | None = None,
) -> list[Trajectory]:
    """`count` demonstrations of the expert gain (default: `system.expert_gain()`) from
    x_0 ~ N(0, I): the applied action is K x plus noise, and it is the one recorded."""
    g = torch.Generator().manual_seed(seed)
    K = system.expert_gain() if K is None else K
    trajectories = []
    for _ in range(count):
        x = torch.randn(system.n, dtype=F64, generator=g)
        states, actions = [x], []
        for _ in range(horizon):
            u = K @ x + action_noise * torch.randn(system.m, dtype=F64, generator=g)
            x = system.A @ x + system.B @ u + process_noise * torch.randn(system.n, dtype=F64, generator=g)
            states.append(x)
            actions.append(u)
        trajectories.append(Trajectory(torch.stack(states), torch.stack(actions)))
    return trajectories


def scaled(trajectories: list[Trajectory], factor: float) -> list[Trajectory]:
    """The same demonstrations in units `factor` times smaller (numbers `factor` times larger)."""
    return [Trajectory(t.states * factor, t.actions * factor) for t in trajectories]


LAYERS = ("dare", "robust")


def variants(layer: str) -> dict[str, dict[str, Any]]:
    """The specs of one layer's rows: the minimal one (the defaults), and the minimal one with
    the paper's trajectory loss, or the paper's optimizer."""
    return {
        "minimal": {"layer": layer},
        "trajectory loss": {"layer": layer, "loss": "trajectory"},
        "RMSprop": {"layer": layer, "optimizer": {"name": "rmsprop", "lr": 0.01, "momentum": 0.5}},
    }


def run_fit(
    system: TextbookSystem, trajectories: list[Trajectory], spec: dict[str, Any], expert_cost: float
) -> dict[str, Any]:
    """One fit, judged on the true system. (States and actions share `data_scale`, so a gain
    is the same in either unit.)"""
    start = time.perf_counter()
    try:
        result = fit(FitSpec(**spec), trajectories)
    except Exception as error:  # a failed fit is a result too: recorded, not hidden
        return {"error": f"{type(error).__name__}: {error}", "seconds": time.perf_counter() - start}
    K = result.K
    radius = float(spectral_radius(system.A, system.B, K))
    return {
        "cost_ratio": system.cost(K) / expert_cost,
        "stable": radius < 1,
        "spectral_radius": radius,
        "seconds": time.perf_counter() - start,
        "warnings": [w.code for w in result.warnings],
        "K": K.tolist(),
    }


def run(
    chosen: list[TextbookSystem],
    layers: list[str],
    count: int,
    horizon: int,
    iterations: int | None,
    log: Callable[[str], None],
) -> list[dict[str, Any]]:
    rows = []
    for system in chosen:
        trajectories = scaled(expert_demonstrations(system, count, horizon), system.data_scale)
        K_expert = system.expert_gain()
        expert_cost = system.cost(K_expert)
        for layer in layers:
            for variant, spec in variants(layer).items():
                spec = spec | ({"iterations": iterations} if iterations is not None else {})
                outcome = run_fit(system, trajectories, spec, expert_cost)
                where = {"system": system.name, "n": system.n, "m": system.m, "layer": layer}
                rows.append(where | {"variant": variant} | outcome)
                log(_line(rows[-1]))
    return rows


def _line(row: dict[str, Any]) -> str:
    cells = [row["system"], f"{row['n']}/{row['m']}", row["layer"], row["variant"]]
    if "error" in row:
        cells += ["failed", "", f"{row['seconds']:.1f}", row["error"][:90]]
    else:
        ratio = row["cost_ratio"]
        cells += [
            f"{ratio:.3f}" if math.isfinite(ratio) else "inf",
            "yes" if row["stable"] else "no",
            f"{row['seconds']:.1f}",
            "; ".join(row["warnings"])[:90],
        ]
    return "| " + " | ".join(cells) + " |"


def summary(rows: list[dict[str, Any]]) -> str:
    """One line per system: each layer and spec's cost ratio (or how it failed), and the
    minimal spec's fit times."""
    columns = list(dict.fromkeys((row["layer"], row["variant"]) for row in rows))
    systems_seen = list(dict.fromkeys((row["system"], f"{row['n']}/{row['m']}") for row in rows))
    cell = {(row["system"], row["layer"], row["variant"]): row for row in rows}
    names = [f"{layer}, {variant}" for layer, variant in columns]
    layers = list(dict.fromkeys(layer for layer, _ in columns))
    lines = [
        "| system | n/m | "
        + " | ".join(names)
        + " | "
        + " | ".join(f"{x} minimal (s)" for x in layers)
        + " |",
        "|---|---|" + "---:|" * (len(names) + len(layers)),
    ]
    for system, size in systems_seen:
        ratios = []
        for layer, variant in columns:
            row = cell[(system, layer, variant)]
            if "error" in row:
                ratios.append("failed")
            elif not row["stable"]:
                ratios.append("unstable")
            else:
                ratios.append(f"{row['cost_ratio']:.3f}")
        times = [f"{cell[(system, layer, 'minimal')]['seconds']:.1f}" for layer in layers]
        lines.append(f"| {system} | {size} | " + " | ".join(ratios + times) + " |")
    return "\n".join(lines)


HEADER = (
    "| system | n/m | layer | spec | cost / expert's | stable | seconds | failure or warnings |\n"
    "|---|---|---|---|---:|---|---:|---|"
)


def print_flushed(line: str) -> None:
    print(line, flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--systems", nargs="*", help="names (default: all)")
    parser.add_argument("--layers", nargs="*", default=["dare", "robust"], choices=LAYERS)
    parser.add_argument("--demonstrations", type=int, default=32)
    parser.add_argument("--horizon", type=int, default=60)
    parser.add_argument("--iterations", type=int, help="override the specs' iterations")
    parser.add_argument("--out", type=Path, default=Path("results/systems"))
    args = parser.parse_args(argv)
    chosen = [s for s in systems() if not args.systems or s.name in args.systems]
    args.out.mkdir(parents=True, exist_ok=True)
    print_flushed(HEADER)
    start = time.perf_counter()
    rows = run(
        chosen,
        args.layers,
        args.demonstrations,
        args.horizon,
        args.iterations,
        lambda line: print(line, flush=True),
    )
    elapsed = time.perf_counter() - start
    (args.out / "systems.json").write_text(json.dumps({"seconds": elapsed, "rows": rows}, indent=1))
    (args.out / "systems.md").write_text(
        summary(rows) + "\n\n" + HEADER + "\n" + "\n".join(_line(r) for r in rows) + "\n"
    )
    print("\n" + summary(rows))
    print(f"\n{len(rows)} fits, {elapsed:.0f} s; wrote systems.json and systems.md to {args.out}")


if __name__ == "__main__":
    main()
