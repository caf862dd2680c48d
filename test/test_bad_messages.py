"""Malformed and stale messages injected into a running node system are dropped, counted and logged, and
change nothing.

One strict run (test/run_system.sh, 1 rollout worker, ~20 s) under a namespace of its own. A foreign node
in this process publishes, on every data topic the nodes subscribe to (MALFORMED_TOPICS):

- as soon as the run is "running", malformed messages built by hand (Float32MultiArray with the JSON
  header in layout.dim[0].label, or String), each a valid message with one thing wrong (MULTIARRAY_CASES,
  JSON_CASES): data shorter than the header says, a segment renamed, strides not adding up, NaN / inf
  in the data or the header, a header that is not JSON, schema version 99, another schema's name, a
  field missing or unknown, a truncated JSON string, on `control` an unknown command, and on the
  worker's own `jobs` topic a job addressed to another worker (JOBS_CASES), on `go_requests` a request of
  a future generation placed outside its group (GO_CASES);
- once the run is past generation 3, a well-formed message (codec.encode / encode_json) of generation 0
  with ids the system never issued, on every topic with a stale rule (STALE).

On the keep_last topic rl_actor (depth 1) each message waits until the receiver has logged the last one's
drop, as a burst would be lost in the queues; the keep_all topics get theirs at once.

Then:

(a) the run completes (exit 0) and its metrics.csv equals serl-train's for the same config, apart from
    TIMING_COLUMNS: nothing injected entered a buffer or changed a decision;
(b) every node's heartbeat kept coming, from the same process, until the coordinator said "done";
(c) each node's heartbeat on /diagnostics counts exactly the drops expected, by topic and reason
    (`drops <topic> <reason>` key/values, DropCounter.as_dict), and no others; the key names the full
    topic (`drops <ns>/rollout_worker_1/jobs stale`; the other checks also accept the schema name);
(d) each drop wrote one warning line "dropped a message on <topic>: ... (drop n for <reason> there, ...)" to
    the node's log (<run_dir>.logs/<node>.log), the same counts as its diagnostics.

Expectations come from msg_schemas/ (`subscribers`). Where a node does not do what the schemas or the
stale rules say, the single case is marked xfail(strict=True) with the reason (KNOWN_GAPS).
"""

from __future__ import annotations

import array
import csv
import json
import os
import re
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, String  # noqa: E402

from nodesys import call_trigger, params_text, run_report, spin_until, stop_process_group, trigger_clients  # noqa: E402
from serl_ros import codec  # noqa: E402
from serl_ros.core.config import load_config  # noqa: E402
from serl_ros.core.loop import shapes_for  # noqa: E402
from serl_ros.core.metrics import TIMING_COLUMNS  # noqa: E402
from serl_ros.nodes.auth import KEY_ENV, RunKey, new_key  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
RUN_SYSTEM = REPO / "test" / "run_system.sh"

# The tiny config (~15 generations). The run is paused (the coordinator's pause service) while the messages
# go in, so however fast it runs, every injection lands mid-run; it is resumed and runs to its end.
PARAMS = params_text(total_frames=3000)

WORKER = "rollout_worker_1"
NODES = ("coordinator", "evolution", "experience_filter", "learner", WORKER)
STALE_AFTER = 3  # stale messages go out once the coordinator reports this generation finished

SCHEMAS = codec.load_schemas()
# every topic some node subscribes to, except /diagnostics (native, not decoded) and status/metrics (no node listens)
MALFORMED_TOPICS = ("jobs", "rollouts", "kept", "filter_decisions", "learner_requests", "learner_reports",
                    "go_requests", "distil_requests", "go_results", "rl_actor", "generation_reports", "control",
                    "checkpoint_acks")  # fmt: skip


def node_of(role: str) -> str:
    return WORKER if role == "rollout_worker" else role


def topic_name(topic: str, ns: str) -> str:
    """The full name of a schema's topic in this run (the private `~/jobs`: the one worker's own)."""
    return SCHEMAS[topic].full_name(ns, WORKER if SCHEMAS[topic].private else None)


def subscribers(topic: str) -> list[str]:
    """The nodes of this run that subscribe to `topic`, by its schema."""
    return [node_of(r) for r in SCHEMAS[topic].subscribers if r != "any"]


# ------------------------------------------------------------------------------------- valid messages

def _shapes():
    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".yaml") as f:
        f.write(PARAMS)
        f.flush()
        cfg, _ = load_config(f.name)
    return shapes_for(cfg)


SHAPES = _shapes()


def _trajectory(job_id: str, worker: str) -> tuple[dict, dict]:
    t = 2
    z = lambda *s: np.zeros(s, np.float32)  # noqa: E731
    return ({"job_id": job_id, "generation": 0, "kind": "evaluate", "index": 0, "worker": worker, "returns": [0.5],
             "lengths": [t], "truncated": [True]},
            {"obs": z(t, SHAPES.obs_dim), "act": z(t, SHAPES.act_dim), "rew": z(t), "next_obs": z(t, SHAPES.obs_dim),
             "done": z(t)})  # fmt: skip


def valid_fields(topic: str) -> tuple[dict, dict | None]:
    """A well-formed message's (header or fields, segments) for `topic`: generation 0, ids never issued.

    Harmless if a node took it anyway: `control` says pause (only the coordinator pauses), acks name a
    checkpoint nobody asked for.
    """
    params = {"params": np.full(SHAPES.n_params, 0.01, np.float32)}
    return {
        "jobs": ({"job_id": "foreign-job-1", "generation": 0, "kind": "evaluate", "index": 0, "episodes": 1, "noise": 0.0,
                  "worker": WORKER, "seed": 3, "seed_generation": 0}, params),
        "rollouts": _trajectory("foreign-rollout-1", WORKER),
        "kept": _trajectory("foreign-kept-1", "experience_filter"),
        "go_requests": ({"request_id": "foreign-go-1", "generation": 0, "index": 0, "group": 1, "position": 0}, params),
        "distil_requests": ({"request_id": "foreign-distil-1", "generation": 0, "index": 0},
                            {"better": params["params"], "worse": params["params"],
                             "states": np.zeros((4, SHAPES.obs_dim), np.float32)}),
        "go_results": ({"request_id": "foreign-go-result-1", "generation": 0, "index": 0, "mean_q": None}, params),
        "rl_actor": ({"version": 0, "updates": 0, "generation": 0, "attempt": 0}, params),
        "filter_decisions": ({"generation": 0, "phase": "evaluate", "best_fitness": 0.5, "decisions": [
            {"job_id": "foreign-decision-1", "index": 0, "fitness": 0.5, "accepted": True}]}, None),
        "learner_requests": ({"request_id": "foreign-train-1", "op": "train", "generation": 0, "frames": 0, "t_frac": 0.0,
                              "expect_rl": [], "expect_kept": []}, None),
        "learner_reports": ({"request_id": "foreign-report-1", "op": "train", "generation": 0, "updates": 0, "m": None,
                             "critic_loss": None, "rb_rl": 0, "rb_pop": 0, "total_updates": 0, "actor_version": 0}, None),
        "generation_reports": ({"generation": 0, "row": {"frames": 0}}, None),
        "control": ({"command": "pause", "generation": 0, "checkpoint_dir": "", "id": "foreign-control-1"}, None),
        "checkpoint_acks": ({"node": "evolution", "generation": 0, "path": "", "ok": False, "error": "foreign ack"}, None),
    }[topic]


def valid_message(topic: str):
    fields, segments = valid_fields(topic)
    s = SCHEMAS[topic]
    return codec.encode(s, fields, segments) if s.is_multiarray else codec.encode_json(s, fields)


def _other_schema(topic: str) -> str:
    """Another real schema of the same encoding (a message sent on the wrong topic)."""
    enc = SCHEMAS[topic].encoding
    return next(n for n, s in sorted(SCHEMAS.items()) if n != topic and s.encoding == enc)


# --------------------------------------------------------------------------------- malformed, by hand

def _multiarray(label: str, dims: list[tuple[str, int, int]], data: list[float], total: int | None = None):
    """A Float32MultiArray: dim[0] = (label, total, total), then (segment, rows, stride) per segment."""
    total = len(data) if total is None else total
    msg = Float32MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=total, stride=total)] + [
        MultiArrayDimension(label=n, size=r, stride=st) for n, r, st in dims]
    msg.layout.data_offset = 0
    msg.data = array.array("f", data)
    return msg


def _parts(topic: str) -> tuple[dict, list[tuple[str, int, int]], list[float]]:
    """The valid message's JSON header (with schema and v), segment dims and data, to break by hand."""
    msg = valid_message(topic)
    header = json.loads(msg.layout.dim[0].label)
    dims = [(d.label, d.size, d.stride) for d in msg.layout.dim[1:]]
    return header, dims, list(msg.data)


def _label(header: dict) -> str:
    return json.dumps(header, separators=(",", ":"))


def mb_short_data(topic):  # the header announces more floats than data holds
    h, dims, data = _parts(topic)
    return _multiarray(_label(h), dims, data[:-1], total=len(data))


def mb_renamed_segment(topic):
    h, dims, data = _parts(topic)
    dims[0] = (dims[0][0] + "_renamed", dims[0][1], dims[0][2])
    return _multiarray(_label(h), dims, data)


def mb_bad_strides(topic):  # the segments' strides add up to one float more than the message holds
    h, dims, data = _parts(topic)
    dims[-1] = (dims[-1][0], dims[-1][1], dims[-1][2] + 1)
    return _multiarray(_label(h), dims, data)


def mb_nan_data(topic):
    h, dims, data = _parts(topic)
    data[0] = float("nan")
    return _multiarray(_label(h), dims, data)


def mb_inf_data(topic):
    h, dims, data = _parts(topic)
    data[-1] = float("inf")
    return _multiarray(_label(h), dims, data)


def mb_nan_header(topic):  # json.dumps writes NaN for float("nan")
    h, dims, data = _parts(topic)
    h["generation"] = float("nan")
    return _multiarray(json.dumps(h), dims, data)


def mb_inf_header(topic):
    h, dims, data = _parts(topic)
    h["generation"] = float("inf")
    return _multiarray(json.dumps(h), dims, data)


def mb_not_json(topic):
    _, dims, data = _parts(topic)
    return _multiarray('{"schema": "' + topic + '", "v": 1, ', dims, data)


def mb_version_99(topic):
    h, dims, data = _parts(topic)
    h["v"] = 99
    return _multiarray(_label(h), dims, data)


def mb_wrong_schema(topic):
    h, dims, data = _parts(topic)
    h["schema"] = _other_schema(topic)
    return _multiarray(_label(h), dims, data)


def _long_field(topic: str) -> str | None:
    """The first string field with a maxLength (the one a case makes too long), if the schema has one."""
    return next((n for n, f in SCHEMAS[topic].fields.items() if f.get("type") == "string" and f.get("maxLength")), None)


def mb_oversized_field(topic):  # a string longer than its maxLength
    h, dims, data = _parts(topic)
    field = _long_field(topic)
    h[field] = "x" * (SCHEMAS[topic].fields[field]["maxLength"] + 1)
    return _multiarray(_label(h), dims, data)


def mb_other_worker(topic):  # a job on this worker's own topic, addressed to another worker
    h, dims, data = _parts(topic)
    h["worker"] = "rollout_worker_9"
    return _multiarray(_label(h), dims, data)


# case name → (builder, the reason the receiver must give)
MULTIARRAY_CASES = {
    "short_data": (mb_short_data, "wrong_length"),
    "renamed_segment": (mb_renamed_segment, "wrong_layout"),
    "bad_strides": (mb_bad_strides, "wrong_layout"),
    "nan_data": (mb_nan_data, "not_finite"),
    "inf_data": (mb_inf_data, "not_finite"),
    "nan_header": (mb_nan_header, "not_finite"),
    "inf_header": (mb_inf_header, "not_finite"),
    "not_json": (mb_not_json, "bad_header"),
    "version_99": (mb_version_99, "unknown_version"),
    "wrong_schema": (mb_wrong_schema, "unknown_schema"),
}


def _obj(topic: str) -> dict:
    return json.loads(valid_message(topic).data)


def js_truncated(topic):  # the JSON text cut short (after its version, at a token boundary: signed, still broken)
    text = valid_message(topic).data
    end = text.index(", ", text.index('"v": ')) + 2
    return String(data=text[:end])


def js_nan(topic):
    o = _obj(topic)
    o["generation"] = float("nan")
    return String(data=json.dumps(o))


def js_inf(topic):
    o = _obj(topic)
    o["generation"] = float("-inf")
    return String(data=json.dumps(o))


def js_version_99(topic):
    o = _obj(topic)
    o["v"] = 99
    return String(data=json.dumps(o))


def js_wrong_schema(topic):
    o = _obj(topic)
    o["schema"] = _other_schema(topic)
    return String(data=json.dumps(o))


def js_missing_field(topic):
    o = _obj(topic)
    del o["generation"]
    return String(data=json.dumps(o))


def js_unknown_field(topic):
    o = _obj(topic)
    o["surprise"] = 1
    return String(data=json.dumps(o))


def js_unknown_command(topic):
    o = _obj(topic)
    o["command"] = "self_destruct"
    return String(data=json.dumps(o))


def js_oversized_field(topic):
    o = _obj(topic)
    field = _long_field(topic)
    o[field] = "x" * (SCHEMAS[topic].fields[field]["maxLength"] + 1)
    return String(data=json.dumps(o))


def js_oversized(topic):  # more bytes than the schema's max_bytes: dropped before it is parsed
    o = _obj(topic)
    return String(data=json.dumps(o)[:-1] + ', "pad": "' + "x" * SCHEMAS[topic].max_bytes + '"}')


JSON_CASES = {
    "oversized": (js_oversized, "oversized"),
    "truncated": (js_truncated, "bad_header"),
    "nan": (js_nan, "not_finite"),
    "inf": (js_inf, "not_finite"),
    "version_99": (js_version_99, "unknown_version"),
    "wrong_schema": (js_wrong_schema, "unknown_schema"),
    "missing_field": (js_missing_field, "missing_field"),
    "unknown_field": (js_unknown_field, "bad_field"),
}
CONTROL_CASES = {"unknown_command": (js_unknown_command, "bad_field")}


JOBS_CASES = {"other_worker": (mb_other_worker, "bad_field")}


def mb_go_position_past_group(topic):  # a GO request of a future generation whose place is outside its group
    h, dims, data = _parts(topic)
    h.update(generation=10**6, group=2, position=2)  # past every training: only the group check drops it
    return _multiarray(_label(h), dims, data)


GO_CASES = {"position_past_group": (mb_go_position_past_group, "stale")}

# Every message the injector sends is signed with the run's key (a buggy peer of this run: the codec must catch
# it), but these: a valid message unsigned (a process of no run), signed with another key (another run's node,
# or a hostile one that made up a key), and signed then altered (forged).
RUN_KEY = RunKey.from_hex(new_key())
OTHER_KEY = RunKey.from_hex(new_key())
UNSIGNED = ("unsigned", "foreign_run", "bad_mac")  # cases the injector does not sign itself


def au_unsigned(topic):
    return valid_message(topic)


def au_foreign_run(topic):
    msg = valid_message(topic)
    OTHER_KEY.sign_msg(msg)
    return msg


def au_bad_mac(topic):
    msg = valid_message(topic)
    RUN_KEY.sign_msg(msg)
    if SCHEMAS[topic].is_multiarray:
        msg.data[0] = msg.data[0] + 1.0  # the data changed after signing
    else:
        assert re.search(r'"generation": ?0', msg.data)
        msg.data = re.sub(r'"generation": ?0', '"generation": 7', msg.data, count=1)  # the fields changed
    return msg


AUTH_CASES = {"unsigned": (au_unsigned, "unsigned"), "foreign_run": (au_foreign_run, "foreign_run"),
              "bad_mac": (au_bad_mac, "bad_mac")}


def cases(topic: str) -> dict:
    long = {}
    if _long_field(topic):
        long = {"oversized_field": (mb_oversized_field if SCHEMAS[topic].is_multiarray else js_oversized_field, "oversized")}
    if SCHEMAS[topic].is_multiarray:
        extra = JOBS_CASES if topic == "jobs" else GO_CASES if topic == "go_requests" else {}
        return {**MULTIARRAY_CASES, **extra, **AUTH_CASES, **long}
    extra = CONTROL_CASES if topic == "control" else {}
    return {**JSON_CASES, **extra, **AUTH_CASES, **long}


# topic → the nodes that must drop its stale message (the stale rules of the nodes)
STALE = {
    "jobs": [WORKER],  # older than the newest generation the worker has seen
    "rollouts": ["evolution", "experience_filter"],  # a job never issued; an evaluation of a decided generation
    "kept": ["learner"],  # older than the learner's last train request
    "learner_requests": ["learner"],
    "go_requests": ["learner"],
    "distil_requests": ["learner"],
    "filter_decisions": ["evolution"],  # ids evolution did not ask for
    "go_results": ["evolution"],
    "learner_reports": ["evolution"],
    "rl_actor": ["evolution"],  # an actor version older than the one it has
    "generation_reports": ["coordinator"],  # a generation it did not ask for
}

# What the nodes do not do (found when this test was written; reported to the lead). Keys: (node, topic)
# for every case on that topic, (node, topic, reason) for one reason. Strict: remove once fixed.
KNOWN_GAPS: dict[tuple, str] = {}


def expected_drops() -> dict[tuple[str, str, str], int]:
    """(node, topic, reason) → how many drops the injection must cause."""
    out: Counter = Counter()
    for topic in MALFORMED_TOPICS:
        for node in subscribers(topic):
            for _, reason in cases(topic).values():
                out[(node, topic, reason)] += 1
    for topic, nodes in STALE.items():
        for node in nodes:
            out[(node, topic, "stale")] += 1
    return dict(out)


EXPECTED = expected_drops()


# ------------------------------------------------------------------------------------------ the run

def _drop_key_topic(key: str, ns: str) -> tuple[str, str] | None:
    """`drops <topic> <reason>` → (schema name, reason); the topic may be full (<ns>/rollouts,
    <ns>/rollout_worker_1/jobs) or relative."""
    m = re.fullmatch(r"drops (\S+) (\w+)", key)
    if not m:
        return None
    return _log_topic(m.group(1), ns), m.group(2)


class Injector:
    """A foreign node (own context, own namespace) that publishes on the run's topics and listens to
    /diagnostics and the run's status."""

    def __init__(self, ns: str):
        self.ns = ns
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("injector", namespace=f"/serl_injector_{os.getpid()}", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.pubs = {t: self.node.create_publisher(SCHEMAS[t].ros_type(), topic_name(t, ns), SCHEMAS[t].qos_profile())
                     for t in MALFORMED_TOPICS}  # fmt: skip
        self.status: dict = {}
        self.done_at: float | None = None
        self.heartbeats: dict[str, dict] = {}  # node → last values
        self.last_seen: dict[str, float] = {}
        self.pids: dict[str, set] = {}
        self.warnings: dict[str, list[str]] = {}  # node → the messages of its WARN heartbeats
        st = SCHEMAS["status"]
        self.node.create_subscription(String, st.full_name(ns), self.on_status, st.qos_profile())
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.on_diag, SCHEMAS["diagnostics"].qos_profile())
        self.clients = trigger_clients(self.node, ns, SCHEMAS)

    def call(self, service: str) -> None:
        """Call the coordinator's `srv_pause` or `srv_resume` and wait for the answer."""
        call_trigger(self.executor, self.clients[service])

    def on_status(self, msg: String) -> None:
        self.status = codec.decode_json(SCHEMAS["status"], msg)
        if self.status["state"] == "done" and self.done_at is None:
            self.done_at = time.monotonic()

    def on_diag(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for st in msg.status:
            name = codec.status_node(st.name, self.ns)
            if name in NODES:  # a node's own heartbeat (not the coordinator's supervision entries)
                values = {kv.key: kv.value for kv in st.values}
                self.heartbeats[name] = values
                self.last_seen[name] = now
                self.pids.setdefault(name, set()).add(values.get("pid"))
                if st.level == DiagnosticStatus.WARN:
                    self.warnings.setdefault(name, []).append(st.message)

    def drops(self, node: str) -> Counter:
        """(topic, reason) → count, from the node's last heartbeat."""
        out: Counter = Counter()
        for k, v in self.heartbeats.get(node, {}).items():
            tr = _drop_key_topic(k, self.ns)
            if tr:
                out[tr] = int(v)
        return out

    def spin_until(self, predicate, timeout: float, poll: float = 0.05) -> bool:
        return spin_until(self.executor, predicate, timeout, poll)

    def matched(self) -> list[str]:
        """Topics whose publisher is not yet matched with the subscription of every node that should listen
        (by the schema, known gaps aside) and every other subscription of the run this node has discovered.
        (A message published before the match is lost: the topics are volatile.)"""
        missing = []
        for t, pub in self.pubs.items():
            theirs = [i for i in self.node.get_subscriptions_info_by_topic(topic_name(t, self.ns))
                      if i.node_namespace == self.ns]  # fmt: skip
            listening = {i.node_name for i in theirs}
            want = {n for n in subscribers(t) if not KNOWN_GAPS.get((n, t))}
            if not want <= listening or pub.get_subscription_count() < len(theirs):
                missing.append(t)
        return missing

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


LOG_LINE = re.compile(r"dropped a message on (\S+): .*\(drop \d+ for (\w+) there, \d+ in all\)")


def _log_topic(topic: str, ns: str) -> str:
    """A full topic name of the run → its schema's name (<ns>/rollout_worker_1/jobs → jobs)."""
    for name in MALFORMED_TOPICS:
        if topic == topic_name(name, ns):
            return name
    return topic[len(ns) + 1:] if topic.startswith(ns + "/") else topic


def logged_drops(run_dir: Path, node: str, topic: str, ns: str) -> int:
    """Drop lines on `topic` in the node's log so far (the nodes' logs are written as they go)."""
    try:
        text = (Path(f"{run_dir}.logs") / f"{node}.log").read_text(errors="replace")
    except OSError:
        return 0
    return sum(1 for m in LOG_LINE.finditer(text) if _log_topic(m.group(1), ns) == topic)


@pytest.fixture(scope="module")
def bad_run(tmp_path_factory):
    """The injected run and its reference: a dict with rc, output, injector (its records), logs (node →
    text), rows / ref_rows (metrics.csv without timing columns), sent (what was injected), timeline."""
    tmp = tmp_path_factory.mktemp("bad_messages")
    params = tmp / "params.yaml"
    params.write_text(PARAMS)
    run_dir = tmp / "run"
    ns = f"/serl_bad_{os.getpid()}_{int(time.time() * 1000) % 100000}"
    out_path = tmp / "run_system.out"
    out = open(out_path, "wb")
    proc = subprocess.Popen(["bash", str(RUN_SYSTEM), str(params), str(run_dir), "1", "strict"],
                            env={**os.environ, "SERL_NS": ns, KEY_ENV: RUN_KEY.secret.hex()}, stdout=out, stderr=subprocess.STDOUT,
                            start_new_session=True)  # fmt: skip
    inj = Injector(ns)
    tail = lambda: run_report(out_path, run_dir)  # noqa: E731
    res: dict = {"ns": ns, "injector": inj, "sent": Counter(), "timeline": {}}
    try:
        inj.spin_until(lambda: inj.status.get("state") == "running" or proc.poll() is not None, 90.0)
        if inj.status.get("state") != "running":
            pytest.fail(f"no 'running' status (status {inj.status}, exit {proc.poll()}):\n{tail()}")

        def pause() -> None:  # the run stops between generations
            inj.call("srv_pause")
            if not inj.spin_until(lambda: inj.status.get("state") == "paused", 30.0):
                pytest.fail(f"the run did not pause (status {inj.status}):\n{tail()}")

        # held at once: on a fast machine the whole run (9 generations) took about 3 s, less than matching this
        # node's publishers can take, and was over before the pause came (seen on an AMD EPYC of family 26)
        pause()
        # (if a node never subscribes, go on after 15 s: the cases of that node fail, not the whole test)
        res["timeline"]["unmatched"] = [] if inj.spin_until(lambda: not inj.matched(), 15.0, 0.2) else inj.matched()
        inj.spin_until(lambda: False, 0.5)  # let the other side match our publishers too
        while inj.status.get("generation", 0) < STALE_AFTER:  # then on to STALE_AFTER, a generation or two at a time
            g = inj.status.get("generation", 0)
            inj.call("srv_resume")
            inj.spin_until(lambda: inj.status.get("generation", 0) > g or proc.poll() is not None, 30.0)
            if inj.status.get("generation", 0) <= g:
                pytest.fail(f"the run did not go on past generation {g} (status {inj.status}):\n{tail()}")
            pause()
        res["timeline"]["malformed_at_generation"] = inj.status.get("generation")
        res["timeline"]["warned_before"] = sorted(inj.warnings)
        sent_on: Counter = Counter()

        def send(topic: str, msg, sign: bool = True) -> None:
            if sign:
                RUN_KEY.sign_msg(msg)
            inj.pubs[topic].publish(msg)
            sent_on[topic] += 1
            if SCHEMAS[topic].qos.history == "keep_last":
                # rl_actor keeps only the newest message (depth 1, writer and reader): a burst would lose all
                # but the last before the node takes them. Send the next once the receivers logged the drop
                # (a generous deadline: the full suite on 2 cores once took longer than 3 s for one, and the
                # next message then replaced the unread one; every expected drop comes, so it costs nothing).
                n = sent_on[topic]
                inj.spin_until(lambda: all(logged_drops(run_dir, node, topic, ns) >= n for node in subscribers(topic)),
                               30.0, 0.005)  # fmt: skip

        for topic in MALFORMED_TOPICS:
            for case, (build, _) in cases(topic).items():
                send(topic, build(topic), sign=case not in UNSIGNED)
                res["sent"][(topic, case)] += 1
        res["timeline"]["stale_at_generation"] = inj.status.get("generation")
        for topic in STALE:
            send(topic, valid_message(topic))
            res["sent"][(topic, "stale")] += 1

        def all_counted() -> bool:  # (the known gaps never will be)
            return all(inj.drops(n)[(t, r)] >= k for (n, t, r), k in EXPECTED.items() if not _gap_reason(n, t, r))

        res["timeline"]["counted"] = inj.spin_until(lambda: all_counted() or proc.poll() is not None, 10.0)
        res["timeline"]["counted_at_generation"] = inj.status.get("generation")
        inj.call("srv_resume")
        inj.spin_until(lambda: proc.poll() is not None, 120.0)
        inj.spin_until(lambda: inj.done_at is not None, 1.0)
        if proc.poll() is None:
            pytest.fail(f"the run did not finish within 120 s of the injection (status {inj.status}):\n{tail()}")
        res["rc"] = proc.returncode
        res["output"] = tail()
        res["logs"] = {n: (Path(f"{run_dir}.logs") / f"{n}.log").read_text(errors="replace") for n in NODES}
        res["rows"] = _rows(run_dir / "metrics.csv") if (run_dir / "metrics.csv").is_file() else []
    finally:
        inj.close()
        stop_process_group(proc)
        out.close()

    from serl_ros.train import main

    ref = tmp / "reference"
    assert main(["--config", str(params), "--run-dir", str(ref), "--quiet"]) == 0
    res["ref_rows"] = _rows(ref / "metrics.csv")
    return res


# ------------------------------------------------------------------------------------------ the checks

def test_run_completes_and_matches_serl_train(bad_run):
    assert bad_run["rc"] == 0, f"run_system.sh exited {bad_run['rc']}:\n{bad_run['output']}"
    assert bad_run["rows"], "no metrics.csv rows"
    last = int(bad_run["rows"][-1]["generation"])
    tl = bad_run["timeline"]
    assert tl["stale_at_generation"] < last, f"the stale messages went out after the run's end: {tl}, {last} generations"
    assert bad_run["rows"] == bad_run["ref_rows"], "the injected run's metrics differ from serl-train's"


def test_every_node_alive_until_the_end(bad_run):
    inj = bad_run["injector"]
    assert inj.done_at is not None, f"no 'done' status from the coordinator (last: {inj.status})"
    assert all(v == "ok" for v in inj.status["nodes"].values()), inj.status["nodes"]
    assert set(inj.status["nodes"]) >= set(NODES) - {"coordinator"}, inj.status["nodes"]
    for n in NODES:
        assert n in inj.last_seen, f"no heartbeat from {n}"
        # alive at the end: the coordinator's 'done' status above says every node ok (a heartbeat within its
        # heartbeat_timeout), a judgement of the system's own clock, not a wall-clock bound of the test's
        assert len(inj.pids[n]) == 1, f"{n} ran as several processes: {inj.pids[n]}"
        assert "Traceback" not in bad_run["logs"][n], f"{n}.log has a traceback:\n{bad_run['logs'][n][-3000:]}"


def _gap_reason(node: str, topic: str, reason: str) -> str | None:
    return KNOWN_GAPS.get((node, topic, reason)) or KNOWN_GAPS.get((node, topic))


def _mark(node: str, topic: str, reason: str):
    why = _gap_reason(node, topic, reason)
    return [pytest.mark.xfail(strict=True, reason=why)] if why else []


@pytest.mark.parametrize("node,topic,reason", [
    pytest.param(n, t, r, marks=_mark(n, t, r), id=f"{n}-{t}-{r}") for (n, t, r) in sorted(EXPECTED)])  # fmt: skip
def test_drop_counted(bad_run, node, topic, reason):
    got = bad_run["injector"].drops(node)
    assert got[(topic, reason)] == EXPECTED[(node, topic, reason)], (
        f"{node}: drops on {topic} for {reason}: {got[(topic, reason)]}, expected {EXPECTED[(node, topic, reason)]} "
        f"(all its drops: {dict(got)}; timeline {bad_run['timeline']})")


@pytest.mark.parametrize("node", NODES)
def test_no_other_drops(bad_run, node):
    """Nothing the test did not inject was dropped (a lost legitimate message would be a bug too)."""
    got = bad_run["injector"].drops(node)
    want = {(t, r) for (n, t, r) in EXPECTED if n == node}
    extra = {k: v for k, v in got.items() if k not in want}
    assert not extra, f"{node} dropped messages the test did not inject: {extra}"
    total = bad_run["injector"].heartbeats[node].get("drops")
    assert total is not None and int(total) == sum(got.values()), f"{node}: 'drops' = {total}, per topic {dict(got)}"


def test_a_dropping_node_is_warn_on_diagnostics(bad_run):
    """A node that drops messages says so at the level ROS tools read: its heartbeat turns WARN, with a
    message naming the latest topic and reason; no node was WARN before the injection."""
    inj = bad_run["injector"]
    assert bad_run["timeline"]["warned_before"] == []
    for node in NODES:
        if sum(inj.drops(node).values()) == 0:
            continue
        assert inj.warnings.get(node), f"{node} dropped messages but its heartbeat never turned WARN"
        assert any("dropping messages" in m and f"{bad_run['ns']}/" in m for m in inj.warnings[node]), inj.warnings[node][:3]


def test_drop_keys_name_the_full_topic(bad_run):
    """The diagnostics key is `drops <full topic name> <reason>` (e.g. `drops /serl/rollouts wrong_length`)."""
    ns = bad_run["ns"]
    keys = sorted(k for n in NODES for k in bad_run["injector"].heartbeats.get(n, {}) if k.startswith("drops "))
    assert keys
    bad = [k for k in keys if k != "drops" and not k.split(" ")[1].startswith(ns + "/")]
    assert not bad, f"drop keys without the full topic name (under {ns}): {bad}"


@pytest.mark.parametrize("node", NODES)
def test_each_drop_logged_once(bad_run, node):
    ns = bad_run["ns"]
    lines = [ln for ln in bad_run["logs"][node].splitlines() if "dropped a message on" in ln]
    logged: Counter = Counter()
    for ln in lines:
        m = LOG_LINE.search(ln)
        assert m, f"{node}: unexpected drop line: {ln}"
        logged[(_log_topic(m.group(1), ns), m.group(2))] += 1
        assert ln.count("dropped a message on") == 1, ln
        assert "WARN" in ln, f"{node}: a drop line not at warning level: {ln}"
    assert logged == bad_run["injector"].drops(node), (
        f"{node}: log lines {dict(logged)} differ from its diagnostics {dict(bad_run['injector'].drops(node))}")
