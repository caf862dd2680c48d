"""Throughput of the in-process loop (`serl-train`): frames/s, TD3 updates/s and wall-clock by phase.

    python benchmarks/bench_loop.py                       # Hopper-v5, serl_os_ef, 10,000 frames
    python benchmarks/bench_loop.py --env Hopper-v5 --frames 20000 --variant td3 --set go_steps=100
    python benchmarks/bench_loop.py --against 2cf4289 --rounds 3      # this tree beside commit 2cf4289

Every run is `python -m serl_ros.train` in a child process (the same for both sides of a comparison).
With ``--against REV`` the same invocation checks REV out into a temporary git worktree and runs the two
trees alternately (this, REV, REV, this, this, REV, ...) with the same parameters and seed; it prints each
run's seconds per 10,000 frames, the seconds per 10,000 frames after learning starts (the RL-bound part),
the per-phase split of each tree (medians over rounds), and the ratios this/REV.

This is a benchmark, not a test: numbers depend on the machine and its load (printed with them).
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from serl_ros.core.metrics import PHASES  # noqa: E402


def run_once(tree: Path, env: str, variant: str, frames: int, seed: int, learning_starts: int, sets: list[str],
             out: Path, tag: str) -> dict[str, float]:
    """One `serl-train` run of the code in `tree`, in a child process; its totals from metrics.csv."""
    run_dir = out / f"{tag}-{variant}-{env.replace('/', '_')}-s{seed}-{int(time.time() * 1000)}"
    args = ["--set", f"env_id={env}", "--set", f"variant={variant}", "--set", f"total_frames={frames}",
            "--set", f"seed={seed}", "--set", f"learning_starts={learning_starts}", "--set", f"test_every={frames}"]
    for s in sets:
        args += ["--set", s]
    environ = dict(os.environ, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "serl_ros.train", *args, "--run-dir", str(run_dir), "--quiet"],
                          cwd=tree, env=environ, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"serl-train ({tag}) failed with {proc.returncode}:\n{proc.stderr[-3000:]}")
    with open(run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    res = {"process_s": wall, "wall_s": float(rows[-1]["wall_s"]), "frames": float(rows[-1]["frames"]),
           "updates": sum(float(r["updates"]) for r in rows), "generations": float(len(rows)),
           "test_score": float(rows[-1]["test_score"] or "nan")}
    # after learning starts: from the first generation that ended past learning_starts to the end
    late = [r for r in rows if float(r["frames"]) >= learning_starts]
    if len(late) >= 2:
        res["late_s_per_10k"] = 1e4 * (float(late[-1]["wall_s"]) - float(late[0]["wall_s"])) / (
            float(late[-1]["frames"]) - float(late[0]["frames"]))
    else:
        res["late_s_per_10k"] = float("nan")
    for p in PHASES:
        res[f"time_{p}"] = sum(float(r.get(f"time_{p}") or 0.0) for r in rows)
    res["s_per_10k"] = 1e4 * res["wall_s"] / res["frames"]
    return res


def print_one(name: str, r: dict[str, float]) -> None:
    print(f"\n{name}: {int(r['frames']):,} frames, {int(r['generations'])} generations, "
          f"{int(r['updates']):,} TD3 updates in {r['wall_s']:.1f} s ({r['process_s']:.1f} s with start-up)")
    print(f"  frames/s  {r['frames'] / r['wall_s']:8.1f}")
    print(f"  updates/s {r['updates'] / max(r['time_train'], 1e-9):8.1f}  (over the train phase, which includes the RL agent's episodes)")
    print(f"  s per 10,000 frames {r['s_per_10k']:8.1f}   after learning starts {r['late_s_per_10k']:8.1f}")
    print_phases([r])
    print(f"  final test score {r['test_score']:.1f}")


def print_phases(runs: list[dict[str, float]]) -> None:
    med = {p: statistics.median(r[f"time_{p}"] for r in runs) for p in PHASES}
    total = sum(med.values())
    print("  phase        seconds   share")
    for p in PHASES:
        print(f"  {p:10s} {med[p]:9.2f} {100 * med[p] / max(total, 1e-9):6.1f}%")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="Hopper-v5")
    ap.add_argument("--variant", default="serl_os_ef")
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--learning-starts", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], help="extra serl-train parameter NAME=VALUE (both trees)")
    ap.add_argument("--against", metavar="REV", help="also run git revision REV (from a temporary worktree), alternately")
    ap.add_argument("--rounds", type=int, default=1, help="runs of each tree (with --against)")
    ap.add_argument("--out", default=None, help="where run directories go (default: a temp dir)")
    a = ap.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="serl_bench_loop_"))
    out.mkdir(parents=True, exist_ok=True)
    common = (a.env, a.variant, a.frames, a.seed, a.learning_starts, a.set, out)
    head = subprocess.run(["git", "-C", str(REPO), "describe", "--always", "--dirty"], capture_output=True, text=True).stdout.strip()
    print(f"this tree: {REPO} ({head or 'not a git checkout'}); load before: {os.getloadavg()}")
    if not a.against:
        r = run_once(REPO, *common, tag="this")
        print(f"load after:  {os.getloadavg()}")
        print_one(f"{a.variant} on {a.env}", r)
        print(f"  (run directory: {out})")
        return

    wt = Path(tempfile.mkdtemp(prefix="serl_bench_rev_")) / "rev"
    rev = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", a.against], capture_output=True, text=True)
    if rev.returncode != 0:
        raise SystemExit(f"--against {a.against!r}: not a revision of {REPO} ({rev.stderr.strip()})")
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(wt), a.against], check=True,
                   capture_output=True)
    try:
        mine: list[dict[str, float]] = []
        theirs: list[dict[str, float]] = []
        for i in range(a.rounds):
            order = [("this", REPO, mine), (rev.stdout.strip(), wt, theirs)]
            if i % 2:
                order.reverse()
            for tag, tree, acc in order:
                r = run_once(tree, *common, tag=tag)
                acc.append(r)
                print(f"round {i + 1} {tag:>9s}: {r['s_per_10k']:7.1f} s / 10,000 frames, after learning starts "
                      f"{r['late_s_per_10k']:7.1f}, final test {r['test_score']:8.1f}", flush=True)
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(wt)], capture_output=True)
        shutil.rmtree(wt.parent, ignore_errors=True)
    print(f"load after: {os.getloadavg()}")
    for name, runs in (("this tree", mine), (f"{a.against} ({rev.stdout.strip()})", theirs)):
        print(f"\n{name}: median of {len(runs)} runs of {a.variant} on {a.env}, {a.frames:,} frames, seed {a.seed}")
        print(f"  s per 10,000 frames {statistics.median(r['s_per_10k'] for r in runs):8.1f}   after learning starts "
              f"{statistics.median(r['late_s_per_10k'] for r in runs):8.1f}")
        print_phases(runs)
    whole = [m["s_per_10k"] / t["s_per_10k"] for m, t in zip(mine, theirs)]
    late = [m["late_s_per_10k"] / t["late_s_per_10k"] for m, t in zip(mine, theirs)]
    print(f"\nratio this/{a.against}, seconds per 10,000 frames: whole run {statistics.median(whole):.3f} "
          f"(rounds {', '.join(f'{x:.3f}' for x in whole)}); after learning starts {statistics.median(late):.3f} "
          f"(speed-up {1 / statistics.median(late):.2f}x)")
    print(f"(run directories: {out})")


if __name__ == "__main__":
    main()
