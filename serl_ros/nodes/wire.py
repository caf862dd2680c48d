"""Trajectories as messages: a `JobResult` as the `rollouts` / `kept` header and segments, and back."""

from __future__ import annotations


RESENT_BY = "evolution"  # `worker` of a result that evolution sends again to a reader that missed it


def rollout_message(result, worker: str) -> tuple[dict, dict]:
    """A JobResult as the `rollouts` / `kept` header and segments (all episodes concatenated)."""
    import numpy as np

    eps = result.episodes
    cat = lambda f: np.concatenate([getattr(e, f) for e in eps])  # noqa: E731
    header = {"job_id": result.job_id, "generation": result.generation, "kind": result.kind.name.lower(),
              "index": result.index, "worker": worker, "returns": [e.ret for e in eps],
              "lengths": [e.length for e in eps], "truncated": [e.truncated for e in eps]}
    return header, {"obs": cat("obs"), "act": cat("act"), "rew": cat("rew"), "next_obs": cat("next_obs"), "done": cat("done")}


def result_from_message(h: dict, seg: dict):
    """The inverse of `rollout_message` (copies out of the message buffer)."""
    import numpy as np

    from ..core.rollout import Episode, EpisodeKind, JobResult

    eps, at = [], 0
    for ret, n, trunc in zip(h["returns"], h["lengths"], h["truncated"]):
        sl = slice(at, at + n)
        eps.append(Episode(np.array(seg["obs"][sl]), np.array(seg["act"][sl]), np.array(seg["rew"][sl]).reshape(-1),
                           np.array(seg["next_obs"][sl]), np.array(seg["done"][sl]).reshape(-1), float(ret), bool(trunc)))
        at += n
    return JobResult(h["job_id"], int(h["generation"]), EpisodeKind[h["kind"].upper()], int(h["index"]), eps)
