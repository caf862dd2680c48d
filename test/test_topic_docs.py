"""docs/topics.md is generated from msg_schemas/ by scripts/gen_topic_docs.py and must be up to date."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
SCRIPT = REPO_ROOT / "scripts" / "gen_topic_docs.py"
DOCS = REPO_ROOT / "docs" / "topics.md"


@pytest.fixture(scope="module")
def gen():
    spec = importlib.util.spec_from_file_location("gen_topic_docs", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def schemas():
    from serl_ros.codec import load_schemas

    return load_schemas(REPO_ROOT / "msg_schemas")


def test_topics_md_is_up_to_date(gen, schemas):
    expected = gen.render(schemas)
    current = DOCS.read_text(encoding="utf-8") if DOCS.is_file() else ""
    assert current == expected, (
        "docs/topics.md is out of date with msg_schemas/: run `.venv/bin/python scripts/gen_topic_docs.py` "
        "and commit the result"
    )


def test_docs_cover_every_schema_field_and_segment(gen, schemas):
    text = gen.render(schemas)
    for schema in schemas.values():
        assert f"schema `{schema.name}` v{schema.version}" in text
        example = f"{schema.subscribers[0]}_1" if schema.private else None  # a private topic: one worker's
        assert f"`{schema.full_name(node=example)}`" in text
        for name in schema.fields:
            assert f"`{name}`" in text, (schema.name, name)
        for name in schema.segments:
            assert f"`{name}`" in text, (schema.name, name)
    assert "| `~/jobs` | `std_msgs/msg/Float32MultiArray` |" in text
    assert "| `pause` | `std_srvs/srv/Trigger` | `coordinator` |" in text


def test_render_does_not_depend_on_load_order(gen, schemas):
    assert gen.render(schemas) == gen.render(dict(reversed(list(schemas.items()))))


def test_script_check_mode(tmp_path: Path):
    stale = tmp_path / "topics.md"
    stale.write_text("old\n")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--check", "--output", str(stale)],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 1 and "gen_topic_docs.py" in proc.stderr
    proc = subprocess.run([sys.executable, str(SCRIPT), "--output", str(stale)], capture_output=True, text=True,
                          timeout=60)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert stale.read_text() == DOCS.read_text()
