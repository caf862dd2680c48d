"""Online PPO operator selector of SERL-OS-EF (paper Section III-C, eq. 19-20, Table IV).

Each iteration t, for each subpopulation i (sub 0 = better half, sub 1 = worse half) the selector picks one
operator: action 0 = OPM (opposite-based proximal mutation), action 1 = GO (gradient optimization).

The loop drives it like this, once per iteration t, for each sub i::

    s = selector.observe(i, fitness_of_sub_i, fitness_of_population)      # eq. 19 state S_t^i
    if t > 0:
        selector.reward(i, operator_reward(fb, fa, t / T), next_state=s)  # eq. 20 for the action at t-1
    a = selector.act(i, s)                                                # OPM or GO for sub i at t

``reward`` closes sub i's pending transition (s_{t-1}, a_{t-1}, R, s_t); the reward and the next state
arrive together, so every transition can bootstrap with V(s_t). Once ``steps_per_update`` transitions
(both subs together) are complete, one PPO update runs and the buffer is emptied.

Choices the paper leaves open (see also the project's docs/algorithm.md):

- State, eq. 19: each of the six raw features is min-max normalized over its values at the last three
  iterations (fewer at the start). A feature whose values in the window are all equal (always the case at
  the first iteration) normalizes to 0.5, the middle of [0, 1], rather than dividing by zero.
  FBD and FAD are 0 at a sub's first iteration.
- Reward normalization: eq. 20 gives rewards in the thousands on MuJoCo, which would swamp the critic and
  the advantage scale. Each raw R first updates a running mean/variance (Welford), then
  R_norm = clip((R - mean) / sqrt(var + 1e-8), -reward_clip, reward_clip). The very first reward therefore
  normalizes to 0 (its own mean, zero variance).
- GAE: each sub is its own sequence (its transitions in buffer order). Transitions never terminate.
  V(s) and V(s') are recomputed with the current critic at update time, so one critic scores both ends of
  every TD error (a transition acted before an update and closed after it would otherwise mix two
  critics). old log-probabilities stay the ones recorded at ``act``: they are the behaviour policy's.
- Loss (SB3 form): -clipped surrogate + vf_coef * MSE(V, returns) - ent_coef * entropy, one Adam over actor
  and critic, global grad-norm clip. Advantages normalized per minibatch (skipped for a minibatch of 1).
  No value clipping (Table IV lists none); ent_coef 0 (Table IV lists no entropy bonus).
- Initialization (Table IV is silent): orthogonal, gain sqrt(2) for hidden layers, 0.01 for the policy head,
  1.0 for the value head, zero biases (the usual PPO init, Andrychowicz et al. 2021). The small policy head
  makes both operators start at probability ~0.5, so no seed starts with a built-in operator preference.
- Randomness: network init uses ``torch.random.fork_rng`` + ``manual_seed(seed)`` (global RNG untouched);
  action sampling and minibatch shuffling use the selector's own ``torch.Generator``.

``state_dict`` holds only tensors, numbers, strings, None, lists, tuples and dicts, so a checkpoint loads
with ``torch.load(..., weights_only=True)`` and the run continues exactly. This module never imports rclpy.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from .adam import Adam

__all__ = [
    "OPM",
    "GO",
    "OPERATOR_NAMES",
    "STATE_DIM",
    "PPOConfig",
    "normalize_window",
    "operator_reward",
    "compute_gae",
    "gae_per_subpop",
    "ppo_clip_objective",
    "RunningMeanStd",
    "PPOSelector",
]

OPM, GO = 0, 1
OPERATOR_NAMES = ("opm", "go")
STATE_DIM = 6  # (FB^i, FA^i, FBD^i, FAD^i, FB^pop, FA^pop)
WINDOW = 3  # eq. 19 normalizes over iterations t-2, t-1, t
_STATE_DICT_VERSION = 1


@dataclass
class PPOConfig:
    """Every PPO-selector hyperparameter; defaults from the paper's Table IV where it gives one."""

    hidden: tuple[int, int] = (64, 32)
    lr: float = 3e-4
    gamma: float = 0.99
    clip: float = 0.2
    gae_lambda: float = 0.95
    epochs: int = 4
    minibatch: int = 5
    steps_per_update: int = 20  # completed transitions, both subpopulations together
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    reward_clip: float = 10.0  # bound on the normalized reward


# --------------------------------------------------------------------------------------------------------
# The equations, as pure functions
# --------------------------------------------------------------------------------------------------------


def normalize_window(history: np.ndarray) -> np.ndarray:
    """Eq. 19: the newest row of ``history`` min-max normalized, per feature, over the rows given.

    history: (k, 6) with 1 <= k <= 3, rows oldest -> newest (iterations t-k+1 .. t).
    Returns (6,) float64: (x_t - min) / (max - min) per column; 0.5 where max == min.
    """
    h = np.asarray(history, dtype=np.float64)
    if h.ndim != 2 or h.shape[1] != STATE_DIM or not 1 <= h.shape[0] <= WINDOW:
        raise ValueError(f"history must have shape (k<={WINDOW}, {STATE_DIM}) with k >= 1, got {h.shape}")
    if not np.all(np.isfinite(h)):
        raise ValueError(f"history holds a non-finite value: {h.tolist()}")
    lo, hi, x = h.min(axis=0), h.max(axis=0), h[-1]
    span = hi - lo
    flat = span == 0.0
    out = np.where(flat, 0.5, (x - lo) / np.where(flat, 1.0, span))
    return out


def operator_reward(fb: float, fa: float, t_frac: float) -> float:
    """Eq. 20: R = 0.5 * (FB + FA) + (t/T) * (FB - FA).

    fb, fa: best and mean fitness of the individuals a subpopulation held when the action was taken,
    measured at the next iteration. t_frac = t/T (frames so far / total frames) is clipped to [0, 1]:
    the last iteration may overshoot the frame budget by part of an episode.
    """
    w = min(max(float(t_frac), 0.0), 1.0)
    return 0.5 * (float(fb) + float(fa)) + w * (float(fb) - float(fa))


def compute_gae(
    rewards: Sequence[float] | np.ndarray,
    values: Sequence[float] | np.ndarray,
    next_values: Sequence[float] | np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalized advantage estimation over one sequence without terminals.

    delta_k = r_k + gamma * V(s'_k) - V(s_k);  A_k = delta_k + gamma * lam * A_{k+1}  (A_n = 0);
    returns_k = A_k + V(s_k). All inputs (n,); outputs (n,) float64 each.
    ``next_values[k]`` = V(s'_k), so the last step bootstraps with the value of its own next state.
    """
    r = np.asarray(rewards, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    nv = np.asarray(next_values, dtype=np.float64)
    if not (r.shape == v.shape == nv.shape and r.ndim == 1):
        raise ValueError(f"rewards, values, next_values must be 1-D of one length: {r.shape} {v.shape} {nv.shape}")
    deltas = r + gamma * nv - v
    adv = np.zeros_like(deltas)
    running = 0.0
    for k in range(len(deltas) - 1, -1, -1):
        running = deltas[k] + gamma * lam * running
        adv[k] = running
    return adv, adv + v


def gae_per_subpop(
    subs: Sequence[int] | np.ndarray,
    rewards: Sequence[float] | np.ndarray,
    values: Sequence[float] | np.ndarray,
    next_values: Sequence[float] | np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """``compute_gae`` on each subpopulation's own sequence of an interleaved buffer.

    subs[k] is the sub of buffer transition k; each sub's transitions, in buffer order, form one sequence.
    Returns advantages and returns (n,) aligned with the buffer.
    """
    subs = np.asarray(subs)
    r = np.asarray(rewards, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    nv = np.asarray(next_values, dtype=np.float64)
    adv = np.zeros(len(subs), dtype=np.float64)
    ret = np.zeros(len(subs), dtype=np.float64)
    for sub in np.unique(subs):
        idx = np.flatnonzero(subs == sub)
        adv[idx], ret[idx] = compute_gae(r[idx], v[idx], nv[idx], gamma, lam)
    return adv, ret


def ppo_clip_objective(
    new_logp: torch.Tensor, old_logp: torch.Tensor, adv: torch.Tensor, clip: float
) -> torch.Tensor:
    """PPO's clipped surrogate (to be maximized), mean over the batch.

    ratio = exp(new_logp - old_logp);  L = mean(min(ratio * A, clip(ratio, 1 - clip, 1 + clip) * A)).
    """
    ratio = torch.exp(new_logp - old_logp)
    return torch.min(ratio * adv, torch.clamp(ratio, 1.0 - clip, 1.0 + clip) * adv).mean()


class RunningMeanStd:
    """Running mean and (population) variance of a scalar stream, Welford's algorithm.

    Before any sample: mean 0, var 1. ``var`` equals ``np.var`` (ddof=0) of everything seen.
    """

    def __init__(self) -> None:
        self.count = 0
        self.mean = 0.0
        self._m2 = 0.0  # sum of squared deviations from the running mean

    @property
    def var(self) -> float:
        return self._m2 / self.count if self.count > 0 else 1.0

    def update(self, x: float | Sequence[float] | np.ndarray) -> None:
        for xi in np.asarray(x, dtype=np.float64).reshape(-1):
            xi = float(xi)
            self.count += 1
            delta = xi - self.mean
            self.mean += delta / self.count
            self._m2 += delta * (xi - self.mean)

    def normalize(self, x: float, clip: float) -> float:
        """clip((x - mean) / sqrt(var + 1e-8), -clip, clip) with the current statistics."""
        z = (float(x) - self.mean) / math.sqrt(self.var + 1e-8)
        return min(max(z, -clip), clip)

    def state_dict(self) -> dict:
        return {"count": self.count, "mean": self.mean, "m2": self._m2}

    def load_state_dict(self, d: dict) -> None:
        self.count, self.mean, self._m2 = int(d["count"]), float(d["mean"]), float(d["m2"])


# --------------------------------------------------------------------------------------------------------
# Networks
# --------------------------------------------------------------------------------------------------------


def _mlp(in_dim: int, out_dim: int, hidden: Sequence[int], out_gain: float) -> nn.Sequential:
    """Linear, ReLU, ..., Linear; orthogonal init (gain sqrt(2) hidden, ``out_gain`` last), zero biases."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        lin = nn.Linear(d, h)
        nn.init.orthogonal_(lin.weight, gain=math.sqrt(2.0))
        nn.init.zeros_(lin.bias)
        layers += [lin, nn.ReLU()]
        d = h
    head = nn.Linear(d, out_dim)
    nn.init.orthogonal_(head.weight, gain=out_gain)
    nn.init.zeros_(head.bias)
    layers.append(head)
    return nn.Sequential(*layers)


# --------------------------------------------------------------------------------------------------------
# The selector
# --------------------------------------------------------------------------------------------------------


def _as_state(state: np.ndarray) -> np.ndarray:
    s = np.asarray(state, dtype=np.float64).reshape(-1)
    if s.shape != (STATE_DIM,) or not np.all(np.isfinite(s)):
        raise ValueError(f"a state is {STATE_DIM} finite numbers, got {np.asarray(state).tolist()}")
    return s.copy()


def _t64(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.array(a, dtype=np.float64))


class PPOSelector:
    """Online PPO choosing OPM or GO for each subpopulation (see the module docstring for the protocol).

    Networks (Table IV): actor 6 -> 64 -> 32 -> 2 logits, critic 6 -> 64 -> 32 -> 1, ReLU, one Adam.
    """

    def __init__(self, cfg: PPOConfig, seed: int, n_subpops: int = 2):
        if n_subpops < 1:
            raise ValueError(f"n_subpops must be >= 1, got {n_subpops}")
        if cfg.steps_per_update < 1 or cfg.minibatch < 1 or cfg.epochs < 1:
            raise ValueError(f"steps_per_update, minibatch and epochs must be >= 1: {cfg}")
        self.cfg = cfg
        self.seed = int(seed)
        self.n_subpops = int(n_subpops)
        hidden = tuple(int(h) for h in cfg.hidden)
        # Own RNG stream for init; the caller's global torch RNG is neither read nor advanced.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.actor = _mlp(STATE_DIM, len(OPERATOR_NAMES), hidden, out_gain=0.01)
            self.critic = _mlp(STATE_DIM, 1, hidden, out_gain=1.0)
        self.optimizer = Adam(  # torch.optim.Adam's default update (core/adam.py)
            list(self.actor.parameters()) + list(self.critic.parameters()), lr=cfg.lr
        )
        self.generator = torch.Generator().manual_seed(self.seed)
        self.reward_rms = RunningMeanStd()
        self._history: list[list[list[float]]] = [[] for _ in range(self.n_subpops)]  # raw rows, <= 3 each
        self._pending: list[dict | None] = [None] * self.n_subpops
        self._buffer: list[dict] = []  # completed transitions, in order of completion
        self._last_probs: list[np.ndarray | None] = [None] * self.n_subpops
        self._n_updates = 0
        self.last_update_stats: dict[str, float] = {}

    # ---- protocol ----------------------------------------------------------------------------------

    def observe(self, sub: int, fitness_sub: np.ndarray, fitness_pop: np.ndarray) -> np.ndarray:
        """Record iteration t's raw features of ``sub`` and return its eq.-19 state (6,) float64.

        fitness_sub: fitness of the individuals now in ``sub``; fitness_pop: of the whole population.
        Raw features (FB^i, FA^i, FBD^i, FAD^i, FB^pop, FA^pop): best and mean of the sub, their change
        since the sub's previous observation (0 the first time), best and mean of the population.
        Call once per sub per iteration.
        """
        self._check_sub(sub)
        fs = np.asarray(fitness_sub, dtype=np.float64).reshape(-1)
        fp = np.asarray(fitness_pop, dtype=np.float64).reshape(-1)
        if fs.size == 0 or fp.size == 0:
            raise ValueError("fitness_sub and fitness_pop must be non-empty")
        if not (np.all(np.isfinite(fs)) and np.all(np.isfinite(fp))):
            raise ValueError("fitness values must be finite")
        fb, fa = float(fs.max()), float(fs.mean())
        hist = self._history[sub]
        if hist:
            fbd, fad = fb - hist[-1][0], fa - hist[-1][1]
        else:
            fbd, fad = 0.0, 0.0
        hist.append([fb, fa, fbd, fad, float(fp.max()), float(fp.mean())])
        del hist[:-WINDOW]
        return normalize_window(np.array(hist))

    def act(self, sub: int, state: np.ndarray) -> int:
        """Sample an operator (OPM = 0, GO = 1) for ``sub`` in ``state``; record the pending transition.

        Raises if ``sub`` still has a pending transition: ``reward`` must close it first.
        """
        self._check_sub(sub)
        if self._pending[sub] is not None:
            raise RuntimeError(f"sub {sub} has a pending transition; call reward() before act()")
        s = _as_state(state)
        with torch.no_grad():
            x = torch.as_tensor(s, dtype=torch.float32).unsqueeze(0)
            logits = self.actor(x)[0]
            probs = torch.softmax(logits, dim=-1)
            action = int(torch.multinomial(probs, 1, generator=self.generator).item())
            logp = float(torch.log_softmax(logits, dim=-1)[action].item())
            value = float(self.critic(x)[0, 0].item())
        self._pending[sub] = {"sub": int(sub), "state": s, "action": action, "logp": logp, "value": value}
        self._last_probs[sub] = probs.numpy().astype(np.float64)
        return action

    def reward(self, sub: int, raw_reward: float, next_state: np.ndarray) -> None:
        """Close ``sub``'s pending transition with eq.-20 reward ``raw_reward`` and its next state.

        The raw reward updates the running statistics and is stored normalized. Without a pending
        transition (the first iteration) this does nothing. Runs a PPO update once ``steps_per_update``
        transitions are complete.
        """
        self._check_sub(sub)
        pending = self._pending[sub]
        if pending is None:
            return
        r = float(raw_reward)
        if not math.isfinite(r):
            raise ValueError(f"reward must be finite, got {raw_reward}")
        s_next = _as_state(next_state)
        self.reward_rms.update(r)
        pending["raw_reward"] = r
        pending["reward"] = self.reward_rms.normalize(r, self.cfg.reward_clip)
        pending["next_state"] = s_next
        self._buffer.append(pending)
        self._pending[sub] = None
        if len(self._buffer) >= self.cfg.steps_per_update:
            self._update()
            self._buffer = []

    # ---- PPO update ---------------------------------------------------------------------------------

    def _update(self) -> None:
        cfg, buf = self.cfg, self._buffer
        n = len(buf)
        states = torch.tensor(np.stack([tr["state"] for tr in buf]), dtype=torch.float32)
        next_states = torch.tensor(np.stack([tr["next_state"] for tr in buf]), dtype=torch.float32)
        actions = torch.tensor([tr["action"] for tr in buf], dtype=torch.int64)
        old_logp = torch.tensor([tr["logp"] for tr in buf], dtype=torch.float32)
        with torch.no_grad():
            values = self.critic(states)[:, 0].double().numpy()
            next_values = self.critic(next_states)[:, 0].double().numpy()
        adv_np, ret_np = gae_per_subpop(
            [tr["sub"] for tr in buf], [tr["reward"] for tr in buf], values, next_values, cfg.gamma, cfg.gae_lambda
        )
        adv_all = torch.tensor(adv_np, dtype=torch.float32)
        ret_all = torch.tensor(ret_np, dtype=torch.float32)
        params = list(self.actor.parameters()) + list(self.critic.parameters())

        sums = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "approx_kl": 0.0, "clip_fraction": 0.0}
        n_mb = 0
        for _ in range(cfg.epochs):
            perm = torch.randperm(n, generator=self.generator)
            for start in range(0, n, cfg.minibatch):
                mb = perm[start : start + cfg.minibatch]
                logits = self.actor(states[mb])
                logp_all = F.log_softmax(logits, dim=-1)
                new_logp = logp_all.gather(1, actions[mb].unsqueeze(1))[:, 0]
                entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
                adv = adv_all[mb]
                if len(mb) > 1:
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                policy_loss = -ppo_clip_objective(new_logp, old_logp[mb], adv, cfg.clip)
                value_loss = F.mse_loss(self.critic(states[mb])[:, 0], ret_all[mb])
                loss = policy_loss + cfg.vf_coef * value_loss - cfg.ent_coef * entropy
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
                self.optimizer.step()
                with torch.no_grad():
                    log_ratio = new_logp - old_logp[mb]
                    sums["policy_loss"] += float(policy_loss)
                    sums["value_loss"] += float(value_loss)
                    sums["entropy"] += float(entropy)
                    sums["approx_kl"] += float(((log_ratio.exp() - 1.0) - log_ratio).mean())
                    sums["clip_fraction"] += float(((log_ratio.exp() - 1.0).abs() > cfg.clip).float().mean())
                n_mb += 1
        self._n_updates += 1
        self.last_update_stats = {k: v / n_mb for k, v in sums.items()}
        self.last_update_stats["mean_raw_reward"] = float(np.mean([tr["raw_reward"] for tr in buf]))

    # ---- inspection ---------------------------------------------------------------------------------

    @property
    def n_updates(self) -> int:
        """PPO updates run so far."""
        return self._n_updates

    @property
    def n_buffered(self) -> int:
        """Completed transitions waiting for the next update."""
        return len(self._buffer)

    def last_probs(self, sub: int) -> np.ndarray:
        """(P(OPM), P(GO)) of ``sub``'s last ``act``; NaNs before its first one."""
        self._check_sub(sub)
        p = self._last_probs[sub]
        return np.full(len(OPERATOR_NAMES), np.nan) if p is None else p.copy()

    def history(self, sub: int) -> np.ndarray:
        """The raw feature rows (k <= 3, 6) of ``sub``, oldest first."""
        self._check_sub(sub)
        return np.array(self._history[sub], dtype=np.float64).reshape(-1, STATE_DIM)

    def _check_sub(self, sub: int) -> None:
        if not 0 <= int(sub) < self.n_subpops:
            raise IndexError(f"sub must be in [0, {self.n_subpops}), got {sub}")

    # ---- checkpointing ------------------------------------------------------------------------------

    @staticmethod
    def _transition_to_dict(tr: dict) -> dict:
        d = {k: v for k, v in tr.items() if k not in ("state", "next_state")}
        d["state"] = _t64(tr["state"])
        if "next_state" in tr:
            d["next_state"] = _t64(tr["next_state"])
        return d

    @staticmethod
    def _transition_from_dict(d: dict) -> dict:
        tr: dict[str, Any] = {
            "sub": int(d["sub"]),
            "state": d["state"].numpy().astype(np.float64),
            "action": int(d["action"]),
            "logp": float(d["logp"]),
            "value": float(d["value"]),
        }
        if "next_state" in d:
            tr["raw_reward"] = float(d["raw_reward"])
            tr["reward"] = float(d["reward"])
            tr["next_state"] = d["next_state"].numpy().astype(np.float64)
        return tr

    def state_dict(self) -> dict:
        """Everything needed to continue exactly; loadable with ``torch.load(..., weights_only=True)``."""
        return {
            "version": _STATE_DICT_VERSION,
            "config": asdict(self.cfg),
            "seed": self.seed,
            "n_subpops": self.n_subpops,
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "reward_rms": self.reward_rms.state_dict(),
            "history": [[list(row) for row in h] for h in self._history],
            "pending": [None if p is None else self._transition_to_dict(p) for p in self._pending],
            "buffer": [self._transition_to_dict(tr) for tr in self._buffer],
            "last_probs": [None if p is None else _t64(p) for p in self._last_probs],
            "n_updates": self._n_updates,
            "last_update_stats": dict(self.last_update_stats),
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore a ``state_dict``; the configuration and number of subpopulations must match."""
        if d.get("version") != _STATE_DICT_VERSION:
            raise ValueError(f"unknown PPOSelector state_dict version {d.get('version')!r}")
        mine = asdict(self.cfg)
        theirs = dict(d["config"])
        theirs["hidden"] = tuple(theirs["hidden"])
        mine["hidden"] = tuple(mine["hidden"])
        if theirs != mine:
            raise ValueError(f"checkpoint config {theirs} differs from this selector's {mine}")
        if int(d["n_subpops"]) != self.n_subpops:
            raise ValueError(f"checkpoint has {d['n_subpops']} subpopulations, this selector {self.n_subpops}")
        self.seed = int(d["seed"])
        self.actor.load_state_dict(d["actor"])
        self.critic.load_state_dict(d["critic"])
        self.optimizer.load_state_dict(d["optimizer"])
        self.generator.set_state(d["generator"])
        self.reward_rms.load_state_dict(d["reward_rms"])
        self._history = [[[float(x) for x in row] for row in h] for h in d["history"]]
        self._pending = [None if p is None else self._transition_from_dict(p) for p in d["pending"]]
        self._buffer = [self._transition_from_dict(tr) for tr in d["buffer"]]
        self._last_probs = [None if p is None else p.numpy().astype(np.float64) for p in d["last_probs"]]
        self._n_updates = int(d["n_updates"])
        self.last_update_stats = {k: float(v) for k, v in d["last_update_stats"].items()}
