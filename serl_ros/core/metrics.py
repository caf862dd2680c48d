"""What a generation reports: the phases it times and the columns of metrics.csv. Plain Python (no torch),
so the coordinator, the report and the benchmarks can read metrics without importing the learner."""

from __future__ import annotations

import math

from dataclasses import dataclass, field

PHASES = ("evaluate", "filter", "train", "select", "mutate", "sync", "test")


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
    rl_explore: float = float("nan")  # mean return of the RL agent's exploring episode(s) (rl_fitness is its noiseless evaluation)
    rl_test_score: float = float("nan")  # the RL actor's own test score, when a test ran (= test_score when it is the champion)
    div_params: float = float("nan")  # mean pairwise L2 distance of the individuals' flat parameters
    div_actions: float = float("nan")  # mean pairwise RMS action difference on the run's probe states, over max_action
    rl_gap_actions: float = float("nan")  # mean RMS action difference of each individual to the RL actor, the same way
    distilled: int = 0  # pderl: children made by distillation crossover
    mutated: int = 0  # individuals mutated (pderl: proximal mutation; the others: OPM)
    times: dict[str, float] = field(default_factory=lambda: {p: 0.0 for p in PHASES})

    def row(self) -> dict[str, object]:
        d = {k: v for k, v in self.__dict__.items() if k != "times"}
        d.update({f"time_{p}": round(t, 4) for p, t in self.times.items()})
        return d

    def json_row(self) -> dict[str, object]:
        """`row()` as the JSON topics carry it: a NaN or infinite number (no test this generation, say) is null."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in self.row().items()}


METRIC_COLUMNS = list(GenerationStats().row().keys())
# Columns that measure the machine, not the algorithm: excluded when comparing runs for reproducibility.
TIMING_COLUMNS = ["wall_s"] + [f"time_{p}" for p in PHASES]
