"""Doppler processing of 4D-radar returns: Eq. (1)-(4) of the paper, as pure functions.

Paper: "4D Radar Meets LiDAR and Camera: Cooperative Perception under Adverse Weather" (CVPR 2026),
Sec. "Radar Aggregation with Historical Frames" (Eq. 1-2) and "Velocity-Conditioned PillarVFE" (Eq. 3-4).

Conventions (docs/design.md): ``v_rel`` (m/s) = (v_target - v_sensor) . u, u = unit vector from the radar
origin to the point, positive = receding. All vectors of one call are in one frame (the CAV's LiDAR frame
of the scan's timestamp unless said otherwise). Functions accept numpy arrays or torch tensors and return
the same kind (estimators return numpy).
"""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

try:  # torch is a core dependency, but keep numpy-only use cheap
    import torch
except Exception:  # pragma: no cover
    torch = None

#: Radar point feature layout produced by :func:`radar_point_features` (design.md, batch dict). The order
#: lives in :mod:`opencood_radar.config.radar_schema`; code reads indices through ``schema.radar_columns()``.
from opencood_radar.config.radar_schema import RADAR_FEATURES, radar_columns, scan_columns  # noqa: E402,F401

RADAR_FEATURE_DIM = len(RADAR_FEATURES)


def _is_torch(x) -> bool:
    return torch is not None and isinstance(x, torch.Tensor)


def _as_like(value, ref):
    """Convert ``value`` (array-like) to the array kind/dtype/device of ``ref``."""
    if _is_torch(ref):
        if _is_torch(value):
            return value.to(dtype=ref.dtype, device=ref.device)
        return torch.as_tensor(np.asarray(value), dtype=ref.dtype, device=ref.device)
    if _is_torch(value):
        value = value.detach().cpu().numpy()
    ref_dtype = ref.dtype if np.issubdtype(np.asarray(ref).dtype, np.floating) else np.float64
    return np.asarray(value, dtype=ref_dtype)


def line_of_sight(xyz, origin=(0.0, 0.0, 0.0)):
    """Unit vectors u (N, 3) from the sensor origin (3,) or per-point origins (N, 3) to the points (N, 3).

    A point at the origin gets u = 0 (its Doppler carries no direction).
    """
    if not _is_torch(xyz):
        xyz = np.asarray(xyz, dtype=np.float64 if np.asarray(xyz).dtype == np.float64 else np.float32)
    o = _as_like(origin, xyz)
    d = xyz[..., :3] - o
    if _is_torch(d):
        n = torch.linalg.norm(d, dim=-1, keepdim=True)
        return torch.where(n > 1e-9, d / n.clamp_min(1e-9), torch.zeros_like(d))
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    n = np.sqrt(dx * dx + dy * dy + dz * dz)[..., None]  # np.linalg.norm's sum, in its order, without its copies
    out = d / np.maximum(n, 1e-9)  # the values np.where(n > 1e-9, d / max(n, 1e-9), 0) gives, without its copies
    out[~(n[..., 0] > 1e-9)] = 0.0  # NaN norms too, like the np.where form
    return out.astype(d.dtype, copy=False)


def compensate_doppler(xyz, v_rel, v_ego, origin=(0.0, 0.0, 0.0), u=None):
    """Eq. (1): ego-compensated radial velocity ``v_r = v_rel + v_ego . u``.

    Args:
        xyz: (N, 3) point positions (m), in the same frame as ``v_ego`` and ``origin``.
        v_rel: (N,) relative radial (Doppler) velocity (m/s), positive receding.
        v_ego: (3,) ego (sensor) velocity (m/s) in that frame.
        origin: (3,) sensor origin or (N, 3) per-point origins (m); u = unit vector origin -> point.
        u: the :func:`line_of_sight` of ``(xyz, origin)`` when the caller has it already (the same values; the
            dataset needs ``u`` itself too), else None (computed here).
    Returns:
        (N,) absolute radial velocity of each point along the line of sight (m/s); ~0 for static points.
    """
    if u is None:
        u = line_of_sight(xyz, origin)
    v = _as_like(v_ego, u)
    v_rel = _as_like(v_rel, u).reshape(-1) if u.ndim == 2 else _as_like(v_rel, u)
    return v_rel + (u * v).sum(-1)


def dynamic_mask(v_r, eps: float = 0.5):
    """Paper, after Eq. (1): a point is dynamic if ``|v_r| > eps`` (``radar.dynamic_eps``, m/s)."""
    return (v_r.abs() if _is_torch(v_r) else np.abs(v_r)) > eps


def compensate_history_points(xyz, v_r, u, dt, dynamic):
    """Eq. (2): move dynamic history points along the line of sight, ``p' = p + v_r * dt * u``.

    Static points are returned unchanged (paper: "static points from historical frames remain unchanged").

    Args:
        xyz: (N, 3) history points (m) in the history frame's LiDAR frame.
        v_r: (N,) Eq. (1) radial velocity (m/s).
        u: (N, 3) unit line-of-sight vectors (history frame).
        dt: time gap (s) between the history frame and the current frame (scalar or (N,)).
        dynamic: (N,) bool, :func:`dynamic_mask`.
    Returns:
        (N, 3) compensated positions, still in the history frame (transform them afterwards).
    """
    if _is_torch(xyz):
        dt_t = torch.as_tensor(dt, dtype=xyz.dtype, device=xyz.device)
        shift = (v_r * dt_t * dynamic.to(xyz.dtype)).unsqueeze(-1) * u
        return xyz[..., :3] + shift
    shift = (np.asarray(v_r) * np.asarray(dt) * np.asarray(dynamic, dtype=np.float64))[..., None] * np.asarray(u)
    return (np.asarray(xyz)[..., :3] + shift).astype(np.asarray(xyz).dtype)


def velocity_components(v_r, u):
    """Cartesian ground-plane components ``(v_rx, v_ry) = (u_x, u_y) * v_r`` -> (N, 2) (paper, Sec.
    "Velocity-Conditioned PillarVFE", the definition entering Eq. (3))."""
    if _is_torch(u):
        return u[..., :2] * v_r.unsqueeze(-1)
    return np.asarray(u)[..., :2] * np.asarray(v_r)[..., None]


def radar_point_features(xyz, v_rel, v_r, v_rxy, dt):
    """Eq. (3) ``v = (v_rel, v_r, v_rx, v_ry)`` and Eq. (4) ``f = (x, y, z, v)``, plus the time-lag channel ``dt``.

    Returns (N, len(RADAR_FEATURES)) with each quantity at its column of :data:`RADAR_FEATURES`
    (``schema.radar_columns()``). The normalisation of ``v`` mentioned after Eq. (3) is done in the model's
    VFE, not here (raw m/s / s are kept in the data).
    """
    cols = radar_columns()
    if _is_torch(xyz):
        n = xyz.shape[0]
        dtc = torch.as_tensor(dt, dtype=xyz.dtype, device=xyz.device).expand(n) if not _is_torch(dt) or dt.dim() == 0 \
            else dt.to(xyz.dtype)
        v_rxy = v_rxy.reshape(n, 2)
        return cols.assemble_torch(xyz, x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], v_rel=v_rel.reshape(n), v_r=v_r.reshape(n),
                                   v_rx=v_rxy[:, 0], v_ry=v_rxy[:, 1], dt=dtc.reshape(n))
    xyz = np.asarray(xyz)
    n = xyz.shape[0]
    v_rxy = np.asarray(v_rxy).reshape(n, 2)
    return cols.assemble(n, np.float32, x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], v_rel=np.asarray(v_rel).reshape(n),
                         v_r=np.asarray(v_r).reshape(n), v_rx=v_rxy[:, 0], v_ry=v_rxy[:, 1],
                         dt=np.asarray(dt, dtype=np.float64))


# ---------------------------------------------------------------------------------------------
# Ego velocity
# ---------------------------------------------------------------------------------------------
def ego_velocity_from_poses(pose_cur, pose_prev=None, pose_next=None, dt: float = 0.1) -> np.ndarray:
    """Ego (LiDAR) velocity (m/s) expressed in the *current* LiDAR frame, from consecutive poses.

    Uses the central difference ``(p_next - p_prev) / (2 dt)`` when both neighbours exist, else the
    one-sided difference (translation only, no rotation, no lever arm: the dataset uses
    :func:`ego_motion_from_poses`, kept for callers of the old API); poses are ``[x, y, z, roll, yaw, pitch]`` (m, deg, world). Returns None when
    neither neighbour is given (use :func:`ego_velocity_from_speed`).
    """
    from opencood_radar.utils.transforms import x_to_world

    p_cur = np.asarray(pose_cur, np.float64)[:3]
    if pose_prev is not None and pose_next is not None:
        v_world = (np.asarray(pose_next, np.float64)[:3] - np.asarray(pose_prev, np.float64)[:3]) / (2.0 * dt)
    elif pose_next is not None:
        v_world = (np.asarray(pose_next, np.float64)[:3] - p_cur) / dt
    elif pose_prev is not None:
        v_world = (p_cur - np.asarray(pose_prev, np.float64)[:3]) / dt
    else:
        return None
    R = x_to_world(pose_cur)[:3, :3]
    return R.T @ v_world


def rotation_vector(R) -> np.ndarray:
    """Rotation vector (axis * angle, rad) of a 3x3 rotation matrix (the SO(3) logarithm); stable near 0 and pi."""
    R = np.asarray(R, np.float64)
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(c))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return 0.5 * w
    if np.pi - theta < 1e-4:  # near pi: axis from the symmetric part
        A = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(A), 0.0, None))
        k = int(np.argmax(axis))
        axis = A[k] / max(axis[k], 1e-12)
        axis /= np.linalg.norm(axis)
        if w @ axis < 0:
            axis = -axis
        return theta * axis
    return theta / (2.0 * np.sin(theta)) * w


def _skew(w) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def twist_between_transforms(T_from, T_to, dt: float) -> Tuple[np.ndarray, np.ndarray]:
    """Constant body twist ``(v, w)`` carrying the 4x4 frame ``T_from`` (frame -> world) to ``T_to`` in ``dt``
    seconds: the SE(3) logarithm of ``T_from^-1 T_to`` divided by ``dt``. ``v`` is the linear velocity of the
    frame's origin and ``w`` the angular velocity, both in the moving frame (the same at every instant of a
    constant-twist motion, so they are the velocity *at* ``T_to`` for a backward difference). Exact for
    motion at constant speed and yaw rate (a vehicle on an arc); for straight motion
    ``v = R^T (p_to - p_from) / dt``, ``w = 0``. This gives the ``v_ego`` that Eq. (1) needs from poses."""
    if not dt > 0:
        raise ValueError(f"twist_between_transforms: dt must be > 0, got {dt}")
    T = np.linalg.inv(np.asarray(T_from, np.float64)) @ np.asarray(T_to, np.float64)
    phi = rotation_vector(T[:3, :3])
    theta = float(np.linalg.norm(phi))
    t = T[:3, 3]
    if theta < 1e-9:
        rho = t
    else:
        K = _skew(phi)
        # V^-1 of the SE(3) exponential: I - K/2 + (1 - theta sin / (2 (1 - cos))) K^2 / theta^2
        Vinv = np.eye(3) - 0.5 * K + (1.0 - theta * np.sin(theta) / (2.0 * (1.0 - np.cos(theta)))) / theta ** 2 * (K @ K)
        rho = Vinv @ t
    return rho / dt, phi / dt


def twist_between_poses(pose_from, pose_to, dt: float) -> Tuple[np.ndarray, np.ndarray]:
    """:func:`twist_between_transforms` for poses ``[x, y, z, roll, yaw, pitch]`` (m, deg, world)."""
    from opencood_radar.utils.transforms import x_to_world

    if not dt > 0:
        raise ValueError(f"twist_between_poses: dt must be > 0, got {dt}")
    return twist_between_transforms(x_to_world(pose_from), x_to_world(pose_to), dt)


def ego_motion_from_poses(pose_cur, pose_prev=None, pose_next=None, dt: float = 0.1, mode: str = "backward",
                          dt_next: Optional[float] = None) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """Ego (LiDAR) linear and angular velocity ``(v, w)`` in the *current* LiDAR frame from neighbouring poses.

    ``mode``:
      * ``backward`` (causal, the default of the dataset): the twist from the previous to the current pose
        (:func:`twist_between_poses`); only poses a vehicle has at the time of the scan are used.
      * ``central`` (offline only: reads the *next* frame): the twist from the previous to the next pose over
        ``2 dt`` (a constant twist is the same in the moving frame at every instant); one-sided at the ends.
    ``dt`` is the time from the previous pose (or to the next one when there is no previous), ``dt_next`` the
    time to the next pose (default ``dt``): the frames' own timestamps, so a dropped frame gives the true speed.
    Returns None when the needed neighbour is missing (``backward`` without a previous pose, ``central``
    with neither neighbour): the caller falls back to the recorded speed.
    """
    dt_next = dt if dt_next is None else dt_next
    if mode == "backward":
        if pose_prev is None:
            return None
        return twist_between_poses(pose_prev, pose_cur, dt)
    if mode != "central":
        raise ValueError(f"ego_motion_from_poses: mode must be 'backward' or 'central', got {mode!r}")
    # a constant body twist has the same (v, w) in the moving frame at every instant, so the twist over
    # [prev, next] is already expressed in the current frame
    if pose_prev is not None and pose_next is not None:
        return twist_between_poses(pose_prev, pose_next, dt + dt_next)
    if pose_prev is not None:
        return twist_between_poses(pose_prev, pose_cur, dt)
    if pose_next is not None:
        return twist_between_poses(pose_cur, pose_next, dt_next)
    return None


def sensor_velocity(v_ego, omega, mount) -> np.ndarray:
    """Velocity of a sensor rigidly mounted at ``mount``: ``v_s = v + w x r_s`` (rigid-body lever arm).

    This is the sensor velocity that Eq. (1) needs for each radar (``v_ego`` of Eq. (1) is the velocity of the
    radar, not of the LiDAR): ``v_ego`` (3,) is the velocity of the reference origin (LiDAR or ego frame),
    ``omega`` the angular velocity (3,) or a yaw rate (scalar, rad/s, about z), ``mount`` (3,) or (N, 3) the
    sensor position(s) relative to that origin, all in one frame. Returns (3,) or (N, 3) m/s.
    """
    w = np.asarray(omega, np.float64)
    if w.ndim == 0:
        w = np.array([0.0, 0.0, float(w)])
    return np.asarray(v_ego, np.float64) + np.cross(w, np.asarray(mount, np.float64))


def ego_velocity_from_speed(ego_speed_kmh: float, vehicle_pose, lidar_pose) -> np.ndarray:
    """Fallback: speed (km/h) along the vehicle's heading (yaw of ``vehicle_pose``), in the LiDAR frame."""
    from opencood_radar.utils.transforms import x_to_world

    yaw = np.radians(float(vehicle_pose[4]))
    v_world = float(ego_speed_kmh) / 3.6 * np.array([np.cos(yaw), np.sin(yaw), 0.0])
    return x_to_world(lidar_pose)[:3, :3].T @ v_world


def _np(x) -> np.ndarray:
    if _is_torch(x):
        return x.detach().cpu().double().numpy()
    return np.asarray(x, dtype=np.float64)


def estimate_ego_velocity_robust(xyz, v_rel, origin=(0.0, 0.0, 0.0), *, inlier_threshold: float = 0.3,
                                 iterations: int = 60, irls_iterations: int = 8, seed: int = 0,
                                 min_points: int = 3) -> Tuple[np.ndarray, float, float]:
    """Robust fit of ``v_rel = -v_ego . u`` over static returns (beyond the paper; for data without odometry).

    RANSAC over 3-point minimal sets (deterministic, ``seed``) picks the largest consensus of points with
    residual < ``inlier_threshold`` (m/s); the result is refined by IRLS with Tukey bisquare weights
    (scale 4.685 * MAD). Moving targets are the outliers.

    Returns:
        (v_ego (3,) m/s in the frame of ``xyz``, inlier ratio in [0, 1], RMS residual of the inliers m/s).
        With fewer than ``min_points`` valid points: (zeros, 0.0, inf).
    """
    p = _np(xyz).reshape(-1, 3)
    v = _np(v_rel).reshape(-1)
    o = _np(origin)
    d = p - o
    r = np.linalg.norm(d, axis=1)
    ok = (r > 1e-6) & np.isfinite(v) & np.isfinite(r)
    U = d[ok] / r[ok, None]
    y = -v[ok]
    n = U.shape[0]
    if n < min_points:
        return np.zeros(3), 0.0, float("inf")
    rng = np.random.default_rng(seed)
    best_in, best_cnt = None, -1
    lam = 1e-6

    def solve(A, b, w=None):
        if w is not None:
            A = A * w[:, None]
            b = b * w
        return np.linalg.solve(A.T @ A + lam * np.eye(3), A.T @ b)

    for _ in range(iterations):
        idx = rng.choice(n, size=3, replace=False) if n > 3 else np.arange(n)
        A = U[idx]
        if abs(np.linalg.det(A.T @ A)) < 1e-9:
            continue
        ve = solve(A, y[idx])
        inl = np.abs(U @ ve - y) < inlier_threshold
        c = int(inl.sum())
        if c > best_cnt:
            best_cnt, best_in = c, inl
    if best_in is None or best_cnt < 3:
        best_in = np.ones(n, bool)
    ve = solve(U[best_in], y[best_in])
    for _ in range(irls_iterations):
        res = U @ ve - y
        mad = np.median(np.abs(res[best_in] - np.median(res[best_in]))) + 1e-6
        c = 4.685 * 1.4826 * mad
        t = np.clip(res / c, -1, 1)
        w = (1 - t ** 2) ** 2
        if w.sum() < 3:
            break
        ve = solve(U, y, np.sqrt(w))
    res = U @ ve - y
    inl = np.abs(res) < inlier_threshold
    ratio = float(inl.mean())
    rms = float(np.sqrt(np.mean(res[inl] ** 2))) if inl.any() else float("inf")
    return ve, ratio, rms


def estimate_ego_velocity(xyz, v_rel, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Ego velocity (3,) m/s from one radar scan: robust fit of ``v_rel = -v_ego . u`` (see
    :func:`estimate_ego_velocity_robust`, which also returns the inlier ratio and residual)."""
    return estimate_ego_velocity_robust(xyz, v_rel, origin)[0]


# ---------------------------------------------------------------------------------------------
# History aggregation (Eq. 1 -> Eq. 2 -> transform -> Eq. 3-4)
# ---------------------------------------------------------------------------------------------
def radar_frame_features(points: np.ndarray, origins: np.ndarray, v_ego: np.ndarray, dt: float,
                         T_to_target: Optional[np.ndarray] = None, dynamic_eps: float = 0.5,
                         compensate: bool = True) -> np.ndarray:
    """One radar scan -> (N, 8) :data:`RADAR_FEATURES` in the target frame.

    Steps: Eq. (1) ``v_r`` in the scan's own LiDAR frame; for history scans (``dt > 0``) Eq. (2) moves the
    dynamic points by ``v_r dt u`` (skipped if ``compensate`` is False); then the 4x4 ``T_to_target``
    (scan LiDAR frame -> target frame, e.g. the current frame or, with proj_first, the ego frame) moves
    xyz and rotates the line-of-sight velocity ``v_r u`` (so (v_rx, v_ry) are expressed in the target
    frame, Eq. (3)); the last channel is the time lag ``dt`` (s).

    Args: points (N, 4) [x, y, z, v_rel]; origins (N, 3); v_ego (3,) in the scan's LiDAR frame.
    """
    sc = scan_columns()
    points = np.asarray(points, np.float64).reshape(-1, sc.dim)
    n = points.shape[0]
    if n == 0:
        return np.zeros((0, RADAR_FEATURE_DIM), np.float32)
    xyz, v_rel = points[:, sc.xyz], points[:, sc["v_rel"]]
    origins = np.asarray(origins, np.float64).reshape(n, 3)
    u = line_of_sight(xyz, origins)
    v_r = compensate_doppler(xyz, v_rel, np.asarray(v_ego, np.float64), origins)
    return aggregate_scan_features(xyz, v_rel, v_r, u, dt, T_to_target, dynamic_eps, compensate)


def aggregate_scan_features(xyz, v_rel, v_r, u, dt: float, T_to_target=None, dynamic_eps: float = 0.5,
                            compensate: bool = True) -> np.ndarray:
    """The part of :func:`radar_frame_features` after Eq. (1), for a scan whose ``v_r`` (Eq. 1) and line of
    sight ``u`` are already known (they do not depend on the time lag, so the dataset caches them):
    Eq. (2) for ``dt > 0``, the rigid transform, then Eq. (3)-(4). Returns (N, 8) float32."""
    xyz = np.asarray(xyz, np.float64)
    if xyz.shape[0] == 0:
        return np.zeros((0, RADAR_FEATURE_DIM), np.float32)
    if dt > 0 and compensate:
        xyz = compensate_history_points(xyz, v_r, u, dt, dynamic_mask(v_r, dynamic_eps))
    if T_to_target is not None:
        T = np.asarray(T_to_target, np.float64)
        xyz = xyz @ T[:3, :3].T + T[:3, 3]
        u = np.asarray(u) @ T[:3, :3].T
    return radar_point_features(xyz, v_rel, v_r, velocity_components(v_r, u), float(dt))


def rotate_radar_features(feats: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (N, 8) radar features: move xyz, rotate (v_rx, v_ry) with the same
    rotation (about z; the vertical line-of-sight component is not stored, so roll/pitch of ``T`` are
    applied only to the planar part)."""
    f = np.array(feats, dtype=np.float32, copy=True)
    if f.shape[0] == 0:
        return f
    c = radar_columns()
    T = np.asarray(T, np.float64)
    ixyz, ivx, ivy = c.xyz, c["v_rx"], c["v_ry"]
    f[:, ixyz] = (f[:, ixyz].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    v = np.stack([f[:, ivx], f[:, ivy], np.zeros(f.shape[0], np.float32)], axis=1).astype(np.float64)
    v = v @ T[:3, :3].T
    f[:, ivx], f[:, ivy] = v[:, 0], v[:, 1]
    return f
