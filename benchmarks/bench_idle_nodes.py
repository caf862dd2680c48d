"""What the other nodes of a run cost the learner while it trains: TD3 updates/s in this process, with a
paused run's nodes idle beside it, frozen or not.

    python benchmarks/bench_idle_nodes.py [--rounds 6] [--seconds 6] [--workers 2] [--threads]

Starts a whole run of config/default.yaml with test/run_system.sh (every node its own process, found
through the ament index, on an isolated ROS domain and a namespace of its own), pauses it after its first
generation through the coordinator's `pause` service, and then runs `serl_ros.core.td3.TD3` updates here
(Hopper shapes, 256-256, batch 256, 2 torch threads: the strict learner's setting) for `--seconds` in
three interleaved conditions:

- frozen: every process of the run stopped (SIGSTOP): nothing of it can wake;
- 1 worker: every process running but rollout_worker_2 (stopped);
- all: every process running (what the learner has beside it while it trains in strict mode: every
  other node waits, with its heartbeat timer, its executor and Fast DDS's threads).

Prints each round's update rate with the run's context switches and CPU over it, then the medians. With
`--threads`, first each thread's context switches and CPU over 10 s with everything running. Every
process of the run is stopped at the end.
"""

from __future__ import annotations

import argparse
import collections
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

HZ = os.sysconf("SC_CLK_TCK")


def run_pids(ns: str) -> dict[str, int]:
    """node name → pid of every process of the run (their command lines name the namespace)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in cmd]
        if f"__ns:={ns}" in args and "python" in args[0] and len(args) > 1:
            # the node's name: its __node remap, else its executable's (the coordinator)
            names = [a[len("__node:="):] for a in args if a.startswith("__node:=")]
            out[names[0] if names else Path(args[1]).name] = int(d.name)
    return out


def thread_stats(pids) -> dict[tuple[int, str, str], tuple[int, int]]:
    """(pid, tid, thread name) → (context switches, CPU ticks) of every thread of `pids`."""
    out = {}
    for pid in pids:
        for t in Path(f"/proc/{pid}/task").glob("*"):
            try:
                n = sum(int(ln.split()[1]) for ln in (t / "status").read_text().splitlines() if "ctxt_switches" in ln)
                st = (t / "stat").read_text().rsplit(")", 1)[1].split()
                out[(pid, t.name, (t / "comm").read_text().strip())] = (n, int(st[11]) + int(st[12]))
            except OSError:
                pass
    return out


def totals(pids) -> tuple[int, float]:
    s = thread_stats(pids)
    return sum(v[0] for v in s.values()), sum(v[1] for v in s.values()) / HZ


def signal_all(pids, sig) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


def pause_run(ns: str, timeout: float = 90.0) -> str:
    """Call the run's pause service from a short-lived rclpy context (gone before the measurements)."""
    import rclpy
    from std_srvs.srv import Trigger

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("bench_idle_client", namespace=f"/bench_idle_{os.getpid()}", context=ctx)
        from rclpy.executors import SingleThreadedExecutor

        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        client = node.create_client(Trigger, f"{ns}/pause")
        if not client.wait_for_service(timeout_sec=timeout):
            raise SystemExit(f"no {ns}/pause service after {timeout:.0f} s")
        fut = client.call_async(Trigger.Request())
        ex.spin_until_future_complete(fut, timeout_sec=30.0)
        if not fut.done():
            raise SystemExit("the pause service did not answer")
        ex.shutdown()
        node.destroy_node()
        return fut.result().message
    finally:
        rclpy.try_shutdown(context=ctx)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", action="store_true", help="also each thread's context switches and CPU")
    args = ap.parse_args()

    import torch

    from serl_ros.core.buffers import ReplayBuffer
    from serl_ros.core.td3 import TD3, TD3Config

    torch.set_num_threads(2)
    ns = f"/bench_idle_{os.getpid()}"
    domain = str(1 + os.getpid() % 101)
    os.environ.update(ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    tmp = Path(tempfile.mkdtemp(prefix="bench_idle_"))
    print("load before:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    proc = subprocess.Popen(["bash", str(REPO / "test" / "run_system.sh"), str(REPO / "config" / "default.yaml"),
                             str(tmp / "run"), str(args.workers), "strict"],
                            env={**os.environ, "SERL_NS": ns}, stdout=open(tmp / "run_system.out", "wb"),
                            stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip
    try:
        print("pause:", pause_run(ns))
        time.sleep(15.0)  # generation 1 ends; the run is paused, every node idle
        pids = run_pids(ns)
        want = {"coordinator", "evolution", "experience_filter", "learner"} | {f"rollout_worker_{k}" for k in range(1, args.workers + 1)}
        if set(pids) != want:
            raise SystemExit(f"the run's processes: {sorted(pids)}, expected {sorted(want)} (see {tmp}/run_system.out)")
        all_pids = list(pids.values())

        n = 100_000
        rb = ReplayBuffer(n, 11, 3)
        rb.add(torch.randn(n, 11), torch.rand(n, 3) * 2 - 1, torch.randn(n), torch.randn(n, 11), (torch.rand(n) < 0.01).float())
        g = torch.Generator().manual_seed(1)
        td3 = TD3(11, 3, 1.0, TD3Config(), seed=0)

        def updates_per_s(seconds: float) -> float:
            k, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                b = rb.sample(256, g)
                td3.update(b.obs, b.act, b.rew, b.next_obs, b.done)
                k += 1
            return k / (time.perf_counter() - t0)

        updates_per_s(3.0)  # warm-up
        if args.threads:
            a = thread_stats(all_pids)
            time.sleep(10.0)
            b = thread_stats(all_pids)
            by_node = {pid: node for node, pid in pids.items()}
            rows = collections.defaultdict(lambda: [0, 0])
            for key, (c, t) in b.items():
                if key in a:
                    r = rows[(by_node[key[0]], key[2])]
                    r[0] += c - a[key][0]
                    r[1] += t - a[key][1]
            print("\nthreads of the paused run, everything running, over 10 s (threads of one name summed):")
            for (node, comm), (c, t) in sorted(rows.items(), key=lambda x: -x[1][0]):
                if c:
                    print(f"  {node:18s} {comm:16s} {c / 10:7.1f} ctx/s {100 * t / HZ / 10:5.2f} % of a core")

        second = pids.get("rollout_worker_2")
        conds = {"frozen": all_pids, "all": []}
        if second is not None:
            conds = {"frozen": all_pids, "1 worker": [second], "all": []}
        rates = {c: [] for c in conds}
        ctx = {c: [] for c in conds}
        cpu = {c: [] for c in conds}
        print()
        for r in range(args.rounds):
            for c, stopped in conds.items():
                signal_all(all_pids, signal.SIGCONT)
                signal_all(stopped, signal.SIGSTOP)
                time.sleep(0.5)
                c0, u0 = totals(all_pids)
                rates[c].append(updates_per_s(args.seconds))
                c1, u1 = totals(all_pids)
                ctx[c].append((c1 - c0) / args.seconds)
                cpu[c].append(100 * (u1 - u0) / args.seconds)
                print(f"round {r + 1} {c:9s} {rates[c][-1]:6.1f} updates/s; the run's processes: {ctx[c][-1]:5.0f} "
                      f"context switches/s, {cpu[c][-1]:4.1f} % of a core", flush=True)
        signal_all(all_pids, signal.SIGCONT)
        print(f"\nmedians over {args.rounds} rounds of {args.seconds:g} s (TD3 2 threads, 256-256, batch 256):")
        base = statistics.median(rates["frozen"])
        for c in conds:
            m = statistics.median(rates[c])
            print(f"  {c:9s} {m:6.1f} updates/s ({m / base:.3f} of frozen); {statistics.median(ctx[c]):.0f} context "
                  f"switches/s, {statistics.median(cpu[c]):.1f} % of a core")
        print("load after:", subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip())
    finally:
        try:
            signal_all(run_pids(ns).values(), signal.SIGCONT)
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=20)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
        for pid in run_pids(ns).values():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


if __name__ == "__main__":
    main()
