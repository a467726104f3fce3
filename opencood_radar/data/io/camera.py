"""Camera images and calibration of OPV2V-style frames (``<ts>_camera{i}.png`` + the ``camera{i}`` yaml section).

Frames: the ``camera{i}.extrinsic`` of a frame yaml is about the camera *body* (x forward, y left, z up);
the models want the *optical* frame (x right, y down, z forward): :func:`optical_to_lidar` composes both.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np

from opencood_radar.data.io.files import require_regular
from opencood_radar.data.io.issues import DataIssues
from opencood_radar.errors import CorruptFileError, DataError
from opencood_radar.utils.transforms import x1_to_x2

# optical (x right, y down, z forward) from camera body (x forward, y left, z up): p_opt = R @ p_body
R_OPT_FROM_BODY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def read_camera_image(path: str, final_dim: Optional[Sequence[int]], mean: np.ndarray, std: np.ndarray
                      ) -> Tuple[np.ndarray, Tuple[int, int], Tuple[int, int]]:
    """One RGB image -> ``(chw float32 normalised, (W0, H0) on disk, (Hi, Wi) returned)``, resized
    (bilinear) to ``final_dim`` ``[Hi, Wi]`` when given. Missing -> FileNotFoundError, unreadable -> ValueError."""
    from PIL import Image

    try:
        require_regular(path, "camera image")  # a FIFO would block, a directory is no image
        im = Image.open(path).convert("RGB")
    except CorruptFileError:
        raise
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: camera image not found (modality.camera is true)")
    except Exception as exc:
        raise ValueError(f"{path}: cannot read camera image ({type(exc).__name__}: {exc})") from exc
    W0, H0 = im.size
    Hi, Wi = final_dim if final_dim is not None else (H0, W0)
    if (Hi, Wi) != (H0, W0):
        im = im.resize((Wi, Hi), Image.BILINEAR)
    arr = (np.asarray(im, np.float32) / 255.0 - mean) / std
    return arr.transpose(2, 0, 1), (W0, H0), (Hi, Wi)


#: how far the image size may be from the size the intrinsics' principal point implies (``2 cx``, ``2 cy``)
IMAGE_SIZE_TOLERANCE = 0.1


def check_image_intrinsics(path: str, size_wh, K, where: str) -> np.ndarray:
    """The 3x3 intrinsics ``K`` (float64 copy) after checking that the image at ``path`` of ``size_wh`` is the
    one they describe: OPV2V-style (CARLA) cameras have their principal point at the image centre, so the
    image must be ``(2 cx, 2 cy)`` within :data:`IMAGE_SIZE_TOLERANCE` (+ 2 px). A 33x7 picture against 160x96
    intrinsics is refused (:class:`DataError` naming the file) instead of being rescaled silently."""
    try:
        Km = np.asarray(K, np.float64)
    except (TypeError, ValueError):
        Km = np.zeros(0)
    if Km.shape != (3, 3) or not np.isfinite(Km).all():
        raise DataError(f"{where}: expected a finite 3x3 camera matrix, got {K!r}")
    W0, H0 = (int(v) for v in size_wh)
    want_w, want_h = 2.0 * Km[0, 2], 2.0 * Km[1, 2]
    for got, want, name in ((W0, want_w, "width"), (H0, want_h, "height")):
        if abs(got - want) > IMAGE_SIZE_TOLERANCE * want + 2.0:
            raise DataError(f"{path}: image is {W0}x{H0} but {where} (principal point {Km[0, 2]:g}, {Km[1, 2]:g}) "
                            f"describes a {want_w:g}x{want_h:g} image ({name} differs); refused, not rescaled")
    return Km.copy()


def image_size(path: str) -> Tuple[int, int]:
    """``(W, H)`` of an image file (header only)."""
    from PIL import Image

    require_regular(path, "camera image")
    with Image.open(path) as im:
        W, H = im.size
    return int(W), int(H)


def camera_to_lidar(cam: dict, lidar_pose, where: str = "camera", issues: Optional[DataIssues] = None) -> np.ndarray:
    """4x4 camera (body axes: x forward, y left, z up) -> LiDAR of one ``camera{i}`` section.

    The ``extrinsic`` key means camera -> LiDAR in our simulator's files, but OpenCDA-made datasets (OPV2V,
    Adver-City) store LiDAR -> camera there (their dumper writes ``inv(camera_to_world) @
    lidar_to_world``). When the section has ``cords`` (the camera's world pose) the convention is read
    off the data: ``x1_to_x2(cords, lidar_pose)`` is camera -> LiDAR, and the extrinsic is used as is
    when it equals that, inverted when its inverse does (counted in ``camera_extrinsic_inverted``,
    warned once). Without ``cords``, or when neither matches, the extrinsic is taken as camera -> LiDAR."""
    E = np.asarray(cam["extrinsic"], np.float64)
    cords = cam.get("cords")
    if cords is None:
        return E
    C = x1_to_x2(cords, lidar_pose)

    def close(A):
        return np.allclose(A[:3, :3], C[:3, :3], atol=1e-3) and np.allclose(A[:3, 3], C[:3, 3], atol=1e-2)

    if close(E):
        return E
    Ei = np.linalg.inv(E)
    if close(Ei):
        if issues is not None:
            issues.add("camera_extrinsic_inverted", 1,
                       f"{where}.extrinsic is LiDAR -> camera (OpenCDA convention, e.g. OPV2V / Adver-City): "
                       f"inverted to camera -> LiDAR (checked against cords and lidar_pose)")
        return Ei
    return E


def optical_to_lidar(E_body: np.ndarray) -> np.ndarray:
    """4x4 optical camera -> LiDAR from the body camera -> LiDAR transform."""
    B = np.eye(4)
    B[:3, :3] = R_OPT_FROM_BODY.T  # optical -> body
    return E_body @ B


def sparse_depth(points: np.ndarray, E: np.ndarray, K: np.ndarray, H: int, W: int) -> np.ndarray:
    """Project LiDAR-frame points into one camera: (1, H, W) depth along the optical axis, nearest wins."""
    d = np.zeros((1, H, W), np.float32)
    if points is None or points.shape[0] == 0:
        return d
    Ti = np.linalg.inv(E)
    p = points[:, :3].astype(np.float64) @ Ti[:3, :3].T + Ti[:3, 3]
    z = p[:, 2]
    ok = z > 0.1
    p, z = p[ok], z[ok]
    uv = p @ K.T
    u = np.floor(uv[:, 0] / z).astype(np.int64)
    v = np.floor(uv[:, 1] / z).astype(np.int64)
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    u, v, z = u[ok], v[ok], z[ok]
    order = np.argsort(-z)  # far first, so the nearest is written last
    d[0, v[order], u[order]] = z[order]
    return d
