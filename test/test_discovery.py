"""`SerlNode.matched()`: discovery is complete only when a node of every role of the schema has matched;
an extra listener (`ros2 topic echo`, a test probe) must not stand in for a missing node. Real rclpy, on
this session's isolated domain (conftest)."""

from __future__ import annotations

import os
import time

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


def test_an_extra_listener_does_not_complete_discovery():
    from serl_ros.nodes.common import SerlNode

    ns = f"/disc_{os.getpid()}"

    class Evolution(SerlNode):
        ROLE = "evolution"

    rclpy.init(args=["--ros-args", "-p", f"namespace:={ns}", "-r", f"__ns:={ns}"])
    nodes = []
    try:
        evo = Evolution("evolution")
        nodes.append(evo)
        evo.publisher("jobs")  # the schema's subscribers: [rollout_worker]
        s = evo.schemas["jobs"]

        def listen(name):
            n = rclpy.create_node(name, namespace=ns, use_global_arguments=False)
            n.create_subscription(s.ros_type(), s.full_name(ns), lambda m: None, s.qos_profile())
            nodes.append(n)
            return n

        assert not evo.matched()  # nobody listens yet
        listen("probe")  # an extra listener, e.g. `ros2 topic echo /x/jobs`
        assert _spin_until(nodes, lambda: len(evo.get_subscriptions_info_by_topic(s.full_name(ns))) == 1
                           and evo._pubs[0][1].get_subscription_count() == 1)
        assert not evo.matched(), "one matched subscription, but it is not a rollout worker"
        listen("rollout_worker_1")
        assert _spin_until(nodes, evo.matched), "a rollout worker matched: discovery is complete"
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.shutdown()
