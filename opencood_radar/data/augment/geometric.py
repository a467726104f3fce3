"""OpenCOOD's geometric ``data_augment`` entries, Doppler-consistent (docs/weather.md, "data_augment").

OpenCOOD's names and argument keys (registered in :data:`opencood_radar.data.augment.AUGMENTATIONS`):

- ``random_world_flip``  ``ALONG_AXIS_LIST: ['x', 'y']``: per listed axis, with probability 1/2, mirror the
  world across that axis (``'x'``: y -> -y, yaw -> -yaw; ``'y'``: x -> -x, yaw -> pi - yaw);
- ``random_world_rotation``  ``WORLD_ROT_ANGLE: a`` or ``[lo, hi]`` (radians): rotate the world about the ego's
  z axis by an angle drawn uniformly (a scalar ``a`` means ``[-a, a]``);
- ``random_world_scaling``  ``WORLD_SCALE_RANGE: [lo, hi]``: scale the world about the ego by ``s`` drawn
  uniformly; for radar, time is scaled with space (see below);

How a world transform G (3x3 about the ego origin) is applied to a cooperative sample, so that everything stays
consistent with every CAV's pose: each CAV's data is transformed by G *about its own origin, in its own frame*
and its pose to the ego is conjugated, ``T'_{j->ego} = G T_{j->ego} G^-1`` (the ego's is the identity, so its
pose is unchanged). Then ``T'_j (G p) = G (T_j p)``: every CAV's points land where the world transform puts them,
and each sensor's origin stays at its own origin, so every line of sight u becomes G u. This is also the only
way to mirror a collaborator: a reflection is not a pose, but G T G^-1 is a proper rigid transform.

Radar (features ``x y z v_rel v_r v_rx v_ry dt``, :data:`~opencood_radar.data.doppler.RADAR_FEATURES`):

- flip / rotation (G orthogonal, acting on x-y only): positions -> G p; the radial speeds v_rel and v_r are
  scalars along the line of sight and are unchanged (all velocities and u turn with G, so v . u is invariant:
  Eq. (1) holds with v_ego -> G v_ego); (v_rx, v_ry) = u_xy v_r -> G (v_rx, v_ry) (Eq. 3); history points,
  already moved by Eq. (2) p + v_r dt u, move to G p + v_r dt (G u), i.e. Eq. (2) of the transformed scans.
- scaling by s: positions -> s p. Keeping time fixed would scale every speed by s, and the dynamic threshold
  ``|v_r| > eps`` (a fixed m/s value) would then flip points with eps / s < |v_r| <= eps: the Doppler mask of the
  scaled sample would not be the scaled mask. Scaling time with space (dt -> s dt) keeps every speed and the
  mask unchanged and keeps Eq. (1)-(2) exact: s p + v_r (s dt) u = s (p + v_r dt u). So ``dt`` is multiplied by
  s and speeds are kept (tested, with the fixed-time alternative shown to break the mask).

Cameras: rotation -> extrinsic G E, images unchanged; scaling -> extrinsic translation times s, depth maps
times s, images unchanged (a pinhole image is invariant when the world and the camera scale together); flip ->
extrinsic G E S with S = diag(-1, 1, 1) in the optical frame (so it stays a proper rotation), images and depth maps
mirrored left-right and the principal point cx -> W - cx (exact for the floor-pixel convention).
"""
from __future__ import annotations

import math
from typing import Callable, Dict, Optional

import numpy as np

from opencood_radar.errors import ConfigError
from opencood_radar.utils.transforms import x_to_world


def radar_cols() -> Dict[str, int]:
    """Column indices of the radar features by name (the schema's, read at call time)."""
    from opencood_radar.config.radar_schema import radar_columns
    c = radar_columns()
    return {n: c[n] for n in ("x", "y", "z", "v_rel", "v_r", "v_rx", "v_ry", "dt")}



# ------------------------------------------------------------------------------------------------ poses
def pose_from_matrix(m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`~opencood_radar.utils.transforms.x_to_world`: 4x4 sensor->world ->
    ``[x, y, z, roll, yaw, pitch]`` (m, deg), CARLA's angle convention."""
    m = np.asarray(m, np.float64)
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, m[2, 0]))))
    roll = math.degrees(math.atan2(-m[2, 1], m[2, 2]))
    yaw = math.degrees(math.atan2(m[1, 0], m[0, 0]))
    return np.array([m[0, 3], m[1, 3], m[2, 3], roll, yaw, pitch], np.float64)


def _h(G: np.ndarray) -> np.ndarray:
    H = np.eye(4)
    H[:3, :3] = G
    return H


def conjugate_pose(pose, ego_pose, G: np.ndarray) -> np.ndarray:
    """New world pose of a CAV whose data is transformed by G about its own origin, so that its transform to the
    ego becomes ``G T G^-1`` (T = its transform to the ego at ``ego_pose``, which is kept)."""
    W_ego = x_to_world(ego_pose)
    T = np.linalg.inv(W_ego) @ x_to_world(pose)
    Hg = _h(G)
    return pose_from_matrix(W_ego @ Hg @ T @ np.linalg.inv(Hg))


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


# ------------------------------------------------------------------------------------------------ the transform
def transform_radar(feats: np.ndarray, G: np.ndarray, time_scale: float = 1.0) -> np.ndarray:
    """Radar features under the world transform ``G`` (3x3: an x-y rotation / mirror, or s I with
    ``time_scale = s``): positions G p, (v_rx, v_ry) turned with the x-y block of G normalised to a rotation /
    mirror, v_rel and v_r unchanged, dt times ``time_scale`` (see the module docstring)."""
    f = np.array(feats, dtype=np.float32, copy=True)
    if f.shape[0] == 0:
        return f
    c = radar_cols()
    G = np.asarray(G, np.float64)
    xyz = [c["x"], c["y"], c["z"]]
    f[:, xyz] = (f[:, xyz].astype(np.float64) @ G.T).astype(np.float32)
    scale = float(np.sqrt(abs(np.linalg.det(G[:2, :2]))))
    Q = G[:2, :2] / scale                      # the orthogonal part: lines of sight turn with it
    v = f[:, [c["v_rx"], c["v_ry"]]].astype(np.float64) @ Q.T
    f[:, c["v_rx"]], f[:, c["v_ry"]] = v[:, 0], v[:, 1]
    f[:, c["dt"]] = f[:, c["dt"]] * np.float32(time_scale)
    return f


def transform_boxes(boxes: np.ndarray, mask: np.ndarray, G: np.ndarray, yaw_fn: Callable, size_scale: float = 1.0):
    """GT boxes ``x y z h w l yaw`` (hwl order): centres -> G c, sizes times ``size_scale``, yaw -> yaw_fn(yaw)."""
    b = np.array(boxes, dtype=np.float32, copy=True)
    keep = np.asarray(mask) > 0
    if keep.any():
        c = b[keep, :3].astype(np.float64) @ np.asarray(G, np.float64).T
        b[keep, :3] = c
        b[keep, 3:6] *= np.float32(size_scale)
        b[keep, 6] = _wrap(yaw_fn(b[keep, 6].astype(np.float64)))
    return b


def transform_camera(cam: Optional[dict], G: np.ndarray, kind: str, scale: float = 1.0,
                     mirror: bool = False) -> Optional[dict]:
    """Camera dict (``imgs`` (n, 3, H, W), ``intrins`` (n, 3, 3), ``extrinsics`` (n, 4, 4) optical -> LiDAR,
    ``depth_map`` (n, 1, H, W)) under the world transform (see the module docstring)."""
    if cam is None:
        return None
    out = dict(cam)
    E = np.asarray(cam["extrinsics"], np.float64)
    if kind == "scale":
        E2 = E.copy()
        E2[:, :3, 3] *= scale
        out["extrinsics"] = E2.astype(np.float32)
        out["depth_map"] = (np.asarray(cam["depth_map"]) * np.float32(scale)).astype(np.float32)
        return out
    Hg = _h(G)
    E2 = Hg[None] @ E
    if mirror:
        S = np.diag([-1.0, 1.0, 1.0, 1.0])
        E2 = E2 @ S
        W = np.asarray(cam["imgs"]).shape[-1]
        K = np.array(cam["intrins"], np.float64, copy=True)
        K[:, 0, 2] = W - K[:, 0, 2]
        out["intrins"] = K.astype(np.float32)
        out["imgs"] = np.ascontiguousarray(np.asarray(cam["imgs"])[..., ::-1])
        out["depth_map"] = np.ascontiguousarray(np.asarray(cam["depth_map"])[..., ::-1])
    out["extrinsics"] = E2.astype(np.float32)
    return out


def apply_world_transform(sample: dict, G: np.ndarray, yaw_fn: Callable, *, kind: str = "orthogonal",
                          scale: float = 1.0, mirror: bool = False) -> dict:
    """Apply the world transform ``G`` (about the ego origin) to a dataset sample in place (module docstring):
    every CAV's LiDAR / radar / cameras by G in its own frame, its pose conjugated, the GT boxes by G."""
    G = np.asarray(G, np.float64)
    time_scale = scale if kind == "scale" else 1.0
    ego_pose = np.asarray(sample["ego_pose"], np.float64)
    for e in sample["cavs"]:
        for key in ("lidar", "reference_lidar"):  # the clean reference moves with the LiDAR it pairs with
            if e.get(key) is not None:
                lid = np.array(e[key], dtype=np.float32, copy=True)
                lid[:, :3] = (lid[:, :3].astype(np.float64) @ G.T).astype(np.float32)
                e[key] = lid
        if e.get("radar") is not None:
            e["radar"] = transform_radar(e["radar"], G, time_scale)
        if e.get("camera") is not None:
            e["camera"] = transform_camera(e["camera"], G, "scale" if kind == "scale" else "orthogonal",
                                           scale, mirror)
        if e.get("is_ego"):
            continue
        e["lidar_pose"] = conjugate_pose(e["lidar_pose"], ego_pose, G)
    sample["object_bbx_center"] = transform_boxes(sample["object_bbx_center"], sample["object_bbx_mask"], G,
                                                  yaw_fn, scale if kind == "scale" else 1.0)
    sample.setdefault("augmentations", []).append({"kind": kind, "G": G.tolist()})
    return sample


# ------------------------------------------------------------------------------------------------ OpenCOOD names
def _range(cfg: dict, key: str, name: str, symmetric: bool) -> tuple:
    v = cfg.get(key)
    if isinstance(v, (int, float)) and not isinstance(v, bool) and symmetric:
        return -abs(float(v)), abs(float(v))
    if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                          for x in v) and float(v[0]) <= float(v[1]):
        return float(v[0]), float(v[1])
    raise ConfigError(f"data_augment[{name}].{key}: expected {'a number or ' if symmetric else ''}[lo, hi] with lo <= hi, "
                      f"got {v!r}")


def random_world_flip(sample: dict, rng: np.random.Generator, cfg: dict, ctx: Optional[dict] = None) -> dict:
    """OpenCOOD's ``random_world_flip``: per axis in ``ALONG_AXIS_LIST`` ('x' and / or 'y'), mirror with p = 1/2
    (one draw per listed axis, in order)."""
    for axis in cfg.get("ALONG_AXIS_LIST", ["x"]):
        if rng.random() >= 0.5:
            continue
        if axis == "x":     # mirror across the x axis: y -> -y
            apply_world_transform(sample, np.diag([1.0, -1.0, 1.0]), lambda yaw: -yaw, mirror=True)
        else:               # mirror across the y axis: x -> -x
            apply_world_transform(sample, np.diag([-1.0, 1.0, 1.0]), lambda yaw: np.pi - yaw, mirror=True)
    return sample


def random_world_rotation(sample: dict, rng: np.random.Generator, cfg: dict, ctx: Optional[dict] = None) -> dict:
    """OpenCOOD's ``random_world_rotation``: about the ego z axis by U(WORLD_ROT_ANGLE) radians."""
    lo, hi = _range(cfg, "WORLD_ROT_ANGLE", "random_world_rotation", symmetric=True)
    a = float(rng.uniform(lo, hi))
    c, s = math.cos(a), math.sin(a)
    return apply_world_transform(sample, np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), lambda yaw: yaw + a)


def random_world_scaling(sample: dict, rng: np.random.Generator, cfg: dict, ctx: Optional[dict] = None) -> dict:
    """OpenCOOD's ``random_world_scaling``: positions and box sizes times s ~ U(WORLD_SCALE_RANGE); radar ``dt``
    times s, speeds unchanged (module docstring: the only choice that keeps the Doppler mask)."""
    lo, hi = _range(cfg, "WORLD_SCALE_RANGE", "random_world_scaling", symmetric=False)
    if not lo > 0:
        raise ConfigError(f"data_augment[random_world_scaling].WORLD_SCALE_RANGE: expected positive factors, got {[lo, hi]}")
    s = float(rng.uniform(lo, hi))
    return apply_world_transform(sample, np.eye(3) * s, lambda yaw: yaw, kind="scale", scale=s)


def drop_boxes_outside(sample: dict, gt_range) -> dict:
    """After a geometric augmentation, keep the GT boxes with all 8 corners inside ``gt_range`` (the rule the
    dataset applies when it projects the GT), compacted to the front like the dataset's arrays."""
    from opencood_radar.ops.boxes import boxes_to_corners_3d
    bbx, mask, ids = sample["object_bbx_center"], sample["object_bbx_mask"], list(sample["object_ids"])
    n = int((np.asarray(mask) > 0).sum())
    if n == 0:
        return sample
    r = np.asarray(gt_range, np.float64)
    corners = boxes_to_corners_3d(np.asarray(bbx[:n], np.float64), "hwl")
    keep = np.all((corners >= r[:3]) & (corners <= r[3:6]), axis=(1, 2))
    if keep.all():
        return sample
    new_b = np.zeros_like(bbx)
    new_m = np.zeros_like(mask)
    k = int(keep.sum())
    new_b[:k] = bbx[:n][keep]
    new_m[:k] = 1.0
    sample["object_bbx_center"], sample["object_bbx_mask"] = new_b, new_m
    sample["object_ids"] = [i for i, kk in zip(ids[:n], keep) if kk]
    return sample


def _check_rotation(cfg: dict) -> None:
    _range(cfg, "WORLD_ROT_ANGLE", "random_world_rotation", True)


def _check_scaling(cfg: dict) -> None:
    lo, _ = _range(cfg, "WORLD_SCALE_RANGE", "random_world_scaling", False)
    if not lo > 0:
        raise ConfigError(f"data_augment[random_world_scaling].WORLD_SCALE_RANGE: expected positive "
                          f"factors, got {cfg['WORLD_SCALE_RANGE']}")


# allowed argument keys (``arg_keys``) and the check run when the list is built (``check``) of each entry
random_world_flip.arg_keys = ("ALONG_AXIS_LIST",)
random_world_rotation.arg_keys = ("WORLD_ROT_ANGLE",)
random_world_rotation.check = _check_rotation
random_world_scaling.arg_keys = ("WORLD_SCALE_RANGE",)
random_world_scaling.check = _check_scaling
