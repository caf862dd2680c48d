"""The node system end to end: every node a separate process started the way `ros2 run` starts it, on this
session's isolated ROS domain (conftest), driven by test/run_system.sh or by the coordinator's own spawning.

Strict mode must write the same metrics as `serl-train` (all columns but timings); faults must not change
that: a worker killed mid-generation, a stopped and resumed system.
"""

from __future__ import annotations

import csv
import os
import re
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

from nodesys import TINY, leftover_processes, params_text, stop_process_group
from serl_ros import codec
from serl_ros.core.metrics import TIMING_COLUMNS
from serl_ros.train import main as train_main

REPO = Path(__file__).resolve().parents[1]


def params_file(path: Path, **over) -> Path:
    path.write_text(params_text(**over))
    return path


def rows(run_dir: Path) -> list[dict]:
    with open(run_dir / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def algorithmic(rs: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rs]


def same_run(got: list[dict], expected: list[dict], run_dir: Path) -> None:
    """Strict mode's promise, with a failure message that says where the runs part (and the node logs)."""
    if got == expected:
        return
    diffs = [(i + 1, {k: (a.get(k), b.get(k)) for k in b if a.get(k) != b.get(k)}) for i, (a, b) in enumerate(zip(got, expected))]
    first = next(((g, d) for g, d in diffs if d), None)
    logs = ""
    for log in sorted(Path(f"{run_dir}.logs").glob("*.log")) if Path(f"{run_dir}.logs").exists() else []:
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if "WARN" in ln or "ERROR" in ln]
        logs += f"\n{log.name}: " + " | ".join(lines[-5:])
    pytest.fail(f"{len(got)} vs {len(expected)} generations; first difference (got, expected): {first}{logs}")


def ros2run(*args: str) -> list[str]:
    """`ros2 run serl_ros ...` as scripts/ros2run does it, in an environment prepared by scripts/setup.sh."""
    return ["bash", "-c", f'SERL_ROS_QUIET=1 . "{REPO}/scripts/setup.sh" && exec "{REPO}/scripts/ros2run" serl_ros "$@"', "ros2run", *args]


def start_system(params: Path, run_dir: Path, workers: int, mode: str, ns: str, *extra: str, worker_pids: Path | None = None,
                 env_extra: dict | None = None):
    env = {**os.environ, "SERL_NS": ns, **(env_extra or {})}
    if worker_pids is not None:
        env["SERL_WORKER_PIDS"] = str(worker_pids)
    return launch([str(REPO / "test" / "run_system.sh"), str(params), str(run_dir), str(workers), mode, "--", *extra],
                  Path(f"{run_dir}.out"), env)


def launch(cmd: list[str], out_path: Path, env: dict | None = None) -> subprocess.Popen:
    """Start `cmd` in its own process group with its output in a file, never a pipe: a pipe nobody reads
    while the test waits on something else fills up and blocks the run (the CI hang of the first session)."""
    with open(out_path, "w") as out:
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    proc.out_path = out_path
    return proc


def finish(proc: subprocess.Popen, timeout: float = 180) -> str:
    """Wait for a launched run to exit (at most `timeout` s, then kill its group and fail); its output."""
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop_process_group(proc)
        pytest.fail(f"the system did not finish in {timeout} s:\n{proc.out_path.read_text(errors='replace')[-3000:]}")
    return proc.out_path.read_text(errors="replace")


def wait_rows(run_dir: Path, n: int, timeout: float = 60) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if (run_dir / "metrics.csv").exists() and len(rows(run_dir)) >= n:
            return
        time.sleep(0.1)
    pytest.fail(f"fewer than {n} generations after {timeout} s")


def drop_first_job(worker: str, generation: int) -> str:
    """A SERL_ROS_LOSE spec: `worker` drops the first copy of each evaluation job of `generation` it gets (as
    if lost on the way), so a test can act while that job is in its hands; the copies sent again pass."""
    return ",".join(f"{worker}@jobs:job_id=g{generation}-evaluate-{i}" for i in range(TINY["population_size"]))


def wait_for_text(path: Path, text: str, proc: subprocess.Popen, timeout: float = 120) -> None:
    """Until `text` is in the file at `path` (a node's log, a run's output); fails if `proc` exits first."""
    deadline = time.time() + timeout
    while not (path.exists() and text in path.read_text(errors="replace")):
        if proc.poll() is not None or time.time() > deadline:
            pytest.fail(f"no {text!r} in {path.name} ({'exited' if proc.poll() is not None else f'{timeout:.0f} s'}):\n"
                        f"{proc.out_path.read_text(errors='replace')[-3000:]}")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, list[dict]]:
    """serl-train on the same config: what strict mode must reproduce."""
    d = tmp_path_factory.mktemp("reference")
    p = params_file(d / "params.yaml")
    assert train_main(["--config", str(p), "--run-dir", str(d / "run"), "--quiet"]) == 0
    return p, algorithmic(rows(d / "run"))


def test_strict_two_workers_reproduces_serl_train(reference, tmp_path):
    params, expected = reference
    ns = f"/strict_{os.getpid()}"
    proc = start_system(params, tmp_path / "run", 2, "strict", ns)
    out = finish(proc)
    assert proc.returncode == 0, out[-3000:]
    same_run(algorithmic(rows(tmp_path / "run")), expected, tmp_path / "run")
    assert (tmp_path / "run" / "checkpoint.pt").exists() and (tmp_path / "run" / "learning_curve.png").exists()
    assert not leftover_processes(ns)
    # the coordinator writes TensorBoard's view too: serl-train's, timings aside
    from serl_ros.core.metrics import TIMING_COLUMNS
    from serl_ros.tblog import read_scalars

    ours, theirs = read_scalars(tmp_path / "run"), read_scalars(params.parent / "run")
    assert {t: v for t, v in ours.items() if t not in TIMING_COLUMNS} == {t: v for t, v in theirs.items() if t not in TIMING_COLUMNS}
    assert len(ours["test_score"]) >= 1 and len(ours["fitness_best"]) == len(expected)


def test_strict_pderl_reproduces_serl_train(tmp_path):
    """The variant pderl through the nodes: its distillation crossovers travel to the learner (distil_requests)
    and its children back; the metrics equal serl-train's."""
    ref = tmp_path / "ref"
    params = params_file(tmp_path / "params.yaml", variant="pderl", total_frames=1000)
    assert train_main(["--config", str(params), "--run-dir", str(ref), "--quiet"]) == 0
    expected = algorithmic(rows(ref))
    assert sum(int(r["distilled"]) for r in expected) > 0
    ns = f"/pderl_{os.getpid()}"
    proc = start_system(params, tmp_path / "run", 1, "strict", ns)
    out = finish(proc)
    assert proc.returncode == 0, out[-3000:]
    same_run(algorithmic(rows(tmp_path / "run")), expected, tmp_path / "run")
    assert not leftover_processes(ns)


def test_main_job_without_a_namespace_runs(reference, tmp_path):
    """The README's main job, `./scripts/run.sh` with no namespace parameter (here with the small config):
    every node, the coordinator too, is put in the default namespace /serl, discovery completes and the run
    ends with serl-train's metrics. (Until the fifth session the coordinator stayed in "/", its children
    never counted it as matched, and such a run never began.)"""
    params, expected = reference
    run = tmp_path / "run"
    proc = launch([str(REPO / "scripts" / "run.sh"), "--ros-args", "--params-file", str(params), "-p", f"run_dir:={run}"],
                  tmp_path / "run.out")
    try:
        out = finish(proc)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 0, out[-3000:]
    assert "[serl.coordinator]" in out, out[-2000:]
    same_run(algorithmic(rows(run)), expected, run)
    assert not leftover_processes(str(run))


def test_namespace_remap_rules(tmp_path):
    """Where a node puts itself: `-p namespace:=` wins over a params file's `namespace`, which wins over the
    default /serl; an explicit `-r __ns:=` is left alone."""
    from serl_ros.nodes.process import _namespace_remap as remap

    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    namespace: /from_file\n")
    assert remap(["learner"]) == ["learner", "--ros-args", "-r", "__ns:=/serl"]
    assert remap(["x", "--ros-args", "--params-file", str(f)])[-1] == "__ns:=/from_file"
    assert remap(["x", "--ros-args", "--params-file", str(f), "-p", "namespace:=run2"])[-1] == "__ns:=/run2"
    assert remap(["x", "--ros-args", "-r", "__ns:=/mine", "-p", "namespace:=/other"]) == \
        ["x", "--ros-args", "-r", "__ns:=/mine", "-p", "namespace:=/other"]


def test_async_mode_trains_while_workers_roll_out(tmp_path):
    params = params_file(tmp_path / "params.yaml", total_frames=2500)
    proc = start_system(params, tmp_path / "run", 2, "async", f"/async_{os.getpid()}")
    out = finish(proc)
    assert proc.returncode == 0, out[-3000:]
    rs = rows(tmp_path / "run")
    assert int(rs[-1]["frames"]) >= 2500 and rs[-1]["test_score"] != ""
    assert sum(int(r["updates"]) for r in rs) > 0  # updates done in the background, reported at the next request


def test_worker_killed_mid_generation_loses_no_evaluation(reference, tmp_path):
    """A worker SIGKILLed while it holds a job: after worker_timeout its jobs go to the other worker and the
    run is serl-train's. So that the kill always finds a job in hand (Hopper's first episodes take
    milliseconds: a kill after a row could find the worker idle, CI's failure of the fourteenth session), the
    worker drops its first job of generation 3 on arrival (SERL_ROS_LOSE) and is killed once it says so;
    evolution, which has no retry before job_retry (60 s), waits on it as on a job being run."""
    params, expected = reference
    ns = f"/kill_{os.getpid()}"
    pids = tmp_path / "workers.pid"
    lose = drop_first_job("rollout_worker_1", 3)
    proc = start_system(params, tmp_path / "run", 2, "strict", ns, "-p", "heartbeat_timeout:=2.0", worker_pids=pids,
                        env_extra={"SERL_ROS_LOSE": lose})
    wait_for_text(tmp_path / "run.logs" / "rollout_worker_1.log", "lost the first jobs message", proc)
    victim = int(pids.read_text().split()[0])
    os.kill(victim, signal.SIGKILL)
    out = finish(proc)
    assert proc.returncode == 0, out[-3000:]
    # every individual kept its evaluation and the run is the same as without the fault
    same_run(algorithmic(rows(tmp_path / "run")), expected, tmp_path / "run")
    assert "rollout workers lost so far: rollout_worker_1" in out
    evo_log = (tmp_path / "run.logs" / "evolution.log").read_text()
    assert "rollout worker rollout_worker_1 lost" in evo_log


def test_stopped_system_resumes_from_its_checkpoint(reference, tmp_path):
    """SIGINT on a coordinator that spawned its children: the generation finishes, a checkpoint is written,
    every child stops; `resume:=DIR` continues the run to the same end as an uninterrupted one."""
    params, expected = reference
    run = tmp_path / "run"
    ns = f"/resume_{os.getpid()}"
    coord = ros2run("coordinator", "--ros-args", "--params-file", str(params), "-p", f"namespace:={ns}", "-p", f"run_dir:={run}")
    env = {**os.environ}
    proc = launch(coord, tmp_path / "first.out", env)
    wait_rows(run, 2)
    proc.send_signal(signal.SIGINT)
    out = finish(proc)
    assert proc.returncode == 0, out[-3000:]
    n = len(rows(run))
    assert 2 <= n < len(expected), out[-2000:]
    assert not leftover_processes(ns), "children left behind"
    import torch

    assert torch.load(run / "checkpoint.pt", weights_only=True)["trainer"]["loop"]["generation"] == n
    proc = launch(ros2run("coordinator", "--ros-args", "-p", f"namespace:={ns}", "-p", f"resume:={run}"), tmp_path / "resumed.out", env)
    out = finish(proc)
    assert proc.returncode == 0, out[-3000:]
    assert algorithmic(rows(run)) == expected
    assert not leftover_processes(ns)


def test_silent_node_is_reported_and_a_late_duplicate_is_ignored(reference, tmp_path):
    """SIGSTOP a worker that the status said was ok: the coordinator reports it stale on its status topic and
    as an ERROR on /diagnostics (after heartbeat_timeout = 2 s without a heartbeat; how long it took is in
    the failure message, not asserted: timings belong in benchmarks); the job it holds is sent again after
    job_retry (2 s) and runs once it is resumed (or on the other worker, had worker_timeout passed). A
    rollouts message replayed after its generation is over (a late duplicate) is ignored. The run ends with
    the same metrics as serl-train."""
    import json

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float32MultiArray, String

    _, expected = reference
    # worker_timeout (6 s) above heartbeat_timeout (2 s) plus the coordinator's 1 s tick: the run waits on the
    # stopped worker's job until both reports are out (with 2 s each, the run could end first: see below)
    params = params_file(tmp_path / "params.yaml", heartbeat_timeout=2.0, worker_timeout=6.0, job_retry=2.0,
                         heartbeat_period=0.5)
    ns = f"/stall_{os.getpid()}"
    pids = tmp_path / "workers.pid"
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("stall_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    seen = {"diag_stale": None, "hardware_ids": set(), "status_stale": None, "first_rollout": None, "ok_before": False}
    stopped_at = [None]

    def on_diag(msg):
        for st in msg.status:
            if (st.name == codec.status_name(ns, "coordinator/supervision/rollout_worker_2")
                    and st.level == DiagnosticStatus.STALE and stopped_at[0] is not None):
                seen["diag_stale"] = seen["diag_stale"] or time.monotonic()
            if st.name == codec.status_name(ns, "rollout_worker_2"):
                seen["hardware_ids"].add(st.hardware_id)

    def on_status(msg):
        state = json.loads(msg.data)["nodes"].get("rollout_worker_2")
        if state == "ok" and stopped_at[0] is None:
            seen["ok_before"] = True
        if state == "stale" and stopped_at[0] is not None:
            seen["status_stale"] = seen["status_stale"] or time.monotonic()

    def on_rollout(msg):
        if seen["first_rollout"] is None:
            seen["first_rollout"] = msg

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    node.create_subscription(String, f"{ns}/status", on_status, QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    node.create_subscription(Float32MultiArray, f"{ns}/rollouts", on_rollout, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    replay = node.create_publisher(Float32MultiArray, f"{ns}/rollouts", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    # the worker is stopped while a job of generation 3 is in its hands (it drops its first one on arrival,
    # SERL_ROS_LOSE), so the run cannot end before the reports: a stop after a row could find it idle, and
    # the rest of the run (about 1.5 s) be shorter than the supervision's 2 s. It drops its first jobs of
    # generation 2 too, so that generation waits job_retry (2 s) for them: on a fast machine generations 1 and
    # 2 took a fraction of a second, over before this probe had matched the workers' writers, and it heard
    # no rollouts message to replay, or no heartbeat of rollout_worker_2 (seen: 2 runs of 9)
    lose = ",".join([drop_first_job("rollout_worker_2", 2), drop_first_job("rollout_worker_2", 3)])
    proc = start_system(params, tmp_path / "run", 2, "strict", ns, worker_pids=pids, env_extra={"SERL_ROS_LOSE": lose})
    log = tmp_path / "run.logs" / "rollout_worker_2.log"
    try:
        deadline = time.time() + 60
        lost3 = "lost the first jobs message with job_id=g3-"
        while time.time() < deadline and not (log.exists() and lost3 in log.read_text(errors="replace")):
            ex.spin_once(timeout_sec=0.05)
        if lost3 not in log.read_text(errors="replace"):
            pytest.fail(f"rollout_worker_2 got no job of generation 3 within 60 s:\n{proc.out_path.read_text(errors='replace')[-3000:]}")
        if seen["first_rollout"] is None:
            pytest.fail("the probe heard no rollouts message before generation 3 (nothing to replay)")
        victim = int(pids.read_text().split()[1])
        os.kill(victim, signal.SIGSTOP)
        stopped_at[0] = time.monotonic()
        replay.publish(seen["first_rollout"])  # generation 1's result, long after generation 1
        # until both reports came (a generous bound, only so that a broken supervision fails instead of hanging)
        while not (seen["diag_stale"] and seen["status_stale"]) and time.monotonic() - stopped_at[0] < 120:
            ex.spin_once(timeout_sec=0.1)
        os.kill(victim, signal.SIGCONT)
        deadline = time.monotonic() + 180
        while proc.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
        out = finish(proc, 1)
    finally:
        stop_process_group(proc)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, out[-3000:]
    assert seen["ok_before"], "the status never said rollout_worker_2 was ok before it was stopped"
    assert seen["hardware_ids"] == {socket.gethostname()}, seen["hardware_ids"]
    for what in ("diag_stale", "status_stale"):
        assert seen[what] is not None, f"no {what} report within 120 s of SIGSTOP"
    assert algorithmic(rows(tmp_path / "run")) == expected


def test_pause_checkpoint_resume_stop_services(tmp_path):
    """The coordinator's std_srvs/Trigger services, called the way `ros2 service call` would."""
    import json

    import rclpy
    import torch
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    params = params_file(tmp_path / "params.yaml", total_frames=100000)
    run = tmp_path / "run"
    ns = f"/srv_{os.getpid()}"
    proc = launch(ros2run("coordinator", "--ros-args", "--params-file", str(params), "-p", f"namespace:={ns}",
                          "-p", f"run_dir:={run}"), tmp_path / "coordinator.out")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("srv_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    status = {}
    heard = [0]  # status messages so far (the coordinator sends one with every heartbeat)

    def on_status(m) -> None:
        status.update(json.loads(m.data))
        heard[0] += 1

    node.create_subscription(String, f"{ns}/status", on_status, QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))

    def call(name: str) -> str:
        cli = node.create_client(Trigger, f"{ns}/{name}")
        assert cli.wait_for_service(timeout_sec=60), name
        fut = cli.call_async(Trigger.Request())
        ex.spin_until_future_complete(fut, timeout_sec=30)
        assert fut.result() is not None and fut.result().success, name
        return fut.result().message

    def spin_until(pred, timeout=60):
        deadline = time.time() + timeout
        while time.time() < deadline and not pred():
            ex.spin_once(timeout_sec=0.1)
        assert pred(), status

    try:
        spin_until(lambda: status.get("state") == "running" and status.get("generation", 0) >= 1)
        call("pause")
        spin_until(lambda: status.get("state") == "paused")
        g, n = status["generation"], heard[0]
        spin_until(lambda: heard[0] >= n + 3)  # three more heartbeats of the coordinator, still paused
        assert status["generation"] == g and status["state"] == "paused"  # nothing runs while paused
        assert "now" in call("checkpoint")
        spin_until(lambda: (run / "checkpoint.pt").exists()
                   and torch.load(run / "checkpoint.pt", weights_only=True)["trainer"]["loop"]["generation"] == g)
        call("resume")
        spin_until(lambda: status.get("generation", 0) > g)
        call("stop")
        out = finish(proc)
    finally:
        stop_process_group(proc)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, out[-3000:]
    assert not leftover_processes(ns)


def kill_learner(ns: str) -> None:
    """SIGKILL the run's one learner process (found by its namespace and node name on the command line)."""
    learners = [int(p.split(":")[0]) for p in leftover_processes(ns) if "__node:=learner" in p]
    assert len(learners) == 1, leftover_processes(ns)
    os.kill(learners[0], signal.SIGKILL)


def test_learner_killed_is_restarted_from_the_last_checkpoint(reference, tmp_path):
    """SIGKILL the learner of a coordinator that spawned its children: every node goes back to the last
    checkpoint, a new learner starts from it, and the run ends with the same metrics as serl-train."""
    params, expected = reference
    run = tmp_path / "run"
    ns = f"/relearn_{os.getpid()}"
    coord = ros2run("coordinator", "--ros-args", "--params-file", str(params), "-p", f"namespace:={ns}", "-p", f"run_dir:={run}",
                    "-p", "checkpoint_every:=1", "-p", "heartbeat_timeout:=2.0")
    proc = launch(coord, tmp_path / "run.out", {**os.environ})
    try:
        wait_rows(run, 2)
        kill_learner(ns)
        out = finish(proc)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 0, out[-3000:]
    # (killed while a generation or a checkpoint runs: "learner lost during generation 3" or "during the checkpoint of ...")
    assert "learner lost during " in out and "continuing with a new learner" in out, out[-3000:]
    same_run(algorithmic(rows(run)), expected, run)
    assert not leftover_processes(ns)


def test_learner_restarted_by_hand_continues_the_run(reference, tmp_path):
    """With nodes started by hand (spawn:=false, as on several machines): SIGKILL the learner, start a new
    one with `resume:=<run_dir>/checkpoint.pt` the way the coordinator's error line says, and the run ends
    with the same metrics as serl-train. A learner started without resume is refused first (named fix)."""
    params, expected = reference
    run = tmp_path / "run"
    ns = f"/byhand_{os.getpid()}"
    proc = start_system(params, run, 1, "strict", ns, "-p", "checkpoint_every:=1", "-p", "heartbeat_timeout:=2.0")
    extra = []
    try:
        wait_rows(run, 2)
        kill_learner(ns)
        coordinator_out = Path(f"{run}.out")
        deadline = time.time() + 60
        while "start the learner again from the checkpoint" not in coordinator_out.read_text(errors="replace"):
            assert time.time() < deadline, coordinator_out.read_text(errors="replace")[-3000:]
            time.sleep(0.2)
        # (rows when the run stopped for the learner: 2, or 3 if the kill came after the learner's part of
        # generation 3 and that generation's checkpoint then failed; it goes back either way)
        stalled_at = len(rows(run))
        # as the coordinator's line says: the run's node_params.yaml (its config, namespace and run_dir)
        args = ["--ros-args", "--params-file", str(run / "node_params.yaml"), "-r", f"__ns:={ns}", "-r", "__node:=learner"]
        wrong = launch(ros2run("learner", *args), tmp_path / "wrong.out")  # no resume: must not be taken
        extra.append(wrong)
        deadline = time.time() + 60
        while "started from generation 0, not from the checkpoint" not in coordinator_out.read_text(errors="replace"):
            assert time.time() < deadline and proc.poll() is None, coordinator_out.read_text(errors="replace")[-3000:]
            time.sleep(0.2)
        assert len(rows(run)) == stalled_at, "the run went on with a learner that did not start from the checkpoint"
        stop_process_group(wrong)
        extra.append(launch(ros2run("learner", *args, "-p", f"resume:={run / 'checkpoint.pt'}"), tmp_path / "learner.out"))
        out = finish(proc)
    finally:
        stop_process_group(proc)
        for p in extra:
            stop_process_group(p)
    assert proc.returncode == 0, out[-3000:]
    assert "continuing with a new learner" in out, out[-3000:]
    same_run(algorithmic(rows(run)), expected, run)


def test_learner_killed_during_the_final_checkpoint_is_restarted(reference, tmp_path):
    """The learner dies while the run's last checkpoint is being taken (it was made to miss that checkpoint
    command, so the test can kill it while the coordinator waits for its part): the run goes back to the
    checkpoint before, runs the last generation again with a new learner and ends with serl-train's metrics
    and a final checkpoint."""
    import torch

    params, expected = reference
    run = tmp_path / "run"
    ns = f"/lastckpt_{os.getpid()}"
    last = len(expected)
    part = run / ".checkpoint_parts" / f"gen-{last:06d}"
    env = {**os.environ, "SERL_ROS_LOSE": f"learner@control:checkpoint_dir={part}"}  # every learner misses it once
    coord = ros2run("coordinator", "--ros-args", "--params-file", str(params), "-p", f"namespace:={ns}", "-p", f"run_dir:={run}",
                    "-p", "checkpoint_every:=1", "-p", "heartbeat_timeout:=2.0", "-p", "command_retry:=6.0")
    # (command_retry: the checkpoint command comes again after 6 s, and the learner is killed well before;
    # with 2 s a slow kill could let the second copy through and the run end with no fault)
    proc = launch(coord, tmp_path / "run.out", env)
    try:
        deadline = time.time() + 120
        while not (part / "evolution.pt").exists():  # evolution's part is in; the learner's will not come
            assert time.time() < deadline and proc.poll() is None, (tmp_path / "run.out").read_text(errors="replace")[-3000:]
            time.sleep(0.05)
        kill_learner(ns)
        out = finish(proc)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 0, out[-3000:]
    assert f"learner lost during the checkpoint of generation {last}" in out, out[-3000:]
    assert f"restored to generation {last - 1}" in out, out[-3000:]
    same_run(algorithmic(rows(run)), expected, run)
    assert torch.load(run / "checkpoint.pt", weights_only=True)["trainer"]["loop"]["generation"] == last
    assert not leftover_processes(ns)


def test_lost_messages_are_asked_for_again(reference, tmp_path):
    """Messages lost on the way (SERL_ROS_LOSE drops the first matching copy in the named node, as a network
    would): a job before its worker (evolution sends it again after job_retry), a result before evolution
    (sent again; the worker runs the finished job again, the filter ignores the second copy), a generation
    report before the coordinator (it asks again; evolution resends the report without running the
    generation twice) and the learner's checkpoint ack (the coordinator asks again). Results that reached
    evolution but not another reader, as when their worker dies right after sending (a reliable message is
    delivered to each reader on its own, and a dead writer sends nothing again): an evaluation before the
    filter (undecided after data_retry, evolution sends it again), the RL agent's rollout and a kept
    trajectory before the learner (its heartbeat names them; evolution sends them again), without going back
    to a checkpoint. The run ends with the same metrics as serl-train."""
    _, expected = reference
    params = params_file(tmp_path / "params.yaml", job_retry=2.0, command_retry=2.0, data_retry=2.0)
    run = tmp_path / "run"
    ns = f"/lost_{os.getpid()}"
    lose = ("rollout_worker_1@jobs:job_id=g2-evaluate-1,evolution@rollouts:job_id=g3-evaluate-2,"
            "coordinator@generation_reports:generation=2,coordinator@checkpoint_acks:node=learner,"
            "experience_filter@rollouts:job_id=g4-evaluate-1,learner@rollouts:job_id=g4-rl-0,learner@kept:generation=5")
    proc = start_system(params, run, 1, "strict", ns, env_extra={"SERL_ROS_LOSE": lose})
    try:
        out = finish(proc)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 0, out[-3000:]
    logs = {n: (tmp_path / "run.logs" / f"{n}.log").read_text(errors="replace")
            for n in ("evolution", "rollout_worker_1", "learner", "experience_filter")}
    assert "lost the first jobs message with job_id=g2-evaluate-1" in logs["rollout_worker_1"]
    assert "lost the first rollouts message with job_id=g3-evaluate-2" in logs["evolution"]
    for job in ("g2-evaluate-1", "g3-evaluate-2"):
        assert f"no result for job {job} from rollout_worker_1 after 2 s: sent again" in logs["evolution"], logs["evolution"][-2000:]
    assert "no report of generation 2 after 2 s and evolution is not running it: asked again" in out, out[-3000:]
    assert "no answer from ['learner'] after 2 s: asked again" in out, out[-3000:]
    # the filter's and the learner's lost inputs came again from evolution, and nothing went back to a checkpoint
    assert "lost the first rollouts message with job_id=g4-evaluate-1" in logs["experience_filter"]
    assert re.search(r"no decision of the experience filter on \d+ evaluate results after 2 s: sent [^\n]*g4-evaluate-1",
                     logs["evolution"]), logs["evolution"][-3000:]
    kept = re.search(r"lost the first kept message with generation=5", logs["learner"])
    assert kept and "lost the first rollouts message with job_id=g4-rl-0" in logs["learner"], logs["learner"][-3000:]
    assert "took g4-rl-0 from evolution (its first copy never came)" in logs["learner"], logs["learner"][-3000:]
    assert re.search(r"took g5-(evaluate|opm_basic|opm_opposite)-\S+ from evolution", logs["learner"]), logs["learner"][-3000:]
    assert re.search(r"the learner has waited \d+ s for \d+ results: sent [^\n]*g4-rl-0", logs["evolution"]), logs["evolution"][-3000:]
    assert "stalled" not in out and "continuing with a new learner" not in out, out[-3000:]
    same_run(algorithmic(rows(run)), expected, run)
    assert (run / "checkpoint.pt").exists()
    assert not leftover_processes(ns)


def test_lost_learner_and_filter_inputs_go_back_to_the_checkpoint(reference, tmp_path):
    """Messages with no retry of their own, lost on purpose (SERL_ROS_LOSE): a rollout before the filter
    (evolution then waits for the filter's decisions), the RL agent's rollout before the learner (the learner
    waits for the data its train request names) and a train report before evolution (it waits for a learner
    that has nothing in hand). Each stalls the run; after `stall_timeout` the coordinator takes every node
    back to the last checkpoint with a new learner, and the run ends with the same metrics as serl-train.
    (data_retry:=0: evolution does not send the results it holds again, which would repair the first two.)"""
    params, expected = reference
    run = tmp_path / "run"
    ns = f"/stall_{os.getpid()}"
    # (ids issued after the first restore end in .r1: the RL agent's job of generation 4 is g4-rl-0.r1)
    lose = "experience_filter@rollouts:job_id=g2-evaluate-1,learner@rollouts:job_id=g4-rl-0.r1,evolution@learner_reports:generation=6"
    coord = ros2run("coordinator", "--ros-args", "--params-file", str(params), "-p", f"namespace:={ns}", "-p", f"run_dir:={run}",
                    "-p", "checkpoint_every:=1", "-p", "stall_timeout:=3.0", "-p", "data_retry:=0.0")
    proc = launch(coord, tmp_path / "run.out", {**os.environ, "SERL_ROS_LOSE": lose})
    try:
        out = finish(proc, timeout=300)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 0, out[-3000:]
    for why, g in (("evolution has waited", 2), ("the learner has waited", 4), ("evolution has waited", 6)):
        assert re.search(rf"stalled \({why} [0-9]+ s .*\) during generation {g}: every node goes back to the checkpoint "
                         rf"of generation {g - 1}", out), out[-4000:]
    assert "for the experience filter's decisions" in out and "for the data of a request" in out, out[-4000:]
    assert "which has had no request in hand" in out, out[-4000:]
    assert out.count("continuing with a new learner") == 3, out[-4000:]
    same_run(algorithmic(rows(run)), expected, run)
    assert not leftover_processes(ns)


@pytest.mark.parametrize("node, param, value, message", [
    ("coordinator", "stall_timeout", "-1.0", "parameter 'stall_timeout' = -1.0: must be >= 0; seconds after which"),
    ("coordinator", "command_retry", "0.0", "parameter 'command_retry' = 0.0: must be > 0; seconds after which"),
    ("coordinator", "sync_mode", "fast", "parameter 'sync_mode' = 'fast': must be strict or async"),
    ("coordinator", "workers", "0", "parameter 'workers' = 0: must be >= 1; number of rollout workers"),
    ("coordinator", "workers", "two", "parameter 'workers': 'two' is not a int; number of rollout workers"),
    ("learner", "sync_mode", "fast", "parameter 'sync_mode' = 'fast': must be strict or async"),
    ("evolution", "jobs_in_flight", "0", "parameter 'jobs_in_flight' = 0: must be >= 1"),
    ("rollout_worker", "heartbeat_period", "0.0", "parameter 'heartbeat_period' = 0.0: must be > 0"),
    ("experience_filter", "namespace", "1run", "parameter 'namespace' = '/1run': must be a ROS name such as /serl"),
])
def test_bad_system_parameter_is_refused(tmp_path, node, param, value, message):
    """A wrong value of a node-system parameter (config.SYSTEM, one table that every node declares) stops any
    node at once (exit 2) with a line that names the parameter and what it accepts, before a run directory
    or a child process exists."""
    run = tmp_path / "run"
    proc = subprocess.run(ros2run(node, "--ros-args", "-p", f"{param}:={value}", "-p", f"run_dir:={run}",
                                  "-p", f"namespace:=/badparam_{os.getpid()}") if param != "namespace" else
                          ros2run(node, "--ros-args", "-p", f"{param}:={value}", "-p", f"run_dir:={run}"),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert message in proc.stdout + proc.stderr, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert not run.exists()


@pytest.mark.parametrize("node", ["coordinator", "learner"])
def test_a_wrong_td3_kernel_choice_stops_a_node_at_start(tmp_path, node):
    """SERL_ROS_TD3_KERNEL (core/kernel.py), which the learner's TD3 reads, is checked with the parameters by
    every node: the coordinator stops before it spawns anything, the learner before it builds its TD3."""
    run = tmp_path / "run"
    proc = subprocess.run(ros2run(node, "--ros-args", "-p", f"run_dir:={run}", "-p", f"namespace:=/badkernel_{os.getpid()}"),
                          capture_output=True, text=True, timeout=60, env={**os.environ, "SERL_ROS_TD3_KERNEL": "fast"})
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "bad parameter: SERL_ROS_TD3_KERNEL='fast': must be one of auto, cpp, python" in proc.stdout + proc.stderr
    assert not run.exists()


def test_failed_run_exits_nonzero(tmp_path):
    """A run that fails (here: spawn:=false and no other node appears within start_timeout) says why and
    exits 1, so a shell script can tell it from a finished run (exit 0)."""
    proc = subprocess.run(ros2run("coordinator", "--ros-args", "-p", "spawn:=false", "-p", "start_timeout:=1.0",
                                  "-p", f"run_dir:={tmp_path / 'run'}", "-p", f"namespace:=/failed_{os.getpid()}",
                                  "-p", "worker_timeout:=7.5", "-p", "jobs_in_flight:=2", "-p", "sync_mode:=async"),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "coordinator failed: RuntimeError: nodes not up after 1 s" in proc.stdout + proc.stderr
    # the parameters file the coordinator starts its children with hands on its system parameters (the
    # evolution node acts on worker_timeout and jobs_in_flight, the learner on sync_mode) and points them at
    # the run; `resume` is given to each child on its own command line
    import yaml

    given = yaml.safe_load((tmp_path / "run" / "node_params.yaml").read_text())["/**"]["ros__parameters"]
    assert (given["worker_timeout"], given["jobs_in_flight"], given["sync_mode"]) == (7.5, 2, "async")
    assert given["run_dir"] == str(tmp_path / "run") and given["namespace"] == f"/failed_{os.getpid()}"
    assert given["resume"] == "" and given["use_sim_time"] is False


def test_lose_once_rules(monkeypatch):
    """SERL_ROS_LOSE: rules for this node (or every node) drop the first matching message only; a spec that
    does not parse is an error that names the variable and the form."""
    from serl_ros.nodes.faults import LoseOnce

    class Log:
        def __init__(self):
            self.lines = []

        def warning(self, s):
            self.lines.append(s)

    monkeypatch.setenv("SERL_ROS_LOSE", "evolution@rollouts:job_id=g3-evaluate-2, jobs:generation=2,learner@kept:job_id=x")
    lose, log = LoseOnce.from_env("evolution"), Log()
    assert lose.rules == [("rollouts", "job_id", "g3-evaluate-2"), ("jobs", "generation", "2")]
    assert not lose("rollouts", {"job_id": "g3-evaluate-1"}, log)
    assert lose("rollouts", {"job_id": "g3-evaluate-2"}, log)
    assert not lose("rollouts", {"job_id": "g3-evaluate-2"}, log)  # the second copy passes
    assert lose("jobs", {"generation": 2}, log) and not lose("jobs", {"generation": 2}, log)
    assert len(log.lines) == 2 and "SERL_ROS_LOSE" in log.lines[0]
    assert LoseOnce.from_env("rollout_worker_1").rules == [("jobs", "generation", "2")]
    monkeypatch.setenv("SERL_ROS_LOSE", "rollouts=g3")
    with pytest.raises(ValueError, match=r"SERL_ROS_LOSE=.*\[node@\]topic:field=value"):
        LoseOnce.from_env("evolution")
    monkeypatch.delenv("SERL_ROS_LOSE")
    assert LoseOnce.from_env("evolution").rules == []
