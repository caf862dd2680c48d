"""Rollouts: the NumPy actor equals the torch actor, seeds are pure, `done` means terminated."""

import numpy as np
import torch

from serl_ros.core.envs import make_env
from serl_ros.core.rollout import EpisodeKind, NumpyPolicy, episode_seed, run_episode
from serl_ros.core.td3 import make_actor


def test_numpy_policy_matches_torch_actor():
    actor = make_actor(11, 3, 1.0, (64, 64), seed=0)
    obs = np.random.default_rng(0).normal(size=(20, 11)).astype(np.float32)
    with torch.no_grad():
        ref = actor(torch.from_numpy(obs)).numpy()
    pol = NumpyPolicy.from_actor(actor)
    got = np.stack([pol(o) for o in obs])
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)


def test_episode_seed_is_pure_and_distinct():
    a = episode_seed(1, EpisodeKind.EVALUATE, 5, 3, 0)
    assert a == episode_seed(1, EpisodeKind.EVALUATE, 5, 3, 0)
    others = {
        episode_seed(2, EpisodeKind.EVALUATE, 5, 3, 0),
        episode_seed(1, EpisodeKind.TEST, 5, 3, 0),
        episode_seed(1, EpisodeKind.EVALUATE, 6, 3, 0),
        episode_seed(1, EpisodeKind.EVALUATE, 5, 4, 0),
        episode_seed(1, EpisodeKind.EVALUATE, 5, 3, 1),
    }
    assert a not in others and len(others) == 5


def test_episode_is_a_function_of_policy_and_seed():
    env = make_env("Hopper-v5", max_episode_steps=40)
    pol = NumpyPolicy.from_actor(make_actor(11, 3, 1.0, (16,), seed=1))
    e1 = run_episode(env, pol, seed=11, expl_noise=0.1)
    e2 = run_episode(env, pol, seed=11, expl_noise=0.1)
    e3 = run_episode(env, pol, seed=12, expl_noise=0.1)
    assert np.array_equal(e1.obs, e2.obs) and e1.ret == e2.ret
    assert not np.array_equal(e1.obs, e3.obs)
    np.testing.assert_array_equal(e1.obs[1:], e1.next_obs[:-1])
    assert np.all(np.abs(e1.act) <= 1.0)


def test_truncation_is_not_done_and_termination_is():
    env = make_env("Hopper-v5", max_episode_steps=5)
    zero = NumpyPolicy([(np.zeros((3, 11), np.float32), np.zeros(3, np.float32))], 1.0)
    ep = run_episode(env, zero, seed=0)
    assert ep.length == 5 and ep.truncated and not ep.done.any()
    # a policy that always pushes hard makes Hopper fall: the last step is terminated, the others are not
    env = make_env("Hopper-v5", max_episode_steps=1000)
    push = NumpyPolicy([(np.zeros((3, 11), np.float32), np.full(3, 5.0, np.float32))], 1.0)
    ep = run_episode(env, push, seed=0)
    assert not ep.truncated and ep.done[-1] == 1.0 and not ep.done[:-1].any()
