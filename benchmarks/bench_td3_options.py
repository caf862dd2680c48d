"""Ways to make the TD3 update faster, each measured beside the project's `TD3.update` (issue 13).

Every option computes the same update as serl_ros.core.td3.TD3 (checked first: the same losses and, after
`--check` updates from the same seed, parameters within 1e-5 of the project's), and is then timed in
interleaved rounds with it (project, option 1, option 2, ...; each round starts one further along), at Hopper shapes (obs 11, act 3),
256-256, batch 256, on batches from a preloaded ReplayBuffer. Printed: each option's median updates/s and
its median ratio to the project's update per round; the seconds each option's first two updates took (for
`compiled`: the compilation, with an empty inductor cache unless TORCHINDUCTOR_CACHE_DIR names one).

    .venv/bin/python benchmarks/bench_td3_options.py [--threads 2] [--rounds 6] [--seconds 2] [--options ...]

The project's update uses the twin critics as one stacked ensemble (one ``torch.baddbmm`` per layer for Q1
and Q2 and for their targets; the actor loss through Q1's slice), adopted on 2026-12-17 from this script,
and, since 2edc2e9, its gradients written out (no autograd) with the critics' single-output layer as a
plain product per twin.
Options (experiments, or the code before; docs/results.md says which were adopted):
- ``autograd``: the project's update before 2edc2e9: the ensemble critic, gradients from autograd.
- ``two_networks``: the critic as it was before the ensemble: Q1 and Q2 two separate MLPs (nn.Linear layers),
  autograd.
- ``manual``: ``two_networks`` without autograd: the forward passes keep their activations and the backward
  passes are written out (``g.t() @ x`` for weights, ``g @ W`` and the ReLU mask for inputs), gradients
  handed to the same fused Adam.
- ``compiled``: the project's update with its two written-out gradient functions (``critic_gradients``,
  ``actor_gradients``) through ``torch.compile`` (inductor: C++/OpenMP kernels for the elementwise work, the
  GEMMs stay MKL's); noise, Adam and the soft update as the project's. (Until 4c2d5b1 the option compiled
  the autograd losses.)
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

# torch.compile's kernels are cached on disk between processes: a cold cache (a fresh folder, unless
# TORCHINDUCTOR_CACHE_DIR is set) makes the printed first-call seconds what a new machine pays
os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", tempfile.mkdtemp(prefix="serl_inductor_"))

import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from serl_ros.core.buffers import ReplayBuffer  # noqa: E402
from serl_ros.core.td3 import TD3, TD3Config, _adam, _frozen_copy, actor_gradients, critic_gradients  # noqa: E402

OBS, ACT, MAX_A, BATCH = 11, 3, 1.0, 256


def _linears(seq: nn.Module) -> list[nn.Linear]:
    return [m for m in seq if isinstance(m, nn.Linear)]


class _Rewired(TD3):
    """A TD3 whose critic was replaced: the optimizer and the soft-update lists follow it."""

    def _rewire(self) -> None:
        self.critic_target = _frozen_copy(self.critic)
        self.critic_opt = _adam(self.critic.parameters(), self.cfg.critic_lr)
        self._actor_params = list(self.actor.parameters())
        self._critic_params = list(self.critic.parameters())
        self._src = self._actor_params + self._critic_params
        self._tgt = list(self.actor_target.parameters()) + list(self.critic_target.parameters())


class TwoNetworkCritic(nn.Module):
    """The critic before 2026-12-17: Q1 and Q2 as two nn.Sequential MLPs, evaluated one after the other,
    with the ensemble's weights."""

    def __init__(self, critic: nn.Module):
        super().__init__()
        nets = []
        for q in (0, 1):
            layers = critic.layers(q)
            mods: list[nn.Module] = []
            for i, (w, b) in enumerate(layers):
                lin = nn.Linear(w.shape[1], w.shape[0])
                with torch.no_grad():
                    lin.weight.copy_(w)
                    lin.bias.copy_(b)
                mods += [lin] + ([nn.ReLU()] if i < len(layers) - 1 else [])
            nets.append(nn.Sequential(*mods))
        self.q1_net, self.q2_net = nets

    def forward(self, obs, act):
        sa = torch.cat((obs, act), 1)
        return self.q1_net(sa), self.q2_net(sa)

    def q1(self, obs, act):
        return self.q1_net(torch.cat((obs, act), 1))


class AutogradTD3(TD3):
    """The project's update before 2edc2e9: the same ensemble critic, its gradients from autograd."""

    def update(self, obs, act, rew, next_obs, done):
        cfg = self.cfg
        with torch.no_grad():
            noise = torch.randn(act.shape, generator=self.generator, dtype=act.dtype, device=act.device)
            if self._noise_std != 1.0:
                noise.mul_(self._noise_std)
            noise.clamp_(-self._noise_clip, self._noise_clip)
            next_act = (self.actor_target(next_obs) + noise).clamp_(-self.max_action, self.max_action)
            tq1, tq2 = self.critic_target(next_obs, next_act)
            y = torch.addcmul(rew, (1.0 - done).mul_(cfg.gamma), torch.minimum(tq1, tq2).squeeze(1)).unsqueeze(1)
        q1, q2 = self.critic(obs, act)
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        self.total_updates += 1
        actor_loss = self._nan
        if self.total_updates % cfg.policy_delay == 0:
            actor_loss = -self.critic.q1(obs, self.actor(obs)).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward(inputs=self._actor_params)
            self.actor_opt.step()
            with torch.no_grad():
                torch._foreach_lerp_(self._tgt, self._src, cfg.tau)
            actor_loss = actor_loss.detach()
        return {"critic_loss": critic_loss.detach(), "actor_loss": actor_loss}


class TwoNetworkTD3(AutogradTD3, _Rewired):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.critic = TwoNetworkCritic(self.critic)
        self._rewire()


class ManualTD3(TwoNetworkTD3):
    """The two-network update with the backward passes written out (no autograd graph)."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self._A, self._At = _linears(self.actor.net), _linears(self.actor_target.net)
        self._Q = [_linears(self.critic.q1_net), _linears(self.critic.q2_net)]
        self._Qt = [_linears(self.critic_target.q1_net), _linears(self.critic_target.q2_net)]

    @staticmethod
    def _fwd(layers, x, keep: bool):
        acts = [x]
        for i, lin in enumerate(layers):
            x = torch.addmm(lin.bias, x, lin.weight.t())
            if i < len(layers) - 1:
                x.relu_()
            if keep:
                acts.append(x)
        return x, acts

    @staticmethod
    def _bwd(layers, acts, g, weights: bool, want_input: bool):
        """g = dL/d(output); acts[i] = the input of layer i. Weight gradients into .grad when `weights`."""
        for i in range(len(layers) - 1, -1, -1):
            lin = layers[i]
            if weights:
                lin.weight.grad, lin.bias.grad = g.t().mm(acts[i]), g.sum(0)
            if i == 0 and not want_input:
                return None
            g = g.mm(lin.weight)
            if i > 0:
                g.mul_(acts[i] > 0)
        return g

    @torch.no_grad()
    def update(self, obs, act, rew, next_obs, done):
        cfg, n = self.cfg, obs.shape[0]
        noise = torch.randn(act.shape, generator=self.generator, dtype=act.dtype, device=act.device)
        if self._noise_std != 1.0:
            noise.mul_(self._noise_std)
        noise.clamp_(-self._noise_clip, self._noise_clip)
        u, _ = self._fwd(self._At, next_obs, False)
        next_act = torch.tanh(u).mul_(self.max_action).add_(noise).clamp_(-self.max_action, self.max_action)
        sa2 = torch.cat((next_obs, next_act), 1)
        tq1, tq2 = self._fwd(self._Qt[0], sa2, False)[0], self._fwd(self._Qt[1], sa2, False)[0]
        y = torch.addcmul(rew, (1.0 - done).mul_(cfg.gamma), torch.minimum(tq1, tq2).squeeze(1)).unsqueeze(1)
        sa = torch.cat((obs, act), 1)
        loss = torch.zeros(())
        for k in range(2):
            q, acts = self._fwd(self._Q[k], sa, True)
            d = q - y
            loss += d.pow(2).mean()
            self._bwd(self._Q[k], acts, d.mul_(2.0 / n), True, False)
        self.critic_opt.step()
        self.total_updates += 1
        actor_loss = self._nan
        if self.total_updates % cfg.policy_delay == 0:
            u, aacts = self._fwd(self._A, obs, True)
            th = torch.tanh(u)
            q, qacts = self._fwd(self._Q[0], torch.cat((obs, th * self.max_action), 1), True)
            actor_loss = -q.mean()
            g_sa = self._bwd(self._Q[0], qacts, torch.full_like(q, -1.0 / n), False, True)
            self._bwd(self._A, aacts, g_sa[:, obs.shape[1]:] * (1 - th * th) * self.max_action, True, False)
            self.actor_opt.step()
            torch._foreach_lerp_(self._tgt, self._src, cfg.tau)
        return {"critic_loss": loss, "actor_loss": actor_loss}


class CompiledTD3(TD3):
    """The project's update with its two gradient functions (core/td3.py's ``critic_gradients`` and
    ``actor_gradients``, pure functions of tensors) through torch.compile; noise, Adam and the soft update as
    the project's."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self._critic_gradients = torch.compile(critic_gradients, dynamic=False, fullgraph=True)
        self._actor_gradients = torch.compile(actor_gradients, dynamic=False, fullgraph=True)


OPTIONS = {"autograd": AutogradTD3, "two_networks": TwoNetworkTD3, "manual": ManualTD3, "compiled": CompiledTD3}


def _flat(agent: TD3) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in agent.actor.parameters()])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=2.0, help="length of each timed burst")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--check", type=int, default=20, help="updates of the equivalence check")
    ap.add_argument("--options", nargs="+", default=list(OPTIONS), choices=list(OPTIONS))
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, Hopper shapes, 256-256, batch {BATCH}; "
          f"load {os.getloadavg()}")
    rb = ReplayBuffer(50_000, OBS, ACT)
    n = 50_000
    g0 = torch.Generator().manual_seed(0)
    rb.add(torch.randn(n, OBS, generator=g0), torch.rand(n, ACT, generator=g0) * 2 - 1, torch.randn(n, generator=g0),
           torch.randn(n, OBS, generator=g0), (torch.rand(n, generator=g0) < 0.01).float())

    agents: dict[str, TD3] = {"project": TD3(OBS, ACT, MAX_A, TD3Config(), seed=0)}
    first_s: dict[str, float] = {}
    for name in a.options:
        agents[name] = OPTIONS[name](OBS, ACT, MAX_A, TD3Config(), seed=0)
    # equivalence: the same batches from the same seed; the actor's parameters after `check` updates
    batches = [rb.sample(BATCH, torch.Generator().manual_seed(100 + i)) for i in range(a.check)]
    ref = TD3(OBS, ACT, MAX_A, TD3Config(), seed=0)
    for b in batches:
        ref.update(b.obs, b.act, b.rew, b.next_obs, b.done)
    for name in a.options:
        probe = OPTIONS[name](OBS, ACT, MAX_A, TD3Config(), seed=0)
        t0 = time.perf_counter()
        for i, b in enumerate(batches):
            probe.update(b.obs, b.act, b.rew, b.next_obs, b.done)
            if i == 1:
                first_s[name] = time.perf_counter() - t0
        diff = float((_flat(probe) - _flat(ref)).abs().max())
        if not diff < 1e-5:
            raise SystemExit(f"{name}: actor parameters differ from the project's by {diff:.3g} after {a.check} updates")
        print(f"{name:13s} same update as the project's (max actor parameter difference {diff:.1e} after {a.check}); "
              f"first two updates {first_s[name]:.2f} s")

    def stepper(agent: TD3):
        g = torch.Generator().manual_seed(1)

        def step():
            b = rb.sample(BATCH, g)
            agent.update(b.obs, b.act, b.rew, b.next_obs, b.done)
        return step

    steps = {k: stepper(v) for k, v in agents.items()}

    def rate(step, seconds: float) -> float:
        k, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            for _ in range(8):
                step()
            k += 8
        return k / (time.perf_counter() - t0)

    for s in steps.values():
        rate(s, 0.5)
    res: dict[str, list[float]] = {k: [] for k in steps}
    names = list(steps)
    for r in range(a.rounds):
        for k in names[r % len(names):] + names[:r % len(names)]:  # each round starts one further along
            res[k].append(rate(steps[k], a.seconds))
        print(f"round {r + 1}: " + "  ".join(f"{k} {v[-1]:6.1f}" for k, v in res.items()), flush=True)
    print(f"load {os.getloadavg()}")
    for k, v in res.items():
        ratio = statistics.median(x / p for x, p in zip(v, res["project"]))
        print(f"{k:13s} median {statistics.median(v):7.1f} updates/s   ratio to the project's update {ratio:.3f}")


if __name__ == "__main__":
    main()
