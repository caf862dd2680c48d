"""Issue 13's goal 4 (SERL-OS-EF's seconds per frame <= 1.05x TD3's) against the floor the gradient operator's own
arithmetic puts under it on this machine.

GO is work TD3 does not do: for each individual that gets it, `go_steps` Adam steps of `go_batch` states, each
an actor forward, a Q1 forward, Q1's gradient to the action and the actor's backward (`go_step_flops`: the
matrix products GO's code runs, 174 MFLOP per member and step for Hopper's 256-256 networks). However fast
the rest is, SERL-OS-EF cannot beat TD3 by less than GO's GEMM work done at the machine's GEMM peak. So for
each environment of a timing suite (`benchmarks/results_suite.sh OUT timing-fair`, or any `serl-suite run`
output with td3 and serl_os_ef runs of one seed), from the runs' metrics.csv and config.yaml:

- W_go = go_step_flops x go_steps x (GO applications, the `go_applied` column), W_upd = bench_td3.update_flops x
  updates (TD3's run), their ratio;
- P, the GEMM peak measured here at the runs' thread count (`torch_threads`; torch.mm at go_batch x 256 x 256),
  and R_go, GO's own rate measured here (`gradient_optimize` on K members, K the runs' mean per application);
- the floor: the ratio SERL-OS-EF would have if every one of its updates (and the frames around it) cost what
  one of TD3's did in its run, everything else but GO cost nothing, and GO ran at P; the same with GO at R_go;
- the GO rate goal 4 would need (the same model with the ratio at 1.05), against P.

It measures P and R_go itself: run it on a quiet machine, not beside a training run.

    python benchmarks/timing_floor.py OUT [--seed 0] [--goal 1.05]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_td3 import _fwd, gemm_peak, update_flops  # noqa: E402

from serl_ros.report import collect, groups  # noqa: E402


def go_step_flops(obs: int, act: int, hidden: tuple[int, ...], batch: int) -> float:
    """The GEMM FLOPs of one GO step for one member (core/operators.py's gradient_optimize): the actor forward;
    Q1 forward; Q1's gradient to the action (no product for the one-output layer, whose gradient is dq·w on
    every row; hidden-to-hidden layers; the first layer's action columns only); the actor's weight gradients
    (one forward's worth) and input gradients of every layer but the first."""
    if not hidden:
        raise ValueError("go_step_flops: needs at least one hidden layer")
    a_dims, c_dims = [obs, *hidden, act], [obs + act, *hidden, 1]
    q1_to_action = 2 * batch * (sum(a * b for a, b in zip(hidden, hidden[1:])) + hidden[0] * act)
    return 2 * _fwd(a_dims, batch) + _fwd(a_dims[1:], batch) + _fwd(c_dims, batch) + q1_to_action


def floor_ratio(td3_seconds: float, td3_frames: int, td3_updates: float, ef_frames: int, ef_updates: float,
                go_flops: float, go_rate: float) -> float:
    """SERL-OS-EF's seconds per frame over TD3's, if each SERL-OS-EF update cost TD3's seconds per update and GO
    ran at `go_rate` FLOP/s (nothing else)."""
    ef_seconds = td3_seconds / td3_updates * ef_updates + go_flops / go_rate
    return (ef_seconds / ef_frames) / (td3_seconds / td3_frames)


def needed_rate(td3_seconds: float, td3_frames: int, td3_updates: float, ef_frames: int, ef_updates: float,
                go_flops: float, goal: float) -> float:
    """The GO rate (FLOP/s) at which `floor_ratio` equals `goal` (inf where the updates alone already cost more than the goal allows)."""
    room = goal * td3_seconds / td3_frames * ef_frames - td3_seconds / td3_updates * ef_updates
    return go_flops / room if room > 0 else math.inf


def _shapes(env_id: str) -> tuple[int, int]:
    from serl_ros.core.envs import env_info, make_env
    env = make_env(env_id)
    try:
        info = env_info(env)
        return int(info.obs_dim), int(info.act_dim)
    finally:
        env.close()


def _go_rate(obs: int, act: int, hidden: tuple[int, ...], k: int, steps: int, batch: int) -> float:
    """FLOP/s of gradient_optimize on k members here (best of 3 calls of `steps` steps)."""
    from serl_ros.core.operators import gradient_optimize
    from serl_ros.core.td3 import make_actor, make_critic
    critic = make_critic(obs, act, hidden, seed=1)
    actors = [make_actor(obs, act, 1.0, hidden, seed=10 + j) for j in range(k)]
    pool = torch.randn(50_000, obs, generator=torch.Generator().manual_seed(2))
    g = torch.Generator().manual_seed(0)
    draw = lambda n: pool[torch.randint(0, len(pool), (n,), generator=g)]  # noqa: E731
    gradient_optimize(actors, critic, draw, 10, 3e-4, batch)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        gradient_optimize(actors, critic, draw, steps, 3e-4, batch)
        best = min(best, time.perf_counter() - t0)
    return k * steps * go_step_flops(obs, act, hidden, batch) / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="a serl-suite output folder (with runs/)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--goal", type=float, default=1.05)
    a = ap.parse_args()
    from pathlib import Path
    runs, notes = collect(Path(a.out))
    for n in notes:
        print("note:", n)
    g = groups(runs)
    peaks: dict[tuple, float] = {}
    rates: dict[tuple, float] = {}
    print(f"torch {torch.__version__}; {a.out}, seed {a.seed}; goal {a.goal}")
    header = ("environment", "td3 s/10k", "ef s/10k", "ratio", "GO work / updates'", "P GFLOP/s", "GO GFLOP/s",
              "floor at P", "floor at GO's rate", f"GO rate for {a.goal}")
    lines = []
    for env in sorted(g):
        pick = {lab: next((r for r in rs if r.seed == a.seed), None) for lab, rs in g[env].items()}
        td3, ef = pick.get("td3"), pick.get("serl_os_ef")
        if td3 is None or ef is None:
            print(f"{env}: no td3 and serl_os_ef pair of seed {a.seed}; left out")
            continue
        p = ef.params
        hidden, threads = tuple(int(h) for h in p["hidden_sizes"]), int(p.get("torch_threads", 0))
        obs, act = _shapes(env)
        t_td3, f_td3, u_td3 = float(td3.rows[-1]["wall_s"]), int(td3.rows[-1]["frames"]), float(np.nansum(td3.col("updates")))
        t_ef, f_ef, u_ef = float(ef.rows[-1]["wall_s"]), int(ef.rows[-1]["frames"]), float(np.nansum(ef.col("updates")))
        applied = ef.col("go_applied")
        apps, gens = float(np.nansum(applied)), int(np.sum(applied > 0))
        w_go = go_step_flops(obs, act, hidden, int(p["go_batch"])) * int(p["go_steps"]) * apps
        w_upd = update_flops(obs, act, hidden, int(td3.params["batch_size"]), int(td3.params["policy_delay"])) * u_td3
        torch.set_num_threads(threads or os.cpu_count() or 1)
        key = (threads, int(p["go_batch"]), hidden[0])
        if key not in peaks:
            peaks[key] = gemm_peak(int(p["go_batch"]), hidden[0], hidden[0]) * 1e9
        k = max(1, round(apps / gens)) if gens else 1
        rkey = (threads, obs, act, hidden, k, int(p["go_batch"]))
        if rkey not in rates:
            rates[rkey] = _go_rate(obs, act, hidden, k, 50, int(p["go_batch"]))
        peak, rate = peaks[key], rates[rkey]
        args = (t_td3, f_td3, u_td3, f_ef, u_ef, w_go)
        need = needed_rate(*args, a.goal)
        lines.append((env, f"{t_td3 / f_td3 * 1e4:.1f}", f"{t_ef / f_ef * 1e4:.1f}", f"{(t_ef / f_ef) / (t_td3 / f_td3):.3f}",
                      f"{100 * w_go / w_upd:.1f} % ({apps:.0f} GO, {w_go / 1e12:.2f} TFLOP)", f"{peak / 1e9:.1f}",
                      f"{rate / 1e9:.1f} (K={k})", f"{floor_ratio(*args, peak):.3f}", f"{floor_ratio(*args, rate):.3f}",
                      "none: the updates alone exceed it" if math.isinf(need) else f"{need / 1e9:.1f} GFLOP/s = {need / peak:.2f} P"))
        print(f"{env}: threads {threads}, shapes obs {obs} act {act} {hidden}; td3 {f_td3} frames {u_td3:.0f} updates "
              f"{t_td3:.0f} s; serl_os_ef {f_ef} frames {u_ef:.0f} updates {t_ef:.0f} s, {gens} generations with GO")
    print()
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for ln in lines:
        print("| " + " | ".join(ln) + " |")


if __name__ == "__main__":
    main()
