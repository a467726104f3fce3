"""Synthetic traffic scenes: roads, kinematic vehicles, parked vehicles, static clutter.

World frame: right-handed, z up, yaw counter-clockwise about +z (radians inside this module, degrees in
the YAML files). Every object is an oriented box standing on the ground plane ``z = 0``.

Scenes are drawn by :func:`opencood_radar.sim.town.make_scene`. A :class:`Scene` is a pure function of its
parameters and seed: :meth:`Scene.state` returns the boxes
and velocities at any frame index, so tests can read the ground truth (e.g. the true ego velocity of a
CAV) without touching the files.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

FRAME_DT = 0.1  # s, 10 Hz
LANE_WIDTH = 3.5  # m
LANES_PER_DIRECTION = 2
ROAD_HALF_WIDTH = LANE_WIDTH * LANES_PER_DIRECTION  # 7 m each side of the centre line
ROAD_LENGTH = 240.0  # half length of each road, m
TURN_RADIUS_OFFSET = 1.0  # extra radius of turning arcs beyond the road edge, m

ROAD_TYPES = ("straight", "intersection")
DENSITIES = {"sparse": {"moving": 10, "parked": 4}, "dense": {"moving": 40, "parked": 12}}

GROUND_GRASS, GROUND_ASPHALT, GROUND_MARKING = 0, 1, 2
MARKING_WIDTH = 0.15  # m

# object classes (the ``kind`` column of a state); vehicles are the only detectable objects
KIND_VEHICLE = 0
KIND_POLE = 1
KIND_RAIL = 2
KIND_BUILDING = 3


@dataclass
class Path:
    """A lane path: straight entry of length ``l_in`` along ``heading_in``, an optional circular turn
    of ``radius`` and signed angle ``turn`` (rad, + = left), then a straight exit. Parametrised by arc length.
    """

    start: np.ndarray  # (2,) world xy at s = 0
    heading_in: float  # rad
    l_in: float  # m
    turn: float = 0.0  # rad
    radius: float = 0.0  # m

    def pose(self, s: float):
        """(x, y, yaw, yaw_rate_per_metre) at arc length ``s`` (m)."""
        h0 = self.heading_in
        d0 = np.array([np.cos(h0), np.sin(h0)])
        if self.turn == 0.0 or s <= self.l_in:
            p = self.start + d0 * s
            return p[0], p[1], h0, 0.0
        arc = abs(self.turn) * self.radius
        p_in = self.start + d0 * self.l_in
        sign = 1.0 if self.turn > 0 else -1.0
        normal = np.array([-d0[1], d0[0]]) * sign  # towards the turn centre
        centre = p_in + normal * self.radius
        if s <= self.l_in + arc:
            phi = (s - self.l_in) / self.radius
            yaw = h0 + sign * phi
            rel = p_in - centre
            c, si = np.cos(sign * phi), np.sin(sign * phi)
            p = centre + np.array([c * rel[0] - si * rel[1], si * rel[0] + c * rel[1]])
            return p[0], p[1], yaw, sign / self.radius
        yaw = h0 + self.turn
        rel = p_in - centre
        c, si = np.cos(self.turn), np.sin(self.turn)
        p_out = centre + np.array([c * rel[0] - si * rel[1], si * rel[0] + c * rel[1]])
        p = p_out + np.array([np.cos(yaw), np.sin(yaw)]) * (s - self.l_in - arc)
        return p[0], p[1], yaw, 0.0


@dataclass
class Vehicle:
    """A vehicle driving along ``path`` at constant ``speed`` (m/s) from arc length ``s0`` (parked: speed 0)."""

    vid: int
    path: Path
    s0: float
    speed: float
    half_extent: np.ndarray  # (3,) half length, half width, half height, m
    color: np.ndarray  # (3,) RGB in [0, 1] for the camera renderer
    reflectivity: float  # LiDAR reflectivity in [0, 1]
    parked: bool = False
    is_cav: bool = False

    def kinematics(self, frame: int, dt: float = FRAME_DT):
        """(x, y, yaw, vx, vy, yaw_rate) at ``frame`` (world, m, rad, m/s, rad/s)."""
        s = self.s0 + self.speed * frame * dt
        x, y, yaw, k = self.path.pose(s)
        return x, y, yaw, self.speed * np.cos(yaw), self.speed * np.sin(yaw), self.speed * k


@dataclass
class StaticObject:
    """A static box (pole, guard rail segment or building), world frame."""

    kind: int
    center_xy: np.ndarray
    yaw: float
    half_extent: np.ndarray
    reflectivity: float
    color: np.ndarray


@dataclass
class SceneState:
    """Boxes of one frame, vehicles first then static objects.

    ``boxes``: (M, 7) [x, y, z_centre, half_l, half_w, half_h, yaw] world; ``vel``: (M, 3) world m/s;
    ``ids``: (M,) vehicle id, -1 for static; ``kind``: (M,); ``refl``: (M,); ``color``: (M, 3);
    ``yaw_rate``: (M,) rad/s.
    """

    boxes: np.ndarray
    vel: np.ndarray
    ids: np.ndarray
    kind: np.ndarray
    refl: np.ndarray
    color: np.ndarray
    yaw_rate: np.ndarray

    def index_of(self, vid: int) -> int:
        hit = np.nonzero(self.ids == vid)[0]
        if hit.size == 0:
            raise KeyError(f"vehicle id {vid} not in this scene (ids: {sorted(self.ids[self.ids >= 0].tolist())})")
        return int(hit[0])


@dataclass
class Scene:
    """A generated scene. Build with :func:`opencood_radar.sim.town.make_scene`."""

    road: str
    vehicles: List[Vehicle]
    statics: List[StaticObject]
    cav_ids: List[int]
    params: Dict = field(default_factory=dict)
    _static_arrays: Optional[tuple] = None

    def vehicle(self, vid: int) -> Vehicle:
        for v in self.vehicles:
            if v.vid == vid:
                return v
        raise KeyError(f"vehicle id {vid} not in this scene")

    def on_road(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Boolean mask: world xy lies on the asphalt."""
        m = np.abs(y) <= ROAD_HALF_WIDTH
        if self.road == "intersection":
            m |= np.abs(x) <= ROAD_HALF_WIDTH
        return m

    def ground_material(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground material at world xy: GROUND_GRASS, GROUND_ASPHALT or GROUND_MARKING (lane lines: solid
        centre and edge lines, dashed lane dividers 3 m on / 6 m off, 15 cm wide; none inside the crossing)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        out = np.where(self.on_road(x, y), GROUND_ASPHALT, GROUND_GRASS)
        half = MARKING_WIDTH / 2.0

        def lines(lat, lon):
            d = np.abs(lat)
            solid = (d < half) | (np.abs(d - (ROAD_HALF_WIDTH - 0.2)) < half)
            dashed = (np.abs(d - LANE_WIDTH) < half) & (np.mod(lon, 9.0) < 3.0)
            return (solid | dashed) & (d <= ROAD_HALF_WIDTH)

        mark = lines(y, x)
        if self.road == "intersection":
            mark = (mark & (np.abs(x) > ROAD_HALF_WIDTH)) | (lines(x, y) & (np.abs(y) > ROAD_HALF_WIDTH))
        return np.where(mark, GROUND_MARKING, out)

    def state(self, frame: int) -> SceneState:
        """All boxes and velocities at ``frame`` (see :class:`SceneState`)."""
        n = len(self.vehicles)
        boxes = np.zeros((n, 7))
        vel = np.zeros((n, 3))
        rate = np.zeros(n)
        for i, v in enumerate(self.vehicles):
            x, y, yaw, vx, vy, w = v.kinematics(frame)
            boxes[i] = [x, y, v.half_extent[2], v.half_extent[0], v.half_extent[1], v.half_extent[2], yaw]
            vel[i] = [vx, vy, 0.0]
            rate[i] = w
        ids = np.array([v.vid for v in self.vehicles], dtype=np.int64)
        kind = np.full(n, KIND_VEHICLE, dtype=np.int64)
        refl = np.array([v.reflectivity for v in self.vehicles])
        color = np.array([v.color for v in self.vehicles]).reshape(n, 3)
        if self._static_arrays is None:
            sb = np.array(
                [[s.center_xy[0], s.center_xy[1], s.half_extent[2], *s.half_extent, s.yaw] for s in self.statics]
            ).reshape(-1, 7)
            self._static_arrays = (
                sb,
                np.array([s.kind for s in self.statics], dtype=np.int64),
                np.array([s.reflectivity for s in self.statics]),
                np.array([s.color for s in self.statics]).reshape(-1, 3),
            )
        sb, sk, sr, sc = self._static_arrays
        m = sb.shape[0]
        return SceneState(
            boxes=np.concatenate([boxes, sb]),
            vel=np.concatenate([vel, np.zeros((m, 3))]),
            ids=np.concatenate([ids, -np.ones(m, dtype=np.int64)]),
            kind=np.concatenate([kind, sk]),
            refl=np.concatenate([refl, sr]),
            color=np.concatenate([color, sc]),
            yaw_rate=np.concatenate([rate, np.zeros(m)]),
        )
