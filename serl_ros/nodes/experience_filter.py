"""experience_filter: Algorithm 1 in the data path between the rollout workers and the learner.

ROS surface (msg_schemas/): subscribes `rollouts` (population kinds: evaluate, opm_basic, opm_opposite);
publishes `kept` (each accepted trajectory, forwarded) and `filter_decisions`; heartbeat on `/diagnostics`.
A result it has not decided on may come again from evolution (`data_retry`): the copy replaces the first.
The rule, and BF (this generation's best evaluated fitness, known once all N evaluations arrived, against
which its OPM trials are judged too), are `serl_ros.core.experience_filter.ExperienceFilter`, as in serl-train;
this node only gathers a generation's results off the wire and forwards what the rule keeps.
"""

from __future__ import annotations

from ..codec import CodecError
from ..core.experience_filter import ExperienceFilter
from ..core.rollout import shapes_for
from .base import SerlNode
from .process import exit_process, run_node
from .wire import result_from_message, rollout_message


class ExperienceFilterNode(SerlNode):
    ROLE = "experience_filter"

    def __init__(self):
        super().__init__("experience_filter")
        s = shapes_for(self.cfg)
        self.rule = ExperienceFilter(self.cfg.beta, self.cfg.variant_spec.experience_filter)
        self.n = self.cfg.population_size
        self.evaluations: dict[int, dict[int, object]] = {}  # generation → index → result
        self.waiting_opm: dict[int, dict[str, object]] = {}  # generation → job id → OPM trial (a copy sent again replaces)
        self.decided: set[str] = set()
        self.send_kept = self.publisher("kept")
        self.send_decisions = self.publisher("filter_decisions")
        self.subscribe("rollouts", self.on_rollout, {"obs_dim": s.obs_dim, "act_dim": s.act_dim})
        self.counters.update(accepted=0, rejected=0)
        self.state = "ready"

    def _forward(self, results, accepted, phase, generation) -> None:
        for r, ok in zip(results, accepted):
            self.decided.add(r.job_id)
            if ok:
                self.send_kept(*rollout_message(r, "experience_filter"))
        self.counters["accepted"] += int(accepted.sum())
        self.counters["rejected"] += int((~accepted).sum())
        self.send_decisions({"generation": generation, "phase": phase, "best_fitness": self.rule.best[generation], "decisions": [
            {"job_id": r.job_id, "index": r.index, "fitness": r.fitness, "accepted": bool(ok)} for r, ok in zip(results, accepted)]})

    def new_attempt(self, k: int) -> None:
        """The run went back to a checkpoint: the generations in progress are forgotten."""
        with self.lock:
            self.evaluations, self.waiting_opm, self.decided = {}, {}, set()
            self.rule.best = {}

    def on_rollout(self, h: dict, seg: dict) -> None:
        kind, g = h["kind"], int(h["generation"])
        if kind not in ("evaluate", "opm_basic", "opm_opposite") or not self.current(h["job_id"], "rollouts"):
            return
        with self.lock:
            if h["job_id"] in self.decided:
                return  # a late duplicate of a reassigned job
            best = self.rule.best
            newest = max(best) if best else -1
            if g < newest or (kind == "evaluate" and g in best):
                self.drop("rollouts", CodecError("stale", self.topic("rollouts"), f"generation {g}; deciding {newest}", "generation"))
                return
            r = result_from_message(h, seg)
            if kind == "evaluate":
                self.evaluations.setdefault(g, {})[r.index] = r
                if len(self.evaluations[g]) == self.n:
                    results = [self.evaluations[g][i] for i in sorted(self.evaluations[g])]
                    self._forward(results, self.rule.evaluations(g, [x.fitness for x in results])[0], "evaluate", g)
                    self.evaluations = {k: v for k, v in self.evaluations.items() if k > g}
                    for w in self.waiting_opm.pop(g, {}).values():
                        self._forward([w], self.rule.trials(g, [w.fitness]), "opm", g)
            elif g in best:
                self._forward([r], self.rule.trials(g, [r.fitness]), "opm", g)
            else:
                self.waiting_opm.setdefault(g, {})[r.job_id] = r


def main(args=None) -> None:  # ends the process (exit_process)
    exit_process(run_node(ExperienceFilterNode, args))


if __name__ == "__main__":
    raise SystemExit(main())
