"""``opencood-radar bench``: every speed and memory figure side by side in one run.

Sections (each runs in its own child process so that its peak RSS is its own):

* ``voxeliser``  ours (:func:`opencood_radar.data.voxelize.voxelize_torch`: numpy grid table on CPU) vs spconv
  ``PointToVoxel`` on the same clouds of 10k/50k/120k/250k points: time ratio, and whether the voxel sets are
  equal (same coordinate set, same per-voxel point sets, and same voxel order);
* ``models``     forward latency of each hypes_yaml variant (tiny grid, paper grid, TruckScenes grid) on a batch
  of a small simulated dataset (2 CAVs), and the Doppler modules' overhead ratios LRA/LR, RCA/RC,
  PP-LR+A+Vel+Temp/PP-LR measured in the same run with the variants' repeats interleaved (A, B, A, B, ...);
* ``data``       dataset ``__getitem__`` samples/s (5 CAVs, LiDAR + radar, 3 history frames, paper geometry)
  and the share of a training step spent blocked in ``next(iter(loader))`` with 2 DataLoader workers and a
  real forward + backward + optimiser step of a tiny variant;
* ``weather``    points/s per condition on a 100k-point cloud (numpy, CPU only);
* ``simulator``  frames/s (and CAV-frames/s) of :func:`opencood_radar.sim.generate`.

Every timed figure is the median of repeated runs. Each section reports its peak RSS (the child process's own;
DataLoader workers are reported separately) and, with ``--device cuda``, ``torch.cuda.max_memory_allocated``.
On CUDA, times are CUDA-event times after warm-up. ``--quick`` lowers repeats and sizes (CI smoke runs).
A ``targets`` table closes the run: issue 8's targets with the measured figure and met / not met.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import platform
import queue as _queue
import resource
import statistics
import sys
import tempfile
import time
import traceback
from typing import Callable, Dict, List, Optional, Sequence

SECTIONS = ("voxeliser", "models", "data", "weather", "simulator")

# issue 8 targets
TARGET_VOXELISER_RATIO = 1.0   # ours / spconv at 120k points, at most
TARGET_DOPPLER_OVERHEAD = 1.10  # latency ratio with / without the Doppler modules, at most
TARGET_LOADER_WAIT = 0.25      # share of a training step blocked waiting for data, at most

PAPER_RANGE = (-140.0, -40.0, -4.0, 140.0, 40.0, 4.0)
PAPER_VOXEL = (0.4, 0.4, 4.0)

# (numerator, denominator, label) of the Doppler-overhead ratios, per hypes_yaml group
OVERHEAD_PAIRS = (
    ("where2comm_lra", "where2comm_lr", "LRA/LR"),
    ("bm2cp_rca", "bm2cp_rc", "RCA/RC"),
    ("pp_lr_a_vel_temp", "pp_lr", "PP-LR+A+Vel+Temp/PP-LR"),
)


def add_arguments(parser) -> None:
    parser.add_argument("--quick", action="store_true", help="fewer repeats and smaller inputs (smoke run)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--json", default=None, help="write all figures to this JSON file")
    parser.add_argument("--sections", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1: one core)")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed repeats per figure (default: 3 with --quick, else 7)")
    parser.add_argument("--paper_repeats", type=int, default=None,
                        help="models: timed repeats on the paper / TruckScenes grids (default: 1 with --quick, else 3)")
    parser.add_argument("--groups", nargs="+", default=None,
                        help="models: hypes_yaml groups to time (default: tiny with --quick, else all)")
    parser.add_argument("--section_timeout", type=float, default=1800.0,
                        help="seconds after which a section's child process is killed (default: 1800)")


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
# voxeliser
# --------------------------------------------------------------------------------------------
def make_cloud(n: int, kind: str = "uniform", seed: int = 0):
    """(n, 4) float32 [x, y, z, intensity] inside the paper range.

    ``uniform``: x, y, z uniform over [-140, 140] x [-40, 40] x [-3, 1] m (about one point per occupied voxel,
    so ``max_voxels`` truncation decides which voxels are kept); ``lidar``: ranges drawn with density falling
    as 1/r around the origin (many points per near voxel, so the per-voxel cap of 32 points matters too).
    """
    import numpy as np

    rng = np.random.default_rng(seed)
    pts = np.empty((n, 4), dtype=np.float32)
    if kind == "uniform":
        pts[:, 0] = rng.uniform(-140, 140, n)
        pts[:, 1] = rng.uniform(-40, 40, n)
        pts[:, 2] = rng.uniform(-3, 1, n)
    elif kind == "lidar":
        r = 2.0 * np.exp(rng.uniform(0, np.log(70.0), n))  # density ~ 1/r^2 per area: near voxels crowded
        a = rng.uniform(-np.pi, np.pi, n)
        pts[:, 0] = r * np.cos(a)
        pts[:, 1] = r * np.sin(a)
        pts[:, 2] = rng.normal(-1.0, 0.8, n)
    else:
        raise ValueError(f"make_cloud: kind expected 'uniform' or 'lidar', got {kind!r}")
    pts[:, 3] = rng.uniform(0, 1, n)
    return pts


def compare_voxel_sets(a: Dict, b: Dict, grid_size: Sequence[int]) -> Dict[str, bool]:
    """Compare two voxelisations (dicts with ``voxel_features`` (M, P, C), ``voxel_coords`` (M, 3) zyx,
    ``voxel_num_points`` (M,)).

    Returns ``coords_equal`` (same set of voxel coordinates), ``points_equal`` (same multiset of point rows in
    every voxel, order inside a voxel ignored) and ``order_equal`` (identical arrays, voxel order included).
    """
    import numpy as np

    fa, ca, na = (np.asarray(a[k]) for k in ("voxel_features", "voxel_coords", "voxel_num_points"))
    fb, cb, nb = (np.asarray(b[k]) for k in ("voxel_features", "voxel_coords", "voxel_num_points"))
    nx, ny = int(grid_size[0]), int(grid_size[1])

    def keys(c):
        c = c.astype(np.int64)
        return (c[:, 0] * ny + c[:, 1]) * nx + c[:, 2]

    ka, kb = keys(ca), keys(cb)
    coords_equal = len(ka) == len(kb) and bool(np.array_equal(np.sort(ka), np.sort(kb)))
    points_equal = False
    if coords_equal:
        def rows(f, n, k):
            p = f.shape[1]
            valid = np.arange(p)[None, :] < n[:, None]  # (M, P)
            vk = np.broadcast_to(k[:, None], valid.shape)[valid]
            pr = f[valid]  # (K, C)
            table = np.concatenate([vk[:, None].astype(np.float64), pr.astype(np.float64)], 1)
            return table[np.lexsort(table.T[::-1])]

        ra, rb = rows(fa, na, ka), rows(fb, nb, kb)
        points_equal = ra.shape == rb.shape and bool(np.array_equal(ra, rb))
    order_equal = (coords_equal and points_equal and np.array_equal(ka, kb) and np.array_equal(na, nb)
                   and fa.shape == fb.shape and bool(np.array_equal(fa, fb)))
    return {"coords_equal": coords_equal, "points_equal": points_equal, "order_equal": bool(order_equal)}


def _spconv_generator(voxel_size, lidar_range, num_features: int, max_points: int, max_voxels: int, device: str):
    """spconv's ``PointToVoxel``, built once (as OpenCOOD's SpVoxelPreprocessor does); None if not installed."""
    try:
        import torch
        from spconv.pytorch.utils import PointToVoxel
    except Exception:  # ImportError, or a broken CUDA build
        return None
    return PointToVoxel(vsize_xyz=[float(v) for v in voxel_size], coors_range_xyz=[float(v) for v in lidar_range],
                        num_point_features=int(num_features), max_num_voxels=int(max_voxels),
                        max_num_points_per_voxel=int(max_points), device=torch.device(device))


def bench_voxeliser(quick: bool, device: str, repeats: int, **_) -> Dict:
    """Ours vs spconv ``PointToVoxel`` at the paper geometry (0.4 x 0.4 x 4 m, 32 points, 32000 voxels)."""
    import torch

    from opencood_radar.data.voxelize import grid_size_of, voxelize_torch

    sizes = (10_000, 50_000, 120_000) if quick else (10_000, 50_000, 120_000, 250_000)
    kinds = ("uniform",) if quick else ("uniform", "lidar")
    max_points, max_voxels = 32, 32000
    grid = grid_size_of(PAPER_RANGE, PAPER_VOXEL)
    gen = _spconv_generator(PAPER_VOXEL, PAPER_RANGE, 4, max_points, max_voxels, device)
    spconv_version = None
    if gen is not None:
        import spconv

        spconv_version = getattr(spconv, "__version__", "?")
        try:  # e.g. the CPU build of spconv asked for a CUDA device
            gen(torch.from_numpy(make_cloud(100)).to(device))
        except Exception as exc:
            gen, spconv_version = None, f"{spconv_version} unusable on {device}: {type(exc).__name__}: {exc}"[:160]
    rows = []
    for kind in kinds:
        for n in sizes:
            pts = torch.from_numpy(make_cloud(n, kind, seed=n)).to(device)
            ours = lambda: voxelize_torch(pts, PAPER_VOXEL, PAPER_RANGE, max_points, max_voxels)  # noqa: E731
            fns = {"ours": ours}
            if gen is not None:
                fns["spconv"] = lambda: gen(pts)
            cpu: Dict[str, List[float]] = {}
            t = interleaved_times(fns, repeats=repeats, warmup=1, device=device,
                                  cpu_out=cpu if device == "cpu" else None)
            row = {"cloud": kind, "n_points": n, "ours_ms": 1000 * statistics.median(t["ours"])}
            out = ours()
            row["voxels"] = int(out["voxel_coords"].shape[0])
            if gen is not None:
                row["spconv_ms"] = 1000 * statistics.median(t["spconv"])
                row["ours/spconv"] = row["ours_ms"] / row["spconv_ms"]
                if cpu:
                    row["ours/spconv cpu"] = statistics.median(cpu["ours"]) / statistics.median(cpu["spconv"])
                f, c, nump = gen(pts)
                ref = {"voxel_features": f.clone().cpu(), "voxel_coords": c.clone().cpu(),
                       "voxel_num_points": nump.clone().cpu()}
                row.update(compare_voxel_sets({k: v.cpu() for k, v in out.items()}, ref, grid))
            rows.append(row)
    res = {"rows": rows, "max_points_per_voxel": max_points, "max_voxels": max_voxels,
           "spconv": spconv_version or "not installed"}
    at = [r for r in rows if r["n_points"] == 120_000 and r["cloud"] == "uniform" and "ours/spconv" in r]
    if at:
        res["ratio_at_120k"] = at[0]["ours/spconv"]
        if "ours/spconv cpu" in at[0]:
            res["cpu_ratio_at_120k"] = at[0]["ours/spconv cpu"]
    return res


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
    from opencood_radar.hypes import hypes_root
    return hypes_root()


def variant_files(groups: Optional[Sequence[str]] = None) -> Dict[str, str]:
    """``{'group/variant': path}`` of the hypes_yaml files (groups: tiny, opv2v_r, truckscenes)."""
    root = _hypes_root()
    known = sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d))) if os.path.isdir(root) else []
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


def paired_ratios(times: Dict[str, List[float]], num_suffix: str = "") -> Dict[str, float]:
    """Median over the interleaved rounds of t_num[i] / t_den[i]: the two calls of a round ran seconds apart,
    so a shared machine's load changes hit both (more robust than the ratio of medians)."""
    out = {}
    groups = sorted({k.split("/", 1)[0] for k in times})
    for group in groups:
        for num, den, name in OVERHEAD_PAIRS:
            a, b = times.get(f"{group}/{num}{num_suffix.format(den=den)}"), times.get(f"{group}/{den}")
            if a and b:
                out[f"{group}: {name}"] = statistics.median(x / y for x, y in zip(a, b))
    return out


def bench_models(quick: bool, device: str, repeats: int, groups=None, paper_repeats: int = 3, **_) -> Dict:
    """Forward latency of every variant on one batch (batch size 1, up to 2 CAVs), repeats interleaved."""
    import numpy as np
    import torch

    from opencood_radar.registry import build_dataset, create_model

    files = variant_files(groups or (["tiny"] if quick else None))
    rows, fns, models, inputs = [], {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="bench_models_") as tmp:
        need_cam = any("bm2cp" in k for k in files)
        split = _simulate(tmp, cavs=2, frames=5, cameras=need_cam)  # 5 frames: 3 history frames + current
        for key, path in files.items():
            row = {"variant": key}
            try:
                hypes = _load_variant(path, split, max_cav=2)
                own = (hypes.get("fusion") or {}).get("core_method")
                if own == "RadarIntermediateFusionDataset":
                    ds = build_dataset(hypes, visualize=False, train=False)
                else:  # e.g. TruckScenesDataset: needs the real tables (and truckscenes-devkit)
                    ds = build_dataset(_stand_in_dataset_hypes(hypes), visualize=False, train=False)
                    row["batch"] = (f"stand-in batch: {own} needs its real tables; simulated split read by "
                                    "RadarIntermediateFusionDataset at this variant's geometry")
                batch = ds.collate_batch_test([ds[len(ds) - 1]])  # last frame: all history frames exist
                ego = _to_device(batch["ego"], device)
                model = create_model(hypes).to(device).eval()
                grid = getattr(ds, "grid_size", None)
                row.update(cavs=int(ego["record_len"].sum()),
                           grid="x".join(str(int(v)) for v in np.asarray(grid)) if grid is not None else "?",
                           params=sum(p.numel() for p in model.parameters()))

                def fwd(model=model, ego=ego):
                    with torch.no_grad():
                        return model(ego)

                fwd()  # fail here, not inside the timing loop
                fns[key] = fwd
                models[key], inputs[key] = model, ego
            except Exception as exc:  # report and go on: one broken variant must not hide the others
                row["error"] = f"{type(exc).__name__}: {exc}"[:300]
            rows.append(row)
        # the Doppler variant on the baseline's batch: the modules' own cost on equal input (+Temp otherwise also
        # pays for its extra radar history points); only where the baseline's batch has what the variant reads
        same_input = []
        for group in sorted({k.split("/", 1)[0] for k in fns}):
            for num, den, name in OVERHEAD_PAIRS:
                a, b = f"{group}/{num}", f"{group}/{den}"
                if a in fns and b in fns:
                    def fwd(model=models[a], ego=inputs[b]):
                        with torch.no_grad():
                            return model(ego)
                    try:
                        fwd()
                        fns[f"{a}@{den}"] = fwd
                        same_input.append(f"{a}@{den}")
                    except Exception:  # the baseline's batch lacks an input the variant needs
                        pass
        # interleave inside each group (the ratios compare variants of one group); the tiny grid is cheap, so it
        # gets 5x the repeats, the paper / TruckScenes grids (seconds per forward on one core) ``paper_repeats``
        times: Dict[str, List[float]] = {}
        cpu_times: Dict[str, List[float]] = {}
        reps_of = {}
        for group in sorted({k.split("/", 1)[0] for k in fns}):
            gf = {k: f for k, f in fns.items() if k.startswith(group + "/")}
            reps_of[group] = 5 * repeats if group == "tiny" else paper_repeats
            cpu: Dict[str, List[float]] = {}
            times.update(interleaved_times(gf, repeats=reps_of[group], warmup=1, device=device,
                                           progress=f"models {group}", cpu_out=cpu if device == "cpu" else None))
            cpu_times.update(cpu)
    lat, lat_min = {}, {}
    for key in same_input:
        if times.get(key):
            rows.append({"variant": key, "grid": "(num model, den batch)",
                         "repeats": len(times[key]), "latency_ms": 1000 * statistics.median(times[key]),
                         "min_ms": 1000 * min(times[key])})
            if cpu_times.get(key):
                rows[-1]["cpu_ms"] = 1000 * statistics.median(cpu_times[key])
    for row in rows:
        t = times.get(row["variant"])
        if t:
            row["repeats"] = len(t)
            row["latency_ms"] = 1000 * statistics.median(t)
            row["min_ms"] = 1000 * min(t)
            if cpu_times.get(row["variant"]):
                row["cpu_ms"] = 1000 * statistics.median(cpu_times[row["variant"]])
        if "latency_ms" in row:
            lat[row["variant"]] = row["latency_ms"]
            lat_min[row["variant"]] = row["min_ms"]
    same = "@{den}"
    return {"rows": rows, "ratios": paired_ratios(times), "ratios_of_medians": overhead_ratios(lat),
            "ratios_of_min": overhead_ratios(lat_min), "ratios_same_input": paired_ratios(times, same),
            "ratios_same_input_of_min": overhead_ratios(lat_min, same),
            "ratios_cpu": paired_ratios(cpu_times), "ratios_same_input_cpu": paired_ratios(cpu_times, same),
            "batch": "1 sample, <= 2 CAVs"}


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
    from opencood_radar.train_utils import setup_optimizer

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


def bench_data(quick: bool, device: str, repeats: int, threads: int = 1, **_) -> Dict:
    """``__getitem__`` samples/s (paper geometry, 5 CAVs, LiDAR + radar, 3 history frames) and the loader wait."""
    from opencood_radar.data import bench as data_bench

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
        hypes = _load_variant(os.path.join(_hypes_root(), "tiny", "where2comm_lra.yaml"), split)
        lw = loader_wait(hypes, num_workers=2, steps=4 if quick else 12, device=device)
        res.update({f"loader_{k}" if not k.startswith("wait") else k: v for k, v in lw.items()})
        res["workers_peak_rss_mb"] = _children_peak_rss_mb()
    return res


# --------------------------------------------------------------------------------------------
# weather
# --------------------------------------------------------------------------------------------
def weather_cloud(n: int, seed: int = 0):
    """(n, 4) float32 cloud with directions uniform on the sphere and ranges U(1, 120) m, intensity U(0.05, 1)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(1.0, 120.0, n)
    return np.c_[d * r[:, None], rng.uniform(0.05, 1.0, n)].astype(np.float32)


def bench_weather(quick: bool, device: str, repeats: int, **_) -> Dict:
    """Points/s of ``augment_lidar`` per condition on a 100k-point cloud (median of ``repeats``; numpy on CPU)."""
    from opencood_radar.weather import augment_lidar
    from opencood_radar.weather.bench import BENCH_CONDITIONS

    n = 100_000
    pts = weather_cloud(n)
    augment_lidar(pts[:100], "fog_rain")  # warm the Mie table / caches
    fns = {c: (lambda c=c: augment_lidar(pts, c, seed=0)) for c in BENCH_CONDITIONS}
    t = interleaved_times(fns, repeats=repeats, warmup=0)
    rows = [{"condition": c, "points_per_s": n / statistics.median(t[c]), "ms": 1000 * statistics.median(t[c]),
             "kept_points": int(len(augment_lidar(pts, c, seed=0)[0]))} for c in BENCH_CONDITIONS]
    return {"rows": rows, "n_points": n, "repeats": repeats, "note": "numpy, CPU only (same on --device cuda)"}


# --------------------------------------------------------------------------------------------
# simulator
# --------------------------------------------------------------------------------------------
def bench_simulator(quick: bool, device: str, repeats: int, **_) -> Dict:
    """Frames/s of ``sim.generate`` (one scenario, dense traffic), with and without cameras (160 x 96)."""
    frames, cavs = (2, 2) if quick else (4, 3)
    reps = 1 if quick else max(1, min(repeats, 3))
    rows = []
    for cameras in ((False,) if quick else (False, True)):
        per = []
        for k in range(reps):
            with tempfile.TemporaryDirectory(prefix="bench_sim_") as tmp:
                t0 = time.perf_counter()
                _simulate(tmp, cavs=cavs, frames=frames, cameras=cameras, seed=k)
                per.append(time.perf_counter() - t0)
        sec = statistics.median(per)
        rows.append({"cameras": cameras, "frames": frames, "cavs": cavs, "runs": reps, "seconds": sec,
                     "frames_per_s": frames / sec, "cav_frames_per_s": cavs * frames / sec})
    return {"rows": rows, "note": "CPU only (numpy ray casting; same on --device cuda)"}


RUNNERS = {
    "voxeliser": bench_voxeliser,
    "models": bench_models,
    "data": bench_data,
    "weather": bench_weather,
    "simulator": bench_simulator,
}


# --------------------------------------------------------------------------------------------
# per-section child processes
# --------------------------------------------------------------------------------------------
def _child(name: str, opts: dict, out_queue) -> None:
    try:
        import torch

        torch.set_num_threads(int(opts["threads"]))
        rss0 = _peak_rss_mb()
        if opts["device"] == "cuda":
            torch.cuda.init()
            torch.cuda.reset_peak_memory_stats()
        res = RUNNERS[name](**opts)
        res["peak_rss_mb"] = _peak_rss_mb()
        res["rss_after_imports_mb"] = rss0
        if opts["device"] == "cuda":
            res["cuda_max_allocated_mb"] = torch.cuda.max_memory_allocated() / 2**20
        out_queue.put(res)
    except Exception as exc:
        out_queue.put({"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()})


def run_section(name: str, opts: dict, timeout: float = 1800.0) -> Dict:
    """Run one section in a fresh spawned process (its own peak RSS); a crash or time-out becomes an error."""
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    proc = ctx.Process(target=_child, args=(name, opts, q))
    proc.start()
    deadline = time.monotonic() + timeout
    res = None
    while res is None:
        try:
            res = q.get(timeout=1.0)
        except _queue.Empty:
            if not proc.is_alive():
                res = {"error": f"section process died (exit code {proc.exitcode})"}
            elif time.monotonic() > deadline:
                proc.kill()
                res = {"error": f"section timed out after {timeout:.0f} s"}
    proc.join(timeout=30)
    return res


# --------------------------------------------------------------------------------------------
# printing, machine, targets
# --------------------------------------------------------------------------------------------
def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    if isinstance(v, int) and abs(v) >= 10000:
        return f"{v:,}"
    return str(v)


def format_table(title: str, rows: List[Dict]) -> str:
    """A Markdown table of ``rows`` (union of their keys, in first-seen order) under ``## title``."""
    if not rows:
        return ""
    keys: List[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    widths = {k: max(len(k), *(len(_fmt(r.get(k, ""))) for r in rows)) for k in keys}
    lines = [f"\n## {title}", "| " + " | ".join(k.ljust(widths[k]) for k in keys) + " |",
             "|" + "|".join("-" * (widths[k] + 2) for k in keys) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(k, "")).ljust(widths[k]) for k in keys) + " |")
    return "\n".join(lines)


def print_table(title: str, rows: List[Dict]) -> None:
    text = format_table(title, rows)
    if text:
        print(text, flush=True)


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def describe_machine(device: str, threads: int) -> Dict:
    import torch

    info = {"cpu": _cpu_model(), "nproc": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
            else os.cpu_count(), "loadavg_1m": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
            "python": platform.python_version(), "torch": torch.__version__, "torch_threads": threads,
            "platform": platform.platform()}
    try:
        import spconv

        info["spconv"] = getattr(spconv, "__version__", "?")
    except Exception:
        info["spconv"] = "not installed"
    if device == "cuda" and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def evaluate_targets(results: Dict) -> List[Dict]:
    """Issue 8's targets with the measured figure and whether each is met (only for the sections that ran)."""
    out = []
    vox = results.get("voxeliser") or {}
    if "ratio_at_120k" in vox:
        r = vox["ratio_at_120k"]
        row = {"target": "voxeliser: ours/spconv time at 120k points <= 1.0", "measured": r,
               "met": r <= TARGET_VOXELISER_RATIO}
        if "cpu_ratio_at_120k" in vox:
            row["cpu time ratio"] = vox["cpu_ratio_at_120k"]
        out.append(row)
    elif "voxeliser" in results and "error" not in vox:
        out.append({"target": "voxeliser: ours/spconv time at 120k points <= 1.0", "measured": "no spconv",
                    "met": "not measured"})
    models = results.get("models") or {}
    for k, v in (models.get("ratios") or {}).items():
        row = {"target": f"models: {k} <= {TARGET_DOPPLER_OVERHEAD}", "measured": v,
               "met": v <= TARGET_DOPPLER_OVERHEAD}
        for col, src in (("cpu time ratio", "ratios_cpu"), ("same input", "ratios_same_input")):
            v2 = (models.get(src) or {}).get(k)
            if v2 is not None:
                row[col] = v2
        out.append(row)
    data = results.get("data") or {}
    if "wait_share" in data:
        out.append({"target": f"data: loader wait share of a step <= {TARGET_LOADER_WAIT}",
                    "measured": data["wait_share"], "met": data["wait_share"] <= TARGET_LOADER_WAIT})
    return out


_SKIP_SCALARS = ("rows", "traceback")


def report_section(name: str, res: Dict) -> None:
    if "error" in res:
        print(f"\n## {name}: FAILED: {res['error']}", flush=True)
        if res.get("traceback"):
            print(res["traceback"], file=sys.stderr)
        return
    if "rows" in res:
        ok = [{k: v for k, v in r.items() if k not in ("error", "batch")} for r in res["rows"] if "error" not in r]
        print_table(name, ok)
        notes = [{"variant": r.get("variant", "?"), "note": r["batch"]} for r in res["rows"] if r.get("batch")]
        print_table(f"{name}: notes", notes)
        errors = [{"row": r.get("variant", r.get("cloud", "?")), "error": r["error"]} for r in res["rows"] if "error" in r]
        print_table(f"{name}: FAILED rows", errors)
    scalars = {k: v for k, v in res.items() if k not in _SKIP_SCALARS and not isinstance(v, (list, dict))}
    print_table(f"{name} (summary)" if "rows" in res else name,
                [{"figure": k, "value": v} for k, v in scalars.items()])
    if isinstance(res.get("ratios"), dict) and res["ratios"]:
        cols = (("wall: paired median", "ratios"), ("wall: of medians", "ratios_of_medians"),
                ("wall: of minima", "ratios_of_min"), ("cpu: paired median", "ratios_cpu"),
                ("same input wall: paired", "ratios_same_input"), ("same input cpu: paired", "ratios_same_input_cpu"))
        print_table(f"{name}: Doppler overhead ratios (same run, interleaved repeats)",
                    [{"ratio": k, **{c: (res.get(src) or {}).get(k, "") for c, src in cols}} for k in res["ratios"]])


def run(args) -> int:
    if args.device == "cuda":
        import torch

        if not torch.cuda.is_available():
            print("bench: --device cuda asked for, but torch sees no CUDA device", file=sys.stderr)
            return 2
    if args.threads < 1:
        print(f"bench: --threads: expected >= 1, got {args.threads}", file=sys.stderr)
        return 2
    repeats = args.repeats if args.repeats is not None else (3 if args.quick else 7)
    if repeats < 1:
        print(f"bench: --repeats: expected >= 1, got {repeats}", file=sys.stderr)
        return 2
    if args.groups:
        try:
            variant_files(args.groups)
        except ValueError as exc:
            print(f"bench: {exc}", file=sys.stderr)
            return 2
    results = {"machine": describe_machine(args.device, args.threads), "quick": bool(args.quick),
               "device": args.device, "repeats": repeats,
               "started_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())}
    print("machine: " + ", ".join(f"{k} {v}" for k, v in results["machine"].items()), flush=True)
    paper_repeats = args.paper_repeats if args.paper_repeats is not None else (1 if args.quick else 3)
    if paper_repeats < 1:
        print(f"bench: --paper_repeats: expected >= 1, got {paper_repeats}", file=sys.stderr)
        return 2
    results["paper_repeats"] = paper_repeats
    opts = {"quick": bool(args.quick), "device": args.device, "threads": args.threads, "repeats": repeats,
            "paper_repeats": paper_repeats, "groups": args.groups}
    failed = 0
    for name in args.sections:
        t0 = time.perf_counter()
        res = run_section(name, opts, timeout=args.section_timeout)
        res["section_seconds"] = time.perf_counter() - t0
        results[name] = res
        failed += "error" in res
        report_section(name, res)
    results["targets"] = evaluate_targets(results)
    print_table("targets (issue 8)", results["targets"])
    if args.json:
        from opencood_radar.utils.atomic import atomic_write_text

        atomic_write_text(args.json, json.dumps(results, indent=2, default=str))
        print(f"\nwrote {args.json}")
    return 1 if failed else 0
