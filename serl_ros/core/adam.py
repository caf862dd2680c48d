"""Adam without ``torch.optim``: the same arithmetic as ``torch.optim.Adam``, without its import of TorchDynamo.

``torch.optim.Optimizer`` imports ``torch._dynamo`` the first time an optimizer is built or stepped (its
``add_param_group`` and ``step`` wrappers do): 1.1 s of CPU here with torch 2.13, in every process that
trains (serl-train, the learner and evolution nodes, each run of serl-suite), on top of torch's own 1.8 s.
Nothing here compiles, so this module does Adam's update itself, bit for bit as torch does it:

- ``fused=True``: ``torch._foreach_add_`` on the step counters, then ``torch._fused_adam_``, the kernel
  ``torch.optim.Adam(fused=True)`` runs (TD3's optimizers; fast on CPU since torch 2.4);
- ``fused=False``: the per-tensor update of ``torch.optim.Adam``'s default on CPU (``_single_tensor_adam``):
  m ← lerp(m, g, 1 − β1); v ← β2·v + (1 − β2)·g²; θ ← θ − (lr / (1 − β1^t)) · m / (√v / √(1 − β2^t) + ε).

``state_dict()`` and ``load_state_dict()`` use ``torch.optim.Adam``'s format, so checkpoints written with
either load into the other (test_adam.py checks the updates and the round trips against torch.optim.Adam).
Only what this project uses: one parameter group, no weight decay, amsgrad, maximize or grad scaling.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import torch

class Adam:
    """``torch.optim.Adam(params, lr, betas, eps, fused=fused)`` for one group of dense float parameters."""

    def __init__(self, params: Iterable[torch.nn.Parameter], lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8, fused: bool = False):
        self.params = list(params)
        if not self.params:
            raise ValueError("Adam: no parameters to optimize")
        if not (math.isfinite(lr) and lr >= 0.0):
            raise ValueError(f"Adam: lr must be a finite number >= 0, got {lr!r}")
        if not (math.isfinite(eps) and eps >= 0.0):
            raise ValueError(f"Adam: eps must be a finite number >= 0, got {eps!r}")
        if not all(0.0 <= b < 1.0 for b in betas) or len(betas) != 2:
            raise ValueError(f"Adam: betas must be two numbers in [0, 1), got {betas!r}")
        if fused and any(p.dtype not in (torch.float32, torch.float64, torch.float16, torch.bfloat16) for p in self.params):
            raise ValueError("Adam: fused=True needs floating-point parameters")
        self.lr, self.betas, self.eps, self.fused = float(lr), (float(betas[0]), float(betas[1])), float(eps), bool(fused)
        self.state: list[dict[str, torch.Tensor] | None] = [None] * len(self.params)

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if p.grad is None:
                continue
            if set_to_none:
                p.grad = None
            else:
                p.grad.detach_()
                p.grad.zero_()

    def _state(self, i: int) -> dict[str, torch.Tensor]:
        st = self.state[i]
        if st is None:  # as torch.optim.Adam._init_group: a float32 step counter (on the device when fused)
            p = self.params[i]
            step = torch.zeros((), dtype=torch.float32, device=p.device) if self.fused else torch.tensor(0.0, dtype=torch.float32)
            st = self.state[i] = {"step": step, "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                                  "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format)}
        return st

    @torch.no_grad()
    def step(self) -> None:
        idx = [i for i, p in enumerate(self.params) if p.grad is not None]
        if not idx:
            return
        for i in idx:
            if self.params[i].grad.is_sparse:
                raise RuntimeError("Adam does not support sparse gradients")
        states = [self._state(i) for i in idx]
        params = [self.params[i] for i in idx]
        grads = [p.grad for p in params]
        exp_avgs = [s["exp_avg"] for s in states]
        exp_avg_sqs = [s["exp_avg_sq"] for s in states]
        steps = [s["step"] for s in states]
        beta1, beta2 = self.betas
        if self.fused:
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=self.lr, beta1=beta1,
                               beta2=beta2, weight_decay=0.0, eps=self.eps, maximize=False, grad_scale=None, found_inf=None)
            return
        for param, grad, exp_avg, exp_avg_sq, step_t in zip(params, grads, exp_avgs, exp_avg_sqs, steps):
            step_t += 1
            exp_avg.lerp_(grad, 1 - beta1)
            exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            step = step_t.item()
            bias_correction1 = 1 - beta1**step
            bias_correction2 = 1 - beta2**step
            step_size = self.lr / bias_correction1
            denom = (exp_avg_sq.sqrt() / bias_correction2**0.5).add_(self.eps)
            param.addcdiv_(exp_avg, denom, value=-step_size)

    # ------------------------------------------------------------ checkpoints (torch.optim.Adam's format)
    def state_dict(self) -> dict[str, Any]:
        group = {"lr": self.lr, "betas": self.betas, "eps": self.eps, "weight_decay": 0, "amsgrad": False,
                 "maximize": False, "foreach": None, "capturable": False, "differentiable": False,
                 "fused": True if self.fused else None, "decoupled_weight_decay": False,
                 "params": list(range(len(self.params)))}  # fmt: skip
        return {"state": {i: dict(s) for i, s in enumerate(self.state) if s is not None}, "param_groups": [group]}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """A state of this class or of ``torch.optim.Adam`` over the same parameters (lr, betas and eps come
        with it, as torch does). Checked before anything changes: a mismatch leaves the optimizer as it was."""
        try:
            (group,) = d["param_groups"]
            ids, saved = list(group["params"]), d["state"]
        except (KeyError, TypeError, ValueError):
            raise ValueError("Adam state: expected {'state': ..., 'param_groups': [one group]} (torch.optim.Adam's format)") from None
        if ids != list(range(len(self.params))):
            raise ValueError(f"Adam state: it holds {len(ids)} parameters, this optimizer {len(self.params)}")
        bad = [k for k in ("weight_decay", "amsgrad", "maximize") if group.get(k)]
        if bad:
            raise ValueError(f"Adam state: {bad} set in the saved group; this Adam supports none of them")
        new: list[dict[str, torch.Tensor] | None] = [None] * len(self.params)
        for k, s in saved.items():
            i = int(k)
            if not 0 <= i < len(self.params) or set(s) != {"step", "exp_avg", "exp_avg_sq"}:
                raise ValueError(f"Adam state: entry {k!r} is not a step / exp_avg / exp_avg_sq of parameter 0..{len(self.params) - 1}")
            p = self.params[i]
            if s["exp_avg"].shape != p.shape or s["exp_avg_sq"].shape != p.shape:
                raise ValueError(f"Adam state: parameter {i} has shape {tuple(p.shape)}, the saved moments {tuple(s['exp_avg'].shape)}")
            step = s["step"].detach().to(torch.float32)
            new[i] = {"step": step.to(p.device) if self.fused else step.cpu(),
                      "exp_avg": s["exp_avg"].detach().to(p.device, p.dtype).clone(),
                      "exp_avg_sq": s["exp_avg_sq"].detach().to(p.device, p.dtype).clone()}  # fmt: skip
        self.state = new
        self.lr, self.eps = float(group["lr"]), float(group["eps"])
        self.betas = (float(group["betas"][0]), float(group["betas"][1]))
