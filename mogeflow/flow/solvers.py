"""Fixed-step ODE solvers for dx/dt = v(x, t) on t in [0, 1].

A solver only integrates: it knows nothing about models, text or guidance. The velocity is any
callable `velocity(x, t) -> dx/dt` with x (B, ...) and t (B,); wrap a model with its conditions
(and guidance) before handing it over. The time grid is uniform: t_n = n / steps.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from mogeflow.checks import check_choice, check_count

Velocity = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def euler_step(velocity: Velocity, x: torch.Tensor, t: torch.Tensor, dt: float) -> torch.Tensor:
    """x + dt v(x, t): first order, one evaluation (the paper's sampler)."""
    return x + dt * velocity(x, t)


def midpoint_step(velocity: Velocity, x: torch.Tensor, t: torch.Tensor, dt: float
                  ) -> torch.Tensor:
    """Explicit midpoint: second order, two evaluations."""
    x_mid = x + 0.5 * dt * velocity(x, t)
    return x + dt * velocity(x_mid, t + 0.5 * dt)


def heun_step(velocity: Velocity, x: torch.Tensor, t: torch.Tensor, dt: float) -> torch.Tensor:
    """Heun (explicit trapezoid): second order, two evaluations."""
    v0 = velocity(x, t)
    v1 = velocity(x + dt * v0, t + dt)
    return x + 0.5 * dt * (v0 + v1)


SOLVERS: dict[str, Callable] = {"euler": euler_step, "midpoint": midpoint_step,
                                "heun": heun_step}


def check_solver(name: str, steps: int) -> None:
    """ValueError for an unknown solver name or steps < 1."""
    check_choice(name, "solver", sorted(SOLVERS))
    check_count(steps, "steps")


def integrate(velocity: Velocity, x_0: torch.Tensor, *, steps: int, solver: str = "euler"
              ) -> torch.Tensor:
    """Integrate from t=0 (x_0) to t=1 with `steps` uniform steps; returns x at t=1."""
    check_solver(solver, steps)
    step = SOLVERS[solver]
    dt = 1.0 / steps
    x = x_0
    for n in range(steps):
        t = torch.full((x.shape[0],), n * dt, dtype=x.dtype, device=x.device)
        x = step(velocity, x, t, dt)
    return x
