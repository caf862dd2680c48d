"""The generation loop of SERL-OS-EF (paper Fig. 3; the order of docs/algorithm.md), one step a method.

Every variant is this loop with other switches (`config.VARIANTS`): `td3` has no population; `operl`/`gerl`
fix the operator; `erl_os` selects operators with PPO; `serl_os_ef` adds the experience filter and dynamic
mixed sampling. The trainer owns no files: `state_dict()` / `load_state_dict()` hold everything a resumed
run needs to continue bit for bit (the run directory code writes them).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from .buffers import ReplayBuffer, mixing_ratio, sample_mixed, sample_union
from .config import Config
from .envs import env_info, make_env
from .experience_filter import filter_accepts
from .operators import gradient_optimize, opposite_proximal_mutation
from .population import Split, frames_fraction, split_population
from .ppo_selector import OPERATOR_NAMES, PPOConfig, PPOSelector, operator_reward
from .rollout import Episode, EpisodeKind, NumpyPolicy, episode_seed, run_episode
from .td3 import TD3, TD3Config, make_actor

OPERATOR_CODES = {"opm": 0, "go": 1}
PHASES = ("evaluate", "filter", "train", "select", "mutate", "sync", "test")

# Streams of derived seeds (network inits and generators), so that components never share randomness.
_STREAM_TD3, _STREAM_ACTOR, _STREAM_SELECTOR, _STREAM_EVOLUTION, _STREAM_LEARNER = 1, 2, 3, 4, 5


def derived_seed(seed: int, stream: int, index: int = 0) -> int:
    return int(np.random.SeedSequence([int(seed), 9001, stream, index]).generate_state(1, dtype=np.uint32)[0])


@dataclass
class GenerationStats:
    """What one generation did: one row of metrics.csv."""

    generation: int = 0
    frames: int = 0
    wall_s: float = 0.0
    fitness_best: float = float("nan")
    fitness_mean: float = float("nan")
    fitness_worst: float = float("nan")
    rl_fitness: float = float("nan")
    test_score: float = float("nan")
    filter_accepted: int = 0
    filter_total: int = 0
    m: float = float("nan")
    operator_sub1: str = ""
    operator_sub2: str = ""
    synced: int = 0
    updates: int = 0
    critic_loss: float = float("nan")
    rb_rl: int = 0
    rb_pop: int = 0
    opm_opposite_kept: int = 0
    go_applied: int = 0
    fitness_individuals: str = ""
    times: dict[str, float] = field(default_factory=lambda: {p: 0.0 for p in PHASES})

    def row(self) -> dict[str, object]:
        d = {k: v for k, v in self.__dict__.items() if k != "times"}
        d.update({f"time_{p}": round(t, 4) for p, t in self.times.items()})
        return d


METRIC_COLUMNS = list(GenerationStats().row().keys())
# Columns that measure the machine, not the algorithm: excluded when comparing runs for reproducibility.
TIMING_COLUMNS = ["wall_s"] + [f"time_{p}" for p in PHASES]


class _Timer:
    def __init__(self, stats: GenerationStats, phase: str):
        self.stats, self.phase = stats, phase

    def __enter__(self):
        self.t0 = time.perf_counter()

    def __exit__(self, *exc):
        self.stats.times[self.phase] += time.perf_counter() - self.t0


class Trainer:
    """SERL-OS-EF and its variants in one process."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.variant = cfg.variant_spec
        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        steps = cfg.max_episode_steps or None
        self.env = make_env(cfg.env_id, max_episode_steps=steps)
        self.test_env = make_env(cfg.env_id, max_episode_steps=steps)
        info = env_info(self.env)
        self.obs_dim, self.act_dim, self.max_action = info.obs_dim, info.act_dim, info.max_action
        hidden = tuple(cfg.hidden_sizes)
        self.td3 = TD3(
            self.obs_dim,
            self.act_dim,
            self.max_action,
            TD3Config(
                hidden=hidden,
                actor_lr=cfg.actor_lr,
                critic_lr=cfg.critic_lr,
                gamma=cfg.gamma,
                tau=cfg.tau,
                policy_noise=cfg.policy_noise,
                noise_clip=cfg.noise_clip,
                policy_delay=cfg.policy_delay,
                batch_size=cfg.batch_size,
            ),
            seed=derived_seed(cfg.seed, _STREAM_TD3),
        )
        self.rb_rl = ReplayBuffer(cfg.rb_rl_size, self.obs_dim, self.act_dim)
        self.rb_pop = ReplayBuffer(cfg.rb_pop_size, self.obs_dim, self.act_dim)
        n = cfg.population_size if self.variant.population else 0
        self.population = [
            make_actor(self.obs_dim, self.act_dim, self.max_action, hidden, seed=derived_seed(cfg.seed, _STREAM_ACTOR, i))
            for i in range(n)
        ]
        self.individual_buffers = [ReplayBuffer(cfg.individual_buffer_size, self.obs_dim, self.act_dim) for _ in range(n)]
        self.fitness = np.full(n, np.nan)
        self.selector = (
            PPOSelector(
                PPOConfig(
                    hidden=tuple(cfg.ppo_hidden),
                    lr=cfg.ppo_lr,
                    gamma=cfg.ppo_gamma,
                    clip=cfg.ppo_clip,
                    gae_lambda=cfg.ppo_gae_lambda,
                    epochs=cfg.ppo_epochs,
                    minibatch=cfg.ppo_minibatch,
                    steps_per_update=cfg.ppo_steps_per_update,
                ),
                seed=derived_seed(cfg.seed, _STREAM_SELECTOR),
            )
            if self.variant.operators == "ppo"
            else None
        )
        self.evo_gen = torch.Generator().manual_seed(derived_seed(cfg.seed, _STREAM_EVOLUTION))
        self.learn_gen = torch.Generator().manual_seed(derived_seed(cfg.seed, _STREAM_LEARNER))
        # the clock and bookkeeping
        self.generation = 0
        self.frames = 0
        self.frames_since_train = 0
        self.next_test_frame = cfg.test_every
        self.tests_done = 0
        self.wall_s = 0.0
        self.pending_slots: list[list[int] | None] = [None, None]  # sub_i's members at t, for eq. 20 at t+1
        self.last_test_score = float("nan")

    # ------------------------------------------------------------------ helpers
    @property
    def t_frac(self) -> float:
        return frames_fraction(self.frames, self.cfg.total_frames)

    @property
    def done(self) -> bool:
        return self.frames >= self.cfg.total_frames

    def _episodes(self, policy: NumpyPolicy, kind: EpisodeKind, index: int, n: int, noise: float = 0.0) -> list[Episode]:
        """Run n counted episodes (every step is a frame) with seeds from (seed, kind, generation, index)."""
        eps = [
            run_episode(self.env, policy, episode_seed(self.cfg.seed, kind, self.generation, index, e), noise, self.max_action)
            for e in range(n)
        ]
        steps = sum(ep.length for ep in eps)
        self.frames += steps
        self.frames_since_train += steps
        return eps

    @staticmethod
    def _add(buffer: ReplayBuffer, episodes: list[Episode]) -> None:
        for ep in episodes:
            buffer.add(ep.obs, ep.act, ep.rew, ep.next_obs, ep.done)

    def _admit(self, fitness: np.ndarray, episodes: list[list[Episode]], best: float, stats: GenerationStats) -> None:
        """Step 2: the experience filter in front of RB_pop (or plain admission when the variant has none)."""
        if self.variant.experience_filter:
            accepted = filter_accepts(fitness, best, self.cfg.beta)
        else:
            accepted = np.ones(len(fitness), dtype=bool)
        for ok, eps in zip(accepted, episodes):
            if ok:
                self._add(self.rb_pop, eps)
        stats.filter_accepted += int(accepted.sum())
        stats.filter_total += len(fitness)

    # ------------------------------------------------------------------ one generation
    def step(self) -> GenerationStats:
        """One iteration t of the loop; returns its metrics row."""
        cfg = self.cfg
        self.generation += 1
        st = GenerationStats(generation=self.generation)
        t_start = time.perf_counter()
        split = None
        if self.variant.population:
            with _Timer(st, "evaluate"):
                episodes = self.evaluate_population()
            with _Timer(st, "filter"):
                self._admit(self.fitness, episodes, float(self.fitness.max()), st)
        with _Timer(st, "train"):
            rl_fitness = self.train_rl_agent(st)
            champion = self._champion(rl_fitness)
        if self.variant.population:
            generation_fitness = self.fitness.copy()
            split = split_population(self.fitness, cfg.elites)
            st.fitness_best = float(generation_fitness.max())
            st.fitness_mean = float(generation_fitness.mean())
            st.fitness_worst = float(generation_fitness.min())
            st.fitness_individuals = ";".join(f"{f:.3f}" for f in generation_fitness)
            with _Timer(st, "select"):
                ops = self.select_operators(split)
            st.operator_sub1, st.operator_sub2 = ops
            with _Timer(st, "mutate"):
                self.apply_operators(split, ops, float(generation_fitness.max()), st)
            with _Timer(st, "sync"):
                st.synced = self.synchronize(split, generation_fitness, rl_fitness)
        st.rl_fitness = rl_fitness
        with _Timer(st, "test"):
            if self.frames >= self.next_test_frame or self.done:
                self.last_test_score = self.test(champion)
                st.test_score = self.last_test_score
                self.next_test_frame = (self.frames // cfg.test_every + 1) * cfg.test_every
        st.frames = self.frames
        st.rb_rl, st.rb_pop = len(self.rb_rl), len(self.rb_pop)
        self.wall_s += time.perf_counter() - t_start
        st.wall_s = round(self.wall_s, 3)
        return st

    def run(self, max_generations: int | None = None, on_generation: Callable[[GenerationStats], None] | None = None) -> None:
        """Generations until the frames budget is spent (or `max_generations` more have run)."""
        ran = 0
        while not self.done and (max_generations is None or ran < max_generations):
            st = self.step()
            ran += 1
            if on_generation is not None:
                on_generation(st)

    # ------------------------------------------------------------------ the steps
    def evaluate_population(self) -> list[list[Episode]]:
        """Step 1: F_i = mean return over `eval_episodes`; each trajectory also goes to individual i's buffer."""
        all_eps = []
        for i, actor in enumerate(self.population):
            eps = self._episodes(NumpyPolicy.from_actor(actor), EpisodeKind.EVALUATE, i, self.cfg.eval_episodes)
            self.fitness[i] = float(np.mean([e.ret for e in eps]))
            self._add(self.individual_buffers[i], eps)
            all_eps.append(eps)
        return all_eps

    def train_rl_agent(self, st: GenerationStats) -> float:
        """Step 3: the RL agent's own episodes → RB_rl, then round(frames × updates_per_frame) TD3 updates on
        batches of ⌊m·B⌉ from RB_rl and the rest from RB_pop (eq. 24-25), or uniform over both."""
        cfg = self.cfg
        policy = NumpyPolicy.from_actor(self.td3.actor)
        eps = self._episodes(policy, EpisodeKind.RL, 0, cfg.rl_episodes, noise=cfg.expl_noise)
        rl_fitness = float(np.mean([e.ret for e in eps]))
        if cfg.rl_eval_noiseless:
            eval_eps = self._episodes(policy, EpisodeKind.RL_EVAL, 0, 1)
            eps += eval_eps
            rl_fitness = eval_eps[0].ret
        self._add(self.rb_rl, eps)
        mixed = self.variant.sampling == "mixed"
        m = mixing_ratio(cfg.k, self.t_frac) if mixed else None
        n_rl, n_pop = len(self.rb_rl), len(self.rb_pop)
        st.m = m if mixed else n_rl / max(n_rl + n_pop, 1)
        updates = 0
        enough = (max(n_rl, n_pop) if mixed else n_rl + n_pop) >= cfg.batch_size
        if self.frames >= cfg.learning_starts and enough:
            updates = int(round(self.frames_since_train * cfg.updates_per_frame))
            loss = float("nan")
            for _ in range(updates):
                if mixed:
                    b, _ = sample_mixed(self.rb_rl, self.rb_pop, cfg.batch_size, m, self.learn_gen)
                else:
                    b, _ = sample_union(self.rb_rl, self.rb_pop, cfg.batch_size, self.learn_gen)
                out = self.td3.update(b.obs, b.act, b.rew, b.next_obs, b.done)
                loss = out["critic_loss"]
            st.critic_loss = float(loss)
        self.frames_since_train = 0
        st.updates = updates
        return rl_fitness

    def select_operators(self, split: Split) -> tuple[str, str]:
        """Step 5: one operator per subpopulation. With PPO, the reward of eq. 20 for the action taken on sub_i
        at t−1 is closed first, from the fitness the individuals of that sub_i have now."""
        fixed = self.variant.operators
        if fixed in ("opm", "go"):
            return fixed, fixed
        ops = []
        for i, members in enumerate(split.subpops):
            state = self.selector.observe(i, self.fitness[members], self.fitness)
            if self.pending_slots[i] is not None:
                f = self.fitness[self.pending_slots[i]]
                self.selector.reward(i, operator_reward(float(f.max()), float(f.mean()), self.t_frac), state)
            ops.append(OPERATOR_NAMES[self.selector.act(i, state)])
            self.pending_slots[i] = [int(j) for j in members]
        return ops[0], ops[1]

    def apply_operators(self, split: Split, ops: tuple[str, str], best: float, st: GenerationStats) -> None:
        """Step 6: the chosen operator on the non-elite members of each subpopulation."""
        cfg = self.cfg
        for sub, op in enumerate(ops):
            for j in split.non_elite(sub):
                j = int(j)
                actor = self.population[j]
                if op == "opm":
                    trials: list[tuple[float, list[Episode]]] = []

                    def evaluate(tag: str, j=j, actor=actor, trials=trials) -> float:
                        kind = EpisodeKind.OPM_BASIC if tag == "basic" else EpisodeKind.OPM_OPPOSITE
                        eps = self._episodes(NumpyPolicy.from_actor(actor), kind, j, cfg.eval_episodes)
                        f = float(np.mean([e.ret for e in eps]))
                        trials.append((f, eps))
                        return f

                    states = self.individual_buffers[j].sample_obs(cfg.n_m, self.evo_gen)
                    res = opposite_proximal_mutation(
                        actor, float(self.fitness[j]), states, evaluate, cfg.sigma, cfg.alpha_max, cfg.sensitivity_floor, self.evo_gen
                    )
                    self.fitness[j] = res.fitness
                    st.opm_opposite_kept += int(res.kept == "opposite")
                    # OPM's evaluations are population experience too: same filter, same best fitness BF.
                    for _, eps in trials:
                        self._add(self.individual_buffers[j], eps)
                    self._admit(np.array([f for f, _ in trials]), [e for _, e in trials], best, st)
                else:
                    coin = float(torch.rand((), generator=self.evo_gen))
                    # GO needs a critic that has learnt something: before the first TD3 update it is skipped.
                    if coin < cfg.go_prob and self.td3.total_updates > 0:
                        gradient_optimize(
                            actor,
                            self.td3.critic,
                            lambda n: sample_union(self.rb_rl, self.rb_pop, n, self.evo_gen)[0].obs,
                            cfg.go_steps,
                            cfg.go_lr,
                            cfg.go_batch,
                        )
                        st.go_applied += 1

    def synchronize(self, split: Split, generation_fitness: np.ndarray, rl_fitness: float) -> int:
        """Step 7: the RL actor replaces the worst individual of this generation when it beat it."""
        worst = split.worst
        if rl_fitness > generation_fitness[worst]:
            self.population[worst].load_state_dict(self.td3.actor.state_dict())
            self.fitness[worst] = rl_fitness
            return 1
        return 0

    def _champion(self, rl_fitness: float) -> NumpyPolicy:
        """The policy a test would run now: the best individual, or the RL actor when it scored higher."""
        if self.variant.population and float(self.fitness.max()) >= rl_fitness:
            return NumpyPolicy.from_actor(self.population[int(np.argmax(self.fitness))])
        return NumpyPolicy.from_actor(self.td3.actor)

    def test(self, policy: NumpyPolicy) -> float:
        """Test score: mean return of `test_episodes` noiseless episodes on a separately seeded env (no frames)."""
        self.tests_done += 1
        rets = [
            run_episode(self.test_env, policy, episode_seed(self.cfg.seed, EpisodeKind.TEST, self.tests_done, 0, e)).ret
            for e in range(self.cfg.test_episodes)
        ]
        return float(np.mean(rets))

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict:
        """Everything needed to continue this run exactly; only tensors and plain types (weights_only=True)."""
        return {
            "generation": self.generation,
            "frames": self.frames,
            "frames_since_train": self.frames_since_train,
            "next_test_frame": self.next_test_frame,
            "tests_done": self.tests_done,
            "wall_s": self.wall_s,
            "last_test_score": self.last_test_score,
            "pending_slots": [list(s) if s is not None else None for s in self.pending_slots],
            "fitness": torch.from_numpy(self.fitness.copy()),
            "population": [a.state_dict() for a in self.population],
            "individual_buffers": [b.state_dict() for b in self.individual_buffers],
            "rb_rl": self.rb_rl.state_dict(),
            "rb_pop": self.rb_pop.state_dict(),
            "td3": self.td3.state_dict(),
            "selector": self.selector.state_dict() if self.selector is not None else None,
            "evo_gen": self.evo_gen.get_state(),
            "learn_gen": self.learn_gen.get_state(),
        }

    def load_state_dict(self, d: dict) -> None:
        if len(d["population"]) != len(self.population):
            raise ValueError(
                f"checkpoint holds {len(d['population'])} individuals but population_size is {len(self.population)}"
            )
        self.generation = int(d["generation"])
        self.frames = int(d["frames"])
        self.frames_since_train = int(d["frames_since_train"])
        self.next_test_frame = int(d["next_test_frame"])
        self.tests_done = int(d["tests_done"])
        self.wall_s = float(d["wall_s"])
        self.last_test_score = float(d["last_test_score"])
        self.pending_slots = [list(s) if s is not None else None for s in d["pending_slots"]]
        self.fitness = d["fitness"].numpy().astype(np.float64).copy()
        for actor, sd in zip(self.population, d["population"]):
            actor.load_state_dict(sd)
        for buf, sd in zip(self.individual_buffers, d["individual_buffers"]):
            buf.load_state_dict(sd)
        self.rb_rl.load_state_dict(d["rb_rl"])
        self.rb_pop.load_state_dict(d["rb_pop"])
        self.td3.load_state_dict(d["td3"])
        if self.selector is not None:
            self.selector.load_state_dict(d["selector"])
        self.evo_gen.set_state(d["evo_gen"])
        self.learn_gen.set_state(d["learn_gen"])
