"""Voxelisation in the train step: ``preprocess.args.voxelize_on: dataset | device``.

``dataset`` (the default, OpenCOOD's behaviour): ``__getitem__`` voxelises each agent's points on the CPU and
the batch carries ``processed_lidar`` / ``processed_radar`` voxel dicts.

``device``: ``__getitem__`` stops before the voxeliser and hands over the agent's points (the same points the
voxeliser would have seen: projected, range-filtered, radar features computed); the collate concatenates them
with the agent index of each point, and the model voxelises the whole batch at the top of its ``forward``, on
the device the batch was moved to (one batched torch pass on a GPU: :func:`voxelize_torch_ops`). The voxels are
the ones the dataset would have made (same policy, same caps per agent; tested on CPU), so the choice changes
where the time is spent, never the result. Data-loader workers then skip the voxeliser (the dominant cost of a
LiDAR sample at 32k-70k voxels), and a GPU does it in a few kernels per batch.

Representations (plain dicts of tensors / numbers, so OpenCOOD's ``to_device`` and pinned-memory loaders
carry them):

* one agent (dataset item): ``{"points": (N, C) float32, "voxelize": ARGS, "dynamic_column": bool}``;
* a batch (collate output): ``{"points": (N, C) float32, "points_cav": (N,) int32, "n_cav": int,
  "voxelize": ARGS, "dynamic_column": bool}``;

with ``ARGS = {"voxel_size": [3], "lidar_range": [6], "max_points_per_voxel": int, "max_voxels": int}``.
``dynamic_column``: the last column is the 0/1 dynamic flag of flag-encoded radar (docs/data.md); it becomes
``voxel_dynamic`` (M, P) bool after voxelisation, as the dataset route gives it.
"""
from __future__ import annotations

from typing import Dict, List, Sequence

import numpy as np
import torch

from opencood_radar.ops.voxelize import voxelize_numpy, voxelize_torch_ops

VOXELIZE_ON = ("dataset", "device")
POINT_INPUT_KEYS = ("processed_lidar", "processed_radar", "processed_de_lidar")
_ARG_KEYS = ("voxel_size", "lidar_range", "max_points_per_voxel", "max_voxels")


def voxelize_args(voxel_size: Sequence[float], lidar_range: Sequence[float], max_points_per_voxel: int,
                  max_voxels: int) -> dict:
    """The voxeliser's arguments as a plain dict (lists of floats and ints) that travels with the points."""
    return {"voxel_size": [float(v) for v in voxel_size], "lidar_range": [float(v) for v in lidar_range],
            "max_points_per_voxel": int(max_points_per_voxel), "max_voxels": int(max_voxels)}


def deferred_points(points: np.ndarray, args: dict, dynamic_column: bool = False) -> dict:
    """One agent's points to voxelise later (the ``voxelize_on: device`` dataset item)."""
    pts = np.ascontiguousarray(np.asarray(points, np.float32))
    if pts.ndim != 2:
        raise ValueError(f"deferred_points: expected points of shape (N, C), got {tuple(pts.shape)}")
    missing = [k for k in _ARG_KEYS if k not in args]
    if missing:
        raise ValueError(f"deferred_points: voxelize args miss {missing}; expected {list(_ARG_KEYS)}")
    return {"points": pts, "voxelize": dict(args), "dynamic_column": bool(dynamic_column)}


def is_deferred(entry) -> bool:
    """True for a dict of points still to voxelise (an agent's or a batch's), False for voxels."""
    return isinstance(entry, dict) and "points" in entry and "voxel_features" not in entry


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if torch.is_tensor(x) else np.asarray(x)


def collate_points(items: List[dict], where: str = "processed_points") -> dict:
    """Per-agent deferred points -> one batch entry (points concatenated agent by agent, ``points_cav`` the
    agent index over the batch). Every agent must carry the same voxelise arguments and the same columns."""
    if not items:
        raise ValueError(f"{where}: empty list of agents")
    if not all(is_deferred(d) for d in items):
        raise ValueError(f"{where}: agents mix voxels and points; voxelize_on must be the same for every agent")
    args = items[0]["voxelize"]
    dyn = bool(items[0].get("dynamic_column", False))
    widths = set()
    for i, d in enumerate(items):
        if d["voxelize"] != args:
            raise ValueError(f"{where}: agent {i} was prepared with voxelise arguments {d['voxelize']}, agent 0 "
                             f"with {args}; one batch needs one voxeliser")
        if bool(d.get("dynamic_column", False)) != dyn:
            raise ValueError(f"{where}: agent {i} dynamic_column={d.get('dynamic_column')} but agent 0 {dyn}; "
                             "add the flag column to every agent or none")
        widths.add(int(_np(d["points"]).shape[1]))
    if len(widths) != 1:
        raise ValueError(f"{where}: agents have different point widths {sorted(widths)}")
    pts = [torch.as_tensor(_np(d["points"]), dtype=torch.float32) for d in items]
    cav = [torch.full((p.shape[0],), i, dtype=torch.int32) for i, p in enumerate(pts)]
    return {"points": torch.cat(pts, 0), "points_cav": torch.cat(cav, 0), "n_cav": len(items),
            "voxelize": dict(args), "dynamic_column": dyn}


def _split_dynamic(out: Dict[str, torch.Tensor], dynamic_column: bool) -> Dict[str, torch.Tensor]:
    if dynamic_column:
        vf = out["voxel_features"]
        out = dict(out, voxel_features=vf[..., :-1].contiguous(), voxel_dynamic=vf[..., -1] > 0.5)
    return out


def voxelize_batch_entry(entry: dict) -> Dict[str, torch.Tensor]:
    """A batch's deferred points -> the collated voxel dict the dataset route gives: ``voxel_features``
    (M, P, C), ``voxel_coords`` (M, 4) int32 ``[cav, z, y, x]``, ``voxel_num_points`` (M,) int32 (and
    ``voxel_dynamic`` (M, P) bool with ``dynamic_column``), on the points' device.

    CPU tensors use the compiled numpy voxeliser agent by agent; other devices one batched torch pass."""
    a = entry["voxelize"]
    pts, cav = entry["points"], entry["points_cav"]
    n_cav = int(entry["n_cav"])
    args = (a["voxel_size"], a["lidar_range"], a["max_points_per_voxel"], a["max_voxels"])
    if torch.is_tensor(pts) and pts.device.type != "cpu":
        f, c, n = voxelize_torch_ops(pts, torch.as_tensor(cav, device=pts.device), n_cav, *args)
        return _split_dynamic({"voxel_features": f, "voxel_coords": c, "voxel_num_points": n},
                              bool(entry.get("dynamic_column", False)))
    p, ci = _np(pts), _np(cav).astype(np.int64)
    if p.shape[0] != ci.shape[0]:
        raise ValueError(f"voxelize: points ({p.shape[0]}) and points_cav ({ci.shape[0]}) differ in length")
    if ci.size and (ci.min() < 0 or ci.max() >= n_cav):
        raise ValueError(f"voxelize: points_cav outside [0, {n_cav})")
    order = np.argsort(ci, kind="stable") if ci.size and np.any(np.diff(ci) < 0) else None
    if order is not None:
        p, ci = p[order], ci[order]
    bounds = np.searchsorted(ci, np.arange(n_cav + 1))
    feats, coords, nums = [], [], []
    for i in range(n_cav):
        o = voxelize_numpy(p[bounds[i]:bounds[i + 1]], *args)
        feats.append(o["voxel_features"])
        coords.append(np.concatenate([np.full((o["voxel_coords"].shape[0], 1), i, np.int32), o["voxel_coords"]], 1))
        nums.append(o["voxel_num_points"])
    out = {"voxel_features": torch.from_numpy(np.concatenate(feats, 0)),
           "voxel_coords": torch.from_numpy(np.concatenate(coords, 0).astype(np.int32)),
           "voxel_num_points": torch.from_numpy(np.concatenate(nums, 0))}
    return _split_dynamic(out, bool(entry.get("dynamic_column", False)))


def voxelize_item(entry: dict) -> Dict[str, np.ndarray]:
    """One agent's deferred points -> its voxel dict as the dataset route gives it (numpy, ``(z, y, x)``
    coordinates; ``voxel_dynamic`` with ``dynamic_column``). For tools that read single dataset items."""
    if not is_deferred(entry):
        return entry
    a = entry["voxelize"]
    out = voxelize_numpy(_np(entry["points"]), a["voxel_size"], a["lidar_range"], a["max_points_per_voxel"],
                         a["max_voxels"])
    if entry.get("dynamic_column"):
        vf = out["voxel_features"]
        out = dict(out, voxel_features=np.ascontiguousarray(vf[..., :-1]), voxel_dynamic=vf[..., -1] > 0.5)
    return out


def voxelize_batch_inputs(batch: dict) -> dict:
    """Voxelise in place every deferred point input of a batch dict (``processed_lidar``,
    ``processed_radar``); voxel inputs are left as they are. Called at the top of every registered model's
    ``forward``, so the OpenCOOD training loop, ours and inference all get it; returns ``batch``."""
    for key in POINT_INPUT_KEYS:
        entry = batch.get(key)
        if is_deferred(entry):
            try:
                batch[key] = voxelize_batch_entry(entry)
            except KeyError as exc:
                raise KeyError(f"batch[{key!r}]: deferred points need {exc.args[0]!r} (collate_points output: "
                               "points, points_cav, n_cav, voxelize, dynamic_column)") from exc
    return batch
