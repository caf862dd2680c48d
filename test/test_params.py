"""Parameters as ROS describes them, through a running node's own rcl_interfaces services (what `ros2 param
describe/get/set` call): every parameter's type, range and rule from the one table (serl_ros.core.config),
read_only where a running node cannot take a new value, and a refused `set` saying why."""

from __future__ import annotations

import os
import signal
import time

import pytest

rclpy = pytest.importorskip("rclpy")
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from nodesys import stop_process_group  # noqa: E402
from serl_ros.core.config import FIELDS, SYSTEM, ros_bounds  # noqa: E402
from serl_ros.nodes.auth import KEY_ENV, new_key  # noqa: E402
from test_node_system import launch, ros2run  # noqa: E402


def _call(node, ex, srv_type, name: str, request, timeout: float = 60.0):
    cli = node.create_client(srv_type, name)
    assert cli.wait_for_service(timeout_sec=timeout), f"no service {name}"
    fut = cli.call_async(request)
    ex.spin_until_future_complete(fut, timeout_sec=timeout)
    assert fut.result() is not None, f"no answer from {name}"
    return fut.result()


def _value(kind: int, v) -> ParameterValue:
    out = ParameterValue(type=kind)
    setattr(out, {ParameterType.PARAMETER_DOUBLE: "double_value", ParameterType.PARAMETER_INTEGER: "integer_value",
                  ParameterType.PARAMETER_STRING: "string_value"}[kind], v)
    return out


def test_parameters_are_described_ranged_and_read_only_through_the_node_services(tmp_path):
    ns = f"/params_{os.getpid()}"
    proc = launch(ros2run("evolution", "--ros-args", "-p", f"namespace:={ns}", "-p", "sigma:=0", "-p", "actor_lr:=1"),
                  tmp_path / "evolution.out", {**os.environ, KEY_ENV: new_key()})
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("param_probe", namespace=f"/probe_{os.getpid()}", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    target = f"{ns}/evolution"
    try:
        names = [*FIELDS, *SYSTEM]
        desc = _call(node, ex, DescribeParameters, f"{target}/describe_parameters", DescribeParameters.Request(names=names))
        assert [d.name for d in desc.descriptors] == names
        for d in desc.descriptors:
            live = d.name in SYSTEM and SYSTEM[d.name].live
            assert d.read_only == (not live), d.name
            assert not d.dynamic_typing, d.name
            bounds = ros_bounds(d.name)
            ranges = [(r.from_value, r.to_value) for r in [*d.floating_point_range, *d.integer_range]]
            assert ranges == ([tuple(bounds)] if bounds else []), (d.name, ranges, bounds)
            assert d.additional_constraints == (SYSTEM[d.name].rule if d.name in SYSTEM else FIELDS[d.name].metadata["rule"])
        by = {d.name: d for d in desc.descriptors}
        assert (by["beta"].floating_point_range[0].from_value, by["beta"].floating_point_range[0].to_value) == (0.0, 1.0)
        assert by["beta"].additional_constraints == "0 < beta < 1" and by["beta"].type == ParameterType.PARAMETER_DOUBLE
        assert by["population_size"].integer_range[0].from_value == 2

        # the values are the checked ones: sigma 0 is the variant's own 0.01; the YAML-style int 1 is a double
        got = _call(node, ex, GetParameters, f"{target}/get_parameters", GetParameters.Request(names=["sigma", "actor_lr", "rb_rl_size"]))
        assert [v.double_value for v in got.values[:2]] == [0.01, 1.0] and got.values[2].integer_value == 50_000
        assert [v.type for v in got.values] == [ParameterType.PARAMETER_DOUBLE] * 2 + [ParameterType.PARAMETER_INTEGER]

        def set_(name: str, kind: int, v):
            req = SetParameters.Request(parameters=[ParameterMsg(name=name, value=_value(kind, v))])
            return _call(node, ex, SetParameters, f"{target}/set_parameters", req).results[0]

        r = set_("beta", ParameterType.PARAMETER_DOUBLE, 0.5)
        assert not r.successful and "read-only" in r.reason, r.reason
        r = set_("worker_timeout", ParameterType.PARAMETER_DOUBLE, -1.0)
        assert not r.successful and "out of range" in r.reason, r.reason
        r = set_("worker_timeout", ParameterType.PARAMETER_DOUBLE, 0.0)  # in ROS's closed range, not in "> 0"
        assert not r.successful and "parameter 'worker_timeout' = 0.0: must be > 0" in r.reason, r.reason
        r = set_("worker_timeout", ParameterType.PARAMETER_DOUBLE, 9.0)
        assert r.successful, r.reason
        got = _call(node, ex, GetParameters, f"{target}/get_parameters", GetParameters.Request(names=["worker_timeout", "beta"]))
        assert (got.values[0].double_value, got.values[1].double_value) == (9.0, 0.25)
        deadline = time.monotonic() + 30
        while "parameter 'worker_timeout' = 9.0 from now on" not in (tmp_path / "evolution.out").read_text():
            assert time.monotonic() < deadline, (tmp_path / "evolution.out").read_text()[-2000:]
            time.sleep(0.1)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        finally:
            stop_process_group(proc)
