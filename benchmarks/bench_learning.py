"""Learning check: TD3 and SERL-OS-EF on InvertedPendulum-v5 and Hopper-v5 at a small budget.

    python benchmarks/bench_learning.py                         # the budgets below, seed 0
    python benchmarks/bench_learning.py --seeds 0 1 2 --frames-hopper 30000

Prints the test score (5 noiseless episodes of the champion) reached at each test point and at the end.
The budgets fit a few minutes each on 2 cores; they are two orders of magnitude below the paper's.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from serl_ros.train import main as train_main  # noqa: E402


def run(env: str, variant: str, frames: int, seed: int, out: Path, extra: list[str]) -> tuple[list[tuple[int, float]], float]:
    d = out / f"{variant}-{env}-s{seed}"
    sets = [f"env_id={env}", f"variant={variant}", f"total_frames={frames}", f"seed={seed}",
            "learning_starts=1000", f"test_every={max(frames // 5, 1)}"] + extra
    args = [x for s in sets for x in ("--set", s)]
    t0 = time.perf_counter()
    if train_main(args + ["--run-dir", str(d), "--quiet"]) != 0:
        raise SystemExit("serl-train failed")
    wall = time.perf_counter() - t0
    with open(d / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return [(int(r["frames"]), float(r["test_score"])) for r in rows if r["test_score"]], wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--frames-pendulum", type=int, default=6000)
    ap.add_argument("--frames-hopper", type=int, default=15000)
    ap.add_argument("--variants", nargs="+", default=["td3", "serl_os_ef"])
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="serl_bench_learning_"))
    print(f"run directories under {out}")
    print(f"{'env':22s} {'variant':11s} {'seed':>4s} {'frames':>7s} {'wall s':>7s}  final test   (test score at frames...)")
    for env, frames in (("InvertedPendulum-v5", a.frames_pendulum), ("Hopper-v5", a.frames_hopper)):
        for variant in a.variants:
            for seed in a.seeds:
                curve, wall = run(env, variant, frames, seed, out, [])
                pts = "  ".join(f"{fr}:{sc:.0f}" for fr, sc in curve)
                print(f"{env:22s} {variant:11s} {seed:4d} {frames:7d} {wall:7.0f}  {curve[-1][1]:10.1f}   ({pts})", flush=True)


if __name__ == "__main__":
    main()
