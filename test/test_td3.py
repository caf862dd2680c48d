"""TD3 (serl_ros.core.td3): the target equation, terminal handling, policy delay, soft update, seeding
and exact save/load. Tiny networks keep every test fast."""

import io
import math

import numpy as np
import pytest
import torch
import torch.nn as nn

from serl_ros.core.td3 import TD3, Actor, Critic, TD3Config, make_actor, make_critic, mlp


def _set_linear(lin: nn.Linear, w, b) -> None:
    with torch.no_grad():
        lin.weight.copy_(torch.tensor(w, dtype=torch.float32))
        lin.bias.copy_(torch.tensor(b, dtype=torch.float32))


def _set_twin(critic: Critic, q: int, layer: int, w, b) -> None:
    """Layer `layer` of critic network q (0: Q1, 1: Q2) to weight w (d_out, d_in) and bias b, as nn.Linear holds them."""
    with torch.no_grad():
        critic.weights[layer][q].copy_(torch.tensor(w, dtype=torch.float32).t())
        critic.biases[layer][q, 0].copy_(torch.tensor(b, dtype=torch.float32))


def _hand_agent(**cfg) -> TD3:
    """obs 1, act 1, max_action 2, hidden (1,), with weights set by hand:
    mu'(s) = 2 tanh(0) = 0;  Q1(s, a) = relu(s + a);  Q2(s, a) = 2 relu(s + a); online nets = targets."""
    agent = TD3(1, 1, 2.0, TD3Config(hidden=(1,), **cfg), seed=0)
    for actor in (agent.actor, agent.actor_target):
        _set_linear(actor.net[0], [[0.0]], [0.0])
        _set_linear(actor.net[2], [[0.0]], [0.0])
    for critic in (agent.critic, agent.critic_target):
        _set_twin(critic, 0, 0, [[1.0, 1.0]], [0.0])
        _set_twin(critic, 0, 1, [[1.0]], [0.0])
        _set_twin(critic, 1, 0, [[1.0, 1.0]], [0.0])
        _set_twin(critic, 1, 1, [[2.0]], [0.0])
    return agent


def _t(*rows):
    return torch.tensor(rows, dtype=torch.float32)


def test_target_by_hand_and_done_stops_bootstrapping():
    # s = 0, a = 0 -> Q1 = Q2 = 0.  s' = 1, a' = mu'(s') = 0 (no smoothing noise):
    # min(Q1', Q2') = min(1, 2) = 1, so y = 0.5 + 0.99 * (1 - d) * 1 = 1.49 (d = 0) or 0.5 (d = 1).
    agent = _hand_agent(policy_noise=0.0)
    obs, act, nxt = _t([0.0], [0.0]), _t([0.0], [0.0]), _t([1.0], [1.0])
    out = agent.update(obs, act, torch.tensor([0.5, 0.5]), nxt, torch.tensor([0.0, 1.0]))
    # critic loss = MSE(Q1, y) + MSE(Q2, y) = 2 * (1.49^2 + 0.5^2) / 2 = 2.4701
    assert float(out["critic_loss"]) == pytest.approx(2.4701, abs=1e-5)
    assert math.isnan(float(out["actor_loss"]))  # update 1 is not a policy step

    agent = _hand_agent(policy_noise=0.0)
    out = agent.update(obs, act, torch.tensor([0.5, 0.5]), _t([7.0], [-3.0]), torch.tensor([1.0, 1.0]))
    assert float(out["critic_loss"]) == pytest.approx(2 * 0.5 ** 2, abs=1e-6)  # y = r, whatever s' is


def _numpy_mlp(net, x: np.ndarray) -> np.ndarray:
    """An MLP in float64 numpy: `net` is an nn.Sequential or a list of (weight (d_out, d_in), bias) pairs."""
    layers = [(m.weight, m.bias) for m in net if isinstance(m, nn.Linear)] if isinstance(net, nn.Sequential) else net
    for i, (w, b) in enumerate(layers):
        x = x @ w.detach().double().numpy().T + b.detach().double().numpy()
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return x


def test_target_with_smoothing_noise_matches_independent_numpy():
    # Large noise (policy_noise 3 * max_action) so that both clips act: noise clip c = 0.5 * 1.5 = 0.75 and
    # the action bound 1.5. The noise is redrawn from a copy of the agent's generator.
    cfg = TD3Config(hidden=(5, 4), policy_noise=3.0, noise_clip=0.5)
    agent = TD3(3, 2, 1.5, cfg, seed=11)
    with torch.no_grad():  # push the target actor towards the bounds so that clipping matters
        agent.actor_target.net[-1].bias.add_(torch.tensor([2.0, -2.0]))
    g = torch.Generator().manual_seed(5)
    B = 64
    obs, act = torch.randn(B, 3, generator=g), torch.rand(B, 2, generator=g) * 3 - 1.5
    rew, nxt = torch.randn(B, generator=g), torch.randn(B, 3, generator=g)
    done = (torch.rand(B, generator=g) < 0.3).float()

    g_copy = torch.Generator()
    g_copy.set_state(agent.generator.get_state())
    eps = torch.randn((B, 2), generator=g_copy).double().numpy() * 3.0 * 1.5
    o, a, r, s2, d = (x.double().numpy() for x in (obs, act, rew, nxt, done))
    noise = np.clip(eps, -0.75, 0.75)
    a2 = np.clip(1.5 * np.tanh(_numpy_mlp(agent.actor_target.net, s2)) + noise, -1.5, 1.5)
    assert (np.abs(a2) == 1.5).any() and (np.abs(noise) == 0.75).any()  # both clips were exercised
    sa2 = np.concatenate([s2, a2], 1)
    q_next = np.minimum(_numpy_mlp(agent.critic_target.layers(0), sa2), _numpy_mlp(agent.critic_target.layers(1), sa2))[:, 0]
    y = r + 0.99 * (1 - d) * q_next
    sa = np.concatenate([o, a], 1)
    q1, q2 = _numpy_mlp(agent.critic.layers(0), sa)[:, 0], _numpy_mlp(agent.critic.layers(1), sa)[:, 0]
    expected = np.mean((q1 - y) ** 2) + np.mean((q2 - y) ** 2)

    out = agent.update(obs, act, rew, nxt, done)
    assert float(out["critic_loss"]) == pytest.approx(expected, rel=1e-5)


def _params(m: nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in m.parameters()]


def _same(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b))


def _batch(g: torch.Generator, obs_dim=3, act_dim=2, B=32):
    return (torch.randn(B, obs_dim, generator=g), torch.rand(B, act_dim, generator=g) * 2 - 1,
            torch.randn(B, generator=g), torch.randn(B, obs_dim, generator=g),
            (torch.rand(B, generator=g) < 0.1).float())


def test_policy_delay_actor_and_targets_change_every_second_update():
    agent = TD3(3, 2, 1.0, TD3Config(hidden=(8, 8)), seed=1)
    g = torch.Generator().manual_seed(0)
    snap = lambda: (_params(agent.actor), _params(agent.actor_target), _params(agent.critic),  # noqa: E731
                    _params(agent.critic_target))
    before = snap()
    out = agent.update(*_batch(g))
    after1 = snap()
    assert agent.total_updates == 1 and math.isnan(float(out["actor_loss"]))
    assert _same(before[0], after1[0]) and _same(before[1], after1[1]) and _same(before[3], after1[3])
    assert not _same(before[2], after1[2])  # the critic learns every step

    out = agent.update(*_batch(g))
    after2 = snap()
    assert agent.total_updates == 2 and math.isfinite(float(out["actor_loss"]))
    for i in range(4):
        assert not _same(after1[i], after2[i])

    agent.update(*_batch(g))
    after3 = snap()
    assert _same(after2[0], after3[0]) and _same(after2[1], after3[1]) and _same(after2[3], after3[3])


def test_the_written_out_gradients_are_autograds(monkeypatch):
    """TD3.update computes its gradients without autograd. The same step done the plain way (autograd on the
    module's own forward passes: MSE(Q1, y) + MSE(Q2, y), then -mean Q1(s, mu(s)) after the critic's Adam
    step) gives the same loss, the same gradients of every critic and actor parameter, and the same networks
    and targets afterwards (three layers, max_action 1.5, policy_delay 1 so that one update does both).
    The Python update, which leaves the gradients in .grad (the compiled one equals it to the bit:
    test_td3_kernel.py)."""
    import copy

    monkeypatch.setenv("SERL_ROS_TD3_KERNEL", "python")
    import torch.nn.functional as F

    cfg = TD3Config(hidden=(8, 6), policy_delay=1)
    agent = TD3(3, 2, 1.5, cfg, seed=4)
    ref = copy.deepcopy(agent)
    g = torch.Generator().manual_seed(7)
    for step in range(3):  # later steps start from moved weights and Adam moments
        obs, act, rew, next_obs, done = _batch(g)
        gen = torch.Generator().set_state(agent.generator.get_state())
        out = agent.update(obs, act, rew, next_obs, done)
        with torch.no_grad():
            noise = (torch.randn(act.shape, generator=gen) * 0.2 * 1.5).clamp(-0.5 * 1.5, 0.5 * 1.5)
            next_act = (ref.actor_target(next_obs) + noise).clamp(-1.5, 1.5)
            tq1, tq2 = ref.critic_target(next_obs, next_act)
            y = rew.unsqueeze(1) + 0.99 * (1 - done).unsqueeze(1) * torch.minimum(tq1, tq2)
        q1, q2 = ref.critic(obs, act)
        loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        ref.critic_opt.zero_grad()
        loss.backward()
        assert float(out["critic_loss"]) == pytest.approx(float(loss.detach()), rel=1e-5)
        for mine, theirs in zip(agent.critic.parameters(), ref.critic.parameters()):
            assert torch.allclose(mine.grad, theirs.grad, rtol=1e-4, atol=1e-6), (step, mine.grad, theirs.grad)
        ref.critic_opt.step()
        actor_loss = -ref.critic.q1(obs, ref.actor(obs)).mean()
        ref.actor_opt.zero_grad()
        actor_loss.backward(inputs=list(ref.actor.parameters()))
        assert float(out["actor_loss"]) == pytest.approx(float(actor_loss.detach()), rel=1e-5)
        for mine, theirs in zip(agent.actor.parameters(), ref.actor.parameters()):
            assert torch.allclose(mine.grad, theirs.grad, rtol=1e-4, atol=1e-6), (step, mine.grad, theirs.grad)
        ref.actor_opt.step()
        with torch.no_grad():
            for t, src in zip(list(ref.actor_target.parameters()) + list(ref.critic_target.parameters()),
                              list(ref.actor.parameters()) + list(ref.critic.parameters())):
                t.mul_(1 - cfg.tau).add_(cfg.tau * src)
        for m_a, m_r in ((agent.actor, ref.actor), (agent.critic, ref.critic), (agent.actor_target, ref.actor_target),
                         (agent.critic_target, ref.critic_target)):
            for x, y_ in zip(m_a.parameters(), m_r.parameters()):
                assert torch.allclose(x, y_, atol=1e-6), step


def test_soft_update_is_tau_theta_plus_one_minus_tau_target():
    # The primitive on a known pair: target 1, source 3, tau 0.005 -> 0.005*3 + 0.995*1 = 1.01.
    t, s = [torch.tensor([1.0])], [torch.tensor([3.0])]
    torch._foreach_lerp_(t, s, 0.005)
    assert t[0].item() == pytest.approx(1.01, abs=1e-7)

    # In TD3: targets set to 1 before a policy step must end at tau*theta_new + (1 - tau)*1.
    agent = TD3(3, 2, 1.0, TD3Config(hidden=(8, 8)), seed=2)
    g = torch.Generator().manual_seed(0)
    agent.update(*_batch(g))
    with torch.no_grad():
        for p in list(agent.actor_target.parameters()) + list(agent.critic_target.parameters()):
            p.fill_(1.0)
    agent.update(*_batch(g))
    for src, tgt in ((agent.actor, agent.actor_target), (agent.critic, agent.critic_target)):
        for p, tp in zip(src.parameters(), tgt.parameters()):
            torch.testing.assert_close(tp, 0.005 * p.detach() + 0.995, rtol=0, atol=1e-6)
    assert all(not p.requires_grad for p in agent.actor_target.parameters())
    assert all(not p.requires_grad for p in agent.critic_target.parameters())


def _trained(updates: int = 3):
    """(cfg, an obs-3 act-2 TD3 of seed 3 after `updates` updates, the batch generator that fed them)."""
    cfg = TD3Config(hidden=(8, 8))
    agent = TD3(3, 2, 1.0, cfg, seed=3)
    g = torch.Generator().manual_seed(0)
    for _ in range(updates):
        agent.update(*_batch(g))
    return cfg, agent, g


def test_state_dict_round_trip_then_identical_updates():
    cfg, a, g = _trained()
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = TD3(3, 2, 1.0, cfg, seed=99)
    b.load_state_dict(torch.load(buf, weights_only=True))
    assert b.total_updates == 3
    for _ in range(3):
        batch = _batch(g)
        la, lb = a.update(*batch), b.update(*batch)
        assert torch.equal(la["critic_loss"], lb["critic_loss"])
    for name in ("actor", "actor_target", "critic", "critic_target"):
        assert _same(_params(getattr(a, name)), _params(getattr(b, name))), name
    assert torch.equal(a.generator.get_state(), b.generator.get_state())

    with pytest.raises(ValueError, match="does not match"):
        TD3(4, 2, 1.0, cfg, seed=0).load_state_dict(a.state_dict())


def test_same_seed_same_parameters_and_global_rng_untouched():
    cfg = TD3Config(hidden=(8, 8))
    rng_before = torch.get_rng_state()
    agents = [TD3(3, 2, 1.0, cfg, seed=s) for s in (7, 7, 8)]
    for ag in agents:
        g = torch.Generator().manual_seed(0)
        for _ in range(4):
            ag.update(*_batch(g))
    assert torch.equal(rng_before, torch.get_rng_state())
    for name in ("actor", "actor_target", "critic", "critic_target"):
        assert _same(_params(getattr(agents[0], name)), _params(getattr(agents[1], name)))
    assert not _same(_params(agents[0].actor), _params(agents[2].actor))
    # The TD3 actor is exactly make_actor(seed): a population member built with the same seed matches it.
    assert _same(_params(make_actor(3, 2, 1.0, (8, 8), seed=8)), _params(TD3(3, 2, 1.0, cfg, seed=8).actor))


def test_shapes_and_actor_layout():
    actor = make_actor(11, 3, 2.0, (256, 256), seed=0)
    assert isinstance(actor, Actor)
    assert [type(m) for m in actor.net] == [nn.Linear, nn.ReLU, nn.Linear, nn.ReLU, nn.Linear]
    out = actor(torch.randn(5, 11) * 100)
    assert out.shape == (5, 3) and out.abs().max() <= 2.0
    critic = Critic(11, 3, (256, 256))
    q1, q2 = critic(torch.randn(5, 11), torch.randn(5, 3))
    assert q1.shape == (5, 1) and q2.shape == (5, 1)
    o, a = torch.randn(4, 11), torch.randn(4, 3)
    assert torch.allclose(critic.q1(o, a), critic(o, a)[0], rtol=1e-5, atol=1e-6)
    sa = torch.cat((o, a), 1).double().numpy()
    for q in (0, 1):  # each ensemble member is the MLP its layers() describe
        assert np.allclose(critic(o, a)[q].detach().numpy(), _numpy_mlp(critic.layers(q), sa), rtol=1e-5, atol=1e-5)


def test_the_ensemble_critic_starts_as_two_default_mlps_drawn_from_the_seed():
    # the same initial weights as the two-network critic of earlier versions: Q1's MLP drawn first, then Q2's
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(5)
        nets = [mlp(7, 1, (8, 8)), mlp(7, 1, (8, 8))]
    critic = make_critic(4, 3, (8, 8), seed=5)
    for q, net in enumerate(nets):
        lins = [m for m in net if isinstance(m, nn.Linear)]
        for (w, b), lin in zip(critic.layers(q), lins):
            assert torch.equal(w, lin.weight) and torch.equal(b, lin.bias)


def _twin_layout(agent: TD3) -> dict:
    """`agent`'s state in the two-network critic layout of checkpoints before 2026-12-17 (q1_net.<k>.weight ...,
    the critic's Adam moments per network and layer in that order), written out here independently."""
    d = agent.state_dict()
    n = len(agent.critic.weights)
    for key, critic in (("critic", agent.critic), ("critic_target", agent.critic_target)):
        d[key] = {f"q{q + 1}_net.{2 * i}.{kind}": (w if kind == "weight" else b).detach().clone()
                  for q in (0, 1) for i, (w, b) in enumerate(critic.layers(q)) for kind in ("weight", "bias")}
    st = d["critic_opt"]["state"]  # ensemble order: weights.0 .. weights.n-1, biases.0 .. biases.n-1
    old = {}
    for q in (0, 1):
        for i in range(n):
            w, b = st[i], st[n + i]
            old[q * 2 * n + 2 * i] = {"step": w["step"].clone(), "exp_avg": w["exp_avg"][q].t().clone(),
                                      "exp_avg_sq": w["exp_avg_sq"][q].t().clone()}
            old[q * 2 * n + 2 * i + 1] = {"step": b["step"].clone(), "exp_avg": b["exp_avg"][q, 0].clone(),
                                          "exp_avg_sq": b["exp_avg_sq"][q, 0].clone()}
    group = dict(d["critic_opt"]["param_groups"][0], params=list(range(4 * n)))
    d["critic_opt"] = {"state": old, "param_groups": [group]}
    return d


def test_a_checkpoint_of_the_two_network_critic_loads_and_continues_the_same():
    cfg, a, g = _trained()
    old = _twin_layout(a)
    assert "q1_net.4.bias" in old["critic"] and len(old["critic_opt"]["state"]) == 12
    b = TD3(3, 2, 1.0, cfg, seed=99)
    b.load_state_dict(old)
    for name in ("critic", "critic_target"):
        assert _same(_params(getattr(a, name)), _params(getattr(b, name))), name
    for sa, sb in zip(a.critic_opt.state, b.critic_opt.state):  # the same Adam moments and steps
        assert all(torch.equal(sa[k], sb[k]) for k in ("step", "exp_avg", "exp_avg_sq"))
    batch = _batch(g)
    assert torch.equal(a.update(*batch)["critic_loss"], b.update(*batch)["critic_loss"])
    for p, q in zip(_params(a.critic), _params(b.critic)):  # the fused kernel on new tensors: rounding may differ
        assert torch.allclose(p, q, rtol=0, atol=1e-8)
    fresh = TD3(3, 2, 1.0, cfg, seed=99)  # an update from moments of zero would not be that close
    fresh.load_state_dict({**old, "critic_opt": {"state": {}, "param_groups": old["critic_opt"]["param_groups"]}})
    fresh.update(*batch)
    assert not torch.allclose(_params(fresh.critic)[0], _params(b.critic)[0], rtol=0, atol=1e-6)


def test_update_rejects_column_rewards():
    agent = TD3(3, 2, 1.0, TD3Config(hidden=(8,)), seed=0)
    obs, act, rew, nxt, done = _batch(torch.Generator().manual_seed(0), B=4)
    with pytest.raises(ValueError, match=r"\(B,\)"):
        agent.update(obs, act, rew.unsqueeze(1), nxt, done.unsqueeze(1))
