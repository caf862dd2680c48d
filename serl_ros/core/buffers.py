"""Replay buffers and dynamic mixed sampling (paper Section III-E, eq. 24-25).

SERL-OS-EF keeps the RL agent's transitions (RB_rl, 50,000) apart from the filtered population
transitions (RB_pop, 50,000); every individual also has its own small buffer (8,000) whose states feed
OPM's sensitivity (eq. 21). All of them are ``ReplayBuffer`` rings.

A TD3 batch of B transitions is mixed (eq. 24) as round_half_up(m*B) from RB_rl and the rest from RB_pop,
with m = k * (1 - t/T) (eq. 25, t/T on frames). Variants without mixed sampling draw uniformly from the
union RB_rl ∪ RB_pop (``sample_union``).

Conventions: ``done`` is ``terminated`` (1 stops bootstrapping); a time-limit truncation is stored as 0.
This module never imports rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["Batch", "ReplayBuffer", "mixing_ratio", "mixed_counts", "sample_mixed", "sample_union"]

_FIELDS = ("obs", "act", "rew", "next_obs", "done")


@dataclass
class Batch:
    """A batch of B transitions: obs/next_obs (B, obs_dim), act (B, act_dim), rew/done (B,), float32."""

    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    next_obs: torch.Tensor
    done: torch.Tensor

    def __len__(self) -> int:
        return int(self.rew.shape[0])

    def to(self, device) -> "Batch":
        """The same batch on `device` (a GPU learner: buffers stay in host memory, batches travel)."""
        return Batch(*(getattr(self, f).to(device, non_blocking=True) for f in _FIELDS))

    def index(self, idx: torch.Tensor) -> "Batch":
        """The transitions at `idx`, in that order."""
        return Batch(*(getattr(self, f)[idx] for f in _FIELDS))

    @staticmethod
    def cat(a: "Batch", b: "Batch") -> "Batch":
        """``a`` followed by ``b``."""
        return Batch(*(torch.cat((getattr(a, f), getattr(b, f)), 0) for f in _FIELDS))


def _as_f32(x, name: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.detach().to(dtype=torch.float32, device="cpu")
    try:
        return torch.from_numpy(np.asarray(x, dtype=np.float32))
    except (TypeError, ValueError) as e:
        raise ValueError(f"ReplayBuffer.add: field '{name}' is not numeric: {e}") from None


class ReplayBuffer:
    """A ring of transitions in preallocated float32 tensors.

    Attributes: capacity, obs_dim, act_dim, size (number held, also ``len(buf)``), ptr (next write slot).
    Storage: one (capacity, 2·obs_dim + act_dim + 2) tensor, a transition per row (obs, act, rew, next_obs,
    done), so that a batch is one row gather (``index_select``) instead of one per field: 34 against 112 us
    for a mixed batch of 256 (docs/results.md). The fields obs/next_obs (capacity, obs_dim), act (capacity,
    act_dim) and rew/done (capacity,) are column views of it, and so are a batch's.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int):
        if capacity < 1 or obs_dim < 1 or act_dim < 1:
            raise ValueError(f"capacity, obs_dim, act_dim must be >= 1, got {capacity}, {obs_dim}, {act_dim}")
        self.capacity, self.obs_dim, self.act_dim = int(capacity), int(obs_dim), int(act_dim)
        o, a = self.obs_dim, self.act_dim
        self.rows = torch.zeros(self.capacity, 2 * o + a + 2)
        self._widths = [o, a, 1, o, 1]
        self.obs, self.act, self.rew, self.next_obs, self.done = self._fields(self.rows)
        self.size = 0
        self.ptr = 0

    def _fields(self, rows: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Column views of rows of ``self.rows``' layout: obs, act, rew, next_obs, done."""
        obs, act, rew, next_obs, done = rows.split_with_sizes(self._widths, 1)  # (Tensor.split's Python wrapper: ~40 us)
        return obs, act, rew.squeeze(1), next_obs, done.squeeze(1)

    def batch_of_rows(self, rows: torch.Tensor) -> Batch:
        """A Batch whose fields are column views of `rows` (n, 2·obs_dim + act_dim + 2)."""
        return Batch(*self._fields(rows))

    def __len__(self) -> int:
        return self.size

    # ------------------------------------------------------------------ insert
    def _validate(self, obs, act, rew, next_obs, done) -> tuple[torch.Tensor, ...]:
        t = {f: _as_f32(x, f) for f, x in zip(_FIELDS, (obs, act, rew, next_obs, done))}
        if t["obs"].ndim == 1:  # a single transition
            t = {f: x.reshape(1, -1) if f in ("obs", "act", "next_obs") else x.reshape(1) for f, x in t.items()}
        n = t["obs"].shape[0] if t["obs"].ndim == 2 else -1
        for f in ("rew", "done"):  # (n,) or (n, 1)
            if t[f].ndim == 2 and t[f].shape[1] == 1:
                t[f] = t[f].reshape(-1)
        want = {"obs": (n, self.obs_dim), "act": (n, self.act_dim), "rew": (n,),
                "next_obs": (n, self.obs_dim), "done": (n,)}
        for f in _FIELDS:
            if n < 0 or tuple(t[f].shape) != want[f]:
                raise ValueError(f"ReplayBuffer.add: field '{f}' has shape {tuple(t[f].shape)}, "
                                 f"expected {('n', *want[f][1:]) if n < 0 else want[f]}")
            if not bool(torch.isfinite(t[f]).all()):
                raise ValueError(f"ReplayBuffer.add: field '{f}' holds non-finite values (NaN or inf)")
        if not bool(((t["done"] == 0) | (t["done"] == 1)).all()):
            raise ValueError("ReplayBuffer.add: field 'done' must be 0 or 1 (terminated)")
        return tuple(t[f] for f in _FIELDS)

    def add(self, obs, act, rew, next_obs, done) -> None:
        """Append n transitions (numpy or torch; obs (n, obs_dim), act (n, act_dim), rew/done (n,)).

        A whole trajectory goes in one call. The ring overwrites the oldest entries; with n > capacity only
        the last ``capacity`` transitions are kept (as if inserted one by one). Everything is validated
        before anything is written: a ValueError (naming the field) leaves the buffer unchanged.
        """
        data = self._validate(obs, act, rew, next_obs, done)
        n = data[0].shape[0]
        if n == 0:
            return
        C = self.capacity
        start, m = self.ptr, n
        if n > C:  # only the last C survive; they land where sequential inserts would have put them
            data = tuple(x[n - C:] for x in data)
            start, m = (self.ptr + n - C) % C, C
        first = min(m, C - start)
        for f, x in zip(_FIELDS, data):
            store = getattr(self, f)
            store[start:start + first] = x[:first]
            if m > first:
                store[:m - first] = x[first:]
        self.ptr = (start + m) % C
        self.size = min(self.size + n, C)

    # ------------------------------------------------------------------ sample
    def gather(self, idx: torch.Tensor) -> Batch:
        """The transitions at storage indices ``idx`` (int64, each in [0, size)), as copies."""
        return self.batch_of_rows(self.rows.index_select(0, idx))

    def latest(self, n: int) -> Batch:
        """The last min(n, size) transitions added, oldest first (PDERL's `add_latest_from`)."""
        n = min(int(n), self.size)
        return self.gather(torch.arange(self.ptr - n, self.ptr) % self.capacity)

    def replace_with(self, batch: Batch) -> None:
        """Empty the buffer, then add `batch` (PDERL's clone of an individual's buffer)."""
        self.size = self.ptr = 0
        if len(batch):
            self.add(batch.obs, batch.act, batch.rew, batch.next_obs, batch.done)

    def sample(self, n: int, generator: torch.Generator) -> Batch:
        """n transitions uniformly with replacement."""
        if self.size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty")
        return self.gather(torch.randint(0, self.size, (n,), generator=generator))

    def sample_obs(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """n states (n, obs_dim) without replacement, for OPM's sensitivity (eq. 21).

        If the buffer holds fewer than n, all held states are returned in storage order.
        """
        if self.size <= n:
            return self.obs[:self.size].clone()
        return self.obs[torch.randperm(self.size, generator=generator)[:n]]

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """The filled part of the ring (rows [0, size)) plus ptr; tensors and ints only (weights_only-safe)."""
        s = self.size
        d = {"capacity": self.capacity, "obs_dim": self.obs_dim, "act_dim": self.act_dim,
             "size": s, "ptr": self.ptr}
        d.update({f: getattr(self, f)[:s].clone() for f in _FIELDS})
        return d

    def load_state_dict(self, d: dict) -> None:
        """Inverse of ``state_dict``. Raises ValueError if dimensions, capacity or shapes disagree."""
        mine = (self.capacity, self.obs_dim, self.act_dim)
        theirs = (d.get("capacity"), d.get("obs_dim"), d.get("act_dim"))
        if mine != theirs:
            raise ValueError(f"ReplayBuffer state (capacity, obs_dim, act_dim) = {theirs} does not match {mine}")
        s, p = int(d["size"]), int(d["ptr"])
        if not (0 <= s <= self.capacity) or not (0 <= p < self.capacity) or (s < self.capacity and p != s):
            raise ValueError(f"ReplayBuffer state has inconsistent size={s}, ptr={p} for capacity {self.capacity}")
        want = {"obs": (s, self.obs_dim), "act": (s, self.act_dim), "rew": (s,),
                "next_obs": (s, self.obs_dim), "done": (s,)}
        for f in _FIELDS:
            x = d[f]
            if not isinstance(x, torch.Tensor) or tuple(x.shape) != want[f]:
                got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
                raise ValueError(f"ReplayBuffer state field '{f}' has shape {got}, expected {want[f]}")
        for f in _FIELDS:
            store = getattr(self, f)
            store.zero_()
            store[:s] = d[f].to(torch.float32)
        self.size, self.ptr = s, p


# ---------------------------------------------------------------------- dynamic mixed sampling
def mixing_ratio(k: float, t_frac: float) -> float:
    """Eq. 25: m = k * (1 - t/T), with t/T (frames so far / total frames) clipped to [0, 1]."""
    return k * (1.0 - min(max(float(t_frac), 0.0), 1.0))


def mixed_counts(m: float, batch: int, n_rl: int, n_pop: int) -> tuple[int, int]:
    """Eq. 24 as counts: (from RB_rl, from RB_pop) = (floor(m*B + 0.5), B - that), round half up.

    Fallbacks (ALGORITHM.md step 3): while RB_pop holds fewer than B transitions the whole batch comes
    from RB_rl, i.e. (B, 0); otherwise, while RB_rl holds fewer than B, (0, B). If neither holds B the
    caller should not train yet: ValueError.
    """
    if not 0.0 <= m <= 1.0:
        raise ValueError(f"mixing ratio m must be in [0, 1], got {m}")
    if n_rl < batch and n_pop < batch:
        raise ValueError(f"neither buffer holds a batch of {batch} (RB_rl {n_rl}, RB_pop {n_pop}): do not train yet")
    if n_pop < batch:
        return batch, 0
    if n_rl < batch:
        return 0, batch
    k_rl = min(int(math.floor(m * batch + 0.5)), batch)
    return k_rl, batch - k_rl


def sample_mixed(rb_rl: ReplayBuffer, rb_pop: ReplayBuffer, batch: int, m: float,
                 generator: torch.Generator) -> tuple[Batch, int]:
    """A mixed batch (eq. 24): the RB_rl part first, then the RB_pop part; returns (batch, number from RB_rl)."""
    n_rl, n_pop = mixed_counts(m, batch, len(rb_rl), len(rb_pop))
    if n_pop == 0:
        return rb_rl.sample(n_rl, generator), n_rl
    if n_rl == 0:
        return rb_pop.sample(n_pop, generator), 0
    i_rl = torch.randint(0, len(rb_rl), (n_rl,), generator=generator)  # the draws of rb_rl.sample, rb_pop.sample
    i_pop = torch.randint(0, len(rb_pop), (n_pop,), generator=generator)
    return _joined(rb_rl, i_rl, rb_pop, i_pop), n_rl


def _joined(rb_a: ReplayBuffer, i_a: torch.Tensor, rb_b: ReplayBuffer, i_b: torch.Tensor) -> Batch:
    """rb_a's transitions at i_a, then rb_b's at i_b, as one batch (one concatenation of their rows)."""
    if rb_a.rows.shape[1] != rb_b.rows.shape[1]:
        raise ValueError(f"buffers of different transition widths ({rb_a.rows.shape[1]}, {rb_b.rows.shape[1]}) cannot share a batch")
    return rb_a.batch_of_rows(torch.cat((rb_a.rows.index_select(0, i_a), rb_b.rows.index_select(0, i_b))))


def _union_indices(rb_rl: ReplayBuffer, rb_pop: ReplayBuffer, batch: int,
                   generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """sample_union's draw: storage indices into RB_rl and into RB_pop (one randint over the union)."""
    n_rl, n_pop = len(rb_rl), len(rb_pop)
    if n_rl + n_pop == 0:
        raise ValueError("sample_union: both buffers are empty")
    idx = torch.randint(0, n_rl + n_pop, (batch,), generator=generator)
    if n_pop == 0:  # every index is RB_rl's (TD3, or before the population's first data): the same split without
        return idx, idx[:0]  # the two boolean selections, about 140 us of a TD3 step
    if n_rl == 0:
        return idx[:0], idx
    from_rl = idx < n_rl
    return idx[from_rl], idx[~from_rl] - n_rl


def sample_union(rb_rl: ReplayBuffer, rb_pop: ReplayBuffer, batch: int,
                 generator: torch.Generator) -> tuple[Batch, int]:
    """Uniform with replacement over RB_rl ∪ RB_pop (variants without mixed sampling).

    Indices are drawn in [0, n_rl + n_pop); those below n_rl address RB_rl. Either buffer may be empty.
    Returns (batch with the RB_rl part first, number from RB_rl).
    """
    i_rl, i_pop = _union_indices(rb_rl, rb_pop, batch, generator)
    if len(i_pop) == 0:
        return rb_rl.gather(i_rl), batch
    if len(i_rl) == 0:
        return rb_pop.gather(i_pop), 0
    return _joined(rb_rl, i_rl, rb_pop, i_pop), len(i_rl)


def sample_union_obs(rb_rl: ReplayBuffer, rb_pop: ReplayBuffer, batch: int, generator: torch.Generator) -> torch.Tensor:
    """The states of `sample_union`'s batch (the same draw, the same order), without copying the rest."""
    i_rl, i_pop = _union_indices(rb_rl, rb_pop, batch, generator)
    return torch.cat((rb_rl.obs[i_rl], rb_pop.obs[i_pop]))
