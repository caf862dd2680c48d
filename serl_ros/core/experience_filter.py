"""The experience filter (paper Algorithm 1), at trajectory level.

The paper's pseudo-code runs its two `if` blocks one after the other, which would discard every trajectory
whose first test fails; this project reads it as the single rule below (docs/algorithm.md), and adds the
BF = 0 case the paper leaves open.
"""

from __future__ import annotations

import numpy as np


def filter_accepts(fitness: np.ndarray, best: float, beta: float) -> np.ndarray:
    """Which individuals' trajectories enter RB_pop.

    Accept individual i iff
      (BF > 0 and F_i > BF·(1 − β))  or  (BF < 0 and F_i > BF·(1 + β))  or  (BF = 0 and F_i ≥ 0),
    where BF is the best fitness of this generation's population. Returns a boolean array like `fitness`.
    """
    if not 0.0 < beta < 1.0:
        raise ValueError(f"beta = {beta} must lie in (0, 1)")
    f = np.asarray(fitness, dtype=np.float64)
    if not np.all(np.isfinite(f)) or not np.isfinite(best):
        raise ValueError("filter_accepts: fitness values must be finite")
    if best > 0:
        return f > best * (1.0 - beta)
    if best < 0:
        return f > best * (1.0 + beta)
    return f >= 0.0
