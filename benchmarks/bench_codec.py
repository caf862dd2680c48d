#!/usr/bin/env python3
"""The codec's encode and decode speed on the messages a Hopper-v5 run sends, against another revision.

    python benchmarks/bench_codec.py                     # this tree only
    python benchmarks/bench_codec.py --against 383e86e   # and 383e86e (a git worktree of it), alternately

Each message kind is encoded and decoded many times in a fresh interpreter per round (the best of 5 batches
of calls); rounds of this tree and of REV alternate (ABAB...) so that the machine's load falls on both alike,
and the median of the rounds is printed with the ratio (this tree / REV: below 1 is faster). The messages are the ones of a Hopper-v5 run
with the project's settings (obs 11, act 3, the 256-256 actor of 69,635 parameters, 5 evaluation episodes
of 200 steps per rollout job). Only the codec's public functions are used, so any revision since the codec
existed can be measured. This is a benchmark, not a test: the numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

# one round in a fresh interpreter: imports the codec of the tree it runs in (argv[1]) and prints JSON
ROUND = r'''
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from serl_ros import codec

S = codec.load_schemas(sys.argv[1] + "/msg_schemas")
rng = np.random.default_rng(0)
OBS, ACT, PARAMS, EP, STEPS = 11, 3, 69635, 5, 200  # PARAMS: serl_ros.core.td3.make_actor(11, 3, 1.0)
T = EP * STEPS
traj = {"obs": rng.standard_normal((T, OBS)), "act": rng.standard_normal((T, ACT)), "rew": rng.standard_normal((T, 1)),
        "next_obs": rng.standard_normal((T, OBS)), "done": np.zeros((T, 1))}
episodes = dict(returns=[float(r) for r in rng.standard_normal(EP) * 300], lengths=[STEPS] * EP, truncated=[False] * EP)
job = dict(job_id="3f9c2a1be47d-g12-evaluate-4.r1", generation=12, kind="evaluate", index=4, worker="rollout_worker_1")
cases = {
    "jobs": ("jobs", dict(job, episodes=EP, noise=0.0, seed=3, seed_generation=12),
             {"params": rng.standard_normal((1, PARAMS))}),
    "rollouts": ("rollouts", dict(job, **episodes), traj),
    "kept": ("kept", dict(job, **episodes), traj),
    "rl_actor": ("rl_actor", dict(version=40, updates=120000, generation=12, attempt=1),
                 {"params": rng.standard_normal((1, PARAMS))}),
    "learner_requests": ("learner_requests", dict(request_id="3f9c2a1be47d-g12-train", op="train", generation=12,
                         frames=120000, t_frac=0.4, expect_rl=[f"3f9c2a1be47d-g12-rl-{i}" for i in range(2)],
                         expect_kept=[f"3f9c2a1be47d-g12-evaluate-{i}" for i in range(5)]), None),
    "learner_reports": ("learner_reports", dict(request_id="3f9c2a1be47d-g12-train", op="train", generation=12,
                        updates=10000, m=0.6, critic_loss=12.5, rb_rl=60000, rb_pop=60000, total_updates=120000,
                        actor_version=40), None),
    "filter_decisions": ("filter_decisions", dict(generation=12, phase="evaluate", best_fitness=1020.5, decisions=[
        dict(job_id=f"3f9c2a1be47d-g12-evaluate-{i}", index=i, fitness=900.0 + i, accepted=i < 3) for i in range(10)]),
        None),
    "status": ("status", dict(state="running", generation=12, frames=120000, total_frames=300000, test_score=1010.2,
               nodes={n: "ok" for n in ("evolution", "learner", "experience_filter", "rollout_worker_1",
                                        "rollout_worker_2")}, message=""), None),
}
dims = {"obs_dim": OBS, "act_dim": ACT, "n_params": PARAMS}
n = int(sys.argv[2])
out = {}
for name, (schema_name, header, segments) in cases.items():
    schema = S[schema_name]
    encode = (lambda: codec.encode(schema, header, segments, dims)) if segments else (lambda: codec.encode_json(schema, header))
    msg = encode()
    decode = (lambda: codec.decode(schema, msg, dims)) if segments else (lambda: codec.decode_json(schema, msg))
    reps = n if not segments or name.startswith("learner") else max(n // 10, 20)
    for label, fn in (("encode", encode), ("decode", decode)):
        fn()
        best = float("inf")
        for _ in range(5):  # the best of 5 batches: the cost of the call, less what the load adds
            t0 = time.perf_counter()
            for _ in range(reps // 5 or 1):
                fn()
            best = min(best, (time.perf_counter() - t0) / (reps // 5 or 1))
        out[f"{name} {label}"] = best * 1e6
print(json.dumps(out))
'''


def run_round(tree: Path, n: int) -> dict[str, float]:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-c", ROUND, str(tree), str(n)], capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise SystemExit(f"bench_codec: the round in {tree} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--against", metavar="REV", help="also measure this git revision (a worktree of it), alternately")
    p.add_argument("--rounds", type=int, default=5, help="rounds per tree (default 5)")
    p.add_argument("-n", type=int, default=2000, help="calls per small message and round (large ones: n/10)")
    a = p.parse_args(argv)
    trees = {"this tree": REPO}
    tmp = None
    if a.against:
        tmp = tempfile.mkdtemp(prefix="serl_bench_codec_")
        wt = Path(tmp) / "rev"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(wt), a.against], check=True,
                       capture_output=True)  # fmt: skip
        trees[a.against] = wt
    try:
        load = os.getloadavg()[0]
        print(f"bench_codec: {a.rounds} rounds per tree, alternating; load average {load:.2f} at the start")
        results: dict[str, list[dict[str, float]]] = {k: [] for k in trees}
        for _ in range(a.rounds):
            for name, tree in trees.items():
                results[name].append(run_round(tree, a.n))
        keys = list(results["this tree"][0])
        med = {name: {k: statistics.median(r[k] for r in rs) for k in keys} for name, rs in results.items()}
        head = f"{'message':<26}{'this tree us':>14}"
        if a.against:
            head += f"{a.against + ' us':>16}{'ratio':>8}"
        print(head)
        for k in keys:
            line = f"{k:<26}{med['this tree'][k]:>14.1f}"
            if a.against:
                other = med[a.against][k]
                line += f"{other:>16.1f}{med['this tree'][k] / other:>8.2f}"
            print(line)
        if a.against:
            dec = [med["this tree"][k] / med[a.against][k] for k in keys if k.endswith("decode")]
            enc = [med["this tree"][k] / med[a.against][k] for k in keys if k.endswith("encode")]
            print(f"geometric mean ratio: decode {statistics.geometric_mean(dec):.3f}, "
                  f"encode {statistics.geometric_mean(enc):.3f} (this tree / {a.against})")  # fmt: skip
        print(f"load average {os.getloadavg()[0]:.2f} at the end")
    finally:
        if tmp:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(Path(tmp) / "rev")],
                           capture_output=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
