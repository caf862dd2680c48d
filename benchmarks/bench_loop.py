"""Throughput of the in-process loop (`serl-train`): frames/s, TD3 updates/s and wall-clock by phase.

    python benchmarks/bench_loop.py                       # Hopper-v5, serl_os_ef, 10,000 frames
    python benchmarks/bench_loop.py --env Hopper-v5 --frames 20000 --variant td3 --set go_steps=100

Prints one table; the run directory is a normal one (under --out) and can be inspected afterwards.
This is a benchmark, not a test: numbers depend on the machine and its load (printed with them).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from serl_ros.core.metrics import PHASES  # noqa: E402
from serl_ros.train import main as train_main  # noqa: E402


def run_once(env: str, variant: str, frames: int, seed: int, sets: list[str], out: Path) -> dict[str, float]:
    run_dir = out / f"{variant}-{env}-s{seed}-{int(time.time() * 1000)}"
    args = ["--set", f"env_id={env}", "--set", f"variant={variant}", "--set", f"total_frames={frames}",
            "--set", f"seed={seed}", "--set", "learning_starts=1000", "--set", f"test_every={frames}"]
    for s in sets:
        args += ["--set", s]
    t0 = time.perf_counter()
    rc = train_main(args + ["--run-dir", str(run_dir), "--quiet"])
    wall = time.perf_counter() - t0
    if rc != 0:
        raise SystemExit(f"serl-train failed with {rc}")
    with open(run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    res = {"wall_s": wall, "frames": float(rows[-1]["frames"]), "updates": sum(float(r["updates"]) for r in rows),
           "generations": float(len(rows)), "test_score": float(rows[-1]["test_score"] or "nan")}
    for p in PHASES:
        res[f"time_{p}"] = sum(float(r[f"time_{p}"]) for r in rows)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="Hopper-v5")
    ap.add_argument("--variant", default="serl_os_ef")
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], help="extra serl-train parameter")
    ap.add_argument("--out", default=None, help="where run directories go (default: a temp dir)")
    a = ap.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="serl_bench_loop_"))
    print(f"load before: {os.getloadavg()}")
    r = run_once(a.env, a.variant, a.frames, a.seed, a.set, out)
    print(f"load after:  {os.getloadavg()}")
    print(f"\n{a.variant} on {a.env}: {int(r['frames']):,} frames, {int(r['generations'])} generations, "
          f"{int(r['updates']):,} TD3 updates in {r['wall_s']:.1f} s")
    print(f"  frames/s  {r['frames'] / r['wall_s']:8.1f}")
    print(f"  updates/s {r['updates'] / max(r['time_train'], 1e-9):8.1f}  (over the train phase, which includes the RL agent's episodes)")
    print(f"  s per 10,000 frames {10_000 * r['wall_s'] / r['frames']:8.1f}")
    total = sum(r[f"time_{p}"] for p in PHASES)
    print("  phase        seconds   share")
    for p in PHASES:
        print(f"  {p:10s} {r[f'time_{p}']:9.2f} {100 * r[f'time_{p}'] / total:6.1f}%")
    print(f"  final test score {r['test_score']:.1f}   (run directory: {out})")


if __name__ == "__main__":
    main()
