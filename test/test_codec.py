"""serl_ros.codec against msg_schemas/: every schema loads, round trips, and every rejection reason."""

from __future__ import annotations

import array
import dataclasses
import json
import math
import shutil
from pathlib import Path
from typing import Mapping

import numpy as np
import pytest
import yaml
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float32MultiArray, String

from serl_ros import codec
from serl_ros.codec import CodecError, Schema

# rosidl's type support imports lark, which imports the deprecated sre_parse (third-party, harmless)
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")

REPO_ROOT = Path(__file__).resolve().parent.parent
SCHEMA_DIR = REPO_ROOT / "msg_schemas"
SCHEMAS = codec.load_schemas(SCHEMA_DIR)
MULTIARRAY = sorted(n for n, s in SCHEMAS.items() if s.is_multiarray)
JSON = sorted(n for n, s in SCHEMAS.items() if s.is_json)
DIMS = {"obs_dim": 3, "act_dim": 2, "n_params": 11}

EXPECTED_TOPICS = {
    "jobs", "rollouts", "kept", "filter_decisions", "learner_requests", "learner_reports", "go_requests", "distil_requests",
    "go_results", "rl_actor", "generation_reports", "control", "checkpoint_acks", "status", "metrics",
    "diagnostics",
}  # fmt: skip
EXPECTED_SERVICES = {"srv_pause", "srv_resume", "srv_checkpoint", "srv_stop"}


# ------------------------------------------------------------------------------------- example messages


def _types(spec) -> set:
    return set(codec.json_types(spec))


def example_value(spec):
    """A valid value for the JSON Schema ``spec``, built from its type and constraints."""
    types = _types(spec) - {"null"}
    if "array" in types:
        item = spec["items"]
        if "object" in _types(item):
            value = example_record(item["properties"]) if "properties" in item else {"key": 1, "nested": [1.5, "x", None]}
            return [value, value]
        n = min(max(spec.get("minItems", 0), 2), spec.get("maxItems", 2))
        return [_scalar(item, i) for i in range(n)]
    if "object" in types:
        if isinstance(spec.get("additionalProperties"), Mapping):
            return {"node_a": example_value(spec["additionalProperties"]),
                    "node_b": example_value(spec["additionalProperties"])}  # fmt: skip
        if "properties" in spec:
            return example_record(spec["properties"])
        return {"fitness_best": 1.5, "operator_sub1": "opm", "synced": True, "test_score": None, "n": 3}
    return _scalar(spec, 0)


def _scalar(spec, i: int):
    if "enum" in spec:
        values = [v for v in spec["enum"] if v is not None]
        return values[(len(values) - 1 + i) % len(values)]
    elem = (_types(spec) - {"null"}).pop()
    if elem == "string":
        return f"value_{i}"
    if elem == "boolean":
        return i % 2 == 0
    lo = spec.get("minimum", -2)
    hi = spec.get("maximum", lo + 10)
    if elem == "integer":
        return int(min(hi, lo + 3 + i))
    return float(lo + (hi - lo) * 0.25 + 0.125 * i) if "maximum" in spec else float(lo) + 1.625 + i


def example_record(fields) -> dict:
    return {name: example_value(spec) for name, spec in fields.items() if name not in codec.RESERVED_KEYS}


def example_segments(schema: Schema, header: dict, rng=None) -> dict[str, np.ndarray]:
    rng = rng or np.random.default_rng(0)
    rows_of = {symbol: sum(header[field]) for symbol, field in schema.rows_sum.items()}
    out = {}
    for name, seg in schema.segments.items():
        rows = seg.rows if isinstance(seg.rows, int) else rows_of.setdefault(seg.rows, 7)
        cols = seg.columns if isinstance(seg.columns, int) else DIMS[seg.columns]
        out[name] = rng.standard_normal((rows, cols)).astype(np.float32)
    return out


def example(name: str):
    schema = SCHEMAS[name]
    header = example_record(schema.fields)
    return schema, header, example_segments(schema, header) if schema.is_multiarray else None


def jobs_msg(**overrides) -> tuple[Schema, Float32MultiArray]:
    schema, header, segments = example("jobs")
    header.update(overrides)
    return schema, codec.encode(schema, header, segments)


def rollouts_example(lengths=(3, 4)):
    schema = SCHEMAS["rollouts"]
    n = len(lengths)
    header = dict(job_id="g1-e0", generation=1, kind="evaluate", index=0, worker="rollout_worker_0",
                  returns=[1.5] * n, lengths=list(lengths), truncated=[False] * n)  # fmt: skip
    return schema, header, example_segments(schema, header)


def reason_of(fn, *args, **kwargs) -> str:
    with pytest.raises(CodecError) as info:
        fn(*args, **kwargs)
    return info.value.reason


# ----------------------------------------------------------------------------------------- schema files


def test_every_schema_file_loads():
    stems = {p.stem for p in SCHEMA_DIR.glob("*.yaml")}
    assert set(SCHEMAS) == stems == EXPECTED_TOPICS | EXPECTED_SERVICES
    for name, schema in SCHEMAS.items():
        # jobs v2: per-worker topics; control v2: expect_rl and ids; rl_actor v2: the attempt; go_requests v2: groups
        assert schema.name == name and schema.version == (2 if name in ("jobs", "control", "rl_actor", "go_requests") else 1)
        assert schema.kind == ("service" if name.startswith("srv_") else "topic")
        assert schema.description and all(f.get("description") for f in schema.fields.values())


def test_default_directory_is_this_tree():
    assert codec.default_schema_dir() == SCHEMA_DIR
    assert set(codec.load_schemas()) == set(SCHEMAS)


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_type_strings_import(name: str):
    schema = SCHEMAS[name]
    cls = schema.ros_type()
    assert isinstance(cls, type) and cls.__name__ == schema.type.rsplit("/", 1)[1]
    if schema.kind == "service":
        assert hasattr(cls, "Request") and hasattr(cls, "Response")
    else:
        cls()  # a message class


def test_names_and_types_match_the_contract():
    assert SCHEMAS["rollouts"].full_name() == "/serl/rollouts"
    assert SCHEMAS["rollouts"].full_name("/run2") == "/run2/rollouts" == SCHEMAS["rollouts"].full_name("run2/")
    assert SCHEMAS["rollouts"].full_name("/a/b") == "/a/b/rollouts"
    # jobs is private to each rollout worker (~/jobs): its name needs the worker's
    assert SCHEMAS["jobs"].private and not SCHEMAS["rollouts"].private
    assert SCHEMAS["jobs"].full_name("/serl", "rollout_worker_1") == "/serl/rollout_worker_1/jobs"
    assert SCHEMAS["jobs"].full_name("run2/", "rollout_worker_12") == "/run2/rollout_worker_12/jobs"
    for node in (None, "", "a/b", "1worker", "worker 2"):
        with pytest.raises(ValueError, match="private to each rollout_worker"):
            SCHEMAS["jobs"].full_name("/serl", node)
    assert SCHEMAS["diagnostics"].full_name("/run2") == "/diagnostics"
    assert SCHEMAS["diagnostics"].type == "diagnostic_msgs/msg/DiagnosticArray"
    assert {s.full_name() for n, s in SCHEMAS.items() if n.startswith("srv_")} == {
        "/serl/pause", "/serl/resume", "/serl/checkpoint", "/serl/stop"}  # fmt: skip
    assert all(SCHEMAS[n].type == "std_srvs/srv/Trigger" and SCHEMAS[n].server == "coordinator"
               for n in EXPECTED_SERVICES)  # fmt: skip
    for n in MULTIARRAY:
        assert SCHEMAS[n].type == "std_msgs/msg/Float32MultiArray"
    for n in JSON:
        assert SCHEMAS[n].type == "std_msgs/msg/String"
    assert set(MULTIARRAY) == {"jobs", "rollouts", "kept", "go_requests", "distil_requests", "go_results", "rl_actor"}
    assert list(SCHEMAS["rollouts"].segments) == ["obs", "act", "rew", "next_obs", "done"]
    assert list(SCHEMAS["kept"].segments) == ["obs", "act", "rew", "next_obs", "done"]
    with pytest.raises(ValueError):
        SCHEMAS["rollouts"].full_name("/bad name")
    with pytest.raises(ValueError):
        SCHEMAS["jobs"].full_name("/bad name", "rollout_worker_1")


def test_qos_profiles():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

    for name, schema in SCHEMAS.items():
        q = schema.qos_profile()
        assert q.reliability == ReliabilityPolicy.RELIABLE
        if name in ("status", "metrics", "diagnostics", "rl_actor") or schema.kind == "service":
            continue
        assert q.history == HistoryPolicy.KEEP_ALL and q.durability == DurabilityPolicy.VOLATILE, name
    status = SCHEMAS["status"].qos_profile()
    assert (status.history, status.depth, status.durability) == (
        HistoryPolicy.KEEP_LAST, 1, DurabilityPolicy.TRANSIENT_LOCAL)  # fmt: skip
    assert (SCHEMAS["metrics"].qos_profile().history, SCHEMAS["metrics"].qos_profile().depth) == (
        HistoryPolicy.KEEP_LAST, 100)  # fmt: skip
    rl = SCHEMAS["rl_actor"].qos_profile()  # a late subscriber gets the latest actor
    assert (rl.history, rl.depth, rl.durability) == (HistoryPolicy.KEEP_LAST, 1, DurabilityPolicy.TRANSIENT_LOCAL)
    diag = SCHEMAS["diagnostics"].qos_profile()
    assert (diag.history, diag.depth, diag.durability) == (HistoryPolicy.KEEP_LAST, 10, DurabilityPolicy.VOLATILE)


def test_schemas_are_immutable():
    schema = SCHEMAS["jobs"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        schema.version = 2  # type: ignore[misc]
    with pytest.raises(TypeError):
        schema.fields["x"] = schema.fields["job_id"]  # type: ignore[index]


def _mutated(tmp_path: Path, mutate, name: str = "jobs") -> Path:
    folder = tmp_path / "schemas"
    folder.mkdir(parents=True)
    data = yaml.safe_load((SCHEMA_DIR / f"{name}.yaml").read_text())
    mutate(data)
    (folder / f"{name}.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    return folder


def _props(d):
    return d["message"]["properties"]


@pytest.mark.parametrize(
    "mutate,key",
    [
        (lambda d: d.update(colour="red"), "colour"),
        (lambda d: d.pop("qos"), "qos"),
        (lambda d: d.pop("message"), "message"),
        (lambda d: d.update(name="job"), "name"),
        (lambda d: d.update(kind="stream"), "kind"),
        (lambda d: d.update(version=0), "version"),
        (lambda d: d.update(encoding="pickle"), "encoding"),
        (lambda d: d.update(type="std_msgs/msg/String"), "type"),
        (lambda d: d.update(server="coordinator"), "server"),  # a topic has no server
        (lambda d: d["qos"].update(depth=5), "qos.depth"),
        (lambda d: d["qos"].update(reliability="sometimes"), "qos.reliability"),
        (lambda d: _props(d)["generation"].update(type="integr"), "message.properties.generation.type"),
        (lambda d: _props(d)["generation"].update(minimum="0"), "message.properties.generation.minimum"),
        (lambda d: _props(d)["generation"].pop("description"), "message.properties.generation.description"),
        (lambda d: _props(d)["job_id"].pop("maxLength"), "message.properties.job_id.maxLength"),
        (lambda d: _props(d)["v"].update(enum=[1]), "message.properties.v"),  # the envelope is the contract's version
        (lambda d: _props(d)["schema"].update(enum=["job"]), "message.properties.schema"),
        (lambda d: _props(d).pop("mac"), "message.properties.mac"),
        (lambda d: d["message"].update(additionalProperties=True), "message.additionalProperties"),
        (lambda d: d["message"].update({"$schema": "http://json-schema.org/draft-07/schema#"}), "message.$schema"),
        (lambda d: d["segments"]["params"].update(columns="n_weights"), "segments.params.columns"),
        (lambda d: d["segments"]["params"].update(max_rows=5), "segments.params.max_rows"),  # fixed rows: no max
        (lambda d: d.update(segments={}), "segments"),
        (lambda d: d.update(constraints={"rows_sum": {"T": "episodes"}}), "constraints.rows_sum.T"),
        (lambda d: d.update(constraints={"same_length": [["job_id", "worker"]]}), "constraints.same_length.0"),
        (lambda d: d.update(topic="~/Jobs"), "topic"),
        (lambda d: d.update(topic="~jobs"), "topic"),
        (lambda d: d.update(subscribers=["rollout_worker", "learner"]), "subscribers"),  # private to one role
        (lambda d: d.update(subscribers=["any"]), "subscribers"),
    ],
)
def test_invalid_schema_files_name_file_and_key(tmp_path: Path, mutate, key: str):
    folder = _mutated(tmp_path, mutate)
    with pytest.raises(codec.SchemaError) as info:
        codec.load_schemas(folder)
    assert "jobs.yaml" in str(info.value) and info.value.key == key, str(info.value)


def test_a_service_contract_is_native_and_has_no_topic(tmp_path: Path):
    for mutate, key in ((lambda d: d.update(encoding="json_string", type="std_msgs/msg/String", max_bytes=10), "encoding"),
                        (lambda d: d.update(topic="pause"), "topic")):  # fmt: skip
        folder = _mutated(tmp_path / key, mutate, "srv_pause")
        with pytest.raises(codec.SchemaError) as info:
            codec.load_schemas(folder)
        assert "srv_pause.yaml" in str(info.value) and info.value.key == key, str(info.value)


@pytest.mark.parametrize(
    "mutate,key",
    [
        (lambda d: d["heartbeat"]["properties"]["pid"].pop("from"), "heartbeat.properties.pid.from"),
        (lambda d: d["heartbeat"]["properties"]["pid"].update(read_by="coordinator"), "heartbeat.properties.pid.read_by"),
        (lambda d: d["heartbeat"]["properties"]["pid"].update(type="array"), "heartbeat.properties.pid.type"),
        (lambda d: d["heartbeat"]["properties"].update({"Bad Key": d["heartbeat"]["properties"]["pid"]}),
         "heartbeat.properties.Bad Key"),
        (lambda d: d["heartbeat"].update(additionalProperties=True), "heartbeat.additionalProperties"),
    ],
)
def test_invalid_heartbeat_keys_name_file_and_key(tmp_path: Path, mutate, key: str):
    folder = _mutated(tmp_path, mutate, "diagnostics")
    with pytest.raises(codec.SchemaError) as info:
        codec.load_schemas(folder)
    assert "diagnostics.yaml" in str(info.value) and info.value.key == key, str(info.value)


def test_heartbeat_values_are_read_as_declared():
    """codec.read_heartbeat: each key/value of a heartbeat parsed to its declared type (`<word>` keys match any
    one word); an undeclared key, a value that does not parse or one out of range is a CodecError naming the key."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    s = SCHEMAS["diagnostics"]

    def status(**kv):
        return DiagnosticStatus(values=[KeyValue(key=k.replace("__", " "), value=v) for k, v in kv.items()])

    got = codec.read_heartbeat(s, status(pid="4242", matched="1", waiting="", waiting_s="61.5", role="learner",
                                         **{"drops /serl/rollouts wrong_length": "3", "node rollout_worker_2": "stale"}))
    assert got == {"pid": 4242, "matched": 1, "waiting": "", "waiting_s": 61.5, "role": "learner",
                   "drops /serl/rollouts wrong_length": 3, "node rollout_worker_2": "stale"}
    for kv, reason, key in [({"pid": "12x"}, "bad_field", "pid"), ({"pid": "0"}, "bad_field", "pid"),
                            ({"matched": "yes"}, "bad_field", "matched"), ({"matched": "2"}, "bad_field", "matched"),
                            ({"waiting_s": "nan"}, "not_finite", "waiting_s"), ({"waiting": "evolution"}, "bad_field", "waiting"),
                            ({"role": "spy"}, "bad_field", "role"), ({"resumed_generation": "-1"}, "bad_field", "resumed_generation"),
                            ({"colour": "red"}, "bad_field", "colour"), ({"drops /serl/x": "1"}, "bad_field", "drops /serl/x"),
                            ({"node a b": "ok"}, "bad_field", "node a b")]:
        with pytest.raises(CodecError) as info:
            codec.read_heartbeat(s, status(**kv))
        assert (info.value.reason, info.value.field) == (reason, key), str(info.value)
    assert codec.heartbeat_key(s, "drops /serl/rollouts stale").name == "drops <topic> <reason>"


def test_schema_file_errors(tmp_path: Path):
    (tmp_path / "broken.yaml").write_text("name: [unclosed\n")
    with pytest.raises(codec.SchemaError, match="broken.yaml: is not valid YAML"):
        codec.load_schemas(tmp_path)
    with pytest.raises(codec.SchemaError, match="no \\*.yaml"):
        codec.load_schemas(tmp_path / "empty_missing")
    dup = tmp_path / "dup"
    dup.mkdir()
    shutil.copy(SCHEMA_DIR / "jobs.yaml", dup / "jobs.yaml")
    data = yaml.safe_load((SCHEMA_DIR / "jobs.yaml").read_text())
    data["name"] = "jobs2"
    data["message"]["properties"]["schema"]["enum"] = ["jobs2"]
    (dup / "jobs2.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(codec.SchemaError, match="also the topic of jobs.yaml"):
        codec.load_schemas(dup)


# ----------------------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("name", MULTIARRAY)
def test_multiarray_round_trip(name: str):
    schema, header, segments = example(name)
    msg = codec.encode(schema, header, segments, dims=DIMS)
    assert isinstance(msg, Float32MultiArray) and isinstance(msg.data, array.array)
    # the layout a person sees with `ros2 topic echo`
    dims = msg.layout.dim
    label = json.loads(dims[0].label)
    assert label["schema"] == name and label["v"] == schema.version and ": " not in dims[0].label  # compact
    total = sum(a.size for a in segments.values())
    assert dims[0].size == dims[0].stride == total == len(msg.data)
    assert [d.label for d in dims[1:]] == list(schema.segments)
    assert [(d.size, d.stride) for d in dims[1:]] == [(a.shape[0], a.size) for a in segments.values()]
    assert msg.layout.data_offset == 0
    # through the wire format (serialize/deserialize as rclpy does) and back
    wire = deserialize_message(serialize_message(msg), Float32MultiArray)
    for received in (msg, wire):
        got_header, got = codec.decode(schema, received, DIMS)
        assert got_header == header
        assert list(got) == list(segments)
        for seg, arr in segments.items():
            assert got[seg].dtype == np.float32 and got[seg].shape == arr.shape
            np.testing.assert_array_equal(got[seg], arr)
        assert codec.decode(schema, received)[0] == header  # without dims: consistency only


@pytest.mark.parametrize("name", JSON)
def test_json_round_trip(name: str):
    schema, fields, _ = example(name)
    msg = codec.encode_json(schema, fields)
    assert isinstance(msg, String)
    obj = json.loads(msg.data)
    assert obj["schema"] == name and obj["v"] == schema.version
    wire = deserialize_message(serialize_message(msg), String)
    assert codec.decode_json(schema, wire) == fields
    assert codec.decode(schema, codec.encode(schema, fields)) == (fields, {})  # encode/decode dispatch


def test_decoded_segments_are_views_of_the_data():
    schema, header, segments = example("rollouts")
    msg = codec.encode(schema, header, segments)
    _, got = codec.decode(schema, msg)
    buf = np.frombuffer(msg.data, np.float32)
    assert all(np.shares_memory(a, buf) for a in got.values())


def test_encode_accepts_numpy_header_values_and_1d_segments():
    schema = SCHEMAS["rollouts"]
    header = dict(job_id="j", generation=np.int64(2), kind="rl", index=np.int32(0), worker="w",
                  returns=np.array([1.0, 2.0]), lengths=np.array([2, 1]), truncated=(np.bool_(True), False))  # fmt: skip
    seg = {"obs": np.zeros((3, 4)), "act": np.ones((3, 1)), "rew": np.arange(3.0), "next_obs": np.zeros((3, 4)),
           "done": [0, 0, 1]}  # fmt: skip
    got_header, got = codec.decode(schema, codec.encode(schema, header, seg), {"obs_dim": 4, "act_dim": 1})
    assert got_header["generation"] == 2 and got_header["lengths"] == [2, 1] and got_header["truncated"] == [True, False]
    assert got["rew"].shape == (3, 1) and got["done"][:, 0].tolist() == [0, 0, 1]
    jobs = SCHEMAS["jobs"]
    _, header, _ = example("jobs")
    _, got = codec.decode(jobs, codec.encode(jobs, header, {"params": np.arange(5, dtype=np.float64)}))
    assert got["params"].shape == (1, 5)


def test_nullable_and_float_from_int():
    schema = SCHEMAS["learner_reports"]
    fields = example_record(schema.fields)
    fields.update(critic_loss=None, m=None, updates=0)
    assert codec.decode_json(schema, codec.encode_json(schema, fields)) == fields
    status = SCHEMAS["status"]
    fields = example_record(status.fields)
    fields["test_score"] = 3  # a JSON int where a float is expected
    assert codec.decode_json(status, codec.encode_json(status, fields))["test_score"] == 3.0


# ----------------------------------------------------------------------------------------- rejections


def _tampered_label(label_obj: dict) -> Float32MultiArray:
    _, msg = jobs_msg()
    msg.layout.dim[0].label = json.dumps(label_obj)
    return msg


def _jobs_label() -> dict:
    return json.loads(jobs_msg()[1].layout.dim[0].label)


def _case_wrong_length_data():
    schema, msg = jobs_msg()
    msg.data = msg.data[:-1]
    codec.decode(schema, msg)


def _case_wrong_length_dims():
    schema, msg = jobs_msg()
    codec.decode(schema, msg, {"n_params": DIMS["n_params"] + 1})


def _case_wrong_length_rows_sum():
    schema, header, segments = rollouts_example()
    header["lengths"] = [3, 3]
    codec.encode(schema, header, segments)


def _case_wrong_length_rows_differ():
    schema, header, segments = rollouts_example()
    segments["act"] = segments["act"][:-1]
    codec.encode(schema, header, segments)


def _case_wrong_length_columns_differ():
    schema, header, segments = rollouts_example()
    msg = codec.encode(schema, header, {**segments, "next_obs": np.zeros((7, 4), np.float32),
                                        "obs": np.zeros((7, 2), np.float32)})  # fmt: skip
    codec.decode(schema, msg)


def _case_wrong_length_list_lengths():
    schema, header, segments = rollouts_example()
    header["truncated"] = [False]
    codec.encode(schema, header, segments)


def _case_layout_stride_not_rows_x_columns():
    schema, msg = jobs_msg()
    msg.layout.dim[1].size = 2  # 11 floats in 2 rows
    codec.decode(schema, msg)


def _case_layout_segments_do_not_add_up():
    schema, header, segments = rollouts_example()
    msg = codec.encode(schema, header, segments)
    msg.layout.dim[3].stride -= 1  # rew
    msg.layout.dim[4].stride += 1  # next_obs: still adds up, but rew is no longer T x 1
    codec.decode(schema, msg)


def _case_layout_sum():
    schema, msg = jobs_msg()
    msg.layout.dim[1].stride -= 1
    codec.decode(schema, msg)


def _case_layout_order():
    schema, header, segments = rollouts_example()
    msg = codec.encode(schema, header, segments)
    msg.layout.dim[1].label, msg.layout.dim[2].label = "act", "obs"
    codec.decode(schema, msg)


def _case_layout_offset():
    schema, msg = jobs_msg()
    msg.layout.data_offset = 1
    codec.decode(schema, msg)


def _case_layout_dim0():
    schema, msg = jobs_msg()
    msg.layout.dim[0].stride = 1
    codec.decode(schema, msg)


def _case_layout_encode_columns():
    schema, header, segments = rollouts_example()
    segments["rew"] = np.zeros((7, 2), np.float32)
    codec.encode(schema, header, segments)


def _case_layout_missing_segment():
    schema, header, segments = rollouts_example()
    del segments["done"]
    codec.encode(schema, header, segments)


def _case_layout_params_rows():
    schema, header, _ = example("jobs")
    codec.encode(schema, header, {"params": np.zeros((2, 4))})


def _case_nan_decode():
    schema, msg = jobs_msg()
    msg.data[3] = math.nan
    codec.decode(schema, msg)


def _case_inf_decode():
    schema, msg = jobs_msg()
    msg.data[0] = -math.inf
    codec.decode(schema, msg)


def _case_nan_encode():
    schema, header, segments = rollouts_example()
    segments["rew"][2, 0] = np.nan
    codec.encode(schema, header, segments)


def _case_inf_encode_overflow():
    schema, header, _ = example("jobs")
    codec.encode(schema, header, {"params": np.array([1e39, 0.0])})  # finite in float64, inf in float32


def _case_nan_header_field():
    jobs_msg(noise=float("nan"))


def _case_nan_in_label():
    label = {**_jobs_label(), "noise": 1.0}
    _, msg = jobs_msg()
    msg.layout.dim[0].label = json.dumps(label).replace('"noise": 1.0', '"noise": Infinity')
    codec.decode(SCHEMAS["jobs"], msg)


def _case_huge_json_number():
    schema = SCHEMAS["status"]
    fields = example_record(schema.fields)
    text = json.dumps({"schema": "status", "v": 1, **fields}).replace('"frames": ', '"frames": 1e999, "x": ')
    codec.decode_json(schema, String(data=text))


def _case_unknown_schema():
    codec.decode(SCHEMAS["jobs"], _tampered_label({**_jobs_label(), "schema": "rollouts"}))


def _case_unknown_schema_other_topic():
    _, msg = jobs_msg()
    codec.decode(SCHEMAS["go_requests"], msg)


def _case_unknown_version():
    codec.decode(SCHEMAS["jobs"], _tampered_label({**_jobs_label(), "v": 1}))  # jobs is v2 now


def _case_unknown_version_json():
    schema = SCHEMAS["control"]
    msg = codec.encode_json(schema, example_record(schema.fields))
    assert f'"v": {schema.version}' in msg.data
    msg.data = msg.data.replace(f'"v": {schema.version}', '"v": 7')
    codec.decode_json(schema, msg)


def _case_bad_header_not_json():
    _, msg = jobs_msg()
    msg.layout.dim[0].label = "params"
    codec.decode(SCHEMAS["jobs"], msg)


def _case_bad_header_no_schema():
    label = _jobs_label()
    del label["schema"]
    codec.decode(SCHEMAS["jobs"], _tampered_label(label))


def _case_bad_header_empty_layout():
    codec.decode(SCHEMAS["jobs"], Float32MultiArray())


def _case_bad_header_json_list():
    codec.decode_json(SCHEMAS["control"], String(data="[1, 2]"))


def _case_missing_field_encode():
    schema, header, segments = example("jobs")
    del header["generation"]
    codec.encode(schema, header, segments)


def _case_missing_field_decode():
    label = _jobs_label()
    del label["worker"]
    codec.decode(SCHEMAS["jobs"], _tampered_label(label))


def _case_missing_field_nested():
    schema = SCHEMAS["filter_decisions"]
    fields = example_record(schema.fields)
    del fields["decisions"][0]["accepted"]
    codec.encode_json(schema, fields)


def _case_bad_enum():
    jobs_msg(kind="mutate")


def _case_bad_enum_decode():
    codec.decode(SCHEMAS["jobs"], _tampered_label({**_jobs_label(), "kind": "mutate"}))


def _case_negative_generation():
    codec.decode(SCHEMAS["jobs"], _tampered_label({**_jobs_label(), "generation": -1}))


def _case_unknown_field():
    jobs_msg(colour="red")


def _case_bool_for_int():
    jobs_msg(episodes=True)


def _case_float_for_int():
    codec.decode(SCHEMAS["jobs"], _tampered_label({**_jobs_label(), "index": 1.0}))


def _case_out_of_range_float():
    schema = SCHEMAS["learner_requests"]
    codec.encode_json(schema, {**example_record(schema.fields), "t_frac": 1.5})


def _case_dict_value_enum():
    schema = SCHEMAS["status"]
    codec.encode_json(schema, {**example_record(schema.fields), "nodes": {"learner": "asleep"}})


def _case_null_not_nullable():
    schema = SCHEMAS["status"]
    codec.encode_json(schema, {**example_record(schema.fields), "frames": None})


def _case_empty_job_id():
    jobs_msg(job_id="")


def _case_list_item_type():
    schema, header, segments = rollouts_example()
    header["lengths"] = [3, "4"]
    codec.encode(schema, header, segments)


def _case_wrong_type_string_for_multiarray():
    codec.decode(SCHEMAS["jobs"], String(data="{}"))


def _case_wrong_type_multiarray_for_string():
    codec.decode_json(SCHEMAS["status"], Float32MultiArray())


def _case_wrong_type_plain_str():
    codec.decode_json(SCHEMAS["status"], '{"schema": "status", "v": 1}')


def _case_stale():
    codec.check_fresh({"generation": 3}, 4, topic="/serl/rollouts")


def _case_stale_exact():
    codec.check_fresh({"generation": 5}, 4, exact=True)


CASES = [
    ("wrong_length", _case_wrong_length_data),
    ("wrong_length", _case_wrong_length_dims),
    ("wrong_length", _case_wrong_length_rows_sum),
    ("wrong_length", _case_wrong_length_rows_differ),
    ("wrong_length", _case_wrong_length_columns_differ),
    ("wrong_length", _case_wrong_length_list_lengths),
    ("wrong_layout", _case_layout_stride_not_rows_x_columns),
    ("wrong_layout", _case_layout_segments_do_not_add_up),
    ("wrong_layout", _case_layout_sum),
    ("wrong_layout", _case_layout_order),
    ("wrong_layout", _case_layout_offset),
    ("wrong_layout", _case_layout_dim0),
    ("wrong_layout", _case_layout_encode_columns),
    ("wrong_layout", _case_layout_missing_segment),
    ("wrong_layout", _case_layout_params_rows),
    ("not_finite", _case_nan_decode),
    ("not_finite", _case_inf_decode),
    ("not_finite", _case_nan_encode),
    ("not_finite", _case_inf_encode_overflow),
    ("not_finite", _case_nan_header_field),
    ("not_finite", _case_nan_in_label),
    ("not_finite", _case_huge_json_number),
    ("unknown_schema", _case_unknown_schema),
    ("unknown_schema", _case_unknown_schema_other_topic),
    ("unknown_version", _case_unknown_version),
    ("unknown_version", _case_unknown_version_json),
    ("bad_header", _case_bad_header_not_json),
    ("bad_header", _case_bad_header_no_schema),
    ("bad_header", _case_bad_header_empty_layout),
    ("bad_header", _case_bad_header_json_list),
    ("missing_field", _case_missing_field_encode),
    ("missing_field", _case_missing_field_decode),
    ("missing_field", _case_missing_field_nested),
    ("bad_field", _case_bad_enum),
    ("bad_field", _case_bad_enum_decode),
    ("bad_field", _case_negative_generation),
    ("bad_field", _case_unknown_field),
    ("bad_field", _case_bool_for_int),
    ("bad_field", _case_float_for_int),
    ("bad_field", _case_out_of_range_float),
    ("bad_field", _case_dict_value_enum),
    ("bad_field", _case_null_not_nullable),
    ("bad_field", _case_empty_job_id),
    ("bad_field", _case_list_item_type),
    ("wrong_type", _case_wrong_type_string_for_multiarray),
    ("wrong_type", _case_wrong_type_multiarray_for_string),
    ("wrong_type", _case_wrong_type_plain_str),
    ("stale", _case_stale),
    ("stale", _case_stale_exact),
]


@pytest.mark.parametrize("reason,case", CASES, ids=[c.__name__.removeprefix("_case_") for _, c in CASES])
def test_rejections(reason: str, case):
    assert reason_of(case) == reason


def test_every_reason_is_tested():
    assert {reason for reason, _ in CASES + SIZE_AND_SIGNATURE_CASES} == set(codec.REASONS)


def test_error_message_names_topic_field_and_expectation():
    with pytest.raises(CodecError) as info:
        codec.decode(SCHEMAS["jobs"], _tampered_label({**_jobs_label(), "generation": -1}))
    err = info.value
    assert (err.reason, err.topic, err.field) == ("bad_field", "~/jobs", "generation")
    assert "jobs" in str(err) and "'generation'" in str(err) and ">= 0" in str(err) and "-1" in str(err)
    with pytest.raises(CodecError) as info:
        jobs_msg(kind="mutate")
    assert "one of evaluate" in str(info.value) and "'mutate'" in str(info.value)
    with pytest.raises(CodecError) as info:
        _case_wrong_length_dims()
    assert "n_params = 12" in str(info.value) and "got 11" in str(info.value) and "params" in str(info.value)
    assert isinstance(info.value, ValueError)


def test_check_fresh_passes_current_and_newer():
    codec.check_fresh({"generation": 4}, 4)
    codec.check_fresh({"generation": 5}, 4)
    codec.check_fresh({"generation": 4}, 4, exact=True)


def test_native_schemas_are_not_encoded():
    with pytest.raises(TypeError):
        codec.encode(SCHEMAS["diagnostics"], {})
    with pytest.raises(TypeError):
        codec.decode_json(SCHEMAS["jobs"], String())


def test_codec_never_unpickles_or_evaluates():
    source = (REPO_ROOT / "serl_ros" / "codec.py").read_text()
    for word in ("import pickle", "pickle.load", "eval(", "exec(", "allow_pickle=True", "yaml.load(", "yaml.unsafe"):
        assert word not in source


# ---------------------------------------------------------------------------------------------- drops


def test_drop_counter():
    drops = codec.DropCounter()
    try:
        _case_nan_decode()
    except CodecError as err:
        line = drops.record("/serl/jobs", err)
    assert "/serl/jobs" in line and "not_finite" in line and "\n" not in line
    for case in (_case_negative_generation, _case_bad_enum):
        try:
            case()
        except CodecError as err:
            drops.record("/serl/jobs", err)
    drops.record("/serl/rollouts", ValueError("boom"))
    assert drops.total == 4
    assert drops.count("/serl/jobs") == 3 and drops.count("/serl/jobs", "bad_field") == 2
    assert drops.as_dict() == {
        "drops": 4,
        "drops /serl/jobs bad_field": 2,
        "drops /serl/jobs not_finite": 1,
        "drops /serl/rollouts ValueError": 1,
    }
    kv = drops.key_values()
    assert [(k.key, k.value) for k in kv][0] == ("drops", "4")


# --------------------------------------------------------------------- sizes and the run signature
def _case_oversized_message():  # more bytes than the schema's max_bytes: refused before it is parsed
    s = SCHEMAS["control"]
    codec.decode_json(s, String(data='{"schema": "control", "v": 2, "x": "' + "a" * s.max_bytes + '"}'))


def _case_oversized_string():
    schema, header, segments = example("jobs")
    codec.encode(schema, {**header, "job_id": "j" * 129}, segments)


def _case_oversized_list():
    s = SCHEMAS["learner_requests"]
    codec.encode_json(s, {**example_record(s.fields), "expect_kept": ["x"] * 10001})


def _case_oversized_rows():
    schema = SCHEMAS["rollouts"]
    n = schema.segments["obs"].max_rows + 1
    header = dict(job_id="g1-e0", generation=1, kind="evaluate", index=0, worker="w", returns=[1.0], lengths=[n],
                  truncated=[False])
    codec.encode(schema, header, {"obs": np.zeros((n, 1)), "act": np.zeros((n, 1)), "rew": np.zeros(n),
                                  "next_obs": np.zeros((n, 1)), "done": np.zeros(n)})


def _signed(key=None):
    from serl_ros.nodes.auth import RunKey

    schema, msg = jobs_msg()
    k = key or RunKey(b"k" * 32)
    k.sign_msg(msg)
    return schema, msg, k


def _case_unsigned():
    from serl_ros.nodes.auth import RunKey

    schema, msg = jobs_msg()
    RunKey(b"k" * 32).verify(msg, schema.relative_name)


def _case_foreign_run():
    from serl_ros.nodes.auth import RunKey

    schema, msg, _ = _signed(RunKey(b"o" * 32))
    RunKey(b"k" * 32).verify(msg, schema.relative_name)


def _case_bad_mac():
    schema, msg, k = _signed()
    msg.data[3] = msg.data[3] + 0.5
    k.verify(msg, schema.relative_name)


SIZE_AND_SIGNATURE_CASES = [
    ("oversized", _case_oversized_message), ("oversized", _case_oversized_string), ("oversized", _case_oversized_list),
    ("oversized", _case_oversized_rows), ("unsigned", _case_unsigned), ("foreign_run", _case_foreign_run),
    ("bad_mac", _case_bad_mac)]


@pytest.mark.parametrize("reason,case", SIZE_AND_SIGNATURE_CASES,
                         ids=[c.__name__.removeprefix("_case_") for _, c in SIZE_AND_SIGNATURE_CASES])
def test_size_and_signature_rejections(reason: str, case):
    assert reason_of(case) == reason


def test_a_signed_message_decodes_and_every_schema_declares_its_sizes():
    from serl_ros.nodes.auth import RunKey

    schema, msg, k = _signed()
    k.verify(msg, schema.relative_name)  # accepted
    header, _ = codec.decode(schema, msg, {"n_params": 11})
    assert "run" not in header and "mac" not in header and header["job_id"]
    s = SCHEMAS["status"]
    m = codec.encode_json(s, example_record(s.fields))
    RunKey(b"z" * 32).sign_msg(m)
    assert codec.decode_json(s, m) == example_record(s.fields)
    for name, sc in SCHEMAS.items():
        if sc.encoding == "native":
            continue
        assert sc.max_bytes, name
        for seg in sc.segments.values():
            assert isinstance(seg.rows, int) or seg.max_rows, (name, seg.name)


def test_a_schema_without_its_sizes_is_refused(tmp_path):
    text = (SCHEMA_DIR / "checkpoint_acks.yaml").read_text()
    for cut, key in (("max_bytes: 65536\n", "max_bytes"), ("      maxLength: 128\n", "maxLength")):
        p = tmp_path / "checkpoint_acks.yaml"
        p.write_text(text.replace(cut, "", 1))
        with pytest.raises(codec.SchemaError, match=key):
            codec.load_schema(p)


# ------------------------------------------------------------- the same verdicts as the jsonschema library


def _field_mutations(props: Mapping, required) -> list:
    """(what, mutate) pairs that each break one rule of a message's JSON Schema."""
    out = []
    for name, spec in props.items():
        if name in codec.RESERVED_KEYS:
            continue
        types = _types(spec)
        out.append((f"{name}: wrong type", lambda o, n=name, t=types: o.update({n: 12345 if "string" in t or "enum" in
                    props[n] else "a string"})))  # fmt: skip
        if name in required:
            out.append((f"{name}: missing", lambda o, n=name: o.pop(n)))
        for bound, step in (("minimum", -1), ("maximum", 1)):
            if bound in spec:
                out.append((f"{name}: {bound}", lambda o, n=name, v=spec[bound] + step: o.update({n: v})))
        if "maxLength" in spec:
            out.append((f"{name}: maxLength", lambda o, n=name, k=spec["maxLength"]: o.update({n: "x" * (k + 1)})))
        if "maxItems" in spec:
            out.append((f"{name}: maxItems", lambda o, n=name, k=spec["maxItems"]: o.update({n: (o[n] * (k + 1))[:k + 1]})))
        if "array" in types and "minimum" in spec.get("items", {}):
            lo = spec["items"]["minimum"]
            out.append((f"{name}: item minimum", lambda o, n=name, v=lo - 1: o.update({n: [v] + o[n][1:]})))
    out.append(("unknown field", lambda o: o.update(colour="red")))
    return out


@pytest.mark.parametrize("name", MULTIARRAY + JSON)
def test_the_codec_and_the_jsonschema_library_agree(name: str):
    """Each rule of every encoded contract broken in turn: fastjsonschema's compiled check (the codec's) and the
    jsonschema library's reference validator both refuse it; the valid example passes both."""
    import fastjsonschema
    import jsonschema

    schema = SCHEMAS[name]
    reference = jsonschema.Draft4Validator(yaml.safe_load(Path(schema.path).read_text())["message"])  # the file's
    valid = {"schema": name, "v": schema.version, **example_record(schema.fields)}
    assert reference.is_valid(valid) and schema.validate(json.loads(json.dumps(valid))) is not None
    mutations = _field_mutations(schema.fields, schema.required)
    for what, mutate in mutations:
        obj = json.loads(json.dumps(valid))
        mutate(obj)
        assert not reference.is_valid(obj), (name, what)
        with pytest.raises(fastjsonschema.JsonSchemaValueException):
            schema.validate(obj)
        with pytest.raises(CodecError) as info:
            codec._parse_object(schema, json.dumps(obj), "the test object")
        assert info.value.reason in ("bad_field", "missing_field", "oversized"), (name, what, info.value)
