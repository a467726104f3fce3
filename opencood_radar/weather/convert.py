"""Adver-City-R-like converter: copy an OPV2V(-R) tree with LiDAR and cameras degraded by weather.

Layout is walked generically (``split/scenario/cav`` or any depth): in every folder a *frame* is a
timestamp ``<ts>`` (digits) that has a ``<ts>.pcd`` or ``<ts>.yaml``; its files are all names starting
with ``<ts>.`` or ``<ts>_``. Of these, the LiDAR (``<ts>.pcd``, or Adver-City's ``<ts>_lidar.ply``, written
back in its own format) and ``<ts>_camera{i}.png`` are degraded;
everything else (YAML, radar ``.npy``, depth maps) is hard-linked (copied when linking fails or
``link=False``), so radar stays byte-identical (paper §4.1). Files that belong to no frame (e.g.
``data_protocol.yaml``) are linked / copied as well.

Folders are walked the way the dataset reads them: symlinked scenario / CAV folders are followed and
dot-prefixed folders are read (the dataset lists them like any other folder); only the converter's own state
folder ``.weather_state`` (of a source that is itself a conversion) is left out, and a symlink that loops back
to a folder already walked is not followed twice. Dot-prefixed *files* are never frames (temporaries, editor
files) and are not copied. Everything left out is counted and listed in the manifest (``left_out``) and printed.

Cameras (``camera_weather="on"``): the depth for Koschmieder's law comes, per image, from the simulator's
``<ts>_camera{i}_depth.npy`` (route ``depth_map``), else from ``camera_depth`` metres (``scalar_depth``), else
from the frame's clear LiDAR projected into the image and densified (``lidar_projection``,
:mod:`opencood_radar.weather.depth`); rain without any depth gets only its streaks (``streaks_only``).
``camera_weather="off"`` passes the images through unchanged (``off``). The manifest counts the routes.

Safety and resumption:
- the destination may not equal, lie inside, or contain the source; the source is only read;
- every file is written atomically (temporary file + rename);
- a finished frame leaves ``<dst>/.weather_state/<rel>/<ts>.done`` (JSON: parameters fingerprint, seed,
  sha256 and size of each output, LiDAR label counts); a frame is skipped on a later run only if its
  marker parses, matches the parameters and every output still has the recorded size and hash;
- a destination converted with other parameters is refused;
- a frame that fails (unreadable PCD / PNG / depth, ...) is reported by path and its partial outputs are
  removed. Default fail-fast: the run stops there (exit code 1). With ``skip_bad_frames`` the rest converts
  and the bad frames are counted and listed (``bad_frames`` in ``weather_manifest.yaml``, printed).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from opencood_radar.errors import ConvertError
from opencood_radar.utils.atomic import atomic_write_bytes, atomic_write_text
from opencood_radar.utils.safe_yaml import dump_yaml

from .camera import augment_camera
from .conditions.base import resolve
from .depth import lidar_depth_map
from .files import (frame_yaml, link_or_copy, ply_bytes, ply_intensity, png_bytes, publish, read_depth, read_lidar,
                    read_png, remove_stale_temporaries, sha256_file)
from .frames import LIDAR_NAMES, STATE_DIR, Frame, check_paths, frame_seed, lidar_name, scan
from .lidar import KEPT, LOST, MOVED, LidarParams, augment_lidar
from .pcd import points_to_pcd_bytes

MANIFEST = "weather_manifest.yaml"
FORMAT_VERSION = 2          # 2: fog_convention and camera_weather in the parameters
CAMERA_WEATHER = ("on", "off")
CAMERA_ROUTES = ("depth_map", "scalar_depth", "lidar_projection", "streaks_only", "off")
_CAM_RE = re.compile(r"^(\d+)_camera(\d+)\.png$")


def _params_fingerprint(params: dict) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]


def _marker_path(dst: str, frame: Frame) -> str:
    return os.path.join(dst, STATE_DIR, frame.rel_dir, f"{frame.ts}.done")


def verify_done(dst: str, frame: Frame, fingerprint: str) -> Optional[dict]:
    """The frame's marker if it parses, matches ``fingerprint`` and all outputs match it; else None."""
    path = _marker_path(dst, frame)
    try:
        with open(path, "r", encoding="utf-8") as fh:
            marker = json.load(fh)
        if marker.get("fingerprint") != fingerprint or sorted(marker["outputs"]) != sorted(frame.files):
            return None
        for name, (size, digest) in marker["outputs"].items():
            out = os.path.join(dst, frame.rel_dir, name)
            if os.path.getsize(out) != size or sha256_file(out) != digest:
                return None
        return marker
    except (OSError, ValueError, KeyError, TypeError):
        return None


def camera_depth_for(job: dict, src_dir: str, frame: Frame, cam: int, shape, lidar_points) -> Tuple[object, str]:
    """(depth for camera ``cam`` or None, route name): the simulator's depth map, else the scalar
    ``camera_depth``, else the frame's LiDAR projected and densified, else None (route ``streaks_only``).
    ``lidar_points`` is a callable returning the frame's clear LiDAR scan (or None when it has none)."""
    dpath = os.path.join(src_dir, f"{frame.ts}_camera{cam}_depth.npy")
    if os.path.isfile(dpath):
        return read_depth(dpath, shape), "depth_map"
    if job["camera_depth"] is not None:
        return float(job["camera_depth"]), "scalar_depth"
    ypath = os.path.join(src_dir, f"{frame.ts}.yaml")
    pts = lidar_points()
    why = []
    if pts is None:
        why.append(f"no LiDAR file ({', '.join(n.format(ts=frame.ts) for n in LIDAR_NAMES)})")
    if not os.path.isfile(ypath):
        why.append(f"no {frame.ts}.yaml")
    if not why:
        try:
            return lidar_depth_map(pts, frame_yaml(ypath), cam, shape[0], shape[1]), "lidar_projection"
        except (KeyError, ValueError) as exc:
            why.append(f"{ypath}: {exc}")
    if job["cfg"]["alpha_fog"] > 0:
        raise FileNotFoundError(f"{dpath}: missing, and no LiDAR depth for camera {cam} ({'; '.join(why)}); camera "
                                f"fog needs a depth: pass --camera-depth METRES or --camera_weather off")
    return None, "streaks_only"


def convert_frame(job: dict) -> dict:
    """Convert one frame (runs in a worker). Returns dict(key, status 'done'|'failed', message, stats)."""
    frame: Frame = job["frame"]
    src_dir = os.path.join(job["src"], frame.rel_dir)
    dst_dir = os.path.join(job["dst"], frame.rel_dir)
    cfg = job["cfg"]
    seed = job["seed"]
    degrade = cfg["condition"] != "clear"
    opts = dict(rain_rate=cfg["rain_rate_arg"], fog_model=cfg["fog_model_arg"], visibility=cfg["visibility_arg"],
                fog_convention=cfg["fog_convention_arg"])
    written: List[str] = []
    outputs: Dict[str, list] = {}
    stats = {"points_in": 0, "kept": 0, "moved": 0, "lost": 0}
    routes: Dict[str, int] = {}
    lidar_cache: Dict[str, object] = {}

    lname = lidar_name(frame)

    def clear_lidar():
        if "pts" not in lidar_cache:
            lidar_cache["pts"] = read_lidar(os.path.join(src_dir, lname)) if lname else None
        return lidar_cache["pts"]

    remove_stale_temporaries(dst_dir, frame.files)
    try:
        for name in frame.files:
            sp, dp = os.path.join(src_dir, name), os.path.join(dst_dir, name)
            cam = _CAM_RE.match(name)
            if degrade and name == lname:
                pts = clear_lidar()
                out, labels = augment_lidar(pts, cfg["condition"], seed=[seed, 0], params=job["lidar_params"], **opts)
                data = ply_bytes(out, *ply_intensity(sp)) if name.endswith(".ply") else points_to_pcd_bytes(out)
                written.append(dp)
                atomic_write_bytes(dp, data)
                publish(dp)
                counts = np.bincount(labels, minlength=3)
                stats["points_in"] += int(len(pts))
                stats["kept"] += int(counts[KEPT]); stats["moved"] += int(counts[MOVED]); stats["lost"] += int(counts[LOST])
            elif degrade and cam and job["camera_weather"] == "on":
                img = read_png(sp)
                depth, route = camera_depth_for(job, src_dir, frame, int(cam.group(2)), img.shape[:2], clear_lidar)
                routes[route] = routes.get(route, 0) + 1
                out = augment_camera(img, cfg["condition"], depth=depth, seed=[seed, 1 + int(cam.group(2))], **opts)
                written.append(dp)
                atomic_write_bytes(dp, png_bytes(out))
                publish(dp)
            else:
                if degrade and cam:
                    routes["off"] = routes.get("off", 0) + 1
                written.append(dp)
                link_or_copy(sp, dp, job["link"])
            outputs[name] = [os.path.getsize(dp), sha256_file(dp)]
        marker = {"fingerprint": job["fingerprint"], "seed": seed, "outputs": outputs, "lidar": stats,
                  "camera_routes": routes}
        atomic_write_text(_marker_path(job["dst"], frame), json.dumps(marker, sort_keys=True))
        return {"key": frame.key, "status": "done", "message": "", "stats": stats, "routes": routes}
    except Exception as exc:  # report; the caller stops (fail-fast) or goes on (skip_bad_frames)
        for p in written:
            try:
                os.remove(p)
            except OSError:
                pass
        msg = str(exc)
        if src_dir not in msg:
            msg = f"{src_dir}/{frame.ts}*: {type(exc).__name__}: {exc}"
        return {"key": frame.key, "status": "failed", "message": msg, "stats": stats, "routes": {}}


@dataclass
class Summary:
    total: int = 0
    converted: int = 0
    skipped: int = 0
    failed: Dict[str, str] = field(default_factory=dict)
    stopped_early: bool = False        # max_frames reached (tests) or stopped at the first bad frame
    stopped_on_error: bool = False     # fail-fast stop at a bad frame
    skip_bad_frames: bool = False
    lidar: Dict[str, int] = field(default_factory=lambda: {"points_in": 0, "kept": 0, "moved": 0, "lost": 0})
    camera_routes: Dict[str, int] = field(default_factory=dict)
    left_out: List[dict] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def not_attempted(self) -> int:
        return self.total - self.converted - self.skipped - len(self.failed)


def _check_destination(dst: str, fingerprint: str) -> str:
    """The destination's parameters file; ConvertError if ``dst`` is neither empty nor a conversion with the same
    parameters fingerprint."""
    state = os.path.join(dst, STATE_DIR)
    params_file = os.path.join(state, "params.json")
    if os.path.isdir(dst) and os.listdir(dst):
        if not os.path.isfile(params_file):
            raise ConvertError(f"--dst {dst}: not empty and not a weather conversion; choose an empty folder")
        try:
            with open(params_file, encoding="utf-8") as fh:
                old = json.load(fh)
        except (OSError, ValueError) as exc:
            raise ConvertError(f"{params_file}: unreadable ({exc}); remove the destination to start again") from exc
        if old.get("fingerprint") != fingerprint:
            raise ConvertError(f"--dst {dst}: holds a conversion with other parameters ({old.get('params')}); "
                               f"use another destination")
    return params_file


def _link_others(src: str, dst: str, others: List[str], link: bool) -> None:
    """Put the files that belong to no frame into ``dst`` (unless already there with the same bytes)."""
    for rel in others:
        s_, d_ = os.path.join(src, rel), os.path.join(dst, rel)
        try:
            if not (os.path.isfile(d_) and os.path.getsize(d_) == os.path.getsize(s_) and sha256_file(d_) == sha256_file(s_)):
                link_or_copy(s_, d_, link)
        except OSError as exc:
            raise ConvertError(f"{s_}: cannot be read or copied ({type(exc).__name__}: {exc})") from exc


def _pending_frames(dst: str, frames: List[Frame], fingerprint: str, summary: Summary,
                    max_frames: Optional[int]) -> List[Frame]:
    """The frames still to convert (at most ``max_frames``); frames already done are counted into ``summary``."""
    pending = []
    for f in frames:
        marker = verify_done(dst, f, fingerprint)
        if marker is not None:
            summary.skipped += 1
            for k in summary.lidar:
                summary.lidar[k] += int(marker.get("lidar", {}).get(k, 0))
            for k, v in (marker.get("camera_routes") or {}).items():
                summary.camera_routes[k] = summary.camera_routes.get(k, 0) + int(v)
        else:
            pending.append(f)
    if max_frames is not None and len(pending) > max_frames:
        pending = pending[:max_frames]
        summary.stopped_early = True
    return pending


def _run_jobs(jobs: List[dict], workers: int, summary: Summary, desc: str, progress: bool) -> None:
    """Convert the frames of ``jobs`` (in a process pool when ``workers`` > 1), counting into ``summary``;
    fail-fast stops at the first bad frame unless ``summary.skip_bad_frames``."""
    skip_bad_frames = summary.skip_bad_frames
    from tqdm import tqdm
    bar = tqdm(total=len(jobs), desc=desc, unit="frame", disable=not progress, file=sys.stderr)
    if workers == 1 or len(jobs) <= 1:
        results = map(convert_frame, jobs)
        pool = None
    else:
        import multiprocessing as mp
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        pool = ctx.Pool(min(workers, len(jobs)))
        results = pool.imap_unordered(convert_frame, jobs, chunksize=1)
    try:
        for res in results:
            bar.update(1)
            if res["status"] == "done":
                summary.converted += 1
                for k in summary.lidar:
                    summary.lidar[k] += res["stats"][k]
                for k, v in res["routes"].items():
                    summary.camera_routes[k] = summary.camera_routes.get(k, 0) + v
            else:
                summary.failed[res["key"]] = res["message"]
                bar.write(f"{'SKIPPED bad frame' if skip_bad_frames else 'FAILED'} {res['message']}")
                if not skip_bad_frames:
                    summary.stopped_on_error = summary.stopped_early = True
                    break
    except BaseException:
        if pool is not None:
            pool.terminate()
            pool = None
        raise
    finally:
        bar.close()
        if pool is not None:
            if summary.stopped_on_error:
                pool.terminate()
            else:
                pool.close()
            pool.join()


def _manifest(src: str, params: dict, fingerprint: str, summary: Summary, camera_weather: str, seeds: dict) -> dict:
    """The ``weather_manifest.yaml`` record of a run."""
    skip_bad_frames = summary.skip_bad_frames
    return {
        "tool": "opencood_radar.weather", "source": src, "parameters": params, "fingerprint": fingerprint,
        "seed_rule": "frame seed = first 8 bytes (little endian, 63 bits) of sha256('<seed>/<frame key>'); "
                     "LiDAR uses [frame seed, 0], camera i uses [frame seed, 1 + i] (numpy default_rng)",
        "radar": "unchanged (hard link or byte copy), paper section 4.1",
        "complete": not summary.stopped_early and not summary.failed,
        "counts": {"frames": summary.total, "converted_now": summary.converted, "already_done": summary.skipped,
                   "failed": len(summary.failed), "not_attempted": summary.not_attempted},
        "on_bad_frame": "skip (listed in bad_frames)" if skip_bad_frames else "stop (fail-fast)",
        "stopped_on_error": summary.stopped_on_error,
        "lidar_labels": dict(summary.lidar),
        "camera_weather": camera_weather,
        "camera_routes": {k: summary.camera_routes[k] for k in CAMERA_ROUTES if k in summary.camera_routes},
        "camera_route_rule": "per image: <ts>_camera{i}_depth.npy (depth_map), else --camera-depth (scalar_depth), "
                             "else the frame's LiDAR projected with the YAML calibration and densified "
                             "(lidar_projection), else no depth (streaks_only, rain only); off: images unchanged",
        "failed": dict(summary.failed),
        "bad_frames": sorted(summary.failed) if skip_bad_frames else [],
        "left_out": list(summary.left_out),
        "frames": seeds,
    }


def convert_dataset(src: str, dst: str, condition: str, *, seed: int = 0, workers: int = 1,
                    rain_rate: Optional[float] = None, fog_model: Optional[str] = None,
                    visibility: Optional[float] = None, camera_depth: Optional[float] = None,
                    link: bool = True, max_frames: Optional[int] = None, progress: bool = True,
                    lidar_params: LidarParams = LidarParams(), fog_convention: Optional[str] = None,
                    camera_weather: str = "on", skip_bad_frames: bool = False) -> Summary:
    """Build the weather copy of ``src`` in ``dst`` (see module docstring). ``max_frames`` stops after that
    many newly converted frames (used to test interruption / resumption).

    ``fog_convention``: ``lisa`` (default, the reference LISA code's fog extinction, as the paper's benchmark) or
    ``physical``; ``camera_weather``: ``on`` (default) or ``off``; ``skip_bad_frames``: go on past a frame that
    cannot be converted (counted and listed) instead of stopping there (the default)."""
    t0 = time.time()
    src, dst = check_paths(src, dst)
    cfg = resolve(condition, rain_rate, fog_model, visibility, fog_convention)
    cfg.update(rain_rate_arg=rain_rate, fog_model_arg=fog_model, visibility_arg=visibility,
               fog_convention_arg=fog_convention)
    if workers < 1:
        raise ConvertError(f"--workers: expected >= 1, got {workers}")
    if camera_weather not in CAMERA_WEATHER:
        raise ConvertError(f"--camera_weather: expected one of {', '.join(CAMERA_WEATHER)}, got {camera_weather!r}")
    params = {
        "format_version": FORMAT_VERSION, "condition": cfg["condition"], "rain_rate_mm_h": cfg["rain_rate"],
        "fog_model": cfg["fog_model"], "fog_convention": cfg["fog_convention"], "visibility_m": cfg["visibility"],
        "alpha_rain_per_m": cfg["alpha_rain"], "alpha_fog_per_m": cfg["alpha_fog"], "seed": int(seed),
        "camera_weather": camera_weather, "camera_depth_m": camera_depth,
        "lidar": {k: getattr(lidar_params, k) for k in lidar_params.__dataclass_fields__},
    }
    fingerprint = _params_fingerprint(params)
    params_file = _check_destination(dst, fingerprint)
    summary = Summary(skip_bad_frames=bool(skip_bad_frames))
    frames, others = scan(src, dst, summary.left_out)
    atomic_write_text(params_file, json.dumps({"fingerprint": fingerprint, "params": params}, sort_keys=True, indent=1))
    _link_others(src, dst, others, link)

    summary.total = len(frames)
    seeds = {f.key: frame_seed(seed, f.key) for f in frames}
    pending = _pending_frames(dst, frames, fingerprint, summary, max_frames)
    jobs = [dict(frame=f, src=src, dst=dst, cfg=cfg, seed=seeds[f.key], link=link, camera_depth=camera_depth,
                 camera_weather=camera_weather, lidar_params=lidar_params, fingerprint=fingerprint) for f in pending]
    _run_jobs(jobs, workers, summary, f"weather {cfg['condition']}", progress)

    summary.seconds = time.time() - t0
    manifest = _manifest(src, params, fingerprint, summary, camera_weather, seeds)
    import yaml
    atomic_write_text(os.path.join(dst, MANIFEST), dump_yaml(manifest, sort_keys=False))
    publish(os.path.join(dst, MANIFEST))
    return summary
