"""The one place where serl_ros messages are encoded, decoded and checked against ``msg_schemas/``.

Every topic and service of the system has a versioned schema file in ``msg_schemas/`` (see its README):
the ROS type, the QoS, who publishes and subscribes, and the fields and data segments a message holds.
Both sides of every topic go through this module, so a message is checked when it is built and again
when it arrives.

Wire formats (``encoding`` in the schema):

``multiarray_json_header``
    ``std_msgs/msg/Float32MultiArray``. ``layout.dim[0].label`` is a compact JSON object
    ``{"schema": NAME, "v": VERSION, ...header fields}``, with ``dim[0].size == dim[0].stride ==`` the
    total number of floats; each following dim is one data segment, in the schema's order: ``label`` =
    segment name, ``size`` = rows, ``stride`` = floats in the segment (rows x columns);
    ``layout.data_offset == 0``. ``ros2 topic echo`` thus shows what a message holds.
``json_string``
    ``std_msgs/msg/String`` whose ``data`` is a JSON object with ``"schema"``, ``"v"`` and the fields.
``native``
    The ROS type used as it is (``/diagnostics``, the Trigger services); the schema documents it, the
    codec does not encode it.

What a message's JSON holds (the header, the string, the envelope) is a JSON Schema (draft-04) in its
contract file (`message:`), checked by a JSON Schema library: the `jsonschema` library checks every contract
file when it is loaded, fastjsonschema's compilation of the same schema checks every message. This module
keeps only what no library does: the Float32MultiArray segment layout (rows, columns, their symbols and sums),
equal list lengths, non-finite numbers, the reason codes.

A message that fails its schema raises :class:`CodecError` whose ``reason`` says why; a subscriber drops
it, logs the line :meth:`DropCounter.record` returns and reports the counters in its diagnostics. Nothing
here unpickles or evaluates anything: JSON goes through ``json.loads`` only, data through
``np.frombuffer``.

No rclpy node code lives here (``rclpy.qos`` is imported lazily by :meth:`Schema.qos_profile`).
"""

from __future__ import annotations

import array
import importlib
import json
import math
import re
import threading
from dataclasses import dataclass
from dataclasses import field as dc_field
from functools import cached_property, lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping

import numpy as np
import fastjsonschema
import yaml
from diagnostic_msgs.msg import KeyValue
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, String

__all__ = [
    "DEFAULT_NAMESPACE",
    "REASONS",
    "ENCODINGS",
    "COLUMN_SYMBOLS",
    "CodecError",
    "SchemaError",
    "QoSSpec",
    "MESSAGE_DRAFT",
    "json_types",
    "SegmentSpec",
    "Schema",
    "default_schema_dir",
    "load_schema",
    "load_schemas",
    "resolve_name",
    "encode",
    "decode",
    "encode_json",
    "decode_json",
    "check_fresh",
    "DropCounter",
    "HeartbeatKey",
    "heartbeat_key",
    "read_heartbeat",
]

PACKAGE = "serl_ros"
DEFAULT_NAMESPACE = "/serl"

#: Every ``CodecError.reason``.
REASONS = (
    "wrong_type",  # not the schema's ROS message type
    "bad_header",  # the JSON header / JSON string does not parse, is not an object, or lacks schema/v
    "unknown_schema",  # the header names another schema
    "unknown_version",  # the header's version is not the schema's
    "missing_field",  # a required field is absent
    "bad_field",  # an unknown field, a wrong type, a value out of range or not in the enum
    "wrong_length",  # data length, rows or columns inconsistent with the header, each other or the dims
    "wrong_layout",  # layout dims not matching the schema (names, order, strides, offsets)
    "not_finite",  # NaN or inf in the data or in a header value
    "stale",  # an old generation (raised by check_fresh, for callers)
    "unsigned",  # no run signature: not sent by a node of this run (nodes/auth.py, checked before the codec)
    "foreign_run",  # signed for another run
    "bad_mac",  # a run signature that does not match the message: forged or altered
    "oversized",  # larger than its schema allows (checked before the message is decoded)
)
ENCODINGS = ("multiarray_json_header", "json_string", "native")
#: Symbolic segment widths a decoder can check with ``dims``.
COLUMN_SYMBOLS = ("obs_dim", "act_dim", "n_params")
RESERVED_KEYS = ("schema", "v", "run", "mac")  # the envelope: schema and version here, the run signature (nodes/auth.py)

_MULTIARRAY_TYPE = "std_msgs/msg/Float32MultiArray"
_STRING_TYPE = "std_msgs/msg/String"
_DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
_HB_KEY = re.compile(r"^[a-z_]+( (<[a-z_]+>|[a-z_]+))*$")
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_ROS_TYPE = re.compile(r"^([a-z][a-z0-9_]*)/(msg|srv)/([A-Z][A-Za-z0-9]*)$")
_NAMESPACE = re.compile(r"^/?([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?/?$")


# ----------------------------------------------------------------------------------------------- errors


class CodecError(ValueError):
    """A message that does not match its schema. ``reason`` is one of :data:`REASONS`.

    ``topic`` is the schema's (relative) topic or service name, ``field`` the offending field or segment
    (or None); ``str(err)`` names all three and what was expected.
    """

    def __init__(self, reason: str, topic: str, detail: str, field: str | None = None):
        if reason not in REASONS:
            raise ValueError(f"unknown CodecError reason {reason!r} (one of {', '.join(REASONS)})")
        self.reason = reason
        self.topic = topic
        self.field = field
        self.detail = detail
        where = f"field '{field}': " if field else ""
        super().__init__(f"{topic}: {where}{detail} [{reason}]")


class SchemaError(ValueError):
    """A schema file that is itself invalid; the message names the file and the key."""

    def __init__(self, path: Path | str, key: str, problem: str):
        self.path = str(path)
        self.key = key
        super().__init__(f"{path}: {key}: {problem}" if key else f"{path}: {problem}")


# ---------------------------------------------------------------------------------------------- schemas

#: The JSON Schema draft of every message schema (`message:`, `heartbeat:`): draft-04, whose `integer` is a
#: JSON number written without a fraction (1.0 is not an integer, as an index or a count must not be).
MESSAGE_DRAFT = "http://json-schema.org/draft-04/schema#"
#: The JSON Schema (draft-07) of a contract file itself, next to the contracts.
CONTRACT_SCHEMA = "contract.schema.json"


@dataclass(frozen=True)
class QoSSpec:
    reliability: str  # reliable | best_effort
    history: str  # keep_all | keep_last
    depth: int | None  # None with keep_all
    durability: str  # volatile | transient_local


@dataclass(frozen=True, eq=False)
class SegmentSpec:
    name: str
    rows: int | str  # a fixed count or a symbol shared by segments (e.g. "T")
    columns: int | str  # a fixed width or one of COLUMN_SYMBOLS
    units: str | None
    description: str
    max_rows: int | None = None  # for symbolic rows: the most a message may hold


@dataclass(frozen=True, eq=False)
class HeartbeatKey:
    """One key of a heartbeat's key/values (msg_schemas/diagnostics.yaml, `heartbeat:`): its value's JSON Schema,
    the roles that send it and the nodes that act on it. A `<word>` in the name (a pattern property's `title`)
    matches one word of the key."""

    name: str
    spec: Mapping[str, Any]
    sent_by: tuple[str, ...]
    read_by: tuple[str, ...]
    pattern: "re.Pattern[str]"


def _freeze(value: Any) -> Any:
    """A read-only copy of a JSON Schema (mappings as MappingProxyType, lists as tuples)."""
    if isinstance(value, dict):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


@dataclass(frozen=True, eq=False)
class Schema:
    """One topic or service contract, read and checked from ``msg_schemas/<name>.yaml``."""

    name: str
    kind: str  # topic | service
    topic: str | None  # relative (under the namespace) or absolute ("/diagnostics")
    service: str | None
    type: str  # e.g. std_msgs/msg/Float32MultiArray
    version: int
    encoding: str
    qos: QoSSpec
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]
    server: str | None
    clients: tuple[str, ...]
    description: str
    message: Mapping[str, Any]  # the JSON Schema (draft-04) of a message's JSON: header, string or native entry
    segments: Mapping[str, SegmentSpec]
    same_length: tuple[tuple[str, ...], ...] = ()  # groups of list fields of equal length
    rows_sum: Mapping[str, str] = dc_field(default_factory=lambda: MappingProxyType({}))  # symbol -> integer-list field
    path: str = ""
    max_bytes: int | None = None  # the largest message accepted (JSON text, or label + 4 bytes per float)
    heartbeat: Mapping[str, HeartbeatKey] = dc_field(default_factory=lambda: MappingProxyType({}))  # /diagnostics only
    validate: Callable[[Any], Any] | None = dc_field(default=None, repr=False)  # `message`, compiled (encoded schemas)
    validate_heartbeat: Callable[[Any], Any] | None = dc_field(default=None, repr=False)

    @cached_property
    def fields(self) -> Mapping[str, Mapping[str, Any]]:
        """The message's properties (its JSON Schema), without the envelope (schema, v, run, mac)."""
        props = self.message.get("properties", {})
        return MappingProxyType({k: v for k, v in props.items() if k not in RESERVED_KEYS})

    @property
    def required(self) -> frozenset[str]:
        return frozenset(self.message.get("required", ()))

    @property
    def relative_name(self) -> str:
        """The topic or service name as written in the schema."""
        return self.topic if self.kind == "topic" else self.service  # type: ignore[return-value]

    @property
    def is_multiarray(self) -> bool:
        return self.encoding == "multiarray_json_header"

    @property
    def is_json(self) -> bool:
        return self.encoding == "json_string"

    @property
    def private(self) -> bool:
        """A topic private to each subscriber node (``~/jobs``): one topic per node of its subscriber role."""
        return self.relative_name.startswith("~/")

    def full_name(self, namespace: str = DEFAULT_NAMESPACE, node: str | None = None) -> str:
        """The resolved name: ``rollouts`` under ``/serl`` is ``/serl/rollouts``; ``/diagnostics`` stays
        absolute; a private ``~/jobs`` is the named subscriber node's own, ``/serl/rollout_worker_1/jobs``."""
        name = self.relative_name
        if name.startswith("~/"):
            if node is None or not _IDENT.match(node):  # a ROS node name
                raise ValueError(f"{self.name}: {name} is private to each {'/'.join(self.subscribers)} node: "
                                 f"its full name needs that node's name (a ROS node name), got {node!r}")
            name = f"{node}/{name[2:]}"
        return resolve_name(name, namespace)

    def ros_type(self) -> type:
        """The ROS message (or service) class, e.g. ``std_msgs.msg.Float32MultiArray``."""
        return _import_ros_type(self.type)

    def qos_profile(self):
        """The schema's QoS as an ``rclpy.qos.QoSProfile``."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        kwargs: dict[str, Any] = {
            "reliability": {"reliable": ReliabilityPolicy.RELIABLE,
                            "best_effort": ReliabilityPolicy.BEST_EFFORT}[self.qos.reliability],
            "history": {"keep_all": HistoryPolicy.KEEP_ALL, "keep_last": HistoryPolicy.KEEP_LAST}[self.qos.history],
            "durability": {"volatile": DurabilityPolicy.VOLATILE,
                           "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}[self.qos.durability],
        }  # fmt: skip
        if self.qos.depth is not None:
            kwargs["depth"] = self.qos.depth
        return QoSProfile(**kwargs)


@lru_cache(maxsize=None)
def _import_ros_type(type_name: str) -> type:
    m = _ROS_TYPE.match(type_name)
    if not m:
        raise ValueError(f"not a ROS interface type name (pkg/msg/Name or pkg/srv/Name): {type_name!r}")
    package, sub, name = m.groups()
    module = importlib.import_module(f"{package}.{sub}")
    try:
        return getattr(module, name)
    except AttributeError:
        raise ImportError(f"{package}.{sub} has no {name} (from the type {type_name!r})") from None


def _normalize_namespace(namespace: str) -> str:
    if not isinstance(namespace, str) or not _NAMESPACE.match(namespace):
        raise ValueError(f"invalid ROS namespace {namespace!r} (e.g. '/serl' or '/serl/run1')")
    return "/" + namespace.strip("/")


def resolve_name(name: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """``name`` under ``namespace`` unless it is absolute (starts with ``/``)."""
    if name.startswith("/"):
        return name
    ns = _normalize_namespace(namespace)
    return f"{ns.rstrip('/')}/{name}"


# ----------------------------------------------------------------------------------- reading a contract
#
# A contract file is checked by the `jsonschema` library twice: the file against contract.schema.json (its
# keys, their types, what each kind and encoding needs), its `message` (and `heartbeat`) against the
# draft-04 meta-schema. What no schema can say (rules across keys: the name is the file's, the envelope
# matches the version, every string and list of an encoded message declares its largest, the constraints
# name real fields) is checked by _check_contract. The messages themselves are checked at run time by
# fastjsonschema's compilation of the same `message` schema: the same verdicts as jsonschema (a test checks
# every rejection with both), at the speed of the hand-written checks it replaces (benchmarks/bench_codec.py).


def _key_of(path) -> str:
    return ".".join(str(p) for p in path)


def _schema_error(path: Path, err: Any, prefix: tuple = ()) -> SchemaError:
    """A jsonschema ValidationError on a contract file as SchemaError(file, key path, problem)."""
    where = list(prefix) + list(err.absolute_path)
    inst = err.instance
    if err.validator == "required" and isinstance(inst, dict):
        missing = next((k for k in err.validator_value if k not in inst), None)
        if missing is not None:
            return SchemaError(path, _key_of(where + [missing]), "required key is missing")
    if err.validator == "additionalProperties" and isinstance(inst, dict) and err.validator_value is False:
        allowed = set(err.schema.get("properties", {}))
        extra = sorted(k for k in inst if k not in allowed and not any(
            re.search(p, k) for p in err.schema.get("patternProperties", {})))  # fmt: skip
        if extra:
            return SchemaError(path, _key_of(where + [extra[0]]),
                               f"unknown key (allowed: {', '.join(sorted(allowed))})")  # fmt: skip
    if err.validator == "not" and err.validator_value == {}:  # contract.schema.json's "absent"
        return SchemaError(path, _key_of(where), "this kind of contract (its kind, its encoding or its rows) does "
                           "not take this key")  # fmt: skip
    return SchemaError(path, _key_of(where), err.message)


@lru_cache(maxsize=None)
def _contract_validator(directory: str):
    import jsonschema

    file = Path(directory) / CONTRACT_SCHEMA
    if not file.is_file():  # a folder of contracts of its own: the package's contract schema
        file = Path(__file__).resolve().parent.parent / "msg_schemas" / CONTRACT_SCHEMA
        if not file.is_file():
            file = default_schema_dir() / CONTRACT_SCHEMA
    try:
        contract = json.loads(file.read_text(encoding="utf-8"))
        jsonschema.Draft7Validator.check_schema(contract)
    except (OSError, ValueError, jsonschema.SchemaError) as exc:
        raise SchemaError(file, "", f"cannot be used as the contract schema: {exc}") from None
    return jsonschema.Draft7Validator(contract)


def _check_json_schema(path: Path, schema: Any, key: str) -> None:
    """``schema`` is a draft-04 JSON Schema (the `jsonschema` library's meta-schema check)."""
    import jsonschema

    if schema.get("$schema") != MESSAGE_DRAFT:
        raise SchemaError(path, f"{key}.$schema", f"expected {MESSAGE_DRAFT!r} (draft-04: strict integers)")
    try:
        jsonschema.Draft4Validator.check_schema(schema)
    except jsonschema.SchemaError as exc:
        raise _schema_error(path, exc, (key,)) from None


def _walk(node: Any, key: str):
    """(key path, subschema) of every schema in ``node``: properties, items, additional/pattern properties."""
    if not isinstance(node, dict):
        return
    yield key, node
    for name, sub in node.get("properties", {}).items():
        yield from _walk(sub, f"{key}.properties.{name}")
    for name, sub in node.get("patternProperties", {}).items():
        yield from _walk(sub, f"{key}.patternProperties.{name}")
    if isinstance(node.get("additionalProperties"), dict):
        yield from _walk(node["additionalProperties"], f"{key}.additionalProperties")
    if isinstance(node.get("items"), dict):
        yield from _walk(node["items"], f"{key}.items")


def json_types(spec: Mapping[str, Any]) -> tuple[str, ...]:
    """The JSON Schema ``type`` of ``spec`` as a tuple, in its order (``("number", "null")``; ``()`` without one)."""
    t = spec.get("type")
    return tuple(t) if isinstance(t, (list, tuple)) else (t,) if t else ()


def _check_contract(path: Path, d: dict) -> None:
    """The rules of a contract that span keys (after the jsonschema checks)."""
    name, msg = d["name"], d["message"]
    if name != path.stem:
        raise SchemaError(path, "name", f"{name!r} must equal the file name's stem {path.stem!r}")
    _check_json_schema(path, msg, "message")
    props = msg.get("properties", {})
    if msg.get("type") != "object" or not isinstance(props, dict):
        raise SchemaError(path, "message.type", "a message is a JSON object: type object with properties")
    for field, spec in props.items():
        if field not in RESERVED_KEYS and not (isinstance(spec, dict) and spec.get("description")):
            raise SchemaError(path, f"message.properties.{field}.description", "required key is missing: "
                              "say what the field means")  # fmt: skip
    encoded = d["encoding"] != "native"
    if encoded:
        if msg.get("additionalProperties") is not False:
            raise SchemaError(path, "message.additionalProperties", "must be false: a receiver drops unknown fields")
        for key, want in (("schema", name), ("v", d["version"])):
            if props.get(key, {}).get("enum") != [want] or key not in msg.get("required", []):
                raise SchemaError(path, f"message.properties.{key}", f"the envelope: a required {key!r} with "
                                  f"enum [{want!r}] (the contract's {'name' if key == 'schema' else 'version'})")
        for key in ("run", "mac"):
            if key not in props or key in msg.get("required", []):
                raise SchemaError(path, f"message.properties.{key}", "the run signature: an optional string "
                                  "property (nodes/auth.py)")  # fmt: skip
        for key, node in _walk(msg, "message"):
            types = json_types(node)
            if "string" in types and "maxLength" not in node:
                raise SchemaError(path, f"{key}.maxLength", "required key is missing: every string declares its "
                                  "longest (or is an enum)")  # fmt: skip
            if "array" in types and "maxItems" not in node:
                raise SchemaError(path, f"{key}.maxItems", "required key is missing: every array declares its most items")
            if "object" in types and key != "message" and "maxProperties" not in node and \
                    node.get("additionalProperties", True) is not False:  # fmt: skip
                raise SchemaError(path, f"{key}.maxProperties", "required key is missing: an open object declares "
                                  "its most keys")  # fmt: skip
    elif "heartbeat" in d and d["type"] != _DIAGNOSTICS_TYPE:
        raise SchemaError(path, "heartbeat", f"only the {_DIAGNOSTICS_TYPE} topic has heartbeat keys")
    topic = d.get("topic", "")
    if topic.startswith("~/") and (len(d["subscribers"]) != 1 or "any" in d["subscribers"]):
        raise SchemaError(path, "subscribers", f"a private topic ({topic}) belongs to the nodes of one subscriber "
                          f"role: name exactly one, not {d['subscribers']!r}")  # fmt: skip
    constraints = d.get("constraints") or {}
    for i, group in enumerate(constraints.get("same_length", [])):
        for field in group:
            if field not in props or "array" not in json_types(props[field]):
                raise SchemaError(path, f"constraints.same_length.{i}", f"{field!r} is not an array field of this schema")
    row_symbols = {s["rows"] for s in (d.get("segments") or {}).values() if isinstance(s["rows"], str)}
    for symbol, field in (constraints.get("rows_sum") or {}).items():
        if symbol not in row_symbols:
            raise SchemaError(path, f"constraints.rows_sum.{symbol}", f"{symbol!r} is not the row symbol of any segment")
        spec = props.get(field)
        if spec is None or "array" not in json_types(spec) or json_types(spec.get("items", {})) != ("integer",):
            raise SchemaError(path, f"constraints.rows_sum.{symbol}", f"{field!r} is not an integer-array field")


def _heartbeat_keys(path: Path, hb: dict) -> Mapping[str, HeartbeatKey]:
    _check_json_schema(path, hb, "heartbeat")
    if hb.get("additionalProperties") is not False:
        raise SchemaError(path, "heartbeat.additionalProperties", "must be false: an undeclared key drops the heartbeat")
    out = {}
    entries = [(k, v, f"heartbeat.properties.{k}", None) for k, v in hb.get("properties", {}).items()]
    entries += [(v.get("title"), v, f"heartbeat.patternProperties.{k}", k) for k, v in hb.get("patternProperties", {}).items()]
    for name, spec, key, regex in entries:
        if not isinstance(name, str) or not _HB_KEY.match(name):
            raise SchemaError(path, key if regex is None else f"{key}.title", f"key name {name!r} is not words of a-z "
                              "and _ (a <word> matches any one word; a pattern property's title names it)")  # fmt: skip
        for who in ("from", "read_by"):
            if not isinstance(spec.get(who), list) or not all(isinstance(v, str) and v for v in spec[who]):
                raise SchemaError(path, f"{key}.{who}", "required key is missing: a list of node roles (may be "
                                  "empty for read_by)")  # fmt: skip
        if not spec["from"]:
            raise SchemaError(path, f"{key}.from", "name the roles that send this key (or any)")
        if not set(json_types(spec)) <= {"string", "integer", "number"} or (not json_types(spec) and "enum" not in spec):
            raise SchemaError(path, f"{key}.type", "a heartbeat value is a string, integer or number")
        if regex is None:
            regex = "^" + re.escape(name) + "$"
        elif regex != "^" + " ".join(r"\S+" if w.startswith("<") else re.escape(w) for w in name.split(" ")) + "$":
            raise SchemaError(path, key, f"the pattern must be the title's words, a <word> as \\S+ ({name!r})")
        out[name] = HeartbeatKey(name, _freeze(spec), tuple(spec["from"]), tuple(spec["read_by"]), re.compile(regex))
    return MappingProxyType(out)


def _compile(schema: dict) -> Callable[[Any], Any]:
    """fastjsonschema's check of a message schema, compiled once when its contract loads."""
    return fastjsonschema.compile(schema)


def load_schema(path: Path | str) -> Schema:
    """Read and check one contract file; :class:`SchemaError` names the file and the offending key."""
    import jsonschema

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SchemaError(path, "", f"cannot be read: {exc}") from None
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SchemaError(path, "", f"is not valid YAML: {exc}") from None
    if not isinstance(d, dict):
        raise SchemaError(path, "", f"expected a mapping of contract keys, got {type(d).__name__}")
    err = jsonschema.exceptions.best_match(_contract_validator(str(path.parent)).iter_errors(d))
    if err is not None:
        raise _schema_error(path, err)
    _check_contract(path, d)
    kind, encoding = d["kind"], d["encoding"]
    segments = MappingProxyType({n: SegmentSpec(n, s["rows"], s["columns"], s.get("units"), s["description"].strip(),
                                                s.get("max_rows")) for n, s in (d.get("segments") or {}).items()})  # fmt: skip
    constraints = d.get("constraints") or {}
    heartbeat = _heartbeat_keys(path, d["heartbeat"]) if "heartbeat" in d else MappingProxyType({})
    message = _freeze(d["message"])
    q = d["qos"]
    return Schema(
        name=d["name"],
        kind=kind,
        topic=d["topic"] if kind == "topic" else None,
        service=d["service"] if kind == "service" else None,
        type=d["type"],
        version=d["version"],
        encoding=encoding,
        qos=QoSSpec(q["reliability"], q["history"], q["depth"], q["durability"]),
        publishers=tuple(d.get("publishers", ())),
        subscribers=tuple(d.get("subscribers", ())),
        server=d.get("server"),
        clients=tuple(d.get("clients", ())),
        description=d["description"].strip(),
        message=message,
        segments=segments,
        same_length=tuple(tuple(g) for g in constraints.get("same_length", ())),
        rows_sum=MappingProxyType(dict(constraints.get("rows_sum") or {})),
        path=str(path),
        max_bytes=d.get("max_bytes"),
        heartbeat=heartbeat,
        validate=_compile(d["message"]) if encoding != "native" else None,
        validate_heartbeat=_compile(d["heartbeat"]) if "heartbeat" in d else None,
    )


def default_schema_dir() -> Path:
    """Where :func:`load_schemas` looks by default.

    The source tree's ``msg_schemas/`` when this module runs from a source checkout (next to
    ``package.xml``), so code and contracts always come from the same tree; otherwise (the module runs from
    an install) the installed ``share/serl_ros/msg_schemas`` found through the ament index.
    """
    source = Path(__file__).resolve().parent.parent
    if (source / "package.xml").is_file() and (source / "msg_schemas").is_dir():
        return source / "msg_schemas"
    try:
        from ament_index_python.packages import get_package_share_directory

        installed = Path(get_package_share_directory(PACKAGE)) / "msg_schemas"
        if installed.is_dir():
            return installed
    except (ImportError, LookupError, OSError, ValueError):
        pass
    raise FileNotFoundError(
        f"no msg_schemas folder: none next to {source} and none installed under share/{PACKAGE} in the ament "
        "index (build with colcon and source install/setup.bash, or pass the directory)"
    )


def load_schemas(directory: Path | str | None = None) -> dict[str, Schema]:
    """Every ``*.yaml`` schema of ``directory`` (default: :func:`default_schema_dir`), by name."""
    directory = Path(directory) if directory is not None else default_schema_dir()
    paths = sorted(directory.glob("*.yaml"))
    if not paths:
        raise SchemaError(directory, "", "holds no *.yaml schema files")
    schemas: dict[str, Schema] = {}
    resolved: dict[tuple[str, str], str] = {}
    for path in paths:
        schema = load_schema(path)
        key = (schema.kind, schema.relative_name if schema.private else schema.full_name(DEFAULT_NAMESPACE))
        if key in resolved:
            raise SchemaError(path, schema.kind, f"{schema.relative_name!r} is also the {schema.kind} of "
                              f"{resolved[key]}.yaml")  # fmt: skip
        resolved[key] = schema.name
        schemas[schema.name] = schema
    return schemas


# ----------------------------------------------------------------------------------------- field checks


def _to_jsonable(value: Any) -> Any:
    """numpy scalars and arrays, tuples -> plain JSON-able Python (for the encoders)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_to_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_jsonable(v) for k, v in value.items()}
    return value


def _describe(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


_OVERSIZE_RULES = frozenset({"maxLength", "maxItems", "maxProperties"})
_TYPE_WORDS = {"string": "a string", "integer": "an int", "number": "a number", "boolean": "true or false",
               "array": "a list", "object": "an object", "null": "null"}


def _where(path) -> str:
    """fastjsonschema's path (['data', 'returns', '2']) as the codec names a field: ``returns[2]``."""
    out = ""
    for p in path[1:]:
        out += f"[{p}]" if p.isdigit() and out else (f".{p}" if out else p)
    return out


def _field_error(schema: Schema, err: Any) -> CodecError:
    """A fastjsonschema rejection as the CodecError of the codec's reasons, naming the field."""
    topic = schema.relative_name
    where, rule, value, definition = _where(err.path), err.rule, err.value, err.definition
    join = (lambda k: f"{where}.{k}") if where else (lambda k: k)
    if rule == "required" and isinstance(value, dict):
        missing = next((k for k in err.rule_definition if k not in value), "?")
        return CodecError("missing_field", topic, "required field is missing", join(missing))
    if rule == "additionalProperties" and isinstance(value, dict):
        known = definition.get("properties", {})
        pats = [re.compile(p) for p in definition.get("patternProperties", {})]
        extra = next((k for k in value if k not in known and not any(p.search(k) for p in pats)), "?")
        expected = ", ".join(k for k in known if k not in RESERVED_KEYS) or "none"
        return CodecError("bad_field", topic, f"unknown field (expected: {expected})", join(extra))
    rd = err.rule_definition
    size = len(value) if isinstance(value, (str, list, dict)) else None
    expected = {
        "type": lambda: "expected " + " or ".join(_TYPE_WORDS.get(t, t) for t in (rd if isinstance(rd, list) else [rd])),
        "enum": lambda: "expected one of " + ", ".join("null" if v is None else str(v) for v in rd),
        "minimum": lambda: f"expected >= {rd}",
        "maximum": lambda: f"expected <= {rd}",
        "minLength": lambda: "expected a non-empty string" if rd == 1 else f"expected at least {rd} characters",
        "maxLength": lambda: f"expected at most {rd} characters, got {size}",
        "minItems": lambda: f"expected at least {rd} items, got {size}",
        "maxItems": lambda: f"expected at most {rd} items, got {size}",
        "maxProperties": lambda: f"expected at most {rd} keys, got {size}",
        "pattern": lambda: f"expected a string matching {rd}",
    }.get(rule)
    text = expected() if expected else err.message.removeprefix(err.name).strip()
    if rule not in _OVERSIZE_RULES and rule not in ("minItems",):
        text += f", got {_describe(value)}"
    return CodecError("oversized" if rule in _OVERSIZE_RULES else "bad_field", topic, text, where or None)


def _check_object(schema: Schema, obj: dict) -> None:
    """``obj`` (the whole JSON object, envelope included) against the schema's `message` and constraints."""
    try:
        schema.validate(obj)  # type: ignore[misc]
    except fastjsonschema.JsonSchemaValueException as err:
        raise _field_error(schema, err) from None
    for group in schema.same_length:
        present = [(name, len(obj[name])) for name in group if obj.get(name) is not None]
        if len({n for _, n in present}) > 1:
            lengths = ", ".join(f"{name}={n}" for name, n in present)
            raise CodecError("wrong_length", schema.relative_name, f"lists must have equal lengths, got {lengths}",
                             group[0])  # fmt: skip


def _nonfinite_at(value: Any, where: str = "") -> str | None:
    """The path of the first NaN/inf in a JSON-able value, or None."""
    if isinstance(value, float):
        return None if math.isfinite(value) else where
    if isinstance(value, dict):
        for k, v in value.items():
            found = _nonfinite_at(v, f"{where}.{k}" if where else str(k))
            if found is not None:
                return found
    elif isinstance(value, list):
        for i, v in enumerate(value):
            found = _nonfinite_at(v, f"{where}[{i}]")
            if found is not None:
                return found
    return None


def _checked_text(schema: Schema, fields: Any, separators=None) -> tuple[dict, str]:
    """The envelope and ``fields`` (schema order), checked, and their JSON text (for the encoders)."""
    body = _to_jsonable(_strip_reserved(schema, fields))
    obj: dict[str, Any] = {"schema": schema.name, "v": schema.version}
    obj.update((k, body[k]) for k in schema.fields if k in body)
    obj.update((k, v) for k, v in body.items() if k not in obj)  # unknown: rejected by the check
    _check_object(schema, obj)
    try:
        text = json.dumps(obj, separators=separators, allow_nan=False)
    except ValueError:
        where = _nonfinite_at(body)
        raise CodecError("not_finite", schema.relative_name, "expected a finite number, got NaN or inf", where) from None
    except TypeError as exc:
        raise CodecError("bad_field", schema.relative_name, f"not a JSON value: {exc}") from None
    for key in ("schema", "v"):
        obj.pop(key)
    return obj, text


def _strip_reserved(schema: Schema, fields: Any) -> dict:
    if not isinstance(fields, dict):
        raise TypeError(f"{schema.name}: the fields must be a dict, got {type(fields).__name__}")
    if "schema" in fields and fields["schema"] != schema.name:
        raise CodecError("unknown_schema", schema.relative_name,
                         f"fields name schema {fields['schema']!r}, encoding as {schema.name!r}")  # fmt: skip
    if "v" in fields and fields["v"] != schema.version:
        raise CodecError("unknown_version", schema.relative_name,
                         f"fields carry version {fields['v']!r}, the schema is version {schema.version}")  # fmt: skip
    return {k: v for k, v in fields.items() if k not in RESERVED_KEYS}


class _NonFinite(ValueError):
    pass


def _reject_constant(token: str) -> float:
    raise _NonFinite(token)


def _parse_float(token: str) -> float:
    value = float(token)
    if not math.isfinite(value):
        raise _NonFinite(token)
    return value


def _parse_object(schema: Schema, text: Any, what: str) -> dict:
    """The JSON object in ``text``, checked against the schema (its envelope ``schema``, ``v``, ``run`` and
    ``mac`` removed)."""
    topic = schema.relative_name
    if not isinstance(text, str):
        raise CodecError("bad_header", topic, f"{what} is not a string")
    try:
        obj = json.loads(text, parse_constant=_reject_constant, parse_float=_parse_float)
    except _NonFinite as exc:
        raise CodecError("not_finite", topic, f"{what} holds the non-finite number {exc}") from None
    except (ValueError, TypeError, RecursionError) as exc:
        raise CodecError("bad_header", topic, f"{what} is not valid JSON ({exc}): {_describe(text)}") from None
    if not isinstance(obj, dict):
        raise CodecError("bad_header", topic, f"{what} is not a JSON object: {_describe(text)}")
    if "schema" not in obj or not isinstance(obj["schema"], str):
        raise CodecError("bad_header", topic, f"{what} has no \"schema\" name: {_describe(text)}")
    if obj["schema"] != schema.name:
        raise CodecError("unknown_schema", topic, f"expected schema {schema.name!r}, got {obj['schema']!r}")
    version = obj.get("v")
    if isinstance(version, bool) or not isinstance(version, int):
        raise CodecError("bad_header", topic, f"{what} has no integer \"v\" (version), got {_describe(version)}")
    if version != schema.version:
        raise CodecError("unknown_version", topic, f"expected version {schema.version}, got {version}")
    _check_object(schema, obj)
    for key in RESERVED_KEYS:  # the run signature was checked before the codec (nodes/auth.py)
        obj.pop(key, None)
    return obj


# -------------------------------------------------------------------------------------------- multiarrays


def _check_dims(dims: Mapping[str, int] | None) -> Mapping[str, int]:
    if dims is None:
        return {}
    for k, v in dims.items():
        if k not in COLUMN_SYMBOLS:
            raise ValueError(f"unknown dims key {k!r} (one of {', '.join(COLUMN_SYMBOLS)})")
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"dims[{k!r}] must be a positive int, got {v!r}")
    return dims


def _check_shapes(schema: Schema, shapes: list[tuple[str, int, int | None]], fields: dict,
                  dims: Mapping[str, int]) -> list[int]:  # fmt: skip
    """Rows and columns of every segment against the schema, each other, the fields and ``dims``.

    ``shapes`` holds (segment, rows, columns or None when unknown: zero rows). Returns the columns.
    """
    topic = schema.relative_name
    row_symbols: dict[str, tuple[str, int]] = {}
    col_symbols: dict[str, tuple[str, int]] = {}
    columns = []
    for (name, rows, cols), spec in zip(shapes, schema.segments.values()):
        if isinstance(spec.rows, int):
            if rows != spec.rows:
                raise CodecError("wrong_layout", topic, f"expected {spec.rows} row(s), got {rows}", name)
        else:
            if spec.max_rows is not None and rows > spec.max_rows:
                raise CodecError("oversized", topic, f"{rows} rows, more than the {spec.max_rows} allowed", name)
            seen = row_symbols.setdefault(spec.rows, (name, rows))
            if seen[1] != rows:
                raise CodecError("wrong_length", topic, f"expected {seen[1]} rows ({spec.rows}, as segment "
                                 f"'{seen[0]}'), got {rows}", name)  # fmt: skip
        if isinstance(spec.columns, int):
            if cols is not None and cols != spec.columns:
                raise CodecError("wrong_layout", topic, f"expected {spec.columns} column(s) (stride = rows x "
                                 f"{spec.columns} = {rows * spec.columns}), got {cols}", name)  # fmt: skip
            cols = spec.columns
        else:
            want = dims.get(spec.columns)
            if want is not None and cols is not None and cols != want:
                raise CodecError("wrong_length", topic, f"expected {spec.columns} = {want} columns, got {cols}", name)
            if cols is None:
                cols = want
            if cols is not None:
                seen_c = col_symbols.setdefault(spec.columns, (name, cols))
                if seen_c[1] != cols:
                    raise CodecError("wrong_length", topic, f"expected {seen_c[1]} columns ({spec.columns}, as "
                                     f"segment '{seen_c[0]}'), got {cols}", name)  # fmt: skip
        columns.append(cols)
    for symbol, field in schema.rows_sum.items():
        if symbol in row_symbols and field in fields:
            total = sum(fields[field])
            seg, rows = row_symbols[symbol]
            if rows != total:
                raise CodecError("wrong_length", topic, f"expected sum({field}) = {total} rows ({symbol}), got "
                                 f"{rows}", seg)  # fmt: skip
    for i, cols in enumerate(columns):
        if cols is None:  # zero rows and a width nobody told: record as an empty width
            columns[i] = 0
    return columns


def message_size(msg: Any) -> int:
    """A String's length in bytes, or a Float32MultiArray's: its labels' and 4 bytes per float (no decoding)."""
    if isinstance(msg, String):
        return len(msg.data.encode("utf-8", "surrogatepass")) if isinstance(msg.data, str) else 0
    if isinstance(msg, Float32MultiArray):
        return sum(len(d.label) for d in msg.layout.dim) + 4 * len(msg.data)
    return 0


def check_size(schema: Schema, msg: Any) -> None:
    """CodecError('oversized') when ``msg`` is larger than the schema's ``max_bytes``: checked first, so an
    oversized message costs no parsing (and, in the nodes, no signature check)."""
    if schema.max_bytes is not None:
        n = message_size(msg)
        if n > schema.max_bytes:
            raise CodecError("oversized", schema.relative_name, f"{n} bytes, more than the {schema.max_bytes} allowed")


def _require(schema: Schema, encoding: str, func: str) -> None:
    if schema.encoding != encoding:
        raise TypeError(f"{func}() does not handle {schema.name} ({schema.encoding} encoding)")


def encode(schema: Schema, header: dict, segments: Mapping[str, np.ndarray] | None = None,
           dims: Mapping[str, int] | None = None):  # fmt: skip
    """Build the message of ``schema`` from its header fields and data segments, checking both.

    For a ``json_string`` schema this is :func:`encode_json` (``segments`` must be None). Segments are
    arrays of shape (rows, columns); a 1-D array is taken as one row when the schema fixes rows at 1
    (``params``) and as one column when it fixes columns at 1 (``rew``, ``done``). Data is sent as float32.
    """
    if schema.is_json and not segments:
        return encode_json(schema, header)
    _require(schema, "multiarray_json_header", "encode")
    topic = schema.relative_name
    dims = _check_dims(dims)
    fields, label = _checked_text(schema, header, separators=(",", ":"))
    if segments is None:
        segments = {}
    names = list(schema.segments)
    for name in segments:
        if name not in schema.segments:
            raise CodecError("wrong_layout", topic, f"unknown segment (expected: {', '.join(names)})", name)
    arrays, shapes = [], []
    for name, spec in schema.segments.items():
        if name not in segments:
            raise CodecError("wrong_layout", topic, "segment is missing", name)
        try:
            with np.errstate(over="ignore"):  # float64 beyond float32's range becomes inf: rejected below
                arr = np.asarray(segments[name], dtype=np.float32)
        except (TypeError, ValueError) as exc:
            raise CodecError("bad_field", topic, f"not numeric data: {exc}", name) from None
        if arr.ndim == 1:
            if spec.rows == 1:
                arr = arr.reshape(1, -1)
            elif spec.columns == 1:
                arr = arr.reshape(-1, 1)
            else:
                raise CodecError("wrong_layout", topic, f"expected a 2-D array (rows, {spec.columns}), got 1-D", name)
        elif arr.ndim != 2:
            raise CodecError("wrong_layout", topic, f"expected a 2-D array (rows, columns), got {arr.shape}", name)
        arrays.append(arr)
        shapes.append((name, arr.shape[0], arr.shape[1] if arr.shape[0] else None))
    _check_shapes(schema, shapes, fields, dims)
    flat = np.concatenate([a.ravel() for a in arrays]) if arrays else np.empty(0, np.float32)
    if not np.isfinite(flat).all():
        bad = next(n for n, a in zip(names, arrays) if not np.isfinite(a).all())
        raise CodecError("not_finite", topic, "NaN or inf in the data (after conversion to float32)", bad)
    total = int(flat.size)
    msg = Float32MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=total, stride=total)] + [
        MultiArrayDimension(label=name, size=int(a.shape[0]), stride=int(a.size)) for name, a in zip(names, arrays)
    ]
    msg.layout.data_offset = 0
    msg.data = array.array("f", flat.tobytes())
    check_size(schema, msg)
    return msg


def decode(schema: Schema, msg: Any, dims: Mapping[str, int] | None = None) -> tuple[dict, dict[str, np.ndarray]]:
    """(header fields, segments) of a message of ``schema``, or :class:`CodecError`.

    Segments are float32 arrays of shape (rows, columns), views into ``msg.data`` (no copy). ``dims``
    (``obs_dim``, ``act_dim``, ``n_params``) checks the symbolic widths; without it only the consistency of
    the layout is checked. For a ``json_string`` schema this returns (:func:`decode_json`, {}).
    """
    if schema.is_json:
        return decode_json(schema, msg), {}
    _require(schema, "multiarray_json_header", "decode")
    topic = schema.relative_name
    dims = _check_dims(dims)
    if not isinstance(msg, Float32MultiArray):
        raise CodecError("wrong_type", topic, f"expected std_msgs/msg/Float32MultiArray, got {type(msg).__name__}")
    check_size(schema, msg)
    layout = msg.layout
    dim = layout.dim
    if not dim:
        raise CodecError("bad_header", topic, "layout.dim is empty: no dim[0] JSON header")
    fields = _parse_object(schema, dim[0].label, "layout.dim[0].label")
    data = msg.data
    data = np.frombuffer(data, np.float32) if isinstance(data, array.array) else np.asarray(data, np.float32)
    total = int(data.size)
    names = [d.label for d in dim[1:]]
    if names != list(schema.segments):
        raise CodecError("wrong_layout", topic, f"expected segments {list(schema.segments)} in layout.dim[1:], "
                         f"got {names}")  # fmt: skip
    if layout.data_offset != 0:
        raise CodecError("wrong_layout", topic, f"expected layout.data_offset 0, got {layout.data_offset}")
    if dim[0].size != dim[0].stride:
        raise CodecError("wrong_layout", topic, f"dim[0].size {dim[0].size} != dim[0].stride {dim[0].stride}")
    if dim[0].size != total:
        raise CodecError("wrong_length", topic, f"dim[0] announces {dim[0].size} floats, data holds {total}")
    strides = [int(d.stride) for d in dim[1:]]
    if sum(strides) != total:
        raise CodecError("wrong_layout", topic, f"segment strides {strides} add up to {sum(strides)}, not the "
                         f"{total} floats of the message")  # fmt: skip
    shapes = []
    for d in dim[1:]:
        rows, stride = int(d.size), int(d.stride)
        if rows == 0:
            if stride != 0:
                raise CodecError("wrong_layout", topic, f"0 rows but stride {stride}", d.label)
            shapes.append((d.label, 0, None))
        elif stride % rows:
            raise CodecError("wrong_layout", topic, f"stride {stride} is not a multiple of its {rows} rows", d.label)
        else:
            shapes.append((d.label, rows, stride // rows))
    columns = _check_shapes(schema, shapes, fields, dims)
    if not np.isfinite(data).all():
        raise CodecError("not_finite", topic, "NaN or inf in the data")
    out: dict[str, np.ndarray] = {}
    offset = 0
    for (name, rows, _), stride, cols in zip(shapes, strides, columns):
        out[name] = data[offset:offset + stride].reshape(rows, cols)
        offset += stride
    return fields, out


# ------------------------------------------------------------------------------------------ JSON strings


def encode_json(schema: Schema, fields: dict) -> String:
    """A ``std_msgs/msg/String`` holding ``{"schema": ..., "v": ..., **fields}``, after checking them."""
    _require(schema, "json_string", "encode_json")
    _, text = _checked_text(schema, fields)
    msg = String(data=text)
    check_size(schema, msg)
    return msg


def decode_json(schema: Schema, msg: Any) -> dict:
    """The fields of a ``std_msgs/msg/String`` of ``schema`` (without ``schema``/``v``), or :class:`CodecError`."""
    _require(schema, "json_string", "decode_json")
    if not isinstance(msg, String):
        raise CodecError("wrong_type", schema.relative_name, f"expected std_msgs/msg/String, got {type(msg).__name__}")
    check_size(schema, msg)
    return _parse_object(schema, msg.data, "the JSON string")


# --------------------------------------------------------------------------------------- for the callers


def check_fresh(header: Mapping[str, Any], current_generation: int, *, topic: str = "", field: str = "generation",
                exact: bool = False) -> None:  # fmt: skip
    """Raise ``CodecError('stale')`` if ``header[field]`` is older than ``current_generation``.

    With ``exact=True`` any other generation (older or newer) is stale.
    """
    if field not in header:
        raise CodecError("missing_field", topic or "?", "no generation to check freshness", field)
    generation = header[field]
    if generation < current_generation or (exact and generation != current_generation):
        raise CodecError("stale", topic or "?", f"generation {generation}, the current one is {current_generation}",
                         field)  # fmt: skip


STATUS_PREFIX = "serl_ros: "  # every DiagnosticStatus a serl_ros node sends is named "serl_ros: <ns>/<node>..."


def status_name(namespace: str, node: str) -> str:
    """The name of a node's heartbeat on /diagnostics: ``serl_ros: /serl/learner``. A diagnostic_aggregator
    analyzer groups a run's statuses with ``startswith: ['serl_ros: /serl/']`` (or all serl_ros runs with
    ``['serl_ros']``); the coordinator's view of a node is ``serl_ros: /serl/coordinator/supervision/<node>``."""
    return f"{STATUS_PREFIX}{namespace.rstrip('/')}/{node}"


def status_node(name: str, namespace: str) -> str:
    """The node a status of run `namespace` is about: ``learner`` for its heartbeat, ``coordinator/supervision/
    learner`` for the coordinator's view of it, "" for any other name (another run's, another package's)."""
    head = status_name(namespace, "")
    return name[len(head):] if name.startswith(head) else ""


def heartbeat_key(schema: Schema, key: str) -> HeartbeatKey | None:
    """The declared heartbeat key `key` is an instance of (exact names first), or None."""
    hb = schema.heartbeat.get(key)
    if hb is not None:
        return hb
    return next((h for h in schema.heartbeat.values() if "<" in h.name and h.pattern.match(key)), None)


def read_heartbeat(schema: Schema, status: Any) -> dict[str, Any]:
    """A heartbeat's key/values (a diagnostic_msgs/msg/DiagnosticStatus), each parsed to the type the schema
    declares and checked against its JSON Schema (`heartbeat:`). A key the schema does not declare, or a value
    that does not parse or does not fit, raises CodecError (``bad_field``, naming the key), so that a node acts
    only on values of the contract (msg_schemas/diagnostics.yaml)."""
    topic = schema.relative_name
    out: dict[str, Any] = {}
    for kv in status.values:
        key, text = str(kv.key), str(kv.value)
        hb = heartbeat_key(schema, key)
        if hb is None:
            raise CodecError("bad_field", topic, f"heartbeat key {key!r} is not declared in {Path(schema.path).name}", key)
        types = json_types(hb.spec)
        value: Any = text
        try:
            if "integer" in types:
                value = int(text)
            elif "number" in types:
                value = float(text)
        except ValueError:
            raise CodecError("bad_field", topic, f"expected {'an int' if 'integer' in types else 'a number'}, got "
                             f"{text!r}", key) from None  # fmt: skip
        if isinstance(value, float) and not math.isfinite(value):
            raise CodecError("not_finite", topic, f"expected a finite number, got {text!r}", key)
        out[key] = value
    try:
        schema.validate_heartbeat(out)  # type: ignore[misc]
    except fastjsonschema.JsonSchemaValueException as err:
        raise _field_error(schema, err) from None
    return out


class DropCounter:
    """Counts dropped messages per (topic, reason), for the drop's log line and the node's diagnostics.

    ::

        try:
            header, seg = codec.decode(schema, msg, dims)
        except codec.CodecError as err:
            self.get_logger().warning(self.drops.record(topic, err))
            return
    """

    def __init__(self) -> None:
        self._counts: dict[tuple[str, str], int] = {}
        self._lock = threading.Lock()
        self.last: tuple[str, str] = ("", "")  # (topic, reason) of the latest drop

    def record(self, topic: str, err: BaseException) -> str:
        """Count one drop on ``topic`` and return its log line."""
        reason = err.reason if isinstance(err, CodecError) else type(err).__name__
        with self._lock:
            key = (topic, reason)
            self._counts[key] = n = self._counts.get(key, 0) + 1
            self.last = key
            total = sum(self._counts.values())
        return f"dropped a message on {topic}: {err} (drop {n} for {reason} there, {total} in all)"

    def count(self, topic: str | None = None, reason: str | None = None) -> int:
        """Drops so far, optionally only on ``topic`` and/or for ``reason``."""
        with self._lock:
            return sum(n for (t, r), n in self._counts.items()
                       if (topic is None or t == topic) and (reason is None or r == reason))  # fmt: skip

    @property
    def total(self) -> int:
        return self.count()

    def as_dict(self) -> dict[str, int]:
        """``{"drops": total, "drops <topic> <reason>": n, ...}`` (sorted), for diagnostics key/values."""
        with self._lock:
            items = sorted(self._counts.items())
        out = {"drops": sum(n for _, n in items)}
        out.update({f"drops {topic} {reason}": n for (topic, reason), n in items})
        return out

    def key_values(self) -> list[KeyValue]:
        """:meth:`as_dict` as ``diagnostic_msgs/msg/KeyValue`` entries for a DiagnosticStatus."""
        return [KeyValue(key=k, value=str(v)) for k, v in self.as_dict().items()]
