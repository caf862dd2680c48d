"""The PPO operator selector (serl_ros/core/ppo_selector.py) against eq. 19, eq. 20, GAE and PPO by hand."""

import copy
import io
import math

import numpy as np
import pytest
import torch

from serl_ros.core.ppo_selector import (
    GO,
    OPERATOR_NAMES,
    OPM,
    PPOConfig,
    PPOSelector,
    RunningMeanStd,
    compute_gae,
    gae_per_subpop,
    normalize_window,
    operator_reward,
    ppo_clip_objective,
)


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    # 6-64-32 nets: with other jobs on the 2 cores, a second intra-op thread only spins (measured 12.7 s vs
    # 1.7 s for the learning test under load; identical numbers either way).
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_operator_constants():
    assert (OPM, GO) == (0, 1)
    assert OPERATOR_NAMES[OPM] == "opm" and OPERATOR_NAMES[GO] == "go"


# ---- eq. 19 --------------------------------------------------------------------------------------------


def test_normalize_window_three_rows_by_hand():
    # columns: FB, FA, FBD, FAD, FB^pop, FA^pop; rows t-2, t-1, t
    h = np.array(
        [
            [10.0, 5.0, 0.0, 0.0, 20.0, 8.0],
            [30.0, 5.0, 20.0, 0.0, 20.0, 6.0],
            [25.0, 5.0, -10.0, 0.0, 40.0, 6.5],
        ]
    )
    # FB:  min 10, max 30, x 25  -> 15/20 = 0.75
    # FA:  all 5                  -> equal -> 0.5
    # FBD: min -10, max 20, x -10 -> 0/30 = 0
    # FAD: all 0                  -> equal -> 0.5
    # FBp: min 20, max 40, x 40   -> 20/20 = 1
    # FAp: min 6, max 8, x 6.5    -> 0.5/2 = 0.25
    np.testing.assert_allclose(normalize_window(h), [0.75, 0.5, 0.0, 0.5, 1.0, 0.25])


def test_normalize_window_two_rows_and_one_row():
    h = np.array([[30.0, 5.0, 20.0, 0.0, 20.0, 6.0], [25.0, 5.0, -10.0, 0.0, 40.0, 6.5]])
    # FB 30 -> 25: newest is the min -> 0; FA equal -> 0.5; FBD 20 -> -10 -> 0; FAD equal -> 0.5;
    # FBp 20 -> 40 -> 1; FAp 6 -> 6.5 -> 1
    np.testing.assert_allclose(normalize_window(h), [0.0, 0.5, 0.0, 0.5, 1.0, 1.0])
    # one row: every feature's window is a single value -> all 0.5
    np.testing.assert_allclose(normalize_window(h[-1:]), [0.5] * 6)


def test_normalize_window_rejects_bad_shapes():
    with pytest.raises(ValueError):
        normalize_window(np.zeros((4, 6)))
    with pytest.raises(ValueError):
        normalize_window(np.zeros((0, 6)))
    with pytest.raises(ValueError):
        normalize_window(np.zeros((2, 5)))


def test_observe_builds_raw_features_and_window_by_hand():
    sel = PPOSelector(PPOConfig(), seed=0)
    # t0: sub [3,1,2] -> FB 3, FA 2, FBD = FAD = 0 (first); pop [3,1,2,0,-1] -> FBp 3, FAp 1
    s = sel.observe(0, np.array([3.0, 1.0, 2.0]), np.array([3.0, 1.0, 2.0, 0.0, -1.0]))
    np.testing.assert_allclose(sel.history(0), [[3, 2, 0, 0, 3, 1]])
    np.testing.assert_allclose(s, [0.5] * 6)
    # t1: sub [5,1,3] -> FB 5, FA 3, FBD 2, FAD 1; pop [5,1,3,0,1] -> FBp 5, FAp 2; each newest is the max -> 1
    s = sel.observe(0, np.array([5.0, 1.0, 3.0]), np.array([5.0, 1.0, 3.0, 0.0, 1.0]))
    np.testing.assert_allclose(sel.history(0)[-1], [5, 3, 2, 1, 5, 2])
    np.testing.assert_allclose(s, [1.0] * 6)
    # t2: sub [4,4,4] -> FB 4, FA 4, FBD -1, FAD 1; pop [4,4,4,0,3] -> FBp 4, FAp 3
    # windows: FB [3,5,4] -> 0.5; FA [2,3,4] -> 1; FBD [0,2,-1] -> 0; FAD [0,1,1] -> 1; FBp [3,5,4] -> 0.5;
    # FAp [1,2,3] -> 1
    s = sel.observe(0, np.array([4.0, 4.0, 4.0]), np.array([4.0, 4.0, 4.0, 0.0, 3.0]))
    np.testing.assert_allclose(s, [0.5, 1.0, 0.0, 1.0, 0.5, 1.0])
    # t3: sub [4,2,0] -> FB 4, FA 2, FBD 0, FAD -2; pop [4,2,0,1,3] -> FBp 4, FAp 2; t0's row leaves the window
    # windows: FB [5,4,4] -> 0; FA [3,4,2] -> 0; FBD [2,-1,0] -> 1/3; FAD [1,1,-2] -> 0; FBp [5,4,4] -> 0;
    # FAp [2,3,2] -> 0
    s = sel.observe(0, np.array([4.0, 2.0, 0.0]), np.array([4.0, 2.0, 0.0, 1.0, 3.0]))
    assert sel.history(0).shape == (3, 6)
    np.testing.assert_allclose(s, [0.0, 0.0, 1.0 / 3.0, 0.0, 0.0, 0.0])
    # sub 1 has its own history
    assert sel.history(1).shape == (0, 6)


# ---- eq. 20 --------------------------------------------------------------------------------------------


def test_operator_reward_by_hand():
    assert operator_reward(100.0, 40.0, 0.5) == pytest.approx(100.0)  # 0.5*140 + 0.5*60 = 70 + 30
    assert operator_reward(100.0, 40.0, 0.0) == pytest.approx(70.0)  # 0.5*140 + 0
    assert operator_reward(100.0, 40.0, 1.0) == pytest.approx(130.0)  # 70 + 60
    assert operator_reward(-10.0, -30.0, 0.25) == pytest.approx(-15.0)  # 0.5*(-40) + 0.25*20 = -20 + 5
    # frames can overshoot the budget in the last iteration: t/T is clipped to 1
    assert operator_reward(100.0, 40.0, 1.02) == pytest.approx(130.0)


# ---- GAE -----------------------------------------------------------------------------------------------


def test_compute_gae_three_steps_by_hand():
    r = [1.0, 0.0, 2.0]
    v = [0.5, 1.0, 1.5]
    nv = [1.0, 1.5, 2.0]  # V(s'_k); the last one is the bootstrap
    gamma, lam = 0.9, 0.5  # gamma*lam = 0.45
    # deltas: d0 = 1 + 0.9*1.0 - 0.5 = 1.4 ; d1 = 0 + 0.9*1.5 - 1.0 = 0.35 ; d2 = 2 + 0.9*2.0 - 1.5 = 2.3
    # A2 = 2.3 ; A1 = 0.35 + 0.45*2.3 = 1.385 ; A0 = 1.4 + 0.45*1.385 = 2.02325
    # returns = A + V: 2.52325, 2.385, 3.8
    adv, ret = compute_gae(r, v, nv, gamma, lam)
    np.testing.assert_allclose(adv, [2.02325, 1.385, 2.3])
    np.testing.assert_allclose(ret, [2.52325, 2.385, 3.8])


def test_gae_per_subpop_keeps_sequences_apart():
    rng = np.random.default_rng(1)
    subs = np.array([0, 1, 0, 1, 1, 0])
    r, v, nv = rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)
    adv, ret = gae_per_subpop(subs, r, v, nv, 0.99, 0.95)
    for sub in (0, 1):
        idx = np.flatnonzero(subs == sub)
        a, g = compute_gae(r[idx], v[idx], nv[idx], 0.99, 0.95)
        np.testing.assert_allclose(adv[idx], a)
        np.testing.assert_allclose(ret[idx], g)


# ---- PPO clipped surrogate -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "ratio, adv, expected",
    [
        (1.1, 2.0, 2.2),  # inside [0.8, 1.2]: ratio*A = 2.2
        (1.5, 2.0, 2.4),  # A > 0, ratio above 1.2: min(3.0, 1.2*2) = 2.4 (clipped)
        (0.5, 2.0, 1.0),  # A > 0, ratio below 0.8: min(1.0, 0.8*2 = 1.6) = 1.0 (pessimistic, unclipped)
        (0.9, -1.0, -0.9),  # inside: ratio*A = -0.9
        (1.5, -1.0, -1.5),  # A < 0, ratio above 1.2: min(-1.5, -1.2) = -1.5 (unclipped)
        (0.5, -1.0, -0.8),  # A < 0, ratio below 0.8: min(-0.5, -0.8) = -0.8 (clipped)
    ],
)
def test_ppo_clip_objective_by_hand(ratio, adv, expected):
    old = torch.tensor([math.log(0.4)])
    new = old + math.log(ratio)
    got = ppo_clip_objective(new, old, torch.tensor([adv]), 0.2)
    assert float(got) == pytest.approx(expected, rel=1e-5)


def test_ppo_clip_objective_is_the_batch_mean():
    ratios = torch.tensor([1.1, 1.5, 0.5, 0.9, 1.5, 0.5])
    adv = torch.tensor([2.0, 2.0, 2.0, -1.0, -1.0, -1.0])
    # (2.2 + 2.4 + 1.0 - 0.9 - 1.5 - 0.8) / 6 = 2.4 / 6 = 0.4
    got = ppo_clip_objective(torch.log(ratios), torch.zeros(6), adv, 0.2)
    assert float(got) == pytest.approx(0.4, rel=1e-5)


# ---- reward normalization ------------------------------------------------------------------------------


def test_running_mean_std_matches_numpy():
    rng = np.random.default_rng(2)
    xs = rng.normal(3000.0, 700.0, size=57)
    rms = RunningMeanStd()
    assert (rms.mean, rms.var) == (0.0, 1.0)
    for x in xs[:20]:
        rms.update(float(x))
    rms.update(xs[20:])
    assert rms.count == 57
    assert rms.mean == pytest.approx(np.mean(xs), rel=1e-12)
    assert rms.var == pytest.approx(np.var(xs), rel=1e-10)
    other = RunningMeanStd()
    other.load_state_dict(rms.state_dict())
    assert (other.count, other.mean, other.var) == (rms.count, rms.mean, rms.var)


def _drive_one_sub(sel, rewards):
    """sub 0 only: observe, reward (from the 2nd iteration on), act; a fixed, varied fitness stream."""
    for t, raw in enumerate([None] + list(rewards)):
        s = sel.observe(0, np.array([t % 3, 1.0, 2.0 * (t % 2)]), np.array([3.0, t % 4, 0.0, 1.0]))
        if raw is not None:
            sel.reward(0, raw, s)
        sel.act(0, s)


def test_rewards_are_normalized_with_running_stats():
    sel = PPOSelector(PPOConfig(), seed=0)
    _drive_one_sub(sel, [1000.0, 3000.0, 2000.0])
    got = [tr["reward"] for tr in sel.state_dict()["buffer"]]
    # 1st: mean 1000, var 0 -> 0 ; 2nd: mean 2000, var 1e6 -> (3000-2000)/1000 = 1
    # 3rd: mean 2000, var (1e6 + 1e6 + 0)/3 -> 0
    np.testing.assert_allclose(got, [0.0, 1.0, 0.0], atol=1e-9)
    raw = [tr["raw_reward"] for tr in sel.state_dict()["buffer"]]
    assert raw == [1000.0, 3000.0, 2000.0]


def test_normalized_reward_is_clipped():
    sel = PPOSelector(PPOConfig(), seed=0)
    _drive_one_sub(sel, [0.0] * 10 + [1e6])
    # n zeros then 1e6: mean 1e6/(n+1), std 1e6*sqrt(n)/(n+1), z = (1e6 - mean)/std = sqrt(n).
    # n = 10: z = sqrt(10) = 3.16, inside the clip; n = 200: z = sqrt(200) = 14.1 -> clipped to 10
    assert sel.state_dict()["buffer"][-1]["reward"] == pytest.approx(math.sqrt(10.0))
    sel = PPOSelector(PPOConfig(steps_per_update=1000), seed=0)
    _drive_one_sub(sel, [0.0] * 200 + [1e6])
    assert sel.state_dict()["buffer"][-1]["reward"] == pytest.approx(10.0)


# ---- the protocol --------------------------------------------------------------------------------------


def _fitness(rng, n_pop=10):
    pop = 100.0 + 10.0 * rng.normal(size=n_pop)
    order = np.sort(pop)[::-1]
    return order[: n_pop // 2], order[n_pop // 2 :], pop


def test_update_triggers_after_exactly_steps_per_update_transitions():
    sel = PPOSelector(PPOConfig(), seed=3)
    rng = np.random.default_rng(3)
    completed = 0
    for t in range(12):
        subs = _fitness(rng)
        for i in range(2):
            s = sel.observe(i, subs[i], subs[2])
            before = sel.n_buffered
            sel.reward(i, 50.0 * t + i, s)
            if t == 0:
                assert sel.n_buffered == before == 0  # nothing pending yet: reward() is a no-op
            else:
                completed += 1
                if completed < 20:
                    assert (sel.n_updates, sel.n_buffered) == (0, completed)
                elif completed == 20:
                    assert (sel.n_updates, sel.n_buffered) == (1, 0)
                    assert set(sel.last_update_stats) >= {"policy_loss", "value_loss", "approx_kl"}
            sel.act(i, s)
    assert completed == 22 and sel.n_updates == 1 and sel.n_buffered == 2


def test_act_requires_the_pending_transition_closed():
    sel = PPOSelector(PPOConfig(), seed=0)
    s = sel.observe(0, np.array([1.0, 2.0]), np.array([1.0, 2.0, 3.0]))
    assert np.isnan(sel.last_probs(0)).all()
    sel.act(0, s)
    p = sel.last_probs(0)
    assert p.shape == (2,) and p.sum() == pytest.approx(1.0)
    assert abs(p[GO] - 0.5) < 0.05  # small policy head: both operators start near 0.5
    with pytest.raises(RuntimeError):
        sel.act(0, s)
    with pytest.raises(IndexError):
        sel.observe(2, np.array([1.0]), np.array([1.0]))


def test_construction_is_seeded_and_leaves_global_rng_alone():
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a = PPOSelector(PPOConfig(), seed=7)
    assert torch.equal(before, torch.get_rng_state())
    torch.manual_seed(999)
    b = PPOSelector(PPOConfig(), seed=7)
    c = PPOSelector(PPOConfig(), seed=8)
    for pa, pb, pc in zip(a.actor.parameters(), b.actor.parameters(), c.actor.parameters()):
        assert torch.equal(pa, pb)
        assert pa.dim() == 1 or not torch.equal(pa, pc)  # biases start at zero for every seed
    for pa, pb in zip(a.critic.parameters(), b.critic.parameters()):
        assert torch.equal(pa, pb)
    # acting and updating use the selector's generator, not the global one
    state = torch.get_rng_state()
    _Loop(a, seed=0).run(12)
    assert a.n_updates == 1
    assert torch.equal(state, torch.get_rng_state())
    # Table IV shapes: 6 -> 64 -> 32 -> 2 and 6 -> 64 -> 32 -> 1
    assert [tuple(p.shape) for p in a.actor.parameters()] == [(64, 6), (64,), (32, 64), (32,), (2, 32), (2,)]
    assert [tuple(p.shape) for p in a.critic.parameters()][-2:] == [(1, 32), (1,)]


class _Loop:
    """The lead loop's calling pattern, resumable: per iteration and sub, observe -> reward -> act.

    reward_fn(sub, action, rng) -> raw reward; default eq. 20 on the sub's individuals' next fitness.
    """

    def __init__(self, sel, seed, reward_fn=None):
        self.sel, self.rng, self.reward_fn = sel, np.random.default_rng(seed), reward_fn
        self.t = 0
        self.last_action = [None] * sel.n_subpops
        self.last_fit = [None] * sel.n_subpops
        self.actions = []

    def run(self, iterations, horizon=100):
        for _ in range(iterations):
            subs = _fitness(self.rng)
            for i in range(self.sel.n_subpops):
                s = self.sel.observe(i, subs[i], subs[2])
                if self.last_action[i] is not None:
                    if self.reward_fn is None:
                        f = self.last_fit[i]
                        raw = operator_reward(float(np.max(f)), float(np.mean(f)), self.t / horizon)
                    else:
                        raw = self.reward_fn(i, self.last_action[i], self.rng)
                    self.sel.reward(i, raw, s)
                self.last_action[i] = self.sel.act(i, s)
                self.last_fit[i] = subs[i] + self.rng.normal(size=len(subs[i]))
                self.actions.append(self.last_action[i])
            self.t += 1


def _flatten(x, prefix=""):
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            out.update(_flatten(v, f"{prefix}/{k}"))
        return out
    if isinstance(x, (list, tuple)):
        out = {f"{prefix}#type": type(x).__name__}
        for k, v in enumerate(x):
            out.update(_flatten(v, f"{prefix}[{k}]"))
        return out
    return {prefix: x}


def _assert_same(d1, d2):
    f1, f2 = _flatten(d1), _flatten(d2)
    assert f1.keys() == f2.keys()
    for k in f1:
        a, b = f1[k], f2[k]
        if isinstance(a, torch.Tensor):
            assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), k
        else:
            assert type(a) is type(b) and a == b, k


def test_state_dict_round_trip_continues_exactly():
    cfg = PPOConfig()
    a = PPOSelector(cfg, seed=11)
    loop_a = _Loop(a, seed=5)
    loop_a.run(13)  # 12 * 2 = 24 completed: one update done, 4 buffered, both subs pending
    assert (a.n_updates, a.n_buffered) == (1, 4)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    loaded = torch.load(buf, weights_only=True)
    b = PPOSelector(cfg, seed=999)  # a different seed: everything must come from the checkpoint
    b.load_state_dict(loaded)
    _assert_same(a.state_dict(), b.state_dict())
    loop_b = copy.deepcopy(loop_a)  # the loop's own state (its rng, last fitness), not the selector's
    loop_b.sel, loop_b.actions = b, []
    loop_a.actions = []
    loop_a.run(15)  # crosses the second update (at 40 completed)
    loop_b.run(15)
    assert a.n_updates == b.n_updates == 2
    assert len(loop_a.actions) == 30 and loop_a.actions == loop_b.actions
    _assert_same(a.state_dict(), b.state_dict())


def test_load_rejects_a_different_config():
    a = PPOSelector(PPOConfig(), seed=0)
    b = PPOSelector(PPOConfig(lr=1e-3), seed=0)
    with pytest.raises(ValueError):
        b.load_state_dict(a.state_dict())


@pytest.mark.parametrize("good", [GO, OPM])
def test_selector_learns_the_better_operator(good):
    # Toy loop: the operator `good` earns ~1000, the other ~0 (noise 50). 200 iterations = 400 transitions
    # = 19 PPO updates with Table IV's settings. P(good) starts near 0.5 and must end clearly higher.
    sel = PPOSelector(PPOConfig(), seed=0)

    def reward_fn(sub, action, rng):
        return (1000.0 if action == good else 0.0) + 50.0 * rng.normal()

    loop = _Loop(sel, seed=0, reward_fn=reward_fn)
    loop.run(1)
    start = np.mean([sel.last_probs(i)[good] for i in range(2)])
    loop.run(199)
    assert sel.n_updates == 19  # 199 * 2 = 398 completed transitions
    end = np.mean([sel.last_probs(i)[good] for i in range(2)])
    assert abs(start - 0.5) < 0.05
    assert end > 0.8, (start, end)
