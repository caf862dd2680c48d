"""Environment factory for SERL-OS-EF.

Every environment the algorithm touches comes from :func:`make_env`, so the rest
of the core can assume one shape of problem: a flat float32 observation vector
and a bounded, symmetric continuous action box ``[-max_action, max_action]``
with a single scalar ``max_action`` (what the TD3-style actors scale their
``tanh`` output by). Anything that cannot be brought into that shape is refused
up front with an :class:`EnvSpecError` rather than failing deep inside training.

The paper's environments are the MuJoCo locomotion tasks (``-v5``, or ``-v4``
for comparison with older results) and the Ant-Maze navigation tasks from
gymnasium-robotics with a dense ``exp(-distance)`` reward and goal-conditioned
observations. Any other registered gymnasium id works too if it has a Box
action space.

This module is part of ``serl_ros.core`` and must never import rclpy.
"""

from __future__ import annotations

import contextlib
import difflib
import importlib
import logging
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "PAPER_ENVS",
    "EnvSpecError",
    "EnvInfo",
    "GoalConditionedObservation",
    "Float32Observation",
    "make_env",
    "env_info",
    "check_env_id",
]

#: The environments of the paper, short name -> default gymnasium id. The
#: ``-v4`` forms of each id are accepted as well.
PAPER_ENVS: dict[str, str] = {
    "HalfCheetah": "HalfCheetah-v5",
    "Hopper": "Hopper-v5",
    "Walker2d": "Walker2d-v5",
    "Ant": "Ant-v5",
    "AntMaze-UMaze": "AntMaze_UMaze-v5",
    "AntMaze-Medium": "AntMaze_Medium-v5",
    "AntMaze-Large": "AntMaze_Large-v5",
}

_LOG = logging.getLogger(__name__)

# Paper ids in their -v4 form: selecting one is deliberate, so gymnasium's
# "out of date, upgrade to v5" deprecation warning is silenced for them.
_PAPER_V4_IDS: frozenset[str] = frozenset(
    v.removesuffix("-v5") + "-v4" for v in PAPER_ENVS.values()
)

# Any AntMaze_* id (with or without the registered "Dense" suffix) is an
# Ant-Maze task, after an optional "module:" prefix.
_ANTMAZE_RE = re.compile(r"^AntMaze_")


class EnvSpecError(ValueError):
    """An environment id that cannot be used by SERL-OS-EF.

    A ``ValueError`` so config validation can treat it like any other bad
    value; the message always says what would work instead.
    """


@dataclass(frozen=True)
class EnvInfo:
    """What the learner needs to size networks and buffers for an env."""

    obs_dim: int
    act_dim: int
    max_action: float
    max_episode_steps: int | None
    env_id: str
    is_antmaze: bool


class Float32Observation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Casts observations (and the observation space) to float32.

    Networks and replay buffers are float32; casting once here keeps float64
    MuJoCo observations from silently promoting tensors downstream.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        if not isinstance(space, spaces.Box):
            raise TypeError(f"Float32Observation needs a Box observation space, got {space}")
        # Bounds beyond float32 range become +-inf, which is what they mean anyway.
        with np.errstate(over="ignore"):
            low = space.low.astype(np.float32)
            high = space.high.astype(np.float32)
        self.observation_space = spaces.Box(low=low, high=high, shape=space.shape, dtype=np.float32)

    def observation(self, observation: Any) -> np.ndarray:
        with np.errstate(over="ignore"):
            return np.asarray(observation, dtype=np.float32)


class GoalConditionedObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Flattens a GoalEnv Dict observation to ``observation ⊕ desired_goal``.

    The policy must see the goal to be goal-conditioned. ``achieved_goal`` is
    left out: for Ant-Maze it is the torso xy, which gymnasium-robotics keeps
    out of ``observation`` on purpose, and the dense reward is computed from it
    inside the env, so dropping it from the vector changes nothing there.
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        if not _is_goal_dict(space):
            raise TypeError(
                "GoalConditionedObservation needs a Dict observation space with Box "
                f"'observation' and 'desired_goal' keys, got {space}"
            )
        assert isinstance(space, spaces.Dict)
        obs_space, goal_space = space["observation"], space["desired_goal"]
        assert isinstance(obs_space, spaces.Box) and isinstance(goal_space, spaces.Box)
        with np.errstate(over="ignore"):
            low = np.concatenate([obs_space.low.ravel(), goal_space.low.ravel()]).astype(np.float32)
            high = np.concatenate([obs_space.high.ravel(), goal_space.high.ravel()]).astype(np.float32)
        self.observation_space = spaces.Box(low=low, high=high, dtype=np.float32)

    def observation(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate(
            [
                np.asarray(observation["observation"], dtype=np.float32).ravel(),
                np.asarray(observation["desired_goal"], dtype=np.float32).ravel(),
            ]
        )


def _is_goal_dict(space: spaces.Space) -> bool:
    return (
        isinstance(space, spaces.Dict)
        and isinstance(space.spaces.get("observation"), spaces.Box)
        and isinstance(space.spaces.get("desired_goal"), spaces.Box)
    )


def _split_module(env_id: str) -> tuple[str | None, str]:
    """Splits gymnasium's ``"module:EnvName-vN"`` form (module imported to register)."""
    if ":" in env_id:
        module, name = env_id.split(":", 1)
        return module, name
    return None, env_id


def _is_antmaze_name(name: str) -> bool:
    return bool(_ANTMAZE_RE.match(name))


def _register_robotics() -> None:
    """Imports gymnasium-robotics only when an Ant-Maze id is asked for (slow import)."""
    import gymnasium_robotics  # noqa: PLC0415  (lazy on purpose)

    gym.register_envs(gymnasium_robotics)


def _paper_env_list() -> str:
    return ", ".join(PAPER_ENVS.values())


def _unknown_id_error(env_id: str, name: str) -> EnvSpecError:
    """Builds the error for an id not in the registry, with close matches as a hint."""
    # An Ant-Maze-looking typo ("AntMaze-UMaze-v5") should be matched against
    # the robotics ids too.
    if "antmaze" in name.lower():
        try:
            _register_robotics()
        except ImportError:
            pass
    hints: list[str] = []
    if name in PAPER_ENVS:
        hints.append(PAPER_ENVS[name])
    # Paper ids first so they win ties; drop ids that can never be built here
    # (gymnasium keeps the mujoco-py v2/v3 ids registered as import errors).
    candidates = list(PAPER_ENVS.values()) + [
        k for k, spec in gym.registry.items() if _buildable_entry_point(spec.entry_point)
    ]
    for match in difflib.get_close_matches(name, candidates, n=5, cutoff=0.6):
        if match not in hints:
            hints.append(match)
    if hints:
        hint = f" Did you mean: {', '.join(hints)}?"
    else:
        hint = " Run `gymnasium.pprint_registry()` to see the registered ids."
    namespace = name.split("/", 1)[0] if "/" in name else None
    if namespace is not None and not any(k.startswith(namespace + "/") for k in gym.registry):
        hint += (
            f" No id in namespace {namespace!r} is registered: import the module that "
            "registers it first, or pass the id as 'module:id'."
        )
    return EnvSpecError(
        f"Unknown environment id {env_id!r}: it is not registered with gymnasium. "
        f"Paper environments: {_paper_env_list()} (and their -v4 forms). Any other "
        "registered gymnasium id with a continuous Box action space also works; "
        f"ids are used exactly as registered, version included.{hint}"
    )


def _buildable_entry_point(entry_point: Any) -> bool:
    return not (callable(entry_point) and getattr(entry_point, "__name__", "").startswith("_raise"))


def _resolve_spec(env_id: str) -> tuple[str, bool]:
    """Checks ``env_id`` is registered; returns (id to pass to gym.make, is_antmaze)."""
    if not isinstance(env_id, str) or not env_id.strip():
        raise EnvSpecError(
            f"Environment id must be a non-empty string, got {env_id!r}. "
            f"Paper environments: {_paper_env_list()}."
        )
    module, name = _split_module(env_id)
    if module is not None:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise EnvSpecError(
                f"Environment id {env_id!r}: importing module {module!r} to register "
                f"it failed ({exc})."
            ) from exc
    # The project's own environments (ids "serl_ros/...", e.g. serl_ros/MEMG-v0) register themselves
    # when their module is imported; import it here so such ids work without a "module:" prefix.
    if name.startswith("serl_ros/") and name not in gym.registry:
        importlib.import_module("serl_ros.core.memg")
    is_antmaze = _is_antmaze_name(name)
    if is_antmaze:
        try:
            _register_robotics()
        except ImportError as exc:
            raise EnvSpecError(
                f"Environment id {env_id!r} is an Ant-Maze task, which needs the "
                f"gymnasium-robotics package ({exc})."
            ) from exc
    if name not in gym.registry:
        raise _unknown_id_error(env_id, name)
    return name, is_antmaze


def check_env_id(env_id: str, *, probe: bool = False) -> None:
    """Validates an env id cheaply, for config validation before any training starts.

    By default only checks that the id is registered (importing gymnasium-robotics
    for ``AntMaze_*`` ids), so no MuJoCo model is loaded; the action space is
    only known once the env is built. With ``probe=True`` the env is also built
    through :func:`make_env` and closed, which additionally catches discrete or
    unbounded action spaces and unflattenable observations.

    Raises:
        EnvSpecError: the id is unknown or (with ``probe``) unusable.
    """
    _resolve_spec(env_id)
    if probe:
        make_env(env_id).close()


def _check_action_space(env_id: str, space: spaces.Space) -> None:
    if isinstance(space, (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)):
        raise EnvSpecError(
            f"Environment {env_id!r} has a discrete action space ({space}); SERL-OS-EF "
            "needs a continuous Box action space. "
            f"Paper environments: {_paper_env_list()}."
        )
    if not isinstance(space, spaces.Box):
        raise EnvSpecError(
            f"Environment {env_id!r} has action space {space}; SERL-OS-EF needs a "
            "continuous Box action space."
        )
    if len(space.shape) != 1:
        raise EnvSpecError(
            f"Environment {env_id!r} has a {len(space.shape)}-D action Box of shape "
            f"{space.shape}; SERL-OS-EF needs a 1-D continuous Box action space."
        )
    if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
        raise EnvSpecError(
            f"Environment {env_id!r} has an unbounded action Box ({space}); SERL-OS-EF "
            "needs finite action bounds to scale its tanh actors."
        )
    if not np.all(space.low < space.high):
        raise EnvSpecError(
            f"Environment {env_id!r} has an empty action range in {space}; every "
            "action component needs low < high."
        )


def _is_symmetric_uniform(space: spaces.Box) -> bool:
    high = space.high.ravel()
    return bool(np.all(space.low.ravel() == -high) and np.all(high == high[0]) and high[0] > 0)


def _flatten_observations(env_id: str, env: gym.Env, is_antmaze: bool) -> gym.Env:
    """Brings the observation space to a flat Box (float32 comes afterwards)."""
    space = env.observation_space
    if is_antmaze or _is_goal_dict(space):
        if not _is_goal_dict(space):
            raise EnvSpecError(
                f"Ant-Maze environment {env_id!r} should have a GoalEnv Dict observation "
                f"space, got {space}."
            )
        return GoalConditionedObservation(env)
    if isinstance(space, spaces.Box):
        return env if len(space.shape) == 1 else gym.wrappers.FlattenObservation(env)
    if isinstance(space, (spaces.Dict, spaces.Tuple)) and _all_box_leaves(space):
        return gym.wrappers.FlattenObservation(env)
    raise EnvSpecError(
        f"Environment {env_id!r} has observation space {space}, which cannot be "
        "flattened to a continuous vector; SERL-OS-EF needs Box observations (or a "
        "Dict/Tuple of Boxes)."
    )


def _all_box_leaves(space: spaces.Space) -> bool:
    if isinstance(space, spaces.Box):
        return True
    if isinstance(space, spaces.Dict):
        return all(_all_box_leaves(s) for s in space.spaces.values())
    if isinstance(space, spaces.Tuple):
        return all(_all_box_leaves(s) for s in space.spaces)
    return False


@contextlib.contextmanager
def _mujoco_warnings_to_logging() -> Iterator[None]:
    """Routes MuJoCo's model-compile warnings to logging while an env is built.

    MuJoCo's default handler appends them to ``MUJOCO_LOG.TXT`` in the current
    directory (HalfCheetah-v4's XML triggers one), which litters whatever
    directory a node or test was started from. The previous handler is restored.
    """
    try:
        import mujoco  # noqa: PLC0415  (only needed for MuJoCo envs)
    except ImportError:
        yield
        return
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: _LOG.warning("MuJoCo: %s", msg))
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


def make_env(env_id: str, *, max_episode_steps: int | None = None) -> gym.Env:
    """Builds an environment in the shape the learner expects.

    * Ant-Maze (``AntMaze_*``, incl. registered ``...Dense`` ids) is made with
      ``reward_type="dense"`` (reward ``exp(-||desired_goal - achieved_goal||)``)
      and otherwise gymnasium-robotics defaults (``continuing_task=True``,
      ``reset_target=False``, 700/1000-step time limit); its Dict observation is
      flattened to ``observation ⊕ desired_goal``.
    * Observations are a flat float32 Box.
    * The action space is ``[-max_action, max_action]`` with one scalar bound;
      asymmetric or non-uniform Boxes are rescaled to ``[-1, 1]``.

    ``terminated``/``truncated`` pass through unchanged (truncation comes from
    gymnasium's TimeLimit). Seeding is left to the caller via ``env.reset(seed=...)``.

    Args:
        env_id: a registered gymnasium id, exactly (version included).
        max_episode_steps: overrides the registered time limit (short test runs).

    Raises:
        EnvSpecError: unknown id, or an env SERL-OS-EF cannot drive.
    """
    if max_episode_steps is not None and (
        isinstance(max_episode_steps, bool)
        or not isinstance(max_episode_steps, (int, np.integer))
        or max_episode_steps <= 0
    ):
        raise EnvSpecError(
            f"max_episode_steps must be a positive int or None, got {max_episode_steps!r}."
        )
    name, is_antmaze = _resolve_spec(env_id)

    kwargs: dict[str, Any] = {}
    if is_antmaze:
        kwargs["reward_type"] = "dense"
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(max_episode_steps)

    with warnings.catch_warnings(), _mujoco_warnings_to_logging():
        if name in _PAPER_V4_IDS:
            warnings.filterwarnings("ignore", message=r".*is out of date", category=DeprecationWarning)
        try:
            env = gym.make(name, **kwargs)
        except (ImportError, gym.error.Error) as exc:
            # Registered but not buildable here (missing extra, legacy mujoco-py id).
            raise EnvSpecError(
                f"Environment {env_id!r} is registered but could not be built ({exc}). "
                f"Paper environments: {_paper_env_list()}."
            ) from exc

    try:
        _check_action_space(env_id, env.action_space)
        env = _flatten_observations(env_id, env, is_antmaze)
        obs_space = env.observation_space
        assert isinstance(obs_space, spaces.Box)
        if obs_space.dtype != np.float32:
            env = Float32Observation(env)
        act_space = env.action_space
        assert isinstance(act_space, spaces.Box)
        if not _is_symmetric_uniform(act_space):
            env = gym.wrappers.RescaleAction(
                env,
                min_action=np.float32(-1.0),
                max_action=np.float32(1.0),
            )
    except BaseException:
        env.close()
        raise
    return env


def _find_time_limit(env: gym.Env) -> int | None:
    """Reads the active TimeLimit's step budget by walking the wrapper chain."""
    current: Any = env
    while isinstance(current, gym.Wrapper):
        if isinstance(current, gym.wrappers.TimeLimit):
            return int(current._max_episode_steps)  # noqa: SLF001  (no public accessor)
        current = current.env
    return None


def env_info(env: gym.Env) -> EnvInfo:
    """Summarises an env built by :func:`make_env` for sizing networks and buffers.

    Raises:
        EnvSpecError: the env's spaces are not in make_env's shape (e.g. a raw
            ``gym.make`` env with an asymmetric action Box).
    """
    obs_space, act_space = env.observation_space, env.action_space
    spec = env.spec
    env_id = spec.id if spec is not None else type(env.unwrapped).__name__
    if not (isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1):
        raise EnvSpecError(
            f"Environment {env_id!r} has observation space {obs_space}, not a flat Box; "
            "build it with make_env()."
        )
    if not (
        isinstance(act_space, spaces.Box)
        and len(act_space.shape) == 1
        and np.all(np.isfinite(act_space.high))
        and _is_symmetric_uniform(act_space)
    ):
        raise EnvSpecError(
            f"Environment {env_id!r} has action space {act_space}, not a symmetric "
            "bounded Box with one scalar bound; build it with make_env()."
        )
    return EnvInfo(
        obs_dim=int(obs_space.shape[0]),
        act_dim=int(act_space.shape[0]),
        max_action=float(act_space.high[0]),
        max_episode_steps=_find_time_limit(env),
        env_id=env_id,
        is_antmaze=_is_antmaze_name(env_id),
    )
