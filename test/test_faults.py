"""The node layer under faults (issue 14): each fault is injected into a real run of real nodes (the
coordinator spawning its children the way `ros2 run` starts them), and the run must either end as serl-train
does or fail loudly, naming the cause. docs/system.md, "Promises", lists what each test shows."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from nodesys import leftover_processes, stop_process_group
from serl_ros.rundir import RunDir, RunDirError
from serl_ros.train import main as train_main
from test_node_system import (algorithmic, finish, kill_learner, launch, params_file, ros2run, rows, same_run, wait_for_text,
                              wait_rows)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, list[dict]]:
    d = tmp_path_factory.mktemp("faults_reference")
    p = params_file(d / "params.yaml")
    assert train_main(["--config", str(p), "--run-dir", str(d / "run"), "--quiet"]) == 0
    return p, algorithmic(rows(d / "run"))


def spawned(params: Path, run: Path, ns: str, *extra: str, env: dict | None = None, out: str = "run.out"):
    """`ros2 run serl_ros coordinator` spawning its children (the README's main job), with `extra` ROS args."""
    coord = ros2run("coordinator", "--ros-args", "--params-file", str(params), "-p", f"namespace:={ns}",
                    "-p", f"run_dir:={run}", *extra)
    return launch(coord, run.parent / out, {**os.environ, **(env or {})})


def wait_for(path: Path, text: str, proc, timeout: float = 120.0) -> str:
    """Until `text` is in the file (the run's output), or fail with its tail."""
    deadline = time.time() + timeout
    while True:
        got = path.read_text(errors="replace") if path.exists() else ""
        if text in got:
            return got
        assert time.time() < deadline and proc.poll() is None, got[-3000:]
        time.sleep(0.2)


# ------------------------------------------------------------------ 1. a worker that cannot run a job
def test_a_worker_that_cannot_run_a_job_leaves_is_replaced_and_its_jobs_run_elsewhere(reference, tmp_path):
    params, expected = reference
    run, ns = tmp_path / "run", f"/wfail_{os.getpid()}"
    done = tmp_path / "faults"
    done.mkdir()
    # whichever worker gets job g2-evaluate-1 fails on it (once in the whole run: SERL_ROS_FAULT_DONE)
    (tmp_path / "traces").mkdir()
    proc = spawned(params, run, ns, "-p", "workers:=2", env={
        "SERL_ROS_FAULT": "run_job=g2-evaluate-1", "SERL_ROS_FAULT_DONE": str(done), "SERL_ROS_TRACE": str(tmp_path / "traces")})
    try:
        out = finish(proc)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 0, out[-3000:]
    same_run(algorithmic(rows(run)), expected, run)
    failed = [w for w in ("rollout_worker_1", "rollout_worker_2") if "cannot run job g2-evaluate-1" in (run / f"{w}.log").read_text()]
    assert len(failed) == 1, out[-3000:]  # the reason, in its log on its way out
    assert "SERL_ROS_FAULT" in (run / f"{failed[0]}.log").read_text()
    assert f"rollout worker {failed[0]} exited (exit status 1" in out and "started again" in out
    assert "job g2-evaluate-1 is given out again" in (run / "evolution.log").read_text()
    assert not leftover_processes(ns)


# ------------------------------------------------------------------ 2. a checkpoint that cannot be written
def test_a_failed_checkpoint_is_reported_at_once_retried_and_cleaned_up(reference, tmp_path):
    params, expected = reference
    run, ns = tmp_path / "run", f"/ckfail_{os.getpid()}"
    proc = spawned(params, run, ns, "-p", "checkpoint_every:=1", env={"SERL_ROS_FAULT": "learner@checkpoint"})
    try:
        out = finish(proc)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 0, out[-3000:]
    # the failed checkpoint's parts (evolution's was written) are removed (at 2cf4289 they stayed)
    assert not (run / ".checkpoint_parts").exists() or not any((run / ".checkpoint_parts").iterdir())
    assert "checkpoint of generation 1 failed: learner: InjectedFault" in out and "No space left on device" in out
    assert "checkpoint of generation 2 written after a failure" in out  # retried at the next generation
    same_run(algorithmic(rows(run)), expected, run)
    assert torch.load(run / "checkpoint.pt", weights_only=True)["trainer"]["loop"]["generation"] == len(expected)


def test_a_run_whose_last_checkpoint_cannot_be_written_fails_naming_it(reference, tmp_path):
    params, _ = reference
    run, ns = tmp_path / "run", f"/cklast_{os.getpid()}"
    proc = spawned(params, run, ns, env={"SERL_ROS_FAULT": "evolution@checkpoint*"})
    try:
        out = finish(proc)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 1, out[-3000:]
    assert "the last checkpoint of generation" in out and "evolution.pt" in out and "No space left on device" in out
    assert not (run / ".checkpoint_parts").exists() or not any((run / ".checkpoint_parts").iterdir())
    assert not leftover_processes(ns)


def test_serl_train_retries_a_failed_checkpoint_and_fails_when_the_last_cannot_be_written(tmp_path, monkeypatch, capsys):
    from test_train import _args

    real = RunDir.save_checkpoint
    calls = {"n": 0}

    def flaky(self, cfg, state):  # the first save fails as a full disk would
        calls["n"] += 1
        if calls["n"] == 1:
            raise RunDirError(f"checkpoint '{self.checkpoint_file}' could not be written: No space left on device")
        return real(self, cfg, state)
    monkeypatch.setattr(RunDir, "save_checkpoint", flaky)
    assert train_main(_args(tmp_path / "a", "checkpoint_every=1", "total_frames=700")) == 0
    assert "No space left on device; trying again after the next generation" in capsys.readouterr().err and calls["n"] >= 2
    ckpt = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)["trainer"]["loop"]
    assert ckpt["frames"] >= 700  # the run's end is in the checkpoint
    monkeypatch.setattr(RunDir, "save_checkpoint", lambda self, cfg, state: (_ for _ in ()).throw(
        RunDirError(f"checkpoint '{self.checkpoint_file}' could not be written: Read-only file system")))
    assert train_main(_args(tmp_path / "b", "total_frames=700")) == 1
    err = capsys.readouterr().err
    assert "failed: the last checkpoint could not be written" in err and "Read-only file system" in err


# ------------------------------------------------------------------ 3. a checkpoint lost in a crash
def test_a_checkpoint_is_written_whole_and_the_previous_one_is_kept(tmp_path):
    from test_train import _args

    d = tmp_path / "run"
    assert train_main(_args(d, "checkpoint_every=1", "seed=3") + ["--generations", "3"]) == 0
    r = RunDir(d)
    assert r.checkpoint_file.is_file() and r.previous_checkpoint.is_file() and not list(d.glob("*.tmp"))
    newest = torch.load(r.checkpoint_file, weights_only=True)["trainer"]["loop"]["generation"]
    assert torch.load(r.previous_checkpoint, weights_only=True)["trainer"]["loop"]["generation"] == newest - 1
    # a save that fails midway (a full disk) leaves both as they were and no partial file
    before = (r.checkpoint_file.read_bytes(), r.previous_checkpoint.read_bytes())
    import serl_ros.rundir as rundir

    def full(payload, f):
        f.write(b"half a checkpoint")
        raise OSError(28, "No space left on device")
    real = torch.save
    torch.save = full
    try:
        with pytest.raises(RunDirError, match="No space left on device"):
            r.save_checkpoint(*r.load_checkpoint())
    finally:
        torch.save = real
    assert (r.checkpoint_file.read_bytes(), r.previous_checkpoint.read_bytes()) == before and not list(d.glob("*.tmp"))
    assert rundir  # the module under test


def test_resume_falls_back_to_the_previous_checkpoint_saying_so_and_ends_as_uninterrupted(tmp_path, capsys):
    from test_train import _algorithmic, _args, _rows

    ref, d = tmp_path / "ref", tmp_path / "run"
    assert train_main(_args(ref, "seed=3")) == 0
    assert train_main(_args(d, "seed=3", "checkpoint_every=1") + ["--generations", "3"]) == 0
    (d / "checkpoint.pt").write_bytes((d / "checkpoint.pt").read_bytes()[:1000])  # a crash mid-write
    capsys.readouterr()
    assert train_main(["--resume", str(d), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "cannot be read safely" in err and "continuing from the previous checkpoint" in err
    assert _algorithmic(_rows(d)) == _algorithmic(_rows(ref))


# ------------------------------------------------------------------ 4. the learner lost too often
def test_the_learner_is_restarted_at_most_restart_limit_times(reference, tmp_path):
    params, _ = reference
    run, ns = tmp_path / "run", f"/relimit_{os.getpid()}"
    big = params_file(tmp_path / "big.yaml", total_frames=100000)
    proc = spawned(big, run, ns, "-p", "checkpoint_every:=1", "-p", "heartbeat_timeout:=2.0", "-p", "restart_limit:=1")
    try:
        wait_rows(run, 2, timeout=120)
        kill_learner(ns)
        wait_for(run.parent / "run.out", "continuing with a new learner", proc)
        wait_rows(run, len(rows(run)) + 1, timeout=120)  # the new learner has trained a generation
        kill_learner(ns)
        out = finish(proc)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 1, out[-3000:]
    assert "the learner's restart number 2 within restart_window" in out and "the run stops" in out
    assert not leftover_processes(ns)


# ------------------------------------------------------------------ 5. a command sent again
def test_a_checkpoint_command_sent_again_is_answered_without_saving_again(reference, tmp_path):
    params, expected = reference
    run, ns = tmp_path / "run", f"/ckagain_{os.getpid()}"
    traces = tmp_path / "traces"
    traces.mkdir()
    # the coordinator misses the learner's first answer to the checkpoint of generation 2: it asks again (same id)
    proc = spawned(params, run, ns, "-p", "checkpoint_every:=1", "-p", "command_retry:=2.0", env={
        "SERL_ROS_LOSE": "coordinator@checkpoint_acks:generation=2", "SERL_ROS_TRACE": str(traces)})
    try:
        out = finish(proc)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 0, out[-3000:]
    assert "checkpoint of generation 2: no answer from" in out and "asked again" in out
    same_run(algorithmic(rows(run)), expected, run)
    for node in ("learner", "evolution"):
        saved = [ln for ln in (traces / f"{node}.trace").read_text().splitlines() if ln.split()[1:] == ["ckpt_saved", "2"]]
        assert len(saved) == 1, (node, saved)  # the work was done once


# ------------------------------------------------------------------ 9. a child that does not stop
def test_a_child_that_does_not_leave_at_the_end_is_killed_and_the_exit_status_says_so(reference, tmp_path):
    params, expected = reference
    run, ns = tmp_path / "run", f"/stuck_{os.getpid()}"
    proc = spawned(params, run, ns, "-p", "workers:=2")
    try:
        wait_rows(run, 2, timeout=120)
        # stop one of the two workers (SIGSTOP): the other runs its jobs, and at the end it cannot leave
        workers = [int(p.split(":")[0]) for p in leftover_processes(ns) if "__node:=rollout_worker_1" in p]
        assert len(workers) == 1
        os.kill(workers[0], signal.SIGSTOP)
        out = finish(proc, timeout=240)
    finally:
        stop_process_group(proc)
    assert proc.returncode == 3, out[-3000:]
    assert "['rollout_worker_1'] did not leave within the grace period" in out
    same_run(algorithmic(rows(run)), expected, run)  # the run itself ended as serl-train's
    assert not leftover_processes(ns)


# ------------------------------------------------------------------ 12. discovery and the clock
def test_use_sim_time_is_refused(tmp_path):
    proc = launch(ros2run("learner", "--ros-args", "-p", "use_sim_time:=true", "-p", f"namespace:=/simtime_{os.getpid()}"),
                  tmp_path / "out")
    out = finish(proc, timeout=60)
    assert proc.returncode == 2 and "'use_sim_time' = true" in out and "wall time" in out


def test_the_coordinator_names_its_discovery_range_and_warns_when_it_is_wide(reference, tmp_path):
    params, _ = reference
    run, ns = tmp_path / "run", f"/wide_{os.getpid()}"
    proc = spawned(params, run, ns, "-p", "spawn:=false", "-p", "start_timeout:=3.0",
                   env={"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_STATIC_PEERS": ""})
    out = finish(proc, timeout=90)
    assert proc.returncode == 1  # nobody came
    assert f"ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}, ROS_AUTOMATIC_DISCOVERY_RANGE SUBNET" in out
    assert "any host of this subnet" in out


# ------------------------------------------------------------------ 6, 10, 11. hostile peers and other runs
def start_by_hand(params: Path, run: Path, ns: str, key: str, env: dict | None = None) -> list:
    """The run's nodes started by hand (spawn:=false, as on several machines), each knowing the run's key."""
    procs = []
    for exe, name in (("learner", "learner"), ("experience_filter", "experience_filter"), ("evolution", "evolution"),
                      ("rollout_worker", "rollout_worker_1")):
        args = ["--ros-args", "--params-file", str(params), "-p", f"namespace:={ns}", "-r", f"__ns:={ns}",
                "-r", f"__node:={name}", "-p", f"run_dir:={run}"]
        procs.append(launch(ros2run(exe, *args), run.parent / f"{name}.out", {**os.environ, "SERL_ROS_RUN_KEY": key, **(env or {})}))
    return procs


def test_a_coordinator_of_another_run_is_ignored_and_one_that_resumed_this_run_is_followed(reference, tmp_path):
    from serl_ros.nodes.auth import new_key

    params, expected = reference
    run, ns, key = tmp_path / "run", f"/rejoin_{os.getpid()}", new_key()
    nodes = start_by_hand(params, run, ns, key)
    coord_args = ["--ros-args", "--params-file", str(params), "-p", f"namespace:={ns}", "-p", "spawn:=false",
                  "-p", "checkpoint_every:=1"]
    procs = list(nodes)
    try:
        # it misses the report of generation 3 (SERL_ROS_LOSE) and is killed while it waits for it: so the kill
        # always comes mid-run (after a row, the rest of the run can take less than the test's reaction)
        first = launch(ros2run("coordinator", *coord_args, "-p", f"run_dir:={run}"), tmp_path / "first.out",
                       {**os.environ, "SERL_ROS_RUN_KEY": key, "SERL_ROS_LOSE": "coordinator@generation_reports:generation=3"})
        procs.append(first)
        wait_for_text(tmp_path / "first.out", "lost the first generation_reports message with generation=3", first)
        os.kill(first.pid, signal.SIGKILL)  # the coordinator dies mid-run; the nodes go on waiting
        first.wait()
        # a coordinator of another run on the same namespace: the nodes drop its commands (another run's id)
        other = launch(ros2run("coordinator", *coord_args, "-p", f"run_dir:={tmp_path / 'other'}", "-p", "start_timeout:=8.0"),
                       tmp_path / "other.out")
        procs.append(other)
        finish(other, timeout=60)
        assert other.returncode == 1  # its nodes never came: these are not its nodes
        # a coordinator that resumes this run (its key from run.key): every node goes back to its checkpoint
        second = launch(ros2run("coordinator", *coord_args, "-p", f"resume:={run}"), tmp_path / "second.out")
        procs.append(second)
        out = finish(second, timeout=180)
    finally:
        for p in procs:
            stop_process_group(p)
    assert second.returncode == 0, out[-3000:]
    assert "every node goes back to the checkpoint of generation" in out
    same_run(algorithmic(rows(run)), expected, run)
    evo_log = (tmp_path / "evolution.out").read_text(errors="replace")
    assert "foreign_run" in evo_log  # the other run's commands, dropped and counted
    assert not leftover_processes(ns)


class Peer:
    """An rclpy node of another process on the run's domain and namespace: it reads `status` and can publish on
    `topics` and `/diagnostics`. `start()` waits until the run is past generation 1, pauses it (the operator's
    `pause` service: the run is held between generations) and waits until every subscription of the run to
    those topics has matched it (volatile topics: nothing it sends then is lost); `release()` resumes it once
    the nodes have logged what the test sent. Without the pause, on a fast machine TINY's whole run (about
    1.5 s) could end before the peer had matched or its messages were read (seen on an AMD EPYC of family 26)."""

    def __init__(self, ns: str, topics: tuple[str, ...]):
        import json

        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        from serl_ros import codec

        self.schemas = codec.load_schemas()
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("peer", namespace=ns, context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.status: dict = {}
        st = self.schemas["status"]
        self.node.create_subscription(st.ros_type(), st.full_name(ns), lambda m: self.status.update(json.loads(m.data)),
                                      st.qos_profile())
        self.pub = {t: self.node.create_publisher(self.schemas[t].ros_type(), self.schemas[t].full_name(ns),
                                                  self.schemas[t].qos_profile()) for t in topics}
        self.diag = self.node.create_publisher(DiagnosticArray, "/diagnostics", self.schemas["diagnostics"].qos_profile())
        from nodesys import trigger_clients

        self.srv = trigger_clients(self.node, ns, self.schemas)

    def call(self, service: str) -> None:
        """Call the coordinator's `srv_pause` or `srv_resume` and wait for the answer."""
        from nodesys import call_trigger

        call_trigger(self.ex, self.srv[service])

    def start(self) -> None:
        from nodesys import spin_until

        assert spin_until(self.ex, lambda: self.status.get("state") == "running" and self.status.get("generation", 0) >= 1,
                          120.0), self.status
        self.call("srv_pause")
        assert spin_until(self.ex, lambda: self.status.get("state") == "paused", 60.0), self.status
        assert spin_until(self.ex, lambda: all(
            p.get_subscription_count() >= len(self.node.get_subscriptions_info_by_topic(p.topic_name)) > 0
            for p in [*self.pub.values(), self.diag]), 30.0)

    def release(self, logs: dict[Path, list[str]]) -> None:
        """Resume the run once each log names each of its texts (at most 60 s: the test's asserts then say what is missing)."""
        from nodesys import spin_until

        spin_until(self.ex, lambda: all(p.exists() and all(t in p.read_text(errors="replace") for t in texts)
                                        for p, texts in logs.items()), 60.0, 0.1)
        self.call("srv_resume")

    def spin(self, seconds: float) -> None:
        from nodesys import spin_until

        spin_until(self.ex, lambda: False, seconds)

    def close(self) -> None:
        import rclpy

        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def test_a_hostile_peer_without_the_key_steers_nothing(reference, tmp_path):
    """A process on the same domain and namespace that knows the topics but not the run's key sends a stop, a
    checkpoint into /tmp, a restore from a foreign file, forged rollouts, a forged learner heartbeat (another
    pid: a restore would follow) and a forged generation report: all dropped and counted; the run ends as
    serl-train's and nothing is written outside it."""
    import numpy as np
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from serl_ros import codec
    from serl_ros.nodes.auth import new_key

    params, expected = reference
    run, ns, key = tmp_path / "run", f"/hostile_{os.getpid()}", new_key()
    evil = tmp_path / "evil"
    proc = spawned(params, run, ns, "-p", "heartbeat_timeout:=30.0", env={"SERL_ROS_RUN_KEY": key})
    peer = Peer(ns, ("control", "rollouts", "generation_reports"))
    try:
        peer.start()
        ctl, schemas = peer.schemas["control"], peer.schemas
        forged = [
            ("control", codec.encode_json(ctl, {"command": "stop", "generation": 0, "checkpoint_dir": "", "id": "x-1"})),
            ("control", codec.encode_json(ctl, {"command": "checkpoint", "generation": 1, "checkpoint_dir": str(evil), "id": "x-2"})),
            ("control", codec.encode_json(ctl, {"command": "restore", "generation": 1, "checkpoint_dir": "/etc/passwd",
                                                "attempt": 9, "id": "x-3"})),
            ("generation_reports", codec.encode_json(schemas["generation_reports"], {"generation": 99, "row": {"frames": 1}})),
        ]
        z = np.zeros((2, 11), np.float32)
        forged.append(("rollouts", codec.encode(schemas["rollouts"], {
            "job_id": "g2-evaluate-0", "generation": 2, "kind": "evaluate", "index": 0, "worker": "rollout_worker_1",
            "returns": [1e6], "lengths": [2], "truncated": [True]},
            {"obs": z, "act": np.zeros((2, 3), np.float32), "rew": np.full(2, 5e5, np.float32), "next_obs": z,
             "done": np.zeros(2, np.float32)})))
        for topic, msg in forged:
            peer.pub[topic].publish(msg)
        fake = DiagnosticStatus(name=codec.status_name(ns, "learner"), message="ready", hardware_id="elsewhere:1")
        fake.values = [KeyValue(key="role", value="learner"), KeyValue(key="pid", value="1"), KeyValue(key="matched", value="1")]
        for _ in range(3):
            peer.diag.publish(DiagnosticArray(status=[fake]))
            peer.spin(0.3)
        peer.release({run / f"{n}.log": ["unsigned"] for n in ("evolution", "learner", "experience_filter")})
        out = finish(proc, timeout=240)
    finally:
        peer.close()
        stop_process_group(proc)
    assert proc.returncode == 0, out[-3000:]
    same_run(algorithmic(rows(run)), expected, run)
    assert not evil.exists()
    assert "learner lost" not in out and "restore" not in out.lower().replace("restore_", "")
    logs = {n: (run / f"{n}.log").read_text(errors="replace") for n in ("evolution", "learner", "experience_filter")}
    assert "control unsigned" in logs["learner"] or "unsigned" in logs["learner"]
    assert "unsigned" in logs["evolution"] and "unsigned" in logs["experience_filter"]
    assert not leftover_processes(ns)


# ------------------------------------------------------------------ 10. paths from the wire
def test_a_command_naming_a_path_outside_the_run_is_refused_whoever_signed_it(reference, tmp_path):
    """A checkpoint command with the run's own signature (a buggy node of the run, or a leaked key) naming a
    directory outside the run: each node refuses the path with a log line (and counts it in `refused_paths`),
    nothing is written there, and the run ends as serl-train's."""
    from serl_ros import codec
    from serl_ros.nodes.auth import RunKey, new_key

    params, expected = reference
    run, ns, key = tmp_path / "run", f"/paths_{os.getpid()}", new_key()
    evil = tmp_path / "evil"
    proc = spawned(params, run, ns, env={"SERL_ROS_RUN_KEY": key})
    peer = Peer(ns, ("control",))
    try:
        peer.start()
        cmd = codec.encode_json(peer.schemas["control"], {"command": "checkpoint", "generation": 1,
                                                          "checkpoint_dir": str(evil / "x"), "id": "b-1"})
        RunKey.from_hex(key).sign_msg(cmd)
        peer.pub["control"].publish(cmd)
        peer.release({run / f"{n}.log": ["refused the path"] for n in ("evolution", "learner")})
        out = finish(proc, timeout=240)
    finally:
        peer.close()
        stop_process_group(proc)
    assert proc.returncode == 0, out[-3000:]
    assert not evil.exists()  # at 2cf4289 the learner and evolution wrote their parts there
    same_run(algorithmic(rows(run)), expected, run)
    logs = {n: (run / f"{n}.log").read_text(errors="replace") for n in ("evolution", "learner")}
    assert "refused the path" in logs["learner"] and "refused the path" in logs["evolution"]
    assert not leftover_processes(ns)


# ------------------------------------------------------------------ 8. a worker host cut off
def _netns_ok() -> str:
    """'' where this test can make a network namespace (root, iproute2), else why not."""
    import shutil

    if os.geteuid() != 0:
        return "needs root (ip netns)"
    if not shutil.which("ip"):
        return "needs iproute2 (ip)"
    probe = f"serl_probe_{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return "" if r.returncode == 0 else f"ip netns add failed: {r.stderr.strip()}"


def _remove_link_of(pid: int) -> None:
    """What run_two_hosts.sh (shell pid `pid`) made, should it have been killed before its own cleanup ran
    (SIGKILL after the grace of stop_process_group): the processes in its namespace, its veth link, the
    namespace. Nothing when it cleaned up itself."""
    ns = f"serl_two_hosts_{pid}"
    pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
    for p in pids:
        try:
            os.kill(int(p), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass
    subprocess.run(["ip", "link", "del", f"veth_h{pid}"], capture_output=True)
    subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.mark.skipif(bool(_netns_ok()), reason=_netns_ok() or "")
def test_a_worker_host_cut_off_for_a_minute_changes_nothing(tmp_path):
    """test/run_two_hosts.sh: a rollout worker on "another machine" (its own network namespace, UDP only); after
    the first generation its link goes down, mid-generation (jobs in its hands), for 60 s (the run is asked to
    pause, so it is still there when the link comes back). Its jobs run on the local worker, the run ends equal
    to serl-train, and the results the cut-off worker sent during the cut, delivered once the link is back, are
    ignored and counted. Both sides announce a DDS lease of 180 s (LEASE_SECONDS): with Fast DDS's default of
    20 s each side drops the other during the cut, and nothing sent in it arrives at all."""

    # HalfCheetah's episodes never end early: 1,000-step jobs, so the remote worker has jobs in hand at the cut
    params = params_file(tmp_path / "params.yaml", env_id="HalfCheetah-v5", max_episode_steps=1000, total_frames=30000,
                         learning_starts=1000, test_every=7000, test_episodes=1)
    ref = tmp_path / "ref"
    # serl-train's reference runs beside the node system (which waits out the cut, paused, for a minute)
    reference = launch([sys.executable, "-m", "serl_ros.train", "--config", str(params), "--run-dir", str(ref), "--quiet"],
                       tmp_path / "ref.out")
    run = tmp_path / "run"
    proc = launch(["bash", str(Path(__file__).parent / "run_two_hosts.sh"), str(params), str(run)], tmp_path / "two_hosts.out",
                  {**os.environ, "CUT_AFTER_ROWS": "1", "CUT_SECONDS": "60", "LEASE_SECONDS": "180"})
    try:
        out = finish(proc, timeout=480)
        ref_out = finish(reference, timeout=300)
    finally:
        stop_process_group(proc)
        stop_process_group(reference)
        _remove_link_of(proc.pid)
    assert reference.returncode == 0, ref_out[-3000:]
    assert proc.returncode == 0, out[-3000:]
    assert "cut: link down after 1 generations" in out and "cut: link up" in out and "cut: resume" in out, out[-3000:]
    same_run(algorithmic(rows(run)), algorithmic(rows(ref)), run)
    evo = (run / "evolution.log").read_text(errors="replace")
    assert "rollout worker rollout_worker_remote lost" in evo  # its jobs went to the local worker
    late = [ln for ln in evo.splitlines() if "ignored a late result" in ln and "rollout_worker_remote" in ln]
    print(f"late results of the cut-off worker after the link came back: {len(late)}")
    # the DDS lease (180 s) outlasts the cut: what the worker sent during it arrives once the link is back
    assert late, "no late result of the cut-off worker arrived after the link came back"
    assert "Traceback" not in evo
