"""Data section: dataset ``__getitem__`` samples/s at the paper geometry and the loader-wait share of a step."""
from __future__ import annotations

import os
import statistics
import tempfile
import time
from typing import Dict
from .common import _children_peak_rss_mb, _hypes_root, _load_variant, _simulate, _sync, _to_device


# --------------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------------
def loader_wait(hypes: dict, num_workers: int, steps: int, device: str, warmup_steps: int = 2) -> Dict:
    """Share of a training step blocked in ``next(loader_iter)``.

    A real step: batch to device, forward, loss, backward, optimiser step of ``create_model(hypes)``. The first
    ``warmup_steps`` steps (worker start-up, first allocations) are not counted. ``wait_share`` = total wait /
    total step time over the counted steps (step time = wait + compute).
    """
    import torch

    from opencood_radar.registry import build_dataset, create_loss, create_model
    from opencood_radar.training.optim import setup_optimizer

    ds = build_dataset(hypes, visualize=False, train=True)
    bs = int(hypes["train_params"].get("batch_size", 2))
    total = steps + warmup_steps
    # a sampler that cycles through the dataset so that ``total`` steps exist even on a small split
    idx = [i % len(ds) for i in range(total * bs)]
    loader = torch.utils.data.DataLoader(ds, batch_size=bs, sampler=idx, num_workers=num_workers,
                                         collate_fn=ds.collate_batch_train, drop_last=True,
                                         persistent_workers=False, prefetch_factor=2 if num_workers else None)
    model = create_model(hypes).to(device).train()
    criterion = create_loss(hypes)
    if isinstance(criterion, torch.nn.Module):
        criterion = criterion.to(device)
    opt = setup_optimizer(hypes, model)
    waits, steps_t = [], []
    it = iter(loader)
    for k in range(total):
        t0 = time.perf_counter()
        batch = next(it)
        t1 = time.perf_counter()
        ego = _to_device(batch["ego"], device)
        opt.zero_grad(set_to_none=True)
        out = model(ego)
        loss = criterion(out, ego["label_dict"])
        loss.backward()
        opt.step()
        _sync(device)
        t2 = time.perf_counter()
        if k >= warmup_steps:
            waits.append(t1 - t0)
            steps_t.append(t2 - t0)
    del it, loader
    return {"variant": hypes.get("name"), "workers": num_workers, "batch_size": bs, "steps": len(steps_t),
            "wait_share": sum(waits) / sum(steps_t), "median_wait_ms": 1000 * statistics.median(waits),
            "median_step_ms": 1000 * statistics.median(steps_t),
            "median_compute_ms": 1000 * statistics.median(s - w for s, w in zip(steps_t, waits))}


def section_data(quick: bool, device: str, repeats: int, threads: int = 1, **_) -> Dict:
    """``__getitem__`` samples/s (paper geometry, 5 CAVs, LiDAR + radar, 3 history frames) and the loader wait."""
    from opencood_radar.bench import data_getitem as data_bench

    res: Dict = {}
    with tempfile.TemporaryDirectory(prefix="bench_data_") as tmp:
        split = _simulate(tmp, cavs=5, frames=6 if quick else 10, cameras=False)
        n = 4 if quick else 12
        runs = [data_bench.bench_getitem(split, n=n, history_frames=3, max_cav=5, threads=threads)
                for _ in range(1 if quick else 3)]
        sps = [r["samples_per_s"] for r in runs]
        res.update({"getitem_samples_per_s": statistics.median(sps),
                    "getitem_ms_per_sample": 1000.0 / statistics.median(sps),
                    "getitem_runs": len(runs), "getitem_n_per_run": n, "mean_cavs": runs[-1]["mean_cavs"],
                    "mean_lidar_points": runs[-1]["mean_lidar_points"],
                    "mean_radar_points": runs[-1]["mean_radar_points"], "history_frames": 3})
        # cold: every frame file read and parsed again for every sample (frame caches emptied before each); the
        # simulator's default radar profile (carla, ~7x the radar points) beside the realistic one, interleaved
        from opencood_radar.sim import generate

        real_split = os.path.join(tmp, "realistic")
        generate(real_split, split="train", scenarios=1, frames=6 if quick else 10, cavs=5, density="dense", seed=0,
                 image_size=(160, 96), cameras=False, progress=False, radar_profile="realistic")
        real_split = os.path.join(real_split, "train")
        cold, cold_real = [], []
        for _ in range(1 if quick else 3):
            cold.append(data_bench.bench_getitem(split, n=n, history_frames=3, max_cav=5, threads=threads, cold=True))
            cold_real.append(data_bench.bench_getitem(real_split, n=n, history_frames=3, max_cav=5,
                                                      threads=threads, cold=True))
        res["radar_profile"] = "carla"
        res["getitem_cold_samples_per_s"] = statistics.median(r["samples_per_s"] for r in cold)
        res["getitem_cold_cpu_ms_per_sample"] = statistics.median(r["cpu_ms_per_sample"] for r in cold)
        res["getitem_cold_mean_radar_points"] = cold[-1]["mean_radar_points"]
        res["getitem_cold_realistic_samples_per_s"] = statistics.median(r["samples_per_s"] for r in cold_real)
        res["getitem_cold_realistic_cpu_ms_per_sample"] = statistics.median(r["cpu_ms_per_sample"] for r in cold_real)
        res["getitem_cold_realistic_mean_radar_points"] = cold_real[-1]["mean_radar_points"]
        res["getitem_mb_per_sample"] = cold[-1]["mb_per_sample"]
        # the same cold access through DataLoader workers, one per core of this machine (at most 2: the target's
        # machine), with the OpenCOOD voxels made in the workers and with the points handed to the step
        workers = max(1, min(2, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 2))
        for route in ("dataset", "device"):
            lc = [data_bench.bench_loader_cold(split, workers=workers, n=2 * n, voxelize_on=route)
                  for _ in range(1 if quick else 3)]
            res[f"loader_cold_{route}_samples_per_s"] = statistics.median(r["samples_per_s"] for r in lc)
        res["loader_cold_workers"] = workers
        # preprocess.args.voxelize_on: device -- __getitem__ without the voxeliser, and the voxelisation in the step
        cold_dev = [data_bench.bench_getitem(split, n=n, history_frames=3, max_cav=5, threads=threads, cold=True,
                                             voxelize_on="device") for _ in range(1 if quick else 3)]
        res["getitem_cold_device_voxelize_samples_per_s"] = statistics.median(r["samples_per_s"] for r in cold_dev)
        res["getitem_device_voxelize_mb_per_sample"] = cold_dev[-1]["mb_per_sample"]
        sv = data_bench.bench_step_voxelize(split, n_batches=2 if quick else 4, device=device,
                                            repeats=1 if quick else 3)
        res.update({f"step_voxelize_{k}": v for k, v in sv.items() if k != "device"})
        hypes = _load_variant(os.path.join(_hypes_root(), "tiny", "where2comm_lra.yaml"), split)
        lw = loader_wait(hypes, num_workers=2, steps=4 if quick else 12, device=device)
        res.update({f"loader_{k}" if not k.startswith("wait") else k: v for k, v in lw.items()})
        res["workers_peak_rss_mb"] = _children_peak_rss_mb()
    return res

