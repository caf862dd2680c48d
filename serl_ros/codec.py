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
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np
import yaml
from diagnostic_msgs.msg import KeyValue
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, String

__all__ = [
    "DEFAULT_NAMESPACE",
    "REASONS",
    "FIELD_TYPES",
    "ENCODINGS",
    "COLUMN_SYMBOLS",
    "CodecError",
    "SchemaError",
    "QoSSpec",
    "FieldSpec",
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
FIELD_TYPES = ("str", "int", "float", "bool", "list[str]", "list[float]", "list[int]", "list[bool]",
               "list[dict]", "dict")  # fmt: skip
ENCODINGS = ("multiarray_json_header", "json_string", "native")
#: Symbolic segment widths a decoder can check with ``dims``.
COLUMN_SYMBOLS = ("obs_dim", "act_dim", "n_params")
KINDS = ("topic", "service")
RESERVED_KEYS = ("schema", "v", "run", "mac")  # the envelope: schema and version here, the run signature (nodes/auth.py)

_MULTIARRAY_TYPE = "std_msgs/msg/Float32MultiArray"
_STRING_TYPE = "std_msgs/msg/String"
_DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
_HB_KEY = re.compile(r"^[a-z_]+( (<[a-z_]+>|[a-z_]+))*$")
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_REL_NAME = re.compile(r"^[a-z][a-z0-9_]*(/[a-z][a-z0-9_]*)*$")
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


@dataclass(frozen=True)
class QoSSpec:
    reliability: str  # reliable | best_effort
    history: str  # keep_all | keep_last
    depth: int | None  # None with keep_all
    durability: str  # volatile | transient_local


@dataclass(frozen=True, eq=False)
class FieldSpec:
    """One header / JSON field. ``min``/``max``/``enum``/``min_length`` apply to list elements for lists."""

    name: str
    type: str
    description: str
    units: str | None = None
    optional: bool = False
    nullable: bool = False
    min: float | None = None
    max: float | None = None
    enum: tuple | None = None
    min_length: int | None = None
    max_length: int | None = None  # str (and list[str] items): the longest string accepted
    min_items: int | None = None
    max_items: int | None = None  # lists: items; dict: keys
    items: Mapping[str, "FieldSpec"] | None = None  # list[dict]: the fields of each element
    values: "FieldSpec | None" = None  # dict: the spec of every value (keys are free)

    @property
    def element_type(self) -> str | None:
        """``float`` for ``list[float]``, None for scalars and ``dict``."""
        return self.type[5:-1] if self.type.startswith("list[") else None

    def constraint_text(self) -> str:
        """The constraints in words, e.g. ``>= 0``, ``one of a, b``, ``or null`` (for the docs)."""
        parts = []
        if self.enum is not None:
            parts.append("one of " + ", ".join(v if isinstance(v, str) else json.dumps(v) for v in self.enum))
        if self.min is not None and self.max is not None:
            parts.append(f"{self.min} .. {self.max}")
        elif self.min is not None:
            parts.append(f">= {self.min}")
        elif self.max is not None:
            parts.append(f"<= {self.max}")
        if self.min_length is not None:
            parts.append("non-empty" if self.min_length == 1 else f"at least {self.min_length} characters")
        if self.max_length is not None:
            parts.append(f"<= {self.max_length} characters")
        text = ", ".join(parts)
        if text and self.element_type is not None:
            text = f"each item {text}"
        counts = []
        if self.min_items is not None:
            counts.append(f">= {self.min_items} items")
        if self.max_items is not None:
            counts.append(f"<= {self.max_items} {'keys' if self.type == 'dict' else 'items'}")
        if self.nullable:
            counts.append("or null")
        return "; ".join(filter(None, [text, ", ".join(counts)]))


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
    """One key of a heartbeat's key/values (msg_schemas/diagnostics.yaml, `heartbeat:`): its value's spec,
    the roles that send it and the nodes that act on it. A `<word>` in the name matches one word of the key."""

    name: str
    spec: FieldSpec
    sent_by: tuple[str, ...]
    read_by: tuple[str, ...]
    pattern: "re.Pattern[str]"


@dataclass(frozen=True, eq=False)
class Schema:
    """One topic or service contract, parsed and checked from ``msg_schemas/<name>.yaml``."""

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
    fields: Mapping[str, FieldSpec]
    segments: Mapping[str, SegmentSpec]
    same_length: tuple[tuple[str, ...], ...] = ()  # groups of list fields of equal length
    rows_sum: Mapping[str, str] = dc_field(default_factory=lambda: MappingProxyType({}))  # symbol -> list[int] field
    path: str = ""
    max_bytes: int | None = None  # the largest message accepted (JSON text, or label + 4 bytes per float)
    heartbeat: Mapping[str, HeartbeatKey] = dc_field(default_factory=lambda: MappingProxyType({}))  # /diagnostics only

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


# ------------------------------------------------------------------------------------ schema file parser

_TOP_KEYS_COMMON = {"name", "kind", "type", "version", "encoding", "qos", "description", "fields"}
_TOP_KEYS_TOPIC = _TOP_KEYS_COMMON | {"topic", "publishers", "subscribers", "segments", "constraints", "max_bytes",
                                      "heartbeat"}
_TOP_KEYS_SERVICE = _TOP_KEYS_COMMON | {"service", "server", "clients"}
_FIELD_KEYS = {"type", "description", "units", "optional", "nullable", "min", "max", "enum", "min_length",
               "max_length", "min_items", "max_items", "items", "values"}  # fmt: skip
_SEGMENT_KEYS = {"rows", "columns", "units", "description", "max_rows"}
_QOS_KEYS = {"reliability", "history", "depth", "durability"}


class _Parser:
    def __init__(self, path: Path):
        self.path = path
        self.limits = True  # encoded schemas declare their sizes; native ones only document a ROS type

    def fail(self, key: str, problem: str) -> SchemaError:
        return SchemaError(self.path, key, problem)

    def mapping(self, value: Any, key: str) -> dict:
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a mapping, got {type(value).__name__}")
        return value

    def keys(self, d: dict, key: str, allowed: set[str], required: set[str]) -> None:
        for k in d:
            if not isinstance(k, str):
                raise self.fail(key or "(top level)", f"keys must be strings, got {k!r}")
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise self.fail(f"{key}.{unknown[0]}" if key else unknown[0],
                            f"unknown key (allowed: {', '.join(sorted(allowed))})")  # fmt: skip
        missing = sorted(required - set(d))
        if missing:
            raise self.fail(f"{key}.{missing[0]}" if key else missing[0], "required key is missing")

    def string(self, value: Any, key: str, allow_empty: bool = False) -> str:
        if not isinstance(value, str) or (not allow_empty and not value.strip()):
            raise self.fail(key, f"expected a non-empty string, got {value!r}")
        return value.strip()

    def names(self, value: Any, key: str) -> tuple[str, ...]:
        if not isinstance(value, list) or not value:
            raise self.fail(key, f"expected a non-empty list of node names, got {value!r}")
        return tuple(self.string(v, f"{key}[{i}]") for i, v in enumerate(value))

    def integer(self, value: Any, key: str, minimum: int | None = None) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or (minimum is not None and value < minimum):
            bound = f" >= {minimum}" if minimum is not None else ""
            raise self.fail(key, f"expected an integer{bound}, got {value!r}")
        return value

    def boolean(self, value: Any, key: str) -> bool:
        if not isinstance(value, bool):
            raise self.fail(key, f"expected true or false, got {value!r}")
        return value

    def qos(self, value: Any, key: str = "qos") -> QoSSpec:
        d = self.mapping(value, key)
        self.keys(d, key, _QOS_KEYS, _QOS_KEYS)
        choices = {"reliability": ("reliable", "best_effort"), "history": ("keep_all", "keep_last"),
                   "durability": ("volatile", "transient_local")}  # fmt: skip
        for k, allowed in choices.items():
            if d[k] not in allowed:
                raise self.fail(f"{key}.{k}", f"{d[k]!r} is not one of {', '.join(allowed)}")
        depth = d["depth"]
        if d["history"] == "keep_last":
            depth = self.integer(depth, f"{key}.depth", 1)
        elif depth is not None:
            raise self.fail(f"{key}.depth", "must be null with history keep_all (it keeps everything)")
        return QoSSpec(d["reliability"], d["history"], depth, d["durability"])

    def field(self, name: Any, value: Any, key: str) -> FieldSpec:
        if not isinstance(name, str) or not _IDENT.match(name):
            raise self.fail(key, f"field name {name!r} is not an identifier")
        if name in RESERVED_KEYS:
            raise self.fail(key, f"field name {name!r} is reserved for the header's schema name and version")
        d = self.mapping(value, key)
        self.keys(d, key, _FIELD_KEYS, {"type", "description"})
        ftype = d["type"]
        if ftype not in FIELD_TYPES:
            raise self.fail(f"{key}.type", f"{ftype!r} is not one of {', '.join(FIELD_TYPES)}")
        elem = ftype[5:-1] if ftype.startswith("list[") else ftype
        numeric = elem in ("int", "float")

        def number(k: str) -> float | int | None:
            v = d.get(k)
            if v is None:
                return None
            if not numeric:
                raise self.fail(f"{key}.{k}", f"only int and float fields (or lists of them) take {k}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self.fail(f"{key}.{k}", f"expected a finite number, got {v!r}")
            if elem == "int" and not isinstance(v, int):
                raise self.fail(f"{key}.{k}", f"an int field needs an integer bound, got {v!r}")
            return v

        lo, hi = number("min"), number("max")
        if lo is not None and hi is not None and lo > hi:
            raise self.fail(f"{key}.min", f"min {lo} is above max {hi}")
        enum = d.get("enum")
        if enum is not None:
            if elem not in ("str", "int", "float") or not isinstance(enum, list) or not enum:
                raise self.fail(f"{key}.enum", "expected a non-empty list, on a str, int or float field")
            for i, v in enumerate(enum):
                ok = (isinstance(v, str) if elem == "str" else
                      not isinstance(v, bool) and isinstance(v, int if elem == "int" else (int, float)))  # fmt: skip
                if not ok:
                    raise self.fail(f"{key}.enum[{i}]", f"{v!r} is not a {elem}")
            enum = tuple(enum)
        min_length, max_length = d.get("min_length"), d.get("max_length")
        for k, v in (("min_length", min_length), ("max_length", max_length)):
            if v is not None:
                if elem != "str":
                    raise self.fail(f"{key}.{k}", f"only str fields (or list[str]) take {k}")
                self.integer(v, f"{key}.{k}", 0)
        if self.limits and elem == "str" and max_length is None and d.get("enum") is None:
            raise self.fail(f"{key}.max_length", "required key is missing: every string declares its longest (or an enum)")
        min_items, max_items = d.get("min_items"), d.get("max_items")
        for k, v in (("min_items", min_items), ("max_items", max_items)):
            if v is not None:
                if not ftype.startswith("list[") and not (k == "max_items" and ftype == "dict"):
                    raise self.fail(f"{key}.{k}", "only list fields take " + k + (" (and dict fields max_items)" if k == "max_items" else ""))
                self.integer(v, f"{key}.{k}", 0)
        if self.limits and (ftype.startswith("list[") or ftype == "dict") and max_items is None:
            raise self.fail(f"{key}.max_items", f"required key is missing: every {ftype} declares its most "
                                                f"{'keys' if ftype == 'dict' else 'items'}")
        if min_items is not None and max_items is not None and min_items > max_items:
            raise self.fail(f"{key}.min_items", f"min_items {min_items} is above max_items {max_items}")
        items = None
        if "items" in d:
            if ftype != "list[dict]":
                raise self.fail(f"{key}.items", "only list[dict] fields take items (the fields of each element)")
            items = self.fields(d["items"], f"{key}.items")
        values = None
        if "values" in d:
            if ftype != "dict":
                raise self.fail(f"{key}.values", "only dict fields take values (the spec of every value)")
            values = self.field("value", d["values"], f"{key}.values")
        return FieldSpec(
            name=name,
            type=ftype,
            description=self.string(d["description"], f"{key}.description"),
            units=self.string(d["units"], f"{key}.units") if d.get("units") is not None else None,
            optional=self.boolean(d.get("optional", False), f"{key}.optional"),
            nullable=self.boolean(d.get("nullable", False), f"{key}.nullable"),
            min=lo,
            max=hi,
            enum=enum,
            min_length=min_length,
            max_length=max_length,
            min_items=min_items,
            max_items=max_items,
            items=items,
            values=values,
        )

    def fields(self, value: Any, key: str) -> Mapping[str, FieldSpec]:
        if value is None:
            value = {}
        d = self.mapping(value, key)
        return MappingProxyType({name: self.field(name, spec, f"{key}.{name}") for name, spec in d.items()})

    def heartbeat(self, value: Any, key: str = "heartbeat") -> Mapping[str, HeartbeatKey]:
        d = self.mapping(value, key)
        out = {}
        for name, spec in d.items():
            k = f"{key}.{name}"
            if not isinstance(name, str) or not _HB_KEY.match(name):
                raise self.fail(k, f"key name {name!r} is not words of a-z and _ (a <word> matches any one word)")
            spec = dict(self.mapping(spec, k))
            for who in ("from", "read_by"):
                if who not in spec or not isinstance(spec[who], list):
                    raise self.fail(f"{k}.{who}", "required key is missing: a list of node roles (may be empty for read_by)")
            sent_by = tuple(self.string(v, f"{k}.from") for v in spec.pop("from"))
            read_by = tuple(self.string(v, f"{k}.read_by") for v in spec.pop("read_by"))
            if not sent_by:
                raise self.fail(f"{k}.from", "name the roles that send this key (or any)")
            fs = self.field("value", spec, k)
            if fs.type not in ("str", "int", "float"):
                raise self.fail(f"{k}.type", "a heartbeat value is a str, int or float")
            regex = "^" + " ".join(r"\S+" if w.startswith("<") else re.escape(w) for w in name.split(" ")) + "$"
            out[name] = HeartbeatKey(name, fs, sent_by, read_by, re.compile(regex))
        return MappingProxyType(out)

    def segments(self, value: Any, key: str = "segments") -> Mapping[str, SegmentSpec]:
        d = self.mapping(value, key)
        if not d:
            raise self.fail(key, "a multiarray schema needs at least one segment")
        out = {}
        for name, spec in d.items():
            k = f"{key}.{name}"
            if not isinstance(name, str) or not _IDENT.match(name):
                raise self.fail(k, f"segment name {name!r} is not an identifier")
            s = self.mapping(spec, k)
            self.keys(s, k, _SEGMENT_KEYS, {"rows", "columns", "description"})
            rows, cols = s["rows"], s["columns"]
            if isinstance(rows, str):
                if not _IDENT.match(rows) or rows in COLUMN_SYMBOLS:
                    raise self.fail(f"{k}.rows", f"row symbol {rows!r} must be an identifier other than "
                                    f"{', '.join(COLUMN_SYMBOLS)}")  # fmt: skip
            else:
                self.integer(rows, f"{k}.rows", 0)
            max_rows = s.get("max_rows")
            if isinstance(rows, str):
                if max_rows is None:
                    raise self.fail(f"{k}.max_rows", f"required key is missing: rows {rows!r} is symbolic, declare the most")
                self.integer(max_rows, f"{k}.max_rows", 1)
            elif max_rows is not None:
                raise self.fail(f"{k}.max_rows", "only segments with symbolic rows take max_rows")
            if isinstance(cols, str):
                if cols not in COLUMN_SYMBOLS:
                    raise self.fail(f"{k}.columns", f"{cols!r} is not one of {', '.join(COLUMN_SYMBOLS)} or a count")
            else:
                self.integer(cols, f"{k}.columns", 1)
            units = self.string(s["units"], f"{k}.units") if s.get("units") is not None else None
            out[name] = SegmentSpec(name, rows, cols, units, self.string(s["description"], f"{k}.description"), max_rows)
        return MappingProxyType(out)

    def constraints(self, value: Any, fields: Mapping[str, FieldSpec], segments: Mapping[str, SegmentSpec],
                    key: str = "constraints") -> tuple[tuple[tuple[str, ...], ...], Mapping[str, str]]:  # fmt: skip
        d = self.mapping(value, key)
        self.keys(d, key, {"same_length", "rows_sum"}, set())
        groups = []
        for i, group in enumerate(d.get("same_length") or []):
            k = f"{key}.same_length[{i}]"
            if not isinstance(group, list) or len(group) < 2:
                raise self.fail(k, "expected a list of two or more list fields")
            for name in group:
                if name not in fields or not fields[name].type.startswith("list["):
                    raise self.fail(k, f"{name!r} is not a list field of this schema")
            groups.append(tuple(group))
        rows_sum = {}
        row_symbols = {s.rows for s in segments.values() if isinstance(s.rows, str)}
        for symbol, name in self.mapping(d.get("rows_sum") or {}, f"{key}.rows_sum").items():
            k = f"{key}.rows_sum.{symbol}"
            if symbol not in row_symbols:
                raise self.fail(k, f"{symbol!r} is not the row symbol of any segment")
            if name not in fields or fields[name].type != "list[int]":
                raise self.fail(k, f"{name!r} is not a list[int] field of this schema")
            rows_sum[symbol] = name
        return tuple(groups), MappingProxyType(rows_sum)

    def schema(self, d: Any) -> Schema:
        d = self.mapping(d, "(top level)")
        kind = d.get("kind")
        if kind not in KINDS:
            raise self.fail("kind", f"{kind!r} is not one of {', '.join(KINDS)}")
        if kind == "topic":
            self.keys(d, "", _TOP_KEYS_TOPIC, _TOP_KEYS_COMMON - {"fields"} | {"topic", "publishers", "subscribers"})
        else:
            self.keys(d, "", _TOP_KEYS_SERVICE, _TOP_KEYS_COMMON - {"fields"} | {"service", "server", "clients"})
        name = self.string(d["name"], "name")
        if name != self.path.stem:
            raise self.fail("name", f"{name!r} must equal the file name's stem {self.path.stem!r}")
        if not _IDENT.match(name):
            raise self.fail("name", f"{name!r} is not an identifier")
        rel = self.string(d["topic" if kind == "topic" else "service"], kind if kind == "topic" else "service")
        if not _REL_NAME.match(rel.lstrip("/").removeprefix("~/")) or (rel.startswith("~/") and kind != "topic"):
            raise self.fail(kind, f"{rel!r} is not a valid ROS name (lowercase words joined by _ and /; "
                                  f"a topic may be private to its subscriber: ~/name)")
        if rel.startswith("~/") and (len(d.get("subscribers") or []) != 1 or "any" in (d.get("subscribers") or [])):
            raise self.fail("subscribers", f"a private topic ({rel}) belongs to the nodes of one subscriber role: "
                                           f"name exactly one, not {d.get('subscribers')!r}")
        type_name = self.string(d["type"], "type")
        m = _ROS_TYPE.match(type_name)
        if not m:
            raise self.fail("type", f"{type_name!r} is not a ROS type name like std_msgs/msg/String")
        if (m.group(2) == "srv") != (kind == "service"):
            raise self.fail("type", f"a {kind} needs a {'srv' if kind == 'service' else 'msg'} type, got {type_name!r}")
        version = self.integer(d["version"], "version", 1)
        encoding = d["encoding"]
        if encoding not in ENCODINGS:
            raise self.fail("encoding", f"{encoding!r} is not one of {', '.join(ENCODINGS)}")
        if kind == "service" and encoding != "native":
            raise self.fail("encoding", "services use the native encoding")
        if encoding == "multiarray_json_header" and type_name != _MULTIARRAY_TYPE:
            raise self.fail("type", f"the multiarray_json_header encoding needs {_MULTIARRAY_TYPE}")
        if encoding == "json_string" and type_name != _STRING_TYPE:
            raise self.fail("type", f"the json_string encoding needs {_STRING_TYPE}")
        self.limits = encoding != "native"
        max_bytes = None
        if self.limits:
            if "max_bytes" not in d:
                raise self.fail("max_bytes", "required key is missing: the largest message accepted, in bytes")
            max_bytes = self.integer(d["max_bytes"], "max_bytes", 1)
        elif "max_bytes" in d:
            raise self.fail("max_bytes", "a native schema is not encoded by the codec: no max_bytes")
        fields = self.fields(d.get("fields"), "fields")
        heartbeat = MappingProxyType({})
        if "heartbeat" in d:
            if type_name != _DIAGNOSTICS_TYPE:
                raise self.fail("heartbeat", f"only the {_DIAGNOSTICS_TYPE} topic has heartbeat keys")
            heartbeat = self.heartbeat(d["heartbeat"])
        if encoding == "multiarray_json_header":
            if "segments" not in d:
                raise self.fail("segments", "required key is missing (the multiarray_json_header encoding)")
            segments = self.segments(d["segments"])
        else:
            if d.get("segments"):
                raise self.fail("segments", f"only the multiarray_json_header encoding has segments, not {encoding}")
            segments = MappingProxyType({})
        same_length, rows_sum = self.constraints(d.get("constraints") or {}, fields, segments)
        return Schema(
            name=name,
            kind=kind,
            topic=rel if kind == "topic" else None,
            service=rel if kind == "service" else None,
            type=type_name,
            version=version,
            encoding=encoding,
            qos=self.qos(d["qos"]),
            publishers=self.names(d["publishers"], "publishers") if kind == "topic" else (),
            subscribers=self.names(d["subscribers"], "subscribers") if kind == "topic" else (),
            server=self.string(d["server"], "server") if kind == "service" else None,
            clients=self.names(d["clients"], "clients") if kind == "service" else (),
            description=self.string(d["description"], "description"),
            fields=fields,
            segments=segments,
            same_length=same_length,
            rows_sum=rows_sum,
            path=str(self.path),
            max_bytes=max_bytes,
            heartbeat=heartbeat,
        )


def load_schema(path: Path | str) -> Schema:
    """Parse and check one schema file; :class:`SchemaError` names the file and the offending key."""
    path = Path(path)
    parser = _Parser(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SchemaError(path, "", f"cannot be read: {exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SchemaError(path, "", f"is not valid YAML: {exc}") from None
    return parser.schema(data)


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


def _check_scalar(spec: FieldSpec, elem: str, value: Any, topic: str, where: str) -> Any:
    if value is None:
        raise CodecError("bad_field", topic, "expected a value, got null", where)
    if elem == "str":
        if not isinstance(value, str):
            raise CodecError("bad_field", topic, f"expected a string, got {_describe(value)}", where)
        if spec.min_length is not None and len(value) < spec.min_length:
            need = "a non-empty string" if spec.min_length == 1 else f"at least {spec.min_length} characters"
            raise CodecError("bad_field", topic, f"expected {need}, got {value!r}", where)
        if spec.max_length is not None and len(value) > spec.max_length:
            raise CodecError("oversized", topic, f"expected at most {spec.max_length} characters, got {len(value)}", where)
    elif elem == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise CodecError("bad_field", topic, f"expected an int, got {_describe(value)}", where)
    elif elem == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CodecError("bad_field", topic, f"expected a number, got {_describe(value)}", where)
        value = float(value)
        if not math.isfinite(value):
            raise CodecError("not_finite", topic, f"expected a finite number, got {value!r}", where)
    elif elem == "bool":
        if not isinstance(value, bool):
            raise CodecError("bad_field", topic, f"expected true or false, got {_describe(value)}", where)
    if spec.enum is not None and value not in spec.enum:
        allowed = ", ".join(map(str, spec.enum))
        raise CodecError("bad_field", topic, f"expected one of {allowed}, got {_describe(value)}", where)
    if spec.min is not None and value < spec.min:
        raise CodecError("bad_field", topic, f"expected {elem} >= {spec.min}, got {value!r}", where)
    if spec.max is not None and value > spec.max:
        raise CodecError("bad_field", topic, f"expected {elem} <= {spec.max}, got {value!r}", where)
    return value


def _check_free(value: Any, topic: str, where: str) -> Any:
    """A free-form JSON value (dict fields without ``values``): str keys, finite numbers."""
    if isinstance(value, float) and not math.isfinite(value):
        raise CodecError("not_finite", topic, f"expected a finite number, got {value!r}", where)
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise CodecError("bad_field", topic, f"keys must be strings, got {k!r}", where)
            _check_free(v, topic, f"{where}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            _check_free(v, topic, f"{where}[{i}]")
    elif value is not None and not isinstance(value, (str, int, float, bool)):
        raise CodecError("bad_field", topic, f"not a JSON value: {_describe(value)}", where)
    return value


def _check_value(spec: FieldSpec, value: Any, topic: str, where: str) -> Any:
    if value is None:
        if spec.nullable:
            return None
        raise CodecError("bad_field", topic, f"expected {spec.type}, got null", where)
    ftype = spec.type
    if ftype.startswith("list["):
        if not isinstance(value, list):
            raise CodecError("bad_field", topic, f"expected {ftype}, got {_describe(value)}", where)
        n = len(value)
        if spec.min_items is not None and n < spec.min_items:
            raise CodecError("bad_field", topic, f"expected at least {spec.min_items} items, got {n}", where)
        if spec.max_items is not None and n > spec.max_items:
            raise CodecError("oversized", topic, f"expected at most {spec.max_items} items, got {n}", where)
        elem = ftype[5:-1]
        if elem == "dict":
            out = []
            for i, item in enumerate(value):
                if not isinstance(item, dict):
                    raise CodecError("bad_field", topic, f"expected an object, got {_describe(item)}", f"{where}[{i}]")
                out.append(_check_record(spec.items, item, topic, f"{where}[{i}].") if spec.items is not None
                           else _check_free(item, topic, f"{where}[{i}]"))  # fmt: skip
            return out
        return [_check_scalar(spec, elem, v, topic, f"{where}[{i}]") for i, v in enumerate(value)]
    if ftype == "dict":
        if not isinstance(value, dict):
            raise CodecError("bad_field", topic, f"expected an object, got {_describe(value)}", where)
        if spec.max_items is not None and len(value) > spec.max_items:
            raise CodecError("oversized", topic, f"expected at most {spec.max_items} keys, got {len(value)}", where)
        if spec.values is None:
            return _check_free(value, topic, where)
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise CodecError("bad_field", topic, f"keys must be strings, got {k!r}", where)
            out[k] = _check_value(spec.values, v, topic, f"{where}.{k}")
        return out
    return _check_scalar(spec, ftype, value, topic, where)


def _check_record(specs: Mapping[str, FieldSpec], data: dict, topic: str, prefix: str = "") -> dict:
    """``data`` checked against ``specs``: no unknown keys, every required one; returned in schema order."""
    for key in data:
        if key not in specs:
            expected = ", ".join(specs) or "none"
            raise CodecError("bad_field", topic, f"unknown field (expected: {expected})", f"{prefix}{key}")
    out = {}
    for name, spec in specs.items():
        if name not in data:
            if spec.optional:
                continue
            raise CodecError("missing_field", topic, f"required {spec.type} field is missing", f"{prefix}{name}")
        out[name] = _check_value(spec, data[name], topic, f"{prefix}{name}")
    return out


def _check_fields(schema: Schema, data: dict) -> dict:
    topic = schema.relative_name
    out = _check_record(schema.fields, data, topic)
    for group in schema.same_length:
        present = [(name, len(out[name])) for name in group if out.get(name) is not None]
        if len({n for _, n in present}) > 1:
            lengths = ", ".join(f"{name}={n}" for name, n in present)
            raise CodecError("wrong_length", topic, f"lists must have equal lengths, got {lengths}", group[0])
    return out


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
    """The JSON object in ``text`` after checking its ``schema`` and ``v`` keys (which are removed)."""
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
    fields = _check_fields(schema, _to_jsonable(_strip_reserved(schema, header)))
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
    label = json.dumps({"schema": schema.name, "v": schema.version, **fields}, separators=(",", ":"),
                       allow_nan=False)  # fmt: skip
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
    fields = _check_fields(schema, _parse_object(schema, dim[0].label, "layout.dim[0].label"))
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
    checked = _check_fields(schema, _to_jsonable(_strip_reserved(schema, fields)))
    try:
        text = json.dumps({"schema": schema.name, "v": schema.version, **checked}, allow_nan=False)
    except ValueError as exc:  # a non-finite number in free-form content (checked already; belt and braces)
        raise CodecError("not_finite", schema.relative_name, str(exc)) from None
    msg = String(data=text)
    check_size(schema, msg)
    return msg


def decode_json(schema: Schema, msg: Any) -> dict:
    """The fields of a ``std_msgs/msg/String`` of ``schema`` (without ``schema``/``v``), or :class:`CodecError`."""
    _require(schema, "json_string", "decode_json")
    if not isinstance(msg, String):
        raise CodecError("wrong_type", schema.relative_name, f"expected std_msgs/msg/String, got {type(msg).__name__}")
    check_size(schema, msg)
    return _check_fields(schema, _parse_object(schema, msg.data, "the JSON string"))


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
    declares and checked against its range. A key the schema does not declare, or a value that does not parse
    or is out of range, raises CodecError (``bad_field``, naming the key), so that a node acts only on values
    of the contract (msg_schemas/diagnostics.yaml, `heartbeat:`)."""
    topic = schema.relative_name
    out: dict[str, Any] = {}
    for kv in status.values:
        key, text = str(kv.key), str(kv.value)
        hb = heartbeat_key(schema, key)
        if hb is None:
            raise CodecError("bad_field", topic, f"heartbeat key {key!r} is not declared in {Path(schema.path).name}", key)
        elem = hb.spec.type
        value: Any = text
        try:
            if elem == "int":
                value = int(text)
            elif elem == "float":
                value = float(text)
        except ValueError:
            raise CodecError("bad_field", topic, f"expected {'an int' if elem == 'int' else 'a number'}, got {text!r}", key) from None
        out[key] = _check_scalar(hb.spec, elem, value, topic, key)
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
