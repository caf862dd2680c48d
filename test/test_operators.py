"""OPM (eq. 21-23) and the gradient optimization operator."""

import math

import pytest
import torch
from torch.func import functional_call, jacrev
from torch.nn.utils import parameters_to_vector

from serl_ros.core.operators import (
    gradient_optimize,
    opm_propose,
    opm_settle,
    opposite_alpha,
    safe_sensitivity,
    sensitivity,
)
from serl_ros.core.td3 import make_actor, make_critic


def _unit_actor():
    """obs 1 → hidden 1 → act 1 with w1 = 1, b1 = 0, w2 = 1, b2 = 0, max_action 1: μ(s) = tanh(relu(s))."""
    a = make_actor(1, 1, 1.0, (1,), seed=0)
    with torch.no_grad():
        lin = [m for m in a.net if isinstance(m, torch.nn.Linear)]
        lin[0].weight.fill_(1.0), lin[0].bias.fill_(0.0), lin[1].weight.fill_(1.0), lin[1].bias.fill_(0.0)
    return a


def test_sensitivity_by_hand():
    # states s = 1, 2: μ = tanh(s); 1 − tanh²(1) = 0.419974, 1 − tanh²(2) = 0.070651.
    # ∂Σμ/∂w2 = Σ (1−tanh²(s))·s = 0.419974 + 2·0.070651 = 0.561275 ; ∂Σμ/∂b2 = 0.419974 + 0.070651 = 0.490625
    # ∂Σμ/∂w1 = Σ (1−tanh²(s))·w2·s = 0.561275 ; ∂Σμ/∂b1 = Σ (1−tanh²(s))·w2 = 0.490625. A = 1 → s_e = |·|.
    s_e = sensitivity(_unit_actor(), torch.tensor([[1.0], [2.0]]))
    assert s_e.tolist() == pytest.approx([0.561275, 0.490625, 0.561275, 0.490625], abs=1e-5)


def test_sensitivity_equals_explicit_jacobian():
    actor = make_actor(5, 3, 2.0, (8, 6), seed=3)
    states = torch.randn(17, 5, generator=torch.Generator().manual_seed(1))
    names = [n for n, _ in actor.named_parameters()]
    params = {n: p.detach() for n, p in actor.named_parameters()}

    def summed_output(p):  # Σ_i μ_θ(s_i), shape (A,)
        return functional_call(actor, p, (states,)).sum(0)

    jac = jacrev(summed_output)(params)  # per parameter: (A, *shape)
    full = torch.cat([jac[n].reshape(3, -1) for n in names], dim=1)  # (A, P)
    expected = full.pow(2).sum(0).sqrt()
    torch.testing.assert_close(sensitivity(actor, states), expected, rtol=1e-5, atol=1e-7)


def test_safe_sensitivity_floor():
    s = safe_sensitivity(torch.tensor([0.0, 1e-4, 0.5]), 0.01)
    assert s.tolist() == pytest.approx([1.0, 0.01, 0.5])


def test_alpha_positive_returns_is_the_papers_ratio():
    assert opposite_alpha(60.0, 50.0, 1.5) == pytest.approx(1.2)  # θ_b worse: |60/50| = 1.2 > 1
    assert opposite_alpha(100.0, 50.0, 1.5) == 1.5  # |100/50| = 2 → capped at α_max
    assert opposite_alpha(50.0, 100.0, 1.5) == 0.5  # θ_b better: 0.5 < 1


def test_alpha_negative_returns_means_the_same():
    # worse after the basic step gives α > 1 with either sign: −50 after −1 is worse, |−50|/|−1| = 50 → 1.5
    assert opposite_alpha(-1.0, -50.0, 1.5) == 1.5
    assert opposite_alpha(-60.0, -72.0, 1.5) == pytest.approx(1.2)  # worse by the same 20 %: 72/60
    assert opposite_alpha(-100.0, -50.0, 1.5) == 0.5  # better: |−50|/|−100| = 0.5
    assert opposite_alpha(-50.0, -100.0, 1.5) == 1.5  # worse: 100/50 = 2 → capped


def test_alpha_sign_change_and_ties():
    assert opposite_alpha(30.0, -60.0, 1.5) == 1.5  # from positive to negative: worse → α_max
    assert opposite_alpha(30.0, 0.0, 1.5) == 1.5  # worse → α_max
    assert opposite_alpha(-20.0, 40.0, 1.5) == 0.0  # from negative to positive: better → 0 (θ_o = θ_b)
    assert opposite_alpha(0.0, 10.0, 1.5) == 0.0
    assert opposite_alpha(0.0, -10.0, 1.5) == 1.5
    assert opposite_alpha(7.0, 7.0, 1.5) == 1.0 and opposite_alpha(-7.0, -7.0, 1.5) == 1.0
    assert opposite_alpha(0.0, 0.0, 1.5) == 1.0
    assert opposite_alpha(100.0, 50.0, 0.8) == 0.8  # the cap applies to every case


def _trial(f_a=60.0, seed=7):
    actor = make_actor(3, 2, 1.0, (4,), seed=1)
    theta = parameters_to_vector(actor.parameters()).detach().clone()
    states = torch.randn(9, 3, generator=torch.Generator().manual_seed(2))
    return theta, opm_propose(actor, f_a, states, 0.01, 0.01, torch.Generator().manual_seed(seed)), states


def test_basic_mutation_step_is_x_over_sensitivity():
    theta, trial, states = _trial()
    x = torch.randn(theta.shape, generator=torch.Generator().manual_seed(7)) * 0.01  # x ~ N(0, σ² I), σ = 0.01
    s_e = safe_sensitivity(sensitivity(make_actor(3, 2, 1.0, (4,), seed=1), states), 0.01)  # at θ
    torch.testing.assert_close(trial.basic() - theta, x / s_e)  # eq. 22
    assert trial.f_a == 60.0


def test_opposite_mutation_and_settle_by_hand():
    # F_a = 60, F_b = 50: α = 1.2 → θ_o = θ_b − 1.2·x/s_e = θ − 0.2·x/s_e (eq. 23); F_o = 80 > 50 keeps θ_o.
    theta, trial, _ = _trial()
    alpha = opposite_alpha(trial.f_a, 50.0, 1.5)
    res = opm_settle(trial, 50.0, 80.0, alpha)
    assert res.kept == "opposite" and res.alpha == pytest.approx(1.2) and res.fitness == 80.0
    torch.testing.assert_close(res.params - theta, -0.2 * (trial.basic() - theta), rtol=1e-4, atol=1e-7)
    # F_o = 10 < 50 keeps θ_b with F_b; a tie keeps θ_b too
    for f_o in (10.0, 50.0):
        res = opm_settle(trial, 50.0, f_o, alpha)
        assert res.kept == "basic" and res.fitness == 50.0 and torch.equal(res.params, trial.basic())


def test_gradient_operator_raises_q_and_leaves_critic_alone():
    actor = make_actor(4, 2, 1.0, (16,), seed=0)
    critic = make_critic(4, 2, (16,), seed=1)
    before = [p.detach().clone() for p in critic.parameters()]
    g = torch.Generator().manual_seed(0)
    fixed = torch.randn(64, 4, generator=g)
    q0 = critic.q1(fixed, actor(fixed)).mean().item()
    (q_last,) = gradient_optimize([actor], critic, lambda n: fixed[:n], steps=50, lr=1e-2, batch=64)
    q1 = critic.q1(fixed, actor(fixed)).mean().item()
    assert q1 > q0 + 1e-3 and q0 < q_last < q1 + 1e-6  # the returned mean Q1 is the last step's (before it)
    for b, p in zip(before, critic.parameters()):
        assert torch.equal(b, p) and p.requires_grad and p.grad is None
    assert all(math.isnan(q) for q in gradient_optimize([actor], critic, lambda n: fixed[:n], steps=0, lr=1e-2, batch=8))


def test_gradient_operator_first_step_moves_every_weight_by_lr_uphill():
    """Worked by hand: Adam's first step is θ ← θ − lr·m̂/(√v̂ + ε) with m̂ = g and v̂ = g², i.e. −lr·sign(g)
    (to within ε/|g|). One GO step with lr = 0.01 therefore moves every actor parameter whose gradient is not
    tiny by exactly 0.01, in the direction that raises mean Q1: Δθ = +0.01·sign(∂ mean Q1/∂θ)."""
    actor = make_actor(3, 2, 2.0, (8,), seed=4)
    critic = make_critic(3, 2, (8,), seed=5)
    states = torch.randn(32, 3, generator=torch.Generator().manual_seed(6))
    theta = parameters_to_vector(actor.parameters()).detach().clone()
    grad = torch.autograd.grad(critic.q1(states, actor(states)).mean(), list(actor.parameters()))
    grad = torch.cat([x.reshape(-1) for x in grad])
    gradient_optimize([actor], critic, lambda n: states[:n], steps=1, lr=0.01, batch=32)
    delta = parameters_to_vector(actor.parameters()).detach() - theta
    big = grad.abs() > 1e-4  # where ε = 1e-8 is below 1e-4 of |g|
    assert big.sum() >= 40  # of the 50 parameters (3·8 + 8 + 8·2 + 2)
    torch.testing.assert_close(delta[big], 0.01 * grad[big].sign(), rtol=0, atol=1e-6)


def test_gradient_operator_steps_are_autograds():
    """GO writes its gradients out (no autograd). Five steps of it end where five steps done the plain way end:
    autograd on -mean Q1(s, actor(s)) through the modules' own forward passes, the same fused Adam, the same
    states (two hidden layers, max_action 1.5); the returned mean Q1 is the last step's."""
    import copy

    from serl_ros.core.adam import Adam

    critic = make_critic(5, 2, (16, 12), seed=1)
    actor = make_actor(5, 2, 1.5, (16, 12), seed=3)
    ref = copy.deepcopy(actor)
    draws = torch.randn(5, 32, 5, generator=torch.Generator().manual_seed(4))
    it = iter(draws)
    (q,) = gradient_optimize([actor], critic, lambda n: next(it)[:n], steps=5, lr=1e-2, batch=32)
    opt = Adam(ref.parameters(), lr=1e-2, fused=True)
    for s in draws:
        q_ref = critic.q1(s, ref(s)).mean()
        opt.zero_grad()
        (-q_ref).backward(inputs=list(ref.parameters()))
        opt.step()
    assert q == pytest.approx(float(q_ref.detach()), rel=1e-5)
    for p, t in zip(actor.parameters(), ref.parameters()):
        torch.testing.assert_close(p, t, rtol=1e-5, atol=1e-6)
    assert (parameters_to_vector(actor.parameters()) - parameters_to_vector(make_actor(5, 2, 1.5, (16, 12), seed=3).parameters())).abs().max() > 1e-2


def test_gradient_operator_on_k_actors_at_once_is_each_on_its_own_rows():
    """GO on K actors stacked into one ensemble: actor k takes rows k·B ... (k+1)·B − 1 of each step's draw and
    ends where GO on it alone, fed those rows, ends (to float rounding); K = 1 draws as one actor does."""
    critic = make_critic(5, 2, (16, 16), seed=1)
    pool = torch.randn(500, 5, generator=torch.Generator().manual_seed(2))
    idx = torch.randint(0, 500, (20, 3 * 8), generator=torch.Generator().manual_seed(3))
    together = [make_actor(5, 2, 1.5, (16, 16), seed=10 + j) for j in range(3)]
    alone = [make_actor(5, 2, 1.5, (16, 16), seed=10 + j) for j in range(3)]
    steps = iter(idx)
    q_together = gradient_optimize(together, critic, lambda n: pool[next(steps)], steps=20, lr=1e-2, batch=8)
    assert len(q_together) == 3
    for j, actor in enumerate(alone):
        rows = iter(idx[:, j * 8:(j + 1) * 8])
        (q,) = gradient_optimize([actor], critic, lambda n: pool[next(rows)], steps=20, lr=1e-2, batch=8)
        assert q == pytest.approx(q_together[j], rel=1e-5)
        for p, t in zip(actor.parameters(), together[j].parameters()):
            torch.testing.assert_close(p, t, rtol=1e-5, atol=1e-6)
    # the actors did move, and differently: each its own gradient
    moved = [parameters_to_vector(a.parameters()) - parameters_to_vector(make_actor(5, 2, 1.5, (16, 16), seed=10 + j).parameters())
             for j, a in enumerate(together)]
    assert all(m.abs().max() > 1e-3 for m in moved) and not torch.allclose(moved[0], moved[1])
    asked = []
    gradient_optimize([make_actor(5, 2, 1.5, (16, 16), seed=0)], critic, lambda n: (asked.append(n), pool[:n])[1], 2, 1e-2, 8)
    assert asked == [8, 8]




def test_member_bmm_is_bmm_with_the_remainder_as_plain_products():
    """member_bmm (GO's stacked products) gives torch.bmm's and torch.baddbmm's numbers for every K, on 2
    threads too, where K = 3 and 5 take the split path (the last member as a plain product), and for the
    transposed views GO hands it."""
    from serl_ros.core.operators import member_bmm

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        g = torch.Generator().manual_seed(0)
        for k in range(1, 6):
            x, w, b = torch.randn(k, 7, 5, generator=g), torch.randn(k, 5, 4, generator=g), torch.randn(k, 1, 4, generator=g)
            torch.testing.assert_close(member_bmm(x, w), torch.bmm(x, w))
            torch.testing.assert_close(member_bmm(x, w, b), torch.baddbmm(b, x, w))
            wt = torch.randn(k, 4, 5, generator=g).transpose(1, 2)  # the output layer as GO holds it
            torch.testing.assert_close(member_bmm(x, wt, b), torch.baddbmm(b, x, wt))
            y = torch.randn(k, 7, 3, generator=g)
            torch.testing.assert_close(member_bmm(x.transpose(1, 2), y), torch.bmm(x.transpose(1, 2), y))  # a weight gradient
    finally:
        torch.set_num_threads(before)
