"""The learner's part of SERL-OS-EF: TD3, RB_rl, RB_pop, dynamic mixed sampling, and the gradient
optimization operator (which needs both the critic and the buffers, so it runs where they are).

The in-process loop calls it directly; the `learner` node wraps the same object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.nn.utils import parameters_to_vector

from .buffers import ReplayBuffer, mixing_ratio, sample_mixed, sample_union, sample_union_obs
from .config import Config
from .operators import distillation_crossover, gradient_optimize
from .rollout import JobResult, Shapes, result_from_state, result_to_state
from .td3 import TD3, TD3Config, load_flat, make_actor


def resolve_device(name: str) -> torch.device:
    """The `device` parameter as a torch device; a CUDA device that is not there is a clear error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"parameter 'device' = {name!r}: this torch ({torch.__version__}) sees no CUDA GPU; use device=cpu or auto")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"parameter 'device' = {name!r}: only {torch.cuda.device_count()} CUDA device(s) here")
    return dev


@dataclass
class TrainReport:
    updates: int
    m: float  # share of a batch from RB_rl (eq. 25's m, or |RB_rl|/(|RB_rl|+|RB_pop|) for uniform sampling)
    critic_loss: float
    rb_rl: int
    rb_pop: int


class LearnerCore:
    def __init__(self, cfg: Config, shapes: Shapes, td3_seed: int, learn_seed: int, go_seed: int):
        self.cfg = cfg
        self.shapes = shapes
        self.mixed = cfg.variant_spec.sampling == "mixed"
        self.td3 = TD3(
            shapes.obs_dim,
            shapes.act_dim,
            shapes.max_action,
            TD3Config(
                hidden=shapes.hidden,
                actor_lr=cfg.actor_lr,
                critic_lr=cfg.critic_lr,
                gamma=cfg.gamma,
                tau=cfg.tau,
                policy_noise=cfg.policy_noise,
                noise_clip=cfg.noise_clip,
                policy_delay=cfg.policy_delay,
                batch_size=cfg.batch_size,
            ),
            seed=td3_seed,
            device=resolve_device(cfg.device),
        )
        self.device = self.td3.device
        self.rb_rl = ReplayBuffer(cfg.rb_rl_size, shapes.obs_dim, shapes.act_dim)
        self.rb_pop = ReplayBuffer(cfg.rb_pop_size, shapes.obs_dim, shapes.act_dim)
        self.learn_gen = torch.Generator().manual_seed(learn_seed)
        self.go_gen = torch.Generator().manual_seed(go_seed)
        self.frames_at_last_train = 0
        self.pending: dict[str, JobResult] = {}  # accepted population experience, added at the next training
        self.pending_rl: dict[str, JobResult] = {}  # the RL agent's episodes, added at the next training
        self._go_actors: list[torch.nn.Module] = []  # GO's ensemble members, made as needed
        self._child = make_actor(  # pderl: a distillation child
            shapes.obs_dim, shapes.act_dim, shapes.max_action, shapes.hidden, seed=0).to(self.device)
        self._parents: list | None = None  # pderl: the two parents of a distillation

    # ------------------------------------------------------------ experience
    def actor_params(self) -> np.ndarray:
        return parameters_to_vector(self.td3.actor.parameters()).detach().cpu().numpy().astype(np.float32)

    def add_rl(self, results: list[JobResult]) -> None:
        """The RL agent's own episodes (exploring, and the noiseless evaluation of its trained actor); they enter
        RB_rl at the next training step, in canonical order, as the population's accepted trajectories enter
        RB_pop: so a node learner, which gets them over the network, holds the same buffer at the same time."""
        for r in results:
            self.pending_rl.setdefault(r.job_id, r)

    def queue_population(self, result: JobResult) -> None:
        """An accepted population trajectory; it enters RB_pop at the next training step, in canonical order."""
        self.pending.setdefault(result.job_id, result)

    def missing(self, job_ids: list[str]) -> list[str]:
        """Which of these trajectories (population or RL) this learner does not hold yet."""
        return [j for j in job_ids if j not in self.pending and j not in self.pending_rl]

    def _flush(self) -> None:
        for queued, buf in ((self.pending, self.rb_pop), (self.pending_rl, self.rb_rl)):
            for r in sorted(queued.values(), key=lambda r: r.key):
                for ep in r.episodes:
                    buf.add(ep.obs, ep.act, ep.rew, ep.next_obs, ep.done)
            queued.clear()

    # ------------------------------------------------------------ step 3
    def train(self, frames: int, t_frac: float, expect_kept: list[str] = ()) -> TrainReport:
        """round(frames since the last training × updates_per_frame) TD3 updates (none before
        `learning_starts`), each on a batch of ⌊m·B⌉ from RB_rl and the rest from RB_pop (eq. 24-25), or
        uniform over RB_rl ∪ RB_pop for variants without mixed sampling. `expect_kept`: the accepted
        trajectories that must have arrived first (a caller over a network waits for `missing()` to empty)."""
        owed = self.admit(frames, expect_kept)
        loss = self.run_updates(owed, t_frac)
        return self.report(owed, t_frac, loss)

    def admit(self, frames: int, expect_kept: list[str] = ()) -> int:
        """Move pending population experience into RB_pop and return the updates owed for the new frames."""
        cfg = self.cfg
        missing = self.missing(list(expect_kept))
        if missing:
            raise RuntimeError(f"learner: accepted trajectories not received yet: {missing[:5]}")
        self._flush()
        n_rl, n_pop = len(self.rb_rl), len(self.rb_pop)
        enough = (max(n_rl, n_pop) if self.mixed else n_rl + n_pop) >= cfg.batch_size
        new_frames = frames - self.frames_at_last_train
        self.frames_at_last_train = frames
        return int(round(new_frames * cfg.updates_per_frame)) if frames >= cfg.learning_starts and enough else 0

    def run_updates(self, n: int, t_frac: float) -> float:
        """n TD3 updates at the clock t/T = t_frac; returns the last critic loss (nan when n = 0)."""
        cfg = self.cfg
        m = mixing_ratio(cfg.k, t_frac) if self.mixed else None
        loss = float("nan")
        for _ in range(n):
            if self.mixed:
                b, _ = sample_mixed(self.rb_rl, self.rb_pop, cfg.batch_size, m, self.learn_gen)
            else:
                b, _ = sample_union(self.rb_rl, self.rb_pop, cfg.batch_size, self.learn_gen)
            if self.device.type != "cpu":
                b = b.to(self.device)
            loss = self.td3.update(b.obs, b.act, b.rew, b.next_obs, b.done)["critic_loss"]
        return float(loss)

    def report(self, updates: int, t_frac: float, loss: float) -> TrainReport:
        n_rl, n_pop = len(self.rb_rl), len(self.rb_pop)
        share = mixing_ratio(self.cfg.k, t_frac) if self.mixed else n_rl / max(n_rl + n_pop, 1)
        return TrainReport(updates, float(share), float(loss), n_rl, n_pop)

    # ------------------------------------------------------------ the gradient operator
    def gradient_optimize_many(self, requests: list[tuple[int, np.ndarray]]) -> list[np.ndarray]:
        """GO on the individuals `(index, flat parameters)` of one generation, all at once (one ensemble, core/
        operators.py), with the current critic; states from RB_pop ∪ RB_rl. Their new flat parameters, in order."""
        cfg, s, dev = self.cfg, self.shapes, self.device
        while len(self._go_actors) < len(requests):
            self._go_actors.append(make_actor(s.obs_dim, s.act_dim, s.max_action, s.hidden, seed=0).to(dev))
        actors = self._go_actors[:len(requests)]
        for actor, (_, p) in zip(actors, requests):
            load_flat(actor, torch.as_tensor(np.asarray(p), dtype=torch.float32, device=dev))
        gradient_optimize(actors, self.td3.critic,
                          lambda n: sample_union_obs(self.rb_rl, self.rb_pop, n, self.go_gen).to(dev),
                          cfg.go_steps, cfg.go_lr, cfg.go_batch)
        return [parameters_to_vector(a.parameters()).detach().cpu().numpy().astype(np.float32) for a in actors]

    # ------------------------------------------------------------ PDERL's distillation crossover
    def distill(self, better: np.ndarray, worse: np.ndarray, states: np.ndarray) -> np.ndarray:
        """A child of two individuals (flat parameters) by Q-filtered behaviour cloning on `states` (n, obs_dim)
        with the current critic, started from the worse parent (PDERL's code); returns its flat parameters."""
        cfg, dev = self.cfg, self.device
        if self._parents is None:
            s = self.shapes
            self._parents = [make_actor(s.obs_dim, s.act_dim, s.max_action, s.hidden, seed=0).to(dev) for _ in range(2)]
        for actor, p in ((self._parents[0], better), (self._parents[1], worse), (self._child, worse)):
            load_flat(actor, torch.as_tensor(np.asarray(p), dtype=torch.float32, device=dev))
        flags = [p.requires_grad for p in self.td3.critic.parameters()]
        self.td3.critic.requires_grad_(False)
        try:
            distillation_crossover(self._child, self._parents[0], self._parents[1], self.td3.critic,
                                   torch.as_tensor(states, dtype=torch.float32, device=dev), cfg.distil_epochs,
                                   cfg.distil_batch, cfg.distil_lr, self.go_gen)
        finally:
            for p, f in zip(self.td3.critic.parameters(), flags):
                p.requires_grad_(f)
        return parameters_to_vector(self._child.parameters()).detach().cpu().numpy().astype(np.float32)

    def distill_many(self, requests: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]) -> list[np.ndarray]:
        """`(slot, better, worse, states)` each: the children, in order."""
        return [self.distill(b, w, s) for _, b, w, s in requests]

    @property
    def trained(self) -> bool:
        return self.td3.total_updates > 0

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            "pending": [result_to_state(r) for r in sorted(self.pending.values(), key=lambda r: r.key)],
            "pending_rl": [result_to_state(r) for r in sorted(self.pending_rl.values(), key=lambda r: r.key)],
            "td3": self.td3.state_dict(),
            "rb_rl": self.rb_rl.state_dict(),
            "rb_pop": self.rb_pop.state_dict(),
            "learn_gen": self.learn_gen.get_state(),
            "go_gen": self.go_gen.get_state(),
            "frames_at_last_train": self.frames_at_last_train,
        }

    def load_state_dict(self, d: dict) -> None:
        self.td3.load_state_dict(d["td3"])
        self.rb_rl.load_state_dict(d["rb_rl"])
        self.rb_pop.load_state_dict(d["rb_pop"])
        self.learn_gen.set_state(d["learn_gen"])
        self.go_gen.set_state(d["go_gen"])
        self.frames_at_last_train = int(d["frames_at_last_train"])
        self.pending = {r.job_id: r for r in (result_from_state(x) for x in d["pending"])}
        self.pending_rl = {r.job_id: r for r in (result_from_state(x) for x in d.get("pending_rl", []))}
