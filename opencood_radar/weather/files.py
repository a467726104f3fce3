"""File input / output of the weather converter: atomic publishing, hard links, LiDAR (.pcd / .ply), PNG and
depth-map readers and writers, frame YAML. Unreadable inputs raise :class:`~opencood_radar.errors.CorruptFrameError`
naming the file."""
from __future__ import annotations

import hashlib
import os
import shutil
import time
from typing import List, Tuple

import numpy as np

from opencood_radar.data.io.ply import INTENSITY_NAMES, read_lidar_ply, read_ply
from opencood_radar.errors import CorruptFrameError
from opencood_radar.utils.atomic import atomic_path

from .pcd import read_points


def sha256_file(path: str) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_lidar(path: str) -> np.ndarray:
    """(N, 4) x y z intensity of a ``.pcd`` or ``.ply`` LiDAR file, NaN rows dropped."""
    if path.endswith(".ply"):
        pts = read_lidar_ply(path)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if pts.size and float(pts[:, 3].max()) > 1.0:      # 8-bit intensities: LISA wants reflectivity in [0, 1]
            pts[:, 3] /= 255.0
        return pts
    return read_points(path)


def ply_intensity(path: str) -> Tuple[str, float]:
    """(intensity property name, scale) of a source PLY: its own name (CARLA's ``I`` ...) and 255 when its
    values exceed 1 (8-bit units), so that the output keeps the source's convention."""
    try:
        names, cols = read_ply(path)
        name = next((n for n in INTENSITY_NAMES if n in names), None)
        if name is None:
            return "intensity", 1.0
        v = np.asarray(cols[name], np.float64)
        v = v[np.isfinite(v)]
        return name, (255.0 if v.size and v.max() > 1.0 else 1.0)
    except Exception:
        return "intensity", 1.0


def ply_bytes(points: np.ndarray, intensity_name: str = "intensity", intensity_scale: float = 1.0) -> bytes:
    """(N, 4) -> binary little-endian PLY with float properties x y z <intensity_name> (intensity times
    ``intensity_scale``, 255 for a source stored in 8-bit units)."""
    p = np.array(np.asarray(points, dtype="<f4").reshape(-1, 4), dtype="<f4")
    p[:, 3] *= intensity_scale
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(p)}\nproperty float x\nproperty float y\n"
            f"property float z\nproperty float {intensity_name}\nend_header\n").encode("ascii")
    return head + p.tobytes()


def link_or_copy(src_file: str, dst_file: str, link: bool = True) -> None:
    """Put ``src_file`` at ``dst_file`` (hard link if possible, else byte copy), atomically, never touching src."""
    if link:
        folder = os.path.dirname(os.path.abspath(dst_file))
        os.makedirs(folder, exist_ok=True)
        try:
            if os.path.isfile(dst_file) and os.path.samefile(src_file, dst_file):
                return                      # already this very file (a redone frame): nothing to do
        except OSError:
            pass
        tmp = os.path.join(folder, f".{os.path.basename(dst_file)}.{os.getpid()}.{time.time_ns()}.lnk")
        try:
            os.link(src_file, tmp)
            os.replace(tmp, dst_file)
            return
        except OSError:
            pass
        finally:
            # rename() between two links of one inode succeeds without removing the source name: never
            # leave the hidden link behind
            if os.path.lexists(tmp):
                os.remove(tmp)
    with atomic_path(dst_file) as tmp:
        shutil.copyfile(src_file, tmp)
    publish(dst_file)


def _default_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def publish(path: str) -> None:
    """Give a file we wrote the usual permissions (temporary files from mkstemp are 0600)."""
    try:
        os.chmod(path, _default_mode())
    except OSError:
        pass


def read_png(path: str) -> np.ndarray:
    try:
        from PIL import Image
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8)
    except Exception as exc:
        raise CorruptFrameError(f"{path}: cannot read PNG ({type(exc).__name__}: {exc})") from exc


def png_bytes(img: np.ndarray) -> bytes:
    import io
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(img, "RGB").save(buf, format="PNG")
    return buf.getvalue()


def read_depth(path: str, shape) -> np.ndarray:
    try:
        d = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise CorruptFrameError(f"{path}: cannot read depth map ({type(exc).__name__}: {exc})") from exc
    if d.shape != tuple(shape):
        raise CorruptFrameError(f"{path}: depth map shape {d.shape}, expected the image's {tuple(shape)}")
    return d.astype(np.float64)


def remove_stale_temporaries(dst_dir: str, names: List[str]) -> None:
    """Delete temporaries a killed earlier run left for these outputs (``.<name>.*.tmp`` / ``.lnk``)."""
    if not os.path.isdir(dst_dir):
        return
    wanted = set(names)
    for f in os.listdir(dst_dir):
        if f.startswith(".") and (f.endswith(".tmp") or f.endswith(".lnk")):
            base = f[1:].split(".", 2)
            if len(base) >= 2 and f"{base[0]}.{base[1]}" in wanted:
                try:
                    os.remove(os.path.join(dst_dir, f))
                except OSError:
                    pass


def frame_yaml(path: str) -> dict:
    import yaml
    try:
        from opencood_radar.utils import safe_yaml

        meta = safe_yaml.load_text(safe_yaml.read_regular_text(path, CorruptFrameError), path,
                                   getattr(yaml, "CSafeLoader", yaml.SafeLoader), CorruptFrameError)
    except CorruptFrameError:
        raise
    except Exception as exc:
        raise CorruptFrameError(f"{path}: cannot read the frame YAML ({type(exc).__name__}: {exc})") from exc
    return meta if isinstance(meta, dict) else {}
