"""One training epoch: the :class:`~opencood_radar.training.data.EpochSampler` order of ``(seed, epoch)``, one
optimiser step per batch (the model under autocast when ``amp``; the loss always in fp32 outside autocast, on
the outputs cast to float), the scheduler stepped per iteration or per epoch, bad frames gathered from every
rank, and the "no positive anchor" guard.
"""
from __future__ import annotations

import time
import warnings
from typing import Any, Dict, List

import numpy as np
import torch

import opencood_radar.training.ddp as ddp
from opencood_radar.training.data import frame_label

#: consecutive non-finite losses the AMP GradScaler may skip before the run stops
MAX_NONFINITE_STEPS = 20


def outputs_to_float(obj: Any) -> Any:
    """Every floating tensor (fp16 / bf16 from autocast) inside nested dicts / lists / tuples cast to fp32."""
    if isinstance(obj, torch.Tensor):
        return obj.float() if obj.is_floating_point() and obj.dtype != torch.float32 and obj.dtype != torch.float64 else obj
    if isinstance(obj, dict):
        return {k: outputs_to_float(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [outputs_to_float(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(outputs_to_float(v) for v in obj)
    return obj


def forward_loss(model, criterion, batch: dict, device: torch.device, amp: bool = False) -> torch.Tensor:
    """The model under autocast (when ``amp``), then the loss in fp32 outside autocast."""
    with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=bool(amp)):
        out = model(batch["ego"])
    return criterion(outputs_to_float(out), batch["ego"]["label_dict"])


def label_counts(batch: dict):
    """(positive anchors, GT boxes) of an anchor-head batch (``label_dict.pos_equal_one``, ``object_bbx_mask``),
    read on the host before the batch moves to the device; None for batches without anchor labels."""
    ego = batch.get("ego") if isinstance(batch, dict) else None
    lab = ego.get("label_dict") if isinstance(ego, dict) else None
    if not isinstance(lab, dict) or not torch.is_tensor(lab.get("pos_equal_one")):
        return None
    m = ego.get("object_bbx_mask")
    return float(lab["pos_equal_one"].sum()), float(m.sum()) if torch.is_tensor(m) else 0.0


def no_positive_anchors_message(epoch: int, gt_boxes: float) -> str:
    """What to check when an epoch had no positive anchor (its box loss is 0 and nothing is localised)."""
    head = (f"epoch {epoch}: no positive anchor in any training batch ({int(gt_boxes)} GT boxes seen), so the box "
            "regression (Loc) loss is 0 and the detector learns no boxes. Check: ")
    if gt_boxes == 0:
        return head + ("the split yields no GT boxes: `classes` (cars by default), `postprocess.gt_range` / "
                       "`preprocess.cav_lidar_range`, the frame YAMLs' `vehicles`, and root_dir / validate_dir")
    return head + ("the anchors never overlap the boxes enough: `postprocess.order` (hwl), `anchor_args` l / w / h / "
                   "r against the objects' sizes, `target_args.pos_threshold`, `feature_stride` against the backbone")


def optimizer_step(loss: torch.Tensor, optimizer, scaler=None) -> bool:
    """Backward and optimiser step; False when the step was skipped. With an AMP ``GradScaler`` an inf / NaN
    gradient (fp16 overflow) makes the scaler skip the step and lower its scale, no error raised."""
    if scaler is None:
        loss.backward()
        optimizer.step()
        return True
    before = scaler.get_scale()
    scaler.scale(loss).backward()
    scaler.step(optimizer)
    scaler.update()
    return not scaler.get_scale() < before


def _check_finite(run, loss: torch.Tensor, epoch: int, i: int, idx) -> bool:
    """Whether ``loss`` is finite; a non-finite one raises (naming the batch's frames) unless the AMP scaler may
    skip it (at most :data:`MAX_NONFINITE_STEPS` in a row)."""
    finite = bool(torch.isfinite(loss.detach()))
    if not finite:
        frames = ", ".join(frame_label(run.train_set, j) for j in idx[:8])
        run.nonfinite_run += 1
        if run.scaler is None or run.nonfinite_run > MAX_NONFINITE_STEPS:
            raise FloatingPointError(
                f"epoch {epoch} batch {i}: loss is {float(loss.detach())} (not finite"
                + (f", {run.nonfinite_run} steps in a row" if run.scaler is not None else "")
                + f"); frames of the batch: {frames}")
    else:
        run.nonfinite_run = 0
    return finite


def _warn_no_positives(run, done: int, counts: List[float]) -> None:
    pos_all, gt_all, labelled_all = ddp.all_reduce_sum(counts, run.world, run.dev)
    if labelled_all and pos_all == 0:
        note = no_positive_anchors_message(done, gt_all)
        if run.rank == 0:
            warnings.warn(note, RuntimeWarning, stacklevel=4)
        run.say(f"warning: {note}")


def train_epoch(run, epoch: int) -> Dict[str, Any]:
    """Train ``run`` (a :class:`~opencood_radar.training.setup.TrainRun`) for epoch ``epoch`` (0-based); returns
    the history row ``{epoch (finished count), train_loss, val_loss: None, val_ap50: None, lr, time_s,
    skipped_steps}`` with the loss averaged over every rank's finite steps."""
    from tqdm import tqdm

    loader, model, criterion, dev, world, rank = run.loader, run.model, run.criterion, run.dev, run.world, run.rank
    loader.sampler.set_epoch(epoch)
    if callable(getattr(criterion, "set_epoch", None)):  # epoch-scheduled loss terms (e.g. MDD's feature loss)
        criterion.set_epoch(epoch)
    model.train()
    pbar = tqdm(total=len(loader), leave=False, disable=not run.show, desc=f"epoch {epoch}")
    t0, losses, skipped = time.time(), [], 0
    epoch_bad: List[dict] = []  # this rank's skipped frames; gathered from every rank at the epoch's end
    pos_anchors, gt_boxes, labelled = 0.0, 0.0, 0  # "Loc loss 0" guard (anchor-head batches only)
    for i, (batch, bad, idx) in enumerate(loader):
        pbar.update(1)
        for b in bad:
            b.update(frame=frame_label(run.train_set, b["index"]), rank=rank)
            epoch_bad.append(b)
            run.log(f"skipped bad frame {b['frame']} (epoch {epoch}, rank {rank}): {b['error']}")
        empty = batch is None
        if world > 1 and run.skip_bad_frames:
            empty = ddp.any_rank(empty, world, dev)  # every rank skips the step together
        if empty:
            continue
        counts = label_counts(batch)
        if counts is not None:
            pos_anchors, gt_boxes, labelled = pos_anchors + counts[0], gt_boxes + counts[1], labelled + 1
        batch = ddp.to_device(batch, dev)
        run.optimizer.zero_grad(set_to_none=True)
        loss = forward_loss(model, criterion, batch, dev, run.amp)
        finite = _check_finite(run, loss, epoch, i, idx)
        if run.show and hasattr(criterion, "logging"):
            criterion.logging(epoch, i, len(loader), run.writer, pbar=pbar)
        skipped += int(not optimizer_step(loss, run.optimizer, run.scaler))
        run.scheduler.step_iter()
        if finite:
            losses.append(float(loss.detach()))
    pbar.close()
    run.scheduler.step_epoch()
    for part in (ddp.all_gather_objects(epoch_bad, world) if world > 1 and run.skip_bad_frames else [epoch_bad]):
        run.bad_frames.extend(part)  # every rank's, in rank order (bad_frames.yaml and the train state)
    done = epoch + 1
    _warn_no_positives(run, done, [pos_anchors, gt_boxes, float(labelled)])
    lsum, lcnt = ddp.all_reduce_sum([float(np.sum(losses)) if losses else 0.0, float(len(losses))], world, dev)
    return {"epoch": done, "train_loss": lsum / lcnt if lcnt else None, "val_loss": None,
            "val_ap50": None, "lr": float(run.optimizer.param_groups[0]["lr"]),
            "time_s": round(time.time() - t0, 3), "skipped_steps": int(skipped)}
