"""learner: TD3, RB_rl and RB_pop, dynamic mixed sampling, and the gradient operator (`serl_ros.core.learner`).

ROS surface (msg_schemas/): subscribes `rollouts` (the RL agent's kinds), `kept`, `learner_requests`,
`go_requests`, `distil_requests` (pderl), `control`; publishes `learner_reports`, `go_results`, `rl_actor` (after every training step:
the actor that synchronization copies), `checkpoint_acks`; heartbeat on `/diagnostics`.

`sync_mode:=strict` trains exactly the updates owed when a train request arrives, after the data it names
has arrived, so results equal `serl-train`'s. `sync_mode:=async` answers at once and trains in the
background, between other requests, while the workers roll out.
"""

from __future__ import annotations

import queue
import threading
import time

import torch

from ..core.loop import apply_torch_threads, make_learner, shapes_for
from .base import SerlNode, wait_until
from .cores import CoreShare
from .ids import attempt_of
from .process import exit_process, run_node
from .wire import RESENT_BY, result_from_message


class LearnerNode(SerlNode):
    ROLE = "learner"
    CHUNK = 16  # async: updates between looks at the request queue

    def __init__(self):
        super().__init__("learner")
        self.mode = str(self.extra["sync_mode"])
        # strict: a fixed thread count (results equal serl-train's); async: as many as the cores nothing else
        # wants, chunk by chunk (the workers roll out meanwhile; see nodes/cores.py)
        self.share = CoreShare(self.cfg.torch_threads) if self.mode == "async" else None
        apply_torch_threads(self.cfg)
        self.shapes = shapes_for(self.cfg)
        try:
            self.core = make_learner(self.cfg, self.shapes)
        except ValueError as e:  # device=cuda without a GPU
            self.get_logger().fatal(str(e))
            raise SystemExit(2)
        self.resumed_generation = 0  # the generation of the checkpoint this process started from
        if self.extra["resume"]:
            state = torch.load(self.extra["resume"], weights_only=True)
            self.core.load_state_dict(state["trainer"]["learner"])
            self.resumed_generation = int(state["trainer"]["loop"]["generation"])
            self.get_logger().info(f"resumed from {self.extra['resume']} (generation {self.resumed_generation})")
        self.from_checkpoint = set(self.core.pending) | set(self.core.pending_rl)  # trajectories the checkpoint held
        self.rl_results: dict[str, object] = {}
        self.requests: queue.Queue = queue.Queue()
        self.go_groups: dict[tuple[int, int], dict[int, tuple[dict, dict]]] = {}  # (attempt, generation) → position → request
        self.version = 0
        self.owed = 0  # async: updates owed for the frames reported so far
        self.t_frac = 0.0
        self.send_report = self.publisher("learner_reports")
        self.send_go = self.publisher("go_results")
        self.send_actor = self.publisher("rl_actor")
        self.send_ack = self.publisher("checkpoint_acks")
        dims = {"obs_dim": self.shapes.obs_dim, "act_dim": self.shapes.act_dim}
        self.subscribe("rollouts", self.on_rollout, dims)
        self.subscribe("kept", self.on_kept, dims)
        self.last_train_gen = 0  # anything older is stale
        self.subscribe("learner_requests", self.on_request)
        self.subscribe("go_requests", self.on_go_request, {"n_params": self.shapes.n_params})
        self.subscribe("distil_requests", self.on_distil_request, {"n_params": self.shapes.n_params,
                                                                   "obs_dim": self.shapes.obs_dim})
        self._stop = threading.Event()
        self._interrupt = threading.Event()  # a restore: abandon the request in progress
        self.served = False  # a train or GO request done: this process is past the checkpoint it started from
        self.checkpoints: dict[str, dict] = {}  # the last checkpoint command's id → its answer
        self.publish_actor(generation=0)
        self.waiting_since, self.idle_since = 0.0, time.monotonic()
        self.missing: set[str] = set()  # the results the request in hand waits for (heartbeat: missing_data)
        self.state = "ready"

    # ------------------------------------------------------------ data in
    def on_rollout(self, h: dict, seg: dict) -> None:
        jid = h["job_id"]
        if h["worker"] == RESENT_BY:  # evolution's copy of a result, for the reader that lacks it
            with self.lock:
                if jid not in self.missing:
                    return  # (for the filter, or a second copy)
                self.missing.discard(jid)
                r = result_from_message(h, seg)
                if h["kind"] in ("rl", "rl_eval"):
                    self.rl_results.setdefault(jid, r)
                else:  # a trajectory the filter kept (the request names it): the filter's copy was lost
                    self.core.queue_population(r)
            return self.get_logger().warning(f"took {jid} from evolution (its first copy never came)")
        if h["kind"] in ("rl", "rl_eval") and self.current(jid, "rollouts"):
            with self.lock:
                self.rl_results.setdefault(jid, result_from_message(h, seg))

    def on_kept(self, h: dict, seg: dict) -> None:
        if not self.current(h["job_id"], "kept"):
            return
        # OPM trials of generation g are expected by the train request of g + 1, which may arrive first
        if h["generation"] < self.last_train_gen - 1:
            return self.drop_stale("kept", f"generation {h['generation']}; last training {self.last_train_gen}")
        with self.lock:
            self.core.queue_population(result_from_message(h, seg))

    def on_request(self, f: dict) -> None:
        if not self.current(f["request_id"], "learner_requests"):
            return
        if f["generation"] <= self.last_train_gen:  # one train request per generation
            return self.drop_stale("learner_requests", f"generation {f['generation']}; last training {self.last_train_gen}")
        self.last_train_gen = int(f["generation"])
        self.trace("train_in", f["request_id"])
        self.requests.put(("train", f))

    def on_go_request(self, h: dict, seg: dict) -> None:
        """A generation's GO requests are applied together (as serl-train does): held until all `group` of
        them are here, then queued as one piece of work, in `position` order."""
        if not self.current(h["request_id"], "go_requests"):
            return
        if h["generation"] < self.last_train_gen:
            return self.drop_stale("go_requests", f"generation {h['generation']}; last training {self.last_train_gen}")
        n, pos = int(h["group"]), int(h["position"])
        if pos >= n:
            return self.drop_stale("go_requests", f"position {pos} of a group of {n}", "position")
        key = (attempt_of(h["request_id"]), int(h["generation"]))
        with self.lock:
            self.go_groups = {k: g for k, g in self.go_groups.items() if k[1] >= self.last_train_gen}  # past ones
            group = self.go_groups.setdefault(key, {})
            sizes = {int(other["group"]) for other, _ in group.values()}
            if sizes and sizes != {n}:
                clash = f"a group of {n} where generation {key[1]}'s group is of {sizes.pop()}"
            else:
                clash = ""
                group[pos] = (h, seg)  # a copy sent again replaces the first
                if len(group) < n:
                    return
                del self.go_groups[key]
        if clash:
            return self.drop_stale("go_requests", clash, "group")
        self.requests.put(("go", [group[i] for i in range(n)]))

    def on_distil_request(self, h: dict, seg: dict) -> None:
        if not self.current(h["request_id"], "distil_requests"):
            return
        if h["generation"] < self.last_train_gen:
            return self.drop_stale("distil_requests", f"generation {h['generation']}; last training {self.last_train_gen}")
        self.requests.put(("distil", (h, seg)))

    def on_command(self, f: dict) -> None:
        if f["command"] in ("checkpoint", "stop"):  # in order, after the requests already queued
            self.requests.put((f["command"], f))
        elif f["command"] == "restore":
            self.see_attempt(int(f.get("attempt") or 0))
            self._interrupt.set()  # a request of the abandoned attempt may be waiting for data that never comes
            self.requests.put(("restore", f))

    def new_attempt(self, k: int) -> None:
        """The run went back to a checkpoint (the one this process started from): what arrived for the
        abandoned generations goes; what the checkpoint held stays."""
        with self.lock:
            self.rl_results = {j: r for j, r in self.rl_results.items() if attempt_of(j) >= k}
            self.go_groups = {key: g for key, g in self.go_groups.items() if key[0] >= k}
            self.core.pending = {j: r for j, r in self.core.pending.items() if j in self.from_checkpoint or attempt_of(j) >= k}
            self.core.pending_rl = {j: r for j, r in self.core.pending_rl.items()
                                    if j in self.from_checkpoint or attempt_of(j) >= k}

    def _restore(self, f: dict) -> None:
        """Back to the checkpoint of generation g: a learner that started from it and has not trained since is
        there already; any other loads it (this run's checkpoint only) and starts over from it, as a new
        learner process would (a coordinator that resumed the run finds this one mid-run)."""
        self._interrupt.clear()
        g = int(f["generation"])
        self.last_train_gen = g
        ok, err = True, ""
        if self.resumed_generation != g or self.served:
            path = self.run_path(f["checkpoint_dir"], "checkpoint")
            try:
                if path is None:
                    raise PermissionError(f"refused: {f['checkpoint_dir']!r} is not this run's checkpoint")
                state = torch.load(path, weights_only=True)["trainer"]
                if int(state["loop"]["generation"]) != g:
                    raise ValueError(f"{path} holds generation {state['loop']['generation']}, not {g}")
                with self.lock:
                    self.core.load_state_dict(state["learner"])
                    self.from_checkpoint = set(self.core.pending) | set(self.core.pending_rl)
                    self.owed, self.version = 0, 0  # (rl_results: new_attempt kept only this attempt's)
                    self.resumed_generation, self.served = g, False
                self.get_logger().warning(f"restored to generation {g} from {path}")
            except Exception as e:  # report, do not die: the coordinator decides
                ok, err = False, f"{type(e).__name__}: {e}"
        if ok:  # the actor of this attempt (evolution drops those of earlier attempts)
            self.publish_actor(generation=g)
        self.send_ack({"node": "learner", "op": "restore", "generation": f["generation"], "path": f["checkpoint_dir"],
                       "ok": ok, "error": err})

    def publish_actor(self, generation: int, attempt: int | None = None) -> None:
        """The actor, under `attempt` (default: the node's): a train request's actor goes out under the request's
        attempt, so one finished after a restore arrived is dropped as old rather than taken as the new attempt's."""
        self.send_actor({"version": self.version, "updates": self.core.td3.total_updates, "generation": generation,
                         "attempt": self.attempt if attempt is None else attempt},
                        {"params": self.core.actor_params()})

    # ------------------------------------------------------------ work
    def _take_rl(self, expect_rl: list[str]) -> None:
        """The named RL rollouts that arrived go to the core's queue (RB_rl at its next training step), in order."""
        with self.lock:
            self.core.add_rl([self.rl_results.pop(j) for j in expect_rl if j in self.rl_results])

    def _wait_for(self, expect_rl: list[str], expect_kept: list[str]) -> bool:
        def ready() -> bool:
            with self.lock:  # what is still missing: the heartbeat names it (evolution sends it again)
                self.missing = ({j for j in expect_rl if j not in self.rl_results and j not in self.core.pending_rl}
                                | set(self.core.missing(expect_kept)))
                return not self.missing

        stop = lambda: self._stop.is_set() or self._interrupt.is_set()  # noqa: E731
        self.waiting_since = time.monotonic()  # the heartbeat's waiting_data_s (the coordinator's stall check)
        try:
            while not wait_until(ready, 10.0, stop, self.changed):
                if stop():
                    return False
                with self.lock:
                    self.get_logger().warning(
                        f"waiting for data: rl {self.core.missing([j for j in expect_rl if j not in self.rl_results])}, "
                        f"kept {self.core.missing(expect_kept)[:5]}")
        finally:
            self.waiting_since = 0.0
            with self.lock:
                self.missing = set()
        return True

    def _train(self, f: dict) -> None:
        self.trace("train_start", f["request_id"])
        if not self._wait_for(f["expect_rl"], f["expect_kept"]):
            return
        self.trace("train_data", f["request_id"])
        self._take_rl(f["expect_rl"])
        with self.lock:
            g = int(f["generation"])
            self.rl_results = {k: v for k, v in self.rl_results.items() if v.generation >= g}  # foreign leftovers
            owed = self.core.admit(int(f["frames"]), f["expect_kept"])
        self.t_frac = float(f["t_frac"])
        if self.mode == "strict":
            loss = self.core.run_updates(owed, self.t_frac)
            rep = self.core.report(owed, self.t_frac, loss)
        else:
            # bounded lag: what earlier requests still owe is trained now; this request's updates run in the
            # background while the next generation rolls out (at most one generation behind)
            if self.owed:
                self._background(self.owed)
            self.owed = owed
            rep = self.core.report(self.counters.pop("updates_since_report", 0), self.t_frac, float("nan"))
        self.trace("train_done", f["request_id"])
        self.version += 1
        self.publish_actor(int(f["generation"]), attempt_of(f["request_id"]))
        self.send_report({"request_id": f["request_id"], "op": "train", "generation": f["generation"], "updates": rep.updates,
                          "m": rep.m, "critic_loss": None if rep.critic_loss != rep.critic_loss else rep.critic_loss,
                          "rb_rl": rep.rb_rl, "rb_pop": rep.rb_pop, "actor_version": self.version,
                          "total_updates": self.core.td3.total_updates})

    def _go(self, group: list[tuple[dict, dict]]) -> None:
        gid = f"go-{group[0][0]['generation']}"  # the group, as evolution traces it (go_out, go_back)
        self.trace("go_start", gid)
        if self.share is not None:
            # GO runs while evolution waits for it and the workers have nothing to do (OPM follows GO)
            self.trace("go_threads", str(self.share.adjust(second_look=True)))
        new = self.core.gradient_optimize_many([(h["index"], seg["params"].reshape(-1)) for h, seg in group])
        for (h, _), params in zip(group, new):
            self.send_go({"request_id": h["request_id"], "generation": h["generation"], "index": h["index"], "mean_q": None},
                         {"params": params})
        self.trace("go_done", gid)

    def _distil(self, h: dict, seg: dict) -> None:
        self.trace("distil_start", h["request_id"])
        child = self.core.distill(seg["better"].reshape(-1), seg["worse"].reshape(-1), seg["states"])
        self.send_go({"request_id": h["request_id"], "generation": h["generation"], "index": h["index"], "mean_q": None},
                     {"params": child})
        self.trace("distil_done", h["request_id"])

    def _checkpoint(self, f: dict) -> None:
        self.trace("ckpt_in", str(f["generation"]))
        if f["id"] in self.checkpoints:  # the same command again (its answer was late): the same answer, no new save
            return self.send_ack(self.checkpoints[f["id"]])
        d = self.run_path(f["checkpoint_dir"], "parts")
        if d is None:
            return self.send_ack({"node": "learner", "generation": f["generation"], "path": str(f["checkpoint_dir"]), "ok": False,
                                  "error": "refused: not this run's checkpoint directory"})
        if not self._wait_for(f.get("expect_rl") or [], f.get("expect_kept") or []):
            return
        self._take_rl(f.get("expect_rl") or [])  # the RL actor's last evaluation: in the checkpoint, as in serl-train's
        if self.owed:  # async: the frames reported so far are trained on before the state is kept
            self._background(self.owed)
        path = d / "learner.pt"
        tmp = path.with_suffix(".tmp")
        try:
            self.fault("checkpoint", f["id"])
            d.mkdir(parents=True, exist_ok=True)
            with self.lock:
                state = self.core.state_dict()
            torch.save({"learner": state, "generation": f["generation"]}, tmp)
            tmp.replace(path)
            self.trace("ckpt_saved", str(f["generation"]))
            ack = {"node": "learner", "generation": f["generation"], "path": str(path), "ok": True, "error": ""}
        except Exception as e:  # report, do not die: the coordinator decides
            tmp.unlink(missing_ok=True)
            ack = {"node": "learner", "generation": f["generation"], "path": str(path), "ok": False,
                   "error": f"{type(e).__name__}: {e}"}
        self.checkpoints = {f["id"]: ack}  # only the newest is asked again
        self.send_ack(ack)

    def main_loop(self) -> None:
        """Requests in arrival order, in the main thread (see run_node); async: background updates between."""
        while not self._stop.is_set():
            try:
                # blocks when nothing is owed: an idle learner wakes for nothing (shutdown puts "wake")
                what, f = self.requests.get_nowait() if self.owed else self.requests.get()
            except queue.Empty:
                if self.owed:  # async: train in the background between requests
                    self._background(min(self.owed, self.CHUNK))
                continue
            if what == "wake":
                continue
            self.state, self.idle_since = f"busy: {what}", 0.0
            head = f if what == "train" else f[0][0] if what == "go" else f[0] if what == "distil" else None
            if head is not None and attempt_of(head["request_id"]) < self.attempt:
                pass  # queued before a restore: abandoned
            elif what == "train":
                self.served = True
                self._train(f)
            elif what == "go":
                self.served = True
                self._go(f)
            elif what == "distil":
                self.served = True
                self._distil(*f)
            elif what == "checkpoint":
                self._checkpoint(f)
            elif what == "restore":
                self._restore(f)
            elif what == "stop":
                self.stop()
            self.state, self.idle_since = "ready", time.monotonic()

    def _background(self, n: int) -> None:
        """async: n of the updates owed, CHUNK at a time, each chunk with the torch threads the cores allow."""
        while n > 0:
            k = min(n, self.CHUNK)
            self.trace("chunk_threads", str(self.share.adjust()))
            self.core.run_updates(k, self.t_frac)
            self.owed -= k
            n -= k
            self.counters["updates_since_report"] = self.counters.get("updates_since_report", 0) + k

    def health(self) -> dict:
        now = time.monotonic()
        h = {"total_updates": self.core.td3.total_updates, "rb_rl": len(self.core.rb_rl), "rb_pop": len(self.core.rb_pop),
             "owed": self.owed, "mode": self.mode, "resumed_generation": self.resumed_generation,
             # for the coordinator's stall check: how long a request has waited for the data it names, and how
             # long this node has had no request in hand (background updates in async mode count as idle)
             "waiting_data_s": round(now - self.waiting_since, 1) if self.waiting_since else 0.0,
             "idle_s": round(now - self.idle_since, 1) if self.state == "ready" and self.requests.empty() else 0.0}
        with self.lock:
            missing = sorted(self.missing)
        text = ""  # as many as fit the contract's 2,000 characters; the rest once these came
        for j in missing:
            if len(text) + len(j) + 1 > 2000:
                break
            text = f"{text};{j}" if text else j
        h["missing_data"] = text
        if self.share is not None:  # async: chunks of updates run at each torch thread count so far
            h["chunks_by_threads"] = " ".join(f"{t}:{c}" for t, c in sorted(self.share.history.items()))
        return h

    def shutdown(self) -> None:
        self._stop.set()
        self.requests.put(("wake", None))


def main(args=None) -> None:  # ends the process (exit_process)
    exit_process(run_node(LearnerNode, args))


if __name__ == "__main__":
    raise SystemExit(main())
