"""The training loop: :func:`train` threads one :class:`~opencood_radar.training.setup.TrainRun` through the steps.

Per epoch: :func:`~opencood_radar.training.epoch.train_epoch`; then, every ``eval_freq`` epochs,
:func:`~opencood_radar.training.validate.validate_epoch` (the validation loss, sharded over the ranks, and, when
``eval_ap``, the validation AP@0.5 of the ``val_ap`` callable on rank 0); then the history row, the selection
(``selected.yaml``, :mod:`~opencood_radar.training.select`), the learning curves, and a checkpoint every
``save_freq`` epochs, after the last epoch, at a new best epoch and at an early stop.
"""
from __future__ import annotations

import os
import time
from typing import List, Optional

import opencood_radar.training.checkpoint as ckpt
import opencood_radar.training.ddp as ddp
from opencood_radar.training.epoch import train_epoch
from opencood_radar.training.rng import capture_rng
from opencood_radar.training.run_folder import DEFAULT_LOGS_DIR, write_bad_frames
from opencood_radar.training.select import (plot_learning_curves, select_epoch, selection_reason, should_stop,
                                            write_learning_curves, write_selected)
from opencood_radar.training.setup import TrainRun, ValAp, setup_run
from opencood_radar.training.validate import validate_epoch
from opencood_radar.utils.atomic import atomic_write_text
from opencood_radar.utils.safe_yaml import dump_yaml


def _gather_rng(world: int) -> Optional[List[dict]]:
    """Every rank's RNG state on rank 0 (None elsewhere, and when not distributed)."""
    if world <= 1:
        return None
    import torch.distributed as dist

    out = [None] * world if dist.get_rank() == 0 else None
    dist.gather_object(capture_rng(), out, dst=0)
    return out


def selection_record(run: TrainRun, done: int, stopped: bool) -> dict:
    """The ``selected.yaml`` content after ``done`` epochs."""
    sel, history = run.sel, run.history
    ep_sel, val = select_epoch(history, sel["select_by"])
    return {"epoch": ep_sel, "checkpoint": None if ep_sel is None else f"net_epoch{ep_sel}.pth",
            "select_by": sel["select_by"], "requested": sel["requested"], "value": val,
            "last_epoch": done, "early_stop_patience": sel["early_stop_patience"], "early_stopped": bool(stopped),
            "evaluated_epochs": [int(r["epoch"]) for r in history if r.get("val_loss") is not None],
            "reason": selection_reason(history, sel["select_by"], run.params["eval_freq"])}


def _end_epoch(run: TrainRun, row: dict, msg: str) -> bool:
    """History, selection, early stop, checkpoint and curves after one epoch; True when the run stops early."""
    sel, done, p = run.sel, row["epoch"], run.params
    run.history.append(row)
    best_ep, _ = select_epoch(run.history, sel["select_by"])
    stopped = should_stop(run.history, sel["select_by"], sel["early_stop_patience"])
    evaluated = row["val_loss"] is not None
    new_best = sel["select_by"] != "last" and evaluated and best_ep == done
    save = done % p["save_freq"] == 0 or done == p["total_epochs"] or new_best or stopped
    rng_ranks = _gather_rng(run.world) if save else None
    if run.rank == 0:
        if run.writer is not None:
            run.writer.add_scalar("train_loss_epoch", float(row["train_loss"] or float("nan")), done)
            run.writer.add_scalar("lr", row["lr"], done)
            if row["val_loss"] is not None:
                run.writer.add_scalar("validate_loss", row["val_loss"], done)
        run.log(msg)
        record = selection_record(run, done, stopped)
        if save:
            extra = {"history": run.history, "selection": record, "provenance": run.provenance,
                     "hypes_yaml": run.hypes_text, "bad_frames": run.bad_frames, "world_size": run.world,
                     "sampler": {"kind": "EpochSampler", "seed": p["seed"], "next_epoch": done}}
            if rng_ranks is not None:
                extra["rng_ranks"] = rng_ranks
            ckpt.save_checkpoint(run.run_dir, done, run.model, run.optimizer, run.scheduler, run.scaler, extra=extra)
        if save or evaluated:  # (every epoch's row is also in the next train state)
            write_learning_curves(run.run_dir, run.history)
            write_selected(run.run_dir, record)
            if run.skip_bad_frames:
                write_bad_frames(run.run_dir, run.bad_frames)
    ddp.barrier(run.world)
    if stopped:
        run.say(f"early stop after epoch {done}: no better {sel['select_by']} in "
                f"{sel['early_stop_patience']} eval epochs (best: epoch {best_ep})")
    return stopped


def _finish(run: TrainRun) -> None:
    """Rank 0: the learning-curve plot and the final ``bad_frames.yaml``."""
    if run.rank != 0 or not run.history:
        return
    try:
        plot_learning_curves(run.run_dir, run.history, selected=select_epoch(run.history, run.sel["select_by"])[0])
    except Exception as exc:  # noqa: BLE001 - a plot never costs a training
        run.log(f"warning: {run.run_dir}: learning_curves.png not written ({type(exc).__name__}: {exc})")
    if run.skip_bad_frames:
        write_bad_frames(run.run_dir, run.bad_frames)
        if run.bad_frames:
            run.log(f"{len(run.bad_frames)} bad frame(s) skipped, listed in "
                    f"{os.path.join(run.run_dir, 'bad_frames.yaml')}")


def _mark_failed(run: TrainRun, model_dir: Optional[str], exc: BaseException) -> None:
    """A new run that fails before its first checkpoint keeps its folder (config.yaml shows what was tried) with
    ``failed.yaml`` naming the error, so a folder holding only a config is never taken for a run."""
    if run.rank != 0 or model_dir or not run.run_dir or not os.path.isdir(run.run_dir):
        return
    if any(f.startswith("net_epoch") for f in os.listdir(run.run_dir)):
        return
    try:
        atomic_write_text(os.path.join(run.run_dir, "failed.yaml"), dump_yaml(
            {"failed": True, "error": f"{type(exc).__name__}: {exc}", "when": time.strftime("%Y-%m-%d %H:%M:%S"),
             "note": "the run stopped before its first checkpoint; fix the error and start a new run"},
            sort_keys=False))
        run.say(f"{run.run_dir}: failed before its first checkpoint (failed.yaml written)")
    except OSError:
        pass


def train(hypes: dict, model_dir: Optional[str] = None, logs_dir: str = DEFAULT_LOGS_DIR,
          epochs: Optional[int] = None, seed: Optional[int] = None, amp: bool = False,
          device: Optional[str] = "cpu", num_workers: Optional[int] = 0, progress: bool = True,
          log=print, skip_bad_frames: bool = False, val_ap: Optional[ValAp] = None,
          pretrained: Optional[str] = None) -> str:
    """Train ``hypes`` (already loaded and validated); returns the run folder.

    ``model_dir`` given: resume from its newest valid checkpoint pair (continue at epoch N, in that folder),
    with the optimiser, scheduler, scaler, every RNG and the data order restored, so the result equals an
    uninterrupted run's (bit for bit on CPU). ``epochs`` overrides ``train_params.epoches`` (the total count,
    not the number of new epochs). ``num_workers=None``: :func:`default_num_workers`. ``skip_bad_frames``: a
    frame whose reading raises :class:`~opencood_radar.errors.DataError` is dropped and listed in
    ``bad_frames.yaml`` (default: the run stops). ``val_ap(model, hypes, split_dir, device, amp) -> AP@0.5``:
    the validation AP, needed when ``train_params.select_by`` is ``val_ap50`` or ``eval_ap`` is on (e.g.
    :func:`opencood_radar.eval.runner.validation_ap50`). ``pretrained``: a checkpoint of the official code to start
    a new run from (:func:`opencood_radar.models.official_checkpoints.load_official`). Validation, selection (``train_params.select_by``),
    early stop (``train_params.early_stop_patience``) and the checkpoint cadence: see the module docstring.
    Under ``torchrun`` every rank trains on its share; rank 0 alone writes files.
    """
    run = setup_run(hypes, model_dir, logs_dir, epochs, seed, amp, device, num_workers, progress, log,
                    skip_bad_frames, val_ap, pretrained)
    sel, p = run.sel, run.params
    run.say(f"training {run.hypes.get('name')} on {len(run.train_set)} samples ({run.world} process(es), {run.dev}), "
            f"epochs {run.init_epoch}..{p['total_epochs']}, run folder {run.run_dir}")
    stopped = should_stop(run.history, sel["select_by"], sel["early_stop_patience"])
    if stopped:
        run.say(f"{run.run_dir}: stopped early before (no better {sel['select_by']} in "
                f"{sel['early_stop_patience']} eval epochs): nothing to train")
    finished = False
    try:
        for epoch in ([] if stopped else range(run.init_epoch, max(p["total_epochs"], run.init_epoch))):
            row = train_epoch(run, epoch)
            done = row["epoch"]
            loss = row["train_loss"] if row["train_loss"] is not None else float("nan")
            msg = f"epoch {done}/{p['total_epochs']}: train loss {loss:.4f}"
            if run.val_loader is not None and done % p["eval_freq"] == 0:
                msg += validate_epoch(run, row)
            msg += f" ({row['time_s']:.1f} s)"
            if _end_epoch(run, row, msg):
                break
        _finish(run)
        finished = True
    except BaseException as exc:
        _mark_failed(run, model_dir, exc)
        raise
    finally:
        if run.writer is not None:
            run.writer.close()
        if run.lock is not None:
            run.lock.release()
        ddp.destroy(run.world, ok=finished)
    return run.run_dir
