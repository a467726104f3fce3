"""Training engine: OpenCOOD-style run folders, optimiser / scheduler from hypes, checkpoints, resume,
validation, data-parallel (``torchrun``) and mixed precision.

Conventions follow OpenCOOD's ``tools/train.py`` / ``tools/train_utils.py`` (HOST_FACTS §2-§3):

- a run folder ``<logs>/<name>_<YYYY_MM_DD_HH_MM_SS>/`` holding ``config.yaml`` (the hypes as used) and
  ``net_epoch<N>.pth`` (a plain ``state_dict``, loadable by OpenCOOD's ``load_saved_model``), where N counts
  finished epochs (OpenCOOD saves ``epoch + 1``);
- resume = load the highest ``net_epoch<N>.pth`` of ``--model_dir`` and continue with epoch N;
- optimiser ``getattr(torch.optim, core_method)(params, lr=lr, **args)``;
- schedulers ``step``, ``multistep``, ``exponential`` (stepped once per epoch) and ``cosineannealwarm``
  (linear warm-up then cosine, stepped once per iteration, as the newer OpenCOOD forks do with timm).

Besides the OpenCOOD file we keep ``train_state_epoch<N>.pth`` (optimiser, scheduler, AMP scaler, RNG) so a
resumed run continues exactly; a run folder without it (e.g. OpenCOOD's own) resumes with a fresh optimiser
and a fast-forwarded scheduler. Every file is written atomically.
"""
from __future__ import annotations

import copy
import math
import os
import random
import re
import time
from datetime import datetime
from typing import Any, Optional, Tuple

import numpy as np
import torch
import yaml

from opencood_radar.utils.atomic import atomic_path, atomic_write_text

CHECKPOINT_RE = re.compile(r"^net_epoch(\d+)\.pth$")
DEFAULT_LOGS_DIR = "opencood_radar_logs"


from opencood_radar.errors import TrainConfigError  # noqa: F401  (re-exported)


def _src(hypes: dict) -> str:
    return str(hypes.get("__file__", "hypes"))


def _require(hypes: dict, path: str, kind=None, expected: str = ""):
    cur: Any = hypes
    for part in path.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise TrainConfigError(f"{_src(hypes)}: {path}: expected {expected or 'a value'}, got nothing (key missing)")
        cur = cur[part]
    if kind is not None and (not isinstance(cur, kind) or isinstance(cur, bool) and kind is not bool):
        raise TrainConfigError(f"{_src(hypes)}: {path}: expected {expected or kind}, got {cur!r}")
    return cur


# ----------------------------------------------------------------------------------------------------------
# seeding / devices
# ----------------------------------------------------------------------------------------------------------
def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (all devices)."""
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    if torch.cuda.is_available():
        torch.cuda.manual_seed_all(seed)


def resolve_device(name: Optional[str], local_rank: int = 0) -> torch.device:
    """``cpu`` | ``cuda`` | ``cuda:K`` | None (cuda when available). Asking for CUDA without a GPU is an error."""
    if name is None:
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise RuntimeError(f"--device {name}: CUDA is not available on this machine (use --device cpu)")
        if name == "cuda":
            return torch.device("cuda", local_rank)
        return torch.device(name)
    if name != "cpu":
        raise ValueError(f"--device: expected cpu, cuda or cuda:K, got {name!r}")
    return torch.device("cpu")


def to_device(obj: Any, device: torch.device) -> Any:
    """Move every tensor inside nested dicts / lists / tuples to ``device`` (other leaves unchanged)."""
    if isinstance(obj, torch.Tensor):
        return obj.to(device, non_blocking=True)
    if isinstance(obj, dict):
        return {k: to_device(v, device) for k, v in obj.items()}
    if isinstance(obj, list):
        return [to_device(v, device) for v in obj]
    if isinstance(obj, tuple):
        return tuple(to_device(v, device) for v in obj)
    return obj


# ----------------------------------------------------------------------------------------------------------
# distributed
# ----------------------------------------------------------------------------------------------------------
def dist_env() -> Tuple[int, int, int]:
    """(rank, world_size, local_rank) from the ``torchrun`` environment; (0, 1, 0) when not distributed."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    return rank, world, local


def init_distributed(device: torch.device) -> Tuple[int, int]:
    """Initialise the default process group when launched by ``torchrun`` (gloo on CPU, NCCL on GPU)."""
    rank, world, _ = dist_env()
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(backend=backend, init_method="env://")
    return dist.get_rank(), dist.get_world_size()


def _barrier(world: int) -> None:
    if world > 1:
        import torch.distributed as dist

        dist.barrier()


# ----------------------------------------------------------------------------------------------------------
# optimiser / scheduler
# ----------------------------------------------------------------------------------------------------------
def setup_optimizer(hypes: dict, model: torch.nn.Module) -> torch.optim.Optimizer:
    """OpenCOOD: ``getattr(torch.optim, optimizer.core_method)(params, lr=optimizer.lr, **optimizer.args)``."""
    sec = _require(hypes, "optimizer", dict, "a section {core_method, lr, args}")
    extra = sorted(set(sec) - {"core_method", "lr", "args"})
    if extra:
        raise TrainConfigError(f"{_src(hypes)}: optimizer.{extra[0]}: unknown key; expected only core_method, lr, args")
    name = _require(hypes, "optimizer.core_method", str, "the name of a torch.optim class, e.g. Adam")
    lr = _require(hypes, "optimizer.lr", (int, float), "a learning rate (number)")
    args = sec.get("args") or {}
    if not isinstance(args, dict):
        raise TrainConfigError(f"{_src(hypes)}: optimizer.args: expected a mapping, got {args!r}")
    cls = getattr(torch.optim, name, None)
    if not (isinstance(cls, type) and issubclass(cls, torch.optim.Optimizer)):
        known = sorted(n for n in dir(torch.optim) if isinstance(getattr(torch.optim, n), type)
                       and issubclass(getattr(torch.optim, n), torch.optim.Optimizer) and n != "Optimizer")
        raise TrainConfigError(f"{_src(hypes)}: optimizer.core_method: unknown optimizer {name!r}; known: {', '.join(known)}")
    try:
        return cls(model.parameters(), lr=float(lr), **args)
    except TypeError as exc:
        raise TrainConfigError(f"{_src(hypes)}: optimizer.args: {exc}") from exc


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
        raise TrainConfigError(f"{_src(hypes)}: lr_scheduler: expected a section with a core_method, got {sec!r}")
    method = sec["core_method"]
    if method not in SCHEDULER_KEYS:
        raise TrainConfigError(
            f"{_src(hypes)}: lr_scheduler.core_method: unknown scheduler {method!r}; known: {', '.join(SCHEDULER_KEYS)}"
        )
    extra = sorted(set(sec) - SCHEDULER_KEYS[method])
    if extra:
        raise TrainConfigError(
            f"{_src(hypes)}: lr_scheduler.{extra[0]}: unknown key for {method}; expected {sorted(SCHEDULER_KEYS[method])}"
        )
    S = torch.optim.lr_scheduler
    if method == "step":
        step = _require(hypes, "lr_scheduler.step_size", None, "an epoch count")
        if isinstance(step, list):  # OpenCOOD yamls often give a one-element list
            if len(step) != 1:
                raise TrainConfigError(f"{_src(hypes)}: lr_scheduler.step_size: expected one int for step, got {step!r}")
            step = step[0]
        return Scheduler(S.StepLR(optimizer, step_size=int(step), gamma=float(sec.get("gamma", 0.1))), "epoch")
    if method == "multistep":
        ms = _require(hypes, "lr_scheduler.step_size", list, "a list of epoch milestones")
        return Scheduler(S.MultiStepLR(optimizer, milestones=[int(m) for m in ms], gamma=float(sec.get("gamma", 0.1))), "epoch")
    if method == "exponential":
        return Scheduler(S.ExponentialLR(optimizer, gamma=float(_require(hypes, "lr_scheduler.gamma", (int, float)))), "epoch")
    # cosineannealwarm
    epochs = int(sec.get("epoches", _require(hypes, "train_params.epoches", int)))
    warm_ep = int(sec.get("warmup_epoches", 0))
    base = float(optimizer.param_groups[0]["lr"])
    warm_lr = float(sec.get("warmup_lr", base))
    lr_min = float(sec.get("lr_min", 0.0))
    total, warm = epochs * iters_per_epoch, warm_ep * iters_per_epoch
    fn = lambda it: cosine_warmup_factor(it, total, warm, base, warm_lr, lr_min)  # noqa: E731
    return Scheduler(S.LambdaLR(optimizer, fn), "iter")


# ----------------------------------------------------------------------------------------------------------
# run folders and checkpoints
# ----------------------------------------------------------------------------------------------------------
def _plain(obj):
    """Hypes -> plain YAML-able python (numpy arrays/scalars to lists/floats; private ``__x__`` keys dropped)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items() if not (isinstance(k, str) and k.startswith("__"))}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def dump_hypes(hypes: dict, path: str) -> None:
    atomic_write_text(path, yaml.safe_dump(_plain(hypes), sort_keys=False))


def create_run_dir(hypes: dict, logs_dir: str = DEFAULT_LOGS_DIR) -> str:
    """``<logs_dir>/<name>_<YYYY_MM_DD_HH_MM_SS>/`` with ``config.yaml`` (a unique suffix if the second repeats)."""
    name = str(_require(hypes, "name", str, "a run name"))
    stamp = datetime.now().strftime("%Y_%m_%d_%H_%M_%S")
    base = os.path.join(logs_dir, f"{name}_{stamp}")
    path, k = base, 1
    while os.path.exists(path):
        path, k = f"{base}_{k}", k + 1
    os.makedirs(path)
    dump_hypes(hypes, os.path.join(path, "config.yaml"))
    return path


def find_last_checkpoint(model_dir: str) -> int:
    """Highest N of ``net_epoch<N>.pth`` in ``model_dir`` (0 when there is none)."""
    best = 0
    if os.path.isdir(model_dir):
        for f in os.listdir(model_dir):
            m = CHECKPOINT_RE.match(f)
            if m:
                best = max(best, int(m.group(1)))
    return best


def _unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") and isinstance(
        model, (torch.nn.parallel.DistributedDataParallel, torch.nn.DataParallel)) else model


def save_checkpoint(model_dir: str, epoch: int, model, optimizer=None, scheduler=None, scaler=None) -> str:
    """Atomically write ``net_epoch<epoch>.pth`` (state_dict) and ``train_state_epoch<epoch>.pth``."""
    path = os.path.join(model_dir, f"net_epoch{epoch}.pth")
    with atomic_path(path) as tmp:
        torch.save(_unwrap(model).state_dict(), tmp)
    state = {
        "epoch": epoch,
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "scheduler": None if scheduler is None else scheduler.state_dict(),
        "scaler": None if scaler is None else scaler.state_dict(),
        "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()},
    }
    with atomic_path(os.path.join(model_dir, f"train_state_epoch{epoch}.pth")) as tmp:
        torch.save(state, tmp)
    return path


def load_model_weights(model: torch.nn.Module, model_dir: str, epoch: Optional[int] = None,
                       map_location="cpu") -> int:
    """Load ``net_epoch<epoch>.pth`` (default: the latest) into ``model``; returns the epoch loaded."""
    ep = find_last_checkpoint(model_dir) if epoch is None else int(epoch)
    path = os.path.join(model_dir, f"net_epoch{ep}.pth")
    if ep <= 0 or not os.path.isfile(path):
        raise FileNotFoundError(f"{model_dir}: no checkpoint net_epoch<N>.pth found" if epoch is None
                                else f"{path}: checkpoint not found")
    state = torch.load(path, map_location=map_location, weights_only=True)
    _unwrap(model).load_state_dict(state)
    return ep


def load_train_state(model_dir: str, epoch: int, optimizer, scheduler: Scheduler, scaler=None) -> bool:
    """Restore optimiser / scheduler / scaler / RNG from ``train_state_epoch<epoch>.pth``; False if absent."""
    path = os.path.join(model_dir, f"train_state_epoch{epoch}.pth")
    if not os.path.isfile(path):
        return False
    state = torch.load(path, map_location="cpu", weights_only=False)
    if state.get("optimizer") is not None:
        optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state.get("scheduler"))
    if scaler is not None and state.get("scaler") is not None:
        scaler.load_state_dict(state["scaler"])
    rng = state.get("rng") or {}
    if "torch" in rng:
        torch.set_rng_state(rng["torch"])
    if "numpy" in rng:
        np.random.set_state(rng["numpy"])
    if "python" in rng:
        random.setstate(rng["python"])
    return True


# ----------------------------------------------------------------------------------------------------------
# data
# ----------------------------------------------------------------------------------------------------------
def override_data_dirs(hypes: dict, data_dir: Optional[str]) -> dict:
    """``--data_dir DIR`` -> ``root_dir = DIR/train``, ``validate_dir = DIR/validate``, ``test_dir = DIR/test``."""
    if not data_dir:
        return hypes
    hypes = copy.deepcopy(hypes)
    for key, sub in (("root_dir", "train"), ("validate_dir", "validate"), ("test_dir", "test")):
        hypes[key] = os.path.join(data_dir, sub)
    return hypes


def make_loader(dataset, batch_size: int, train: bool, num_workers: int = 0, seed: int = 0,
                world: int = 1, rank: int = 0, collate: str = "train"):
    """DataLoader with the dataset's own collate (``collate_batch_train``, or ``collate_batch_test`` for
    ``collate="test"``, batch size 1 as OpenCOOD's inference). ``train`` shuffles (and shards under torchrun)."""
    from torch.utils.data import DataLoader, DistributedSampler

    collate = dataset.collate_batch_test if collate == "test" else dataset.collate_batch_train
    sampler = None
    if world > 1 and train:
        sampler = DistributedSampler(dataset, num_replicas=world, rank=rank, shuffle=True, seed=seed, drop_last=False)
    g = torch.Generator()
    g.manual_seed(seed)
    drop_last = bool(train and len(dataset) // max(world, 1) > batch_size)
    return DataLoader(dataset, batch_size=batch_size, shuffle=bool(train and sampler is None), sampler=sampler,
                      num_workers=num_workers, collate_fn=collate, drop_last=drop_last, generator=g,
                      worker_init_fn=_worker_init if num_workers else None, pin_memory=False)


def _worker_init(worker_id: int) -> None:
    s = torch.initial_seed() % (2**32)
    np.random.seed(s)
    random.seed(s)


def _tb_writer(run_dir: str):
    """A tensorboard SummaryWriter when ``torch.utils.tensorboard`` works, else None (quietly)."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # needs the tensorboard package

        return SummaryWriter(run_dir)
    except Exception:  # noqa: BLE001 - optional
        return None


def _loss_value(loss) -> float:
    return float(loss.detach().item())


# ----------------------------------------------------------------------------------------------------------
# the loop
# ----------------------------------------------------------------------------------------------------------
def train(hypes: dict, model_dir: Optional[str] = None, logs_dir: str = DEFAULT_LOGS_DIR,
          epochs: Optional[int] = None, seed: Optional[int] = None, amp: bool = False,
          device: Optional[str] = "cpu", num_workers: int = 0, progress: bool = True,
          log=print) -> str:
    """Train ``hypes`` (already loaded and validated); returns the run folder.

    ``model_dir`` given: resume from its latest ``net_epoch<N>.pth`` (continue at epoch N, in that folder).
    ``epochs`` overrides ``train_params.epoches`` (the total count, not the number of new epochs).
    Validation (mean loss on ``validate_dir``) runs every ``train_params.eval_freq`` epochs and checkpoints
    are written every ``train_params.save_freq`` epochs and after the last one. Under ``torchrun`` every
    rank trains on its ``DistributedSampler`` share; rank 0 alone writes files and validates.
    """
    from tqdm import tqdm

    from opencood_radar.registry import build_dataset, create_loss, create_model

    hypes = copy.deepcopy(hypes)
    tp = _require(hypes, "train_params", dict, "a section {batch_size, epoches, eval_freq, save_freq}")
    batch_size = int(_require(hypes, "train_params.batch_size", int, "a positive int"))
    if epochs is not None:
        tp["epoches"] = int(epochs)
    total_epochs = int(_require(hypes, "train_params.epoches", int, "a number of epochs (int)"))
    eval_freq = int(tp.get("eval_freq", 1))
    save_freq = int(tp.get("save_freq", 1))
    if batch_size <= 0 or eval_freq <= 0 or save_freq <= 0:
        raise TrainConfigError(f"{_src(hypes)}: train_params: batch_size, eval_freq, save_freq must be > 0, got {tp!r}")
    seed = int(tp.get("seed", 0) if seed is None else seed)
    tp["seed"] = seed

    _, _, local_rank = dist_env()
    dev = resolve_device(device, local_rank)
    rank, world = init_distributed(dev)
    if amp and dev.type != "cuda":
        raise ValueError("--amp (mixed precision) needs a GPU: use it with --device cuda")
    seed_everything(seed + rank)

    train_set = build_dataset(hypes, visualize=False, train=True)
    val_dir = hypes.get("validate_dir")
    val_set = None
    if val_dir and os.path.isdir(val_dir):
        val_set = build_dataset(hypes, visualize=False, train=False)
    elif rank == 0:
        log(f"validation skipped: validate_dir {val_dir!r} is not a folder")
    loader = make_loader(train_set, batch_size, True, num_workers, seed, world, rank)
    val_loader = make_loader(val_set, batch_size, False, num_workers, seed) if val_set is not None else None
    if len(loader) == 0:
        raise RuntimeError(f"{hypes.get('root_dir')}: the training set is empty")

    model = create_model(hypes).to(dev)
    criterion = create_loss(hypes)
    if isinstance(criterion, torch.nn.Module):
        criterion = criterion.to(dev)
    optimizer = setup_optimizer(hypes, model)
    scheduler = setup_lr_scheduler(hypes, optimizer, len(loader))
    scaler = torch.amp.GradScaler("cuda") if amp else None

    init_epoch = 0
    if model_dir:
        if not os.path.isdir(model_dir):
            raise FileNotFoundError(f"--model_dir {model_dir}: not a folder")
        run_dir = model_dir
        init_epoch = find_last_checkpoint(model_dir)
        if init_epoch > 0:
            load_model_weights(model, model_dir, init_epoch, map_location=dev)
            if not load_train_state(model_dir, init_epoch, optimizer, scheduler, scaler):
                scheduler.fast_forward(init_epoch, len(loader))
            log(f"resuming from {model_dir}/net_epoch{init_epoch}.pth (epoch {init_epoch})")
        if rank == 0 and not os.path.isfile(os.path.join(model_dir, "config.yaml")):
            dump_hypes(hypes, os.path.join(model_dir, "config.yaml"))
    else:
        run_dir = create_run_dir(hypes, logs_dir) if rank == 0 else ""
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[dev.index] if dev.type == "cuda" else None, find_unused_parameters=True)

    writer = _tb_writer(run_dir) if rank == 0 else None
    show = progress and rank == 0
    if rank == 0:
        log(f"training {hypes.get('name')} on {len(train_set)} samples ({world} process(es), {dev}), "
            f"epochs {init_epoch}..{total_epochs}, run folder {run_dir}")
    try:
        for epoch in range(init_epoch, max(total_epochs, init_epoch)):
            if isinstance(getattr(loader, "sampler", None), torch.utils.data.DistributedSampler):
                loader.sampler.set_epoch(epoch)
            model.train()
            pbar = tqdm(total=len(loader), leave=False, disable=not show, desc=f"epoch {epoch}")
            t0, losses = time.time(), []
            for i, batch in enumerate(loader):
                batch = to_device(batch, dev)
                optimizer.zero_grad(set_to_none=True)
                with torch.autocast(device_type="cuda", dtype=torch.float16, enabled=bool(amp)):
                    out = model(batch["ego"])
                    loss = criterion(out, batch["ego"]["label_dict"])
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"epoch {epoch} batch {i}: loss is {loss.item()} (not finite)")
                if show and hasattr(criterion, "logging"):
                    criterion.logging(epoch, i, len(loader), writer, pbar=pbar)
                if scaler is not None:
                    scaler.scale(loss).backward()
                    scaler.step(optimizer)
                    scaler.update()
                else:
                    loss.backward()
                    optimizer.step()
                scheduler.step_iter()
                losses.append(_loss_value(loss))
                pbar.update(1)
            pbar.close()
            scheduler.step_epoch()
            done = epoch + 1
            if rank == 0:
                msg = f"epoch {done}/{total_epochs}: train loss {np.mean(losses):.4f} ({time.time() - t0:.1f} s)"
                if writer is not None:
                    writer.add_scalar("train_loss_epoch", float(np.mean(losses)), done)
                    writer.add_scalar("lr", optimizer.param_groups[0]["lr"], done)
                if val_loader is not None and done % eval_freq == 0:
                    vl = validation_loss(_unwrap(model), criterion, val_loader, dev, amp)
                    msg += f", validation loss {vl:.4f}"
                    if writer is not None:
                        writer.add_scalar("validate_loss", vl, done)
                log(msg)
                if done % save_freq == 0 or done == total_epochs:
                    save_checkpoint(run_dir, done, model, optimizer, scheduler, scaler)
            _barrier(world)
    finally:
        if writer is not None:
            writer.close()
        if world > 1:
            import torch.distributed as dist

            if dist.is_initialized():
                dist.destroy_process_group()
    return run_dir


@torch.no_grad()
def validation_loss(model, criterion, loader, device, amp: bool = False) -> float:
    """Mean loss over ``loader`` in eval mode (OpenCOOD's validation)."""
    model.eval()
    vals = []
    for batch in loader:
        batch = to_device(batch, device)
        with torch.autocast(device_type="cuda", dtype=torch.float16, enabled=bool(amp)):
            out = model(batch["ego"])
            vals.append(_loss_value(criterion(out, batch["ego"]["label_dict"])))
    model.train()
    return float(np.mean(vals)) if vals else float("nan")
