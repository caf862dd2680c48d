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
    def from_actor(cls, actor) -> "NumpyPolicy":
        import torch

        linears = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
        with torch.no_grad():
            layers = [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in linears]
        return cls(layers, float(actor.max_action))

    @classmethod
    def from_flat(cls, flat: np.ndarray, obs_dim: int, act_dim: int, hidden: tuple[int, ...], max_action: float) -> "NumpyPolicy":
        """From a flat parameter vector in torch's `parameters()` order (W1, b1, W2, b2, ...; W as (out, in)):
        what a job carries over the network."""
        flat = np.asarray(flat, dtype=np.float32)
        sizes = [obs_dim, *hidden, act_dim]
        expected = sum(o * i + o for i, o in zip(sizes[:-1], sizes[1:]))
        if flat.shape != (expected,):
            raise ValueError(f"actor parameters: {flat.shape[0] if flat.ndim == 1 else flat.shape} values, expected {expected} for {sizes}")
        layers, at = [], 0
        for i, o in zip(sizes[:-1], sizes[1:]):
            w = flat[at : at + o * i].reshape(o, i)
            at += o * i
            layers.append((w, flat[at : at + o]))
            at += o
        return cls(layers, max_action)

    def flat(self) -> np.ndarray:
        return np.concatenate([np.concatenate([w.ravel(), b]) for w, b in self.layers]).astype(np.float32)

    def state_dict(self) -> dict:
        """Tensors only, for checkpoints read with weights_only=True."""
        import torch

        return {
            "max_action": float(self.max_action),
            "weights": [torch.from_numpy(w.copy()) for w, _ in self.layers],
            "biases": [torch.from_numpy(b.copy()) for _, b in self.layers],
        }

    @classmethod
    def from_state_dict(cls, d: dict) -> "NumpyPolicy":
        return cls([(w.numpy(), b.numpy()) for w, b in zip(d["weights"], d["biases"])], float(d["max_action"]))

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


def n_actor_params(obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> int:
    sizes = [obs_dim, *hidden, act_dim]
    return sum(o * i + o for i, o in zip(sizes[:-1], sizes[1:]))


@dataclass(frozen=True)
class Shapes:
    """What every node must agree on to read an actor: dimensions, hidden sizes and the action bound.
    (This module does not import torch at load time: a rollout worker and the experience filter start
    without it, 1.3 s of CPU each on this machine.)"""

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...]
    max_action: float

    @property
    def n_params(self) -> int:
        return n_actor_params(self.obs_dim, self.act_dim, self.hidden)


@dataclass
class Job:
    """One evaluation: run `episodes` episodes of the actor `params` (flat) with seeds from
    (seed, kind, seed_generation, index, episode). A pure function of its fields, wherever it runs."""

    job_id: str
    seed: int
    generation: int
    kind: EpisodeKind
    index: int
    episodes: int
    noise: float
    params: np.ndarray
    seed_generation: int

    @staticmethod
    def make(seed: int, generation: int, kind: EpisodeKind, index: int, episodes: int, params: np.ndarray,
             noise: float = 0.0, seed_generation: int | None = None) -> "Job":
        return Job(f"g{generation}-{kind.name.lower()}-{index}", seed, generation, kind, index, episodes, noise,
                   np.asarray(params, dtype=np.float32), generation if seed_generation is None else seed_generation)


@dataclass
class JobResult:
    job_id: str
    generation: int
    kind: EpisodeKind
    index: int
    episodes: list[Episode]

    @property
    def fitness(self) -> float:
        """F = mean return over the job's episodes."""
        return float(np.mean([e.ret for e in self.episodes]))

    @property
    def frames(self) -> int:
        return sum(e.length for e in self.episodes)

    @property
    def key(self) -> tuple[int, int, int, int]:
        """Canonical order of population experience into RB_pop: generation, evaluation before OPM trials,
        individual index, basic before opposite. Arrival order over a network never matters."""
        phase = 0 if self.kind == EpisodeKind.EVALUATE else 1
        return (self.generation, phase, self.index, int(self.kind))


def run_job(env, job: Job, shapes: Shapes) -> JobResult:
    """What a rollout worker does with a job (and the in-process loop too)."""
    policy = NumpyPolicy.from_flat(job.params, shapes.obs_dim, shapes.act_dim, shapes.hidden, shapes.max_action)
    eps = [
        run_episode(env, policy, episode_seed(job.seed, job.kind, job.seed_generation, job.index, e), job.noise, shapes.max_action)
        for e in range(job.episodes)
    ]
    return JobResult(job.job_id, job.generation, job.kind, job.index, eps)


def result_to_state(r: JobResult) -> dict:
    """A job result as tensors and plain types (for checkpoints read with weights_only=True)."""
    import torch

    return {
        "job_id": r.job_id, "generation": r.generation, "kind": int(r.kind), "index": r.index,
        "episodes": [
            {"obs": torch.from_numpy(e.obs), "act": torch.from_numpy(e.act), "rew": torch.from_numpy(e.rew),
             "next_obs": torch.from_numpy(e.next_obs), "done": torch.from_numpy(e.done), "ret": e.ret, "truncated": e.truncated}
            for e in r.episodes
        ],
    }


def result_from_state(d: dict) -> JobResult:
    eps = [Episode(e["obs"].numpy(), e["act"].numpy(), e["rew"].numpy(), e["next_obs"].numpy(), e["done"].numpy(),
                   float(e["ret"]), bool(e["truncated"])) for e in d["episodes"]]
    return JobResult(d["job_id"], int(d["generation"]), EpisodeKind(d["kind"]), int(d["index"]), eps)


def shapes_for(cfg) -> Shapes:
    """Actor shapes of a run (a `Config`), read off its environment."""
    from .envs import env_info, make_env

    env = make_env(cfg.env_id, max_episode_steps=cfg.max_episode_steps or None)
    info = env_info(env)
    env.close()
    return Shapes(info.obs_dim, info.act_dim, tuple(cfg.hidden_sizes), info.max_action)
