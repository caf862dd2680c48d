"""Ranking, elites, the two subpopulations and the frames clock t/T (paper Sec. III-B)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def rank(fitness: np.ndarray) -> np.ndarray:
    """Indices sorted best first; ties keep the lower index first (a stable, reproducible order)."""
    f = np.asarray(fitness, dtype=np.float64)
    return np.argsort(-f, kind="stable")


@dataclass(frozen=True)
class Split:
    """One generation's partition of the population (all entries are individual indices)."""

    order: np.ndarray  # best first
    elites: np.ndarray  # the top ψN, passed unchanged
    subpops: tuple[np.ndarray, np.ndarray]  # sub_1 = better half, sub_2 = worse half
    worst: int

    def non_elite(self, sub: int) -> np.ndarray:
        """Members of subpopulation `sub` that its operator may change."""
        members = self.subpops[sub]
        return members[~np.isin(members, self.elites)]


def split_population(fitness: np.ndarray, n_elites: int) -> Split:
    """Rank, take the elites, and cut the ranking in two halves (sub_1 gets ⌊N/2⌋ for odd N)."""
    order = rank(fitness)
    n = len(order)
    half = n // 2
    return Split(order=order, elites=order[:n_elites], subpops=(order[:half], order[half:]), worst=int(order[-1]))


def frames_fraction(frames: int, total_frames: int) -> float:
    """The clock t/T of every schedule (m of eq. 25, the weight of eq. 20): frames so far over the budget."""
    return float(min(max(frames / total_frames, 0.0), 1.0))
