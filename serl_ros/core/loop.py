"""The generation loop of SERL-OS-EF (paper Fig. 3; the order of docs/algorithm.md), one step a line.

The loop talks to three parts through small interfaces, so the same code runs in one process
(`serl-train`: `LocalExecutor`, `LearnerCore`, `LocalFilter`) and in the ROS node system (the evolution node
passes proxies that reach rollout workers, the learner node and the experience-filter node over topics):

- an *executor* runs evaluation jobs (`run(jobs) -> results`, in job order);
- a *learner* holds TD3 and the buffers (`actor_params`, `add_rl`, `train`, `gradient_optimize_many`,
  `distill_many`, `trained`);
- a *filter* decides which population trajectories reach the learner (`decide`).

Every variant is this loop with other switches (`config.VARIANTS`). The trainer owns no files:
`state_dict()` / `load_state_dict()` hold what a resumed run needs to continue bit for bit.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Callable, Protocol

import numpy as np

from .config import Config
from .envs import make_env
from .evolution import EvolutionCore
from .experience_filter import ExperienceFilter
from .learner import LearnerCore, TrainReport
from .metrics import GenerationStats
from .population import frames_fraction, split_population
from .rollout import EpisodeKind, Job, JobResult, NumpyPolicy, Shapes, run_job, shapes_for  # noqa: F401 (shapes_for: for callers)


# Streams of derived seeds (network inits and generators), so that components never share randomness.
_STREAM_TD3, _STREAM_ACTOR, _STREAM_SELECTOR, _STREAM_EVOLUTION, _STREAM_LEARNER, _STREAM_GO = 1, 2, 3, 4, 5, 6


def derived_seed(seed: int, stream: int, index: int = 0) -> int:
    return int(np.random.SeedSequence([int(seed), 9001, stream, index]).generate_state(1, dtype=np.uint32)[0])


def apply_torch_threads(cfg: Config) -> None:
    """`torch_threads` > 0 fixes torch's intra-op threads for this process (0 leaves torch's default); and the
    process keeps the memory it frees (``keep_freed_memory``). For the processes that train: serl-train and the
    learner node."""
    keep_freed_memory()
    if cfg.torch_threads:
        import torch

        torch.set_num_threads(cfg.torch_threads)


_MALLOC_TRIM_THRESHOLD, _MALLOC_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)


def keep_freed_memory(mmap_threshold: int = 16 << 20, trim_threshold: int = 64 << 20) -> bool:
    """glibc malloc: serve blocks below `mmap_threshold` from the heap and keep up to `trim_threshold` bytes of
    freed heap instead of giving them back to the kernel. Without it GO's temporaries (tensors of K·256 rows, a
    few hundred KB to a few MB) are mapped and unmapped again every step, and every first touch of their pages
    is a page fault: ~250 faults per GO step at K = 3, 12-15 % of its time (the TD3 update's, 512 KB at most,
    took about 4 per update; docs/results.md). Results are unchanged (only where memory comes from). False where
    there is no glibc."""
    import ctypes
    import ctypes.util

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others: no mallopt
        return False
    return bool(mallopt(_MALLOC_MMAP_THRESHOLD, int(mmap_threshold))) and bool(mallopt(_MALLOC_TRIM_THRESHOLD, int(trim_threshold)))


def make_learner(cfg: Config, shapes: Shapes) -> LearnerCore:
    s = cfg.seed
    return LearnerCore(cfg, shapes, derived_seed(s, _STREAM_TD3), derived_seed(s, _STREAM_LEARNER), derived_seed(s, _STREAM_GO))


def make_evolution(cfg: Config, shapes: Shapes) -> EvolutionCore:
    s = cfg.seed
    n = cfg.population_size if cfg.variant_spec.population else 0
    return EvolutionCore(cfg, shapes, [derived_seed(s, _STREAM_ACTOR, i) for i in range(n)],
                         derived_seed(s, _STREAM_EVOLUTION), derived_seed(s, _STREAM_SELECTOR))


# ------------------------------------------------------------------ the three interfaces
class Executor(Protocol):
    def run(self, jobs: list[Job]) -> list[JobResult]: ...


class Learner(Protocol):
    def actor_params(self) -> np.ndarray: ...
    def add_rl(self, results: list[JobResult]) -> None: ...
    def train(self, frames: int, t_frac: float, expect_kept: list[str] = ()) -> TrainReport: ...
    def gradient_optimize_many(self, requests: list[tuple[int, np.ndarray]]) -> list[np.ndarray]: ...
    def distill_many(self, requests: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]) -> list[np.ndarray]: ...
    @property
    def trained(self) -> bool: ...


class Filter(Protocol):
    def decide(self, generation: int, phase: str, results: list[JobResult]) -> np.ndarray: ...


class LocalExecutor:
    """Runs jobs one after another on one environment (episode seeds make the env instance irrelevant)."""

    def __init__(self, cfg: Config, shapes: Shapes):
        self.env = make_env(cfg.env_id, max_episode_steps=cfg.max_episode_steps or None)
        self.shapes = shapes

    def run(self, jobs: list[Job]) -> list[JobResult]:
        return [run_job(self.env, j, self.shapes) for j in jobs]


class LocalFilter:
    """Algorithm 1 in front of the learner's RB_pop (or plain admission for variants without a filter): the
    phase 'evaluate' judges a generation's evaluations (and fixes BF), 'opm' its OPM trials."""

    def __init__(self, cfg: Config, learner: LearnerCore):
        self.rule = ExperienceFilter(cfg.beta, cfg.variant_spec.experience_filter)
        self.learner = learner

    def decide(self, generation: int, phase: str, results: list[JobResult]) -> np.ndarray:
        fitness = [r.fitness for r in results]
        accepted = self.rule.evaluations(generation, fitness)[0] if phase == "evaluate" else self.rule.trials(generation, fitness)
        for ok, r in zip(accepted, results):
            if ok:
                self.learner.queue_population(r)
        return accepted


class _Timer:
    def __init__(self, stats: GenerationStats, phase: str):
        self.stats, self.phase = stats, phase

    def __enter__(self):
        self.t0 = time.perf_counter()

    def __exit__(self, *exc):
        self.stats.times[self.phase] += time.perf_counter() - self.t0


# ------------------------------------------------------------------ the loop
class Trainer:
    """SERL-OS-EF and its variants. Without arguments beyond the config, everything runs in this process."""

    def __init__(self, cfg: Config, executor: Executor | None = None, learner: Learner | None = None,
                 filter: Filter | None = None, shapes: Shapes | None = None):
        self.cfg = cfg
        self.variant = cfg.variant_spec
        apply_torch_threads(cfg)
        self.shapes = shapes or shapes_for(cfg)
        self.evolution = make_evolution(cfg, self.shapes)
        self.learner = learner if learner is not None else make_learner(cfg, self.shapes)
        self.executor = executor if executor is not None else LocalExecutor(cfg, self.shapes)
        self.filter = filter if filter is not None else LocalFilter(cfg, self.learner)
        # the clock
        self.generation = 0
        self.frames = 0
        self.next_test_frame = cfg.test_every
        self.tests_done = 0
        self.wall_s = 0.0
        self.last_test_score = float("nan")
        self.pending_kept: list[str] = []  # OPM trials accepted at t−1: the learner must hold them at t
        self.champion: np.ndarray | None = None  # what a test (or a deployment) runs, flat; set by step 3
        self.champion_is_rl = True

    @property
    def t_frac(self) -> float:
        return frames_fraction(self.frames, self.cfg.total_frames)

    @property
    def done(self) -> bool:
        return self.frames >= self.cfg.total_frames

    def _run(self, jobs: list[Job]) -> list[JobResult]:
        """Counted evaluations: every step is a frame."""
        results = self.executor.run(jobs)
        self.frames += sum(r.frames for r in results)
        return results

    def step(self) -> GenerationStats:
        """One iteration t: evaluate, filter, train, rank and split, select, apply operators, synchronize."""
        cfg, evo = self.cfg, self.evolution
        self.generation += 1
        g = self.generation
        st = GenerationStats(generation=g)
        t_start = time.perf_counter()
        kept: list[str] = []
        if self.variant.population:
            with _Timer(st, "evaluate"):                                           # 1. evaluate
                results = self._run(evo.evaluation_jobs(g))
                evo.record_evaluations(results)
            with _Timer(st, "filter"):                                             # 2. filter
                accepted = self.filter.decide(g, "evaluate", results)
                kept = [r.job_id for r, ok in zip(results, accepted) if ok]
                st.filter_accepted, st.filter_total = int(accepted.sum()), len(results)
        with _Timer(st, "train"):                                                  # 3. RL agent
            rl_before = self.learner.actor_params()
            if self.variant.population:
                st.div_params, st.div_actions, st.rl_gap_actions = evo.diversity(rl_before)
            st.rl_explore = self.rl_episodes(g, rl_before)
            rep = self.learner.train(self.frames, self.t_frac, self.pending_kept + kept)
            self.pending_kept = []
            st.updates, st.m, st.critic_loss, st.rb_rl, st.rb_pop = rep.updates, rep.m, rep.critic_loss, rep.rb_rl, rep.rb_pop
            rl_params = self.learner.actor_params()
        if self.variant.sync == "if_better":
            with _Timer(st, "evaluate"):
                rl_fitness = self.rl_evaluate(g, rl_params)
        else:  # td3 (nothing to compare the RL agent with) and pderl (it syncs regardless): no frames spent on it
            rl_fitness = st.rl_explore
        # the champion: the best individual, or the RL actor when its evaluation beat them (pderl: never evaluated)
        eligible = self.variant.sync == "if_better" or not self.variant.population
        self.champion = evo.champion(rl_fitness if eligible else -math.inf, rl_params)
        self.champion_is_rl = not self.variant.population or (eligible and evo.champion_is_rl(rl_fitness))
        st.rl_fitness = rl_fitness if eligible else math.nan
        if self.variant.population:
            generation_fitness = evo.fitness.copy()
            st.fitness_best, st.fitness_mean = float(generation_fitness.max()), float(generation_fitness.mean())
            st.fitness_worst = float(generation_fitness.min())
            st.fitness_individuals = ";".join(f"{f:.3f}" for f in generation_fitness)
        if self.variant.operators == "pderl":
            with _Timer(st, "mutate"):                                             # 4-6. PDERL's epoch
                plan = self.apply_pderl(generation_fitness, st)
            with _Timer(st, "sync"):                                               # 7. synchronize
                st.synced = evo.synchronize_periodic(g, generation_fitness, plan, rl_params)
        elif self.variant.population:
            split = split_population(generation_fitness, cfg.elites)                # 4. rank and split
            with _Timer(st, "select"):                                             # 5. select operators
                st.operator_sub1, st.operator_sub2 = ops = evo.select_operators(split, self.t_frac)
            with _Timer(st, "mutate"):                                             # 6. apply operators
                self.apply_operators(split, ops, st)
            with _Timer(st, "sync"):                                               # 7. synchronize
                st.synced = evo.synchronize(split, generation_fitness, rl_fitness, rl_params) \
                    if g % cfg.sync_period == 0 else 0
        with _Timer(st, "test"):
            if self.frames >= self.next_test_frame or self.done:
                self.last_test_score = st.test_score = self.test(self.champion)
                # the RL agent's own noiseless return beside the champion's (the paper's Fig. 2 and 6)
                st.rl_test_score = st.test_score if self.champion_is_rl else self.test(rl_params, index=1, count=False)
                self.next_test_frame = (self.frames // cfg.test_every + 1) * cfg.test_every
        st.frames = self.frames
        self.wall_s += time.perf_counter() - t_start
        st.wall_s = round(self.wall_s, 3)
        return st

    # ------------------------------------------------------------ the steps
    def rl_episodes(self, g: int, params: np.ndarray) -> float:
        """The RL agent's own exploring episode(s) (Gaussian noise) → RB_rl; returns their mean return."""
        cfg = self.cfg
        results = self._run([Job.make(cfg.seed, g, EpisodeKind.RL, 0, cfg.rl_episodes, params, noise=cfg.expl_noise)])
        self.learner.add_rl(results)
        self.evolution.record_rl(results)
        return results[0].fitness

    def rl_evaluate(self, g: int, params: np.ndarray) -> float:
        """rl_fitness: the trained RL actor evaluated as the population is (noiseless, `eval_episodes`, its frames
        counted, its transitions → RB_rl): the fitness of the very actor that synchronization may copy and the
        champion may be (docs/algorithm.md, step 7)."""
        results = self._run([Job.make(self.cfg.seed, g, EpisodeKind.RL_EVAL, 0, self.cfg.eval_episodes, params)])
        self.learner.add_rl(results)
        return results[0].fitness

    def apply_operators(self, split, ops: tuple[str, str], st: GenerationStats) -> None:
        """OPM and GO on the non-elite members of each subpopulation: every draw first, then GO on the learner
        and OPM's two rounds of evaluations; OPM's trials pass the filter with this generation's BF."""
        evo, g = self.evolution, self.generation
        plan = evo.plan_operators(split, ops, go_ready=self.learner.trained)
        if plan.go:
            for j, p in zip(plan.go, self.learner.gradient_optimize_many([(j, evo.params(j)) for j in plan.go])):
                evo.set_params(j, p)
            st.go_applied = len(plan.go)
        if plan.opm:
            basic = self._run(evo.basic_jobs(plan, g))
            opposite = self._run(evo.opposite_jobs(plan, basic, g))
            st.opm_opposite_kept = evo.settle_opm(plan, basic, opposite)
            st.mutated = len(plan.opm)
            trials = basic + opposite
            accepted = self.filter.decide(g, "opm", trials)
            self.pending_kept = [r.job_id for r, ok in zip(trials, accepted) if ok]
            st.filter_accepted += int(accepted.sum())
            st.filter_total += len(trials)

    def apply_pderl(self, fitness: np.ndarray, st: GenerationStats):
        """PDERL's epoch: selection and the elites' copies, the distillation crossovers on the learner (which
        has the critic), then the proximal mutations. Returns the plan (synchronization needs it)."""
        evo = self.evolution
        plan = evo.plan_pderl(fitness)
        evo.apply_clones(plan)
        buffers = {slot: evo.child_buffer(a, b) for slot, a, b in plan.children}
        requests = [(slot, evo.params(a), evo.params(b), buffers[slot].obs[:buffers[slot].size].numpy())
                    for slot, a, b in plan.children]
        children = self.learner.distill_many(requests) if requests else []
        st.distilled = len(children)
        st.mutated = evo.settle_pderl(plan, buffers, children)
        return plan

    def test(self, params: np.ndarray, index: int = 0, count: bool = True) -> float:
        """Test score: mean return of `test_episodes` noiseless episodes of `params` (the champion; index 1: the
        RL actor), seeded apart from everything else; not counted as frames. `count`: a new test (the seeds of
        test n derive from n); the RL actor's test shares its test's number, with index 1 seeds of its own."""
        if count:
            self.tests_done += 1
        job = Job.make(self.cfg.seed, self.generation, EpisodeKind.TEST, index, self.cfg.test_episodes, params,
                       seed_generation=self.tests_done)
        job.job_id = f"t{self.tests_done}-test-{index}"
        return self.executor.run([job])[0].fitness

    def run(self, max_generations: int | None = None, on_generation: Callable[[GenerationStats], None] | None = None,
            should_stop: Callable[[], bool] = lambda: False) -> None:
        """Generations until the frames budget is spent, `max_generations` more have run, or `should_stop()`."""
        ran = 0
        while not self.done and (max_generations is None or ran < max_generations) and not should_stop():
            st = self.step()
            ran += 1
            if on_generation is not None:
                on_generation(st)

    def champion_policy(self) -> NumpyPolicy:
        s = self.shapes
        return NumpyPolicy.from_flat(self.champion, s.obs_dim, s.act_dim, s.hidden, s.max_action)

    # ------------------------------------------------------------ checkpointing
    def loop_state(self) -> dict:
        import torch

        return {
            "generation": self.generation,
            "frames": self.frames,
            "next_test_frame": self.next_test_frame,
            "tests_done": self.tests_done,
            "wall_s": self.wall_s,
            "last_test_score": self.last_test_score,
            "pending_kept": list(self.pending_kept),
            "champion": torch.from_numpy(np.asarray(self.champion if self.champion is not None else [], dtype=np.float32).copy()),
        }

    def load_loop_state(self, d: dict) -> None:
        self.generation = int(d["generation"])
        self.frames = int(d["frames"])
        self.next_test_frame = int(d["next_test_frame"])
        self.tests_done = int(d["tests_done"])
        self.wall_s = float(d["wall_s"])
        self.last_test_score = float(d["last_test_score"])
        self.pending_kept = list(d["pending_kept"])
        self.champion = d["champion"].numpy().copy() if d["champion"].numel() else None

    def state_dict(self) -> dict:
        """Everything needed to continue this run exactly; only tensors and plain types (weights_only=True)."""
        return {"loop": self.loop_state(), "evolution": self.evolution.state_dict(), "learner": self.learner.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        self.load_loop_state(d["loop"])
        self.evolution.load_state_dict(d["evolution"])
        self.learner.load_state_dict(d["learner"])
