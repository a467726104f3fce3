"""Synthetic OPV2V-R generator: scenes (:mod:`.scene`), ray casting (:mod:`.raycast`), sensors
(:mod:`.sensors`: LiDAR, six 4D radars with Doppler, four cameras) and the dataset writer (:mod:`.writer`).

``generate(out, split='train', scenarios=1, frames=10, cavs=3, density='sparse', seed=0, ...)`` writes the
layout of docs/design.md; ``build_scene(...)`` returns the exact :class:`~.scene.Scene` a scenario was drawn
from (ground truth for tests: ``scene.state(frame)`` gives every box and velocity).
"""
from opencood_radar.sim import raycast, scene, sensors
from opencood_radar.sim.writer import (
    SPLITS, SimulationError, build_scene, decode_pcd_intensity, encode_pcd, generate, simulate_cav_frame,
    timestamp,
)

__all__ = ["generate", "build_scene", "simulate_cav_frame", "SimulationError", "SPLITS", "timestamp",
           "encode_pcd", "decode_pcd_intensity", "scene", "sensors", "raycast"]
