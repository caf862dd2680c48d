"""TD3 (Fujimoto, van Hoof & Meger, 2018): the RL agent of SERL-OS-EF.

Defaults are Fujimoto's: actor and twin critics 256-256 ReLU, Adam 3e-4, batch 256, gamma 0.99,
tau 0.005, target policy smoothing noise 0.2 clipped at 0.5 (both times max_action), policy delay 2.
Exploration noise (0.1 * max_action) is added by the callers that collect experience, not here.

One update (``TD3.update``), with d = terminated (time-limit truncation is stored as d = 0 by callers):

    a' = clip(mu'(s') + clip(eps, -c, c), -max_action, max_action),   eps ~ N(0, (sigma*max_action)^2)
    y  = r + gamma * (1 - d) * min(Q1'(s', a'), Q2'(s', a'))
    critic loss = MSE(Q1(s, a), y) + MSE(Q2(s, a), y)
    every ``policy_delay``-th update:  actor loss = -mean Q1(s, mu(s));
        theta' <- tau * theta + (1 - tau) * theta'  for actor and critics.

Speed (see docs/results.md, "The learner near the machine's limit"): the twin critics as one stacked
ensemble (one batched product per layer for Q1 and Q2, and for their targets); the gradients of both
losses written out (no autograd graph: per layer one product for the weights and one for the input, the
ReLU's backward as ``threshold_backward``, exactly what autograd runs, without its bookkeeping; the actor
loss's pass through Q1 computes input gradients only); fused Adam (torch's kernel through core/adam.py;
measured on an earlier CPU: 83 us vs 253 us per critic step for foreach); soft updates with one
``torch._foreach_lerp_`` call; no ``.item()`` in the update. test_td3.py checks the gradients against
autograd's on the same losses.

All randomness is explicit: network initialisation from a seed (global RNG untouched) and target
smoothing noise from the agent's own ``torch.Generator``. This module never imports rclpy.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn as nn

from . import kernel as _kernel
from .adam import Adam

__all__ = ["TD3Config", "Actor", "Critic", "make_actor", "make_critic", "TD3", "mlp", "derive_seed", "load_flat"]


@dataclass
class TD3Config:
    """Every TD3 hyperparameter, with Fujimoto's defaults (paper Table II uses the same)."""

    hidden: tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    policy_noise: float = 0.2  # times max_action
    noise_clip: float = 0.5  # times max_action
    policy_delay: int = 2
    batch_size: int = 256


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int]) -> nn.Sequential:
    """Linear, ReLU, ..., Linear (no output activation)."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


def derive_seed(seed: int, stream: int) -> int:
    """An independent 63-bit seed for sub-stream ``stream`` of ``seed`` (numpy SeedSequence)."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, stream]).generate_state(1, np.uint64)[0]) >> 1


class Actor(nn.Module):
    """mu(s) = max_action * tanh(net(s)); obs (B, obs_dim) -> act (B, act_dim).

    ``net`` is the plain nn.Sequential(Linear, ReLU, Linear, ReLU, Linear) before tanh, so its weights can
    be exported (e.g. to numpy) for fast batch-1 rollouts.
    """

    def __init__(self, obs_dim: int, act_dim: int, max_action: float, hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.obs_dim, self.act_dim, self.max_action = int(obs_dim), int(act_dim), float(max_action)
        self.net = mlp(self.obs_dim, self.act_dim, tuple(hidden))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.max_action * torch.tanh(self.net(obs))


class Critic(nn.Module):
    """Twin critics Q1, Q2: (obs (B, obs_dim), act (B, act_dim)) -> (q1 (B, 1), q2 (B, 1)).

    The two networks are one stacked ensemble: layer i holds ``weights[i]`` (2, d_in, d_out) and ``biases[i]``
    (2, 1, d_out), index 0 for Q1 and 1 for Q2, and both are evaluated with one ``torch.baddbmm`` per layer
    (on 2 threads each product runs on a core of its own; benchmarks/bench_td3_options.py measured +4 to
    +19 % on the update of two separate networks at 2 threads, -6 to +7 % at one). ``q1`` evaluates Q1's
    slice only.
    Initialised as two PyTorch-default MLPs (Linear, ReLU, ..., Linear) would be, Q1's drawn first, so a seed
    gives the weights the two-network critic of earlier versions had; ``layers(q)`` gives network q's
    (weight (d_out, d_in), bias) pairs as nn.Linear would hold them.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        nets = [mlp(self.obs_dim + self.act_dim, 1, tuple(hidden)) for _ in range(2)]
        twin = {f"q{q + 1}_net.{k}": v.detach() for q, net in enumerate(nets) for k, v in net.state_dict().items()}
        n = len(hidden) + 1
        stacked = _twin_to_ensemble(twin, n)
        self.weights = nn.ParameterList([nn.Parameter(stacked[f"weights.{i}"]) for i in range(n)])
        self.biases = nn.ParameterList([nn.Parameter(stacked[f"biases.{i}"]) for i in range(n)])

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        sa = torch.cat((obs, act), dim=1)
        q = stacked_mlp(sa.expand(2, *sa.shape), self.weights, self.biases)
        return q[0], q[1]

    def q1(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Q1 only (the actor loss and GO use it)."""
        x = torch.cat((obs, act), dim=1)
        last = len(self.weights) - 1
        for i in range(last):
            x = torch.addmm(self.biases[i][0], x, self.weights[i][0]).relu_()
        return torch.addmm(self.biases[last][0], x, self.weights[last][0])

    def layers(self, q: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Network q's (0: Q1, 1: Q2) layers as (weight (d_out, d_in), bias (d_out,)) views of the ensemble."""
        return [(w[q].t(), b[q, 0]) for w, b in zip(self.weights, self.biases)]


def stacked_mlp(x: torch.Tensor, weights: Sequence[torch.Tensor], biases: Sequence[torch.Tensor]) -> torch.Tensor:
    """E stacked MLPs (Linear, ReLU, ..., Linear) at once: x (E, B, d_in), layer i's ``weights[i]`` (E, d_in,
    d_out) and ``biases[i]`` (E, 1, d_out); one ``torch.baddbmm`` per layer (``stacked_linear``): the critic's
    twins (GO stacks its actors in core/operators.py, with the output layer in nn.Linear's layout)."""
    last = len(weights) - 1
    for i in range(last):
        x = stacked_linear(x, weights[i], biases[i]).relu_()
    return stacked_linear(x, weights[last], biases[last])


def stacked_linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """x (E, B, d_in) @ w (E, d_in, d_out) + b (E, 1, d_out), one ``baddbmm``. A single output (the critics'
    last layer) goes in as the transposed view of w's memory read as (E, 1, d_in): MKL's batched product with
    one output column is several times slower in the (E, d_in, 1) layout (92 against 22 us at 256 rows, 2
    threads: docs/results.md)."""
    if w.shape[-1] == 1:
        w = w.view(w.shape[0], 1, w.shape[1]).transpose(1, 2)
    return torch.baddbmm(b, x, w)


def _twin_input(obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """(obs, act) concatenated, as the (2, B, d) input of the stacked twin critics (a view, not a copy)."""
    sa = torch.cat((obs, act), dim=1)
    return sa.expand(2, *sa.shape)


def _stacked_forward(weights, biases, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """``stacked_mlp`` keeping each layer's input (for the update's written-out backward)."""
    acts, last = [x], len(weights) - 1
    for i in range(last):
        x = stacked_linear(x, weights[i], biases[i]).relu_()
        acts.append(x)
    return stacked_linear(x, weights[last], biases[last]), acts


def _mlp_forward(layers: Sequence[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor,
                 keep: bool) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """An actor's net (Linear, ReLU, ..., Linear) as addmm products, its layers given as nn.Linear's (weight
    (d_out, d_in), bias) pairs, optionally keeping each layer's input."""
    acts, last = [x], len(layers) - 1
    for i, (w, b) in enumerate(layers):
        x = torch.addmm(b, x, w.t())
        if i < last:
            x = x.relu_()
            if keep:
                acts.append(x)
    return x, acts


def relu_backward(g: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """g where the ReLU's output is > 0, else 0: what autograd runs for relu."""
    return torch.ops.aten.threshold_backward(g, out, 0.0)


def q1_and_input_gradient(weights: Sequence[torch.Tensor], biases: Sequence[torch.Tensor], sa: torch.Tensor,
                          dq: float, skip: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Q1(sa) (rows, 1) and the gradient of Σ dq·Q1 with respect to sa's columns from `skip` on (rows,
    obs_dim + act_dim - skip), the critic (a ``Critic``'s stacked ``weights`` and ``biases``) left alone: the
    actor loss's pass (TD3's policy step, dq = -1/B) and GO's (dq = -1/batch), which want the action columns
    only (skip = obs_dim)."""
    W, b = weights, biases
    x, acts, last = sa, [], len(W) - 1
    for i in range(last + 1):
        x = torch.addmm(b[i][0], x, W[i][0])
        if i < last:
            acts.append(x.relu_())
    # dL/dQ1 = dq on every row: through the single-output layer that is dq·w on every row (what g.mm(w) of a
    # constant column gives, without the product)
    if last == 0:  # no hidden layer
        return x, (W[0][0][skip:].t() * dq).repeat(x.shape[0], 1)
    g = relu_backward((W[last][0].t() * dq).expand(x.shape[0], -1), acts[last - 1])
    for i in range(last - 1, -1, -1):
        g = g.mm((W[i][0] if i else W[0][0][skip:]).t())
        if i > 0:
            g = relu_backward(g, acts[i - 1])
    return x, g


def critic_gradients(obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor, next_obs: torch.Tensor,
                     done: torch.Tensor, noise: torch.Tensor, actor_target: Sequence[tuple[torch.Tensor, torch.Tensor]],
                     target_weights: Sequence[torch.Tensor], target_biases: Sequence[torch.Tensor],
                     weights: Sequence[torch.Tensor], biases: Sequence[torch.Tensor], gamma: float,
                     max_action: float) -> tuple[torch.Tensor, list[torch.Tensor], list[torch.Tensor]]:
    """TD3's critic step without its optimizer: the loss MSE(Q1, y) + MSE(Q2, y) and its gradients with respect
    to the stacked critic's weights and biases (lists in layer order), y from the target actor (nn.Linear
    (weight, bias) pairs, `noise` already clipped) and the target critic. A pure function of its tensors (the
    same code runs eagerly and, in benchmarks/bench_td3_options.py, through torch.compile)."""
    n = obs.shape[0]
    u, _ = _mlp_forward(actor_target, next_obs, keep=False)
    next_act = torch.tanh(u).mul_(max_action).add_(noise).clamp_(-max_action, max_action)
    tq = stacked_mlp(_twin_input(next_obs, next_act), target_weights, target_biases)
    not_done_gamma = (1.0 - done).mul_(gamma)
    y = torch.addcmul(rew, not_done_gamma, torch.minimum(tq[0], tq[1]).squeeze(1)).unsqueeze(1)
    # L = MSE(Q1, y) + MSE(Q2, y); dL/dQk = 2 (Qk - y) / B, back through the stacked layers
    W, b = weights, biases
    q, acts = _stacked_forward(W, b, _twin_input(obs, act))
    d = q - y
    loss = d.pow(2).sum() / n
    g = d.mul_(2.0 / n)
    gw: list[torch.Tensor] = [g] * len(W)
    gb: list[torch.Tensor] = [g] * len(W)
    for i in range(len(W) - 1, -1, -1):
        if W[i].shape[-1] == 1:  # a single output: w's memory as (2, 1, d_in), as stacked_linear reads it
            gw[i] = torch.bmm(g.transpose(1, 2), acts[i]).view(W[i].shape)
            dx = g * W[i].transpose(1, 2)  # (2, B, 1) x (2, 1, d_in): an outer product per twin
        else:
            gw[i] = torch.bmm(acts[i].transpose(1, 2), g)
            dx = torch.bmm(g, W[i].transpose(1, 2)) if i > 0 else g
        gb[i] = g.sum(1, keepdim=True)
        if i > 0:
            g = relu_backward(dx, acts[i])
    return loss, gw, gb


def actor_gradients(obs: torch.Tensor, actor: Sequence[tuple[torch.Tensor, torch.Tensor]],
                    weights: Sequence[torch.Tensor], biases: Sequence[torch.Tensor],
                    max_action: float) -> tuple[torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]]]:
    """TD3's policy step without its optimizer: the loss -mean Q1(s, μ(s)), μ = max_action tanh(net), and its
    gradients with respect to the actor's (weight, bias) pairs; Q1 from the stacked critic, whose input
    gradient only is computed. Pure, like ``critic_gradients``."""
    n = obs.shape[0]
    u, a_acts = _mlp_forward(actor, obs, keep=True)
    th = torch.tanh(u)
    q, g = q1_and_input_gradient(weights, biases, torch.cat((obs, th * max_action), dim=1), -1.0 / n, skip=obs.shape[1])
    loss = -q.mean()
    g = g.mul_(1.0 - th * th).mul_(max_action)  # through max_action tanh
    grads: list[tuple[torch.Tensor, torch.Tensor]] = [(g, g)] * len(actor)
    for i in range(len(actor) - 1, -1, -1):
        w = actor[i][0]
        # the first layer's (d_out, obs_dim) weight gradient as (obs^T g)^T: MKL is 2.5x faster that way round
        gw = a_acts[0].t().mm(g).t().contiguous() if i == 0 else g.t().mm(a_acts[i])
        grads[i] = (gw, g.sum(0))
        if i > 0:
            g = relu_backward(g.mm(w), a_acts[i])
    return loss, grads


def stack_weights(*ws: torch.Tensor) -> torch.Tensor:
    """E nn.Linear-shaped (d_out, d_in) tensors (weights, or their Adam moments) as a stacked (E, d_in, d_out)."""
    return torch.stack([w.t() for w in ws]).contiguous()


def stack_biases(*bs: torch.Tensor) -> torch.Tensor:
    """E (d_out,) tensors (biases, or their Adam moments) as a stacked (E, 1, d_out)."""
    return torch.stack(bs).unsqueeze(1).contiguous()


def _twin_to_ensemble(d: dict, n_layers: int) -> dict:
    """A critic state_dict of the two-network layout (``q1_net.<k>.weight`` ..., before 2026-12-17) in the
    ensemble's (``weights.<i>``, ``biases.<i>``)."""
    out = {}
    for i in range(n_layers):
        k = 2 * i  # nn.Sequential index of the i-th Linear (Linear, ReLU, Linear, ...)
        out[f"weights.{i}"] = stack_weights(d[f"q1_net.{k}.weight"], d[f"q2_net.{k}.weight"])
        out[f"biases.{i}"] = stack_biases(d[f"q1_net.{k}.bias"], d[f"q2_net.{k}.bias"])
    return out


def _twin_opt_to_ensemble(d: dict, n_layers: int) -> dict:
    """The critic's Adam state of the two-network layout (12 parameters for 256-256: Q1's weight, bias, ...
    then Q2's) in the ensemble's parameter order (weights.0 .. weights.n-1, biases.0 .. biases.n-1)."""
    (group,) = d["param_groups"]
    old = d["state"]
    n_old = 4 * n_layers
    if len(group["params"]) != n_old or set(int(k) for k in old) - set(range(n_old)):
        raise ValueError(f"critic optimizer state: {len(group['params'])} parameters, expected {n_old} of the two-network critic")
    new_state = {}
    for new_i, (stack, i) in enumerate([(stack_weights, i) for i in range(n_layers)] + [(stack_biases, i) for i in range(n_layers)]):
        a = 2 * i + (stack is stack_biases)  # Q1's parameter; Q2's is 2 * n_layers further on
        sa, sb = old.get(a), old.get(a + 2 * n_layers)
        if sa is None or sb is None:
            if sa is not sb:
                raise ValueError(f"critic optimizer state: parameter {a} or {a + 2 * n_layers} has moments, the other none")
            continue
        new_state[new_i] = {"step": sa["step"], **{m: stack(sa[m], sb[m]) for m in ("exp_avg", "exp_avg_sq")}}
    return {"state": new_state, "param_groups": [{**group, "params": list(range(2 * n_layers))}]}


def _seeded(seed: int, build):
    # PyTorch's default nn.Linear init, drawn from `seed`; fork_rng restores the global CPU RNG afterwards.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


def make_actor(obs_dim: int, act_dim: int, max_action: float, hidden: Sequence[int] = (256, 256),
               seed: int = 0) -> Actor:
    """An Actor with PyTorch's default initialisation, deterministic in ``seed``; global RNG untouched."""
    return _seeded(seed, lambda: Actor(obs_dim, act_dim, max_action, hidden))


def make_critic(obs_dim: int, act_dim: int, hidden: Sequence[int] = (256, 256), seed: int = 0) -> Critic:
    """A Critic with PyTorch's default initialisation, deterministic in ``seed``; global RNG untouched."""
    return _seeded(seed, lambda: Critic(obs_dim, act_dim, hidden))


def load_flat(module: nn.Module, flat) -> None:
    """Copy a flat parameter vector (torch `parameters()` order; numpy or torch) into `module`'s own parameter
    storage. (torch's `vector_to_parameters` makes the parameters views of the vector instead: two modules
    loaded from one vector would then share, and train, the same memory.)"""
    vec = torch.as_tensor(np.asarray(flat) if not isinstance(flat, torch.Tensor) else flat, dtype=torch.float32)
    with torch.no_grad():
        at = 0
        for p in module.parameters():
            n = p.numel()
            p.copy_(vec[at:at + n].view_as(p))
            at += n
    if at != vec.numel():
        raise ValueError(f"flat parameters: {vec.numel()} values for a module of {at}")


def _frozen_copy(m: nn.Module) -> nn.Module:
    t = copy.deepcopy(m)
    t.requires_grad_(False)
    return t


def _adam(params, lr: float) -> Adam:
    # Fused Adam (torch's kernel) works on CPU in torch >= 2.4 and is ~3x faster per step here than foreach.
    # core/adam.py, not torch.optim: the same update without torch.optim's 1.1 s import of TorchDynamo.
    return Adam(params, lr=lr, fused=True)


class TD3:
    """The TD3 learner. Attributes: actor, actor_target, critic, critic_target, actor_opt, critic_opt,
    total_updates (int), generator (torch.Generator for the target smoothing noise), cfg, max_action.

    Seeding: the actor is ``make_actor(..., seed=seed)`` (the same network a population member built
    with that seed would get); the critic and the generator use seeds derived from ``seed``.
    """

    def __init__(self, obs_dim: int, act_dim: int, max_action: float, cfg: TD3Config | None = None, seed: int = 0,
                 device: str | torch.device = "cpu"):
        self.cfg = cfg = cfg if cfg is not None else TD3Config()
        if cfg.policy_delay < 1:
            raise ValueError(f"policy_delay must be >= 1, got {cfg.policy_delay}")
        self.obs_dim, self.act_dim, self.max_action = int(obs_dim), int(act_dim), float(max_action)
        self.seed = int(seed)
        self.device = torch.device(device)
        # built (and seeded) on the CPU, then moved: the same initial weights on every device
        self.actor = make_actor(obs_dim, act_dim, max_action, cfg.hidden, seed=self.seed).to(self.device)
        self.critic = make_critic(obs_dim, act_dim, cfg.hidden, seed=derive_seed(self.seed, 1)).to(self.device)
        self.actor_target = _frozen_copy(self.actor)
        self.critic_target = _frozen_copy(self.critic)
        self.actor_opt = _adam(self.actor.parameters(), cfg.actor_lr)
        self.critic_opt = _adam(self.critic.parameters(), cfg.critic_lr)
        self.generator = torch.Generator(device=self.device).manual_seed(derive_seed(self.seed, 2))
        self.total_updates = 0

        self._actor_params = list(self.actor.parameters())
        self._critic_params = list(self.critic.parameters())
        # Source/target lists in matching order for the single foreach lerp of the soft update.
        self._src = self._actor_params + self._critic_params
        self._tgt = list(self.actor_target.parameters()) + list(self.critic_target.parameters())
        # the networks' tensors as the gradient functions take them (detached views of the parameters: the
        # optimizers and loads change them in place)
        self._A_modules = [m for m in self.actor.net if isinstance(m, nn.Linear)]
        self._A = [(m.weight.detach(), m.bias.detach()) for m in self._A_modules]
        self._At = [(m.weight.detach(), m.bias.detach()) for m in self.actor_target.net if isinstance(m, nn.Linear)]
        self._W, self._b = [w.detach() for w in self.critic.weights], [x.detach() for x in self.critic.biases]
        self._TW = [w.detach() for w in self.critic_target.weights]
        self._Tb = [x.detach() for x in self.critic_target.biases]
        self._critic_gradients, self._actor_gradients = critic_gradients, actor_gradients  # (benchmarks swap them)
        self._noise_std = cfg.policy_noise * self.max_action
        self._noise_clip = cfg.noise_clip * self.max_action
        self._nan = torch.tensor(float("nan"), device=self.device)
        # the compiled update (core/kernel.py, SERL_ROS_TD3_KERNEL): the same operations as below, in C++
        module = _kernel.kernel_for(self.device)
        self._kernel = module.td3_update if module is not None else None  # (a function: an agent can be deep-copied)
        self._workspace = module.Workspace() if module is not None else None
        self._A_flat = [t for wb in self._A for t in wb]
        self._At_flat = [t for wb in self._At for t in wb]

    # ------------------------------------------------------------------ update
    def update(self, obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor, next_obs: torch.Tensor,
               done: torch.Tensor) -> dict[str, torch.Tensor]:
        """One TD3 step on a batch: obs/next_obs (B, obs_dim), act (B, act_dim), rew/done (B,), float32.

        ``done`` = terminated (1 stops bootstrapping). Returns {"critic_loss", "actor_loss"} as detached
        0-d tensors (no device sync inside; call ``float()`` when you need numbers). ``actor_loss`` is NaN
        on updates that are not policy steps.
        """
        cfg = self.cfg
        if rew.ndim != 1 or done.shape != rew.shape:  # a (B, 1) reward would broadcast y to (B, B)
            raise ValueError(f"rew and done must have shape (B,), got {tuple(rew.shape)} and {tuple(done.shape)}")
        with torch.no_grad():
            noise = torch.randn(act.shape, generator=self.generator, dtype=act.dtype, device=act.device)
            if self._noise_std != 1.0:
                noise.mul_(self._noise_std)
            noise.clamp_(-self._noise_clip, self._noise_clip)
            if self._kernel is not None and self._critic_gradients is critic_gradients and self._actor_gradients is actor_gradients:
                return self._kernel_update(obs, act, rew, next_obs, done, noise)
            critic_loss, gw, gb = self._critic_gradients(obs, act, rew, next_obs, done, noise, self._At, self._TW, self._Tb,
                                                         self._W, self._b, cfg.gamma, self.max_action)
            for p, gr in zip(self._critic_params, gw + gb):
                p.grad = gr
            self.critic_opt.step()

            self.total_updates += 1
            actor_loss = self._nan
            if self.total_updates % cfg.policy_delay == 0:
                actor_loss, grads = self._actor_gradients(obs, self._A, self._W, self._b, self.max_action)
                for lin, (gw_, gb_) in zip(self._A_modules, grads):
                    lin.weight.grad, lin.bias.grad = gw_, gb_
                self.actor_opt.step()
                torch._foreach_lerp_(self._tgt, self._src, cfg.tau)  # theta' += tau (theta - theta')
        return {"critic_loss": critic_loss, "actor_loss": actor_loss}

    def _kernel_update(self, obs, act, rew, next_obs, done, noise) -> dict[str, torch.Tensor]:
        """``update``'s steps after the noise, as one call of the compiled kernel (core/td3_kernel.cpp)."""
        cfg, co, ao = self.cfg, self.critic_opt, self.actor_opt
        self.total_updates += 1
        policy = self.total_updates % cfg.policy_delay == 0
        cs = [co._state(i) for i in range(len(co.params))]
        as_ = [ao._state(i) for i in range(len(ao.params))] if policy else []
        out = self._kernel(
            self._workspace, obs, act, rew, next_obs, done, noise, self._A_flat, self._At_flat, self._W, self._b,
            self._TW, self._Tb, [s["exp_avg"] for s in cs], [s["exp_avg_sq"] for s in cs], [s["step"] for s in cs],
            [s["exp_avg"] for s in as_], [s["exp_avg_sq"] for s in as_], [s["step"] for s in as_], self._src, self._tgt,
            cfg.gamma, self.max_action, cfg.tau, policy, [co.lr, *co.betas, co.eps], [ao.lr, *ao.betas, ao.eps])
        return {"critic_loss": out[0], "actor_loss": out[1] if policy else self._nan}

    @torch.no_grad()
    def act(self, obs: np.ndarray | torch.Tensor) -> np.ndarray:
        """Deterministic action(s) mu(s) as numpy (noise-free; callers add exploration noise)."""
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        a = self.actor(o.unsqueeze(0) if o.ndim == 1 else o)
        return (a[0] if o.ndim == 1 else a).cpu().numpy()

    # ------------------------------------------------------------------ state
    def __deepcopy__(self, memo: dict) -> "TD3":
        """An independent agent in the same state. (copy.deepcopy's field-by-field copy gave the cached
        views of the parameters, ``_A`` and the others, storage of their own: the copy's updates then read
        weights that its optimizers never changed.)"""
        other = TD3(self.obs_dim, self.act_dim, self.max_action, copy.deepcopy(self.cfg, memo), seed=self.seed,
                    device=self.device)
        other.load_state_dict(self.state_dict())
        memo[id(self)] = other
        return other

    def state_dict(self) -> dict:
        """Everything needed for an exact resume; only tensors, numbers and strings (weights_only-safe)."""
        return {
            "obs_dim": self.obs_dim, "act_dim": self.act_dim, "max_action": self.max_action,
            "hidden": list(self.cfg.hidden),
            "actor": self.actor.state_dict(), "actor_target": self.actor_target.state_dict(),
            "critic": self.critic.state_dict(), "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
            "total_updates": int(self.total_updates),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``; shapes must match this agent (else ValueError)."""
        mine = (self.obs_dim, self.act_dim, list(self.cfg.hidden))
        theirs = (d.get("obs_dim"), d.get("act_dim"), list(d.get("hidden", [])))
        if mine != theirs:
            raise ValueError(f"TD3 state (obs_dim, act_dim, hidden) = {theirs} does not match this agent's {mine}")
        # In-place loads keep the parameter objects, so the cached lists and optimizers stay valid.
        critic, critic_target, critic_opt = d["critic"], d["critic_target"], d["critic_opt"]
        if "q1_net.0.weight" in critic:  # a checkpoint of the two-network critic: the same numbers, restacked
            n = len(self.critic.weights)
            critic, critic_target = _twin_to_ensemble(critic, n), _twin_to_ensemble(critic_target, n)
            critic_opt = _twin_opt_to_ensemble(critic_opt, n)
        self.actor.load_state_dict(d["actor"])
        self.actor_target.load_state_dict(d["actor_target"])
        self.critic.load_state_dict(critic)
        self.critic_target.load_state_dict(critic_target)
        self.actor_opt.load_state_dict(d["actor_opt"])
        self.critic_opt.load_state_dict(critic_opt)
        self.total_updates = int(d["total_updates"])
        try:
            self.generator.set_state(d["generator"].cpu())
        except RuntimeError:
            raise ValueError(f"TD3 state: the noise generator was saved on another kind of device than {self.device}; "
                             "resume with the run's own `device`") from None
