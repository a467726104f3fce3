"""Loading a user's named weights into an image trunk (the ResNet trunk of BM2CP, the EfficientNet-B0 trunk):
strict on the trunk's keys and shapes, a classifier head ignored, errors naming the file and the keys. Nothing is
ever downloaded."""
from __future__ import annotations

import os
from typing import Dict, Sequence

import torch
import torch.nn as nn

from opencood_radar.errors import CheckpointError


def _unwrap_state_dict(obj, path: str) -> Dict[str, torch.Tensor]:
    if isinstance(obj, dict) and obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
        sd = obj
    elif isinstance(obj, dict):
        for key in ("state_dict", "model", "model_state_dict"):
            if isinstance(obj.get(key), dict):
                return _unwrap_state_dict(obj[key], path)
        raise CheckpointError(f"{path}: expected a state_dict (name -> tensor), got a dict with keys "
                              f"{sorted(map(str, obj))[:8]}")
    else:
        raise CheckpointError(f"{path}: expected a state_dict (name -> tensor), got {type(obj).__name__}")
    return {(k[7:] if k.startswith("module.") else k): v for k, v in sd.items()}


def load_trunk_weights(trunk: nn.Module, state_dict_or_path, ignored_prefixes: Sequence[str], expected: str) -> dict:
    """Load named weights into an image ``trunk`` (strict on the trunk's keys and shapes).

    Accepts a state_dict or a path to a ``torch.save``'d one (plain, or under ``state_dict`` / ``model``;
    ``module.`` prefixes stripped). Keys under ``ignored_prefixes`` (a classifier head) are ignored. Raises
    :class:`CheckpointError` naming the file and the missing / unexpected / mis-shaped keys (``expected`` says
    what the file should be). Returns ``{loaded: [keys], ignored: [keys]}``.
    """
    source = "state_dict"
    if isinstance(state_dict_or_path, (str, os.PathLike)):
        path = os.fspath(state_dict_or_path)
        if not os.path.isfile(path):
            raise CheckpointError(f"img_params.image_encoder.pretrained: {path}: file not found (weights are never "
                                  f"downloaded; save {expected} there, or set pretrained: null)")
        try:
            obj = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise CheckpointError(f"{path}: cannot read the image trunk weights ({type(exc).__name__}: {exc})") from exc
        source = path
    else:
        obj = state_dict_or_path
    sd = _unwrap_state_dict(obj, source)
    own = trunk.state_dict()
    prefixes = tuple(ignored_prefixes)
    ignored = sorted(k for k in sd if prefixes and k.startswith(prefixes))
    given = {k: v for k, v in sd.items() if not (prefixes and k.startswith(prefixes))}
    missing = sorted(set(own) - set(given))
    unexpected = sorted(set(given) - set(own))
    bad = sorted(k for k in set(own) & set(given) if tuple(own[k].shape) != tuple(given[k].shape))
    if missing or unexpected or bad:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} key(s) (e.g. {', '.join(missing[:4])})")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} key(s) (e.g. {', '.join(unexpected[:4])})")
        if bad:
            parts.append("shape mismatch for " + ", ".join(
                f"{k} {tuple(given[k].shape)} vs {tuple(own[k].shape)}" for k in bad[:4]))
        raise CheckpointError(f"{source}: not {expected} for this trunk: " + "; ".join(parts))
    trunk.load_state_dict(given, strict=True)
    return {"loaded": sorted(given), "ignored": ignored}
