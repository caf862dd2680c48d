"""The running node system's ROS graph is exactly the contract in msg_schemas/.

One whole run (test/run_system.sh: every node a separate process started like `ros2 run`, 2 rollout
workers) on this session's ROS domain, under a namespace of its own. Once the coordinator's `status` says
"running", rclpy's graph API (from a node in another namespace, in a context of its own) must show:

- the nodes of the run: coordinator, evolution, experience_filter, learner, rollout_worker_1, _2;
- under the namespace, exactly the topics and services of the schemas, with their types (a private
  topic, `~/jobs`, once for each rollout worker: <ns>/rollout_worker_1/jobs, subscribed by that worker
  alone); outside it, only `/diagnostics` (DiagnosticArray) besides ROS's own `/rosout` and
  `/parameter_events`. ROS's standard
  per-node services (`<ns>/<node>/describe_parameters`, `get_parameters`, ... `get_type_description`,
  see ROS_NODE_SERVICES) are not ours and are excluded by that name pattern;
- for every topic, the nodes publishing and subscribing (rollout_worker_<k> counts as rollout_worker) are
  the schema's `publishers` / `subscribers` (`any` in a list: others may join, the named ones must be
  there), with the schema's reliability and durability.

Then the coordinator's `stop` service ends the run: run_system.sh exits 0 and no process whose command line
names the namespace is left.
"""

from __future__ import annotations

import os
import re
import subprocess
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from nodesys import run_report, spin_until, leftover_processes, params_text, stop_process_group  # noqa: E402
from serl_ros import codec  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
RUN_SYSTEM = REPO / "test" / "run_system.sh"

# A tiny run that lasts long enough to look at it (stopped through the `stop` service long before the end).
PARAMS = params_text(total_frames=6000)

WORKERS = 2
NODES = ("coordinator", "evolution", "experience_filter", "learner") + tuple(f"rollout_worker_{k}" for k in range(1, WORKERS + 1))
ROLES = ("coordinator", "evolution", "experience_filter", "learner", "rollout_worker")
# ROS's own, not ours: the global topics every node has, and the standard services of every rclpy node
# (parameter services and, since Iron, the type description service) under <ns>/<node>/.
ROS_TOPICS = {"/rosout", "/parameter_events"}
ROS_NODE_SERVICES = ("describe_parameters", "get_parameter_types", "get_parameters", "get_type_description",
                     "list_parameters", "set_parameters", "set_parameters_atomically")  # fmt: skip


def role_of(node_name: str) -> str:
    """rollout_worker_<k> → rollout_worker; the other nodes are named after their role."""
    return "rollout_worker" if re.fullmatch(r"rollout_worker_\d+", node_name) else node_name


def ros_node_service(name: str, ns: str) -> bool:
    """`<ns>/<node>/<standard service>`: a service rclpy creates for every node."""
    m = re.fullmatch(re.escape(ns) + r"/([A-Za-z0-9_]+)/([a-z_]+)", name)
    return bool(m) and m.group(2) in ROS_NODE_SERVICES


class Observer:
    """An rclpy node in a context of its own, in a namespace apart from the run's."""

    def __init__(self, name: str):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(name, namespace=f"/serl_observer_{os.getpid()}", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout: float, poll: float = 0.05) -> bool:
        return spin_until(self.executor, predicate, timeout, poll)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def topic_names(s, ns: str) -> list[str]:
    """A topic schema's full names in this run: one, or for a private topic (`~/jobs`) one per node of its
    subscriber role (<ns>/rollout_worker_1/jobs, ...)."""
    if not s.private:
        return [s.full_name(ns)]
    return [s.full_name(ns, n) for n in NODES if role_of(n) == s.subscribers[0]]


def expected_graph(ns: str):
    """(topics {name: type}, services {name: type}, schemas by name) from msg_schemas/."""
    schemas = codec.load_schemas()
    topics = {name: s.type for s in schemas.values() if s.kind == "topic" for name in topic_names(s, ns)}
    services = {s.full_name(ns): s.type for s in schemas.values() if s.kind == "service"}
    return topics, services, schemas


def graph_snapshot(node, ns: str) -> dict:
    """The parts of the live graph the checks look at, as plain data."""
    snap: dict = {
        "nodes": sorted(n for n, nsp in node.get_node_names_and_namespaces() if nsp == ns),
        "topics": {name: list(types) for name, types in node.get_topic_names_and_types()},
        "services": {name: list(types) for name, types in node.get_service_names_and_types()},
        "servers": {},
        "endpoints": {},
    }
    for n in snap["nodes"]:
        snap["servers"][n] = sorted(x for x, _ in node.get_service_names_and_types_by_node(n, ns))
    for name in snap["topics"]:
        snap["endpoints"][name] = {
            what: sorted((i.node_namespace, i.node_name, i.qos_profile.reliability.name, i.qos_profile.durability.name)
                         for i in infos)
            for what, infos in (("publishers", node.get_publishers_info_by_topic(name)),
                                ("subscribers", node.get_subscriptions_info_by_topic(name)))}  # fmt: skip
    return snap


def graph_problems(snap: dict, ns: str) -> dict[str, list[str]]:
    """Everything in the snapshot that differs from msg_schemas/, by check: "nodes", "topics", "services",
    and "endpoints <schema>" for each topic schema (an empty list where it matches)."""
    want_topics, want_services, schemas = expected_graph(ns)
    problems: dict[str, list[str]] = {"nodes": [], "topics": [], "services": []}

    if snap["nodes"] != sorted(NODES):
        problems["nodes"].append(f"nodes under {ns}: {snap['nodes']}, expected {sorted(NODES)}")

    topics = snap["topics"]
    ours = {n: t for n, t in topics.items() if n.startswith(ns + "/") or n == "/diagnostics"}
    p = problems["topics"]
    for name, typ in sorted(want_topics.items()):
        if name not in ours:
            p.append(f"topic {name} ({typ}) missing")
        elif ours[name] != [typ]:
            p.append(f"topic {name}: types {ours[name]}, expected [{typ}]")
    for name in sorted(set(ours) - set(want_topics)):
        p.append(f"topic {name} ({ours[name]}) is in no schema")
    foreign = sorted(set(topics) - set(ours) - ROS_TOPICS)
    if foreign:
        p.append(f"topics neither ours nor ROS's own: {foreign}")

    p = problems["services"]
    services = {name: types for name, types in snap["services"].items()
                if name.startswith(ns + "/") and not ros_node_service(name, ns)}  # fmt: skip
    for name, typ in sorted(want_services.items()):
        if name not in services:
            p.append(f"service {name} ({typ}) missing")
        elif services[name] != [typ]:
            p.append(f"service {name}: types {services[name]}, expected [{typ}]")
    for name in sorted(set(services) - set(want_services)):
        p.append(f"service {name} ({services[name]}) is in no schema")
    for s in schemas.values():  # offered by the schema's server and nobody else
        if s.kind == "service":
            servers = sorted(n for n, names in snap["servers"].items() if s.full_name(ns) in names)
            if [role_of(n) for n in servers] != [s.server]:
                p.append(f"service {s.full_name(ns)}: offered by {servers}, schema server {s.server}")

    for s in schemas.values():
        if s.kind != "topic":
            continue
        p = problems[f"endpoints {s.name}"] = []
        for name in topic_names(s, ns):
            ends = snap["endpoints"].get(name, {"publishers": [], "subscribers": []})
            for what, declared in (("publishers", s.publishers), ("subscribers", s.subscribers)):
                mine = [e for e in ends[what] if e[0] == ns]
                roles = {role_of(e[1]) for e in mine}
                named = set(declared) - {"any"}
                if "any" in declared:
                    if not named <= roles:
                        p.append(f"{name} {what}: {sorted(roles)} lacks {sorted(named - roles)} (schema: {list(declared)})")
                elif roles != named:
                    p.append(f"{name} {what}: {sorted(roles)}, schema: {sorted(named)}")
                want_qos = (s.qos.reliability.upper(), s.qos.durability.upper())
                for _, node_name, rel, dur in mine:
                    if (rel, dur) != want_qos:
                        p.append(f"{name} {what}: {node_name} has {rel}/{dur}, schema {want_qos[0]}/{want_qos[1]}")
                if "rollout_worker" in declared:
                    workers = sorted(e[1] for e in mine if role_of(e[1]) == "rollout_worker")
                    if s.private and what == "subscribers":  # the one worker whose topic it is, and no other
                        want = [name[len(ns) + 1:].split("/")[0]]
                    else:  # every worker, not just one
                        want = sorted(n for n in NODES if role_of(n) == "rollout_worker")
                    if workers != want:
                        p.append(f"{name} {what}: rollout workers {workers}, expected {want}")
    return problems


@pytest.fixture(scope="module")
def system(tmp_path_factory):
    """One whole run: the graph snapshot once it is up, then stopped through the `stop` service.

    Returns a dict: ns, problems (graph_problems), running_procs (ns_processes while up), stop (the service's answer), rc, status (the last one),
    left (processes naming the namespace after the run), checkpoint (whether the final checkpoint exists),
    output (the tail of run_system.sh's output).
    """
    tmp = tmp_path_factory.mktemp("graph")
    params = tmp / "params.yaml"
    params.write_text(PARAMS)
    run_dir = tmp / "run"
    ns = f"/serl_graph_{os.getpid()}_{int(time.time() * 1000) % 100000}"
    out_path = tmp / "run_system.out"
    out = open(out_path, "wb")
    proc = subprocess.Popen(["bash", str(RUN_SYSTEM), str(params), str(run_dir), str(WORKERS)],
                            env={**os.environ, "SERL_NS": ns}, stdout=out, stderr=subprocess.STDOUT,
                            start_new_session=True)  # fmt: skip
    obs = Observer("graph_observer")
    result: dict = {"ns": ns}
    tail = lambda: run_report(out_path, run_dir)  # noqa: E731
    try:
        status: dict = {}
        s = codec.load_schemas()["status"]
        obs.node.create_subscription(String, s.full_name(ns), lambda m: status.update(codec.decode_json(s, m)),
                                     s.qos_profile())  # fmt: skip
        beats: dict[str, list] = {}  # node -> its heartbeats' key/values (strings, as sent)

        def on_diag(msg) -> None:
            for st in msg.status:
                node = codec.status_node(st.name, ns)
                if node and "/" not in node:  # a node's own heartbeat (not the coordinator's supervision entries)
                    beats.setdefault(node, []).append(st)

        d = codec.load_schemas()["diagnostics"]
        obs.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, d.qos_profile())
        result["heartbeats"] = beats
        obs.spin_until(lambda: status.get("state") == "running" or proc.poll() is not None, 90.0)
        if status.get("state") != "running":
            pytest.fail(f"no 'running' status from the coordinator (status {status}, exit {proc.poll()}):\n{tail()}")

        # discovery converges within a second or two: look until the graph matches the schemas, or until
        # it has not changed for 3 s with every node in it, or 15 s have passed
        t0 = time.monotonic()
        last, since = None, time.monotonic()
        while True:
            obs.spin_until(lambda: False, 0.5)
            snap = graph_snapshot(obs.node, ns)
            problems = graph_problems(snap, ns)
            if snap != last:
                last, since = snap, time.monotonic()
            if not any(problems.values()) or time.monotonic() - t0 > 15.0 or (
                    snap["nodes"] == sorted(NODES) and time.monotonic() - since > 3.0):  # fmt: skip
                break
        result["problems"] = problems
        result["running_procs"] = leftover_processes(ns)  # the scan below must see the run while it is up

        client = obs.node.create_client(Trigger, codec.load_schemas()["srv_stop"].full_name(ns))
        if not client.wait_for_service(timeout_sec=10.0):
            pytest.fail(f"no stop service at {client.srv_name}")
        future = client.call_async(Trigger.Request())
        if not obs.spin_until(future.done, 10.0):
            pytest.fail("no answer from the stop service")
        result["stop"] = future.result()
        # the last status says it stopped (transient local: seen even if it comes just before the exit)
        obs.spin_until(lambda: status.get("state") in ("stopping", "done", "failed") or proc.poll() is not None, 30.0)
        obs.spin_until(lambda: status.get("state") in ("stopping", "done", "failed"), 1.0)
        try:
            result["rc"] = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            pytest.fail(f"run_system.sh still running 20 s after the coordinator said {status.get('state')!r} "
                        f"(stop asked: {result['stop'].message}):\n{tail()}")
        result["status"] = dict(status)
        result["checkpoint"] = (run_dir / "checkpoint.pt").is_file()
        left = []
        for _ in range(20):  # processes may take a moment to be reaped
            left = leftover_processes(ns)
            if not left:
                break
            time.sleep(0.1)
        result["left"] = left
        result["output"] = tail()
        yield result
    finally:
        obs.close()
        stop_process_group(proc)
        out.close()


def _assert_none(problems: list[str], what: str) -> None:
    assert not problems, f"the live {what} differ from msg_schemas/:\n  " + "\n  ".join(problems)


def test_nodes(system):
    _assert_none(system["problems"]["nodes"], "nodes")


def test_topics_and_types(system):
    _assert_none(system["problems"]["topics"], "topics")


def test_services_and_types(system):
    _assert_none(system["problems"]["services"], "services")


# Mismatches between msg_schemas/ and the nodes found when this test was written (reported to the lead);
# strict: the mark must go once the schema or the node is fixed.
KNOWN_ENDPOINT_MISMATCHES: dict[str, str] = {}


@pytest.mark.parametrize("schema", [
    pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_ENDPOINT_MISMATCHES[n]))
    if n in KNOWN_ENDPOINT_MISMATCHES else n
    for n, s in sorted(codec.load_schemas().items()) if s.kind == "topic"])  # fmt: skip
def test_publishers_and_subscribers(system, schema):
    _assert_none(system["problems"][f"endpoints {schema}"], f"endpoints of {schema}")


def test_stop_service_ends_the_run(system):
    assert system["stop"].success, system["stop"].message
    assert system["rc"] == 0, f"run_system.sh exited {system['rc']}:\n{system['output']}"
    assert system["status"].get("state") in ("stopping", "done"), system["status"]
    assert system["checkpoint"], "stop did not write the final checkpoint"
    assert len(system["running_procs"]) >= len(NODES), f"the /proc scan missed the running nodes: {system['running_procs']}"
    assert not system["left"], "processes of the run left after it stopped:\n" + "\n".join(system["left"])


def test_heartbeats_hold_only_declared_keys(system):
    """Every key of every node's heartbeat is declared in msg_schemas/diagnostics.yaml (`heartbeat:`) for that
    node's role, and its value parses as the declared type within range (codec.read_heartbeat, what the
    coordinator and evolution act through); every key some node acts on (`read_by`) was seen from a role
    that declares it."""
    schema = codec.load_schemas()["diagnostics"]
    beats = system["heartbeats"]
    assert sorted(beats) == sorted(NODES), f"heartbeats from {sorted(beats)}"
    problems, seen = [], set()
    for node, statuses in beats.items():
        for st in statuses:
            try:
                codec.read_heartbeat(schema, st)
            except codec.CodecError as e:
                problems.append(f"{node}: {e}")
                continue
            for kv in st.values:
                hb = codec.heartbeat_key(schema, kv.key)
                seen.add(hb.name)
                if "any" not in hb.sent_by and role_of(node) not in hb.sent_by:
                    problems.append(f"{node}: key {kv.key!r} is declared for {hb.sent_by}, not {role_of(node)}")
    assert not problems, "\n".join(sorted(set(problems)))
    acted_on = {n for n, hb in schema.heartbeat.items() if hb.read_by}
    assert acted_on - seen == set(), f"keys some node acts on but no node sent: {sorted(acted_on - seen)}"
