"""Tests for the environment factory (serl_ros.core.envs), with real envs only.

Small custom envs are registered here (not mocked) to cover action/observation
shapes that no bundled gymnasium env has, such as an asymmetric action Box.
"""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from serl_ros.core.envs import (
    PAPER_ENVS,
    EnvInfo,
    EnvSpecError,
    check_env_id,
    env_info,
    make_env,
)


class _BoxProbeEnv(gym.Env):
    """Tiny env that records the raw action it receives, so rescaling is observable."""

    def __init__(
        self,
        low: list[float],
        high: list[float],
        obs_space: spaces.Space | None = None,
    ) -> None:
        self.action_space = spaces.Box(np.array(low, np.float32), np.array(high, np.float32))
        self.observation_space = obs_space or spaces.Box(-1.0, 1.0, shape=(2, 3), dtype=np.float64)
        self.last_action: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray):
        self.last_action = np.asarray(action, dtype=np.float64).copy()
        return self.observation_space.sample(), 0.0, False, False, {}


def _register(env_id: str, **kwargs: Any) -> None:
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point=_BoxProbeEnv, kwargs=kwargs, disable_env_checker=True)


_register("serl_ros_test/Asymmetric-v0", low=[0.0, -2.0], high=[1.0, 4.0])
_register("serl_ros_test/NonUniform-v0", low=[-1.0, -2.0], high=[1.0, 2.0])
_register(
    "serl_ros_test/DictObs-v0",
    low=[-1.0],
    high=[1.0],
    obs_space=spaces.Dict(
        {"a": spaces.Box(-1.0, 1.0, (3,), np.float64), "b": spaces.Box(0.0, 1.0, (2, 2), np.float64)}
    ),
)
_register("serl_ros_test/DiscreteObs-v0", low=[-1.0], high=[1.0], obs_space=spaces.Discrete(4))


def _assert_flat_f32(env: gym.Env, obs: np.ndarray, obs_dim: int) -> None:
    assert env.observation_space.shape == (obs_dim,)
    assert env.observation_space.dtype == np.float32
    assert obs.shape == (obs_dim,) and obs.dtype == np.float32


@pytest.mark.parametrize(
    ("env_id", "obs_dim", "act_dim"),
    [("Hopper-v5", 11, 3), ("HalfCheetah-v4", 17, 6)],
)
def test_mujoco_shapes_and_dtypes(env_id: str, obs_dim: int, act_dim: int) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = make_env(env_id)
    # -v4 is a deliberate choice: no "out of date" nag.
    assert not any("out of date" in str(w.message) for w in caught)
    info = env_info(env)
    assert info == EnvInfo(
        obs_dim=obs_dim,
        act_dim=act_dim,
        max_action=1.0,
        max_episode_steps=1000,
        env_id=env_id,
        is_antmaze=False,
    )
    obs, _ = env.reset(seed=0)
    _assert_flat_f32(env, obs, obs_dim)
    assert env.action_space.shape == (act_dim,)
    assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)
    obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    _assert_flat_f32(env, obs, obs_dim)
    assert isinstance(float(reward), float)
    assert isinstance(terminated, bool) and isinstance(truncated, bool)
    env.close()


def test_step_results_pass_through_unchanged() -> None:
    """Same seed and actions as a raw gym.make env: identical rewards and termination flags."""
    ours, raw = make_env("Hopper-v5"), gym.make("Hopper-v5")
    obs_a, _ = ours.reset(seed=3)
    obs_b, _ = raw.reset(seed=3)
    np.testing.assert_array_equal(obs_a, obs_b.astype(np.float32))
    rng = np.random.default_rng(0)
    terminated = False
    for _ in range(300):
        action = rng.uniform(-1.0, 1.0, size=3).astype(np.float32)
        obs_a, r_a, term_a, trunc_a, _ = ours.step(action)
        obs_b, r_b, term_b, trunc_b, _ = raw.step(action)
        np.testing.assert_array_equal(obs_a, obs_b.astype(np.float32))
        assert (r_a, term_a, trunc_a) == (r_b, term_b, trunc_b)
        if term_a or trunc_a:
            terminated = term_a
            break
    assert terminated, "random actions should make Hopper fall within 300 steps"
    ours.close()
    raw.close()


def test_antmaze_umaze_obs_and_dense_reward() -> None:
    env = make_env("AntMaze_UMaze-v5")
    info = env_info(env)
    assert info.obs_dim == 105 + 2 and info.act_dim == 8 and info.max_action == 1.0
    assert info.is_antmaze and info.max_episode_steps == 700
    base = env.unwrapped
    obs, _ = env.reset(seed=1)
    _assert_flat_f32(env, obs, 107)
    rng = np.random.default_rng(1)
    start_xy = base.ant_env.data.qpos[:2].copy()
    rewards = []
    for _ in range(40):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, size=8))
        # Independent of the reward code path: goal from the env, torso xy from
        # the MuJoCo state (root free joint).
        desired = np.array(base.goal, dtype=np.float64)
        achieved = np.array(base.ant_env.data.qpos[:2], dtype=np.float64)
        np.testing.assert_allclose(reward, np.exp(-np.linalg.norm(desired - achieved)), rtol=1e-12)
        # Flattened layout: observation (no torso xy) then desired goal.
        np.testing.assert_allclose(obs[-2:], desired.astype(np.float32))
        np.testing.assert_allclose(obs[:13], base.ant_env.data.qpos[2:].astype(np.float32))
        assert not terminated and not truncated  # continuing task, far from the limit
        rewards.append(float(reward))
    assert not np.allclose(base.ant_env.data.qpos[:2], start_xy), "the ant should have moved"
    assert all(0.0 < r < 1.0 for r in rewards), "dense reward, not sparse 0/1"
    assert len(set(rewards)) > 1
    env.close()


@pytest.mark.parametrize(
    ("env_id", "obs_dim", "steps"),
    [
        ("AntMaze_Medium-v5", 107, 1000),
        ("AntMaze_Large-v5", 107, 1000),
        ("AntMaze_UMaze-v4", 27 + 2, 700),
        ("AntMaze_UMazeDense-v5", 107, 700),
    ],
)
def test_antmaze_variants(env_id: str, obs_dim: int, steps: int) -> None:
    env = make_env(env_id)
    assert env.unwrapped.reward_type == "dense"
    info = env_info(env)
    assert (info.obs_dim, info.max_episode_steps, info.is_antmaze) == (obs_dim, steps, True)
    obs, _ = env.reset(seed=0)
    _assert_flat_f32(env, obs, obs_dim)
    env.close()


def test_paper_envs_are_valid_ids() -> None:
    assert set(PAPER_ENVS.values()) >= {"HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5"}
    for env_id in PAPER_ENVS.values():
        check_env_id(env_id)
        check_env_id(env_id.replace("-v5", "-v4"))


def test_unknown_id_error_lists_paper_envs_and_close_matches() -> None:
    for call in (make_env, check_env_id):
        with pytest.raises(EnvSpecError) as exc_info:
            call("Hoper-v5")
        message = str(exc_info.value)
        assert isinstance(exc_info.value, ValueError)
        assert "'Hoper-v5'" in message
        for env_id in PAPER_ENVS.values():
            assert env_id in message
        assert "Did you mean" in message and "Hopper-v5" in message
    # Unversioned names and short names are refused, with the paper id suggested.
    with pytest.raises(EnvSpecError, match="Did you mean: HalfCheetah-v5"):
        make_env("HalfCheetah")
    with pytest.raises(EnvSpecError, match="AntMaze_UMaze-v5"):
        make_env("AntMaze-UMaze-v5")
    with pytest.raises(EnvSpecError, match="namespace 'nowhere'"):
        check_env_id("nowhere/Thing-v0")


def test_discrete_action_space_is_refused() -> None:
    check_env_id("CartPole-v1")  # registered: the cheap check passes
    for call in (make_env, lambda i: check_env_id(i, probe=True)):
        with pytest.raises(EnvSpecError, match="continuous Box action space") as exc_info:
            call("CartPole-v1")
        assert "CartPole-v1" in str(exc_info.value) and "Discrete" in str(exc_info.value)


def test_asymmetric_box_is_rescaled_and_obs_flattened() -> None:
    env = make_env("serl_ros_test/Asymmetric-v0")
    assert env.action_space.shape == (2,)
    np.testing.assert_array_equal(env.action_space.low, [-1.0, -1.0])
    np.testing.assert_array_equal(env.action_space.high, [1.0, 1.0])
    info = env_info(env)
    assert (info.obs_dim, info.act_dim, info.max_action, info.max_episode_steps) == (6, 2, 1.0, None)
    obs, _ = env.reset(seed=0)
    _assert_flat_f32(env, obs, 6)
    base = env.unwrapped
    env.step(np.array([-1.0, -1.0], np.float32))
    np.testing.assert_allclose(base.last_action, [0.0, -2.0], atol=1e-6)
    env.step(np.array([1.0, 1.0], np.float32))
    np.testing.assert_allclose(base.last_action, [1.0, 4.0], atol=1e-6)
    env.step(np.array([0.0, 0.0], np.float32))
    np.testing.assert_allclose(base.last_action, [0.5, 1.0], atol=1e-6)
    env.close()


def test_nonuniform_box_is_rescaled_but_uniform_box_is_kept() -> None:
    env = make_env("serl_ros_test/NonUniform-v0")
    assert env_info(env).max_action == 1.0
    env.reset(seed=0)
    env.step(np.array([1.0, -1.0], np.float32))
    np.testing.assert_allclose(env.unwrapped.last_action, [1.0, -2.0], atol=1e-6)
    # Symmetric and uniform: left as is, max_action carries the scale.
    assert env_info(make_env("Pendulum-v1")).max_action == 2.0
    assert env_info(make_env("InvertedPendulum-v5")).max_action == 3.0
    # A raw asymmetric env is not in make_env's shape.
    with pytest.raises(EnvSpecError, match="make_env"):
        env_info(gym.make("serl_ros_test/Asymmetric-v0"))


def test_observation_flattening_and_refusal() -> None:
    env = make_env("serl_ros_test/DictObs-v0")
    obs, _ = env.reset(seed=0)
    _assert_flat_f32(env, obs, 3 + 4)
    with pytest.raises(EnvSpecError, match="observation space"):
        make_env("serl_ros_test/DiscreteObs-v0")


def test_max_episode_steps_override_truncates() -> None:
    env = make_env("Pendulum-v1", max_episode_steps=5)  # Pendulum never terminates
    assert env_info(env).max_episode_steps == 5
    env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]

    maze = make_env("AntMaze_UMaze-v5", max_episode_steps=3)
    assert env_info(maze).max_episode_steps == 3
    maze.reset(seed=0)
    truncs = [maze.step(maze.action_space.sample())[3] for _ in range(3)]
    assert truncs == [False, False, True]
    maze.close()


@pytest.mark.parametrize("bad", [0, -1, True, 2.5])
def test_max_episode_steps_must_be_positive_int(bad: Any) -> None:
    with pytest.raises(EnvSpecError, match="max_episode_steps"):
        make_env("Pendulum-v1", max_episode_steps=bad)


def test_module_prefixed_id_and_no_mujoco_log(tmp_path: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """'module:id' imports the module first; MuJoCo compile warnings leave no MUJOCO_LOG.TXT."""
    monkeypatch.chdir(tmp_path)
    env = make_env("gymnasium.envs:HalfCheetah-v4")
    assert env_info(env).env_id == "HalfCheetah-v4"
    env.close()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    with pytest.raises(EnvSpecError, match="importing module"):
        check_env_id("no_such_module_xyz:Thing-v0")
