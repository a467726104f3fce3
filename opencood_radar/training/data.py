"""Data loading for training: an epoch-seeded order, per-sample seeded RNGs, and skipping bad frames.

Exact resume rests on two rules:

* the order of epoch ``e`` is a permutation drawn from ``(seed, e)`` alone (:class:`EpochSampler`), not from a
  generator that earlier epochs advanced, so a run resumed at epoch ``e`` reads the same order;
* each sample is read with the global RNGs (python, numpy, torch CPU) seeded from ``(seed, epoch, index)``
  and the dataset's ``set_epoch(epoch)`` called first (:class:`SeededItems`), so what a sample draws does not
  depend on the worker that reads it, on ``num_workers``, on persistent workers or on a restart. In the main
  process (``num_workers=0``) the global states are put back afterwards, so the model's own random draws
  (dropout) follow the trainer's RNG, which the train state saves.

With ``skip_bad_frames`` a frame whose ``__getitem__`` raises :class:`~opencood_radar.errors.DataError`
(corrupt or truncated file, bad pose ...) is dropped from its batch and reported to the caller; other
exceptions still stop the run.
"""
from __future__ import annotations

import os
import random
from typing import Any, Iterator, List, Optional, Tuple

import numpy as np
import torch

from opencood_radar.errors import DataError

_MIX = 1_000_003


def default_num_workers(world: int = 1) -> int:
    """DataLoader workers per process: one core kept for the training process, at most 4."""
    cores = os.cpu_count() or 1
    return int(min(4, max(0, cores // max(world, 1) - 1)))


def frame_label(dataset, idx: int) -> str:
    """``<scenario>/<timestamp>`` of sample ``idx`` when the dataset indexes scenarios, else ``index <idx>``."""
    try:
        si, ti = dataset.samples[idx]
        scen = dataset.scenarios[si]
        return f"{scen.name}/{scen.timestamps[ti]}"
    except Exception:  # noqa: BLE001 - any other dataset: the index is what we know
        return f"index {idx}"


def split_fingerprint(dataset, root: Optional[str]) -> dict:
    """Scenario names and frame counts of a split (for provenance) plus a hash of both."""
    import hashlib

    scen = {}
    try:
        for s in dataset.scenarios:
            scen[str(s.name)] = int(len(s.timestamps))
    except Exception:  # noqa: BLE001 - datasets without a scenario index: folder names only
        if root and os.path.isdir(root):
            scen = {n: None for n in sorted(os.listdir(root)) if os.path.isdir(os.path.join(root, n))}
    text = "\n".join(f"{k}:{v}" for k, v in sorted(scen.items())) + f"\nframes:{len(dataset)}"
    return {"root": os.path.abspath(root) if root else None, "frames": int(len(dataset)),
            "scenarios": scen, "sha256": hashlib.sha256(text.encode()).hexdigest()[:16]}


class EpochSampler(torch.utils.data.Sampler):
    """Indices of this rank for the epoch set by :meth:`set_epoch`.

    ``shuffle``: a permutation from ``torch.Generator().manual_seed(seed * 1000003 + epoch)``; under
    ``world`` ranks the list is padded (repeating its start) to a multiple of ``world`` so that every rank
    makes the same number of steps, then rank ``r`` takes every ``world``-th index from ``r``.
    ``tagged``: yield ``(epoch, index)`` pairs for :class:`SeededItems`.
    """

    def __init__(self, n: int, seed: int = 0, shuffle: bool = True, world: int = 1, rank: int = 0,
                 tagged: bool = False, pad: bool = True):
        self.n, self.seed, self.shuffle = int(n), int(seed), bool(shuffle)
        self.world, self.rank, self.tagged, self.pad = int(world), int(rank), bool(tagged), bool(pad)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def indices(self) -> List[int]:
        if self.shuffle:
            g = torch.Generator()
            g.manual_seed((self.seed * _MIX + self.epoch) % (2**63))
            idx = torch.randperm(self.n, generator=g).tolist()
        else:
            idx = list(range(self.n))
        if self.world > 1:
            if self.pad and self.n and len(idx) % self.world:
                extra = self.world - len(idx) % self.world
                idx += (idx * (extra // max(len(idx), 1) + 1))[:extra]
            idx = idx[self.rank::self.world]
        return idx

    def __iter__(self) -> Iterator[Any]:
        idx = self.indices()
        return iter([(self.epoch, i) for i in idx] if self.tagged else idx)

    def __len__(self) -> int:
        return len(self.indices()) if self.world > 1 else self.n


def _sample_seed(seed: int, epoch: int, idx: int) -> int:
    return int(np.random.SeedSequence([int(seed) % (2**32), int(epoch), int(idx)]).generate_state(1)[0])


class SeededItems(torch.utils.data.Dataset):
    """``dataset`` read by ``(epoch, index)`` keys with per-sample seeded RNGs (see the module docstring).

    Returns ``("ok", epoch, index, item)`` or, with ``skip_bad_frames`` and a
    :class:`~opencood_radar.errors.DataError`, ``("bad", epoch, index, message)``.
    """

    def __init__(self, dataset, seed: int = 0, skip_bad_frames: bool = False):
        self.dataset = dataset
        self.seed = int(seed)
        self.skip_bad_frames = bool(skip_bad_frames)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key):
        epoch, idx = key if isinstance(key, tuple) else (0, key)
        set_epoch = getattr(self.dataset, "set_epoch", None)
        if callable(set_epoch) and getattr(self.dataset, "epoch", None) != epoch:
            set_epoch(epoch)
        in_worker = torch.utils.data.get_worker_info() is not None
        saved = None if in_worker else (random.getstate(), np.random.get_state(), torch.get_rng_state())
        s = _sample_seed(self.seed, epoch, idx)
        random.seed(s)
        np.random.seed(s)
        torch.default_generator.manual_seed(s)
        try:
            return ("ok", epoch, idx, self.dataset[idx])
        except DataError as exc:
            if not self.skip_bad_frames:
                raise
            return ("bad", epoch, idx, f"{type(exc).__name__}: {exc}")
        finally:
            if saved is not None:
                random.setstate(saved[0])
                np.random.set_state(saved[1])
                torch.set_rng_state(saved[2])


class TaggedCollate:
    """Collate of :class:`SeededItems` output: ``(batch or None, bad frames, indices of the batch)``.

    ``bad frames``: ``[{"epoch", "index", "error"}]``; ``batch`` is None when every frame of it was bad.
    A class, not a closure, so that DataLoader workers can pickle it.
    """

    def __init__(self, collate):
        self.collate = collate

    def __call__(self, entries) -> Tuple[Optional[Any], List[dict], List[int]]:
        good = [e for e in entries if e[0] == "ok"]
        bad = [{"epoch": int(e[1]), "index": int(e[2]), "error": str(e[3])} for e in entries if e[0] == "bad"]
        batch = self.collate([e[3] for e in good]) if good else None
        return batch, bad, [int(e[2]) for e in good]


def _worker_init(worker_id: int) -> None:
    s = torch.initial_seed() % (2**32)
    np.random.seed(s)
    random.seed(s)


def make_loader(dataset, batch_size: int, train: bool, num_workers: int = 0, seed: int = 0,
                world: int = 1, rank: int = 0, collate: str = "train", pin_memory: bool = False,
                persistent_workers: Optional[bool] = None):
    """DataLoader with the dataset's own collate (``collate_batch_train``, or ``collate_batch_test`` for
    ``collate="test"``, batch size 1 as OpenCOOD's inference), yielding the collated batches.

    ``train``: an :class:`EpochSampler` (shuffled from ``(seed, epoch)``; call ``loader.sampler.set_epoch``),
    sharded under torchrun, last incomplete batch dropped when there is more than one batch.
    ``persistent_workers`` defaults to ``num_workers > 0``.
    """
    from torch.utils.data import DataLoader

    fn = dataset.collate_batch_test if collate == "test" else dataset.collate_batch_train
    sampler = EpochSampler(len(dataset), seed, shuffle=True, world=world, rank=rank) if train else None
    drop_last = bool(train and len(dataset) // max(world, 1) > batch_size)
    g = torch.Generator()
    g.manual_seed(seed)
    persistent = bool(num_workers > 0) if persistent_workers is None else bool(persistent_workers and num_workers > 0)
    return DataLoader(dataset, batch_size=batch_size, shuffle=False, sampler=sampler, num_workers=num_workers,
                      collate_fn=fn, drop_last=drop_last, generator=g, pin_memory=bool(pin_memory),
                      worker_init_fn=_worker_init if num_workers else None, persistent_workers=persistent)


def make_train_loader(dataset, batch_size: int, seed: int = 0, world: int = 1, rank: int = 0,
                      num_workers: int = 0, pin_memory: bool = False, skip_bad_frames: bool = False,
                      shuffle: bool = True, pad: bool = True, drop_last: Optional[bool] = None):
    """The trainer's loader: :class:`EpochSampler` (tagged) over :class:`SeededItems`, collated by
    :class:`TaggedCollate`, so every step yields ``(batch or None, bad frames, indices)``.
    ``shuffle=False, pad=False, drop_last=False`` gives the sharded validation loader."""
    from torch.utils.data import DataLoader

    sampler = EpochSampler(len(dataset), seed, shuffle=shuffle, world=world, rank=rank, tagged=True, pad=pad)
    if drop_last is None:
        drop_last = bool(len(dataset) // max(world, 1) > batch_size)
    return DataLoader(SeededItems(dataset, seed, skip_bad_frames), batch_size=batch_size, sampler=sampler,
                      num_workers=num_workers, collate_fn=TaggedCollate(dataset.collate_batch_train),
                      drop_last=drop_last, pin_memory=bool(pin_memory), persistent_workers=bool(num_workers > 0))


def read_frames(dataset, collate=None, limit: Optional[int] = None, skip_bad_frames: bool = False,
                bad_frames: Optional[List[dict]] = None) -> Iterator[Tuple[int, Any]]:
    """``(index, batch of one frame)`` for the first ``limit`` frames of ``dataset``, read in this process with
    ``collate`` (default: ``dataset.collate_batch_test``), for evaluation loops.

    With ``skip_bad_frames`` a frame whose reading raises :class:`~opencood_radar.errors.DataError` is left
    out and appended to ``bad_frames`` as ``{"index", "frame", "error"}``; the index stays the dataset's, so
    per-frame bookkeeping (scenario of frame ``index``) is unaffected. Otherwise the error propagates.
    """
    fn = collate or dataset.collate_batch_test
    n = len(dataset) if limit is None else min(len(dataset), int(limit))
    for i in range(n):
        try:
            item = dataset[i]
        except DataError as exc:
            if not skip_bad_frames:
                raise
            if bad_frames is not None:
                bad_frames.append({"index": i, "frame": frame_label(dataset, i), "error": f"{type(exc).__name__}: {exc}"})
            continue
        yield i, fn([item])
