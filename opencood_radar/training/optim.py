"""Optimiser and learning-rate scheduler from the hypes, with OpenCOOD's semantics.

- optimiser: ``getattr(torch.optim, optimizer.core_method)(params, lr=optimizer.lr, **optimizer.args)``;
- schedulers ``step``, ``multistep``, ``exponential`` (stepped once per epoch) and ``cosineannealwarm``
  (linear warm-up then cosine, stepped once per iteration, as the newer OpenCOOD forks do with timm).
"""
from __future__ import annotations

import math

import torch

from opencood_radar.errors import TrainConfigError
from opencood_radar.training.params import require, src


def setup_optimizer(hypes: dict, model: torch.nn.Module) -> torch.optim.Optimizer:
    """OpenCOOD: ``getattr(torch.optim, optimizer.core_method)(params, lr=optimizer.lr, **optimizer.args)``."""
    sec = require(hypes, "optimizer", dict, "a section {core_method, lr, args}")
    extra = sorted(set(sec) - {"core_method", "lr", "args"})
    if extra:
        raise TrainConfigError(f"{src(hypes)}: optimizer.{extra[0]}: unknown key; expected only core_method, lr, args")
    name = require(hypes, "optimizer.core_method", str, "the name of a torch.optim class, e.g. Adam")
    lr = require(hypes, "optimizer.lr", (int, float), "a learning rate (number)")
    args = sec.get("args") or {}
    if not isinstance(args, dict):
        raise TrainConfigError(f"{src(hypes)}: optimizer.args: expected a mapping, got {args!r}")
    cls = getattr(torch.optim, name, None)
    if not (isinstance(cls, type) and issubclass(cls, torch.optim.Optimizer)):
        known = sorted(n for n in dir(torch.optim) if isinstance(getattr(torch.optim, n), type)
                       and issubclass(getattr(torch.optim, n), torch.optim.Optimizer) and n != "Optimizer")
        raise TrainConfigError(f"{src(hypes)}: optimizer.core_method: unknown optimizer {name!r}; known: {', '.join(known)}")
    try:
        return cls(model.parameters(), lr=float(lr), **args)
    except TypeError as exc:
        raise TrainConfigError(f"{src(hypes)}: optimizer.args: {exc}") from exc


SCHEDULER_KEYS = {
    "step": {"core_method", "step_size", "gamma"},
    "multistep": {"core_method", "step_size", "gamma"},
    "exponential": {"core_method", "gamma"},
    "cosineannealwarm": {"core_method", "epoches", "warmup_lr", "warmup_epoches", "lr_min"},
}


def cosine_warmup_factor(it: int, total: int, warmup: int, base_lr: float, warmup_lr: float, lr_min: float) -> float:
    """Learning-rate factor (relative to ``base_lr``) of linear warm-up then cosine annealing, per iteration.

    ``lr(it) = warmup_lr + (base_lr - warmup_lr) * it / warmup`` for ``it < warmup``, then
    ``lr_min + (base_lr - lr_min) * (1 + cos(pi * (it - warmup) / (total - warmup))) / 2``; constant ``lr_min``
    past ``total`` (the timm ``CosineLRScheduler`` shape used by the OpenCOOD forks' ``cosineannealwarm``).
    """
    if warmup > 0 and it < warmup:
        lr = warmup_lr + (base_lr - warmup_lr) * it / warmup
    else:
        span = max(total - warmup, 1)
        t = min(max(it - warmup, 0), span) / span
        lr = lr_min + (base_lr - lr_min) * 0.5 * (1.0 + math.cos(math.pi * t))
    return lr / base_lr if base_lr else 0.0


class Scheduler:
    """Wraps a torch LR scheduler with the stepping granularity OpenCOOD uses for it (``epoch`` or ``iter``)."""

    def __init__(self, sched, per: str):
        self.sched = sched
        self.per = per

    def step_iter(self) -> None:
        if self.sched is not None and self.per == "iter":
            self.sched.step()

    def step_epoch(self) -> None:
        if self.sched is not None and self.per == "epoch":
            self.sched.step()

    def fast_forward(self, epochs: int, iters_per_epoch: int) -> None:
        n = epochs if self.per == "epoch" else epochs * iters_per_epoch
        for _ in range(n):
            self.sched.step() if self.sched is not None else None

    def state_dict(self):
        return None if self.sched is None else self.sched.state_dict()

    def load_state_dict(self, state) -> None:
        if self.sched is not None and state is not None:
            self.sched.load_state_dict(state)


def setup_lr_scheduler(hypes: dict, optimizer: torch.optim.Optimizer, iters_per_epoch: int) -> Scheduler:
    """``lr_scheduler`` section -> :class:`Scheduler`; no section = constant learning rate."""
    sec = hypes.get("lr_scheduler")
    if sec is None:
        return Scheduler(None, "epoch")
    if not isinstance(sec, dict) or "core_method" not in sec:
        raise TrainConfigError(f"{src(hypes)}: lr_scheduler: expected a section with a core_method, got {sec!r}")
    method = sec["core_method"]
    if method not in SCHEDULER_KEYS:
        raise TrainConfigError(
            f"{src(hypes)}: lr_scheduler.core_method: unknown scheduler {method!r}; known: {', '.join(SCHEDULER_KEYS)}"
        )
    extra = sorted(set(sec) - SCHEDULER_KEYS[method])
    if extra:
        raise TrainConfigError(
            f"{src(hypes)}: lr_scheduler.{extra[0]}: unknown key for {method}; expected {sorted(SCHEDULER_KEYS[method])}"
        )
    S = torch.optim.lr_scheduler
    if method == "step":
        step = require(hypes, "lr_scheduler.step_size", None, "an epoch count")
        if isinstance(step, list):  # OpenCOOD yamls often give a one-element list
            if len(step) != 1:
                raise TrainConfigError(f"{src(hypes)}: lr_scheduler.step_size: expected one int for step, got {step!r}")
            step = step[0]
        return Scheduler(S.StepLR(optimizer, step_size=int(step), gamma=float(sec.get("gamma", 0.1))), "epoch")
    if method == "multistep":
        ms = require(hypes, "lr_scheduler.step_size", list, "a list of epoch milestones")
        return Scheduler(S.MultiStepLR(optimizer, milestones=[int(m) for m in ms], gamma=float(sec.get("gamma", 0.1))), "epoch")
    if method == "exponential":
        return Scheduler(S.ExponentialLR(optimizer, gamma=float(require(hypes, "lr_scheduler.gamma", (int, float)))), "epoch")
    # cosineannealwarm
    epochs = int(sec.get("epoches", require(hypes, "train_params.epoches", int)))
    warm_ep = int(sec.get("warmup_epoches", 0))
    base = float(optimizer.param_groups[0]["lr"])
    warm_lr = float(sec.get("warmup_lr", base))
    lr_min = float(sec.get("lr_min", 0.0))
    total, warm = epochs * iters_per_epoch, warm_ep * iters_per_epoch
    fn = lambda it: cosine_warmup_factor(it, total, warm, base, warm_lr, lr_min)  # noqa: E731
    return Scheduler(S.LambdaLR(optimizer, fn), "iter")
