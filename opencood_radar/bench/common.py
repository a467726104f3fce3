"""Shared pieces of the benchmarks: targets, paper geometry, timing helpers (medians, interleaved repeats with CPU
time), peak RSS, the small simulated inputs and the hypes variants they time."""
from __future__ import annotations

import os
import resource
import statistics
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence


SECTIONS = ("voxeliser", "models", "data", "weather", "simulator", "host", "official")


# the speed targets (ratios measured in one run)
TARGET_VOXELISER_RATIO = 1.0   # ours / spconv time at every cloud size up to 250k points, at most


TARGET_DOPPLER_OVERHEAD = 1.05  # latency ratio with / without the Doppler modules, at most, at every grid
TARGET_GETITEM_COLD = 12.0     # dataset __getitem__ samples/s with every file re-read, at least


TARGET_LOADER_WAIT = 0.1       # share of a training step blocked waiting for data, at most


TARGET_OFFICIAL_STEP = 0.9     # our Where2comm-L train step / the official code's, same weights and batch, at most


PAPER_RANGE = (-140.0, -40.0, -4.0, 140.0, 40.0, 4.0)


PAPER_VOXEL = (0.4, 0.4, 4.0)


# (numerator, denominator, label) of the Doppler-overhead ratios, per hypes_yaml group
OVERHEAD_PAIRS = (
    ("where2comm_lra", "where2comm_lr", "LRA/LR"),
    ("bm2cp_rca", "bm2cp_rc", "RCA/RC"),
    ("pp_lr_a_vel_temp", "pp_lr", "PP-LR+A+Vel+Temp/PP-LR"),
)
# the full radar models against their published single-modality baselines (reported, no target)
BASELINE_PAIRS = (
    ("where2comm_lra", "where2comm_l", "Where2comm-LRA/L"),
    ("bm2cp_rca", "bm2cp_lc", "BM2CP-RCA/LC"),
)


# --------------------------------------------------------------------------------------------
# timing helpers
# --------------------------------------------------------------------------------------------
def _sync(device: str) -> None:
    if device == "cuda":
        import torch

        torch.cuda.synchronize()


def time_once(fn: Callable[[], object], device: str = "cpu") -> float:
    """Wall time of one ``fn()`` in seconds; on CUDA the time between two CUDA events around it."""
    if device == "cuda":
        import torch

        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        fn()
        end.record()
        torch.cuda.synchronize()
        return start.elapsed_time(end) / 1000.0
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def median_time(fn: Callable[[], object], repeats: int, warmup: int = 1, device: str = "cpu") -> float:
    """Median wall time of ``fn()`` in seconds over ``repeats`` calls after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    _sync(device)
    return statistics.median(time_once(fn, device) for _ in range(max(1, repeats)))


def interleaved_times(fns: Dict[str, Callable[[], object]], repeats: int, warmup: int = 1, device: str = "cpu",
                      progress: Optional[str] = None,
                      cpu_out: Optional[Dict[str, List[float]]] = None) -> Dict[str, List[float]]:
    """Wall times (s) of several functions, their repeats interleaved A, B, C, A, B, C, ... so that slow drifts of
    a shared machine's load hit all of them alike. ``warmup`` untimed rounds first.

    ``cpu_out`` (CPU device only) receives the process CPU times (``time.process_time``) of the same calls: on a
    machine shared with other processes the wall time also counts the time this process waited for a core, the
    CPU time does not, so CPU-time ratios are the less noisy measure of the work done (with one torch thread)."""
    from tqdm import tqdm

    for _ in range(warmup):
        for fn in fns.values():
            fn()
    _sync(device)
    out: Dict[str, List[float]] = {k: [] for k in fns}
    if cpu_out is not None:
        cpu_out.update({k: [] for k in fns})
    for _ in tqdm(range(max(1, repeats)), desc=progress or "repeats", disable=True if progress is None else None,
                  leave=False, file=sys.stderr):
        for k, fn in fns.items():
            c0 = time.process_time()
            out[k].append(time_once(fn, device))
            if cpu_out is not None:
                cpu_out[k].append(time.process_time() - c0)
    return out


def _peak_rss_mb() -> float:
    """Peak resident set size of this process in MiB (Linux ``ru_maxrss`` is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _children_peak_rss_mb() -> float:
    """Largest peak RSS among this process's waited-for children (e.g. DataLoader workers), MiB."""
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0


# --------------------------------------------------------------------------------------------
# simulated data and hypes
# --------------------------------------------------------------------------------------------
def _simulate(out: str, cavs: int, frames: int, cameras: bool, seed: int = 0, density: str = "dense") -> str:
    """Simulate one scenario into ``<out>/train`` and return that split folder."""
    from opencood_radar.sim import generate

    generate(out, split="train", scenarios=1, frames=frames, cavs=cavs, density=density, seed=seed,
             image_size=(160, 96), cameras=cameras, progress=False)
    return os.path.join(out, "train")


def _hypes_root() -> str:
    from opencood_radar.config.hypes_files import hypes_root
    return hypes_root()


def variant_files(groups: Optional[Sequence[str]] = None, variants: Optional[Sequence[str]] = None) -> Dict[str, str]:
    """``{'group/variant': path}`` of the hypes_yaml files (groups: tiny, opv2v_r, truckscenes); ``variants``
    (``group/name``, e.g. ``opv2v_r/where2comm_lra``): only those (an unknown one is a ValueError naming it)."""
    root = _hypes_root()
    known = sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d))) if os.path.isdir(root) else []
    if not groups and variants:
        groups = sorted({str(v).split("/")[0] for v in variants})
    groups = list(groups) if groups else ["tiny", "opv2v_r", "truckscenes"]
    bad = [g for g in groups if g not in known]
    if bad:
        raise ValueError(f"--groups: unknown hypes_yaml group(s) {bad}; known: {known}")
    out = {}
    for group in groups:
        folder = os.path.join(root, group)
        for f in sorted(os.listdir(folder)):
            if f.endswith(".yaml"):
                out[f"{group}/{f[:-5]}"] = os.path.join(folder, f)
    if variants:
        unknown = [v for v in variants if v not in out]
        if unknown:
            raise ValueError(f"--variants: unknown variant(s) {unknown} in groups {groups}; e.g. {sorted(out)[:3]}")
        out = {k: v for k, v in out.items() if k in set(variants)}
    return out


def _load_variant(path: str, split: str, max_cav: Optional[int] = None) -> dict:
    from opencood_radar.config import load_hypes

    hypes = load_hypes(path)
    hypes["root_dir"] = hypes["validate_dir"] = hypes["test_dir"] = split
    if max_cav is not None:
        hypes["train_params"]["max_cav"] = min(int(hypes["train_params"].get("max_cav", max_cav)), max_cav)
    return hypes


def _stand_in_dataset_hypes(hypes: dict) -> dict:
    """A copy of ``hypes`` whose batch comes from :class:`RadarIntermediateFusionDataset` on the simulated split,
    at the variant's own geometry, modality and radar history (for dataset classes that need data or packages
    this machine lacks, e.g. ``TruckScenesDataset``). Only the model's latency is measured on it."""
    import copy

    h = copy.deepcopy(hypes)
    h.pop("truckscenes", None)
    args = {k: v for k, v in ((h.get("fusion") or {}).get("args") or {}).items() if k == "proj_first"}
    h["fusion"] = {"core_method": "RadarIntermediateFusionDataset", "args": args}
    rad = dict(h.get("radar") or {})
    rad["frame_dt"] = 0.1  # the simulator's frame spacing
    h["radar"] = rad
    return h


def _to_device(obj, device):
    import torch

    if isinstance(obj, torch.Tensor):
        return obj.to(device)
    if isinstance(obj, dict):
        return {k: _to_device(v, device) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_to_device(v, device) for v in obj]
    return obj


# --------------------------------------------------------------------------------------------
# models
# --------------------------------------------------------------------------------------------
def overhead_ratios(latency_ms: Dict[str, float], num_suffix: str = "") -> Dict[str, float]:
    """``{'group: LRA/LR': ratio, ...}`` from ``{'group/variant': latency}`` for :data:`OVERHEAD_PAIRS`
    (numerator key ``group/num + num_suffix``, e.g. the same-input runs ``group/num@den``)."""
    out = {}
    groups = sorted({k.split("/", 1)[0] for k in latency_ms})
    for group in groups:
        for num, den, name in OVERHEAD_PAIRS:
            suffix = num_suffix.format(den=den)
            a, b = latency_ms.get(f"{group}/{num}{suffix}"), latency_ms.get(f"{group}/{den}")
            if a and b:
                out[f"{group}: {name}"] = a / b
    return out


def paired_ratios(times: Dict[str, List[float]], num_suffix: str = "", pairs=None) -> Dict[str, float]:
    """Median over the interleaved rounds of t_num[i] / t_den[i]: the two calls of a round ran seconds apart,
    so a shared machine's load changes hit both (more robust than the ratio of medians)."""
    out = {}
    groups = sorted({k.split("/", 1)[0] for k in times})
    for group in groups:
        for num, den, name in (OVERHEAD_PAIRS if pairs is None else pairs):
            a, b = times.get(f"{group}/{num}{num_suffix.format(den=den)}"), times.get(f"{group}/{den}")
            if a and b:
                out[f"{group}: {name}"] = statistics.median(x / y for x, y in zip(a, b))
    return out

