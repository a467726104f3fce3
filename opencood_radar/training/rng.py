"""Seeding and the random-number-generator states of a train state, as tensors and numbers only.

A train state must load with ``torch.load(weights_only=True)`` (a run folder is untrusted input), so the
numpy and python RNG states are stored as tensors and plain numbers, not as pickled objects.
"""
from __future__ import annotations

import random
from typing import Dict

import numpy as np
import torch

from opencood_radar.errors import CheckpointError


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (all devices)."""
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    if torch.cuda.is_available():
        torch.cuda.manual_seed_all(seed)


def capture_rng() -> Dict[str, object]:
    """Every global RNG state (torch CPU, CUDA when present, numpy, python) as tensors and numbers."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    out: Dict[str, object] = {
        "torch": torch.get_rng_state(),
        "numpy": {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "gauss": float(gauss)},
        "python": {"version": int(version), "state": torch.tensor(list(internal), dtype=torch.int64),
                   "gauss_next": None if gauss_next is None else float(gauss_next)},
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["cuda"] = [s.cpu() for s in torch.cuda.get_rng_state_all()]
    return out


def restore_rng(state: Dict[str, object], where: str = "train state") -> None:
    """Inverse of :func:`capture_rng`; a malformed entry raises :class:`CheckpointError` naming ``where``."""
    try:
        if "torch" in state:
            torch.set_rng_state(state["torch"])
        npy = state.get("numpy")
        if npy is not None:
            keys = npy["keys"].numpy().astype(np.uint32)
            np.random.set_state((npy["kind"], keys, int(npy["pos"]), int(npy["has_gauss"]), float(npy["gauss"])))
        py = state.get("python")
        if py is not None:
            internal = tuple(int(v) for v in py["state"].tolist())
            random.setstate((int(py["version"]), internal, py["gauss_next"]))
        cuda = state.get("cuda")
        if cuda is not None and torch.cuda.is_available():
            if len(cuda) == torch.cuda.device_count():
                torch.cuda.set_rng_state_all(cuda)
            else:  # a different GPU count: restore what matches
                for i, s in enumerate(cuda[: torch.cuda.device_count()]):
                    torch.cuda.set_rng_state(s, i)
    except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
        raise CheckpointError(f"{where}: rng: malformed RNG state ({type(exc).__name__}: {exc})") from exc
