"""The base of every serl_ros node: parameters declared from the one config table, topics built from
`msg_schemas/` through the codec, drop counters, and a heartbeat on /diagnostics; and `wait_until`, how a
node waits for what its callbacks store.

Nodes stay thin: they parse parameters, wire topics and services, and call `serl_ros.core`. The other
concerns live beside this file: process.py (start, spin, stop), ids.py (attempt ids), faults.py (fault
injection for tests), trace.py (message traces), wire.py (trajectories as messages), cores.py (torch threads
beside other busy processes).
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..codec import (CodecError, DropCounter, check_size, decode, decode_json, encode, encode_json, load_schemas,
                     read_heartbeat, status_name)
from ..bag import RECORDED
from ..core.config import (FIELDS, SYSTEM, ConfigError, from_dict, param_help, param_type, ros_bounds, system_help,
                           system_values)
from ..core.kernel import choice as kernel_choice
from .auth import KEY_ENV, KEY_FILE, RunKey
from .faults import Faults, LoseOnce
from .ids import attempt_of
from .trace import Trace

_PTYPE = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
          list: ParameterType.PARAMETER_INTEGER_ARRAY}

def _descriptor(name: str, read_only: bool) -> ParameterDescriptor:
    """A parameter's final descriptor, from the table serl-train's --list-params prints: its type, its range
    (IntegerRange / FloatingPointRange, where the rule is one), the exact rule as additional_constraints."""
    system = name in SYSTEM
    kind = type(SYSTEM[name].default) if system else param_type(name)
    d = ParameterDescriptor(description=system_help(name) if system else param_help(name), type=_PTYPE[kind],
                            read_only=read_only,
                            additional_constraints=SYSTEM[name].rule if system else FIELDS[name].metadata["rule"])
    bounds = ros_bounds(name)
    if bounds is not None and kind is int:
        d.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]), step=0)]
    elif bounds is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]), to_value=float(bounds[1]), step=0.0)]
    return d


class SerlNode(Node):
    """A node of one serl_ros run. Subclasses set ROLE and call `setup()` for their own parameters."""

    ROLE = "node"

    def __init__(self, name: str):
        super().__init__(name)
        # defaults: the embedded default config (config/default.yaml) over the paper's, as serl-train has them;
        # a parameter whose default is "the variant's own" (config.AUTO) is declared as that value (0), so that
        # `-p variant:=td3` resolves it as `serl-train --set variant=td3` does
        from ..core.config import raw_defaults, read_params_file
        from ..train import default_config_path

        defaults = {**raw_defaults(), **read_params_file(default_config_path())}
        for pname, f in FIELDS.items():
            default = defaults[pname]
            default = list(default) if isinstance(default, tuple) else default
            # dynamic typing: a YAML `1` for a float parameter must not kill the node; from_dict coerces and checks
            self.declare_parameter(pname, default, ParameterDescriptor(
                description=param_help(pname), type=_PTYPE[param_type(pname)], dynamic_typing=True))
        # the node system's parameters (config.SYSTEM): every node declares all of them, so that one parameters
        # file serves the run, and checks them like the algorithm's (use_sim_time ROS declares itself)
        for pname, sp in SYSTEM.items():
            if not self.has_parameter(pname):
                self.declare_parameter(pname, sp.default, ParameterDescriptor(
                    description=system_help(pname), type=_PTYPE[type(sp.default)], dynamic_typing=True))
        values = {p: self.get_parameter(p).value for p in FIELDS}
        try:
            self.extra: dict[str, Any] = system_values({p: self.get_parameter(p).value for p in SYSTEM})
            self.cfg = from_dict(values)
            kernel_choice()  # SERL_ROS_TD3_KERNEL, read by the learner's TD3: a wrong one stops every node at start
        except ConfigError as e:
            self.get_logger().fatal(f"bad parameter: {e}")
            raise SystemExit(2)
        self._describe_parameters()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.ns = "/" + str(self.extra["namespace"]).strip("/")
        self.schemas = load_schemas()
        self.drops = DropCounter()
        self.recorder = None  # a RunBag (serl_ros/bag.py) where this node records what it sends (record:=true)
        self._drops_seen, self._dropping_since = 0, None  # for the heartbeat's WARN (diag_level)
        self.state = "starting"
        self.exit_code = 0  # what the process exits with once the node stops (run_node)
        self.counters: dict[str, Any] = {}
        self.attempt = 0  # the run's restore count, as far as this node knows (see attempt_of)
        self.lock = threading.RLock()
        # notified after every message a subscribe() callback handled: waits block on it instead of polling
        # (a waiter that wakes every 2 ms steals the cores from the learner's torch threads)
        self.changed = threading.Condition()
        # (topic, publisher, subscriber roles it must reach) and (topic, subscription, publisher roles it must hear)
        self._pubs: list[tuple[str, Any, list[str]]] = []
        self._subs: list[tuple[str, Any, list[str]]] = []
        self.trace = Trace(self.get_name())
        try:
            self._lose = LoseOnce.from_env(self.get_name())
            self.fault = Faults.from_env(self.get_name())
            self.key = self.find_key()
        except ValueError as e:
            self.get_logger().fatal(str(e))
            raise SystemExit(2)
        # stop() ends spin_until_stopped: a flag, and a guard condition that wakes the executor's wait
        self._leave, self._left = threading.Event(), threading.Event()
        self._wake = self.create_guard_condition(lambda: None)
        self._diag = self.create_publisher(DiagnosticArray, "/diagnostics", self.schemas["diagnostics"].qos_profile())
        self.create_timer(float(self.extra["heartbeat_period"]), self._heartbeat)
        # until discovery is complete, heartbeats go out every 0.1 s: the run starts as soon as all have matched
        self._early = self.create_timer(0.1, self._early_heartbeat)

    # ------------------------------------------------------------ parameters as ROS describes them
    def _describe_parameters(self) -> None:
        """Once every value is checked: each parameter takes its checked value (an int from YAML for a float
        parameter becomes the float; a "variant's own" 0 becomes the value it stands for) and its final
        descriptor, from the same table serl-train's --list-params prints: the type (no longer dynamic), the
        range (IntegerRange / FloatingPointRange), the exact rule as additional_constraints, and read_only
        for every parameter a running node cannot take a new value of (all but the `live` system ones)."""
        resolved = self.cfg.to_dict()
        for pname in [*FIELDS, *SYSTEM]:
            system = pname in SYSTEM
            value = self.extra[pname] if system else resolved[pname]
            self.set_descriptor(pname, _descriptor(pname, False), Parameter(pname, value=value).get_parameter_value())
            if list(np.atleast_1d(self.get_parameter(pname).value)) != list(np.atleast_1d(value)):
                self.set_parameters([Parameter(pname, value=value)])  # in range already, not the checked value
            if not (system and SYSTEM[pname].live):
                self.set_descriptor(pname, _descriptor(pname, True))

    def _on_set_parameters(self, params: list) -> SetParametersResult:
        """`ros2 param set` on a running node: only the `live` system parameters get here (ROS refuses the
        read-only ones itself, naming them); a new value is checked like a starting one and refused with
        the same words, or taken at once (`on_parameter`)."""
        checked = {}
        for p in params:
            if p.name not in SYSTEM or not SYSTEM[p.name].live:
                return SetParametersResult(successful=False, reason=f"parameter '{p.name}' cannot change while the node runs")
            try:
                checked[p.name] = system_values({p.name: p.value})[p.name]
            except ConfigError as e:
                return SetParametersResult(successful=False, reason=str(e))
        for name, value in checked.items():
            self.extra[name] = value
            self.get_logger().info(f"parameter '{name}' = {value} from now on")
            self.on_parameter(name, value)
        return SetParametersResult(successful=True)

    def on_parameter(self, name: str, value: Any) -> None:
        """A live system parameter took a new value (subclasses that cache one refresh it here)."""

    # ------------------------------------------------------------ the run key (nodes/auth.py)
    KEY_WAIT = 120.0  # seconds a node started with run_dir waits for the coordinator to write run.key

    def find_key(self) -> RunKey | None:
        """This run's key: $SERL_ROS_RUN_KEY, else <run_dir>/run.key (waited for: the coordinator writes it when
        it creates the run). The coordinator makes the key itself (`find_key` returns None for it)."""
        if self.ROLE == "coordinator":
            return RunKey.find(None)
        run_dir = str(self.extra.get("run_dir") or "")
        deadline = time.monotonic() + self.KEY_WAIT
        key = RunKey.find(run_dir)
        while key is None and run_dir and time.monotonic() < deadline:
            time.sleep(0.2)
            key = RunKey.find(run_dir)
        if key is None:
            raise ValueError(f"no run key: set {KEY_ENV} to the run's key (64 hex digits; the coordinator keeps it in "
                             f"<run_dir>/{KEY_FILE}) or start this node with -p run_dir:=<the run directory> on the "
                             "coordinator's machine" + (f" (no {run_dir}/{KEY_FILE} appeared within {self.KEY_WAIT:.0f} s)"
                                                        if run_dir else ""))
        return key

    def trusted(self, st) -> bool:
        """Whether a heartbeat on /diagnostics is this run's (signed with its key); the others are counted."""
        why = self.key.status_ok(st) if self.key is not None else "unsigned"
        if why:
            k = f"heartbeats {why}"
            self.counters[k] = self.counters.get(k, 0) + 1
        return not why

    def heartbeat_values(self, st) -> dict[str, Any] | None:
        """A trusted heartbeat's key/values, typed as msg_schemas/diagnostics.yaml declares them (`heartbeat:`),
        or None: a key nobody declared or a value not of its type drops it (counted on /diagnostics)."""
        try:
            return read_heartbeat(self.schemas["diagnostics"], st)
        except CodecError as e:
            self.drop("diagnostics", e)
            return None

    # ------------------------------------------------------------ attempts (restores)
    def see_attempt(self, k: int) -> None:
        """The run is at attempt `k` (its k-th restore): a newer one moves this node to it (`new_attempt`)."""
        if k > self.attempt:
            self.attempt = k
            self.new_attempt(k)

    def current(self, ident: str, name: str) -> bool:
        """False, with the message dropped as stale, for a job or request id of an attempt before this node's;
        an id of a newer attempt first moves the node to it (messages of two writers can arrive in any order)."""
        k = attempt_of(ident)
        if k < self.attempt:
            self.drop_stale(name, f"{ident} is from attempt {k}; the run was restored to attempt {self.attempt}", "job_id")
            return False
        self.see_attempt(k)
        return True

    def new_attempt(self, k: int) -> None:
        """Forget what belongs to earlier attempts (subclasses: queues, partial generations)."""

    def listen_to_control(self) -> None:
        """Called by run_node once the node is fully built: from now on `control` commands reach it."""
        if self.ROLE != "coordinator":
            self.subscribe("control", self.on_command)
        self.trace("built")

    def on_command(self, f: dict) -> None:
        """`control` from the coordinator; every node obeys `stop` and `restore` (subclasses handle the rest)."""
        if f["command"] == "stop":
            self.stop()
        elif f["command"] == "restore":
            self.see_attempt(int(f.get("attempt") or 0))

    def stop(self) -> None:
        """Leave spin_until_stopped (and main_loop) soon, from any thread (run_node then destroys the node)."""
        self.state = "stopping"
        self.trace("stop")
        self.shutdown()
        self._wake_spin()

    def _wake_spin(self) -> None:
        self._leave.set()
        try:
            self._wake.trigger()
        except Exception:  # the node is already destroyed: nothing spins it
            pass

    def spin_until_stopped(self, executor) -> None:
        """Run the executor's callbacks in this thread until `stop()` (from any thread) or the context's
        shutdown (SIGINT/SIGTERM: rclpy's ExternalShutdownException). The executor is shut down only after this
        returns, by run_node: rclpy's `Executor.shutdown()` called from another thread while one spins destroys
        the executor's guard conditions without waiting for the spinning thread (Jazzy: its wait for the
        callbacks in progress is skipped once the shutdown flag is set), so the spinning thread can build its
        next wait set without them and sleep on timers and subscriptions alone (docs/system.md, "Start-up and
        shutdown"). Here `stop()` sets a flag and triggers a guard condition of the node's own."""
        try:
            while not self._leave.is_set() and self.context.ok():
                executor.spin_once()
        finally:
            self._left.set()

    def leave_spin(self, timeout: float) -> bool:
        """Make spin_until_stopped return (as `stop()` does, without its hooks) and wait up to `timeout` s for the
        thread in it to leave; False if it did not (a callback that does not return)."""
        self._wake_spin()
        return self._left.wait(timeout)

    # ------------------------------------------------------------ topics through the codec
    def topic(self, name: str) -> str:
        """The full name of schema `name`'s topic as this node sees it (a private one: this node's own)."""
        s = self.schemas[name]
        return s.full_name(self.ns, self.get_name() if s.private else None)

    def publisher(self, name: str, to: str | None = None):
        """A `send(fields, segments)` for schema `name`. A private topic (`~/jobs`) is node `to`'s own: its
        discovery is the caller's to check (`endpoint`); `matched()` covers the topics every run has."""
        s = self.schemas[name]
        topic = s.full_name(self.ns, to)
        pub = self.create_publisher(s.ros_type(), topic, s.qos_profile())
        if not s.private:
            self._pubs.append((topic, pub, [r for r in s.subscribers if r != "any"]))

        def send(header_or_fields: dict, segments: dict | None = None) -> None:
            msg = encode(s, header_or_fields, segments) if s.is_multiarray else encode_json(s, header_or_fields)
            self.key.sign_msg(msg)
            pub.publish(msg)
            if self.recorder is not None and name in RECORDED:
                self.recorder.write(name, msg)

        send.endpoint = pub
        return send

    def subscribe(self, name: str, callback: Callable, dims: dict[str, int] | None = None, group=None,
                  raw: bool = False):
        """Decode and check every message; a bad one is dropped with one log line and a counter. With `raw`,
        the callback also gets the message itself (checked and verified), after the decoded content."""
        s = self.schemas[name]

        def on_msg(msg) -> None:
            more = (msg,) if raw else ()
            try:
                check_size(s, msg)  # before anything reads it (the signature check hashes it all)
                self.key.verify(msg, self.topic(name))  # not this run's (foreign, forged or unsigned): dropped
                if s.is_multiarray:
                    header, segments = decode(s, msg, dims)
                    if not self._lose(name, header, self.get_logger()):
                        callback(header, segments, *more)
                else:
                    fields = decode_json(s, msg)
                    if not self._lose(name, fields, self.get_logger()):
                        callback(fields, *more)
            except CodecError as e:
                self.drop(name, e)
            self.notify()

        topic = self.topic(name)
        sub = self.create_subscription(s.ros_type(), topic, on_msg, s.qos_profile(), callback_group=group)
        self._subs.append((topic, sub, [r for r in s.publishers if r != "any" and r != self.ROLE]))
        return sub

    def notify(self) -> None:
        """Wake everything waiting in `wait_until(..., cond=self.changed)`: something it may wait for arrived."""
        with self.changed:
            self.changed.notify_all()

    def drop(self, topic: str, err: CodecError) -> None:
        self.get_logger().warning(self.drops.record(self.topic(topic) if topic in self.schemas else topic, err))

    def run_path(self, path: str, kind: str) -> Path | None:
        """A path that came in a `control` command, if it is one this run writes or reads: `kind` "parts" is a
        directory under <run_dir>/.checkpoint_parts/ (a checkpoint's parts), "checkpoint" is
        <run_dir>/checkpoint.pt or checkpoint.prev.pt (a restore). Anything else (another directory, `..`, a
        symlink out, no `run_dir` parameter) is refused: None, one log line and the counter `refused_paths`."""
        root = str(self.extra.get("run_dir") or "")
        why = ""
        if not root:
            why = "this node has no run_dir parameter (start it with the run's node_params.yaml)"
        else:
            run = Path(root).resolve()
            p = Path(path).resolve() if path else None
            if p is None:
                why = "the path is empty"
            elif kind == "parts" and p.parent != run / ".checkpoint_parts":
                why = f"checkpoint parts go to {run / '.checkpoint_parts'}/<generation>"
            elif kind == "checkpoint" and p not in (run / "checkpoint.pt", run / "checkpoint.prev.pt"):
                why = f"a restore reads {run / 'checkpoint.pt'} (or checkpoint.prev.pt)"
        if why:
            self.counters["refused_paths"] = self.counters.get("refused_paths", 0) + 1
            self.get_logger().error(f"refused the path {path!r} of a control command: {why}")
            return None
        return Path(path)

    def drop_stale(self, name: str, detail: str, field: str = "generation") -> None:
        """A well-formed message this node did not ask for or has moved past: dropped like a malformed one."""
        self.drop(name, CodecError("stale", self.topic(name), detail, field))

    # ------------------------------------------------------------ health
    def health(self) -> dict[str, Any]:
        """Extra key/values for the heartbeat; subclasses add theirs."""
        return {}

    WARN_AFTER_DROP = 10.0  # seconds a heartbeat stays WARN after the node last dropped a message

    def diag_level(self) -> tuple[int, str]:
        """The heartbeat's level and message, as ROS tools read them: ERROR for a failed node, WARN while it
        drops messages (within WARN_AFTER_DROP seconds of the last drop, naming the latest topic and
        reason), OK otherwise; the message starts with the node's state."""
        if self.state == "failed":
            return DiagnosticStatus.ERROR, self.state
        total = self.drops.total
        now = time.monotonic()
        if total > self._drops_seen:
            self._drops_seen, self._dropping_since = total, now
        if self._dropping_since is not None and now - self._dropping_since < self.WARN_AFTER_DROP:
            topic, reason = self.drops.last
            return DiagnosticStatus.WARN, (f"{self.state}; dropping messages ({total} so far, the latest on {topic}: "
                                           f"{reason})")
        return DiagnosticStatus.OK, self.state

    def _heartbeat(self) -> None:
        st = DiagnosticStatus()
        st.name = status_name(self.ns, self.get_name())
        st.hardware_id = socket.gethostname()  # the machine: the same across the node's restarts (pid: a value)
        st.level, st.message = self.diag_level()
        values = {"role": self.ROLE, "state": self.state, "pid": os.getpid(), "matched": int(self.matched()),
                  **self.counters, **self.health()}
        values.update(self.drops.as_dict())
        st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        if self.key is not None:
            self.key.sign_status(st)
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self._diag.publish(arr)

    def _early_heartbeat(self) -> None:
        self._heartbeat()
        if self._early is not None and self.matched():
            self.trace("matched")
            self._early.cancel()
            self._early = None

    def matched(self) -> bool:
        """Discovery is complete for this node: until then a message could be lost for good (DDS discovery
        takes a moment, longer under load, and a volatile reader never gets what was sent before it matched).

        For every publisher: a node of each subscriber role of its schema is in the graph, in this
        namespace, and the writer has matched every subscription the graph shows (a count alone is fooled
        by an extra listener such as `ros2 topic echo`). The same for every subscription and the publisher
        roles. A node's role is its name or its name's prefix before `_<k>` (rollout_worker_2)."""
        return all(self.endpoint_matched(*e, True) for e in self._pubs) and all(self.endpoint_matched(*e, False) for e in self._subs)

    def endpoint_matched(self, topic: str, endpoint, roles: list[str], is_publisher: bool) -> bool:
        peers = self.get_subscriptions_info_by_topic(topic) if is_publisher else self.get_publishers_info_by_topic(topic)
        here = [i for i in peers if "/" + i.node_namespace.strip("/") == self.ns]
        present = all(any(i.node_name == r or i.node_name.startswith(r + "_") for i in here) for r in roles)
        count = endpoint.get_subscription_count() if is_publisher else endpoint.get_publisher_count()
        return present and count >= len(peers)

    def shutdown(self) -> None:
        """Called once when the node stops (signal or stop command)."""


def wait_until(predicate: Callable[[], bool], timeout: float | None, stop: Callable[[], bool] = lambda: False,
               cond: threading.Condition | None = None, poll: float = 0.002) -> bool:
    """Wait until `predicate` (made true by subscription callbacks) holds, the timeout passes or `stop()`.

    With `cond` (a node's `changed`), sleep until a callback notifies it (checked at least every 0.25 s, for
    `stop` and the timeout); the predicate is evaluated while holding it, so no notification is missed.
    Without, poll every `poll` seconds."""
    deadline = None if timeout is None else time.monotonic() + timeout
    if cond is None:
        while not predicate():
            if stop() or (deadline is not None and time.monotonic() > deadline):
                return False
            time.sleep(poll)
        return True
    with cond:
        while not predicate():
            now = time.monotonic()
            if stop() or (deadline is not None and now > deadline):
                return False
            cond.wait(0.25 if deadline is None else max(0.0, min(0.25, deadline - now)))
    return True
