"""The same config through `serl-train` and through the node system (strict and async, 1 and 2 workers).

    python benchmarks/bench_nodes.py                 # Hopper-v5, serl_os_ef, 6,000 frames
    python benchmarks/bench_nodes.py --frames 12000 --config config/default.yaml

Prints, per setup: wall-clock, frames/s, TD3 updates/s, the test score, and for strict mode the messaging
cost per generation (node-system wall − in-process wall, over the generations: encode + transport + decode +
waiting); then the codec's own encode/decode time for one Hopper job and one 1,000-step rollout.
Every node is a separate process on this machine (2 cores shared by all), on an isolated ROS domain.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from serl_ros.core.loop import PHASES  # noqa: E402


def metrics(run_dir: Path) -> list[dict]:
    with open(run_dir / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def summarize(name: str, run_dir: Path, wall: float) -> dict:
    rs = metrics(run_dir)
    frames = int(rs[-1]["frames"])
    updates = sum(int(r["updates"]) for r in rs)
    return {"name": name, "wall": wall, "frames": frames, "gens": len(rs), "updates": updates,
            "test": rs[-1]["test_score"], "rows": rs, "gen_wall": float(rs[-1]["wall_s"]),
            "phases": {p: sum(float(r[f"time_{p}"]) for r in rs) for p in PHASES}}


def codec_cost() -> tuple[float, float]:
    import numpy as np

    from serl_ros.codec import decode, encode, load_schemas

    s = load_schemas()
    n_params = 11 * 256 + 256 + 256 * 256 + 256 + 256 * 3 + 3
    job = {"job_id": "g1-evaluate-0", "seed": 0, "generation": 1, "kind": "evaluate", "index": 0, "episodes": 1,
           "noise": 0.0, "worker": "rollout_worker_1", "seed_generation": 1}
    params = np.random.default_rng(0).normal(size=n_params).astype(np.float32)
    T = 1000
    roll = {"job_id": "g1-evaluate-0", "generation": 1, "kind": "evaluate", "index": 0, "worker": "w",
            "returns": [1.0], "lengths": [T], "truncated": [True]}
    seg = {"obs": np.zeros((T, 11), np.float32), "act": np.zeros((T, 3), np.float32), "rew": np.zeros(T, np.float32),
           "next_obs": np.zeros((T, 11), np.float32), "done": np.zeros(T, np.float32)}
    reps = 50
    t0 = time.perf_counter()
    for _ in range(reps):
        decode(s["jobs"], encode(s["jobs"], job, {"params": params}), {"n_params": n_params})
    t_job = (time.perf_counter() - t0) / reps
    t0 = time.perf_counter()
    for _ in range(reps):
        decode(s["rollouts"], encode(s["rollouts"], roll, seg), {"obs_dim": 11, "act_dim": 3})
    t_roll = (time.perf_counter() - t0) / reps
    return t_job, t_roll


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(REPO / "config" / "default.yaml"))
    ap.add_argument("--frames", type=int, default=6000)
    ap.add_argument("--setups", nargs="+", default=["inprocess", "strict-1", "strict-2", "async-1", "async-2"])
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="serl_bench_nodes_"))
    out.mkdir(parents=True, exist_ok=True)
    from serl_ros.core.config import read_params_file

    values = {**read_params_file(a.config), "total_frames": a.frames, "learning_starts": min(1000, a.frames // 4),
              "test_every": a.frames}
    params = out / "params.yaml"
    params.write_text("/**:\n  ros__parameters:\n" + "".join(f"    {k}: {v}\n" for k, v in values.items()))
    print(f"config {a.config} with {values['total_frames']} frames; runs under {out}; load {os.getloadavg()}")
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(1 + os.getpid() % 101)}
    results = []
    for setup in a.setups:
        d = out / setup
        t0 = time.perf_counter()
        if setup == "inprocess":
            cmd = [sys.executable, "-m", "serl_ros.train", "--config", str(params), "--run-dir", str(d), "--quiet"]
            rc = subprocess.run(cmd, cwd=REPO, env={**env, "PYTHONPATH": str(REPO)}, capture_output=True, text=True)
        else:
            mode, workers = setup.split("-")
            cmd = [str(REPO / "test" / "run_system.sh"), str(params), str(d), workers, mode]
            rc = subprocess.run(cmd, env={**env, "SERL_NS": f"/bench_{setup.replace('-', '_')}"}, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if rc.returncode != 0:
            print(f"{setup}: failed ({rc.returncode}): {rc.stdout[-1500:]} {rc.stderr[-1500:]}")
            continue
        results.append(summarize(setup, d, wall))
        print(f"  {setup}: {wall:.1f} s", flush=True)
    base = next((r for r in results if r["name"] == "inprocess"), None)
    print(f"\n{'setup':10s} {'wall s':>8s} {'x in-proc':>9s} {'frames':>7s} {'frames/s':>9s} {'updates':>8s} {'upd/s':>7s} "
          f"{'gens':>5s} {'msg s/gen':>9s} {'gen s':>7s} {'x':>5s} {'test':>8s}")
    for r in results:
        ratio = r["wall"] / base["wall"] if base else float("nan")
        per_gen = (r["wall"] - base["wall"]) / r["gens"] if base and r["name"].startswith("strict") else float("nan")
        print(f"{r['name']:10s} {r['wall']:8.1f} {ratio:9.2f} {r['frames']:7d} {r['frames'] / r['wall']:9.1f} "
              f"{r['updates']:8d} {r['updates'] / r['wall']:7.1f} {r['gens']:5d} {per_gen:9.3f} {r['gen_wall']:7.1f} "
              f"{r['gen_wall'] / base['gen_wall'] if base else float('nan'):5.2f} {r['test']:>8s}")
    print(f"\nseconds by phase (as the evolution node or serl-train times them; train = RL episode + TD3 updates, "
          f"with the learner's reply)\n{'setup':10s} " + " ".join(f"{p:>8s}" for p in PHASES) + f" {'upd/s in train':>15s}")
    for r in results:
        ups = r["updates"] / r["phases"]["train"] if r["phases"]["train"] > 0 else float("nan")
        print(f"{r['name']:10s} " + " ".join(f"{r['phases'][p]:8.1f}" for p in PHASES) + f" {ups:15.1f}")
    t_job, t_roll = codec_cost()
    print(f"\ncodec: encode+decode of one Hopper job (70k params) {1e3 * t_job:.2f} ms; "
          f"of one 1,000-step rollout {1e3 * t_roll:.2f} ms")
    print("wall s: the whole command, with process start-up, discovery and the final checkpoint; gen s: the sum of "
          "the generations' own time (metrics.csv wall_s), and x its ratio to in-process.")


if __name__ == "__main__":
    main()
