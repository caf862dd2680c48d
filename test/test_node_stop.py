"""A node's spin ends on `stop()` from any thread (serl_ros/nodes/base.py `spin_until_stopped`), with the
executor busy or idle, and the executor is shut down only after the spinning thread has left (rclpy's
`Executor.shutdown()` from another thread races the spinning thread's next wait set: docs/system.md,
"Start-up and shutdown"). Real rclpy, on this session's isolated domain (conftest)."""

from __future__ import annotations

import os
import random
import threading

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_msgs.msg import String  # noqa: E402

HANG_S = 5.0  # a spin still running this long after stop() is a hang (a normal one leaves within milliseconds)


@pytest.fixture
def ros_ns():
    from serl_ros.nodes.auth import KEY_ENV, new_key

    ns = f"/stop_{os.getpid()}"
    rclpy.init(args=["--ros-args", "-p", f"namespace:={ns}", "-r", f"__ns:={ns}"])
    old = os.environ.get(KEY_ENV)
    os.environ[KEY_ENV] = new_key()
    try:
        yield ns
    finally:
        rclpy.shutdown()
        if old is None:
            os.environ.pop(KEY_ENV, None)
        else:
            os.environ[KEY_ENV] = old


def _node(busy: bool):
    from serl_ros.nodes.base import SerlNode

    node = type("Filter", (SerlNode,), {"ROLE": "experience_filter"})("experience_filter")
    if busy:  # a 1 kHz timer and every message of the flood: the executor is never idle for long
        node.create_timer(0.001, lambda: None)
        node.create_subscription(String, "flood", lambda m: None, 10)
    else:  # nothing left to wake the executor but stop() itself
        for t in list(node.timers):
            t.cancel()
    return node


def test_stop_ends_the_spin_from_any_thread_busy_or_idle(ros_ns):
    """40 nodes in turn: each spins in a thread of its own (as the learner's and evolution's spinner does) and is
    stopped 1-10 ms in, alternately from another thread (the main loop's end, a worker's failed job) and from a
    callback of its own executor (a `stop` command), with the executor busy (1 kHz timer, a flood of messages)
    or idle (its timers cancelled: only stop()'s guard condition can wake it). Each time the spin returns
    without an exception, and the executor's shutdown afterwards finds nothing left running."""
    flood = rclpy.create_node("flood", namespace=ros_ns)
    pub = flood.create_publisher(String, "flood", 10)
    flooding = threading.Event()

    def keep_publishing():
        m = String(data="x")
        while not flooding.is_set():
            pub.publish(m)
            flooding.wait(0.0002)

    threading.Thread(target=keep_publishing, daemon=True).start()
    rng = random.Random(0)
    try:
        for i in range(40):
            busy, from_callback = i % 2 == 0, i % 4 < 2
            node = _node(busy)
            ex = SingleThreadedExecutor()
            ex.add_node(node)
            errors: list[BaseException] = []

            def spin():
                try:
                    node.spin_until_stopped(ex)
                except BaseException as e:  # noqa: BLE001 (reported below)
                    errors.append(e)

            t = threading.Thread(target=spin, daemon=True)
            t.start()
            delay = rng.uniform(0.001, 0.01)
            if from_callback:
                node.create_timer(delay, node.stop)
            else:
                threading.Event().wait(delay)
                node.stop()
            t.join(HANG_S)
            case = f"node {i} ({'busy' if busy else 'idle'}, stopped from {'a callback' if from_callback else 'another thread'})"
            assert not t.is_alive(), f"{case}: still spinning {HANG_S} s after stop()"
            assert not errors, f"{case}: the spin raised {errors[0]!r}"
            assert node.state == "stopping"
            assert ex.shutdown(timeout_sec=1.0), f"{case}: work still in progress after the spin returned"
            node.destroy_node()
    finally:
        flooding.set()
        flood.destroy_node()


def test_leave_spin_waits_for_the_spinning_thread(ros_ns):
    """leave_spin (the coordinator's, before it closes its bag): returns True once the thread in
    spin_until_stopped has left, without the node's stop hooks (its state stays as it was)."""
    node = _node(busy=False)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    t = threading.Thread(target=node.spin_until_stopped, args=(ex,), daemon=True)
    t.start()
    try:
        assert node.leave_spin(HANG_S)
        assert not t.is_alive() and node.state != "stopping"
    finally:
        t.join(HANG_S)
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()


def test_a_teardown_that_hangs_leaves_with_every_stack_in_the_log(tmp_path):
    """A node whose teardown never returns (here its destroy_node sleeps) still leaves: run_node's watchdog
    (faulthandler, TEARDOWN_S) writes every thread's stack to stderr, the node's log when the coordinator spawned
    it, naming the frame that hung, and exits with status 1 (the coordinator's grace period after `stop` is 10 s; without the watchdog this
    process would sleep its 600 s and the subprocess timeout would fail the test)."""
    import subprocess
    import sys
    import time
    from pathlib import Path

    from serl_ros.nodes.auth import KEY_ENV, new_key
    from serl_ros.nodes.process import TEARDOWN_S

    ns = f"/hang_{os.getpid()}"
    code = f"""
import time
from serl_ros.nodes import base, process

class Filter(base.SerlNode):
    ROLE = "experience_filter"

    def __init__(self):
        super().__init__("experience_filter")
        self.create_timer(0.2, self.stop)

    def destroy_node(self):
        time.sleep(600)  # hangs_in_teardown

process.exit_process(process.run_node(Filter, ["x", "--ros-args", "-p", "namespace:={ns}"]))
"""
    repo = Path(__file__).resolve().parent.parent
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=repo,
                         env={**os.environ, KEY_ENV: new_key()})
    took = time.monotonic() - t0
    assert out.returncode == 1, (out.returncode, out.stderr[-2000:])
    assert "destroy_node" in out.stderr and "Thread" in out.stderr, out.stderr[-2000:]
    assert took > TEARDOWN_S, f"left after {took:.1f} s: not through the watchdog"
