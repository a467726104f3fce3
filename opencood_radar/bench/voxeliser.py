"""Voxeliser section: ours vs spconv ``PointToVoxel`` on the same clouds (time ratio, voxel-set equality)."""
from __future__ import annotations

import statistics
from typing import Dict, List, Sequence
from .common import PAPER_RANGE, PAPER_VOXEL, interleaved_times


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


def section_voxeliser(quick: bool, device: str, repeats: int, **_) -> Dict:
    """Ours vs spconv ``PointToVoxel`` at the paper geometry (0.4 x 0.4 x 4 m, 32 points, 32000 voxels)."""
    import torch

    from opencood_radar.ops.voxelize import grid_size_of, voxelize_torch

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
    every = [r for r in rows if "ours/spconv" in r]
    if every:
        worst = max(every, key=lambda r: r["ours/spconv"])
        res["max_ratio"] = worst["ours/spconv"]
        res["max_ratio_at"] = f"{worst['cloud']} {worst['n_points']}"
        if "ours/spconv cpu" in worst:
            res["max_cpu_ratio"] = max(r.get("ours/spconv cpu", 0.0) for r in every)
        res["all_voxel_sets_equal"] = all(bool(r.get("coords_equal")) and bool(r.get("points_equal")) for r in every)
    return res

