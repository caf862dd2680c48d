"""What the node-system tests share: the tiny config every one of them runs, and process bookkeeping."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

# A run of a few seconds: Hopper with 60-step episodes, a population of 4 and 32-32 networks.
TINY = {
    "env_id": "Hopper-v5", "total_frames": 1500, "max_episode_steps": 60, "population_size": 4, "elites": 1,
    "hidden_sizes": "[32, 32]", "batch_size": 32, "learning_starts": 200, "n_m": 32, "go_steps": 5, "go_batch": 32,
    "test_every": 500, "test_episodes": 2, "ppo_steps_per_update": 4, "ppo_minibatch": 2, "rb_rl_size": 3000,
    "rb_pop_size": 3000, "individual_buffer_size": 500, "torch_threads": 1, "seed": 3,
}


def params_text(**over) -> str:
    """TINY (with overrides) as a ROS 2 parameters file, the one format serl-train and every node read."""
    values = {**TINY, **over}
    return "/**:\n  ros__parameters:\n" + "".join(f"    {k}: {v}\n" for k, v in values.items())


def leftover_processes(marker: str) -> list[str]:
    """'pid: command line' of every process (but this one) whose command line names `marker` (a run's
    namespace) as a whole word."""
    needle = marker.encode()
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        if re.search(re.escape(needle) + rb"(?![A-Za-z0-9_])", cmd):
            found.append(f"{d.name}: " + cmd.replace(b"\0", b" ").decode(errors="replace"))
    return found


def stop_process_group(proc: subprocess.Popen) -> None:
    """Teardown after a failure: SIGTERM to the run's process group (which we started), then SIGKILL."""
    if proc.poll() is not None:
        return
    for sig, wait in ((signal.SIGTERM, 20), (signal.SIGKILL, 5)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            pass


def run_report(out_path: Path, run_dir: Path) -> str:
    """For a failure message: the tail of run_system.sh's output and the nodes' last warnings and errors."""
    text = out_path.read_text(errors="replace")[-3000:]
    for log in sorted(Path(f"{run_dir}.logs").glob("*.log")):
        bad = [ln for ln in log.read_text(errors="replace").splitlines() if "WARN" in ln or "ERROR" in ln or "Error" in ln]
        if bad:
            text += f"\n--- {log.name}: {len(bad)} warning/error lines, the last:\n" + "\n".join(bad[-8:])
    return text


def spin_until(executor, predicate, timeout: float, poll: float = 0.05) -> bool:
    """Spin a test's own rclpy executor until `predicate()` holds or `timeout` seconds pass."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=poll)


def trigger_clients(node, ns: str, schemas: dict, services: tuple[str, ...] = ("srv_pause", "srv_resume")) -> dict:
    """std_srvs/Trigger clients of the coordinator's services (by schema name), made before they are needed:
    a client made at the moment of the call can take longer to find its service than a short run lasts."""
    from std_srvs.srv import Trigger

    return {s: node.create_client(Trigger, schemas[s].full_name(ns)) for s in services}


def call_trigger(executor, client, timeout: float = 30.0) -> str:
    """Call a Trigger service through `client` and spin `executor` until it answers: its message. Fails the
    test when the service is not found or does not answer success."""
    import pytest

    if not client.wait_for_service(timeout_sec=timeout):
        pytest.fail(f"no {client.srv_name} service")
    future = client.call_async(client.srv_type.Request())
    if not spin_until(executor, future.done, timeout) or not future.result().success:
        pytest.fail(f"{client.srv_name} did not answer success")
    return future.result().message
