"""Synthetic OPV2V-R generator: scenes (:mod:`.scene`), ray casting (:mod:`.raycast`), sensors
(:mod:`.sensors`: LiDAR, cameras, mounts; :mod:`.radar`: six 4D radars with Doppler in two profiles,
``carla`` and ``realistic``) and the dataset writer (:mod:`.writer`).

``generate(out, split='train', scenarios=1, frames=10, cavs=3, density='sparse', seed=0,
radar_profile='carla', ...)`` writes the layout of docs/design.md; ``build_scene(...)`` returns the exact
:class:`~.scene.Scene` a scenario was drawn from (ground truth for tests: ``scene.state(frame)`` gives every
box and velocity).
"""
from opencood_radar.errors import SimulationError
from opencood_radar.sim import radar, raycast, scene, sensors, town
from opencood_radar.sim.radar import RADAR_PROFILES, CarlaRadarParams, RadarParams, radar_params
from opencood_radar.sim.writer import (
    SPLITS, build_scene, decode_pcd_intensity, encode_pcd, generate, simulate_cav_frame, timestamp,
)

__all__ = ["generate", "build_scene", "simulate_cav_frame", "SimulationError", "SPLITS", "timestamp",
           "encode_pcd", "decode_pcd_intensity", "scene", "town", "sensors", "radar", "raycast", "RADAR_PROFILES",
           "CarlaRadarParams", "RadarParams", "radar_params"]
