"""evolution: the population, the PPO operator selector, OPM and synchronization, and the generation loop.

It runs `serl_ros.core.loop.Trainer` — the same loop as `serl-train` — with three proxies instead of the
in-process parts: rollout workers (jobs out on each worker's own `~/jobs`, results back on `rollouts`; a job
whose worker goes silent is given to another one, a late duplicate result is ignored), the learner
(`learner_requests` / `learner_reports`, `go_requests` and `distil_requests` / `go_results`, `rl_actor`) and the
experience filter
(`filter_decisions`).

ROS surface (msg_schemas/): subscribes `rollouts`, `filter_decisions`, `learner_reports`, `go_results`,
`rl_actor`, `control`, `/diagnostics` (to know the workers and what the learner lacks); publishes
`<worker>/jobs` (one per worker), `learner_requests`, `go_requests`, `distil_requests`, `generation_reports`,
`checkpoint_acks`, and `rollouts` again for a reader that missed one (`data_retry`); heartbeat on `/diagnostics`.
One generation runs per `run_generation` command from the coordinator.

The results it took in (this generation's and the last one's) are kept: a worker that dies right after
sending a result may have reached evolution and not the experience filter or the learner (DDS delivers a
reliable message to each reader on its own, and a dead writer sends nothing again). A filter that has not
decided on a result after `data_retry` seconds, or a learner whose heartbeat names a result it has waited
that long for (`missing_data`), gets it again from evolution (`worker` = evolution on `rollouts`).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray

from ..codec import status_node
from ..core.learner import TrainReport
from ..core.loop import Trainer, shapes_for
from .base import SerlNode, wait_until
from .ids import with_attempt
from .process import exit_process, run_node
from .wire import RESENT_BY, result_from_message, rollout_message


class RemoteExecutor:
    """Runs jobs on the rollout workers that are alive (heard on /diagnostics within `worker_timeout`), each
    on the worker's own jobs topic (`~/jobs`), opened when the worker is first heard."""

    def __init__(self, node: "EvolutionNode", worker_timeout: float, job_retry: float = 0.0, in_flight: int = 4):
        self.node, self.timeout, self.retry, self.in_flight = node, worker_timeout, job_retry, in_flight
        self.workers: dict[str, float] = {}  # name → last heartbeat that said its discovery is complete (monotonic)
        self.sends: dict[str, object] = {}  # name → send() on that worker's own jobs topic
        self.resent = 0
        self.arrivals = 0  # results taken in so far: the run loop wakes on each, to hand out the next job
        self.results: dict[str, object] = {}
        self.wanted: set[str] = set()
        self.completed: set[str] = set()
        self.lost: list[str] = []
        self.duplicates = 0
        self.pids: dict[str, int] = {}  # name → the pid its heartbeats give
        self.restarted: set[str] = set()  # workers that failed or came back as a new process since the last look
        self.held: dict[str, object] = {}  # job id → result taken in, of this generation and the last (resend)
        self.send_again = node.publisher("rollouts")  # a held result, to a reader that missed it
        self.data_resent = 0

    def heartbeat(self, name: str, matched: bool, pid: int = 0, failed: bool = False) -> None:
        """A worker's heartbeat. The first opens its jobs topic; it gets jobs once its heartbeat says it has
        matched us (its jobs topic) and its listeners (`rollouts`), and our writer has matched its reader.
        A worker that says it failed is lost at once; one whose pid changed is a new process (a replacement
        under the same name): what the old one had in hand is given out again."""
        if name not in self.sends:
            try:
                self.sends[name] = self.node.publisher("jobs", to=name)
            except ValueError:  # not a ROS node name (a foreign heartbeat): no topic, no jobs
                return
        if pid and self.pids.get(name, pid) != pid:
            self.restarted.add(name)
        if pid:
            self.pids[name] = pid
        if failed:
            self.workers.pop(name, None)
            self.restarted.add(name)
            return
        if matched or name in self.workers:
            self.workers[name] = time.monotonic()

    def alive(self) -> list[str]:
        now = time.monotonic()
        # a snapshot (one C-level copy): heartbeats add workers from the executor's thread while the generation's
        # thread is in here, and iterating the dict itself would fail if one arrived between two items
        return sorted(w for w, t in list(self.workers.items())
                      if now - t < self.timeout and self.sends[w].endpoint.get_subscription_count() > 0)

    def note_silent(self) -> None:
        """A worker heard before whose last heartbeat is older than `worker_timeout` is lost, whether or not it
        held a job (one that dies between two generations gets none, and would go unreported); logged once.
        It counts as alive again if it is heard again; `lost` is the record of the run."""
        now = time.monotonic()
        for w, t in sorted(list(self.workers.items())):  # a snapshot, as in alive()
            if now - t >= self.timeout and w not in self.lost:
                self.lost.append(w)
                self.node.get_logger().error(f"rollout worker {w} lost (no heartbeat for {self.timeout:.0f} s); "
                                             f"it gets no jobs until it is heard again")

    def on_result(self, h: dict, seg: dict) -> None:
        if h["worker"] == RESENT_BY:
            return  # our own copy of a held result, for another reader
        self.node.trace("result_in", h["job_id"])
        with self.node.lock:
            jid = h["job_id"]
            if jid in self.wanted and jid not in self.results:
                self.results[jid] = result_from_message(h, seg)
                self.arrivals += 1
            elif jid in self.results or jid in self.completed:
                self.duplicates += 1  # a reassigned job's late first result: ignored
                self.node.get_logger().warning(f"ignored a late result of job {jid} from {h['worker']} (it ran "
                                               f"elsewhere; {self.duplicates} late results so far)")
            else:
                self.node.drop_stale("rollouts", f"job {jid} was never issued (or is from a run before a restart)", "job_id")

    def _publish(self, job, worker: str) -> None:
        self.node.trace("job_out", job.job_id)
        self.sends[worker]({"job_id": job.job_id, "seed": job.seed, "generation": job.generation,
                            "kind": job.kind.name.lower(), "index": job.index, "episodes": job.episodes,
                            "noise": job.noise, "worker": worker, "seed_generation": job.seed_generation},
                           {"params": job.params})

    def reset(self) -> None:
        """A restore: nothing issued before counts (its results are stale; the same ids come back with the attempt)."""
        self.results, self.wanted, self.completed, self.held = {}, set(), set(), {}

    def resend(self, ids, why: str) -> list[str]:
        """Publish the held results of these jobs on `rollouts` again (for `why`: the reader that lacks them);
        the ids sent (a result no longer held is not)."""
        with self.node.lock:
            found = [self.held[j] for j in ids if j in self.held]
        for r in found:
            self.send_again(*rollout_message(r, RESENT_BY))
        if found:
            self.data_resent += len(found)
            self.node.get_logger().warning(f"{why}: sent {', '.join(r.job_id for r in found)} again "
                                           f"({self.data_resent} results sent again so far)")
        return [r.job_id for r in found]

    def run(self, jobs: list) -> list:
        node = self.node
        for j in jobs:
            j.job_id = with_attempt(j.job_id, node.attempt)
        with node.lock:
            self.wanted |= {j.job_id for j in jobs}
        todo = list(jobs)
        assigned: dict[str, tuple[str, object, float]] = {}  # job_id → (worker, job, when sent)
        def done() -> bool:
            with node.lock:
                return all(j.job_id in self.results for j in jobs)

        while True:
            if done() or node.interrupted():
                break
            alive = set(self.alive())
            now = time.monotonic()
            with node.lock:
                restarted, self.restarted = self.restarted, set()
            for jid, (w, job, sent) in list(assigned.items()):
                if jid in self.results:
                    del assigned[jid]
                elif w in restarted:  # the process it went to failed or was replaced: its jobs are gone with it
                    del assigned[jid]
                    todo.insert(0, job)
                    node.get_logger().error(f"rollout worker {w} failed or restarted: job {jid} is given out again")
                elif self.retry and w in alive and now - sent > self.retry:  # a lost job or result: send it again
                    assigned[jid] = (w, job, now)
                    self.resent += 1
                    node.get_logger().warning(f"no result for job {jid} from {w} after {self.retry:.0f} s: sent again")
                    self._publish(job, w)
                elif w not in alive:  # its worker went silent: give the job to another one
                    del assigned[jid]
                    todo.insert(0, job)
                    if w not in self.lost:
                        self.lost.append(w)
                        node.get_logger().error(f"rollout worker {w} lost (no heartbeat for {self.timeout:.0f} s); "
                                                f"its jobs go to {sorted(alive) or 'the next worker that appears'}")
            load = {w: 0 for w in alive}
            for w, _, _ in assigned.values():
                if w in load:
                    load[w] += 1
            while todo and load and min(load.values()) < self.in_flight:
                w = min(load, key=lambda x: (load[x], x))
                job = todo.pop(0)
                assigned[job.job_id] = (w, job, time.monotonic())
                load[w] += 1
                self._publish(job, w)
            # until the next result arrives (a callback notifies), or 0.1 s for the worker checks above
            seen = self.arrivals
            wait_until(lambda: self.arrivals != seen or done(), 0.1, node.interrupted, node.changed)
        with node.lock:
            out = [self.results.pop(j.job_id) for j in jobs if j.job_id in self.results]
            self.wanted -= {j.job_id for j in jobs}
            self.completed |= {r.job_id for r in out}
            if out:  # the train request of g + 1 names the RL results and OPM trials of g
                oldest = min(r.generation for r in out) - 1
                self.held = {j: r for j, r in self.held.items() if r.generation >= oldest}
                self.held.update((r.job_id, r) for r in out)
        if len(out) != len(jobs):
            raise RuntimeError("stopped while jobs were running")
        return out


class RemoteLearner:
    """The learner node, through its request and report topics."""

    def __init__(self, node: "EvolutionNode"):
        self.node = node
        self.send_request = node.publisher("learner_requests")
        self.send_go = node.publisher("go_requests")
        self.send_distil = node.publisher("distil_requests")
        self.actor: np.ndarray | None = None
        self.actor_version = -1
        self.expected_version = 0
        self.reports: dict[str, dict] = {}
        self.go_results: dict[str, np.ndarray] = {}
        self.expect_rl: list[str] = []
        self.total_updates = 0
        self.n = 0
        self.waiting_for = ""
        self.go_wanted: set[str] = set()

    def reset(self) -> None:
        """A restore: a new learner process (started from the checkpoint) counts its versions from 0."""
        self.actor, self.actor_version, self.expected_version = None, -1, 0
        self.reports, self.go_results, self.go_wanted, self.expect_rl, self.waiting_for = {}, {}, set(), [], ""

    def on_actor(self, h: dict, seg: dict) -> None:
        with self.node.lock:
            if h["attempt"] < self.node.attempt:  # the learner's actor from before a restore, late
                return self.node.drop_stale("rl_actor", f"attempt {h['attempt']}; the run is at {self.node.attempt}", "attempt")
            if h["attempt"] > self.node.attempt:
                self.node.see_attempt(int(h["attempt"]))
            if h["version"] < self.actor_version:
                return self.node.drop_stale("rl_actor", f"version {h['version']}; have {self.actor_version}", "version")
            self.actor_version, self.actor = int(h["version"]), np.array(seg["params"].reshape(-1))
            self.total_updates = int(h["updates"])

    def on_report(self, f: dict) -> None:
        with self.node.lock:
            if f["request_id"] != self.waiting_for:
                return self.node.drop_stale("learner_reports", f"request {f['request_id']} was not asked for", "request_id")
            self.reports[f["request_id"]] = f

    def on_go(self, h: dict, seg: dict) -> None:
        with self.node.lock:
            if h["request_id"] not in self.go_wanted:
                return self.node.drop_stale("go_results", f"request {h['request_id']} was not asked for", "request_id")
            self.go_wanted.discard(h["request_id"])
            self.go_results[h["request_id"]] = np.array(seg["params"].reshape(-1))

    def _wait(self, pred) -> None:
        with self.node.waiting_on("learner"):
            if not wait_until(pred, None, self.node.interrupted, self.node.changed):
                raise RuntimeError("stopped while waiting for the learner")

    def actor_params(self) -> np.ndarray:
        self._wait(lambda: self.actor_version >= self.expected_version)
        return self.actor

    def add_rl(self, results: list) -> None:
        """The learner takes them off `rollouts` itself; the next train request names them (in this order)."""
        self.expect_rl += [r.job_id for r in results]

    def _check(self) -> int:
        """The attempt the requests go out under. Read before the check: a restore sets `aborting` before it
        moves the node to the new attempt, so an abandoned generation never sends under the new attempt's ids."""
        attempt = self.node.attempt
        if self.node.interrupted():  # a restore began: nothing more goes out for the abandoned generation
            raise RuntimeError("stopped before asking the learner")
        return attempt

    def train(self, frames: int, t_frac: float, expect_kept: list[str] = ()) -> TrainReport:
        attempt = self._check()
        self.n += 1
        rid = with_attempt(f"train-{self.node.trainer.generation}-{self.n}", attempt)
        self.waiting_for = rid
        self.send_request({"request_id": rid, "op": "train", "generation": self.node.trainer.generation, "frames": frames,
                           "t_frac": t_frac, "expect_kept": list(expect_kept), "expect_rl": self.expect_rl})
        self.expect_rl = []
        self.node.trace("train_out", rid)
        self._wait(lambda: rid in self.reports)
        self.node.trace("train_back", rid)
        with self.node.lock:
            f = self.reports.pop(rid)
        self.expected_version = int(f["actor_version"])
        self.total_updates = int(f["total_updates"])
        loss = f["critic_loss"]
        return TrainReport(int(f["updates"]), float(f["m"]) if f["m"] is not None else math.nan,
                           math.nan if loss is None else float(loss), int(f["rb_rl"]), int(f["rb_pop"]))

    def gradient_optimize_many(self, requests: list[tuple[int, np.ndarray]]) -> list[np.ndarray]:
        attempt = self._check()
        g = self.node.trainer.generation
        ids = []
        for pos, (j, params) in enumerate(requests):  # one group: the learner applies GO to all of them at once
            rid = with_attempt(f"go-{g}-{j}", attempt)
            ids.append(rid)
            with self.node.lock:
                self.go_wanted.add(rid)
            self.send_go({"request_id": rid, "generation": g, "index": j, "group": len(requests), "position": pos},
                         {"params": params})
        self.node.trace("go_out", f"go-{g}")
        self._wait(lambda: all(r in self.go_results for r in ids))
        self.node.trace("go_back", f"go-{g}")
        with self.node.lock:
            return [self.go_results.pop(r) for r in ids]

    def distill_many(self, requests: list) -> list[np.ndarray]:
        """pderl: the children of the distillation crossovers, made by the learner (answers on go_results)."""
        attempt = self._check()
        g = self.node.trainer.generation
        ids = []
        for slot, better, worse, states in requests:
            rid = with_attempt(f"distil-{g}-{slot}", attempt)
            ids.append(rid)
            with self.node.lock:
                self.go_wanted.add(rid)
            self.send_distil({"request_id": rid, "generation": g, "index": slot},
                             {"better": better, "worse": worse, "states": np.asarray(states, dtype=np.float32)})
        self.node.trace("distil_out", f"distil-{g}")
        self._wait(lambda: all(r in self.go_results for r in ids))
        self.node.trace("distil_back", f"distil-{g}")
        with self.node.lock:
            return [self.go_results.pop(r) for r in ids]

    @property
    def trained(self) -> bool:
        return self.total_updates > 0


class RemoteFilter:
    """The experience-filter node's decisions (it forwards accepted trajectories to the learner itself)."""

    def __init__(self, node: "EvolutionNode"):
        self.node = node
        self.decisions: dict[str, bool] = {}

    def on_decisions(self, f: dict) -> None:
        with self.node.lock:
            issued = self.node.remote_jobs.wanted | self.node.remote_jobs.completed
            for d in f["decisions"]:
                if d["job_id"] not in issued:
                    self.node.drop_stale("filter_decisions", f"job {d['job_id']} was never issued", "job_id")
                    continue
                self.decisions[d["job_id"]] = bool(d["accepted"])

    def decide(self, generation: int, phase: str, results: list) -> np.ndarray:
        """The filter's decisions on these results; undecided after `data_retry` seconds (the filter may never
        have had some of them: their worker died right after sending), the undecided ones go to it again."""
        ids = [r.job_id for r in results]
        node = self.node
        with node.waiting_on("filter"):
            while not wait_until(lambda: all(i in self.decisions for i in ids), node.data_retry or None,
                                 node.interrupted, node.changed):
                if node.interrupted():
                    raise RuntimeError("stopped while waiting for the experience filter")
                with node.lock:
                    undecided = [i for i in ids if i not in self.decisions]
                node.remote_jobs.resend(undecided, f"no decision of the experience filter on {len(undecided)} "
                                                   f"{phase} results after {node.data_retry:.0f} s")
        with self.node.lock:
            return np.array([self.decisions.pop(i) for i in ids], dtype=bool)


class EvolutionNode(SerlNode):
    ROLE = "evolution"

    def __init__(self):
        super().__init__("evolution")
        self.stopping = threading.Event()
        self.aborting = threading.Event()  # a restore: the generation in progress is abandoned
        self.interrupted = lambda: self.stopping.is_set() or self.aborting.is_set()
        self.remote_jobs = RemoteExecutor(self, float(self.extra["worker_timeout"]), float(self.extra["job_retry"]),
                                          int(self.extra["jobs_in_flight"]))
        self.data_retry = float(self.extra["data_retry"])
        self.asked_again: dict[str, float] = {}  # job id → when it was last sent again for the learner
        self.last_report: dict | None = None
        self.restored_attempt = 0  # the newest attempt whose restore ran here (the node's attempt can move first)
        self.learner = RemoteLearner(self)
        self.filter = RemoteFilter(self)
        self.trainer = Trainer(self.cfg, self.remote_jobs, self.learner, self.filter, shapes=shapes_for(self.cfg))
        if self.extra["resume"]:
            state = torch.load(self.extra["resume"], weights_only=True)["trainer"]
            self.trainer.load_loop_state(state["loop"])
            self.trainer.evolution.load_state_dict(state["evolution"])
            self.get_logger().info(f"resumed from {self.extra['resume']} at generation {self.trainer.generation}")
        s = self.trainer.shapes
        self.send_report = self.publisher("generation_reports")
        self.send_ack = self.publisher("checkpoint_acks")
        self.subscribe("rollouts", self.remote_jobs.on_result, {"obs_dim": s.obs_dim, "act_dim": s.act_dim})
        self.subscribe("filter_decisions", self.filter.on_decisions)
        self.subscribe("learner_reports", self.learner.on_report)
        self.subscribe("go_results", self.learner.on_go, {"n_params": s.n_params})
        self.actor_sub = self.subscribe("rl_actor", self.learner.on_actor, {"n_params": s.n_params})
        self.create_subscription(DiagnosticArray, "/diagnostics", self.on_diagnostics, self.schemas["diagnostics"].qos_profile())
        self.busy = False
        self.checkpoints: dict[str, dict | None] = {}  # the last checkpoint command's id → its answer (None: writing)
        self.todo: queue.Queue = queue.Queue()
        self.waiting = ("", 0.0)  # the node an answer is awaited from ("learner", "filter"), and since when
        self.state = "ready"

    @contextmanager
    def waiting_on(self, what: str):
        """The heartbeat says what this node waits for and for how long: the coordinator's stall check
        (`stall_timeout`) reads it. Jobs are not counted here: they have their own retry (`job_retry`)."""
        self.waiting = (what, time.monotonic())
        try:
            yield
        finally:
            self.waiting = ("", 0.0)

    def main_loop(self) -> None:
        """Generations in the main thread (torch is much slower outside it); ROS spins beside (run_node)."""
        while not self.stopping.is_set():
            self.todo.get()()  # blocks: an idle node wakes for nothing (shutdown puts a no-op)

    def on_diagnostics(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            name = status_node(st.name, self.ns)
            # a node's own heartbeat (not the coordinator's supervision entries), of this run (signed)
            if not name or "/" in name or not self.trusted(st):
                continue
            values = self.heartbeat_values(st)
            if values is not None and values.get("role") == "rollout_worker":
                with self.lock:
                    self.remote_jobs.heartbeat(name, values.get("matched") == 1,
                                               int(values.get("pid", 0)), values.get("state") == "failed")
            elif values is not None and values.get("role") == "learner" and values.get("missing_data"):
                self._learner_lacks(values["missing_data"].split(";"), float(values.get("waiting_data_s", 0.0)))

    def _learner_lacks(self, ids: list[str], waited: float) -> None:
        """The learner's request has waited `waited` s for these results: after `data_retry` s, the ones held
        go to it again (each at most once per `data_retry`)."""
        now = time.monotonic()
        if not self.data_retry or waited < self.data_retry:
            return
        due = [j for j in ids if now - self.asked_again.get(j, -math.inf) >= self.data_retry]
        sent = self.remote_jobs.resend(due, f"the learner has waited {waited:.0f} s for {len(ids)} results")
        self.asked_again = {j: t for j, t in self.asked_again.items() if now - t < 10 * self.data_retry}
        self.asked_again.update((j, now) for j in sent)

    def on_command(self, f: dict) -> None:
        cmd = f["command"]
        if cmd == "run_generation" and not self.busy and int(f["generation"]) == self.trainer.generation + 1:
            self.busy = True
            self.todo.put(self._generation)
        elif cmd == "run_generation" and not self.busy and self.last_report and self.last_report["generation"] == int(f["generation"]):
            self.send_report(self.last_report)  # asked again for a generation already run: its report was lost
        elif cmd == "checkpoint":
            threading.Thread(target=self._checkpoint, args=(f,), daemon=True).start()
        elif cmd == "restore" and int(f.get("attempt") or 0) > self.restored_attempt and self.state != "restoring":
            # (by the last restore run, not by self.attempt: the new learner's actor, or a job id of the new
            # attempt, can move the node to it before this command arrives, and it must still load the checkpoint)
            self.aborting.set()
            self.see_attempt(int(f["attempt"]))
            self.state = "restoring"  # until _restore answers: a copy of this command is not acknowledged before
            self.todo.put(lambda: self._restore(f))
        elif cmd == "restore" and self.state == "ready":  # asked again (its ack may be lost)
            self._restore_ack(f, True, "")
        elif cmd == "stop":
            self.stop()

    def _generation(self) -> None:
        released = False
        try:
            self.state = f"generation {self.trainer.generation + 1}"
            st = self.trainer.step()
            row = st.json_row()
            row["pending_kept"] = ";".join(self.trainer.pending_kept)
            row["pending_rl"] = ";".join(self.learner.expect_rl)  # the RL actor's evaluation: trained on at g + 1
            self.remote_jobs.note_silent()
            row["workers_lost"] = ";".join(self.remote_jobs.lost)
            row["done"] = int(self.trainer.done)
            self.last_report = {"generation": st.generation, "row": row, "attempt": self.attempt}
            # ready before the report goes out: the coordinator's next run_generation can come back at once, and
            # one that found us still busy would be ignored until command_retry
            self.state, self.busy, released = "ready", False, True
            self.send_report(self.last_report)
        except Exception as e:
            if self.aborting.is_set():  # (a restore's reset can also meet a wait just returned: KeyError and such)
                self.get_logger().warning(f"generation {self.trainer.generation} abandoned: the run goes back to a checkpoint")
            elif not isinstance(e, RuntimeError):
                raise
            elif not self.stopping.is_set():
                self.state = "failed"
                self.get_logger().error(f"generation failed: {e}")
        finally:
            if not released:
                self.busy = False

    def new_attempt(self, k: int) -> None:
        """Runs in the executor thread, before any message of the new attempt is handled."""
        with self.lock:
            self.remote_jobs.reset()
            self.learner.reset()
            self.filter.decisions = {}
            self.last_report = None
        # a new subscription gets the new learner's actor (transient local) even if it came before this reset
        # and was dropped as an old version
        self.destroy_subscription(self.actor_sub)
        self._subs = [e for e in self._subs if e[1] is not self.actor_sub]
        self.actor_sub = self.subscribe("rl_actor", self.learner.on_actor, {"n_params": self.trainer.shapes.n_params})

    def _restore(self, f: dict) -> None:
        """In the main thread, once the abandoned generation has returned: the checkpoint's loop and evolution."""
        try:
            path = self.run_path(f["checkpoint_dir"], "checkpoint")
            if path is None:
                raise PermissionError(f"refused: {f['checkpoint_dir']!r} is not this run's checkpoint")
            state = torch.load(path, weights_only=True)["trainer"]
            self.trainer.load_loop_state(state["loop"])
            self.trainer.evolution.load_state_dict(state["evolution"])
            ok, err = self.trainer.generation == int(f["generation"]), ""
            if not ok:
                err = f"{f['checkpoint_dir']} holds generation {self.trainer.generation}, not {f['generation']}"
        except Exception as e:  # report, do not die: the coordinator decides
            ok, err = False, f"{type(e).__name__}: {e}"
        self.aborting.clear()
        self.last_report = None
        if ok:
            self.restored_attempt = max(self.restored_attempt, int(f.get("attempt") or 0))
        self.state = "ready" if ok else "failed"
        self.get_logger().warning(f"restored to generation {f['generation']} from {f['checkpoint_dir']} (attempt {self.attempt})"
                                  if ok else f"restore failed: {err}")
        self._restore_ack(f, ok, err)

    def _restore_ack(self, f: dict, ok: bool, err: str) -> None:
        self.send_ack({"node": "evolution", "op": "restore", "generation": f["generation"], "path": f["checkpoint_dir"],
                       "ok": ok, "error": err})

    def _checkpoint(self, f: dict) -> None:
        """In a thread of its own (the loop state and the population do not change between generations)."""
        self.trace("ckpt_in", str(f["generation"]))
        with self.lock:
            if f["id"] in self.checkpoints:  # the same command again: the same answer (None: still writing)
                if self.checkpoints[f["id"]] is not None:
                    self.send_ack(self.checkpoints[f["id"]])
                return
            self.checkpoints = {f["id"]: None}
        d = self.run_path(f["checkpoint_dir"], "parts")
        path = (d or Path(str(f["checkpoint_dir"]))) / "evolution.pt"
        tmp = path.with_suffix(".tmp")
        try:
            if d is None:
                raise PermissionError("refused: not this run's checkpoint directory")
            self.fault("checkpoint", f["id"])
            d.mkdir(parents=True, exist_ok=True)
            torch.save({"loop": self.trainer.loop_state(), "evolution": self.trainer.evolution.state_dict()}, tmp)
            tmp.replace(path)
            self.trace("ckpt_saved", str(f["generation"]))
            ack = {"node": "evolution", "generation": f["generation"], "path": str(path), "ok": True, "error": ""}
        except Exception as e:  # report, do not die: the coordinator decides
            if d is not None:
                tmp.unlink(missing_ok=True)
            ack = {"node": "evolution", "generation": f["generation"], "path": str(path), "ok": False,
                   "error": f"{type(e).__name__}: {e}"}
        with self.lock:
            self.checkpoints[f["id"]] = ack
        self.send_ack(ack)

    def on_parameter(self, name: str, value) -> None:
        if name == "worker_timeout":
            self.remote_jobs.timeout = float(value)
        elif name == "job_retry":
            self.remote_jobs.retry = float(value)
        elif name == "data_retry":
            self.data_retry = float(value)

    def health(self) -> dict:
        return {"generation": self.trainer.generation, "frames": self.trainer.frames, "workers": ",".join(self.remote_jobs.alive()),
                "workers_lost": ",".join(self.remote_jobs.lost), "duplicate_results": self.remote_jobs.duplicates,
                "jobs_resent": self.remote_jobs.resent, "data_resent": self.remote_jobs.data_resent, "waiting": self.waiting[0],
                "waiting_s": round(time.monotonic() - self.waiting[1], 1) if self.waiting[0] else 0.0}

    def shutdown(self) -> None:
        self.stopping.set()
        self.todo.put(lambda: None)


def main(args=None) -> None:  # ends the process (exit_process)
    exit_process(run_node(EvolutionNode, args))


if __name__ == "__main__":
    raise SystemExit(main())
