"""What `record=true` (a rosbag2 bag of the run, serl_ros/bag.py) costs a generation of serl-train.

    python benchmarks/bench_record.py                      # Hopper-v5, serl_os_ef, 6,000 frames, 3 rounds
    python benchmarks/bench_record.py --frames 10000 --rounds 5
    python benchmarks/bench_record.py --rounds 0           # only the direct timing of the bag writes

First, the direct cost: 200 generations' worth of bag writes (status, metrics, and a Hopper 256-256 RL actor
of 69,635 floats, as if synchronized in every generation) into a bag, timed per generation.

Each round runs the same seed with record off and on (in alternating order) and compares the median
generation time (metrics.csv wall_s); it also times every bag write of the recorded runs directly (the
recorder's own seconds per generation, which the machine's load barely moves). The goal: a recording never
slows a generation by more than 2 %. A benchmark, not a test: it prints numbers and the load beside them.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import serl_ros.bag as bag  # noqa: E402
from serl_ros.train import main as train_main  # noqa: E402

SPENT: list[float] = []  # seconds of each TrainRecorder.generation call
_orig = bag.TrainRecorder.generation


def _timed(self, *a, **k):
    t0 = time.perf_counter()
    _orig(self, *a, **k)
    SPENT.append(time.perf_counter() - t0)


bag.TrainRecorder.generation = _timed


def one(env: str, frames: int, seed: int, record: bool, out: Path) -> list[float]:
    d = out / f"{'rec' if record else 'off'}-{seed}-{time.time_ns()}"
    args = ["--set", f"env_id={env}", "--set", f"total_frames={frames}", "--set", f"seed={seed}",
            "--set", "learning_starts=1000", "--set", f"test_every={frames}", "--set", f"record={str(record).lower()}",
            "--run-dir", str(d), "--quiet"]
    if train_main(args) != 0:
        raise SystemExit("serl-train failed")
    with open(d / "metrics.csv", newline="") as f:
        wall = [float(r["wall_s"]) for r in csv.DictReader(f)]
    return [b - a for a, b in zip([0.0] + wall[:-1], wall)]


def direct(n: int = 200) -> list[float]:
    """Seconds per generation of TrainRecorder.generation with a Hopper-sized actor synchronized each time."""
    import types

    import numpy as np

    from serl_ros.core.config import from_dict
    from serl_ros.core.metrics import GenerationStats

    size = 11 * 256 + 256 + 256 * 256 + 256 + 256 * 3 + 3
    rng = np.random.default_rng(0)
    learner = types.SimpleNamespace(td3=types.SimpleNamespace(total_updates=1000),
                                    actor_params=lambda: rng.random(size, dtype=np.float32))
    trainer = types.SimpleNamespace(learner=learner, last_test_score=float("nan"), done=False)
    rec = bag.TrainRecorder(tempfile.mkdtemp(prefix="bench_record_direct_"), 1)
    cfg, out = from_dict({}), []
    for g in range(1, n + 1):
        st = GenerationStats()
        st.generation, st.frames, st.synced = g, 1000 * g, 1
        t0 = time.perf_counter()
        _orig(rec, cfg, st, trainer)
        out.append(time.perf_counter() - t0)
    rec.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="Hopper-v5")
    ap.add_argument("--frames", type=int, default=6000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print("load before:", subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip())
    d = sorted(direct())
    print(f"direct: bag writes per generation (status, metrics, a 69,635-float actor): median {1e3 * d[len(d) // 2]:.2f} ms, "
          f"p90 {1e3 * d[int(0.9 * len(d))]:.2f} ms")
    if args.rounds == 0:
        return
    out = Path(tempfile.mkdtemp(prefix="bench_record_"))
    ratios, per_gen = [], []
    for r in range(args.rounds):
        order = (False, True) if r % 2 == 0 else (True, False)
        med = {}
        for rec in order:
            n0 = len(SPENT)
            gens = one(args.env, args.frames, args.seed, rec, out)
            med[rec] = statistics.median(gens[1:])  # the first generation holds the start-up
            if rec:
                per_gen.append(statistics.median(SPENT[n0:]) / med[rec])
        ratios.append(med[True] / med[False])
        print(f"round {r + 1}: median generation {med[False]:.3f} s off, {med[True]:.3f} s recording "
              f"(ratio {ratios[-1]:.3f}); bag writes {100 * per_gen[-1]:.3f} % of a generation")
    print(f"median ratio recording/off: {statistics.median(ratios):.3f}; bag writes: median "
          f"{1e3 * statistics.median(SPENT):.2f} ms per generation, {100 * statistics.median(per_gen):.3f} % of one "
          "(goal: <= 2 %)")
    print("load after:", subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip())


if __name__ == "__main__":
    main()
