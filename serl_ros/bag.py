"""A run recorded as a rosbag2 bag (MCAP storage), for `ros2 bag info/play`, Foxglove and PlotJuggler.

`record:=true` on the coordinator (or `serl-train --set record=true`) writes the run's low-rate topics into
`<run_dir>/bags/gen<NNNN>/` (metadata.yaml and one .mcap file; NNNN is the first generation it holds, so a
resumed run adds a bag beside the first and the newer one holds the generations run again):

- `<ns>/status` and `<ns>/metrics` (std_msgs/msg/String, the JSON of msg_schemas/), each as sent;
- `<ns>/rl_actor` (std_msgs/msg/Float32MultiArray): the RL actor of each generation in which it was
  synchronized into the population (metrics `synced` = 1);
- `/diagnostics` (diagnostic_msgs/msg/DiagnosticArray): every heartbeat of the run's nodes and the
  coordinator's supervision entries (node system only: serl-train has no nodes).

Each message is the CDR serialization of the ROS message (rclpy's own serializer, the bytes on the wire),
with the topic's QoS from its schema as the offered profile, so `ros2 bag play` replays the status latched
as the coordinator sends it. The library is `rosbags` (pure Python): it writes the rosbag2 layout itself
(metadata.yaml beside the .mcap, which `ros2 bag` needs to open a bag directory), carries the Jazzy message
definitions that go into the MCAP schema records (what Foxglove decodes with), and reads bags back.
`mcap-ros2-support` writes a bare .mcap without rosbag2's metadata, and needs the definitions from a ROS
install (test_bag.py reads the bags with it and `mcap` too: Foxglove's readers decode them). A bag is complete when its run ends or stops (metadata.yaml is written on close); after a crash
`ros2 bag reindex` rebuilds it.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

from .codec import Schema, load_schemas

RECORDED = ("status", "metrics", "rl_actor", "diagnostics")  # schema names


def _qos(schema: Schema):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    q = schema.qos
    never = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)  # rclpy's "infinite" deadline, lifespan and lease
    return Qos(history=QosHistory.KEEP_ALL if q.history == "keep_all" else QosHistory.KEEP_LAST,
               depth=q.depth or 0,
               reliability=QosReliability.RELIABLE if q.reliability == "reliable" else QosReliability.BEST_EFFORT,
               durability=QosDurability.TRANSIENT_LOCAL if q.durability == "transient_local" else QosDurability.VOLATILE,
               deadline=never, lifespan=never, liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=never,
               avoid_ros_namespace_conventions=False)  # fmt: skip


class RunBag:
    """The bag of one run (or of one resumed part of it); `write` is safe from any thread."""

    def __init__(self, run_dir: Path | str, namespace: str, first_generation: int):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(run_dir) / "bags" / f"gen{first_generation:04d}"
        if self.path.exists():  # a resume of a resume that never got past its first generation
            self.path = self.path.with_name(f"{self.path.name}.{time.strftime('%Y%m%d-%H%M%S')}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.namespace = namespace
        self.schemas = {n: load_schemas()[n] for n in RECORDED}
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer = Writer(self.path, version=8, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}

    def topic(self, name: str) -> str:
        return self.schemas[name].full_name(self.namespace)

    def write(self, name: str, msg: Any, stamp_ns: int | None = None) -> None:
        """Record `msg` (an rclpy message of schema `name`'s type) on its topic, stamped now (ns since the epoch)."""
        from rclpy.serialization import serialize_message

        data = serialize_message(msg)
        with self._lock:
            if self._writer is None:
                return
            conn = self._connections.get(name)
            if conn is None:
                s = self.schemas[name]
                conn = self._connections[name] = self._writer.add_connection(
                    self.topic(name), s.type, typestore=self._typestore, offered_qos_profiles=[_qos(s)])
            self._writer.write(conn, time.time_ns() if stamp_ns is None else stamp_ns, data)
            self.counts[name] = self.counts.get(name, 0) + 1

    def close(self) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.close()
                self._writer = None


def read_bag(path: Path | str) -> dict[str, list[tuple[str, int, Any]]]:
    """A bag's messages by topic: (message type, timestamp, the message decoded by rosbags' Jazzy typestore)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list[tuple[str, int, Any]]] = {}
    with Reader(Path(path)) as reader:
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append((conn.msgtype, stamp, store.deserialize_cdr(raw, conn.msgtype)))
    return out


class TrainRecorder:
    """serl-train's side of `record`: after each generation, the status and metrics messages the
    coordinator would send and, when the RL actor was synchronized, the learner's actor message, into the
    run's bag (no /diagnostics: serl-train has no nodes). Unsigned (serl-train has no run key)."""

    def __init__(self, run_dir: Path | str, first_generation: int, namespace: str = "/serl"):
        self.bag = RunBag(run_dir, namespace, first_generation)
        self.path = self.bag.path

    def generation(self, cfg: Any, st: Any, trainer: Any) -> None:
        import numpy as np

        from .codec import encode, encode_json

        s = self.bag.schemas
        row = st.json_row()  # as evolution reports it, and the coordinator sends it on `metrics`
        test = trainer.last_test_score
        self.bag.write("status", encode_json(s["status"], {
            "state": "done" if trainer.done else "running", "generation": st.generation, "frames": st.frames,
            "total_frames": cfg.total_frames, "test_score": test if test == test else None, "nodes": {}, "message": ""}))
        self.bag.write("metrics", encode_json(s["metrics"], {"generation": st.generation, "row": row}))
        if row.get("synced"):
            learner = trainer.learner
            self.bag.write("rl_actor", encode(s["rl_actor"], {
                "version": st.generation, "updates": learner.td3.total_updates, "generation": st.generation, "attempt": 0},
                {"params": np.asarray(learner.actor_params(), np.float32)}))

    def close(self) -> None:
        self.bag.close()
