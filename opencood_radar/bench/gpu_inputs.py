"""Dataset batches for the device checks: every feature a shipped variant reads, from a small simulated split.

:func:`simulate_inputs` writes one scenario (cameras, enough frames for the radar history and the temporal
frames) plus a copy of it standing in for the clean-weather reference LiDAR that
AttFuse w/MDD trains against. :func:`dataset_batch` builds the variant's own dataset on it (its geometry, its
radar history, its temporal frames, its cameras) with a *mixed fleet* (the ego without radar, the first
collaborator without LiDAR), so the per-agent availability masks are in the batch, and collates one batch.
Used by ``tests/test_gpu_readiness`` (forward under a ``meta`` default device) and by
:mod:`opencood_radar.bench.gpu_check`.
"""
from __future__ import annotations

import copy
import os
import shutil
from typing import Dict, Optional, Tuple

#: frames of the simulated scenario: 3 radar history frames + the current one, and one spare
SIM_FRAMES = 5


def simulate_inputs(out: str, cavs: int = 3, frames: int = SIM_FRAMES, seed: int = 0,
                    density: str = "dense") -> Dict[str, str]:
    """Simulate ``<out>/main/train`` and ``<out>/reference/train``; returns ``{split, reference}`` folders."""
    from opencood_radar.sim import generate

    kw = dict(split="train", scenarios=1, frames=frames, cavs=cavs, density=density, image_size=(160, 96),
              cameras=True, progress=False)
    generate(os.path.join(out, "main"), seed=seed, **kw)
    # the clean reference: a copy of the split (same agents and frames; a weather-free stand-in)
    shutil.copytree(os.path.join(out, "main"), os.path.join(out, "reference"))
    return {"split": os.path.join(out, "main", "train"), "reference": os.path.join(out, "reference", "train")}


def variant_hypes(path: str, inputs: Dict[str, str], max_cav: Optional[int] = None, fleet: bool = True,
                  voxelize_on: Optional[str] = None) -> dict:
    """The variant's hypes pointed at the simulated split (stand-in dataset class where the variant's own needs
    real tables), the reference LiDAR for AttFuse w/MDD, and the mixed fleet (``fleet=False``: none)."""
    from opencood_radar.bench.common import _load_variant, _stand_in_dataset_hypes

    h = _load_variant(path, inputs["split"], max_cav=max_cav)
    if (h.get("fusion") or {}).get("core_method") != "RadarIntermediateFusionDataset":
        h = _stand_in_dataset_hypes(h)
    if (h.get("model") or {}).get("core_method", "").endswith("mdd_radar") or "mdd" in os.path.basename(path):
        h["reference_lidar"] = {"root_dir": inputs["reference"], "validate_dir": inputs["reference"]}
    if fleet:
        h["fleet"] = {"agents": {"ego": {"radar": False}}}
    if voxelize_on is not None:
        h["preprocess"] = copy.deepcopy(h["preprocess"])
        h["preprocess"].setdefault("args", {})["voxelize_on"] = voxelize_on
    return h


def dataset_batch(hypes: dict, train: bool = True, samples: int = 1) -> Tuple[dict, object]:
    """``(batch, dataset)``: the collated batch of the last ``samples`` frames (all history frames exist).
    With a fleet, the first collaborator of the last frame loses its LiDAR too (so both masks are mixed)."""
    from opencood_radar.registry import build_dataset

    h = copy.deepcopy(hypes)
    ds = build_dataset(h, visualize=False, train=train)
    if h.get("fleet") is not None:
        ids = ds[len(ds) - 1]["ego"]["cav_ids"]
        if len(ids) > 1:
            h["fleet"]["agents"][str(ids[1])] = {"lidar": False}
            ds = build_dataset(h, visualize=False, train=train)
    items = [ds[len(ds) - 1 - i] for i in range(samples)]
    batch = ds.collate_batch_train(items) if train else ds.collate_batch_test(items)
    return batch, ds
