"""`SerlNode.matched()`: discovery is complete only when a node of every role of the schema has matched;
an extra listener (`ros2 topic echo`, a test probe) must not stand in for a missing node. Real rclpy, on
this session's isolated domain (conftest)."""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")


def _spin_until(nodes, pred, timeout=20.0) -> bool:
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor()
    for n in nodes:
        ex.add_node(n)
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            if pred():
                return True
            ex.spin_once(timeout_sec=0.05)
        return pred()
    finally:
        ex.shutdown()


@contextmanager
def ros_in(ns: str):
    """rclpy initialised with the run's namespace (as a node's command line sets it); yields (roles, nodes):
    roles["evolution"] / roles["rollout_worker"] are SerlNode classes of that role, and every node appended
    to `nodes` is destroyed at the end."""
    from serl_ros.nodes.base import SerlNode

    from serl_ros.nodes.auth import KEY_ENV, new_key

    roles = {r: type(r.title().replace("_", ""), (SerlNode,), {"ROLE": r}) for r in ("evolution", "rollout_worker")}
    rclpy.init(args=["--ros-args", "-p", f"namespace:={ns}", "-r", f"__ns:={ns}"])
    nodes: list = []
    old = os.environ.get(KEY_ENV)
    os.environ[KEY_ENV] = new_key()  # these nodes are one run
    try:
        yield roles, nodes
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.shutdown()
        if old is None:
            os.environ.pop(KEY_ENV, None)
        else:
            os.environ[KEY_ENV] = old


def test_an_extra_listener_does_not_complete_discovery():
    ns = f"/disc_{os.getpid()}"

    with ros_in(ns) as (roles, nodes):
        evo = roles["evolution"]("evolution")
        nodes.append(evo)
        evo.publisher("learner_requests")  # the schema's subscribers: [learner]
        evo.subscribe("rollouts", lambda h, seg: None)  # the schema's publishers: [rollout_worker]
        req, ro = evo.schemas["learner_requests"], evo.schemas["rollouts"]

        def node(name):
            n = rclpy.create_node(name, namespace=ns, use_global_arguments=False)
            nodes.append(n)
            return n

        assert not evo.matched()  # nobody listens yet
        node("probe").create_subscription(req.ros_type(), req.full_name(ns), lambda m: None, req.qos_profile())
        assert _spin_until(nodes, lambda: len(evo.get_subscriptions_info_by_topic(req.full_name(ns))) == 1
                           and evo._pubs[0][1].get_subscription_count() == 1)
        assert not evo.matched(), "one matched subscription, but it is not the learner (e.g. `ros2 topic echo`)"
        node("learner").create_subscription(req.ros_type(), req.full_name(ns), lambda m: None, req.qos_profile())
        node("probe_pub").create_publisher(ro.ros_type(), ro.full_name(ns), ro.qos_profile())
        assert _spin_until(nodes, lambda: evo._subs[0][1].get_publisher_count() == 1
                           and len(evo.get_subscriptions_info_by_topic(req.full_name(ns))) == 2)
        time.sleep(0.5)
        assert not evo.matched(), "the learner listens, but no rollout worker publishes rollouts yet"
        node("rollout_worker_2").create_publisher(ro.ros_type(), ro.full_name(ns), ro.qos_profile())
        assert _spin_until(nodes, evo.matched), "rollout_worker_2 counts as a rollout worker: discovery is complete"


def test_a_workers_own_jobs_topic_is_matched_by_evolution_only():
    """`~/jobs` is private to each rollout worker: the worker subscribes to <ns>/<its name>/jobs and counts
    as matched only once evolution publishes there (not a foreign publisher, not evolution's topic for
    another worker); evolution's per-worker writers are not part of evolution's own `matched()`."""
    ns = f"/discjobs_{os.getpid()}"

    with ros_in(ns) as (roles, nodes):
        Evolution, Worker = roles["evolution"], roles["rollout_worker"]
        worker = Worker("rollout_worker_1")
        evo = Evolution("evolution")
        nodes += [worker, evo]
        worker.subscribe("jobs", lambda h, seg: None)
        s = worker.schemas["jobs"]
        assert worker.topic("jobs") == f"{ns}/rollout_worker_1/jobs" == s.full_name(ns, "rollout_worker_1")
        probe = rclpy.create_node("probe", namespace=ns, use_global_arguments=False)
        nodes.append(probe)
        probe.create_publisher(s.ros_type(), s.full_name(ns, "rollout_worker_1"), s.qos_profile())
        other = evo.publisher("jobs", to="rollout_worker_2")
        assert _spin_until(nodes, lambda: worker._subs[0][1].get_publisher_count() == 1)
        time.sleep(0.5)
        assert not worker.matched(), "a foreign publisher on the worker's topic is not evolution"
        assert other.endpoint.topic_name == f"{ns}/rollout_worker_2/jobs" and other.endpoint.get_subscription_count() == 0
        assert evo.matched() and not evo._pubs, "a worker's jobs topic is not part of evolution's own discovery"
        mine = evo.publisher("jobs", to="rollout_worker_1")
        assert _spin_until(nodes, worker.matched), "evolution publishes on the worker's topic: discovery is complete"
        assert _spin_until(nodes, lambda: mine.endpoint.get_subscription_count() == 1)


def test_start_early_joins_the_graph_before_the_node_and_leaves_no_trace(tmp_path):
    """The nodes' executables (serl_ros/nodes/launch.py) call start_early before importing torch or MuJoCo:
    a hidden `_boot_<pid>` node exists in the run's namespace from then on (this process's DDS participant),
    and once run_node has built the real node, in the same context, the hidden one is gone."""
    import subprocess
    import sys

    ns = f"/early_{os.getpid()}"
    code = f"""
import os, rclpy
from serl_ros.nodes import base, process

process.start_early(["x", "--ros-args", "-p", "namespace:={ns}"])
probe = rclpy.create_node("probe", namespace="/early_probe", use_global_arguments=False)
boot = ("_boot_" + str(os.getpid()), "{ns}")
print("before", boot in probe.get_node_names_and_namespaces())
seen = {{}}

class Filter(base.SerlNode):
    ROLE = "experience_filter"

    def __init__(self):
        super().__init__("experience_filter")
        self.create_timer(0.5, self.look)

    def look(self):
        names = probe.get_node_names_and_namespaces()
        seen.update(boot=boot in names, real=("experience_filter", "{ns}") in names)
        self.stop()

rc = process.run_node(Filter, ["x", "--ros-args", "-p", "namespace:={ns}"])
print("after", seen.get("boot"), seen.get("real"), rc)
"""
    repo = Path(__file__).resolve().parent.parent
    from serl_ros.nodes.auth import KEY_ENV, new_key

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=repo,
                         env={**os.environ, KEY_ENV: new_key()})
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["before", "True", "after", "False", "True", "0"], out.stdout + out.stderr[-2000:]


def test_evolution_opens_a_jobs_topic_per_worker_heard_and_none_for_a_bad_name():
    """RemoteExecutor.heartbeat: the first heartbeat of a worker opens <ns>/<worker>/jobs; one whose name is no
    ROS node name (a foreign publisher on /diagnostics) opens nothing and never counts as alive; a worker
    counts as alive only once its heartbeat says matched and the writer has matched its reader; one silent for
    worker_timeout is lost (note_silent), with or without a job in hand, and alive again once heard."""
    from serl_ros.nodes.evolution import RemoteExecutor

    ns = f"/discexec_{os.getpid()}"

    with ros_in(ns) as (roles, nodes):
        Evolution, Worker = roles["evolution"], roles["rollout_worker"]
        evo = Evolution("evolution")
        nodes.append(evo)
        ex = RemoteExecutor(evo, worker_timeout=5.0)
        ex.heartbeat("bad name/x", True)
        ex.heartbeat("rollout_worker_3", False)
        assert list(ex.sends) == ["rollout_worker_3"] and ex.alive() == []
        assert ex.sends["rollout_worker_3"].endpoint.topic_name == f"{ns}/rollout_worker_3/jobs"
        ex.heartbeat("rollout_worker_3", True)
        assert ex.alive() == [], "its heartbeat says matched, but no reader of its topic exists yet"
        worker = Worker("rollout_worker_3")
        nodes.append(worker)
        worker.subscribe("jobs", lambda h, seg: None)
        assert _spin_until(nodes, lambda: ex.alive() == ["rollout_worker_3"]), "the writer matched the worker's reader"
        ex.note_silent()
        assert ex.lost == [], "heard within worker_timeout: not lost"
        ex.workers["rollout_worker_3"] -= 5.0  # its last heartbeat 5 s ago, and no job in hand
        assert ex.alive() == []
        ex.note_silent()
        ex.note_silent()
        assert ex.lost == ["rollout_worker_3"], "silent for worker_timeout: lost (once), though it held no job"
        ex.heartbeat("rollout_worker_3", True)
        assert ex.alive() == ["rollout_worker_3"] and ex.lost == ["rollout_worker_3"], "heard again: alive; the record stays"
        # a heartbeat of a new worker that arrives while alive() runs (the executor's thread, between two items)
        real = ex.sends["rollout_worker_3"]

        class Arrives:
            def __init__(self):
                self.endpoint = self

            def get_subscription_count(self):
                ex.heartbeat("rollout_worker_4", True)
                return real.endpoint.get_subscription_count()

        ex.sends["rollout_worker_3"] = Arrives()
        assert ex.alive() == ["rollout_worker_3"], "a worker heard during the look is seen at the next one"
        ex.sends["rollout_worker_3"] = real


def test_a_train_finished_after_a_restore_arrived_goes_out_under_its_own_attempt():
    """The learner trains a request of attempt 0 while a restore (attempt 1) arrives on its executor thread:
    the actor it publishes at the end is attempt 0's, so evolution drops it as old, instead of taking it as
    attempt 1's (newer than the restored actor's version 0, which it would then drop: the abandoned attempt's
    actor kept for generations)."""
    from serl_ros.nodes.learner import LearnerNode

    ns = f"/discattempt_{os.getpid()}"
    with ros_in(ns) as (roles, nodes):
        learner = LearnerNode()
        nodes.append(learner)
        evo = roles["evolution"]("evolution")
        nodes.append(evo)
        got = []
        evo.subscribe("rl_actor", lambda h, seg: got.append(h), {"n_params": learner.shapes.n_params})
        assert _spin_until(nodes, lambda: learner.send_actor.endpoint.get_subscription_count() > 0)
        learner.see_attempt(1)  # the restore's command, handled while the request below was being trained
        learner._train({"request_id": "train-1-1", "op": "train", "generation": 1, "frames": 10, "t_frac": 0.0,
                        "expect_kept": [], "expect_rl": []})
        assert _spin_until(nodes, lambda: bool(got)), "no rl_actor message"
        assert [(h["attempt"], h["generation"]) for h in got] == [(0, 1)], got


def test_a_restore_whose_attempt_the_node_already_saw_still_loads_the_checkpoint():
    """Evolution can be moved to attempt k by the new learner's actor (or a job id of attempt k) before the
    coordinator's `restore` of attempt k reaches it: that command must still load the checkpoint (queued for
    the main thread, state `restoring`), not be answered at once as a copy of one already done; a copy that
    comes while it restores is not answered either (the real answer comes when the restore is done)."""
    from serl_ros.nodes.evolution import EvolutionNode

    ns = f"/discrestore_{os.getpid()}"
    with ros_in(ns) as (roles, nodes):
        evo = EvolutionNode()
        nodes.append(evo)
        acks = []
        evo.send_ack = acks.append  # what it would answer on checkpoint_acks
        evo.see_attempt(1)  # the learner's actor of attempt 1 came first
        f = {"command": "restore", "attempt": 1, "generation": 2, "checkpoint_dir": "/nowhere/checkpoint.pt"}
        evo.on_command(f)
        assert evo.state == "restoring" and evo.todo.qsize() == 1 and acks == [], (evo.state, acks)
        evo.on_command(dict(f))  # a copy, while the restore is queued
        assert evo.todo.qsize() == 1 and acks == [], acks
