"""The throughput measurements on a GPU machine: TD3 updates/s and serl-train frames/s, CPU against CUDA.

    python benchmarks/bench_gpu.py                    # every device torch sees (cpu, and cuda when present)
    python benchmarks/bench_gpu.py --devices cuda --frames 20000 --env HalfCheetah-v5

Prepared for a machine with a CUDA GPU (the learner's `device` parameter: TD3 updates and the gradient
operator run there; rollouts, the population and the buffers stay in host memory and batches travel). It
runs on a CPU-only machine too (cuda is then reported as absent), so the script itself is tested here.
Prints, per device: TD3 updates/s at batch 256 with 256-256 networks (Hopper shapes), then a serl-train
run's frames/s, updates/s over its train phase, and seconds per phase. Numbers, not pass/fail.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from serl_ros.core.buffers import Batch  # noqa: E402
from serl_ros.core.metrics import PHASES  # noqa: E402
from serl_ros.core.td3 import TD3, TD3Config  # noqa: E402
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loop import run_once  # noqa: E402  (one serl-train run and its per-phase totals)


def td3_rate(device: str, seconds: float, batch: int) -> float:
    agent = TD3(11, 3, 1.0, TD3Config(hidden=(256, 256), batch_size=batch), seed=0, device=device)
    g = torch.Generator().manual_seed(0)
    host = [Batch(torch.randn(batch, 11, generator=g), torch.rand(batch, 3, generator=g) * 2 - 1, torch.randn(batch, generator=g),
                  torch.randn(batch, 11, generator=g), torch.zeros(batch)) for _ in range(16)]
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    for b in host[:8]:  # warm-up (kernels, allocator)
        b = b.to(device)
        agent.update(b.obs, b.act, b.rew, b.next_obs, b.done)
    sync()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        b = host[n % len(host)].to(device)  # a host batch travels each step, as in the learner
        agent.update(b.obs, b.act, b.rew, b.next_obs, b.done)
        n += 1
    sync()
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", nargs="+", default=None, help="default: cpu, and cuda when torch sees a GPU")
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds of TD3 updates per device")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--env", default="Hopper-v5")
    ap.add_argument("--variant", default="serl_os_ef")
    ap.add_argument("--frames", type=int, default=10000, help="serl-train frames per device (0: skip)")
    args = ap.parse_args()
    devices = args.devices or (["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
    print(f"torch {torch.__version__}, {os.cpu_count()} CPUs, CUDA available: {torch.cuda.is_available()}"
          + (f" ({torch.cuda.get_device_name(0)})" if torch.cuda.is_available() else ""))
    for dev in devices:
        if dev.startswith("cuda") and not torch.cuda.is_available():
            print(f"{dev}: absent (this torch sees no CUDA GPU)")
            continue
        print(f"{dev}: TD3 {td3_rate(dev, args.seconds, args.batch):8.1f} updates/s (batch {args.batch}, 256-256)")
    if args.frames:
        with tempfile.TemporaryDirectory() as tmp:
            for dev in devices:
                if dev.startswith("cuda") and not torch.cuda.is_available():
                    continue
                r = run_once(args.env, args.variant, args.frames, 0, [f"device={dev}", "test_episodes=1"], Path(tmp))
                ups = r["updates"] / r["time_train"] if r["time_train"] > 0 else float("nan")
                phases = ", ".join(f"{p} {r[f'time_{p}']:.1f}" for p in PHASES)
                print(f"{dev}: serl-train {args.variant} on {args.env}, {int(r['frames']):,} frames in {r['wall_s']:.1f} s = "
                      f"{r['frames'] / r['wall_s']:.1f} frames/s, {r['wall_s'] / r['frames'] * 1e4:.1f} s per 10k frames, "
                      f"{ups:.1f} updates/s in train; seconds by phase: {phases}")


if __name__ == "__main__":
    main()
