"""TD3 updates/s: serl_ros.core.td3.TD3 beside a minimal raw-PyTorch TD3 loop of the same shapes.

Hopper shapes (obs 11, act 3), 256-256, batch 256. The raw loop is TD3 the plain way people write it
(Fujimoto-style: default ``torch.optim.Adam``, ``zero_grad()``, a Python loop for the soft update).
A third side is the project's own Python update (``SERL_ROS_TD3_KERNEL=python``: the same numbers as the
compiled update the project runs by default, core/kernel.py), so the compiled kernel's share shows.
All sides sample their batch from the same kind of preloaded ReplayBuffer each step, so only the update
differs. Rounds alternate project/raw/python in one process; the median of each ratio per round is reported.

Distance to the hardware: the script counts the GEMM work of one update (``update_flops``: every matrix
product of the forward and backward passes, 404 MFLOP for these shapes; elementwise work and Adam left out)
and measures the machine's own GEMM rate at the same thread count (``gemm_peak``: torch.mm of the update's
dominant shape, batch x 256 x 256, and of 1024 x 1024 x 1024), then prints each side's achieved GFLOP/s and
its fraction of that measured peak.

    .venv/bin/python benchmarks/bench_td3.py [--threads 2] [--seconds 3] [--rounds 5] [--warmup 2]
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import subprocess
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from serl_ros.core.buffers import ReplayBuffer  # noqa: E402
from serl_ros.core.td3 import TD3, TD3Config  # noqa: E402

OBS, ACT, MAX_A, BATCH = 11, 3, 1.0, 256


# ---------------------------------------------------------------------- the raw loop (reference)
class RawActor(nn.Module):
    def __init__(self):
        super().__init__()
        self.l1, self.l2, self.l3 = nn.Linear(OBS, 256), nn.Linear(256, 256), nn.Linear(256, ACT)

    def forward(self, s):
        return MAX_A * torch.tanh(self.l3(F.relu(self.l2(F.relu(self.l1(s))))))


class RawCritic(nn.Module):
    def __init__(self):
        super().__init__()
        self.l1, self.l2, self.l3 = nn.Linear(OBS + ACT, 256), nn.Linear(256, 256), nn.Linear(256, 1)
        self.l4, self.l5, self.l6 = nn.Linear(OBS + ACT, 256), nn.Linear(256, 256), nn.Linear(256, 1)

    def forward(self, s, a):
        sa = torch.cat([s, a], 1)
        q1 = self.l3(F.relu(self.l2(F.relu(self.l1(sa)))))
        q2 = self.l6(F.relu(self.l5(F.relu(self.l4(sa)))))
        return q1, q2

    def Q1(self, s, a):
        sa = torch.cat([s, a], 1)
        return self.l3(F.relu(self.l2(F.relu(self.l1(sa)))))


class RawTD3:
    def __init__(self):
        self.actor = RawActor()
        self.actor_target = copy.deepcopy(self.actor)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=3e-4)
        self.critic = RawCritic()
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=3e-4)
        self.it = 0

    def train(self, state, action, reward, next_state, done):
        self.it += 1
        reward, not_done = reward.unsqueeze(1), 1.0 - done.unsqueeze(1)
        with torch.no_grad():
            noise = (torch.randn_like(action) * 0.2).clamp(-0.5, 0.5)
            next_action = (self.actor_target(next_state) + noise).clamp(-MAX_A, MAX_A)
            tq1, tq2 = self.critic_target(next_state, next_action)
            target_q = reward + not_done * 0.99 * torch.min(tq1, tq2)
        cq1, cq2 = self.critic(state, action)
        critic_loss = F.mse_loss(cq1, target_q) + F.mse_loss(cq2, target_q)
        self.critic_optimizer.zero_grad()
        critic_loss.backward()
        self.critic_optimizer.step()
        if self.it % 2 == 0:
            actor_loss = -self.critic.Q1(state, self.actor(state)).mean()
            self.actor_optimizer.zero_grad()
            actor_loss.backward()
            self.actor_optimizer.step()
            for p, tp in zip(self.critic.parameters(), self.critic_target.parameters()):
                tp.data.copy_(0.005 * p.data + 0.995 * tp.data)
            for p, tp in zip(self.actor.parameters(), self.actor_target.parameters()):
                tp.data.copy_(0.005 * p.data + 0.995 * tp.data)


# ---------------------------------------------------------------------- the work of one update
def _fwd(dims: list[int], batch: int) -> int:
    """FLOPs of one forward pass of an MLP with layer widths `dims` (2 per multiply-add)."""
    return 2 * batch * sum(a * b for a, b in zip(dims, dims[1:]))


def update_flops(obs: int, act: int, hidden: tuple[int, ...], batch: int, policy_delay: int = 2) -> float:
    """The GEMM FLOPs of one TD3 update, averaged over the policy delay.

    Critic step: the target actor and twin target critics forward, the twin critics forward and backward
    (weight gradients: one forward's worth each; input gradients: every layer but the first). Actor step
    (every `policy_delay`-th): actor and Q1 forward, Q1 backward to its input (all layers, the action's
    gradient is needed) without weight gradients, the actor backward (weight gradients, and input gradients
    of every layer but the first)."""
    a_dims, c_dims = [obs, *hidden, act], [obs + act, *hidden, 1]
    a_fwd, c_fwd = _fwd(a_dims, batch), _fwd(c_dims, batch)
    c_in_grad_but_first, a_in_grad_but_first = _fwd(c_dims[1:], batch), _fwd(a_dims[1:], batch)
    critic = a_fwd + 2 * c_fwd + 2 * c_fwd + 2 * (c_fwd + c_in_grad_but_first)
    actor = a_fwd + c_fwd + c_fwd + (a_fwd + a_in_grad_but_first)
    return critic + actor / policy_delay


def gemm_peak(m: int, k: int, n: int, seconds: float = 1.0) -> float:
    """GFLOP/s of torch.mm (m x k) @ (k x n) on this machine at the current thread count (best of 5 bursts)."""
    a, b = torch.randn(m, k), torch.randn(k, n)
    out = torch.empty(m, n)
    for _ in range(10):
        torch.mm(a, b, out=out)
    reps = max(1, int(seconds / 5 / max(2 * m * k * n / 50e9, 1e-6)))
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(reps):
            torch.mm(a, b, out=out)
        best = min(best, (time.perf_counter() - t0) / reps)
    return 2 * m * k * n / best / 1e9


# ---------------------------------------------------------------------- harness
def run_for(step, seconds: float) -> float:
    """Updates per second of ``step()`` over about ``seconds`` (checked every 16 updates)."""
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(16):
            step()
        n += 16
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=3.0, help="length of each timed round")
    ap.add_argument("--rounds", type=int, default=5, help="A/B round pairs")
    ap.add_argument("--warmup", type=float, default=2.0, help="seconds of warmup per side")
    ap.add_argument("--size", type=int, default=50_000, help="transitions preloaded in each buffer")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, Hopper shapes obs {OBS} act {ACT}, "
          f"256-256, batch {BATCH}")
    print("load before:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())

    def filled_buffer() -> ReplayBuffer:
        rb = ReplayBuffer(args.size, OBS, ACT)
        n = args.size
        rb.add(torch.randn(n, OBS), torch.rand(n, ACT) * 2 - 1, torch.randn(n), torch.randn(n, OBS),
               (torch.rand(n) < 0.01).float())
        return rb

    rb_a, rb_b, rb_c = filled_buffer(), filled_buffer(), filled_buffer()
    g_a, g_b, g_c = (torch.Generator().manual_seed(1) for _ in range(3))

    project = TD3(OBS, ACT, MAX_A, TD3Config(), seed=0)
    chosen = os.environ.get("SERL_ROS_TD3_KERNEL", "auto")
    os.environ["SERL_ROS_TD3_KERNEL"] = "python"
    python_update = TD3(OBS, ACT, MAX_A, TD3Config(), seed=0)
    os.environ["SERL_ROS_TD3_KERNEL"] = chosen
    print(f"project update: {'compiled (core/td3_kernel.cpp)' if project._kernel is not None else 'Python'} "
          f"(SERL_ROS_TD3_KERNEL={chosen})")
    raw = RawTD3()

    def step_project():
        b = rb_a.sample(BATCH, g_a)
        project.update(b.obs, b.act, b.rew, b.next_obs, b.done)

    def step_raw():
        b = rb_b.sample(BATCH, g_b)
        raw.train(b.obs, b.act, b.rew, b.next_obs, b.done)

    def step_python():
        b = rb_c.sample(BATCH, g_c)
        python_update.update(b.obs, b.act, b.rew, b.next_obs, b.done)

    run_for(step_project, args.warmup)
    run_for(step_raw, args.warmup)
    run_for(step_python, args.warmup)

    ratios, ratios_py, ratios_kernel, rates_a, rates_b, rates_c = [], [], [], [], [], []
    for r in range(args.rounds):
        a = run_for(step_project, args.seconds)
        b = run_for(step_raw, args.seconds)
        c = run_for(step_python, args.seconds)
        ratios.append(a / b)
        ratios_py.append(c / b)
        ratios_kernel.append(a / c)
        rates_a.append(a)
        rates_b.append(b)
        rates_c.append(c)
        print(f"round {r + 1}: project {a:7.1f} upd/s   raw {b:7.1f} upd/s   python {c:7.1f} upd/s   "
              f"project/raw {a / b:.3f}   python/raw {c / b:.3f}")
    print(f"median ratio project/raw: {statistics.median(ratios):.3f}  (issue 13's goal: >= 1.8); "
          f"python/raw {statistics.median(ratios_py):.3f}; project/python {statistics.median(ratios_kernel):.3f}")
    flops = update_flops(OBS, ACT, (256, 256), BATCH)
    peak_dom, peak_big = gemm_peak(BATCH, 256, 256), gemm_peak(1024, 1024, 1024)
    peak = max(peak_dom, peak_big)
    print(f"GEMM work per update {flops / 1e6:.0f} MFLOP; measured GEMM peak ({torch.get_num_threads()} threads): "
          f"{peak_dom:.1f} GFLOP/s at {BATCH}x256x256, {peak_big:.1f} GFLOP/s at 1024^3")
    for name, rates in (("project", rates_a), ("raw", rates_b), ("python", rates_c)):
        g = statistics.median(rates) * flops / 1e9
        print(f"  {name:8s} {statistics.median(rates):7.1f} upd/s = {g:6.1f} GFLOP/s = {100 * g / peak:4.1f} % of the "
              f"measured peak ({100 * g / peak_dom:4.1f} % of the {BATCH}x256x256 rate); "
              f"{1e3 / statistics.median(rates):.2f} ms per update, of which the GEMMs at that rate: {1e3 * flops / (peak_dom * 1e9):.2f} ms")
    print("load after: ", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())


if __name__ == "__main__":
    main()
