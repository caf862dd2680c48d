"""coordinator: the entry point of a run (`ros2 run serl_ros coordinator`).

Owns the run: the configuration (validated like `serl-train`), the run directory (config.yaml, metrics.csv,
learning_curve.png, checkpoint.pt — the same files `serl-train` writes), the generation clock (one
`run_generation` command at a time to the evolution node), checkpoints (every stateful node saves its part;
the coordinator joins them into checkpoint.pt), and supervision (heartbeats on /diagnostics).
With `spawn:=true` it starts the other nodes as child processes (`workers:=K` rollout workers), found in the
ament index as `ros2 run` finds them; with `spawn:=false` it waits for nodes started elsewhere.

ROS surface (msg_schemas/): publishes `control`, `status`, `metrics`, `/diagnostics`; subscribes
`generation_reports`, `checkpoint_acks`, `/diagnostics`; services `pause`, `resume`, `checkpoint`, `stop`
(std_srvs/Trigger). SIGINT or SIGTERM: finish the generation, checkpoint, stop every child (a second signal
stops them at once).
"""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from types import SimpleNamespace
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_srvs.srv import Trigger

from ..ament import find_executable
from ..codec import status_name, status_node
from ..core.config import to_params_yaml
from ..core.metrics import METRIC_COLUMNS
from ..rundir import CheckpointClock, RunDir, RunDirError, default_run_dir
from ..train import progress_line
from .auth import KEY_ENV, KEY_FILE, RunKey, new_key
from .base import SerlNode, wait_until
from .process import exit_process, run_node

STATEFUL = ("evolution", "learner")
REQUIRED = ("evolution", "learner", "experience_filter")


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM when the coordinator dies, however it dies (no orphans)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _torch():
    """torch, imported on first use: the coordinator needs it only to join and read checkpoints, and importing
    it at start (about 1 s of CPU here) would delay spawning the other nodes; `_main_loop` imports it once they
    are starting, so the first checkpoint does not pay for it."""
    import torch

    return torch


def single_thread_env(exe: str, sync_mode: str, torch_threads: int) -> dict[str, str]:
    """Thread pools for a child. The nodes share the machine's cores: idle BLAS/OpenMP threads that spin in one
    process slow down the others badly on 2 cores. In strict mode the learner and evolution (whose torch work
    runs while the others wait) keep the configured `torch_threads` (0 = all cores); in async mode the learner
    picks its thread count chunk by chunk (nodes/cores.py), up to `torch_threads`."""
    if (exe == "learner" or (exe == "evolution" and sync_mode == "strict")) and torch_threads != 1:
        return {}
    return {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class Coordinator(SerlNode):
    ROLE = "coordinator"

    # live parameters (`ros2 param set` on the running coordinator takes effect at the next look)
    timeout = property(lambda self: float(self.extra["heartbeat_timeout"]))
    retry = property(lambda self: float(self.extra["command_retry"]))
    stall_timeout = property(lambda self: float(self.extra["stall_timeout"]))

    def __init__(self):
        super().__init__("coordinator")
        x = self.extra
        # the run directory (created, or continued with resume:=DIR)
        try:
            if x["resume"]:
                self.run = RunDir(x["resume"])
                self.cfg, state = self.run.resume()
                for note in self.run.notes:
                    self.get_logger().warning(note)
                self.generation = int(state["loop"]["generation"])
                self.frames = int(state["loop"]["frames"])
                self.resume_file = str(self.run.loaded_from)
                self.resumed_attempt = int(self.run.read_state().get("attempt", 0))
            else:
                self.run = RunDir(x["run_dir"] or default_run_dir(self.cfg))
                self.run.create(self.cfg, {"namespace": self.ns, "sync_mode": x["sync_mode"]})
                self.generation, self.frames, self.resume_file = 0, 0, ""
                self.resumed_attempt = 0
            self.key = self.run_key()
        except (RunDirError, ValueError) as e:
            self.get_logger().fatal(str(e))
            raise SystemExit(2)
        self.params_file = self.run.path / "node_params.yaml"
        # the nodes it starts get the algorithm's parameters and its own system parameters (each node acts on
        # those of config.SYSTEM it uses: worker_timeout given to the coordinator reaches evolution)
        self.params_file.write_text(to_params_yaml(self.cfg, {**x, "namespace": self.ns, "run_dir": str(self.run.path),
                                                               "resume": ""}))
        # the run's bag (record:=true): what this node sends and hears of status, metrics, /diagnostics and
        # the RL actor at each synchronization (serl_ros/bag.py)
        self.actors: dict[int, Any] = {}  # generation → the learner's rl_actor message of it, until its report
        if self.cfg.record:
            from ..bag import RunBag

            self.recorder = RunBag(self.run.path, self.ns, self.generation + 1)
            self.subscribe("rl_actor", self.on_actor, raw=True)
        # topics and services
        self.send_control = self.publisher("control")
        self.send_status = self.publisher("status")
        self.send_metrics = self.publisher("metrics")
        self.reports: dict[int, dict] = {}
        self.acks: dict[tuple[str, int, str], dict] = {}  # (node, generation, op)
        self.seen: dict[str, float] = {}
        self.matched_nodes: dict[str, bool] = {}
        self.node_values: dict[str, dict[str, Any]] = {}  # each node's last heartbeat, typed (read_heartbeat)
        self.attempt = self.resumed_attempt  # restores so far (a lost learner restarted from the last checkpoint)
        self.learner_pid = 0
        self.subscribe("generation_reports", self.on_report)
        self.subscribe("checkpoint_acks", lambda f: self.acks.__setitem__((f["node"], int(f["generation"]), f.get("op") or "checkpoint"), f))
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, self.schemas["diagnostics"].qos_profile())
        self.paused = threading.Event()
        self.stop_asked = threading.Event()
        self.checkpoint_asked = threading.Event()
        for name, handler in (("pause", self.srv_pause), ("resume", self.srv_resume), ("checkpoint", self.srv_checkpoint),
                              ("stop", self.srv_stop)):
            self.create_service(Trigger, self.schemas[f"srv_{name}"].full_name(self.ns), handler)
        self.children: dict[str, subprocess.Popen] = {}
        self.restarts: dict[str, list[float]] = {}  # name → times it was restarted (learner, rollout workers)
        self.given_up: set[str] = set()
        if x["spawn"]:
            self.spawn_all()
        signal.signal(signal.SIGINT, self.on_signal)
        signal.signal(signal.SIGTERM, self.on_signal)
        self.test_score = math.nan
        self.final_plot = ""  # the learning curve's title, when it is still to be drawn at the end
        self.restored_at = 0.0  # when the run last went back to a checkpoint (monotonic)
        self.checkpoint_error = ""  # why the last checkpoint failed, until one succeeds
        self.command_serial = 0

    def run_key(self) -> RunKey:
        """The run's key (nodes/auth.py): a new run makes one (or takes $SERL_ROS_RUN_KEY) and keeps it in
        run.key; a resumed run reads it back, so the nodes of the run (started by hand too) know this
        coordinator as theirs. The key never goes over a topic."""
        kept = RunKey.find(None) if os.environ.get(KEY_ENV, "").strip() else None
        f = self.run.path / KEY_FILE
        on_disk = RunKey.from_hex(f.read_text(), str(f)) if f.is_file() else None
        if kept and on_disk and kept.secret != on_disk.secret:
            raise ValueError(f"{KEY_ENV} is not the key of the run in {self.run.path} ({f}): unset it to resume this run")
        key = kept or on_disk or RunKey.from_hex(new_key(), "a new key")
        if on_disk is None:
            key.save(self.run.path)
        return key

    def on_report(self, f: dict) -> None:
        if int(f.get("attempt") or 0) != self.attempt:
            return self.drop_stale("generation_reports", f"attempt {f.get('attempt') or 0}; the run is at attempt {self.attempt}")
        if int(f["generation"]) != self.generation + 1:
            return self.drop_stale("generation_reports", f"generation {f['generation']}; waiting for {self.generation + 1}")
        self.reports[int(f["generation"])] = f["row"]

    # ------------------------------------------------------------ children
    def spawn(self, exe: str, name: str, resume: str | None = None) -> None:
        args = [str(find_executable("serl_ros", exe)), "--ros-args", "--params-file", str(self.params_file),
                "-r", f"__ns:={self.ns}", "-r", f"__node:={name}"]
        resume = self.resume_file if resume is None else resume
        if resume:
            args += ["-p", f"resume:={resume}"]
        log = open(self.run.path / f"{name}.log", "ab")
        env = {**os.environ, **single_thread_env(exe, self.extra["sync_mode"], self.cfg.torch_threads),
               KEY_ENV: self.key.secret.hex()}
        # own session: a terminal's Ctrl-C reaches the coordinator only, which then stops the children in order
        self.children[name] = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                               preexec_fn=_die_with_parent, env=env)
        log.close()

    def spawn_all(self) -> None:
        for exe in REQUIRED:
            self.spawn(exe, exe)
        for k in range(int(self.extra["workers"])):
            self.spawn("rollout_worker", f"rollout_worker_{k + 1}")

    def stop_children(self, grace: float = 10.0) -> list[str]:
        """After `stop`: each child has `grace` seconds to leave, then SIGTERM, then 5 s more, then SIGKILL.
        Returns the children that had to be killed (SIGKILL: a stopped or hung process)."""
        deadline = time.monotonic() + grace
        for p in self.children.values():
            if p.poll() is None:
                try:
                    p.wait(timeout=max(deadline - time.monotonic(), 0.1))
                except subprocess.TimeoutExpired:
                    p.terminate()
        killed = []
        for n, p in self.children.items():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                killed.append(n)
        return killed

    def log_discovery(self) -> None:
        """Say where this run can be reached: the ROS domain and the discovery range. Anything wider than the
        machine (SUBNET, SYSTEM_DEFAULT) with no ROS_STATIC_PEERS lets every host of the subnet on this domain
        see, and talk to, the run (docs/system.md, "Promises")."""
        domain = os.environ.get("ROS_DOMAIN_ID", "") or "0 (the default)"
        rng = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "") or "SUBNET (the default)"
        peers = os.environ.get("ROS_STATIC_PEERS", "")
        self.get_logger().info(f"ROS_DOMAIN_ID {domain}, ROS_AUTOMATIC_DISCOVERY_RANGE {rng}" +
                               (f", ROS_STATIC_PEERS {peers}" if peers else ""))
        if not rng.startswith("LOCALHOST") and not peers:
            self.get_logger().warning(f"discovery range {rng} and no ROS_STATIC_PEERS: any host of this subnet on ROS "
                                      f"domain {domain} can see this run and send it commands; set "
                                      "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (scripts/setup.sh does) or a private domain")

    def may_restart(self, name: str) -> int:
        """Record a restart of `name` and return how many it had within restart_window (this one included), or 0
        when that would be more than restart_limit."""
        now, window = time.monotonic(), float(self.extra["restart_window"])
        times = [t for t in self.restarts.get(name, []) if now - t < window]
        if len(times) >= int(self.extra["restart_limit"]):
            self.restarts[name] = times
            return 0
        self.restarts[name] = times + [now]
        return len(times) + 1

    def last_error(self, name: str) -> str:
        """The last error line of a child's log (what a failed run names), or ''."""
        try:
            lines = (self.run.path / f"{name}.log").read_text(errors="replace").splitlines()
        except OSError:
            return ""
        bad = [ln.strip() for ln in lines if "ERROR" in ln or "FATAL" in ln or "Error" in ln]
        return bad[-1][-300:] if bad else ""

    def replace_dead_workers(self) -> None:
        """A spawned rollout worker that exited is started again under its name (its jobs went to the others
        meanwhile), at most restart_limit times within restart_window; when none is left, the run fails."""
        for n, p in list(self.children.items()):
            if not n.startswith("rollout_worker") or p.poll() is None or n in self.given_up:
                continue
            why = f"exit status {p.returncode}" + (f"; its log: {self.last_error(n)}" if self.last_error(n) else "")
            if not self.may_restart(n):
                self.given_up.add(n)
                self.get_logger().error(f"rollout worker {n} exited ({why}) more than restart_limit = "
                                        f"{self.extra['restart_limit']} times within {self.extra['restart_window']:.0f} s: not replaced")
                continue
            self.counters["worker_restarts"] = self.counters.get("worker_restarts", 0) + 1
            self.get_logger().error(f"rollout worker {n} exited ({why}): started again; its jobs go to the other workers meanwhile")
            self.spawn("rollout_worker", n)
        workers = [n for n in self.children if n.startswith("rollout_worker")]
        if workers and all(n in self.given_up for n in workers):
            raise RuntimeError(f"no rollout worker left (each exited more than restart_limit times; their logs in {self.run.path})")

    # ------------------------------------------------------------ supervision
    def on_actor(self, header: dict, segments: dict, msg) -> None:
        self.actors[int(header["generation"])] = msg

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        if self.recorder is not None and any(status_node(st.name, self.ns) and not self.key.status_ok(st)
                                             for st in msg.status):
            self.recorder.write("diagnostics", msg)
        for st in msg.status:
            name = status_node(st.name, self.ns)
            if name and "/" not in name and name != self.get_name() and self.trusted(st):  # this run's nodes only
                values = self.heartbeat_values(st)
                if values is None:
                    continue
                self.seen[name] = time.monotonic()
                self.node_values[name] = values
                self.matched_nodes[name] = values.get("matched") == 1
        self.notify()  # the start-up and restart waits look at heartbeats

    def dead_children(self) -> list[str]:
        return [n for n, p in self.children.items() if p.poll() is not None]

    def check_children(self) -> None:
        dead = self.dead_children()
        if dead:
            logs = ", ".join(str(self.run.path / f"{n}.log") for n in dead)
            raise RuntimeError(f"child process(es) {dead} exited (see {logs})")

    def node_states(self) -> dict[str, str]:
        now = time.monotonic()
        names = set(self.seen) | set(REQUIRED) | set(self.children)
        return {n: ("missing" if n not in self.seen else "ok" if now - self.seen[n] < self.timeout else "stale") for n in sorted(names)}

    def health(self) -> dict:
        return {"generation": self.generation, "frames": self.frames, **{f"node {k}": v for k, v in self.node_states().items()}}

    def _heartbeat(self) -> None:
        super()._heartbeat()
        # the coordinator's view of every node: a stale one is an ERROR entry on /diagnostics
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        for n, s in self.node_states().items():
            st = DiagnosticStatus(name=status_name(self.ns, f"coordinator/supervision/{n}"), hardware_id=socket.gethostname(),
                                  level=DiagnosticStatus.OK if s == "ok" else DiagnosticStatus.STALE,
                                  message=f"{n}: {s}" + ("" if s == "ok" else f" (no heartbeat for {self.timeout:.0f} s)"))
            st.values = [KeyValue(key="node", value=n), KeyValue(key="state", value=s)]
            self.key.sign_status(st)
            arr.status.append(st)
        self._diag.publish(arr)
        self.publish_status()

    def publish_status(self, message: str = "") -> None:
        self.send_status({"state": self.state, "generation": self.generation, "frames": self.frames,
                          "total_frames": self.cfg.total_frames, "test_score": None if self.test_score != self.test_score else self.test_score,
                          "nodes": self.node_states(), "message": message})

    def workers_ok(self) -> bool:
        """Every required node and a worker heartbeat, and all of them (and this node) have matched the
        subscribers of their topics, so no message of the first generation is lost to discovery."""
        states = self.node_states()
        ok = lambda n: states.get(n) == "ok" and self.matched_nodes.get(n, False)  # noqa: E731
        return self.matched() and all(ok(n) for n in REQUIRED) and any(ok(n) for n in states if n.startswith("rollout_worker"))

    # ------------------------------------------------------------ services and signals
    def srv_pause(self, req, res):
        was = self.paused.is_set()
        self.paused.set()
        res.success, res.message = True, (f"paused at generation {self.generation}" if was
                                          else f"pausing after generation {self.generation + 1}")
        return res

    def srv_resume(self, req, res):
        self.paused.clear()
        res.success, res.message = True, "running"
        return res

    def srv_checkpoint(self, req, res):
        self.checkpoint_asked.set()
        when = f"now, at generation {self.generation}" if self.paused.is_set() else f"after generation {self.generation + 1}"
        res.success, res.message = True, f"checkpoint {when}"
        return res

    def srv_stop(self, req, res):
        when = f"now, at generation {self.generation}" if self.paused.is_set() else f"after generation {self.generation + 1}"
        self.stop_asked.set()
        res.success, res.message = True, f"stopping {when} with a checkpoint"
        return res

    def on_signal(self, signum, frame) -> None:
        if self.stop_asked.is_set():  # second signal: stop the children now
            for p in self.children.values():
                if p.poll() is None:
                    p.terminate()
            os._exit(130)
        self.get_logger().warning(f"signal {signum}: finishing generation {self.generation + 1}, checkpointing, stopping")
        self.stop_asked.set()

    # ------------------------------------------------------------ the run
    def checkpoint(self) -> bool:
        """Every stateful node saves its part of generation g into the run's .checkpoint_parts/gen-<g>/, and the
        coordinator joins them into checkpoint.pt. False when that failed: the reason is in
        `checkpoint_error` (on `status` and /diagnostics at once), the parts are removed, and the run asks again
        after the next generation; a run whose last checkpoint cannot be written fails (exit 1)."""
        g = self.generation
        d = self.run.path / ".checkpoint_parts" / f"gen-{g:06d}"
        report = self.reports.get(g, {})
        pending = [k for k in (report.get("pending_kept") or "").split(";") if k]
        pending_rl = [k for k in (report.get("pending_rl") or "").split(";") if k]
        command = self.command("checkpoint", g, checkpoint_dir=str(d), expect_kept=pending, expect_rl=pending_rl)
        for n in STATEFUL:  # answers to an earlier try at this generation (before a restore) do not count
            self.acks.pop((n, g, "checkpoint"), None)
        self.send_control(command)
        self.trace("ckpt_out", str(g))
        missing = lambda: [n for n in STATEFUL if (n, g, "checkpoint") not in self.acks]  # noqa: E731
        deadline = time.monotonic() + 120.0
        lost = lambda: bool(self.lost_cause())  # noqa: E731
        try:
            while not wait_until(lambda: not missing(), self.retry, lost, self.changed):
                if lost() or time.monotonic() > deadline:
                    return self._checkpoint_failed(g, f"no answer from {missing()}")
                self.get_logger().warning(f"checkpoint of generation {g}: no answer from {missing()} after "
                                          f"{self.retry:g} s: asked again")  # the command or an answer was lost
                self.send_control(command)  # the same id: a node that already saved answers again, saving nothing
            bad = [self.acks[(n, g, "checkpoint")] for n in STATEFUL if not self.acks[(n, g, "checkpoint")]["ok"]]
            if bad:
                return self._checkpoint_failed(g, "; ".join(f"{a['node']}: {a['error']} ({a['path']})" for a in bad))
            self.trace("ckpt_acks", str(g))
            try:
                evo = _torch().load(d / "evolution.pt", weights_only=True)
                learner = _torch().load(d / "learner.pt", weights_only=True)
            except Exception as e:  # a part written but unreadable
                return self._checkpoint_failed(g, f"a part in {d} cannot be read ({type(e).__name__}: {e})")
            try:
                self.run.save_checkpoint(self.cfg, {"loop": evo["loop"], "evolution": evo["evolution"], "learner": learner["learner"]})
            except RunDirError as e:
                return self._checkpoint_failed(g, str(e))
        finally:
            shutil.rmtree(d, ignore_errors=True)  # the parts, joined or not (and a failed writer's leftovers)
        self.trace("ckpt_joined", str(g))
        if self.checkpoint_error:
            self.get_logger().warning(f"checkpoint of generation {g} written after a failure: {self.run.checkpoint_file}")
        self.checkpoint_error = ""
        self.get_logger().info(f"checkpoint of generation {g}: {self.run.checkpoint_file}")
        return True

    def command(self, name: str, generation: int, checkpoint_dir: str = "", **extra) -> dict:
        """A `control` command with an id of its own; sent again as it is (same id) when its answer is late,
        so a node that already did the work answers again without doing it twice."""
        self.command_serial += 1
        return {"command": name, "generation": generation, "checkpoint_dir": checkpoint_dir,
                "id": f"{name}-{generation}.{self.attempt}.{self.command_serial}", **extra}

    def _checkpoint_failed(self, g: int, why: str) -> bool:
        self.checkpoint_error = f"checkpoint of generation {g} failed: {why}"
        self.counters["checkpoint_failures"] = self.counters.get("checkpoint_failures", 0) + 1
        self.get_logger().error(f"{self.checkpoint_error}; asked again after the next generation")
        self.publish_status(self.checkpoint_error)
        self._heartbeat()  # /diagnostics now, at ERROR
        return False

    def diag_level(self) -> tuple[int, str]:
        if self.checkpoint_error:
            return DiagnosticStatus.ERROR, f"{self.state}; {self.checkpoint_error}"
        return super().diag_level()

    # ------------------------------------------------------------ a lost learner
    def learner_lost(self) -> bool:
        """The learner process exited (a spawned child), went silent, or a new learner process answers."""
        pid = int(self.node_values.get("learner", {}).get("pid", 0))
        if pid and not self.learner_pid:
            self.learner_pid = pid
        child = self.children.get("learner")
        return ((child is not None and child.poll() is not None) or self.node_states().get("learner") != "ok"
                or (bool(pid) and pid != self.learner_pid))

    def lost_cause(self) -> str:
        """Why the run must go back to the last checkpoint with a new learner ("learner lost", or "stalled
        (...)" for a lost message), or "" while it may go on."""
        if self.learner_lost():
            return "learner lost"
        stall = self.stalled()
        return f"stalled ({stall})" if stall else ""

    def stalled(self) -> str:
        """Why the run waits on a message that will not come, or "" (from the heartbeats; `stall_timeout`).
        The inputs of the learner and the filter have no retry of their own: a lost `kept`, RL rollout,
        `filter_decisions`, train or GO request or answer shows as one of these waits, and the run goes back
        to the last checkpoint as for a lost learner (the learner's state is past the checkpoint, so a new
        learner starts from it)."""
        t = self.stall_timeout
        if not t:
            return ""
        fresh = lambda n: self.node_values.get(n, {}) if self.seen.get(n, 0.0) > self.restored_at else {}  # noqa: E731
        ev, le = fresh("evolution"), fresh("learner")
        num = lambda v, k: float(v.get(k, 0.0))  # noqa: E731
        if num(le, "waiting_data_s") > t:
            return f"the learner has waited {num(le, 'waiting_data_s'):.0f} s for the data of a request"
        if ev.get("waiting") == "filter" and num(ev, "waiting_s") > t:
            return f"evolution has waited {num(ev, 'waiting_s'):.0f} s for the experience filter's decisions"
        if ev.get("waiting") == "learner" and num(ev, "waiting_s") > t and num(le, "idle_s") > t:
            return (f"evolution has waited {num(ev, 'waiting_s'):.0f} s for the learner, which has had no request in hand "
                    f"for {num(le, 'idle_s'):.0f} s")
        return ""

    def restart_learner(self, g: int, during: str = "", cause: str = "learner lost") -> None:
        """Generation g (or `during`: the checkpoint after it) lost its learner. Every node goes back to the
        last checkpoint (restore, attempt k+1), a learner started from that checkpoint joins (spawned here; with spawn:=false, started by hand), and
        the run continues from the checkpoint's generation; in strict mode to the same end as without the fault."""
        ckpt = self.run.checkpoint_file
        if not ckpt.exists():
            raise RuntimeError(f"{cause} during generation {g}, before the first checkpoint: start the run again")
        n = self.may_restart("learner")
        if not n:
            err = self.last_error("learner")
            raise RuntimeError(f"{cause} during generation {g}, the learner's restart number {self.extra['restart_limit'] + 1} "
                               f"within restart_window = {self.extra['restart_window']:.0f} s: the run stops"
                               + (f"; the learner's last error: {err}" if err else "") + f"; continue with resume:={self.run.path}")
        if n > 1:  # back-off: 2, 4, 8 ... s (at most 30) before a repeated restart
            time.sleep(min(30.0, 2.0 ** (n - 1)))
        loop = _torch().load(ckpt, weights_only=True)["trainer"]["loop"]
        c, frames = int(loop["generation"]), int(loop["frames"])
        self.attempt += 1
        self.run.write_state(attempt=self.attempt)
        self.counters["learner_restarts"] = self.attempt
        self.get_logger().error(f"{cause} during {during or f'generation {g}'}: every node goes back to the checkpoint of generation "
                                f"{c} ({ckpt}) and a new learner starts from it (restore {self.attempt})")
        restore = self.command("restore", c, checkpoint_dir=str(ckpt), attempt=self.attempt)
        old = self.children.get("learner")
        if old is not None and old.poll() is None:  # silent but alive: it must not answer for the new one
            old.kill()
            old.wait()
        old_pid = self.learner_pid
        self.send_control(restore)
        self.wait_ack("evolution", c, restore)
        if "learner" in self.children:
            self.spawn("learner", "learner", resume=str(ckpt))
        else:
            alive = "" if cause == "learner lost" else f"stop the learner (pid {old_pid}) and "
            self.get_logger().error(f"{alive}start the learner again from the checkpoint: ros2 run serl_ros learner --ros-args "
                                    f"--params-file {self.params_file} -r __ns:={self.ns} -p resume:={ckpt}")
        limit = float(self.extra["start_timeout"])
        values = lambda: self.node_values.get("learner", {})  # noqa: E731
        refused: set[str] = set()

        def joined() -> bool:
            v = values()
            if v.get("pid", old_pid) == old_pid or self.node_states().get("learner") != "ok":
                return False
            if v.get("resumed_generation") != c:
                if v["pid"] not in refused:
                    refused.add(v["pid"])
                    self.get_logger().error(f"learner pid {v['pid']} started from generation {v.get('resumed_generation')}, "
                                            f"not from the checkpoint of generation {c}: stop it and start it with -p resume:={ckpt}")
                return False
            return v.get("matched") == 1

        if not wait_until(joined, limit, self.stop_asked.is_set, self.changed):
            raise RuntimeError(f"no learner started from the checkpoint of generation {c} within start_timeout = {limit:.0f} s "
                               f"(its last heartbeat: {values() or 'none'}); continue with resume:={self.run.path}")
        self.learner_pid = values()["pid"]
        self.send_control(restore)
        self.wait_ack("learner", c, restore)
        self.run.truncate_metrics(c)
        self.generation, self.frames = c, frames
        self.reports.clear()
        self.restored_at = time.monotonic()  # heartbeats from before this say nothing about a stall now
        self.get_logger().warning(f"restored to generation {c}; continuing with a new learner (pid {self.learner_pid})")

    def rejoin(self) -> None:
        """A resumed run: every node goes back to the checkpoint (a restore, the run's next attempt), whether it
        was started from it (spawned, or by hand with resume:=) or is mid-run (nodes started by hand whose
        coordinator died and this one resumed the run): what they had in hand is stale, and they all count
        the same attempt as this coordinator."""
        self.attempt += 1
        self.run.write_state(attempt=self.attempt)
        c = self.generation
        restore = self.command("restore", c, checkpoint_dir=self.resume_file, attempt=self.attempt)
        self.get_logger().info(f"resumed run: every node goes back to the checkpoint of generation {c} (attempt {self.attempt})")
        self.send_control(restore)
        self.wait_ack("evolution", c, restore)
        self.wait_ack("learner", c, restore)
        self.restored_at = time.monotonic()

    def wait_ack(self, node: str, c: int, restore: dict) -> None:
        """The node's answer to `restore` (asked again every `command_retry` s); a refusal ends the run."""
        key = (node, c, "restore")
        self.acks.pop(key, None)
        deadline = time.monotonic() + float(self.extra["start_timeout"])
        while not wait_until(lambda: key in self.acks, self.retry, self.stop_asked.is_set, self.changed):
            if self.stop_asked.is_set() or time.monotonic() > deadline:
                raise RuntimeError(f"{node} did not confirm the restore to generation {c}; continue with resume:={self.run.path}")
            self.send_control(restore)
        if not self.acks[key]["ok"]:
            raise RuntimeError(f"{node} could not restore generation {c}: {self.acks[key]['error']}")

    def main_loop(self) -> None:
        try:
            self._main_loop()
        except Exception as e:  # report and stop the run rather than hang
            self.state = "failed"
            self.get_logger().error(f"coordinator failed: {type(e).__name__}: {e}")
            self.publish_status(str(e))
        finally:
            running = [n for n, p in self.children.items() if p.poll() is None]
            self.send_control(self.command("stop", self.generation))
            sent = time.monotonic()
            if self.final_plot:  # while the other nodes leave
                try:
                    self.run.plot(self.final_plot)
                except Exception as e:  # the children must still be stopped
                    self.get_logger().error(f"learning curve not drawn: {type(e).__name__}: {e}")
            if self.children:
                killed = self.stop_children()  # they leave on `stop` (this process stays up until they have)
                if killed:
                    self.get_logger().error(f"child process(es) {killed} did not leave within the grace period after "
                                            "`stop` and were killed (exit status 3)")
                    self.exit_code = self.exit_code or 3
                for n in running:  # e.g. a teardown that hung and was ended by the node's own watchdog (exit 1)
                    rc = self.children[n].returncode
                    if n not in killed and rc != 0:
                        why = f"; its log: {self.last_error(n)}" if self.last_error(n) else ""
                        self.get_logger().warning(f"child process {n} left with exit status {rc} after `stop`{why}")
            else:  # nodes started elsewhere: let `stop` reach them before this process leaves
                time.sleep(max(0.0, 0.5 - (time.monotonic() - sent)))
            if not self.leave_spin(timeout=5.0):  # no callback may write to the bag while it closes
                self.get_logger().error("a callback did not return within 5 s of the end of the run")
            if self.recorder is not None:
                self.recorder.close()
                self.get_logger().info(f"bag: {self.recorder.path} ({self.recorder.counts})")
        if self.state == "failed":  # a failed run exits 1, so a script can tell (the reason is logged above)
            raise SystemExit(1)
        if self.exit_code:
            raise SystemExit(self.exit_code)

    def _main_loop(self) -> None:
        cfg = self.cfg
        self.get_logger().info(f"{cfg.variant} on {cfg.env_id}, seed {cfg.seed}, {cfg.total_frames:,} frames, "
                               f"sync_mode {self.extra['sync_mode']} -> {self.run.path}")
        self.log_discovery()
        _torch()  # while the other nodes start (they were spawned, or are started elsewhere)
        if not wait_until(lambda: self.workers_ok() or bool(self.dead_children()), float(self.extra["start_timeout"]),
                          self.stop_asked.is_set) or self.dead_children():
            self.check_children()
            raise RuntimeError(f"nodes not up after {self.extra['start_timeout']:.0f} s: {self.node_states()}")
        if self.resume_file:
            self.rejoin()
        self.state = "running"
        t0, frames0 = time.perf_counter(), self.frames
        clock = CheckpointClock(cfg)
        plotted, plot_due = -1, False
        title = f"{cfg.variant} on {cfg.env_id} (seed {cfg.seed}, node system)"
        done = self.frames >= cfg.total_frames
        while not done and not self.stop_asked.is_set():
            if self.paused.is_set():
                self.state = "paused"
                if self.checkpoint_asked.is_set() and self.generation:  # between generations: now
                    self.checkpoint_asked.clear()
                    self.checkpoint()
                time.sleep(0.1)
                continue
            self.state = "running"
            g = self.generation + 1
            run_g = self.command("run_generation", g)
            self.send_control(run_g)
            started = asked = time.monotonic()
            cause = ""
            if plot_due:  # the last test's curve, drawn while generation g begins with rollouts: off the critical path
                self.run.plot(title)
                plotted, plot_due = self.generation, False
            limit = float(self.extra["generation_timeout"])
            while not wait_until(lambda: g in self.reports, 1.0, cond=self.changed):
                running = self.node_values.get("evolution", {}).get("state") == f"generation {g}"  # its heartbeat
                if time.monotonic() - asked > self.retry and not running:  # the command or the report was lost:
                    asked = time.monotonic()  # ask again (evolution runs a generation once and resends its report)
                    self.get_logger().warning(f"no report of generation {g} after {self.retry:g} s and evolution is "
                                              "not running it: asked again")
                    self.send_control(run_g)
                if limit and time.monotonic() - started > limit:
                    raise RuntimeError(f"generation {g} took more than generation_timeout = {limit:.0f} s (node logs in "
                                       f"{self.run.path}); continue with resume:={self.run.path}")
                cause = self.lost_cause()
                if cause:
                    break
                if any(n in self.dead_children() for n in REQUIRED):
                    self.check_children()
                self.replace_dead_workers()
                states = self.node_states()
                for n in REQUIRED:
                    if states.get(n) != "ok":
                        raise RuntimeError(f"node {n} is {states.get(n)} during generation {g}; continue the run with "
                                           f"resume:={self.run.path} from its last checkpoint")
            if g not in self.reports:  # the learner was lost, or a message: back to the last checkpoint, with a new learner
                self.restart_learner(g, cause=cause)
                clock.saved()
                plotted = -1
                continue
            self.replace_dead_workers()  # between generations too (a generation can be shorter than the waits above)
            row = self.reports[g]
            self.generation, self.frames = g, int(row["frames"])
            metrics = {k: (math.nan if row.get(k) is None else row[k]) for k in METRIC_COLUMNS}
            self.run.append_metrics(metrics)
            self.send_metrics({"generation": g, "row": {k: row.get(k) for k in METRIC_COLUMNS}})
            if self.recorder is not None:
                actor = self.actors.get(g)
                if row.get("synced") and actor is not None:
                    self.recorder.write("rl_actor", actor)
                # in place, from a snapshot: on_actor (the executor's thread) may add a newer one meanwhile
                for k in [k for k in list(self.actors) if k <= g]:
                    del self.actors[k]
            done = bool(row["done"])
            if metrics["test_score"] == metrics["test_score"]:
                self.test_score = metrics["test_score"]
                plot_due = True
            print(progress_line(SimpleNamespace(**metrics), cfg, t0, frames0), flush=True)
            if row.get("workers_lost"):
                self.get_logger().warning(f"rollout workers lost so far: {row['workers_lost']}")
            if clock.due(g, done) or self.checkpoint_error or self.checkpoint_asked.is_set() or self.stop_asked.is_set():
                self.checkpoint_asked.clear()
                if self.checkpoint():
                    clock.saved()
                elif (cause := self.lost_cause()) and not self.stop_asked.is_set():  # as during a generation: back
                    self.restart_learner(g, f"the checkpoint of generation {g}", cause)  # to the last checkpoint, and on
                    clock.saved()
                    plotted = -1
                    done = False
        if self.generation and (self.checkpoint_error or not done and not (
                self.run.checkpoint_file.exists() and
                _torch().load(self.run.checkpoint_file, weights_only=True)["trainer"]["loop"]["generation"] == self.generation)):
            self.checkpoint()  # the last one (again, if the last try failed)
        if self.checkpoint_error:
            raise RuntimeError(f"the last {self.checkpoint_error}; the newest checkpoint on disk is older "
                               f"({self.run.checkpoint_file}); continue with resume:={self.run.path} once the cause is fixed")
        if plotted != self.generation:  # once at the end, with every row (main_loop draws it after `stop`)
            self.final_plot = title
        self.state = "done" if done else "stopping"
        self.publish_status(f"final test score {self.test_score:.1f}" if done else f"stopped; continue with resume:={self.run.path}")
        print(f"coordinator: {self.state} after generation {self.generation}: {self.run.path}", flush=True)


def main(args=None) -> None:  # ends the process (exit_process)
    exit_process(run_node(Coordinator, args, own_signals=True))


if __name__ == "__main__":
    raise SystemExit(main())
