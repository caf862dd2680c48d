"""Running a policy for one episode, and the seeds every episode derives from.

Rollouts run at batch 1, where a torch forward costs ~0.1 ms of per-op overhead; the actor is therefore
run here as a few NumPy float32 matrix-vector products (same weights, same function up to float rounding).
Every rollout in the project goes through `NumpyPolicy`, so results are reproducible across the in-process
loop and the rollout workers.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import torch


class EpisodeKind(IntEnum):
    """What an episode is for; part of its seed, so that no two purposes share an environment seed."""

    EVALUATE = 0
    OPM_BASIC = 1
    OPM_OPPOSITE = 2
    RL = 3
    RL_EVAL = 4
    TEST = 5


def episode_seed(seed: int, kind: EpisodeKind, generation: int, index: int, episode: int) -> int:
    """The environment seed of one episode, from (run seed, purpose, generation, individual, episode).

    It never depends on which process or worker runs the episode.
    """
    ss = np.random.SeedSequence([int(seed), int(kind), int(generation), int(index), int(episode)])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


class NumpyPolicy:
    """A deterministic actor μ(s) = max_action · tanh(MLP(s)) evaluated with NumPy.

    Built from an actor's `net` (Linear/ReLU/.../Linear) or from a list of (W, b) arrays.
    """

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], max_action: float):
        self.layers = [(np.ascontiguousarray(w, dtype=np.float32), np.ascontiguousarray(b, dtype=np.float32)) for w, b in layers]
        self.max_action = np.float32(max_action)

    @classmethod
    def from_actor(cls, actor: torch.nn.Module) -> "NumpyPolicy":
        linears = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
        with torch.no_grad():
            layers = [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in linears]
        return cls(layers, float(actor.max_action))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        h = np.asarray(obs, dtype=np.float32)
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            h = w @ h + b
            if i < last:
                np.maximum(h, 0.0, out=h)
        return self.max_action * np.tanh(h)


@dataclass
class Episode:
    """One trajectory. `done` is `terminated` (it stops bootstrapping); a time-limit truncation is not done."""

    obs: np.ndarray  # (T, obs_dim) float32
    act: np.ndarray  # (T, act_dim) float32
    rew: np.ndarray  # (T,) float32
    next_obs: np.ndarray  # (T, obs_dim) float32
    done: np.ndarray  # (T,) float32
    ret: float  # undiscounted return
    truncated: bool

    @property
    def length(self) -> int:
        return len(self.rew)


def run_episode(
    env,
    policy: NumpyPolicy,
    seed: int,
    expl_noise: float = 0.0,
    max_action: float = 1.0,
) -> Episode:
    """Run one episode from `env.reset(seed=seed)`.

    With `expl_noise` > 0 the action gets N(0, (expl_noise·max_action)²) noise, clipped to the bounds, drawn
    from a generator seeded by `seed` too, so the episode is a pure function of (policy, seed).
    """
    obs, _ = env.reset(seed=seed)
    noise_rng = np.random.default_rng(seed) if expl_noise > 0 else None
    obs_l, act_l, rew_l, nxt_l, done_l = [], [], [], [], []
    ret = 0.0
    truncated = False
    while True:
        a = policy(obs)
        if noise_rng is not None:
            a = np.clip(a + noise_rng.normal(0.0, expl_noise * max_action, size=a.shape).astype(np.float32), -max_action, max_action)
        nxt, r, term, trunc, _ = env.step(a)
        obs_l.append(obs)
        act_l.append(a)
        rew_l.append(r)
        nxt_l.append(nxt)
        done_l.append(1.0 if term else 0.0)
        ret += float(r)
        if term or trunc:
            truncated = bool(trunc and not term)
            break
        obs = nxt
    return Episode(
        obs=np.asarray(obs_l, dtype=np.float32),
        act=np.asarray(act_l, dtype=np.float32),
        rew=np.asarray(rew_l, dtype=np.float32),
        next_obs=np.asarray(nxt_l, dtype=np.float32),
        done=np.asarray(done_l, dtype=np.float32),
        ret=ret,
        truncated=truncated,
    )
