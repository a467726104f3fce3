"""Validation during training: the validation loss (sharded over the ranks, OpenCOOD's validation) and, when
``train_params.eval_ap``, the validation AP@0.5 on rank 0 through the ``val_ap`` callable the caller handed in
(training never imports the evaluation: ``opencood-radar train`` passes
:func:`opencood_radar.eval.runner.validation_ap50`). Validation draws nothing from the training RNG stream.
"""
from __future__ import annotations

from typing import Any, Dict

import torch

import opencood_radar.training.ddp as ddp
import opencood_radar.training.epoch as epoch_step
from opencood_radar.training.rng import capture_rng, restore_rng


def _is_tagged(item) -> bool:
    return isinstance(item, tuple) and len(item) == 3 and isinstance(item[1], list) and (
        item[0] is None or isinstance(item[0], dict))


@torch.no_grad()
def validation_loss(model, criterion, loader, device, amp: bool = False, world: int = 1) -> float:
    """Mean loss over ``loader`` in eval mode (OpenCOOD's validation).

    ``loader`` yields collated batches (each weighs one) or the trainer's ``(batch, bad, indices)`` triples
    (each weighs its frame count); under ``world`` ranks the sums are all-reduced (sharded validation).
    """
    model.eval()
    device = torch.device(device)
    total, count = 0.0, 0.0
    for item in loader:
        batch, _, idx = item if _is_tagged(item) else (item, [], None)
        if batch is None:
            continue
        batch = ddp.to_device(batch, device)
        w = float(len(idx)) if idx is not None else 1.0
        total += float(epoch_step.forward_loss(model, criterion, batch, device, amp).detach()) * w
        count += w
    model.train()
    total, count = ddp.all_reduce_sum([total, count], world, device)
    return total / count if count else float("nan")


def validate_epoch(run, row: Dict[str, Any]) -> str:
    """Fill ``row['val_loss']`` (and ``row['val_ap50']`` when ``eval_ap``) for ``run`` (a
    :class:`~opencood_radar.training.setup.TrainRun`); returns the log text of the values."""
    saved = capture_rng()  # validation draws nothing from the training RNG stream
    model, dev, world = ddp.unwrap(run.model), run.dev, run.world
    row["val_loss"] = validation_loss(model, run.criterion, run.val_loader, dev, run.amp, world)
    msg = f", validation loss {row['val_loss']:.4f}"
    if run.sel["eval_ap"]:
        ap = run.val_ap(model, run.hypes, run.val_dir, dev, run.amp) if run.rank == 0 else 0.0
        row["val_ap50"] = ddp.all_reduce_sum([ap], world, dev)[0]
        msg += f", validation AP@0.5 {100.0 * row['val_ap50']:.2f} %"
    restore_rng(saved)
    return msg
