"""Throughput benchmarks of the data pipeline (printed figures; no timed unit tests).

``python -m opencood_radar.bench.data_getitem [--root DIR]``: without ``--root`` a small OPV2V-R set (5 CAVs) is
simulated into a temporary folder with :func:`opencood_radar.sim.generate`.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from typing import Dict, Optional

import numpy as np
import torch

from opencood_radar.data.fusion.base import PAPER_RANGE, PAPER_VOXEL


def paper_hypes(split_dir: str, history_frames: int = 3, max_cav: int = 5, lidar: bool = True, radar: bool = True,
                camera: bool = False, proj_first: bool = False, voxelize_on: str = "dataset") -> dict:
    """Hypes at the paper geometry (range [-140, -40, -4, 140, 40, 4], voxel 0.4 x 0.4 x 4, 70 m, 5 CAVs)."""
    return {"name": "bench", "root_dir": split_dir, "validate_dir": split_dir,
            "train_params": {"max_cav": max_cav},
            "modality": {"lidar": lidar, "radar": radar, "camera": camera},
            "radar": {"format": "npy_multi", "history_frames": history_frames},
            "fusion": {"core_method": "RadarIntermediateFusionDataset",
                       "args": {"proj_first": proj_first, "comm_range": 70.0}},
            "preprocess": {"core_method": "RadarVoxelPreprocessor", "cav_lidar_range": list(PAPER_RANGE),
                           "args": {"voxel_size": list(PAPER_VOXEL), "max_points_per_voxel": 32,
                                    "max_voxel_train": 32000, "max_voxel_test": 70000,
                                    "voxelize_on": voxelize_on}},
            "postprocess": {"core_method": "VoxelPostprocessor",
                            "anchor_args": {"cav_lidar_range": list(PAPER_RANGE), "l": 3.9, "w": 1.6, "h": 1.56,
                                            "r": [0, 90], "feature_stride": 2, "num": 2},
                            "target_args": {"pos_threshold": 0.6, "neg_threshold": 0.45, "score_threshold": 0.2},
                            "order": "hwl", "max_num": 100, "nms_thresh": 0.15}}


def _split_dir(root: str, split: str) -> str:
    p = os.path.join(root, split)
    return p if os.path.isdir(p) else root


def bench_getitem(root: str, n: int = 20, split: str = "train", history_frames: int = 3, max_cav: int = 5,
                  threads: int = 1, camera: bool = False, post_processor=None, cold: bool = False,
                  proj_first: bool = False, voxelize_on: str = "dataset") -> Dict[str, float]:
    """Samples/s of ``__getitem__`` (LiDAR + radar with ``history_frames``, paper geometry), ``threads`` torch
    threads (1 = one core). The first sample (warm-up: anchors, imports) is not timed; the frame caches are
    emptied before timing, and with ``cold=True`` before every sample (every file read and parsed again,
    the worst case of shuffled access to a large split). ``voxelize_on: device``: the sample keeps the points
    (the point counts are then the points handed over, not the points kept in voxels); ``mb_per_sample`` is
    the size of ``processed_lidar`` + ``processed_radar``."""
    from opencood_radar.ops.device_voxelize import is_deferred
    from opencood_radar.data.fusion.intermediate import RadarIntermediateFusionDataset

    old = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        ds = RadarIntermediateFusionDataset(paper_hypes(_split_dir(root, split), history_frames, max_cav,
                                                        camera=camera, proj_first=proj_first,
                                                        voxelize_on=voxelize_on),
                                            train=True, post_processor=post_processor)
        ds[0]
        idx = [(i % (len(ds) - 1)) + 1 if len(ds) > 1 else 0 for i in range(n)]
        ds.clear_caches()
        cavs, lid_pts, rad_pts, nbytes = [], [], [], []

        def count(v):
            return len(v["points"]) if is_deferred(v) else int(v["voxel_num_points"].sum())

        t0 = time.perf_counter()
        c0 = time.process_time()
        for i in idx:
            if cold:
                ds.clear_caches()
            e = ds[i]["ego"]
            cavs.append(e["cav_num"])
            rad_pts.append(sum(count(v) for v in e["processed_radar"]))
            lid_pts.append(sum(count(v) for v in e["processed_lidar"]))
            nbytes.append(sum(a.nbytes for k in ("processed_lidar", "processed_radar") for v in e[k]
                              for a in v.values() if isinstance(a, np.ndarray)))
        dt = time.perf_counter() - t0
        cpu = time.process_time() - c0
    finally:
        torch.set_num_threads(old)
    return {"samples_per_s": n / dt, "ms_per_sample": 1000 * dt / n, "cpu_ms_per_sample": 1000 * cpu / n,
            "mean_cavs": float(np.mean(cavs)),
            "mean_lidar_points": float(np.mean(lid_pts)), "mean_radar_points": float(np.mean(rad_pts)),
            "mb_per_sample": float(np.mean(nbytes)) / 2 ** 20, "voxelize_on": voxelize_on,
            "history_frames": history_frames, "threads": threads, "n": n, "cold": cold, "proj_first": proj_first}


class _Cold(torch.utils.data.Dataset):
    """A dataset whose frame caches are emptied before every item (cold access, in each loader worker)."""

    def __init__(self, ds):
        self.ds = ds

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, i):
        self.ds.clear_caches()
        return self.ds[i]


def bench_loader_cold(root: str, workers: int = 2, n: int = 24, split: str = "train", history_frames: int = 3,
                      max_cav: int = 5, voxelize_on: str = "dataset") -> Dict[str, float]:
    """Samples/s that ``workers`` DataLoader worker processes deliver, cold (every file read and parsed again
    for every sample), paper geometry, batch 1 through the dataset's own ``collate_batch_train`` (what a
    training loop receives). The machine's throughput with one worker per core; the first ``workers`` samples
    (worker start-up, warm-up) are not timed. CPU time is that of the workers (``RUSAGE_CHILDREN``, which
    counts the finished workers)."""
    import resource

    from opencood_radar.data.fusion.intermediate import RadarIntermediateFusionDataset

    ds = RadarIntermediateFusionDataset(paper_hypes(_split_dir(root, split), history_frames, max_cav,
                                                    voxelize_on=voxelize_on), train=True)
    idx = [((i % (len(ds) - 1)) + 1) if len(ds) > 1 else 0 for i in range(n + workers)]
    loader = torch.utils.data.DataLoader(_Cold(ds), batch_size=1, sampler=idx, num_workers=workers,
                                         collate_fn=ds.collate_batch_train, prefetch_factor=2,
                                         persistent_workers=False)
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    it = iter(loader)
    for _ in range(workers):
        next(it)
    t0 = time.perf_counter()
    for _ in range(n):
        next(it)
    dt = time.perf_counter() - t0
    del it
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (c1.ru_utime + c1.ru_stime) - (c0.ru_utime + c0.ru_stime)
    return {"samples_per_s": n / dt, "ms_per_sample": 1000 * dt / n, "workers": workers, "n": n,
            "workers_cpu_s": cpu, "voxelize_on": voxelize_on}


def bench_step_voxelize(root: str, n_batches: int = 4, batch_size: int = 2, device: str = "cpu",
                        repeats: int = 3, history_frames: int = 3, max_cav: int = 5) -> Dict[str, float]:
    """``voxelize_on: device``: ms per batch of the voxelisation at the top of the model's forward
    (:func:`~opencood_radar.ops.device_voxelize.voxelize_batch_inputs`, LiDAR + radar, paper geometry) on
    ``device`` (CPU: the compiled numpy voxeliser agent by agent; CUDA: one batched torch pass, timed with
    synchronisation), next to the same batches' voxelisation in ``__getitem__`` + collate (``dataset`` route:
    the per-agent voxeliser calls and ``collate_voxels``, CPU) and, on the CPU, the batched torch pass too.
    Median over ``repeats``."""
    import statistics

    from opencood_radar.ops.collate import collate_voxels

    from opencood_radar.ops.device_voxelize import voxelize_batch_entry
    from opencood_radar.data.fusion.intermediate import RadarIntermediateFusionDataset

    ds = RadarIntermediateFusionDataset(paper_hypes(_split_dir(root, "train"), history_frames, max_cav,
                                                    voxelize_on="device"), train=True)
    dev = torch.device(device)
    batches = []
    for b in range(n_batches):
        items = [ds[(b * batch_size + k) % len(ds)] for k in range(batch_size)]
        batches.append(ds.collate_batch_train(items)["ego"])
    entries = [(key, bt[key]) for bt in batches for key in ("processed_lidar", "processed_radar")]
    pre = {"processed_lidar": ds.pre_processor, "processed_radar": ds.radar_pre_processor}

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)

    def on_device(entries_dev, fn):
        ts = []
        for _ in range(repeats):
            sync()
            t0 = time.perf_counter()
            for e in entries_dev:
                fn(e)
            sync()
            ts.append(time.perf_counter() - t0)
        return 1000 * statistics.median(ts) / n_batches

    moved = [dict(e, points=e["points"].to(dev), points_cav=e["points_cav"].to(dev)) for _, e in entries]
    for e in moved[:2]:  # warm-up (compilation, CUDA context, both modalities)
        voxelize_batch_entry(e)
    out = {"device": str(dev), "batch_size": batch_size, "n_batches": n_batches,
           "mean_points_per_batch": sum(len(e["points"]) for _, e in entries) / n_batches,
           "step_ms_per_batch": on_device(moved, voxelize_batch_entry)}

    def dataset_route(entry_key):  # what the loader workers and the collate do for the same batch
        key, e = entry_key
        p = e["points"].numpy()
        bounds = np.searchsorted(e["points_cav"].numpy(), np.arange(e["n_cav"] + 1))
        collate_voxels([pre[key].preprocess(p[bounds[i]:bounds[i + 1]]) for i in range(e["n_cav"])])

    dataset_route(entries[0])  # warm-up, as for the step route
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for ek in entries:
            dataset_route(ek)
        ts.append(time.perf_counter() - t0)
    out["dataset_ms_per_batch"] = 1000 * statistics.median(ts) / n_batches
    if dev.type == "cpu":
        from opencood_radar.ops.voxelize import voxelize_torch_ops

        def torch_ops(e):
            a = e["voxelize"]
            voxelize_torch_ops(e["points"], e["points_cav"], e["n_cav"], a["voxel_size"], a["lidar_range"],
                               a["max_points_per_voxel"], a["max_voxels"])

        out["torch_ops_cpu_ms_per_batch"] = on_device(moved, torch_ops)
    return out


def bench_voxeliser(n_points: int = 120000, repeats: int = 5, threads: int = 1, seed: int = 0) -> Dict[str, float]:
    """ms per call of our voxeliser (``voxelize_numpy``; ``voxelize_torch`` on CPU tensors wraps it) vs spconv's
    PointToVoxel (if importable) at the paper geometry."""
    from opencood_radar.ops.voxelize import voxelize_numpy, voxelize_spconv, voxelize_torch

    rng = np.random.default_rng(seed)
    pts = torch.from_numpy(rng.uniform([-140, -40, -3, 0], [140, 40, 1, 1], (n_points, 4)).astype(np.float32))
    old = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    out: Dict[str, float] = {"n_points": n_points, "threads": threads}
    try:
        def timeit(fn):
            fn()
            t = time.perf_counter()
            for _ in range(repeats):
                fn()
            return 1000 * (time.perf_counter() - t) / repeats

        args = ([0.4, 0.4, 4.0], list(PAPER_RANGE), 32, 32000)
        pts_np = pts.numpy()
        out["numpy_ms"] = timeit(lambda: voxelize_numpy(pts_np, *args))
        out["torch_ms"] = timeit(lambda: voxelize_torch(pts, *args))
        try:
            import spconv.pytorch.utils  # noqa: F401
            have = True
        except Exception:
            have = False
        if have:
            out["spconv_ms"] = timeit(lambda: voxelize_spconv(pts, *args))
            out["torch_over_spconv"] = out["torch_ms"] / out["spconv_ms"]
            a, b = voxelize_torch(pts, *args), voxelize_spconv(pts, *args)
            out["equal_to_spconv"] = float(all(torch.equal(a[k].to(b[k].dtype), b[k]) for k in a))
    finally:
        torch.set_num_threads(old)
    return out


def main(argv: Optional[list] = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--root", help="OPV2V-R root or split folder (default: simulate 5 CAVs into a temp dir)")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--history", type=int, default=3)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--density", default="dense", help="simulated traffic density (the data-loading benchmark uses dense)")
    args = ap.parse_args(argv)
    root = args.root
    tmp = None
    if root is None:
        from opencood_radar.sim import generate

        tmp = tempfile.TemporaryDirectory(prefix="bench_opv2v_")
        root = tmp.name
        generate(root, split="train", scenarios=1, frames=args.frames, cavs=5, density=args.density, seed=0,
                 cameras=False, progress=True)
    print("bench_getitem:", bench_getitem(root, n=args.n, history_frames=args.history))
    print("bench_getitem (cold):", bench_getitem(root, n=args.n, history_frames=args.history, cold=True))
    print("bench_loader_cold (2 workers):", bench_loader_cold(root, workers=2, n=args.n, history_frames=args.history))
    print("bench_voxeliser:", bench_voxeliser())
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
