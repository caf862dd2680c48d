"""The same config through `serl-train` and through the node system (strict and async, 1 and 2 workers).

    python benchmarks/bench_nodes.py                 # Hopper-v5, serl_os_ef, 6,000 frames
    python benchmarks/bench_nodes.py --frames 12000 --repeat 3   # 3 interleaved rounds, medians
    python benchmarks/bench_nodes.py --setups inprocess strict-1 spawn-1   # spawn-K: the main job's way

Setups: `inprocess` (serl-train in a subprocess); `strict-K` and `async-K` (K workers, every node started
at once by test/run_system.sh, the coordinator with spawn:=false); `spawn-K` (the README's main job: the
coordinator alone, spawning the other nodes, strict mode).

Prints, per setup: wall-clock (end to end, and the generations alone), frames/s, TD3 updates/s, the test
score, seconds by phase, and the messaging cost per generation (encode + transport + decode, measured from
the nodes' own traces: SERL_ROS_TRACE, see docs/system.md); then the codec's own encode/decode time for one
Hopper job and one 1,000-step rollout. Every node is a separate process on this machine (2 cores shared by
all), on an isolated ROS domain. This machine's speed drifts by up to 20 % between minutes: use --repeat.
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

from serl_ros.core.metrics import PHASES  # noqa: E402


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


def messaging(trace_dir: Path, gens: int) -> dict[str, float]:
    """Seconds per generation that messages spent between nodes, from the SERL_ROS_TRACE files: for every job,
    evolution's publish to the worker's decoded copy plus the end of the episodes to evolution's decoded
    result (encode + transport + decode both ways, with the wait in the receiving executor); for every train
    request, the request's way in and the report's way back; for GO, the group's round trip less the learner's
    compute (both traced with the id go-<generation>). Jobs queued at a busy worker are not counted (that wait is work, not messaging)."""
    ev: dict[str, dict[str, float]] = {}
    for f in trace_dir.glob("*.trace"):
        for line in f.read_text().splitlines():
            t, e, *i = line.split()
            ev.setdefault(i[0] if i else "", {})[e] = float(t)
    jobs = train = go = 0.0
    for i, e in ev.items():
        if {"job_out", "job_in", "ran", "result_in"} <= e.keys():
            jobs += (e["job_in"] - e["job_out"]) + (e["result_in"] - e["ran"])
        elif {"train_out", "train_in", "train_done", "train_back"} <= e.keys():
            train += (e["train_in"] - e["train_out"]) + (e["train_back"] - e["train_done"])
        elif {"go_out", "go_start", "go_done", "go_back"} <= e.keys():  # one generation's GO group
            go += (e["go_back"] - e["go_out"]) - (e["go_done"] - e["go_start"])
    n = max(gens, 1)
    return {"jobs": jobs / n, "train": train / n, "go": go / n, "total": (jobs + train + go) / n}


def run_setup(setup: str, params: Path, d: Path, env: dict) -> float | None:
    t0 = time.perf_counter()
    if setup == "inprocess":
        cmd = [sys.executable, "-m", "serl_ros.train", "--config", str(params), "--run-dir", str(d), "--quiet"]
        rc = subprocess.run(cmd, cwd=REPO, env={**env, "PYTHONPATH": str(REPO)}, capture_output=True, text=True)
    else:
        mode, workers = setup.split("-")
        trace = Path(str(d) + ".trace")
        trace.mkdir(parents=True, exist_ok=True)
        ns = f"/bench_{setup.replace('-', '_')}"
        if mode == "spawn":  # the README's main job: the coordinator starts the others (strict mode)
            cmd = [str(REPO / "scripts" / "ros2run"), "serl_ros", "coordinator", "--ros-args", "--params-file", str(params),
                   "-p", f"run_dir:={d}", "-p", f"workers:={workers}", "-p", f"namespace:={ns}"]
        else:
            cmd = [str(REPO / "test" / "run_system.sh"), str(params), str(d), workers, mode]
        rc = subprocess.run(cmd, env={**env, "SERL_NS": ns, "SERL_ROS_TRACE": str(trace)}, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if rc.returncode != 0:
        print(f"{setup}: failed ({rc.returncode}): {rc.stdout[-1500:]} {rc.stderr[-1500:]}")
        return None
    return wall


def walls(rs: list[dict]) -> str:
    return " ".join(f"{r['wall']:.1f}" for r in rs)


def paired(rs: list[dict], base: list[dict]) -> str:
    """Each round's wall-clock over the in-process run of the same round."""
    by_round = {b["round"]: b["wall"] for b in base}
    return " ".join(f"{r['wall'] / by_round[r['round']]:.2f}" for r in rs if r["round"] in by_round)


def median(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[len(xs) // 2] if len(xs) % 2 else 0.5 * (xs[len(xs) // 2 - 1] + xs[len(xs) // 2])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(REPO / "config" / "default.yaml"))
    ap.add_argument("--frames", type=int, default=6000)
    ap.add_argument("--setups", nargs="+", default=["inprocess", "strict-1", "strict-2", "async-1", "async-2"])
    ap.add_argument("--repeat", type=int, default=1, help="rounds of all setups, interleaved; medians are reported")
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
    runs: dict[str, list[dict]] = {s: [] for s in a.setups}
    for k in range(a.repeat):
        for setup in a.setups:
            d = out / f"{setup}.{k}"
            wall = run_setup(setup, params, d, env)
            if wall is None:
                continue
            r = summarize(setup, d, wall)
            r["round"] = k
            if setup != "inprocess":
                r["msg"] = messaging(Path(str(d) + ".trace"), r["gens"])
            runs[setup].append(r)
            print(f"  round {k + 1}: {setup}: {wall:.1f} s (generations {r['gen_wall']:.1f} s)", flush=True)
    base = runs.get("inprocess") or []
    b_wall = median([r["wall"] for r in base]) if base else float("nan")
    b_gen = median([r["gen_wall"] for r in base]) if base else float("nan")
    print(f"\nmedians over {a.repeat} round(s); x: ratio to in-process (end to end / generations only); paired x: "
          "each round's wall-clock over the in-process run of the same round (the machine drifts between rounds)")
    print(f"{'setup':10s} {'wall s':>8s} {'x':>5s} {'gen s':>7s} {'x':>5s} {'frames':>7s} {'frames/s':>9s} {'updates':>8s} "
          f"{'upd/s':>7s} {'gens':>5s} {'msg s/gen':>9s} {'test':>8s}  walls  paired x")
    for setup, rs in runs.items():
        if not rs:
            continue
        w, g = median([r["wall"] for r in rs]), median([r["gen_wall"] for r in rs])
        fr, up = rs[0]["frames"], rs[0]["updates"]
        msg = median([r["msg"]["total"] for r in rs]) if "msg" in rs[0] else float("nan")
        print(f"{setup:10s} {w:8.1f} {w / b_wall:5.2f} {g:7.1f} {g / b_gen:5.2f} {fr:7d} {fr / w:9.1f} {up:8d} {up / w:7.1f} "
              f"{rs[0]['gens']:5d} {msg:9.3f} {rs[0]['test']:>8s}  {walls(rs)}  {paired(rs, base)}")
    print(f"\nseconds by phase, medians (as the evolution node or serl-train times them; train = RL episode + TD3 "
          f"updates, with the learner's reply)\n{'setup':10s} " + " ".join(f"{p:>8s}" for p in PHASES) + f" {'upd/s in train':>15s}")
    for setup, rs in runs.items():
        if not rs:
            continue
        ph = {p: median([r["phases"][p] for r in rs]) for p in PHASES}
        ups = rs[0]["updates"] / ph["train"] if ph["train"] > 0 else float("nan")
        print(f"{setup:10s} " + " ".join(f"{ph[p]:8.1f}" for p in PHASES) + f" {ups:15.1f}")
    print("\nmessaging per generation, medians (encode + transport + decode, from the nodes' traces), seconds")
    for setup, rs in runs.items():
        if rs and "msg" in rs[0]:
            print(f"{setup:10s} " + "  ".join(f"{k} {median([r['msg'][k] for r in rs]):.3f}" for k in ("jobs", "train", "go", "total")))
    t_job, t_roll = codec_cost()
    print(f"\ncodec: encode+decode of one Hopper job (70k params) {1e3 * t_job:.2f} ms; "
          f"of one 1,000-step rollout {1e3 * t_roll:.2f} ms")
    print("wall s: the whole command, with process start-up, discovery and the final checkpoint; gen s: the sum of "
          "the generations' own time (metrics.csv wall_s).")


if __name__ == "__main__":
    main()
