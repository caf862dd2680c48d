"""Replay buffers and dynamic mixed sampling (serl_ros.core.buffers, paper eq. 24-25)."""

import io

import numpy as np
import pytest
import torch

from serl_ros.core.buffers import (Batch, ReplayBuffer, mixed_counts, mixing_ratio, sample_mixed,
                                   sample_union, sample_union_obs)


def _traj(values, obs_dim=1, act_dim=1):
    """n transitions whose every field carries the transition's value v (done = v mod 2)."""
    v = np.asarray(values, dtype=np.float32)
    return (np.repeat(v[:, None], obs_dim, 1), np.repeat(v[:, None], act_dim, 1) + 0.5, v * 10,
            np.repeat(v[:, None], obs_dim, 1) + 1, v % 2)


def _contents(rb):
    return rb.obs[:, 0].tolist(), rb.act[:, 0].tolist(), rb.rew.tolist(), rb.next_obs[:, 0].tolist(), rb.done.tolist()


# ---------------------------------------------------------------------- eq. 25 and eq. 24
def test_mixing_ratio_eq25():
    assert mixing_ratio(0.2, 0.25) == pytest.approx(0.15)  # 0.2 * (1 - 0.25)
    assert mixing_ratio(0.2, 0.0) == pytest.approx(0.2)
    assert mixing_ratio(0.2, 1.0) == 0.0
    assert mixing_ratio(0.2, 1.7) == 0.0  # t/T clipped to [0, 1]
    assert mixing_ratio(0.2, -0.3) == pytest.approx(0.2)


def test_mixed_counts_round_half_up():
    big = 10_000
    assert mixed_counts(0.15, 256, big, big) == (38, 218)  # 0.15 * 256 = 38.4 -> 38
    assert mixed_counts(mixing_ratio(0.2, 0.25), 256, big, big) == (38, 218)
    assert mixed_counts(0.125, 4, big, big) == (1, 3)  # 0.5 -> 1 (banker's rounding would give 0)
    assert mixed_counts(0.625, 4, big, big) == (3, 1)  # 2.5 -> 3 (banker's rounding would give 2)
    assert mixed_counts(0.0, 256, big, big) == (0, 256)
    assert mixed_counts(1.0, 256, big, big) == (256, 0)
    with pytest.raises(ValueError):
        mixed_counts(1.2, 256, big, big)


def test_mixed_counts_fallbacks():
    assert mixed_counts(0.15, 256, 300, 255) == (256, 0)  # RB_pop below a batch: all from RB_rl
    assert mixed_counts(0.15, 256, 255, 300) == (0, 256)  # RB_rl below a batch: all from RB_pop
    assert mixed_counts(0.15, 256, 256, 256) == (38, 218)  # exactly a batch each is enough
    with pytest.raises(ValueError, match="do not train"):
        mixed_counts(0.15, 256, 255, 255)


# ---------------------------------------------------------------------- ring insert
def test_wrap_around_insert_exact_contents():
    rb = ReplayBuffer(5, 1, 1)
    rb.add(*_traj([0, 1, 2]))
    assert (rb.size, rb.ptr) == (3, 3)
    rb.add(*_traj([3, 4, 5, 6]))  # 3, 4 fill slots 3, 4; 5, 6 overwrite slots 0, 1
    assert (rb.size, rb.ptr, len(rb)) == (5, 2, 5)
    obs, act, rew, nxt, done = _contents(rb)
    assert obs == [5, 6, 2, 3, 4]
    assert act == [5.5, 6.5, 2.5, 3.5, 4.5]
    assert rew == [50, 60, 20, 30, 40]
    assert nxt == [6, 7, 3, 4, 5]
    assert done == [1, 0, 0, 1, 0]


def test_insert_longer_than_capacity_keeps_the_last_capacity():
    rb = ReplayBuffer(4, 1, 1)
    rb.add(*_traj([100]))  # ptr = 1
    rb.add(*_traj([0, 1, 2, 3, 4, 5]))
    # one by one: 0->1, 1->2, 2->3, 3->0, 4->1, 5->2 ; ptr = (1 + 6) % 4 = 3
    assert (rb.size, rb.ptr) == (4, 3)
    assert _contents(rb)[0] == [3, 4, 5, 2]
    assert _contents(rb)[2] == [30, 40, 50, 20]


def test_rejected_add_leaves_buffer_unchanged():
    rb = ReplayBuffer(6, 2, 1)
    rb.add(*_traj([1, 2, 3], obs_dim=2))
    before = (rb.size, rb.ptr, _contents(rb))
    o, a, r, n, d = _traj([4, 5], obs_dim=2)
    r_bad = r.copy()
    r_bad[1] = np.nan
    with pytest.raises(ValueError, match="'rew'"):
        rb.add(o, a, r_bad, n, d)
    n_bad = n.copy()
    n_bad[0, 1] = np.inf
    with pytest.raises(ValueError, match="'next_obs'"):
        rb.add(o, a, r, n_bad, d)
    with pytest.raises(ValueError, match="'act'"):
        rb.add(o, np.zeros((2, 3)), r, n, d)  # act_dim 3 instead of 1
    with pytest.raises(ValueError, match="'done'"):
        rb.add(o, a, r, n, np.array([0.0, 0.5]))
    assert (rb.size, rb.ptr, _contents(rb)) == before
    rb.add(torch.as_tensor(o), torch.as_tensor(a), torch.as_tensor(r), torch.as_tensor(n), torch.as_tensor(d) > 0)
    assert rb.size == 5  # torch input (and bool done) accepted


# ---------------------------------------------------------------------- sampling
def test_sample_gather_and_sample_obs():
    rb = ReplayBuffer(10, 1, 1)
    rb.add(*_traj([0, 1, 2, 3]))
    g = torch.Generator().manual_seed(0)
    b = rb.sample(500, g)
    assert b.obs.shape == (500, 1) and b.act.shape == (500, 1) and b.rew.shape == (500,) and b.done.shape == (500,)
    assert set(b.obs[:, 0].tolist()) == {0, 1, 2, 3}  # only filled rows, all of them reached
    assert torch.equal(b.rew, b.obs[:, 0] * 10)  # fields stay aligned
    assert rb.gather(torch.tensor([2, 0])).obs[:, 0].tolist() == [2, 0]
    assert rb.sample_obs(8, g)[:, 0].tolist() == [0, 1, 2, 3]  # fewer than asked: all, in storage order
    s = rb.sample_obs(3, g)[:, 0].tolist()
    assert len(s) == 3 and len(set(s)) == 3  # without replacement
    with pytest.raises(ValueError):
        ReplayBuffer(3, 1, 1).sample(1, g)


def _marked(n, mark, capacity=None):
    rb = ReplayBuffer(capacity or n, 1, 1)
    rb.add(np.full((n, 1), mark), np.zeros((n, 1)), np.full(n, mark), np.zeros((n, 1)), np.zeros(n))
    return rb


def test_sample_mixed_counts_and_sources():
    rb_rl, rb_pop = _marked(300, 1.0), _marked(300, -1.0)
    g = torch.Generator().manual_seed(0)
    b, n_rl = sample_mixed(rb_rl, rb_pop, 256, 0.15, g)
    assert n_rl == 38 and len(b) == 256
    assert b.rew[:38].eq(1).all() and b.rew[38:].eq(-1).all()
    b, n_rl = sample_mixed(rb_rl, _marked(100, -1.0), 256, 0.15, g)  # RB_pop too small: all RB_rl
    assert n_rl == 256 and b.rew.eq(1).all()


def test_a_mixed_batch_is_each_buffers_draws_in_order():
    """sample_mixed gathers both buffers' rows at once (one row per transition): the same transitions, every
    field aligned, as drawing from each buffer with sample() (one generator, RB_rl first) and concatenating."""
    def filled(n, base):
        rb = ReplayBuffer(n, 2, 1)
        i = torch.arange(n, dtype=torch.float32) + base
        rb.add(torch.stack([i, -i], 1), (i % 7)[:, None], i * 10, torch.stack([i + 0.5, i], 1), i % 2)
        return rb

    rb_rl, rb_pop = filled(50, 0), filled(80, 1000)
    b, n_rl = sample_mixed(rb_rl, rb_pop, 32, 0.25, torch.Generator().manual_seed(5))
    g = torch.Generator().manual_seed(5)
    ref = Batch.cat(rb_rl.sample(n_rl, g), rb_pop.sample(32 - n_rl, g))
    assert n_rl == 8
    for f in ("obs", "act", "rew", "next_obs", "done"):
        assert torch.equal(getattr(b, f), getattr(ref, f)), f
    i = b.obs[:, 0]
    assert torch.equal(b.obs[:, 1], -i) and torch.equal(b.act[:, 0], i % 7) and torch.equal(b.rew, i * 10)
    assert torch.equal(b.next_obs, torch.stack([i + 0.5, i], 1)) and torch.equal(b.done, i % 2)
    assert (i[:8] < 1000).all() and (i[8:] >= 1000).all()


def test_sample_union_proportional_and_empty_sides():
    rb_rl, rb_pop = _marked(1000, 1.0), _marked(3000, -1.0)
    g = torch.Generator().manual_seed(0)
    total = 0
    for _ in range(40):
        b, n_rl = sample_union(rb_rl, rb_pop, 256, g)
        assert int(b.rew.eq(1).sum()) == n_rl and b.rew[:n_rl].eq(1).all()
        total += n_rl
    assert abs(total / (40 * 256) - 0.25) < 0.02  # 1000 / 4000; std of the mean ~0.003
    empty = ReplayBuffer(10, 1, 1)
    assert sample_union(empty, rb_pop, 64, g)[1] == 0
    b, n = sample_union(rb_rl, empty, 64, g)
    assert n == 64 and b.rew.eq(1).all()
    with pytest.raises(ValueError):
        sample_union(empty, ReplayBuffer(10, 1, 1), 64, g)


def test_sample_union_with_one_side_empty_takes_the_one_draw_over_the_other():
    """With one buffer empty the batch is the other's rows at the union's one randint, in its order: what the
    general split gives (its shortcut must not change a TD3 run), for sample_union and sample_union_obs."""
    rb, empty = ReplayBuffer(500, 1, 1), ReplayBuffer(10, 1, 1)
    rb.add(*_traj(range(500)))  # every row its own
    for rl, pop in ((rb, empty), (empty, rb)):
        for draw in (sample_union, sample_union_obs):
            g, ref = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
            out = draw(rl, pop, 96, g)
            idx = torch.randint(0, 500, (96,), generator=ref)
            obs = out if draw is sample_union_obs else out[0].obs
            assert torch.equal(obs, rb.obs[idx]), (rl is rb, draw.__name__)
            if draw is sample_union:
                assert out[1] == (96 if rl is rb else 0)
                assert torch.equal(out[0].rew, rb.rew[idx]) and torch.equal(out[0].next_obs, rb.next_obs[idx])
            assert torch.equal(g.get_state(), ref.get_state())  # one draw, nothing more


# ---------------------------------------------------------------------- save / load
def test_state_dict_round_trip_weights_only():
    for values in ([0, 1, 2], list(range(13))):  # partly filled, and wrapped
        rb = ReplayBuffer(5, 1, 1)
        rb.add(*_traj(values))
        buf = io.BytesIO()
        torch.save(rb.state_dict(), buf)
        buf.seek(0)
        rb2 = ReplayBuffer(5, 1, 1)
        rb2.load_state_dict(torch.load(buf, weights_only=True))
        assert (rb2.size, rb2.ptr, _contents(rb2)) == (rb.size, rb.ptr, _contents(rb))
        rb.add(*_traj([20, 21]))
        rb2.add(*_traj([20, 21]))
        assert _contents(rb2) == _contents(rb)
    with pytest.raises(ValueError, match="does not match"):
        ReplayBuffer(5, 2, 1).load_state_dict(rb.state_dict())
    bad = rb.state_dict()
    bad["rew"] = bad["rew"][:3]
    with pytest.raises(ValueError, match="'rew'"):
        ReplayBuffer(5, 1, 1).load_state_dict(bad)
