"""The two evolutionary operators of the operator set (paper Sec. III-C):
opposite-based proximal mutation (OPM, eq. 21-23) and the gradient optimization operator (GO).

Both act on one actor in place and never touch the RL agent's networks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from .adam import Adam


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
class OPMTrial:
    """One OPM application, split so that many individuals' evaluations can run at once (on workers):
    propose θ_b for all, evaluate, then θ_o for all, evaluate, then settle."""

    theta: torch.Tensor  # θ, flat
    step: torch.Tensor  # x / s_e
    f_a: float

    def basic(self) -> torch.Tensor:
        """Eq. 22: θ_b = θ + x/s_e."""
        return self.theta + self.step

    def opposite(self, alpha: float) -> torch.Tensor:
        """Eq. 23: θ_o = θ_b − α·x/s_e."""
        return self.basic() - alpha * self.step


@dataclass
class OPMResult:
    f_basic: float  # F_b
    f_opposite: float  # F_o
    alpha: float
    kept: str  # 'basic' or 'opposite'
    fitness: float  # fitness of the kept parameters
    params: torch.Tensor  # the kept parameters, flat


def opm_propose(actor: torch.nn.Module, f_a: float, states: torch.Tensor, sigma: float, floor: float,
                generator: torch.Generator) -> OPMTrial:
    """Sensitivity at θ (eq. 21) and the perturbation x ~ N(0, σ²I) drawn from `generator`."""
    theta = parameters_to_vector(actor.parameters()).detach().clone()
    s_e = safe_sensitivity(sensitivity(actor, states), floor)
    x = torch.randn(theta.shape, generator=generator, dtype=theta.dtype) * sigma
    return OPMTrial(theta, x / s_e, float(f_a))


def opm_settle(trial: OPMTrial, f_b: float, f_o: float, alpha: float) -> OPMResult:
    """Keep the better of θ_b and θ_o (ties keep θ_b)."""
    if f_o > f_b:
        return OPMResult(f_b, f_o, alpha, "opposite", f_o, trial.opposite(alpha))
    return OPMResult(f_b, f_o, alpha, "basic", f_b, trial.basic())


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
    """OPM on one `actor` (parameters θ, fitness F_a), in place, evaluating through `evaluate(tag)`, which runs
    the actor as it currently is ('basic' or 'opposite') and returns its fitness."""
    trial = opm_propose(actor, f_a, states, sigma, floor, generator)
    with torch.no_grad():
        vector_to_parameters(trial.basic(), actor.parameters())
    f_b = float(evaluate("basic"))
    alpha = opposite_alpha(f_a, f_b, alpha_max)
    with torch.no_grad():
        vector_to_parameters(trial.opposite(alpha), actor.parameters())
    f_o = float(evaluate("opposite"))
    res = opm_settle(trial, f_b, f_o, alpha)
    with torch.no_grad():
        vector_to_parameters(res.params, actor.parameters())
    return res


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
    opt = Adam(actor.parameters(), lr=lr)  # torch.optim.Adam's default update (core/adam.py)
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
