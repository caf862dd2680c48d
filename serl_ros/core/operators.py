"""The two evolutionary operators of the operator set (paper Sec. III-C):
opposite-based proximal mutation (OPM, eq. 21-23) and the gradient optimization operator (GO).

Both act on one actor in place and never touch the RL agent's networks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters


# ----------------------------------------------------------------------------- OPM
def sensitivity(actor: torch.nn.Module, states: torch.Tensor) -> torch.Tensor:
    """Eq. 21: s_e = sqrt( Σ_k^A ( Σ_i^{N_M} ∂μ_θ(s_i)_k / ∂θ )² ), one value per parameter (flat vector).

    One backward pass per action dimension k of Σ_i μ_θ(s_i)_k.
    """
    params = [p for p in actor.parameters()]
    out = actor(states)  # (N_M, A)
    total = torch.zeros(sum(p.numel() for p in params), dtype=out.dtype)
    for k in range(out.shape[1]):
        grads = torch.autograd.grad(out[:, k].sum(), params, retain_graph=k + 1 < out.shape[1])
        g = torch.cat([x.reshape(-1) for x in grads])
        total += g * g
    return total.sqrt()


def safe_sensitivity(s_e: torch.Tensor, floor: float) -> torch.Tensor:
    """PDERL's guard before dividing by s_e: a parameter with zero sensitivity (no effect on the output, e.g.
    behind a dead ReLU) is treated as 1, and everything else is clamped below at `floor`."""
    s = s_e.clone()
    s[s == 0] = 1.0
    return s.clamp_min(floor)


def opposite_alpha(f_a: float, f_b: float, alpha_max: float) -> float:
    """Eq. 23 with the cap: α = min(|F_a / F_b|, α_max); F_b = 0 gives α_max."""
    if f_b == 0:
        return float(alpha_max)
    return float(min(abs(f_a / f_b), alpha_max))


@dataclass
class OPMResult:
    f_basic: float  # F_b
    f_opposite: float  # F_o
    alpha: float
    kept: str  # 'basic' or 'opposite'
    fitness: float  # fitness of the kept parameters


def opposite_proximal_mutation(
    actor: torch.nn.Module,
    f_a: float,
    states: torch.Tensor,
    evaluate: Callable[[str], float],
    sigma: float,
    alpha_max: float,
    floor: float,
    generator: torch.Generator,
) -> OPMResult:
    """OPM on `actor` (parameters θ, fitness F_a), in place.

    θ_b = θ + x/s_e with x ~ N(0, σ²I) (eq. 22), evaluated → F_b; α from eq. 23; θ_o = θ_b − α·x/s_e,
    evaluated → F_o; the better of θ_b and θ_o is kept (ties keep θ_b). `evaluate(tag)` runs the actor as it
    currently is ('basic' or 'opposite') and returns its fitness; the caller owns frames and trajectories.
    """
    theta = parameters_to_vector(actor.parameters()).detach().clone()
    s_e = safe_sensitivity(sensitivity(actor, states), floor)
    x = torch.randn(theta.shape, generator=generator, dtype=theta.dtype) * sigma
    step = x / s_e
    theta_b = theta + step
    with torch.no_grad():
        vector_to_parameters(theta_b, actor.parameters())
    f_b = float(evaluate("basic"))
    alpha = opposite_alpha(f_a, f_b, alpha_max)
    theta_o = theta_b - alpha * step
    with torch.no_grad():
        vector_to_parameters(theta_o, actor.parameters())
    f_o = float(evaluate("opposite"))
    if f_o > f_b:
        return OPMResult(f_b, f_o, alpha, "opposite", f_o)
    with torch.no_grad():
        vector_to_parameters(theta_b, actor.parameters())
    return OPMResult(f_b, f_o, alpha, "basic", f_b)


# ----------------------------------------------------------------------------- GO
def gradient_optimize(
    actor: torch.nn.Module,
    critic: torch.nn.Module,
    sample_states: Callable[[int], torch.Tensor],
    steps: int,
    lr: float,
    batch: int,
) -> float:
    """The gradient optimization operator: `steps` Adam steps on actor θ maximizing Q1(s, μ_θ(s)) under the
    RL agent's current critic (the sampled policy gradient of DDPG/TD3). The critic is not changed: its
    parameters are excluded from autograd for the duration. A fresh Adam per application. Returns the last
    mean Q1 (nan when steps = 0)."""
    if steps == 0:
        return float("nan")
    opt = torch.optim.Adam(actor.parameters(), lr=lr)
    flags = [p.requires_grad for p in critic.parameters()]
    for p in critic.parameters():
        p.requires_grad_(False)
    try:
        q = torch.tensor(float("nan"))
        for _ in range(steps):
            s = sample_states(batch)
            q = critic.q1(s, actor(s)).mean()
            opt.zero_grad(set_to_none=True)
            (-q).backward()
            opt.step()
    finally:
        for p, f in zip(critic.parameters(), flags):
            p.requires_grad_(f)
    return float(q.detach())
