"""Helpers for the weather tests: a hand-made tiny OPV2V-R-like source folder (independent of opencood_radar.sim)."""
from __future__ import annotations

import os

import numpy as np
import yaml


def synthetic_scan(n: int, seed: int = 0, r_min: float = 1.0, r_max: float = 120.0) -> np.ndarray:
    """(n, 4) points with random directions, ranges uniform in [r_min, r_max], intensity uniform [0.05, 1]."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(r_min, r_max, n)
    return np.c_[d * r[:, None], rng.uniform(0.05, 1.0, n)].astype(np.float32)


def make_source(root: str, frames=("000000", "000002"), cavs=("101", "205"), n_points=3000, img=(40, 30)) -> str:
    """Write ``root/train/scene_0000/<cav>/<ts>.{pcd,yaml}``, two radars, two cameras with depth."""
    from opencood_radar.weather.pcd import write_points
    from PIL import Image

    w, h = img
    scen = os.path.join(root, "train", "scene_0000")
    os.makedirs(scen, exist_ok=True)
    with open(os.path.join(scen, "data_protocol.yaml"), "w") as fh:
        yaml.safe_dump({"simulator": "hand-made", "seed": 0}, fh)
    k = 0
    for cav in cavs:
        cdir = os.path.join(scen, cav)
        os.makedirs(cdir, exist_ok=True)
        for ts in frames:
            k += 1
            rng = np.random.default_rng(k)
            write_points(os.path.join(cdir, f"{ts}.pcd"), synthetic_scan(n_points, seed=k))
            with open(os.path.join(cdir, f"{ts}.yaml"), "w") as fh:
                yaml.safe_dump({"lidar_pose": [float(k), 0.0, 1.8, 0.0, 0.0, 0.0], "ego_speed": 30.0,
                                "vehicles": {}}, fh)
            for i in range(2):
                np.save(os.path.join(cdir, f"{ts}_radar{i}.npy"), rng.normal(size=(50, 4)).astype(np.float32))
                Image.fromarray(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)).save(
                    os.path.join(cdir, f"{ts}_camera{i}.png"))
                depth = np.where(np.arange(h)[:, None] < h // 3, 0.0, rng.uniform(2, 150, (h, w)))
                np.save(os.path.join(cdir, f"{ts}_camera{i}_depth.npy"), depth.astype(np.float16))
    return root


def tree_digest(root: str) -> dict:
    """relative path -> (bytes) of every file under root."""
    out = {}
    for base, _, files in os.walk(root):
        for f in files:
            p = os.path.join(base, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = fh.read()
    return out


