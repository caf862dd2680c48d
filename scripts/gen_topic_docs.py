#!/usr/bin/env python3
"""Write docs/topics.md from the schema files in msg_schemas/ (the contracts are never written twice).

    .venv/bin/python scripts/gen_topic_docs.py            # regenerate docs/topics.md
    .venv/bin/python scripts/gen_topic_docs.py --check    # exit 1 if docs/topics.md is out of date

test/test_topic_docs.py regenerates the page in memory and fails when the file differs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Mapping

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path[:1]:
    sys.path.insert(0, str(REPO_ROOT))

from serl_ros.codec import DEFAULT_NAMESPACE, Schema, json_types, load_schemas  # noqa: E402

SCHEMA_DIR = REPO_ROOT / "msg_schemas"
OUTPUT = REPO_ROOT / "docs" / "topics.md"
COMMAND = ".venv/bin/python scripts/gen_topic_docs.py"


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ").strip()


def _table(header: list[str], rows: list[list[object]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return lines


def _qos(schema: Schema) -> str:
    q = schema.qos
    history = "KEEP_ALL" if q.history == "keep_all" else f"KEEP_LAST {q.depth}"
    return f"{q.reliability.upper()}, {history}, {q.durability.upper()}"


def _type_text(spec) -> str:
    """A JSON Schema's type in a few words: ``integer``, ``array of number``, ``object of string``."""
    types = [t for t in json_types(spec) if t != "null"]
    if not types and "enum" in spec:
        values = [v for v in spec["enum"] if v is not None]
        types = sorted({"string" if isinstance(v, str) else "integer" if isinstance(v, int) else "number"
                        for v in values})  # fmt: skip
    text = " or ".join(types)
    if "array" in types and "items" in spec:
        text = f"array of {_type_text(spec['items'])}"
    elif "object" in types and isinstance(spec.get("additionalProperties"), Mapping):
        text = f"object of {_type_text(spec['additionalProperties'])}"
    return text


def _bounds(spec) -> list[str]:
    parts = []
    if "enum" in spec:
        parts.append("one of " + ", ".join(str(v) for v in spec["enum"] if v is not None))
    lo, hi = spec.get("minimum"), spec.get("maximum")
    if lo is not None and hi is not None:
        parts.append(f"{lo} .. {hi}")
    elif lo is not None:
        parts.append(f">= {lo}")
    elif hi is not None:
        parts.append(f"<= {hi}")
    if spec.get("minLength") is not None:
        parts.append("non-empty" if spec["minLength"] == 1 else f"at least {spec['minLength']} characters")
    if spec.get("maxLength") is not None:
        parts.append(f"<= {spec['maxLength']} characters")
    if spec.get("pattern") is not None:
        parts.append(f"matches `{spec['pattern']}`")
    return parts


def _constraint_text(spec, required: bool = True) -> str:
    """The constraints in words, e.g. ``>= 0``, ``one of a, b``, ``or null`` (the docs' column)."""
    text = ", ".join(_bounds(spec))
    inner = spec.get("items") if "array" in json_types(spec) else spec.get("additionalProperties")
    if isinstance(inner, Mapping) and "properties" not in inner and _bounds(inner) and not inner.get("description"):
        each = "each item " if "array" in json_types(spec) else "each value "
        text = ", ".join(filter(None, [text, each + ", ".join(_bounds(inner))]))
    counts = []
    if spec.get("minItems") is not None:
        counts.append(f">= {spec['minItems']} items")
    if spec.get("maxItems") is not None:
        counts.append(f"<= {spec['maxItems']} items")
    if spec.get("maxProperties") is not None:
        counts.append(f"<= {spec['maxProperties']} keys")
    if "null" in json_types(spec) or None in spec.get("enum", ()):
        counts.append("or null")
    return "; ".join(filter(None, [text, ", ".join(counts), "" if required else "optional"]))


def _field_rows(fields, required, prefix: str = "") -> list[list[object]]:
    rows: list[list[object]] = []
    for name, spec in fields.items():
        rows.append([f"`{prefix}{name}`", _type_text(spec), _constraint_text(spec, name in required),
                     spec.get("units", ""), spec.get("description", "")])  # fmt: skip
        items, values = spec.get("items"), spec.get("additionalProperties")
        if isinstance(items, Mapping) and "properties" in items:
            rows += _field_rows(items["properties"], set(items.get("required", ())), f"{prefix}{name}[].")
        if isinstance(values, Mapping) and values.get("description"):
            rows.append([f"`{prefix}{name}.<key>`", _type_text(values), _constraint_text(values), values.get("units", ""),
                         values["description"]])
    return rows


def _names(items) -> str:
    return ", ".join(f"`{n}`" for n in items)


def render(schemas: dict[str, Schema]) -> str:
    """The whole docs/topics.md page for ``schemas``."""
    ordered = [schemas[name] for name in sorted(schemas)]
    topics = [s for s in ordered if s.kind == "topic"]
    services = [s for s in ordered if s.kind == "service"]
    out = [
        "# Topics and services",
        "",
        f"<!-- Generated from msg_schemas/*.yaml by scripts/gen_topic_docs.py: do not edit by hand; run `{COMMAND}` "
        "after changing a schema. -->",
        "",
        f"Names are resolved under the run's namespace (default `{DEFAULT_NAMESPACE}`: `rollouts` is "
        f"`{DEFAULT_NAMESPACE}/rollouts`) unless they start with `/`; a name starting with `~/` is private to "
        f"each node that subscribes (`~/jobs` of `rollout_worker_1` is `{DEFAULT_NAMESPACE}/rollout_worker_1/jobs`). "
        "The schema format (JSON Schema for what a message's JSON holds) and the wire encodings "
        "(`multiarray_json_header`, `json_string`, `native`) are described in `msg_schemas/README.md`; "
        "`serl_ros/codec.py` encodes and checks every message against its schema.",
        "",
        "## Topics",
        "",
        *_table(
            ["topic", "type", "encoding", "QoS", "publishers", "subscribers"],
            [[f"`{s.topic}`", f"`{s.type}`", s.encoding, _qos(s), _names(s.publishers), _names(s.subscribers)]
             for s in topics],
        ),  # fmt: skip
        "",
        "## Services",
        "",
        *_table(
            ["service", "type", "server", "clients", "what"],
            [[f"`{s.service}`", f"`{s.type}`", f"`{s.server}`", _names(s.clients), s.description] for s in services],
        ),
    ]
    for s in topics + services:
        name = s.topic if s.kind == "topic" else s.service
        out += ["", f"## `{name}` ({s.kind}, schema `{s.name}` v{s.version})", "", s.description, ""]
        out.append(f"- type: `{s.type}`, encoding: {s.encoding}, file: `msg_schemas/{s.name}.yaml`")
        if s.private:
            role = s.subscribers[0]
            out.append(f"- name: `{s.full_name(DEFAULT_NAMESPACE, role + '_1')}` for the node `{role}_1` (private: "
                       f"each `{role}` node has its own, `<namespace>/<node name>/{s.relative_name[2:]}`)")
        else:
            where = "absolute" if s.relative_name.startswith("/") else "under the default namespace"
            out.append(f"- name: `{s.full_name(DEFAULT_NAMESPACE)}` ({where})")
        out.append(f"- QoS: {_qos(s)}")
        if s.kind == "topic":
            out.append(f"- publishers: {_names(s.publishers)}; subscribers: {_names(s.subscribers)}")
        else:
            out.append(f"- server: `{s.server}`; clients: {_names(s.clients)}")
        if s.fields:
            title = {
                "multiarray_json_header": "Header fields (JSON in `layout.dim[0].label`)",
                "json_string": "Fields (the JSON object in `data`)",
            }.get(s.encoding, "Content of the ROS type (documentation only; not encoded by the codec)")
            out += ["", f"{title}:", ""]
            out += _table(["field", "type", "constraints", "units", "description"], _field_rows(s.fields, s.required))
            if s.encoding != "native":
                out += ["", f"Beside them the envelope: `schema` = `\"{s.name}\"`, `v` = {s.version}, and `run`, `mac` "
                            "when the run is signed (nodes/auth.py). The JSON Schema of the whole object is `message` in "
                            f"`msg_schemas/{s.name}.yaml`."]
        if s.segments:
            out += ["", "Segments (`layout.dim[1:]`, in this order; float32, row-major):", ""]
            out += _table(["segment", "rows", "columns", "units", "description"],
                          [[f"`{g.name}`", g.rows, g.columns, g.units or "", g.description]
                           for g in s.segments.values()])  # fmt: skip
        if s.heartbeat:
            out += ["", "Heartbeat key/values (each node's own DiagnosticStatus; read through `codec.read_heartbeat`: "
                        "an undeclared key or a value not of its type drops the heartbeat):", ""]
            out += _table(["key", "type", "constraints", "units", "sent by", "acted on by", "description"],
                          [[f"`{k.name}`", _type_text(k.spec), _constraint_text(k.spec), k.spec.get("units", ""),
                            _names(k.sent_by), _names(k.read_by) or "(people, tools)", k.spec.get("description", "")]
                           for k in s.heartbeat.values()])  # fmt: skip
        checks = [f"- equal lengths: {_names(group)}" for group in s.same_length]
        checks += [f"- rows `{symbol}` = sum of `{field}`" for symbol, field in s.rows_sum.items()]
        if checks:
            out += ["", "Consistency checks:", "", *checks]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check that the output is up to date")
    parser.add_argument("--schemas", type=Path, default=SCHEMA_DIR, help="schema folder (default: msg_schemas/)")
    parser.add_argument("--output", type=Path, default=OUTPUT, help="the page to write (default: docs/topics.md)")
    args = parser.parse_args(argv)
    text = render(load_schemas(args.schemas))
    if args.check:
        current = args.output.read_text(encoding="utf-8") if args.output.is_file() else None
        if current != text:
            print(f"{args.output} is out of date with {args.schemas}: run `{COMMAND}`", file=sys.stderr)
            return 1
        print(f"{args.output} is up to date")
        return 0
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text, encoding="utf-8")
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
