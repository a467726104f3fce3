"""Training-time augmentation of a cooperative sample: OpenCOOD's ``data_augment`` list, a registry of entries.

``data_augment: [{NAME: ..., <ARGS>}, ...]`` with OpenCOOD's names and argument keys (docs/weather.md):

- ``random_world_flip``, ``random_world_rotation``, ``random_world_scaling``: :mod:`.geometric` (Doppler-consistent
  world transforms);
- ``radar_artefacts`` (Doppler noise, dropout, ghosts, velocity aliasing): :mod:`.radar_artefacts`;
- ``lisa_weather`` (train-time LiDAR / camera weather, radar untouched): :mod:`opencood_radar.weather.augment`,
  registered by its lazy location (weather/ sits above data/, so data/ never imports it).

An entry is a function ``fn(sample, rng, cfg, ctx) -> sample`` (in place) with attributes ``arg_keys`` (its allowed
YAML keys) and optionally ``check(cfg)`` (run when the list is built); register it in :data:`AUGMENTATIONS`.
"""
from __future__ import annotations

from typing import Dict, List, Optional

import numpy as np

from opencood_radar.errors import ConfigError
from opencood_radar.registry import Registry

from .geometric import drop_boxes_outside, random_world_flip, random_world_rotation, random_world_scaling
from .radar_artefacts import radar_artefacts

#: ``data_augment`` NAME -> augmentation function (``arg_keys``, optional ``check``)
AUGMENTATIONS = Registry("augmentation")
for _fn in (random_world_flip, random_world_rotation, random_world_scaling):
    AUGMENTATIONS.register()(_fn)
AUGMENTATIONS.register_location("lisa_weather", "opencood_radar.weather.augment:lisa_weather")
AUGMENTATIONS.register()(radar_artefacts)
del _fn


def _check_entry(i: int, entry) -> dict:
    if not isinstance(entry, dict) or "NAME" not in entry:
        raise ConfigError(f"data_augment[{i}]: expected a mapping with a NAME key, got {entry!r}")
    name = entry["NAME"]
    if name not in AUGMENTATIONS:
        raise ConfigError(f"data_augment[{i}].NAME: unknown {name!r}; known: {', '.join(AUGMENTATIONS.names())}")
    keys = AUGMENTATIONS.get(name).arg_keys
    extra = sorted(set(entry) - {"NAME"} - set(keys))
    if extra:
        raise ConfigError(f"data_augment[{i}] ({name}): unknown key(s) {extra}; allowed: {list(keys)}")
    if name == "random_world_flip":
        axes = entry.get("ALONG_AXIS_LIST", ["x"])
        if not isinstance(axes, list) or not all(a in ("x", "y") for a in axes):
            raise ConfigError(f"data_augment[{i}].ALONG_AXIS_LIST: expected a list of 'x' / 'y', got {axes!r}")
    return entry


class Augmentor:
    """The ``data_augment`` list as one callable: ``augmentor(sample, rng)`` applies the entries in order, in
    place. ``train=False`` makes it a no-op (OpenCOOD augments training samples only). ``context`` carries
    dataset settings some augmentations need (``depth_source``, ``dynamic_eps``, ``history_compensation``)."""

    def __init__(self, config: Optional[List[dict]], train: bool = True, context: Optional[dict] = None):
        if config is None:
            config = []
        if not isinstance(config, list):
            raise ConfigError(f"data_augment: expected a list of {{NAME: ...}} entries, got {type(config).__name__}")
        self.entries = [_check_entry(i, e) for i, e in enumerate(config)]
        for e in self.entries:          # validate ranges / probabilities now, not at the first sample
            check = getattr(AUGMENTATIONS.get(e["NAME"]), "check", None)
            if check is not None:
                check(e)
        self.train = bool(train)
        self.context = dict(context or {})

    def __bool__(self) -> bool:
        return self.train and bool(self.entries)

    @property
    def names(self) -> List[str]:
        return [e["NAME"] for e in self.entries]

    def __call__(self, sample: dict, rng: np.random.Generator) -> dict:
        if not self:
            return sample
        for e in self.entries:
            AUGMENTATIONS.get(e["NAME"])(sample, rng, e, self.context)
        if self.context.get("gt_range") is not None and sample.get("augmentations"):
            drop_boxes_outside(sample, self.context["gt_range"])
        return sample


def build_augmentor(config, train: bool = True, context: Optional[dict] = None) -> Augmentor:
    """:class:`Augmentor` of a hypes ``data_augment`` list (ConfigError naming the entry on bad input)."""
    return Augmentor(config, train, context)


def dataset_augmentor(dataset) -> Augmentor:
    """The :class:`Augmentor` of a dataset's hypes ``data_augment`` list, built once and cached on the dataset
    (call it in the dataset's ``__init__`` so that a bad list fails there). Training datasets only
    (``dataset.train``); the context comes from the dataset's settings."""
    aug = getattr(dataset, "_augmentor", None)
    if aug is None:
        params = getattr(dataset, "params", {}) or {}
        ctx = {"depth_source": getattr(dataset, "depth_source", "lidar"),
               "dynamic_eps": getattr(dataset, "dynamic_eps", 0.5),
               "history_compensation": getattr(dataset, "history_compensation", True),
               "gt_range": getattr(dataset, "gt_range", None),
               "img_mean": getattr(dataset, "img_mean", (0.485, 0.456, 0.406)),
               "img_std": getattr(dataset, "img_std", (0.229, 0.224, 0.225))}
        aug = Augmentor(params.get("data_augment"), bool(getattr(dataset, "train", True)), ctx)
        dataset._augmentor = aug
    return aug


def augment_sample(dataset, sample: dict, rng: np.random.Generator) -> dict:
    """The body of the dataset's ``_augment(sample, rng)`` hook: apply the hypes ``data_augment`` list."""
    return dataset_augmentor(dataset)(sample, rng)


def augmentation_schema() -> Dict[str, tuple]:
    """``{NAME: allowed argument keys}`` of every registered augmentation (for config validators)."""
    return {name: tuple(fn.arg_keys) for name, fn in sorted(AUGMENTATIONS.items().items())}


def check_data_augment(config, where: str = "data_augment") -> None:
    """Validate a hypes ``data_augment`` list completely (names, keys, ranges, probabilities); ConfigError
    naming the entry. ``where`` prefixes the message (e.g. the hypes file)."""
    try:
        Augmentor(config)
    except ConfigError as exc:
        if where != "data_augment":
            raise ConfigError(f"{where}: {exc}") from exc
        raise
