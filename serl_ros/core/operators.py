"""The two evolutionary operators of the operator set (paper Sec. III-C):
opposite-based proximal mutation (OPM, eq. 21-23) and the gradient optimization operator (GO).

OPM is one implementation in three steps, so that the evaluations of many individuals can run at once (on
rollout workers): `opm_propose` (s_e at θ, x, θ_b), then, once F_b is known, `OPMTrial.opposite` with
`opposite_alpha` (θ_o), then, once F_o is known, `opm_settle` (the better of the two). `EvolutionCore`
(core/evolution.py) runs them for the individuals the plan names. GO acts on the actors it is given, in
place, all at once. Neither
touches the RL agent's networks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from torch.nn.utils import parameters_to_vector

from .adam import Adam
from .td3 import q1_and_input_gradient, relu_backward, stack_biases, stack_weights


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
    """Eq. 23, α = abs(F_a / F_b), read so that it means the same for returns of either sign, then capped at
    α_max (docs/algorithm.md). F_a: fitness before the basic mutation, F_b: after it.

    The paper's ratio is written for positive returns: α > 1 exactly when θ_b did worse than θ, so that
    θ_o = θ + (1 − α)·x/s_e steps back past θ, and α < 1 when θ_b did better (θ_o stays on θ_b's side,
    nearer θ). The same reading for every sign:
      F_a, F_b > 0:  F_a / F_b;        F_a, F_b < 0:  F_b / F_a  (= |F_b| / |F_a|: −50 after −1 is worse, 50);
      F_a = F_b:     1;
      otherwise (the signs differ, or one is 0): α_max when F_b < F_a (θ_b did worse), 0 when F_b > F_a.
    """
    if f_a == f_b:
        ratio = 1.0
    elif f_a > 0 and f_b > 0:
        ratio = f_a / f_b
    elif f_a < 0 and f_b < 0:
        ratio = f_b / f_a
    else:
        ratio = float(alpha_max) if f_b < f_a else 0.0
    return float(min(ratio, alpha_max))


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


def weight_mask(actor: torch.nn.Module) -> torch.Tensor:
    """True at the entries of the flat parameter vector that belong to weight matrices (not biases)."""
    return torch.cat([torch.full((p.numel(),), p.ndim == 2) for p in actor.parameters()])


def opm_propose(actor: torch.nn.Module, f_a: float, states: torch.Tensor, sigma: float, floor: float,
                generator: torch.Generator, weights_only: bool = False) -> OPMTrial:
    """Sensitivity at θ (eq. 21) and the perturbation x ~ N(0, σ²I) drawn from `generator`: θ_b = θ + x/s_e is
    also PDERL's proximal mutation, which perturbs the weight matrices only (`weights_only`)."""
    theta = parameters_to_vector(actor.parameters()).detach().clone()
    s_e = safe_sensitivity(sensitivity(actor, states), floor)
    x = torch.randn(theta.shape, generator=generator, dtype=theta.dtype) * sigma
    if weights_only:
        x = x * weight_mask(actor)
    return OPMTrial(theta, x / s_e, float(f_a))


def opm_settle(trial: OPMTrial, f_b: float, f_o: float, alpha: float) -> OPMResult:
    """Keep the better of θ_b and θ_o (ties keep θ_b)."""
    if f_o > f_b:
        return OPMResult(f_b, f_o, alpha, "opposite", f_o, trial.opposite(alpha))
    return OPMResult(f_b, f_o, alpha, "basic", f_b, trial.basic())


# ----------------------------------------------------------------------------- GO
def member_bmm(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None = None) -> torch.Tensor:
    """``torch.bmm(x, w)`` (``torch.baddbmm(b, x, w)`` with a bias) over K stacked members, with the members
    beyond a multiple of torch's thread count as plain products. MKL's batched product gives each thread whole
    members, so K = 3 on 2 threads ran as long as K = 4 (the third member on one core, the other idle: 737
    against 753 us for 256×256×256 members) and K = 5 as long as 6; the remainder as plain products, each
    split over the threads, takes 3 × 201 us (docs/results.md)."""
    k, t = x.shape[0], torch.get_num_threads()
    r = k % t if k > t else 0
    if r == 0:
        return torch.bmm(x, w) if b is None else torch.baddbmm(b, x, w)
    out = torch.empty(k, x.shape[1], w.shape[2], dtype=x.dtype, device=x.device)
    m = k - r
    if b is None:
        torch.bmm(x[:m], w[:m], out=out[:m])
        for e in range(m, k):
            torch.mm(x[e], w[e], out=out[e])
    else:
        torch.baddbmm(b[:m], x[:m], w[:m], out=out[:m])
        for e in range(m, k):
            torch.addmm(b[e], x[e], w[e], out=out[e])
    return out


def gradient_optimize(
    actors: Sequence[torch.nn.Module],
    critic: torch.nn.Module,
    sample_states: Callable[[int], torch.Tensor],
    steps: int,
    lr: float,
    batch: int,
) -> list[float]:
    """The gradient optimization operator on K actors at once: for each, `steps` Adam steps on its θ maximizing
    Q1(s, μ_θ(s)) under the RL agent's current critic (the sampled policy gradient of DDPG/TD3), in place. The
    actors (core/td3.py's Actor: Linear, ReLU, ..., Linear, max_action·tanh) are stacked into one ensemble, layer
    i a (K, d_in, d_out) weight evaluated with one batched product (`member_bmm`), and Q1 takes the K batches as
    one; the loss is the sum over actors of −mean Q1, so each actor's gradient is its own. Each step draws K·batch states with
    one call of `sample_states` (actor k takes rows k·batch ... (k+1)·batch−1; with K = 1 the draws of a
    one-actor operator). A fresh Adam (fused) per application; the critic is not changed (only the actors'
    gradients are computed). The gradients are written out, as in TD3.update (no autograd graph; the output
    layer's weight kept as nn.Linear holds it, the layout MKL's batched products with few columns are fast
    at); test_operators.py checks them against autograd's. Returns each actor's last mean Q1 (nan when steps = 0)."""
    actors = list(actors)
    if steps == 0 or not actors:
        return [float("nan")] * len(actors)
    linears = [[m for m in a.net if isinstance(m, torch.nn.Linear)] for a in actors]
    n = len(linears[0])
    with torch.no_grad():
        # hidden layers (K, d_in, d_out); the output layer as nn.Linear holds it, (K, d_out, d_in), used
        # transposed: with a few outputs MKL's batched products are several times faster that way round
        weights = [stack_weights(*(lin[i].weight for lin in linears)) for i in range(n - 1)]
        weights.append(torch.stack([lin[-1].weight for lin in linears]))
        biases = [stack_biases(*(lin[i].bias for lin in linears)) for i in range(n)]
    params = [p for pair in zip(weights, biases) for p in pair]
    opt = Adam(params, lr=lr, fused=True)
    k, max_action = len(actors), float(actors[0].max_action)
    q = torch.full((k,), float("nan"))
    qw, qb = [w.detach() for w in critic.weights], [x.detach() for x in critic.biases]
    with torch.no_grad():
        for _ in range(steps):
            s = sample_states(k * batch)
            # the actors, K at once (Actor.forward), keeping each layer's input
            x, acts = s.view(k, batch, -1), []
            for i in range(n):
                acts.append(x)
                x = member_bmm(x, weights[i] if i < n - 1 else weights[i].transpose(1, 2), biases[i])
                if i < n - 1:
                    x = x.relu_()
            th = torch.tanh(x)
            # Q1 on the K batches as one; loss = sum over actors of -mean Q1, so dL/dQ1 = -1/batch per row
            y, g = q1_and_input_gradient(qw, qb, torch.cat((s, (th * max_action).reshape(k * batch, -1)), dim=1), -1.0 / batch,
                                         skip=s.shape[1])
            q = y.view(k, batch).mean(dim=1)
            g = g.view(k, batch, -1).mul_(1.0 - th * th).mul_(max_action)  # through tanh
            for i in range(n - 1, -1, -1):  # the actors' gradients, as autograd computes them
                if i == n - 1:
                    weights[i].grad = member_bmm(g.transpose(1, 2), acts[i])  # (K, d_out, d_in)
                    dx = member_bmm(g, weights[i])
                else:
                    weights[i].grad = member_bmm(acts[i].transpose(1, 2), g)
                    dx = member_bmm(g, weights[i].transpose(1, 2)) if i > 0 else None
                biases[i].grad = g.sum(1, keepdim=True)
                if i > 0:
                    g = relu_backward(dx, acts[i])
            opt.step()
        for j, lin in enumerate(linears):
            for i in range(n):
                lin[i].weight.copy_(weights[i][j] if i == n - 1 else weights[i][j].t())
                lin[i].bias.copy_(biases[i][j, 0])
    return [float(v) for v in q]


# ----------------------------------------------------------------------------- PDERL's distillation crossover
def distillation_crossover(child: torch.nn.Module, parent_a: torch.nn.Module, parent_b: torch.nn.Module,
                           critic: torch.nn.Module, states: torch.Tensor, epochs: int, batch: int, lr: float,
                           generator: torch.Generator) -> float:
    """PDERL's distillation crossover (Bodnar et al. 2020, Algorithm 1): the child, in place, learns by behaviour
    cloning from the two parents on `states` (their buffers' states), each state's target being the action
    of the parent the critic values higher ("Q-filtered"; ties go to `parent_b`):

        loss = Σ_batch ‖μ_child(s) − μ_best(s)‖² + mean(μ_child(s)²)       (PDERL's code: sum + a small L2)

    `epochs` × ⌊n / batch⌋ Adam steps (a fresh optimizer, lr `lr`), each on `batch` states drawn uniformly with
    replacement from `generator`. The critic (Q1 of TD3) and the parents are not changed. Returns the last
    mean squared error to the targets (nan when no step ran)."""
    n = states.shape[0]
    batch = min(batch, n)
    iters = n // batch if batch else 0
    opt = Adam(child.parameters(), lr=lr)
    mse = float("nan")
    for _ in range(epochs * iters):
        s = states[torch.randint(0, n, (batch,), generator=generator)]
        with torch.no_grad():
            a, b = parent_a(s), parent_b(s)
            target = torch.where((critic.q1(s, a) > critic.q1(s, b)), a, b)
        out = child(s)
        sq = (out - target).pow(2)
        loss = sq.sum() + out.pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        mse = float(sq.detach().mean())
    return mse
