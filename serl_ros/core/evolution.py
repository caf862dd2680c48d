"""The evolution's part of SERL-OS-EF: the population, the individuals' own buffers, the PPO operator
selector, OPM, synchronization and the champion. GO runs in the learner (it needs the critic and the
shared buffers); evolution decides who gets it (the 0.9 coin) and takes the result back.

Every random draw (OPM states and noise, GO coins) comes from one generator in a fixed order, so the
same plan results whether the evaluations then run in this process or on rollout workers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from .buffers import ReplayBuffer
from .config import Config
from .operators import OPMTrial, opm_propose, opm_settle, opposite_alpha
from .population import Split
from .ppo_selector import OPERATOR_NAMES, PPOConfig, PPOSelector, operator_reward
from .rollout import EpisodeKind, Job, JobResult, Shapes
from .td3 import make_actor


@dataclass
class OperatorPlan:
    """Step 6 of one generation, drawn before any evaluation runs."""

    opm: dict[int, OPMTrial] = field(default_factory=dict)  # individual → trial
    go: list[int] = field(default_factory=list)  # individuals that got heads on the GO coin
    alphas: dict[int, float] = field(default_factory=dict)
    f_basic: dict[int, float] = field(default_factory=dict)


class EvolutionCore:
    def __init__(self, cfg: Config, shapes: Shapes, actor_seeds: list[int], evo_seed: int, selector_seed: int):
        self.cfg = cfg
        self.shapes = shapes
        self.population = [make_actor(shapes.obs_dim, shapes.act_dim, shapes.max_action, shapes.hidden, seed=s) for s in actor_seeds]
        self.individual_buffers = [ReplayBuffer(cfg.individual_buffer_size, shapes.obs_dim, shapes.act_dim) for _ in actor_seeds]
        self.fitness = np.full(len(actor_seeds), np.nan)
        self.evo_gen = torch.Generator().manual_seed(evo_seed)
        self.selector = (
            PPOSelector(
                PPOConfig(
                    hidden=tuple(cfg.ppo_hidden), lr=cfg.ppo_lr, gamma=cfg.ppo_gamma, clip=cfg.ppo_clip,
                    gae_lambda=cfg.ppo_gae_lambda, epochs=cfg.ppo_epochs, minibatch=cfg.ppo_minibatch,
                    steps_per_update=cfg.ppo_steps_per_update,
                ),
                seed=selector_seed,
            )
            if cfg.variant_spec.operators == "ppo"
            else None
        )
        self.pending_slots: list[list[int] | None] = [None, None]  # sub_i's members at t, for eq. 20 at t+1

    def params(self, i: int) -> np.ndarray:
        return parameters_to_vector(self.population[i].parameters()).detach().numpy().astype(np.float32)

    def set_params(self, i: int, params) -> None:
        with torch.no_grad():
            vector_to_parameters(torch.as_tensor(np.asarray(params), dtype=torch.float32), self.population[i].parameters())

    def _record(self, i: int, result: JobResult) -> None:
        for ep in result.episodes:
            self.individual_buffers[i].add(ep.obs, ep.act, ep.rew, ep.next_obs, ep.done)

    # ------------------------------------------------------------ step 1
    def evaluation_jobs(self, generation: int) -> list[Job]:
        return [
            Job.make(self.cfg.seed, generation, EpisodeKind.EVALUATE, i, self.cfg.eval_episodes, self.params(i))
            for i in range(len(self.population))
        ]

    def record_evaluations(self, results: list[JobResult]) -> None:
        """F_i = mean return; every trajectory also goes to its individual's own buffer."""
        for r in results:
            self.fitness[r.index] = r.fitness
            self._record(r.index, r)

    # ------------------------------------------------------------ step 5
    def select_operators(self, split: Split, t_frac: float) -> tuple[str, str]:
        """One operator per subpopulation. With PPO, the eq. 20 reward of the action taken on sub_i at t−1 is
        closed first, from the fitness the individuals of that sub_i have now (tracked by slot)."""
        fixed = self.cfg.variant_spec.operators
        if fixed in ("opm", "go"):
            return fixed, fixed
        ops = []
        for i, members in enumerate(split.subpops):
            state = self.selector.observe(i, self.fitness[members], self.fitness)
            if self.pending_slots[i] is not None:
                f = self.fitness[self.pending_slots[i]]
                self.selector.reward(i, operator_reward(float(f.max()), float(f.mean()), t_frac), state)
            ops.append(OPERATOR_NAMES[self.selector.act(i, state)])
            self.pending_slots[i] = [int(j) for j in members]
        return ops[0], ops[1]

    # ------------------------------------------------------------ step 6
    def plan_operators(self, split: Split, ops: tuple[str, str], go_ready: bool) -> OperatorPlan:
        """Every draw of step 6, in member order: OPM's states and x, GO's coin. GO needs a critic that has
        learnt something: before the first TD3 update a head on the coin changes nothing."""
        cfg = self.cfg
        plan = OperatorPlan()
        for sub, op in enumerate(ops):
            for j in (int(x) for x in split.non_elite(sub)):
                if op == "opm":
                    states = self.individual_buffers[j].sample_obs(cfg.n_m, self.evo_gen)
                    plan.opm[j] = opm_propose(self.population[j], float(self.fitness[j]), states, cfg.sigma,
                                              cfg.sensitivity_floor, self.evo_gen)
                else:
                    coin = float(torch.rand((), generator=self.evo_gen))
                    if coin < cfg.go_prob and go_ready:
                        plan.go.append(j)
        return plan

    def basic_jobs(self, plan: OperatorPlan, generation: int) -> list[Job]:
        return [Job.make(self.cfg.seed, generation, EpisodeKind.OPM_BASIC, j, self.cfg.eval_episodes, t.basic().numpy())
                for j, t in plan.opm.items()]

    def opposite_jobs(self, plan: OperatorPlan, basic: list[JobResult], generation: int) -> list[Job]:
        """α = min(|F_a/F_b|, α_max) from each basic evaluation (eq. 23), then θ_o."""
        jobs = []
        for r in basic:
            t = plan.opm[r.index]
            plan.f_basic[r.index] = r.fitness
            plan.alphas[r.index] = opposite_alpha(t.f_a, r.fitness, self.cfg.alpha_max)
            jobs.append(Job.make(self.cfg.seed, generation, EpisodeKind.OPM_OPPOSITE, r.index, self.cfg.eval_episodes,
                                 t.opposite(plan.alphas[r.index]).numpy()))
        return jobs

    def settle_opm(self, plan: OperatorPlan, basic: list[JobResult], opposite: list[JobResult]) -> int:
        """Keep the better of θ_b and θ_o for every OPM individual; both trials go to its own buffer.
        Returns how many kept θ_o."""
        kept_opposite = 0
        for rb, ro in zip(basic, opposite):
            j = rb.index
            res = opm_settle(plan.opm[j], rb.fitness, ro.fitness, plan.alphas[j])
            self.set_params(j, res.params)
            self.fitness[j] = res.fitness
            self._record(j, rb)
            self._record(j, ro)
            kept_opposite += int(res.kept == "opposite")
        return kept_opposite

    # ------------------------------------------------------------ step 7 and the champion
    def synchronize(self, split: Split, generation_fitness: np.ndarray, rl_fitness: float, rl_params: np.ndarray) -> int:
        """The RL actor replaces this generation's worst individual when it beat it."""
        worst = split.worst
        if rl_fitness > generation_fitness[worst]:
            self.set_params(worst, rl_params)
            self.fitness[worst] = rl_fitness
            return 1
        return 0

    def champion(self, rl_fitness: float, rl_params: np.ndarray) -> np.ndarray:
        """The best individual, or the RL actor when it scored higher."""
        if len(self.population) and float(np.max(self.fitness)) >= rl_fitness:
            return self.params(int(np.argmax(self.fitness)))
        return np.asarray(rl_params, dtype=np.float32)

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            "population": [a.state_dict() for a in self.population],
            "individual_buffers": [b.state_dict() for b in self.individual_buffers],
            "fitness": torch.from_numpy(self.fitness.copy()),
            "evo_gen": self.evo_gen.get_state(),
            "selector": self.selector.state_dict() if self.selector is not None else None,
            "pending_slots": [list(s) if s is not None else None for s in self.pending_slots],
        }

    def load_state_dict(self, d: dict) -> None:
        if len(d["population"]) != len(self.population):
            raise ValueError(f"checkpoint holds {len(d['population'])} individuals but population_size is {len(self.population)}")
        for actor, sd in zip(self.population, d["population"]):
            actor.load_state_dict(sd)
        for buf, sd in zip(self.individual_buffers, d["individual_buffers"]):
            buf.load_state_dict(sd)
        self.fitness = d["fitness"].numpy().astype(np.float64).copy()
        self.evo_gen.set_state(d["evo_gen"])
        if self.selector is not None:
            self.selector.load_state_dict(d["selector"])
        self.pending_slots = [list(s) if s is not None else None for s in d["pending_slots"]]
