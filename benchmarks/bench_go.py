"""The gradient operator (GO) on K individuals: one at a time (K calls with one actor each, as before the
eleventh session) against one call on all K (the stacked ensemble of core/operators.py), in interleaved
rounds. Hopper-v5 shapes (obs 11, act 3), 256-256 networks, the defaults' 100 steps of batch 256.

    python benchmarks/bench_go.py [--k 1 2 4 5] [--rounds 5] [--threads 2] [--steps 100]

Prints, for each K, the median seconds of both and their ratio, and checks first that the two compute the same
thing: the same states for each actor (a fixed pool, indexed as the batched call draws them) give parameters
within 1e-5 of each other after the steps.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from serl_ros.core.operators import gradient_optimize  # noqa: E402
from serl_ros.core.td3 import make_actor, make_critic  # noqa: E402


def _actors(k: int, obs: int, act: int) -> list:
    return [make_actor(obs, act, 1.0, (256, 256), seed=10 + j) for j in range(k)]


def _draws(pool: torch.Tensor, seed: int):
    """sample_states: rows of `pool` at indices from a generator of its own."""
    g = torch.Generator().manual_seed(seed)
    return lambda n: pool[torch.randint(0, len(pool), (n,), generator=g)]


def one_at_a_time(actors, critic, pool, steps, batch):
    """Each actor with a sampler that gives it the rows the batched call gives it (so the results compare)."""
    k = len(actors)
    g = torch.Generator().manual_seed(0)
    idx = [torch.randint(0, len(pool), (k * batch,), generator=g) for _ in range(steps)]
    for j, a in enumerate(actors):
        it = iter(idx)
        gradient_optimize([a], critic, lambda n, j=j: pool[next(it)[j * batch:(j + 1) * batch]], steps, 3e-4, batch)


def all_at_once(actors, critic, pool, steps, batch):
    gradient_optimize(actors, critic, _draws(pool, 0), steps, 3e-4, batch)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--k", type=int, nargs="+", default=[1, 2, 4, 5])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--batch", type=int, default=256)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    obs, act = 11, 3
    critic = make_critic(obs, act, (256, 256), seed=1)
    pool = torch.randn(100_000, obs, generator=torch.Generator().manual_seed(2))

    # the same computation: same rows per actor -> same parameters (to float rounding)
    k = max(a.k)
    seq, bat = _actors(k, obs, act), _actors(k, obs, act)
    one_at_a_time(seq, critic, pool, 10, a.batch)
    all_at_once(bat, critic, pool, 10, a.batch)
    diff = max((p - q).abs().max().item() for s, b in zip(seq, bat) for p, q in zip(s.parameters(), b.parameters()))
    print(f"check: K={k}, 10 steps, largest parameter difference one-at-a-time vs all-at-once {diff:.2e}")
    assert diff < 1e-5, diff

    print(f"torch {torch.__version__}, {a.threads} threads, {a.steps} steps of batch {a.batch}, {a.rounds} rounds")
    print(f"{'K':>3} {'one at a time s':>16} {'all at once s':>14} {'ratio':>7}")
    for k in a.k:
        t = {"seq": [], "bat": []}
        for r in range(a.rounds):
            order = ("seq", "bat") if r % 2 == 0 else ("bat", "seq")
            for name in order:
                actors = _actors(k, obs, act)
                fn = one_at_a_time if name == "seq" else all_at_once
                t0 = time.perf_counter()
                fn(actors, critic, pool, a.steps, a.batch)
                t[name].append(time.perf_counter() - t0)
        ms, mb = statistics.median(t["seq"]), statistics.median(t["bat"])
        print(f"{k:>3} {ms:>16.3f} {mb:>14.3f} {ms / mb:>7.2f}")


if __name__ == "__main__":
    main()
