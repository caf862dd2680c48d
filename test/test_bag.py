"""`record`: a run as a rosbag2 bag (MCAP), read back with rosbags (serl_ros/bag.py): the topics, their types
and counts, and one decoded message of each; the node system's bag holds what serl-train's does; and Foxglove's
own readers (`mcap`, `mcap-ros2-support`) decode every message of it the same."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from nodesys import params_text  # noqa: E402
from serl_ros.bag import read_bag  # noqa: E402
from serl_ros.core.metrics import METRIC_COLUMNS, TIMING_COLUMNS  # noqa: E402
from serl_ros.train import main as train_main  # noqa: E402
from test_node_system import finish, rows, start_system  # noqa: E402

TYPES = {"status": "std_msgs/msg/String", "metrics": "std_msgs/msg/String",
         "rl_actor": "std_msgs/msg/Float32MultiArray", "diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}


def _bags(run: Path) -> list[Path]:
    return sorted((run / "bags").iterdir())


def _foxglove_read(bag: Path) -> dict[str, list]:
    """The bag's .mcap read by Foxglove's own libraries (`mcap`, and `mcap-ros2-support` decoding each message
    with the ros2msg definitions the file carries): no rosbags, no ROS install. {topic: [decoded message]}."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    with open(bag / f"{bag.name}.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr", channel
            assert summary.schemas[channel.schema_id].encoding == "ros2msg", channel
        for _, channel, _, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append(decoded)
    return out


def _same_as_foxglove(bag: Path, ours: dict) -> None:
    """Foxglove's reader finds the same topics and counts as rosbags, and the same JSON in every String."""
    theirs = _foxglove_read(bag)
    assert {t: len(v) for t, v in theirs.items()} == {t: len(v) for t, v in ours.items()}
    for topic, msgs in ours.items():
        if msgs[0][0] == "std_msgs/msg/String":
            assert [m.data for m in theirs[topic]] == [m.data for _, _, m in msgs]
        if msgs[0][0] == "std_msgs/msg/Float32MultiArray":
            assert [m.layout.dim[0].label for m in theirs[topic]] == [m.layout.dim[0].label for _, _, m in msgs]
            np.testing.assert_array_equal(np.asarray(theirs[topic][-1].data, np.float32),
                                          np.asarray(msgs[-1][2].data, np.float32))  # fmt: skip
        if msgs[0][0] == "diagnostic_msgs/msg/DiagnosticArray":
            assert [[st.name for st in m.status] for m in theirs[topic]] == [[st.name for st in m.status]
                                                                             for _, _, m in msgs]  # fmt: skip


def _metrics(bag: dict, ns: str) -> list[dict]:
    """The bag's metrics rows, as JSON (the run's signature fields and the timing columns left out)."""
    out = []
    for msgtype, _, m in bag[f"{ns}/metrics"]:
        assert msgtype == TYPES["metrics"]
        fields = json.loads(m.data)
        assert fields["schema"] == "metrics" and set(fields["row"]) == set(METRIC_COLUMNS)
        out.append({k: v for k, v in fields["row"].items() if k not in TIMING_COLUMNS})
    return out


def _actors(bag: dict, ns: str) -> dict[int, np.ndarray]:
    out = {}
    for msgtype, _, m in bag.get(f"{ns}/rl_actor", []):
        assert msgtype == TYPES["rl_actor"]
        header = json.loads(m.layout.dim[0].label)
        assert header["schema"] == "rl_actor" and [d.label for d in m.layout.dim[1:]] == ["params"]
        out[header["generation"]] = np.asarray(m.data, np.float32)
    return out


@pytest.fixture(scope="module")
def train_bag(tmp_path_factory):
    """serl-train with record=true: two generations, then resumed to the end (two bags)."""
    d = tmp_path_factory.mktemp("train_bag")
    p = d / "params.yaml"
    p.write_text(params_text())
    run = d / "run"
    assert train_main(["--config", str(p), "--set", "record=true", "--run-dir", str(run), "--generations", "2", "--quiet"]) == 0
    assert train_main(["--resume", str(run), "--quiet"]) == 0
    return p, run


def test_serl_train_records_status_metrics_and_the_synced_actor(train_bag):
    _, run = train_bag
    first, resumed = _bags(run)
    assert (first.name, resumed.name) == ("gen0001", "gen0003")  # the resumed part: a bag of its own
    for b in (first, resumed):
        meta = yaml.safe_load((b / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["storage_identifier"] == "mcap" and meta["relative_file_paths"] == [f"{b.name}.mcap"]
    bags = [read_bag(b) for b in (first, resumed)]
    assert set(bags[0]) == {"/serl/status", "/serl/metrics", "/serl/rl_actor"}  # no /diagnostics: no nodes
    for b, ours in zip((first, resumed), bags):
        _same_as_foxglove(b, ours)
    csv_rows = [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows(run)]
    got = _metrics(bags[0], "/serl") + _metrics(bags[1], "/serl")
    assert [r["generation"] for r in got] == [int(r["generation"]) for r in csv_rows] and len(got) >= 4
    assert [str(r["frames"]) for r in got] == [r["frames"] for r in csv_rows]
    assert [str(r["fitness_individuals"]) for r in got] == [r["fitness_individuals"] for r in csv_rows]
    status = [json.loads(m.data) for b in bags for _, _, m in b["/serl/status"]]
    assert [s["generation"] for s in status] == [r["generation"] for r in got]
    assert status[-1]["state"] == "done" and status[0]["state"] == "running" and status[-1]["nodes"] == {}
    # the RL actor of every generation it was synchronized in, and only those
    actors = {**_actors(bags[0], "/serl"), **_actors(bags[1], "/serl")}
    assert sorted(actors) == [r["generation"] for r in got if r["synced"]] and actors
    sizes = {a.size for a in actors.values()}
    assert len(sizes) == 1 and all(np.isfinite(a).all() for a in actors.values())  # (their values: the next test)


def test_node_system_bag_holds_what_serl_train_records_and_the_heartbeats(train_bag, tmp_path):
    params, train_run = train_bag
    ns = f"/bag_{os.getpid()}"
    proc = start_system(params, tmp_path / "run", 2, "strict", ns, "-p", "record:=true")
    out = finish(proc)
    assert proc.returncode == 0, out[-3000:]
    (only,) = _bags(tmp_path / "run")
    bag = read_bag(only)
    _same_as_foxglove(only, bag)
    assert {t: v[0][0] for t, v in bag.items()} == {
        f"{ns}/status": TYPES["status"], f"{ns}/metrics": TYPES["metrics"], f"{ns}/rl_actor": TYPES["rl_actor"],
        "/diagnostics": TYPES["diagnostics"]}
    train = [read_bag(b) for b in _bags(train_run)]
    assert _metrics(bag, ns) == _metrics(train[0], "/serl") + _metrics(train[1], "/serl")  # strict mode: the same run
    mine, theirs = _actors(bag, ns), {**_actors(train[0], "/serl"), **_actors(train[1], "/serl")}
    assert sorted(mine) == sorted(theirs)
    for g in mine:
        np.testing.assert_array_equal(mine[g], theirs[g])  # bit for bit
    # the status as the coordinator sent it (signed), every node ok; each node's heartbeats and the supervision
    last = json.loads(bag[f"{ns}/status"][-1][2].data)
    assert last["state"] == "done" and set(last["nodes"].values()) == {"ok"} and len(last["mac"]) == 32
    names = {st.name for _, _, m in bag["/diagnostics"] for st in m.status}
    nodes = ["coordinator", "evolution", "experience_filter", "learner", "rollout_worker_1", "rollout_worker_2"]
    assert {f"serl_ros: {ns}/{n}" for n in nodes} <= names
    assert {f"serl_ros: {ns}/coordinator/supervision/{n}" for n in nodes[1:]} <= names
    assert all(n.startswith(f"serl_ros: {ns}/") for n in names)  # only this run's
    beat = next(st for _, _, m in bag["/diagnostics"] for st in m.status if st.name == f"serl_ros: {ns}/learner")
    assert {kv.key for kv in beat.values} >= {"role", "state", "pid", "drops", "run", "mac"}
