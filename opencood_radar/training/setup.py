"""Setting a training run up: the trainer's keys, the datasets and loaders, the model, loss, optimiser and
scheduler, resume from a run folder, the data-parallel wrapper. :func:`setup_run` returns one
:class:`TrainRun` that the epoch, validation and selection steps read and update.
"""
from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional

import torch

from opencood_radar.errors import TrainConfigError
from opencood_radar.models.official_checkpoints import load_official
from opencood_radar.registry import build_dataset, create_loss, create_model
import opencood_radar.training.checkpoint as ckpt
import opencood_radar.training.ddp as ddp
from opencood_radar.training.data import (EpochSampler, SeededItems, TaggedCollate, default_num_workers,
                                          make_train_loader, split_fingerprint)
import opencood_radar.training.epoch as epoch_step
from opencood_radar.training.optim import setup_lr_scheduler, setup_optimizer
from opencood_radar.training.params import find_unused_setting, require, selection_params, src
from opencood_radar.training.provenance import check_hypes, collect
from opencood_radar.training.rng import capture_rng, restore_rng, seed_everything
from opencood_radar.training.run_folder import (acquire_run_lock, create_run_dir, dump_hypes, plain,
                                                remove_stale_temporaries)
from opencood_radar.utils.writable import require_writable_dir
from opencood_radar.training.select import rule_warning
from opencood_radar.utils.safe_yaml import dump_yaml

#: ``val_ap(model, hypes, split_dir, device, amp) -> AP@0.5``: the validation AP the caller hands in
#: (``opencood-radar train`` passes :func:`opencood_radar.eval.runner.validation_ap50`)
ValAp = Callable[..., float]


def _tb_writer(run_dir: str):
    """A tensorboard SummaryWriter when ``torch.utils.tensorboard`` works, else None (quietly)."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # needs the tensorboard package

        return SummaryWriter(run_dir)
    except Exception:  # noqa: BLE001 - optional
        return None


def load_hypes_for(hypes_yaml, model_dir):
    """Hypes from ``--hypes_yaml``, or from ``<model_dir>/config.yaml`` when only a model_dir is given."""
    from opencood_radar.config import load_hypes

    path = hypes_yaml or (os.path.join(model_dir, "config.yaml") if model_dir else None)
    if hypes_yaml:
        from opencood_radar.config.hypes_files import resolve_hypes_path
        path = resolve_hypes_path(hypes_yaml)
    if path is None:
        raise ValueError("give --hypes_yaml (or --model_dir to resume)")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: hypes YAML not found")
    return load_hypes(path)


def train_params(hypes: dict, epochs: Optional[int], seed: Optional[int]) -> Dict[str, Any]:
    """``train_params`` checked (errors name the file and key); ``epochs`` / ``seed`` override the YAML's
    (written back into ``hypes``, so the run folder's ``config.yaml`` says what ran)."""
    tp = require(hypes, "train_params", dict, "a section {batch_size, epoches, eval_freq, save_freq}")
    batch_size = int(require(hypes, "train_params.batch_size", int, "a positive int"))
    if epochs is not None:
        tp["epoches"] = int(epochs)
    total_epochs = int(require(hypes, "train_params.epoches", int, "a number of epochs (int)"))
    eval_freq = int(tp.get("eval_freq", 1))
    save_freq = int(tp.get("save_freq", 1))
    if batch_size <= 0 or eval_freq <= 0 or save_freq <= 0:
        raise TrainConfigError(f"{src(hypes)}: train_params: batch_size, eval_freq, save_freq must be > 0, got {tp!r}")
    seed = int(tp.get("seed", 0) if seed is None else seed)
    tp["seed"] = seed
    return {"batch_size": batch_size, "total_epochs": total_epochs, "eval_freq": eval_freq, "save_freq": save_freq,
            "seed": seed, "find_unused": find_unused_setting(hypes)}


@dataclass
class TrainRun:
    """Everything one training run holds; built by :func:`setup_run`."""
    hypes: dict
    params: Dict[str, Any]
    dev: torch.device
    rank: int
    world: int
    amp: bool
    log: Callable
    say: Callable
    sel: Dict[str, Any]
    skip_bad_frames: bool
    val_ap: Optional[ValAp]
    train_set: Any = None
    val_set: Any = None
    val_dir: Optional[str] = None
    loader: Any = None
    val_loader: Any = None
    model: Any = None
    criterion: Any = None
    optimizer: Any = None
    scheduler: Any = None
    scaler: Any = None
    init_epoch: int = 0
    history: List[Dict[str, Any]] = field(default_factory=list)
    bad_frames: List[dict] = field(default_factory=list)
    run_dir: str = ""
    provenance: Dict[str, Any] = field(default_factory=dict)
    hypes_text: str = ""
    writer: Any = None
    show: bool = False
    nonfinite_run: int = 0
    lock: Any = None  # the run folder's train.lock (rank 0), released when training ends


def _build_data(run: TrainRun, num_workers: int) -> None:
    """Training / validation datasets and loaders (validation skipped when ``validate_dir`` is no folder)."""
    hypes, p = run.hypes, run.params
    run.train_set = build_dataset(hypes, visualize=False, train=True)
    run.val_dir = hypes.get("validate_dir")
    if run.val_dir and os.path.isdir(run.val_dir):
        run.val_set = build_dataset(hypes, visualize=False, train=False)
    else:
        run.say(f"validation skipped: validate_dir {run.val_dir!r} is not a folder")
    run.sel = selection_params(hypes, run.val_set is not None)
    if run.sel["requested"] != run.sel["select_by"]:
        run.say(f"train_params.select_by {run.sel['requested']}: no validation set, the last epoch is selected")
    rule_note = rule_warning(run.sel["select_by"], p["eval_freq"], p["total_epochs"]) if run.val_set else None
    if rule_note:
        run.say(f"warning: {rule_note}")
    if run.sel["eval_ap"] and run.val_ap is None:
        raise TrainConfigError(
            f"{src(hypes)}: train_params.select_by val_ap50 / eval_ap: the validation AP needs val_ap= (e.g. "
            "opencood_radar.eval.runner.validation_ap50, which `opencood-radar train` passes)")
    pin = run.dev.type == "cuda"
    args = (p["batch_size"], p["seed"], run.world, run.rank, num_workers, pin, run.skip_bad_frames)
    run.loader = make_train_loader(run.train_set, *args)
    if run.val_set is not None:
        run.val_loader = make_train_loader(run.val_set, *args, shuffle=False, pad=False, drop_last=False)
    if len(run.loader) == 0:
        raise RuntimeError(f"{hypes.get('root_dir')}: the training set is empty")


def _build_model(run: TrainRun) -> None:
    """Model, loss, optimiser, scheduler and (with ``amp``) the GradScaler, on the run's device."""
    run.model = create_model(run.hypes).to(run.dev)
    run.criterion = create_loss(run.hypes)
    if isinstance(run.criterion, torch.nn.Module):
        run.criterion = run.criterion.to(run.dev)
    run.optimizer = setup_optimizer(run.hypes, run.model)
    run.scheduler = setup_lr_scheduler(run.hypes, run.optimizer, len(run.loader))
    run.scaler = torch.amp.GradScaler("cuda") if run.amp else None


def _load_pretrained(run: TrainRun, path: str) -> None:
    """Start from a checkpoint saved by the official Where2comm / BM2CP / V2X-R code (``train --pretrained``):
    strict key map of :func:`opencood_radar.models.official_checkpoints.load_official`, layout detected."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"--pretrained {path}: not a file")
    layout, skipped = load_official(run.model, path)
    run.say(f"--pretrained {path}: loaded as layout '{layout}'" + (f" ({len(skipped)} fixed official buffers "
                                                                     "not needed)" if skipped else ""))


def _resume(run: TrainRun, model_dir: str) -> None:
    """Continue the run in ``model_dir`` from its newest valid checkpoint pair: weights, optimiser, scheduler,
    scaler, every rank's RNG, the history and the bad frames restored."""
    if not os.path.isdir(model_dir):
        raise FileNotFoundError(f"--model_dir {model_dir}: not a folder")
    run.run_dir = model_dir
    rank, say = run.rank, run.say
    if rank == 0:
        gone = remove_stale_temporaries(model_dir)
        if gone:
            say(f"removed {len(gone)} stale temporary file(s) of an interrupted write: {', '.join(gone)}")
    ep, net, ts = ckpt.resolve_resume(model_dir, map_location=run.dev, log=say if rank == 0 else None)
    if ep > 0:
        path = ckpt.net_path(model_dir, ep)
        changed = check_hypes(ckpt.stored_hypes(ts), run.hypes, path, log=say) if rank == 0 else []
        ckpt.load_state_into(run.model, net, path, ("hypes keys changed since training: " + ", ".join(changed[:12]))
                             if changed else "")
        if ts is not None:
            ckpt.apply_train_state(ts, run.optimizer, run.scheduler, run.scaler, ckpt.train_state_path(model_dir, ep))
            ranks = ts.get("rng_ranks")
            if run.world > 1 and isinstance(ranks, list) and len(ranks) == run.world:
                restore_rng(ranks[rank], ckpt.train_state_path(model_dir, ep))
            run.history = [dict(r) for r in (ts.get("history") or []) if int(r.get("epoch", 0)) <= ep]
            run.bad_frames = list(ts.get("bad_frames") or [])
        else:
            run.scheduler.fast_forward(ep, len(run.loader))
        run.init_epoch = ep
        say(f"resuming from {path} (epoch {ep})")
    if rank == 0 and not os.path.isfile(os.path.join(model_dir, "config.yaml")):
        dump_hypes(run.hypes, os.path.join(model_dir, "config.yaml"))


def _probe_unused(model, criterion, train_set, seed, epoch, batch_size, world, rank, dev, amp) -> List[str]:
    """Parameters without a gradient on this rank's first batch (RNG states left as they were)."""
    sampler = EpochSampler(len(train_set), seed, world=world, rank=rank)
    sampler.set_epoch(epoch)
    items = SeededItems(train_set, seed, skip_bad_frames=True)
    entries = [items[(epoch, i)] for i in sampler.indices()[:batch_size]]
    batch, _, _ = TaggedCollate(train_set.collate_batch_train)(entries)
    if batch is None:
        return ["<probe batch unreadable>"]
    saved = capture_rng()
    try:
        loss = epoch_step.forward_loss(model, criterion, ddp.to_device(batch, dev), dev, amp)
        return ddp.unused_parameters(model, loss)
    finally:
        restore_rng(saved)


def _wrap_ddp(run: TrainRun) -> None:
    """Under ``torchrun``: DistributedDataParallel, ``find_unused_parameters`` from the hypes or probed."""
    find_unused, p = run.params["find_unused"], run.params
    if find_unused is None:
        unused = _probe_unused(run.model, run.criterion, run.train_set, p["seed"], run.init_epoch, p["batch_size"],
                               run.world, run.rank, run.dev, run.amp)
        find_unused = ddp.any_rank(bool(unused), run.world, run.dev)
        if find_unused:
            run.say(f"find_unused_parameters on: no gradient for {', '.join(unused[:6])}"
                    + (" ..." if len(unused) > 6 else ""))
    run.model = torch.nn.parallel.DistributedDataParallel(
        run.model, device_ids=[run.dev.index] if run.dev.type == "cuda" else None,
        find_unused_parameters=bool(find_unused))


def setup_run(hypes: dict, model_dir: Optional[str], logs_dir: str, epochs: Optional[int], seed: Optional[int],
              amp: bool, device: Optional[str], num_workers: Optional[int], progress: bool, log: Callable,
              skip_bad_frames: bool, val_ap: Optional[ValAp] = None, pretrained: Optional[str] = None) -> TrainRun:
    """A ready :class:`TrainRun` (see :func:`opencood_radar.training.loop.train` for the arguments)."""
    hypes = copy.deepcopy(hypes)
    params = train_params(hypes, epochs, seed)
    dev = ddp.resolve_device(device)
    rank, world = ddp.init_distributed(dev)
    if amp and dev.type != "cuda":
        raise ValueError("--amp (mixed precision) needs a GPU: use it with --device cuda")
    if num_workers is None:
        num_workers = default_num_workers(world)
    seed_everything(params["seed"] + rank)
    run = TrainRun(hypes=hypes, params=params, dev=dev, rank=rank, world=world, amp=bool(amp), log=log,
                   say=log if rank == 0 else (lambda *_: None), sel={}, skip_bad_frames=bool(skip_bad_frames),
                   val_ap=val_ap)
    if rank == 0:  # before any work: the run folder is writable and no other trainer uses it
        if model_dir and os.path.isdir(model_dir):
            require_writable_dir(model_dir, "--model_dir")
            run.lock = acquire_run_lock(model_dir, log)
        elif not model_dir:
            require_writable_dir(logs_dir, "logs folder")
    try:
        _build_data(run, num_workers)
        _build_model(run)
        if pretrained and not model_dir:
            _load_pretrained(run, pretrained)
        if model_dir:
            _resume(run, model_dir)
        else:
            run.run_dir = create_run_dir(hypes, logs_dir) if rank == 0 else ""
            if rank == 0:
                run.lock = acquire_run_lock(run.run_dir, log)
    except BaseException:
        if run.lock is not None:
            run.lock.release()
        raise
    if world > 1:
        _wrap_ddp(run)
    run.provenance = collect(hypes, params["seed"], split_fingerprint(run.train_set, hypes.get("root_dir")),
                             world) if rank == 0 else {}
    run.hypes_text = dump_yaml(plain(hypes), sort_keys=False)
    run.writer = _tb_writer(run.run_dir) if rank == 0 else None
    run.show = progress and rank == 0
    return run
