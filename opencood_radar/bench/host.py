"""Host section: our pipeline next to the real OpenCOOD's on the same simulated frames (needs ``opencood``).

* ``getitem``: the same frames through OpenCOOD's own ``IntermediateFusionDataset`` (``SpVoxelPreprocessor``,
  LiDAR only: the only modality it has) and through our ``RadarIntermediateFusionDataset`` with LiDAR only, at
  the same geometry (range, voxel, anchors, targets), one torch thread, cold (our frame caches emptied before
  every sample; OpenCOOD keeps none), the two datasets' samples interleaved (ours, theirs, ours, ...).
* ``train_step``: one optimisation step (forward, loss, backward, optimiser step) of the same registered model,
  with the same weights and the same batch, built and driven once through OpenCOOD's training utilities
  (``opencood.tools.train_utils.create_model / create_loss / setup_optimizer / to_device``) and once through ours,
  steps interleaved.

Ratios are ours / OpenCOOD's (time), so < 1 means ours is faster. Without ``opencood`` (or spconv, which its
voxeliser needs) the section reports ``skipped`` with the reason.
"""
from __future__ import annotations

import statistics
import tempfile
import time
from typing import Callable, Dict, Optional

from .common import _simulate, interleaved_times

HOST_RANGE = [-140.0, -40.0, -3.0, 140.0, 40.0, 1.0]
HOST_VOXEL = [0.4, 0.4, 4.0]
TINY_VARIANT = "tiny/where2comm_l.yaml"


def host_available() -> str:
    """'' when OpenCOOD and spconv import, else the reason they do not."""
    try:
        import opencood  # noqa: F401
        from opencood.data_utils.datasets import build_dataset  # noqa: F401
    except Exception as exc:  # ImportError, or OpenCOOD's own import-time failures (numpy 2, no Cython build)
        return f"opencood not importable ({type(exc).__name__}: {exc}); install it with scripts/install_opencood_host.sh"
    try:
        import spconv.pytorch  # noqa: F401
    except Exception as exc:
        return f"spconv not importable ({type(exc).__name__}); OpenCOOD's SpVoxelPreprocessor needs it"
    return ""


def _postprocess() -> dict:
    return {"core_method": "VoxelPostprocessor",
            "anchor_args": {"cav_lidar_range": HOST_RANGE, "l": 3.9, "w": 1.6, "h": 1.56, "r": [0, 90],
                            "feature_stride": 2, "num": 2},
            "target_args": {"pos_threshold": 0.6, "neg_threshold": 0.45, "score_threshold": 0.2},
            "order": "hwl", "max_num": 100, "nms_thresh": 0.15}


def opencood_hypes(split_dir: str) -> dict:
    """OpenCOOD 0.1.19's own LiDAR intermediate-fusion schema at :data:`HOST_RANGE` / :data:`HOST_VOXEL`."""
    from opencood.hypes_yaml.yaml_utils import load_point_pillar_params

    hypes = {"name": "bench_host", "root_dir": split_dir, "validate_dir": split_dir,
             "train_params": {"batch_size": 1, "epoches": 1, "eval_freq": 1, "save_freq": 1, "max_cav": 5},
             "fusion": {"core_method": "IntermediateFusionDataset", "args": {"proj_first": True}},
             "preprocess": {"core_method": "SpVoxelPreprocessor", "cav_lidar_range": HOST_RANGE,
                            "args": {"voxel_size": HOST_VOXEL, "max_points_per_voxel": 32,
                                     "max_voxel_train": 32000, "max_voxel_test": 70000}},
             "data_augment": [], "postprocess": _postprocess(),
             "model": {"core_method": "point_pillar_intermediate", "args": {"point_pillar_scatter": {}}}}
    return load_point_pillar_params(hypes)


def our_hypes(split_dir: str) -> dict:
    """Our dataset with LiDAR only, the same geometry, targets and CAV limit as :func:`opencood_hypes`."""
    return {"name": "bench_host", "root_dir": split_dir, "validate_dir": split_dir,
            "train_params": {"max_cav": 5},
            "modality": {"lidar": True, "radar": False, "camera": False},
            "fusion": {"core_method": "RadarIntermediateFusionDataset", "args": {"proj_first": True, "comm_range": 70.0}},
            "preprocess": {"core_method": "RadarVoxelPreprocessor", "cav_lidar_range": HOST_RANGE,
                           "args": {"voxel_size": HOST_VOXEL, "max_points_per_voxel": 32,
                                    "max_voxel_train": 32000, "max_voxel_test": 70000}},
            "postprocess": _postprocess()}


def _voxel_points(processed) -> int:
    """Points kept in voxels: ours is a list of per-CAV dicts, OpenCOOD's a dict of per-CAV lists."""
    import numpy as np

    if isinstance(processed, dict):
        return int(sum(np.asarray(x).sum() for x in processed["voxel_num_points"]))
    return int(sum(np.asarray(v["voxel_num_points"]).sum() for v in processed))


def bench_getitem(split_dir: str, repeats: int) -> Dict:
    import torch
    from opencood.data_utils.datasets import build_dataset as oc_build_dataset

    from opencood_radar.data.fusion.intermediate import RadarIntermediateFusionDataset

    theirs = oc_build_dataset(opencood_hypes(split_dir), visualize=False, train=True)
    ours = RadarIntermediateFusionDataset(our_hypes(split_dir), train=True)
    n = min(len(theirs), len(ours))
    if n == 0:
        raise RuntimeError(f"{split_dir}: no frames for the host benchmark")
    theirs[0], ours[0]  # warm-up: imports, anchors

    def ours_cold(i):
        ours.clear_caches()
        return ours[i]

    t_ours, t_theirs, c_ours, c_theirs = [], [], [], []
    lid_ours, lid_theirs = [], []
    with torch.no_grad():
        for _ in range(max(1, repeats)):
            for i in range(n):
                c0, t0 = time.process_time(), time.perf_counter()
                e = ours_cold(i)["ego"]
                t_ours.append(time.perf_counter() - t0), c_ours.append(time.process_time() - c0)
                c0, t0 = time.process_time(), time.perf_counter()
                f = theirs[i]["ego"]
                t_theirs.append(time.perf_counter() - t0), c_theirs.append(time.process_time() - c0)
                lid_ours.append(_voxel_points(e["processed_lidar"]))
                lid_theirs.append(_voxel_points(f["processed_lidar"]))
    mo, mt = statistics.median(t_ours), statistics.median(t_theirs)
    return {"frames": n, "samples": len(t_ours),
            "ours_samples_per_s": 1.0 / mo, "opencood_samples_per_s": 1.0 / mt,
            "ratio_wall": mo / mt, "ratio_cpu": statistics.median(c_ours) / statistics.median(c_theirs),
            "mean_lidar_points_ours": statistics.mean(lid_ours), "mean_lidar_points_opencood": statistics.mean(lid_theirs)}


def bench_train_step(split_dir: str, repeats: int, register_host: Callable[[], object]) -> Dict:
    """One optimisation step through OpenCOOD's training utilities and through ours; ``register_host``
    registers our parts into OpenCOOD first (:func:`opencood_radar.host.opencood.register_opencood`, passed in by
    the CLI: the host layer sits above this one)."""
    import torch
    from opencood.tools import train_utils as oc

    from opencood_radar.config import load_hypes
    from opencood_radar.config.hypes_files import resolve_hypes_path
    from opencood_radar.registry import build_dataset, create_loss, create_model
    from opencood_radar.training.ddp import to_device
    from opencood_radar.training.optim import setup_optimizer

    register_host()
    hypes = load_hypes(resolve_hypes_path(TINY_VARIANT))
    hypes["root_dir"] = hypes["validate_dir"] = split_dir
    ds = build_dataset(hypes, train=True)
    batch = ds.collate_batch_train([ds[0]])
    dev = torch.device("cpu")

    torch.manual_seed(0)
    m_ours = create_model(hypes)
    m_theirs = oc.create_model(hypes)
    m_theirs.load_state_dict(m_ours.state_dict())
    crit_ours, crit_theirs = create_loss(hypes), oc.create_loss(hypes)
    opt_ours, opt_theirs = setup_optimizer(hypes, m_ours), oc.setup_optimizer(hypes, m_theirs)

    def step(model, crit, opt, mover):
        b = mover(batch, dev)
        opt.zero_grad()
        out = model(b["ego"])
        loss = crit(out, b["ego"]["label_dict"])
        loss.backward()
        opt.step()

    fns = {"ours": lambda: step(m_ours, crit_ours, opt_ours, to_device),
           "opencood": lambda: step(m_theirs, crit_theirs, opt_theirs, oc.to_device)}
    cpu: Dict = {}
    times = interleaved_times(fns, repeats=max(1, repeats), warmup=1, cpu_out=cpu)
    mo, mt = statistics.median(times["ours"]), statistics.median(times["opencood"])
    return {"variant": TINY_VARIANT, "ours_step_ms": 1000 * mo, "opencood_step_ms": 1000 * mt,
            "ratio_wall": mo / mt, "ratio_cpu": statistics.median(cpu["ours"]) / statistics.median(cpu["opencood"])}


def section_host(quick: bool, device: str, repeats: int, register_host: Optional[Callable[[], object]] = None,
                 **_) -> Dict:
    """``register_host``: registers our parts into OpenCOOD (``opencood-radar bench`` passes
    :func:`opencood_radar.host.opencood.register_opencood`)."""
    reason = host_available()
    if not reason and register_host is None:
        reason = "no host registration given (register_host: run the section through opencood-radar bench)"
    if reason:
        return {"skipped": reason, "rows": []}
    with tempfile.TemporaryDirectory() as tmp:
        root = _simulate(tmp, cavs=3, frames=3 if quick else 8, cameras=False, seed=0, density="dense")
        split = root  # _simulate returns the split folder
        g = bench_getitem(split, repeats=1 if quick else 2)
        s = bench_train_step(split, repeats=repeats, register_host=register_host)
    rows = [{"figure": "getitem (cold, LiDAR only, one thread)", "ours": g["ours_samples_per_s"],
             "opencood": g["opencood_samples_per_s"], "unit": "samples/s",
             "ours/opencood time (wall)": g["ratio_wall"], "ours/opencood time (cpu)": g["ratio_cpu"]},
            {"figure": f"train step ({TINY_VARIANT})", "ours": s["ours_step_ms"], "opencood": s["opencood_step_ms"],
             "unit": "ms", "ours/opencood time (wall)": s["ratio_wall"], "ours/opencood time (cpu)": s["ratio_cpu"]}]
    return {"rows": rows, "getitem": g, "train_step": s}
