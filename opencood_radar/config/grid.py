"""The voxel grid and OpenCOOD's ``yaml_parser`` hooks that fill it into a hypes dict.

:func:`compute_grid_size` is the package's one grid-size function; ``load_point_pillar_params`` /
``load_radar_point_pillar_params`` are registered in :data:`~opencood_radar.registry.YAML_PARSERS`.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from opencood_radar.config.validate import get_dotted
from opencood_radar.errors import ConfigError
from opencood_radar.registry import YAML_PARSERS


def compute_grid_size(lidar_range, voxel_size) -> np.ndarray:
    """The voxel grid ``(nx, ny, nz) = round((range[3:6] - range[0:3]) / voxel_size)`` (int64), as OpenCOOD's
    ``load_point_pillar_params``. The package's one grid-size function: argument order (range, voxel) as every
    OpenCOOD call; ``ops.voxelize.grid_size_of`` and the models' ``grid_size_from_range`` call it.

    Raises :class:`ConfigError` unless the range has 6 and the voxel 3 numbers and the grid has >= 1 cell per axis.
    """
    rng = np.asarray(lidar_range, dtype=np.float64).reshape(-1)
    vox = np.asarray(voxel_size, dtype=np.float64).reshape(-1)
    if rng.shape != (6,) or vox.shape != (3,) or np.any(vox <= 0):
        raise ConfigError(f"grid size: expected a range of 6 numbers and 3 positive voxel sizes, "
                          f"got {rng.tolist()} and {vox.tolist()}")
    grid = np.round((rng[3:6] - rng[0:3]) / vox).astype(np.int64)
    if np.any(grid < 1):
        raise ConfigError(f"grid size: range {rng.tolist()} and voxel size {vox.tolist()} give an empty grid "
                          f"{grid.tolist()}")
    return grid


def _fill_grid(node: Any, grid: list, voxel: list, rng: list) -> None:
    """Write ``grid_size`` into every ``point_pillar_scatter`` mapping and every mapping that already
    has a ``grid_size`` key, anywhere below ``node``; likewise ``voxel_size``/``lidar_range`` keys that
    are present but null."""
    if isinstance(node, dict):
        for key, val in node.items():
            if key == "point_pillar_scatter" and isinstance(val, dict):
                val["grid_size"] = list(grid)
            elif key == "grid_size" and not isinstance(val, dict):
                node[key] = list(grid)
            elif key == "voxel_size" and val is None:
                node[key] = list(voxel)
            elif key in ("lidar_range", "cav_lidar_range", "point_cloud_range") and val is None:
                node[key] = list(rng)
            _fill_grid(val, grid, voxel, rng)
    elif isinstance(node, list):
        for item in node:
            _fill_grid(item, grid, voxel, rng)


@YAML_PARSERS.register("load_point_pillar_params")
def load_point_pillar_params(hypes: dict) -> dict:
    """Fill grid sizes and anchor W/H/D (OpenCOOD's ``load_point_pillar_params`` semantics).

    Writes ``model.args.point_pillar_scatter.grid_size`` (and every other ``grid_size`` key present
    below ``model.args``), ``postprocess.anchor_args.{vw, vh, vd, W, H, D}``:
    ``W = nx // feature_stride``, ``H = ny // feature_stride``, ``D = nz``.
    """
    src = hypes.get("__file__", "<hypes>")
    rng = get_dotted(hypes, "preprocess.cav_lidar_range", where=src)
    voxel = get_dotted(hypes, "preprocess.args.voxel_size", where=src)
    grid = [int(v) for v in compute_grid_size(rng, voxel)]
    _fill_grid(hypes.get("model", {}).get("args", {}), grid, list(voxel), list(rng))
    anchor = get_dotted(hypes, "postprocess.anchor_args", where=src)
    stride = int(anchor.get("feature_stride", 1))
    anchor["vw"], anchor["vh"], anchor["vd"] = (float(v) for v in voxel)
    anchor["W"] = grid[0] // stride
    anchor["H"] = grid[1] // stride
    anchor["D"] = grid[2]
    return hypes


@YAML_PARSERS.register("load_radar_point_pillar_params")
def load_radar_point_pillar_params(hypes: dict) -> dict:
    """Our parser: :func:`load_point_pillar_params` plus the radar/LiDAR branches and the camera grid.

    Both point branches share the voxel grid of ``preprocess`` (the paper voxelises LiDAR and radar
    at the same 0.4 x 0.4 x 4 m), so every ``grid_size`` below ``model.args`` gets the same value. The Doppler
    mask's threshold follows the dataset's (:func:`fill_doppler_eps`).
    """
    fill_doppler_eps(hypes)
    return load_point_pillar_params(hypes)


def fill_doppler_eps(hypes: dict) -> None:
    """Every ``doppler_mask`` mapping below ``model.args`` without ``eps`` gets ``radar.dynamic_eps`` (m/s, default
    0.5): the Doppler mask's threshold is the dataset's dynamic threshold unless the YAML sets its own."""
    radar = hypes.get("radar") or {}
    eps = radar.get("dynamic_eps", 0.5) if isinstance(radar, dict) else 0.5
    if isinstance(eps, bool) or not isinstance(eps, (int, float)) or not eps >= 0:
        raise ConfigError(f"{hypes.get('__file__', 'hypes')}: radar.dynamic_eps: expected a number >= 0 (m/s), "
                          f"got {eps!r}")

    def walk(node):
        if isinstance(node, dict):
            for key, val in node.items():
                if key == "doppler_mask" and isinstance(val, dict):
                    val.setdefault("eps", float(eps))
                walk(val)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk((hypes.get("model") or {}).get("args") or {})
