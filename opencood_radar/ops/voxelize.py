"""Voxeliser kernels with spconv ``PointToVoxel`` outputs: numpy (compiled with numba when it imports) on the CPU,
torch ops on other devices, and spconv itself as the optional backend (imported lazily). The registered
pre-processor that configures them is :class:`opencood_radar.data.voxel_preprocessor.RadarVoxelPreprocessor`.

Outputs (like spconv 2.x ``PointToVoxel`` / OpenCOOD ``SpVoxelPreprocessor``):
``voxel_features`` (M, P, C) zero-padded, ``voxel_coords`` (M, 3) int ``(z, y, x)``, ``voxel_num_points`` (M,).

Deterministic policy, the same as spconv's sequential CPU/GPU hashing:
- a point's voxel index is ``floor((p - range_min) / voxel_size)`` computed in float32; points with any index
  outside ``[0, grid_size)`` are dropped (``grid_size = round((range_max - range_min) / voxel_size)``);
- voxels are numbered in the order of their *first* point in the input ("first appearance");
- once ``max_voxels`` voxels exist, points falling into further new voxels are dropped;
- inside a voxel the first ``max_points_per_voxel`` points in input order are kept, later ones dropped.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np
import torch

from opencood_radar.config.grid import compute_grid_size


def grid_size_of(lidar_range: Sequence[float], voxel_size: Sequence[float]) -> np.ndarray:
    """(nx, ny, nz): alias of :func:`opencood_radar.config.grid.compute_grid_size` (the one grid-size function)."""
    return compute_grid_size(lidar_range, voxel_size)


def _row_view(a: np.ndarray) -> np.ndarray:
    """(N, C) C-contiguous array -> 1-D view with one opaque element per row (fast row gather / scatter): a
    16-byte row (4 x float32) is viewed as one complex128 (numpy copies it faster than a void element; a plain
    bit copy, no arithmetic), other rows as one void element."""
    row = a.shape[1] * a.itemsize
    dt = np.dtype(np.complex128) if row == 16 else np.dtype((np.void, row))
    return a.view(dt).reshape(a.shape[0])


# grids up to this many cells use the dense first-appearance table (int32: 4 bytes per cell)
_TABLE_MAX_CELLS = 1 << 24


def voxelize_numpy(points: np.ndarray, voxel_size: Sequence[float], lidar_range: Sequence[float],
                   max_points_per_voxel: int, max_voxels: int, compiled: bool = True) -> Dict[str, np.ndarray]:
    """Numpy voxeliser, the policy of the module docstring; returns numpy arrays with the dtypes of
    :func:`voxelize_torch` (features in the points' float dtype, float32 for non-float input).

    Only the M occupied voxels (M <= ``max_voxels``) are allocated. Grids of at most ``_TABLE_MAX_CELLS``
    cells (the paper grid: 700 x 200 x 2) use a dense grid table: one compiled pass in input order
    (:func:`_numba_kernel`, when numba imports and ``compiled``), else the vectorised grouping without a sort of
    all points (:func:`_group_by_table`); larger grids sort composite keys (:func:`_group_by_sort`). All give
    the same arrays.
    """
    pts = np.asarray(points)
    if pts.ndim != 2:
        raise ValueError(f"voxelize: expected points of shape (N, C), got {tuple(pts.shape)}")
    if pts.dtype not in (np.float32, np.float64):
        pts = pts.astype(np.float32)
    pts = np.ascontiguousarray(pts)
    n, c = pts.shape
    P = int(max_points_per_voxel)
    grid = grid_size_of(lidar_range, voxel_size)

    def empty():
        return {"voxel_features": np.zeros((0, P, c), dtype=pts.dtype),
                "voxel_coords": np.zeros((0, 3), dtype=np.int32),
                "voxel_num_points": np.zeros((0,), dtype=np.int32)}

    if n == 0 or max_voxels <= 0 or P <= 0:
        return empty()
    vmin = np.asarray(lidar_range, np.float32)[:3]
    vsz = np.asarray(voxel_size, np.float32)
    if int(np.prod(grid)) <= _TABLE_MAX_CELLS and compiled:
        kernel = _numba_kernel()
        if kernel is not None:
            return _voxelize_compiled(kernel, pts, grid, vmin, vsz, P, int(max_voxels))
    # float32 index per axis (same IEEE operations as the torch version); range test on the floored floats
    # (equivalent to the integer test for finite values; NaN / inf fail both)
    f = [np.floor((pts[:, a].astype(np.float32, copy=False) - vmin[a]) / vsz[a]) for a in range(3)]
    valid = ((f[0] >= 0) & (f[0] < grid[0]) & (f[1] >= 0) & (f[1] < grid[1]) & (f[2] >= 0) & (f[2] < grid[2]))
    nx, ny, nz = int(grid[0]), int(grid[1]), int(grid[2])
    cells = nx * ny * nz
    if cells <= _TABLE_MAX_CELLS and n < 2 ** 31:
        # keys in float32 are exact (integers < 2**24); points outside the grid get the sentinel key ``cells``
        with np.errstate(invalid="ignore"):  # inf - inf of dropped points; replaced by the sentinel below
            kf = (f[2] * np.float32(ny) + f[1]) * np.float32(nx) + f[0]
        key = np.where(valid, kf, np.float32(cells)).astype(np.int32)
        if not valid.any():
            return empty()
        src, dest, num, vkey = _group_by_table(key, cells, P, int(max_voxels))
    else:
        idx = np.flatnonzero(valid)
        if idx.size == 0:
            return empty()
        ix, iy, iz = (np.take(v, idx).astype(np.int64) for v in f)
        key = (iz * ny + iy) * nx + ix  # linear voxel key of every valid point, input order
        src, dest, num, vkey = _group_by_sort(key, P, int(max_voxels))
        src = np.take(idx, src)
    m = num.shape[0]
    # only the M occupied voxels are allocated; rows are scattered (unique targets) through one opaque
    # element per row
    feats = np.zeros((m * P, c), dtype=pts.dtype)
    _row_view(feats)[dest] = _row_view(pts)[src]
    vkey = vkey.astype(np.int64)
    coords = np.stack([vkey // (nx * ny), (vkey // nx) % ny, vkey % nx], axis=1).astype(np.int32)
    return {"voxel_features": feats.reshape(m, P, c), "voxel_coords": coords, "voxel_num_points": num}


# --------------------------------------------------------------------------------------------------------------
# compiled single-pass path (numba; numba is already installed with miepython, the Mie library of the weather
# models). One pass over the points in input order with a dense grid table, exactly spconv's sequential policy;
# 2-4x faster than the vectorised numpy grouping and faster than spconv's CPU PointToVoxel. Disabled with
# OPENCOOD_RADAR_VOXELIZER=numpy, or when numba does not import; both paths give identical arrays (tested).
# --------------------------------------------------------------------------------------------------------------
_NUMBA_KERNEL = None


def _numba_kernel():
    """The compiled kernel, or None when numba is unavailable or disabled by OPENCOOD_RADAR_VOXELIZER=numpy."""
    global _NUMBA_KERNEL
    import os

    if os.environ.get("OPENCOOD_RADAR_VOXELIZER", "").lower() == "numpy":
        return None
    if _NUMBA_KERNEL is None:
        try:
            import numba
        except Exception:  # numba missing or broken: the numpy path is used
            _NUMBA_KERNEL = False
            return None

        @numba.njit(cache=True, nogil=True)
        def _assign(pts, vmin, vsz, nx, ny, nz, P, max_voxels, table, vid, coords):  # pragma: no cover
            """Pass 1: voxel id of every point (-1: dropped) in first-appearance order; returns M."""
            n = pts.shape[0]
            m = 0
            for i in range(n):
                vid[i] = -1
                fx = np.floor((np.float32(pts[i, 0]) - vmin[0]) / vsz[0])
                fy = np.floor((np.float32(pts[i, 1]) - vmin[1]) / vsz[1])
                fz = np.floor((np.float32(pts[i, 2]) - vmin[2]) / vsz[2])
                if not (fx >= 0 and fx < nx and fy >= 0 and fy < ny and fz >= 0 and fz < nz):
                    continue  # outside the grid, NaN or inf
                ix, iy, iz = int(fx), int(fy), int(fz)
                key = (iz * ny + iy) * nx + ix
                v = table[key]
                if v < 0:
                    if m >= max_voxels:
                        continue  # a new voxel beyond max_voxels: dropped
                    v = m
                    table[key] = v
                    coords[v, 0] = iz
                    coords[v, 1] = iy
                    coords[v, 2] = ix
                    m += 1
                vid[i] = v
            return m

        @numba.njit(cache=True, nogil=True)
        def _fill(pts, vid, P, feats, num):  # pragma: no cover
            """Pass 2: copy the first P points of every voxel (input order) into its zero-padded row."""
            n, c = pts.shape
            for i in range(n):
                v = vid[i]
                if v >= 0:
                    k = num[v]
                    if k < P:
                        for j in range(c):
                            feats[v, k, j] = pts[i, j]
                        num[v] = k + 1

        def _kernel(pts, vmin, vsz, nx, ny, nz, P, max_voxels):
            n = pts.shape[0]
            table = np.full(nx * ny * nz, -1, dtype=np.int32)  # per call: thread-safe, ~0.1 ms at the paper grid
            vid = np.empty(n, dtype=np.int32)
            coords = np.empty((min(max_voxels, n), 3), dtype=np.int32)
            m = _assign(pts, vmin, vsz, nx, ny, nz, P, max_voxels, table, vid, coords)
            feats = np.zeros((m, P, pts.shape[1]), dtype=pts.dtype)  # only the M occupied voxels
            num = np.zeros(m, dtype=np.int32)
            _fill(pts, vid, P, feats, num)
            return {"voxel_features": feats, "voxel_coords": coords[:m].copy(), "voxel_num_points": num}

        _NUMBA_KERNEL = _kernel
    return _NUMBA_KERNEL or None


def _voxelize_compiled(kernel, pts: np.ndarray, grid, vmin, vsz, P: int, max_voxels: int):
    nx, ny, nz = (int(g) for g in grid)
    return kernel(pts, vmin, vsz, nx, ny, nz, P, int(max_voxels))

def _group_by_table(key: np.ndarray, cells: int, P: int, max_voxels: int):
    """Group points by voxel with a dense grid table (no sort of all points).

    ``key`` (n,) int32 linear voxel keys in input order, in ``[0, cells)``, or ``cells`` (sentinel) for a point
    outside the grid (dropped). Returns ``src`` (K,) positions in ``key`` of the kept points, ``dest`` (K,) their
    flat targets ``voxel_id * P + slot`` (unique), ``num`` (M,) int32 points per kept voxel and ``vkey`` (M,)
    the voxel keys in voxel-id order.

    Steps (all with defined semantics; no fancy assignment with repeated indices): ``np.minimum.at`` writes each
    voxel's first input position into the table; "is the first point of its voxel" numbers the voxels by first
    appearance (their positions in input order); the table cells of occupied voxels are overwritten (unique
    indices) with the voxel id, or M for voxels beyond ``max_voxels`` and for the sentinel; a voxel's first point
    takes slot 0, every other kept point 1 + its rank among the other kept points of its voxel, from a stable
    sort of their small voxel ids (a radix sort for M <= 65536).
    """
    n = key.shape[0]
    pos = np.arange(n, dtype=np.int32)
    table = np.full(cells + 1, n, dtype=np.int32)
    np.minimum.at(table, key, pos)
    table[cells] = -1  # the sentinel is nobody's first point
    is_first = table[key] == pos
    first_pos = np.flatnonzero(is_first)  # input positions of the first points, i.e. voxel-id order
    vkey_all = key[first_pos]
    m = min(max_voxels, first_pos.shape[0])
    table[vkey_all[:m]] = np.arange(m, dtype=np.int32)
    table[vkey_all[m:]] = m
    table[cells] = m
    vid = table[key]
    # the first point of voxel v goes to slot 0 of row v; the other kept points (not first, voxel id < M) are
    # ranked inside their voxel by a stable sort of their voxel ids: slot = 1 + rank
    rest = np.flatnonzero((vid < m) & ~is_first)
    vr = vid[rest]
    if m <= 65536:  # numpy's stable sort is a radix sort for 16-bit integers
        order = np.argsort(vr.astype(np.uint16), kind="stable")
    else:
        order = np.argsort(vr, kind="stable")
    counts = np.bincount(vr, minlength=m)
    svid = vr[order]
    starts = np.cumsum(counts) - counts
    slot = np.arange(1, svid.shape[0] + 1) - starts[svid]
    ok = slot < P
    if not ok.all():
        svid, slot, order = np.compress(ok, svid), np.compress(ok, slot), np.compress(ok, order)
    dest = np.concatenate([np.arange(m, dtype=np.int64) * P, svid.astype(np.int64) * P + slot])
    src = np.concatenate([first_pos[:m], np.take(rest, order)])
    num = np.minimum(counts + 1, P).astype(np.int32)
    return src, dest, num, vkey_all[:m]


def _group_by_sort(key: np.ndarray, P: int, max_voxels: int):
    """Same outputs as :func:`_group_by_table` from one sort of the unique composite keys
    ``voxel_key * n + position`` (equivalent to a stable sort by voxel key); for grids too large for a table."""
    nv = key.shape[0]
    comp = np.sort(key * nv + np.arange(nv, dtype=np.int64))
    skey = comp // nv
    perm = comp - skey * nv
    new_grp = np.empty(nv, dtype=bool)
    new_grp[0] = True
    np.not_equal(skey[1:], skey[:-1], out=new_grp[1:])
    starts = np.flatnonzero(new_grp)  # group start positions (sorted-key order)
    grp = np.cumsum(new_grp) - 1  # group of each sorted point
    slot = np.arange(nv) - starts[grp]  # rank of the point inside its voxel (input order)
    first = perm[starts]  # earliest input position of each voxel (unique values)
    vox_order = np.argsort(first)  # voxels by first appearance
    ng = starts.shape[0]
    rank = np.empty(ng, dtype=np.int64)
    rank[vox_order] = np.arange(ng)
    vid = rank[grp]
    m = int(min(max_voxels, ng))
    ok = (vid < m) & (slot < P)
    src = np.compress(ok, perm)
    dest = np.compress(ok, vid) * P + np.compress(ok, slot)
    n_v = np.diff(np.append(starts, nv))  # points per voxel (group order)
    num = np.minimum(np.take(n_v, vox_order[:m]), P).astype(np.int32)
    vkey = np.take(skey, np.take(starts, vox_order[:m]))
    return src, dest, num, vkey


def voxelize_torch(points, voxel_size: Sequence[float], lidar_range: Sequence[float], max_points_per_voxel: int,
                   max_voxels: int) -> Dict[str, torch.Tensor]:
    """Voxelise (N, C) points (first three columns x, y, z in metres) -> spconv-style voxels.

    Returns dict ``voxel_features`` float (M, P, C), ``voxel_coords`` int32 (M, 3) ``(z, y, x)``,
    ``voxel_num_points`` int32 (M,), with M <= ``max_voxels``, P = ``max_points_per_voxel``.
    CPU input runs :func:`voxelize_numpy` (same result, faster); other devices use torch ops.
    """
    pts = torch.as_tensor(points)
    if pts.dtype not in (torch.float32, torch.float64):
        pts = pts.float()
    if pts.dim() != 2:
        raise ValueError(f"voxelize: expected points of shape (N, C), got {tuple(pts.shape)}")
    if pts.device.type == "cpu":
        out = voxelize_numpy(pts.detach().numpy(), voxel_size, lidar_range, max_points_per_voxel, max_voxels)
        return {k: torch.from_numpy(v) for k, v in out.items()}
    cav = torch.zeros(pts.shape[0], dtype=torch.int32, device=pts.device)
    feats, coords, num = voxelize_torch_ops(pts, cav, 1, voxel_size, lidar_range, max_points_per_voxel, max_voxels)
    return {"voxel_features": feats, "voxel_coords": coords[:, 1:].contiguous(), "voxel_num_points": num}


def voxelize_torch_ops(points: torch.Tensor, cav_index: torch.Tensor, n_cav: int, voxel_size: Sequence[float],
                       lidar_range: Sequence[float], max_points_per_voxel: int, max_voxels: int):
    """Voxelise the points of several CAVs at once with torch ops on the points' device (the GPU path; also
    runs on CPU tensors, where :func:`voxelize_numpy` is faster).

    ``points`` (N, C) float (x, y, z first), ``cav_index`` (N,) int in ``[0, n_cav)``: the CAV of each point
    (any order). Each CAV is voxelised with the module docstring's policy on its own (its own ``max_voxels``
    cap, first appearance among its own points), and the result equals the concatenation, CAV by CAV, of
    :func:`voxelize_numpy` of each CAV's points with the CAV index prepended to the coordinates (tested).
    Returns ``voxel_features`` (M, P, C) in the points' float dtype, ``voxel_coords`` (M, 4) int32
    ``[cav, z, y, x]``, ``voxel_num_points`` (M,) int32.

    Two host synchronisations (the number of groups and of kept voxels size the outputs); no boolean-mask
    gather: points outside the grid (and NaN / inf) get a sentinel key that sorts last and is never kept.
    """
    pts = points
    if pts.dtype not in (torch.float32, torch.float64):
        pts = pts.float()
    n, c = pts.shape
    dev = pts.device
    P = int(max_points_per_voxel)
    nx, ny, nz = (int(g) for g in grid_size_of(lidar_range, voxel_size))
    cells = nx * ny * nz
    if n == 0 or max_voxels <= 0 or P <= 0:
        return (torch.zeros((0, P, c), dtype=pts.dtype, device=dev), torch.zeros((0, 4), dtype=torch.int32, device=dev),
                torch.zeros((0,), dtype=torch.int32, device=dev))
    vmin = torch.as_tensor(np.asarray(lidar_range, np.float32)[:3]).to(dev)
    vsz = torch.as_tensor(np.asarray(voxel_size, np.float32)).to(dev)
    upper = torch.as_tensor(np.array([nx, ny, nz], np.float32)).to(dev)
    f = torch.floor((pts[:, :3].float() - vmin) / vsz)  # float32, the same IEEE operations as the numpy path
    valid = ((f >= 0) & (f < upper)).all(dim=1)  # NaN / inf fail
    ijk = torch.where(valid[:, None], f, torch.zeros_like(f)).long()
    sentinel = int(n_cav) * cells
    key = torch.where(valid, cav_index.long() * cells + (ijk[:, 2] * ny + ijk[:, 1]) * nx + ijk[:, 0],
                      torch.full_like(ijk[:, 0], sentinel))
    # one stable sort groups the points by (CAV, voxel) and keeps input order inside each voxel
    skey, perm = torch.sort(key, stable=True)
    new_grp = torch.ones(n, dtype=torch.bool, device=dev)
    new_grp[1:] = skey[1:] != skey[:-1]
    starts = torch.nonzero(new_grp, as_tuple=False).squeeze(1)  # host sync 1: the number of groups
    g = starts.numel()
    grp = torch.cumsum(new_grp.long(), 0) - 1  # group of each sorted point
    slot = torch.arange(n, device=dev) - starts[grp]  # rank of the point inside its voxel (input order)
    gkey = skey[starts]
    gcav = gkey // cells  # n_cav for the sentinel group
    # voxels by CAV, then by first appearance among the CAV's points
    order = torch.argsort(gcav * (n + 1) + perm[starts], stable=True)
    rank = torch.empty_like(order)
    rank[order] = torch.arange(g, device=dev)  # global output rank of each group
    per_cav = torch.bincount(gcav, minlength=int(n_cav) + 1)
    offset = torch.cumsum(per_cav, 0) - per_cav
    keep = ((rank - offset[gcav]) < int(max_voxels)) & (gcav < int(n_cav))  # the CAV's first max_voxels voxels
    kept_in_order = keep[order]
    new_id = torch.cumsum(kept_in_order.long(), 0) - 1
    m = int(new_id[-1]) + 1  # host sync 2: the number of kept voxels
    gid = torch.full((g,), -1, dtype=torch.long, device=dev)
    gid[order] = torch.where(kept_in_order, new_id, torch.full_like(new_id, -1))  # voxel id of each group
    vid = gid[grp]
    ok = (vid >= 0) & (slot < P)
    dump = m * P  # one spare row takes every dropped point (scatter without a boolean gather)
    target = torch.where(ok, vid * P + slot, torch.full_like(vid, dump))
    flat = torch.zeros((m * P + 1, c), dtype=pts.dtype, device=dev)
    flat[target] = pts[perm]
    feats = flat[:dump].view(m, P, c)
    counts = torch.bincount(vid + 1, minlength=m + 1)[1:]
    num = torch.clamp(counts, max=P).to(torch.int32)
    sel = torch.zeros(m + 1, dtype=torch.long, device=dev)
    sel[gid + 1] = torch.arange(g, device=dev)  # group of each voxel id (slot 0 collects the dropped groups)
    vkey = gkey[sel[1:]]
    lin = vkey % cells
    coords = torch.stack([vkey // cells, lin // (nx * ny), (lin // nx) % ny, lin % nx], dim=1).to(torch.int32)
    return feats, coords, num


def voxelize_spconv(points, voxel_size, lidar_range, max_points_per_voxel: int, max_voxels: int,
                    num_point_features: Optional[int] = None) -> Dict[str, torch.Tensor]:
    """Same as :func:`voxelize_torch` with spconv's ``PointToVoxel`` (CPU); needs ``pip install spconv``."""
    try:
        from spconv.pytorch.utils import PointToVoxel
    except Exception as exc:  # ImportError or a broken CUDA build
        raise ImportError("preprocess.args.backend: 'spconv' needs the optional package spconv "
                          "(pip install spconv, or spconv-cu1xx); use backend: torch otherwise") from exc
    pts = torch.as_tensor(points).float().contiguous()
    c = int(num_point_features or pts.shape[1])
    gen = PointToVoxel(vsize_xyz=[float(v) for v in voxel_size], coors_range_xyz=[float(v) for v in lidar_range],
                       num_point_features=c, max_num_voxels=int(max_voxels),
                       max_num_points_per_voxel=int(max_points_per_voxel), device=torch.device("cpu"))
    f, co, nump = gen(pts.cpu())
    return {"voxel_features": f, "voxel_coords": co.to(torch.int32), "voxel_num_points": nump.to(torch.int32)}
