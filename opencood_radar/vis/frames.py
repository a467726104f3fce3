"""Frame views of a trained run folder: one forward pass per frame, turned into :class:`~.bev.FrameView` s.

Layers (``layers=``): ``doppler`` (the ego Doppler mask), ``fused_doppler`` (the fused-map Doppler mask, when the
model makes one), ``confidence`` (max over agents and anchors of the per-agent classification confidence),
``comm`` (the union of the collaborators' communication masks, when the model outputs ``comm_mask``). A layer the
model does not produce is listed in the picture's note, never an error.
"""
from __future__ import annotations

import copy
import os
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch

from .bev import FrameView, LayerMap

LAYERS = ("doppler", "fused_doppler", "confidence", "comm")


def _np(x):
    return x.detach().float().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _extent(hypes: dict) -> Tuple[float, float, float, float]:
    r = [float(v) for v in hypes["preprocess"]["cav_lidar_range"]]
    return (r[0], r[3], r[1], r[4])


def _radar_points(ego: dict, proj_first: bool) -> Tuple[np.ndarray, np.ndarray]:
    """Radar points (ego frame x, y, z) and their compensated radial speed v_r from the per-CAV radar voxels."""
    from opencood_radar.ops.device_voxelize import voxelize_item
    from opencood_radar.config.radar_schema import radar_columns
    from opencood_radar.utils.transforms import x1_to_x2

    vox = ego.get("processed_radar")
    if not vox:
        return np.zeros((0, 3), np.float32), np.zeros((0,), np.float32)
    cols = radar_columns()
    poses = np.asarray(ego["lidar_pose"], np.float64)
    xyz_l, vr_l = [], []
    for i, v in enumerate(vox):
        v = voxelize_item(v)  # points kept for the model (preprocess.args.voxelize_on: device) -> voxels
        f = _np(v["voxel_features"])
        n = _np(v["voxel_num_points"]).astype(int)
        keep = np.arange(f.shape[1])[None, :] < n[:, None]
        pts = f[keep]
        if not len(pts):
            continue
        xyz = pts[:, :3].astype(np.float64)
        if not proj_first:
            T = x1_to_x2(poses[i], poses[0])
            xyz = xyz @ T[:3, :3].T + T[:3, 3]
        xyz_l.append(xyz.astype(np.float32))
        vr_l.append(pts[:, cols["v_r"]].astype(np.float32))
    if not xyz_l:
        return np.zeros((0, 3), np.float32), np.zeros((0,), np.float32)
    return np.concatenate(xyz_l), np.concatenate(vr_l)


def _cav_positions(ego: dict) -> np.ndarray:
    from opencood_radar.utils.transforms import x1_to_x2

    poses = np.asarray(ego["lidar_pose"], np.float64)
    return np.asarray([x1_to_x2(p, poses[0])[:2, 3] for p in poses], np.float32)


def _layers(out: dict, names: Sequence[str], extent) -> Tuple[List[LayerMap], List[str]]:
    maps, missing = [], []
    for name in names:
        if name == "doppler" and "doppler_mask" in out:
            maps.append(LayerMap("doppler", _np(out["doppler_mask"])[0, 0], extent, "Oranges"))
        elif name == "fused_doppler" and "fused_doppler_mask" in out:
            maps.append(LayerMap("fused_doppler", _np(out["fused_doppler_mask"])[0, 0], extent, "Oranges"))
        elif name == "confidence" and "psm_single" in out:
            conf = torch.sigmoid(out["psm_single"].float()).amax(dim=1).amax(dim=0)
            maps.append(LayerMap("confidence", _np(conf), extent, "Purples"))
        elif name == "comm" and "comm_mask" in out:
            cm = _np(out["comm_mask"])
            maps.append(LayerMap("comm", cm[1:, 0].max(axis=0) if cm.shape[0] > 1 else np.zeros_like(cm[0, 0]),
                                 extent, "Greens"))
        else:
            missing.append(name)
    return maps, missing


class RunFrames:
    """A trained run folder over one split folder: ``view(i)`` gives the i-th frame's view."""

    def __init__(self, model_dir: str, split_dir: str, device="cpu", epoch: Optional[int] = None,
                 score_threshold: Optional[float] = None, layers: Sequence[str] = (), trust_config_code: bool = False):
        from opencood_radar.registry import build_dataset
        from opencood_radar.training.checkpoint import load_trained

        bad = [n for n in layers if n not in LAYERS]
        if bad:
            raise ValueError(f"--layers: unknown {bad}; known: {list(LAYERS)}")
        self.device = torch.device(device)
        self.hypes, self.model, self.epoch = load_trained(model_dir, self.device, epoch,
                                                          trust_config_code=trust_config_code)
        h = copy.deepcopy(self.hypes)
        h["validate_dir"] = h["test_dir"] = split_dir
        if score_threshold is not None:
            h["postprocess"]["target_args"]["score_threshold"] = float(score_threshold)
        self.dataset = build_dataset(h, visualize=True, train=False)
        self.name = str(self.hypes.get("name") or os.path.basename(os.path.normpath(model_dir)))
        self.layers = list(layers)
        self.proj_first = bool((h.get("fusion", {}).get("args") or {}).get("proj_first", True))
        self.comm_range = float((h.get("fusion", {}).get("args") or {}).get("comm_range", 70.0))
        self.extent = _extent(h)

    def __len__(self) -> int:
        return len(self.dataset)

    def frame_key(self, i: int) -> Tuple[str, str]:
        si, ti = self.dataset.samples[i]
        scen = self.dataset.scenarios[si]
        return scen.name, scen.timestamps[ti]

    def frames_of_scenario(self, scenario: str) -> List[int]:
        return [i for i in range(len(self)) if self.frame_key(i)[0] == scenario]

    @torch.no_grad()
    def view(self, i: int, title_prefix: str = "") -> FrameView:
        from opencood_radar.eval.runner import _post_process
        from opencood_radar.training.ddp import to_device

        sample = self.dataset[i]
        ego = sample["ego"]
        batch = to_device(self.dataset.collate_batch_test([sample]), self.device)
        out = self.model(batch["ego"])
        pred, score, gt = _post_process(self.dataset, batch, out)
        pred = _np(pred) if pred is not None else np.zeros((0, 8, 3), np.float32)
        score = _np(score) if score is not None else np.zeros((0,), np.float32)
        radar, vr = _radar_points(ego, self.proj_first)
        maps, missing = _layers(out, self.layers, self.extent)
        scen, ts = self.frame_key(i)
        notes = []
        if len(pred) == 0:
            notes.append("no predictions above the score threshold: GT only")
        if missing:
            notes.append(f"layers this model does not produce: {', '.join(missing)}")
        lidar = _np(ego.get("origin_lidar", np.zeros((0, 4), np.float32)))
        return FrameView(title=f"{title_prefix}{self.name} (epoch {self.epoch}) | {scen} / {ts}", extent=self.extent,
                         lidar=lidar[:, :3], radar=radar, radar_vr=vr, gt_corners=_np(gt), pred_corners=pred,
                         pred_scores=score, cav_xy=_cav_positions(ego), cav_ids=list(ego.get("cav_ids", [])),
                         comm_range=self.comm_range, layers=maps, note="\n".join(notes))


def resolve_frames(rf: RunFrames, frames: Optional[Sequence[int]], sequence: bool, max_frames: int) -> List[int]:
    """Frame indices to draw: ``frames`` as given (checked), or the first scenario's frames with ``sequence``,
    or the first ``max_frames``."""
    n = len(rf)
    if n == 0:
        raise ValueError("the split has no frames")
    if frames:
        bad = [i for i in frames if not 0 <= int(i) < n]
        if bad:
            raise ValueError(f"--frames: {bad} out of range; the split has {n} frames (0..{n - 1})")
        idx = [int(i) for i in frames]
    elif sequence:
        idx = rf.frames_of_scenario(rf.frame_key(0)[0])
    else:
        idx = list(range(n))
    return idx[:max_frames] if max_frames else idx


def summary(views: Dict[str, object]) -> str:
    return ", ".join(f"{k}: {v}" for k, v in views.items())
