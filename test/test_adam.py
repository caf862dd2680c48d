"""serl_ros.core.adam.Adam: the update of torch.optim.Adam bit for bit, its checkpoint format, bad input, and
no import of torch._dynamo (the reason it exists)."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from serl_ros.core.adam import Adam

REPO = Path(__file__).resolve().parent.parent


def _net(seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.ReLU(), torch.nn.Linear(7, 2))


def _grads(net: torch.nn.Module, step: int) -> None:
    """Deterministic gradients; the last layer's bias gets none on odd steps (Adam then skips it)."""
    g = torch.Generator().manual_seed(100 + step)
    for i, p in enumerate(net.parameters()):
        p.grad = None if (i == 3 and step % 2) else torch.randn(p.shape, generator=g)


@pytest.mark.parametrize("fused", [False, True])
def test_same_update_as_torch_optim_adam(fused: bool):
    ours, theirs = _net(), _net()
    a = Adam(ours.parameters(), lr=3e-3, betas=(0.8, 0.99), eps=1e-6, fused=fused)
    b = torch.optim.Adam(theirs.parameters(), lr=3e-3, betas=(0.8, 0.99), eps=1e-6, fused=fused or None)
    for step in range(25):
        _grads(ours, step)
        _grads(theirs, step)
        a.step()
        b.step()
        a.zero_grad()
        b.zero_grad(set_to_none=True)
    for p, q in zip(ours.parameters(), theirs.parameters()):
        assert torch.equal(p, q), "not bit for bit"
    sa, sb = a.state_dict(), b.state_dict()
    assert sa["param_groups"] == sb["param_groups"]
    assert sa["state"].keys() == sb["state"].keys()
    for k in sa["state"]:
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(sa["state"][k][name], sb["state"][k][name]), (k, name)
            assert sa["state"][k][name].dtype == sb["state"][k][name].dtype


@pytest.mark.parametrize("fused", [False, True])
def test_hand_worked_steps(fused: bool):
    """θ = 1, a constant gradient g = 0.5, lr 0.1, β = (0.9, 0.999), ε = 1e-8.
    Step 1: m = 0.1·0.5 = 0.05, v = 0.001·0.25 = 0.00025; m̂ = 0.05 / (1 − 0.9) = 0.5,
    v̂ = 0.00025 / (1 − 0.999) = 0.25; θ = 1 − 0.1 · 0.5 / (√0.25 + 1e-8) = 0.9 (to 2e-8).
    Step 2: m = 0.9·0.05 + 0.05 = 0.095, v = 0.999·0.00025 + 0.00025 = 0.00049975; m̂ = 0.095 / 0.19 = 0.5,
    v̂ = 0.00049975 / 0.001999 = 0.25; θ = 0.9 − 0.1 = 0.8."""
    theta = torch.nn.Parameter(torch.tensor([1.0]))
    opt = Adam([theta], lr=0.1, fused=fused)
    expected = [(0.9, 0.05, 0.00025), (0.8, 0.095, 0.00049975)]
    for k, (th, m, v) in enumerate(expected, 1):
        theta.grad = torch.tensor([0.5])
        opt.step()
        st = opt.state[0]
        assert float(st["step"]) == k
        assert float(st["exp_avg"]) == pytest.approx(m, rel=1e-6)
        assert float(st["exp_avg_sq"]) == pytest.approx(v, rel=1e-5)
        assert float(theta.detach()) == pytest.approx(th, abs=1e-6)


@pytest.mark.parametrize("fused", [False, True])
def test_checkpoints_move_between_this_adam_and_torch(fused: bool):
    """A state saved by torch.optim.Adam (the checkpoints of earlier versions) continues here exactly as in
    torch, and the other way round."""
    ref, ours, theirs = _net(), _net(), _net()
    r = torch.optim.Adam(ref.parameters(), lr=1e-3, fused=fused or None)
    t = torch.optim.Adam(theirs.parameters(), lr=1e-3, fused=fused or None)
    for step in range(6):
        for net, opt in ((ref, r), (theirs, t)):
            _grads(net, step)
            opt.step()
    ours.load_state_dict(theirs.state_dict())
    a = Adam(ours.parameters(), lr=0.5, fused=fused)  # lr, betas, eps come with the state, as in torch
    a.load_state_dict(t.state_dict())
    assert a.lr == 1e-3
    back = _net()
    for step in range(6, 12):
        for net, opt in ((ref, r), (ours, a)):
            _grads(net, step)
            opt.step()
    for p, q in zip(ours.parameters(), ref.parameters()):
        assert torch.equal(p, q)
    # and back into torch: our state continues there as in our Adam
    b = torch.optim.Adam(back.parameters(), lr=1e-3, fused=fused or None)
    back.load_state_dict(ours.state_dict())
    b.load_state_dict(copy.deepcopy(a.state_dict()))  # as through a file: torch would share our tensors
    for step in range(12, 15):
        for net, opt in ((back, b), (ours, a)):
            _grads(net, step)
            opt.step()
    for p, q in zip(ours.parameters(), back.parameters()):
        assert torch.equal(p, q)


def test_bad_settings_and_states_are_refused_and_change_nothing():
    net = _net()
    for kwargs, word in (({"lr": float("nan")}, "lr"), ({"lr": -1.0}, "lr"), ({"eps": -1.0}, "eps"),
                         ({"betas": (0.9, 1.0)}, "betas"), ({"betas": (-0.1, 0.9)}, "betas")):  # fmt: skip
        with pytest.raises(ValueError, match=word):
            Adam(net.parameters(), **kwargs)
    with pytest.raises(ValueError, match="no parameters"):
        Adam([])
    opt = Adam(net.parameters(), lr=1e-3)
    _grads(net, 0)
    opt.step()
    before = {k: {n: x.clone() for n, x in s.items()} for k, s in opt.state_dict()["state"].items()}
    other = Adam(list(_net().parameters())[:2])
    for bad, word in ((other.state_dict(), "holds 2 parameters"), ({"state": {}}, "format"),
                      ({**opt.state_dict(), "param_groups": [{**opt.state_dict()["param_groups"][0], "amsgrad": True}]}, "amsgrad"),
                      ({"state": {0: {"step": torch.tensor(1.0), "exp_avg": torch.zeros(3), "exp_avg_sq": torch.zeros(3)}},
                        "param_groups": opt.state_dict()["param_groups"]}, "shape")):  # fmt: skip
        with pytest.raises(ValueError, match=word):
            opt.load_state_dict(bad)
        after = opt.state_dict()["state"]
        assert after.keys() == before.keys()
        assert all(torch.equal(after[k][n], before[k][n]) for k in before for n in before[k]), "a refused state changed it"


def test_training_does_not_import_torch_dynamo():
    """What this module is for: TD3 updates, the gradient operator and a PPO update, in a fresh process,
    without torch._dynamo (torch.optim imports it: 1.1 s of CPU per process here)."""
    code = """
import sys, numpy as np, torch
from serl_ros.core.td3 import TD3, TD3Config
from serl_ros.core.buffers import ReplayBuffer
from serl_ros.core.operators import gradient_optimize
from serl_ros.core.ppo_selector import PPOConfig, PPOSelector
td3 = TD3(4, 2, 1.0, TD3Config(hidden=(16, 16), batch_size=8), seed=0)
rb = ReplayBuffer(64, 4, 2)
rb.add(torch.randn(64, 4), torch.rand(64, 2), torch.randn(64), torch.randn(64, 4), torch.zeros(64))
g = torch.Generator().manual_seed(0)
for _ in range(4):
    b = rb.sample(8, g)
    td3.update(b.obs, b.act, b.rew, b.next_obs, b.done)
gradient_optimize([td3.actor], td3.critic, lambda n: rb.sample(n, g).obs, steps=2, lr=1e-3, batch=8)
sel = PPOSelector(PPOConfig(), seed=3)
rng = np.random.default_rng(3)
for t in range(12):
    pop = np.sort(100.0 + 10.0 * rng.normal(size=10))[::-1]
    for i in range(2):
        s = sel.observe(i, pop[5 * i: 5 * i + 5], pop)
        sel.reward(i, 50.0 * t + i, s)
        sel.act(i, s)
assert sel.n_updates == 1
print("dynamo" if "torch._dynamo" in sys.modules else "no dynamo")
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "no dynamo"
