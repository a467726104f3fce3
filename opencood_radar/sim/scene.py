"""Synthetic traffic scenes: roads, kinematic vehicles, parked vehicles, static clutter.

World frame: right-handed, z up, yaw counter-clockwise about +z (radians inside this module, degrees in
the YAML files). Every object is an oriented box standing on the ground plane ``z = 0``.

A :class:`Scene` is a pure function of its parameters and seed: :meth:`Scene.state` returns the boxes
and velocities at any frame index, so tests can read the ground truth (e.g. the true ego velocity of a
CAV) without touching the files.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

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
    """A generated scene. Build with :func:`make_scene`."""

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


# ------------------------------------------------------------------------------------------------
def _lane_offsets() -> np.ndarray:
    """Lateral offsets (m) of the lane centres right of the centre line (driving on the right)."""
    return -(np.arange(LANES_PER_DIRECTION) + 0.5) * LANE_WIDTH


def _road_axes(road: str) -> List[float]:
    """Headings (rad) of the travel directions present: each road carries both directions."""
    if road == "straight":
        return [0.0, np.pi]
    return [0.0, np.pi, np.pi / 2, -np.pi / 2]


def _lane_path(heading: float, lane: int, turn: float = 0.0) -> Path:
    """Path along a lane of the road with travel direction ``heading``; starts ROAD_LENGTH before the centre."""
    d = np.array([np.cos(heading), np.sin(heading)])
    right = np.array([d[1], -d[0]])
    off = -_lane_offsets()[lane]
    start = -d * ROAD_LENGTH + right * off
    if turn == 0.0:
        return Path(start=start, heading_in=heading, l_in=0.0)
    # turn at the intersection (centre at the origin): right turns tight from the outer lane,
    # left turns wide from the inner lane; both end on the lane of the same offset of the crossing road
    if turn < 0:
        radius = ROAD_HALF_WIDTH - off + TURN_RADIUS_OFFSET
        l_in = ROAD_LENGTH - off - radius
    else:
        radius = off + 5.0
        l_in = ROAD_LENGTH + off - radius
    return Path(start=start, heading_in=heading, l_in=l_in, turn=turn, radius=radius)


def _vehicle_dims(rng: np.random.Generator) -> np.ndarray:
    """Half extents (l, w, h) of a car (85 %) or a van/truck (15 %)."""
    if rng.random() < 0.85:
        return np.array([rng.uniform(1.9, 2.45), rng.uniform(0.85, 1.0), rng.uniform(0.7, 0.85)])
    return np.array([rng.uniform(2.6, 4.0), rng.uniform(1.05, 1.25), rng.uniform(1.1, 1.6)])


def _vehicle_look(rng: np.random.Generator):
    palette = np.array(
        [[0.8, 0.1, 0.1], [0.1, 0.2, 0.7], [0.9, 0.9, 0.9], [0.15, 0.15, 0.15], [0.6, 0.6, 0.65],
         [0.1, 0.5, 0.2], [0.9, 0.7, 0.1], [0.4, 0.25, 0.1]]
    )
    c = palette[rng.integers(len(palette))] * rng.uniform(0.85, 1.0)
    return np.clip(c, 0, 1), float(rng.uniform(0.35, 0.9))


MIN_HORIZON = 100  # frames over which placement is checked (see make_scene)
COLLISION_MARGIN = 0.8  # m, minimum clearance between the footprint circles of two vehicles


def _footprint_circles(v: Vehicle, frames: int):
    """Footprint of ``v`` over ``frames`` frames as three circles along its length: centres (T, 3, 2), radius."""
    hl, hw = float(v.half_extent[0]), float(v.half_extent[1])
    off = max(hl - hw, 0.0)
    k = np.array([v.kinematics(f)[:3] for f in range(frames)])  # T x (x, y, yaw)
    fwd = np.stack([np.cos(k[:, 2]), np.sin(k[:, 2])], axis=1)
    centres = k[:, None, :2] + fwd[:, None, :] * np.array([-off, 0.0, off])[None, :, None]
    return centres, float(np.hypot(hw, off / 2.0))


def _max_pairwise_distance(vehicles: Sequence[Vehicle], frames: int) -> float:
    worst = 0.0
    for f in range(frames):
        p = np.array([v.kinematics(f)[:2] for v in vehicles])
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        worst = max(worst, float(d.max()))
    return worst


def make_scene(
    rng: np.random.Generator,
    road: str = "straight",
    density: str = "sparse",
    cavs: int = 3,
    frames: int = 10,
    comm_range: float = 70.0,
) -> Scene:
    """Draw a scene: ``cavs`` CAVs kept within ``comm_range`` of each other for all ``frames``, moving
    traffic (sparse ~10, dense ~40), parked vehicles on the verge, poles, guard rails and buildings.
    """
    if road not in ROAD_TYPES:
        raise ValueError(f"road: expected one of {ROAD_TYPES}, got {road!r}")
    if density not in DENSITIES:
        raise ValueError(f"density: expected one of {sorted(DENSITIES)}, got {density!r}")
    if not 2 <= int(cavs) <= 5:
        raise ValueError(f"cavs: expected an integer in 2..5, got {cavs!r}")
    # all checks run over max(frames, MIN_HORIZON) frames, so a scene does not depend on ``frames`` up to
    # MIN_HORIZON: the first 10 frames of a 20-frame run equal a 10-frame run with the same seed
    frames = max(int(frames), MIN_HORIZON)
    n_moving = DENSITIES[density]["moving"]
    n_parked = DENSITIES[density]["parked"]
    next_id = [100]

    def new_id() -> int:
        next_id[0] += int(rng.integers(1, 9))
        return next_id[0]

    vehicles: List[Vehicle] = []
    placed_traj: List[tuple] = []  # (circle centres (T, 3, 2), radius) of every placed vehicle

    def fits(v: Vehicle, others: List[tuple]) -> bool:
        c, r = _footprint_circles(v, frames)
        for c2, r2 in others:
            d = np.linalg.norm(c[:, :, None, :] - c2[:, None, :, :], axis=-1)
            if (d < r + r2 + COLLISION_MARGIN).any():
                return False
        return True

    # --- CAVs: same travel direction (heading 0), both lanes, close speeds, within comm range -------
    cav_ids: List[int] = []
    for attempt in range(200):
        trial: List[Vehicle] = []
        trial_traj: List[tuple] = []
        base_speed = rng.uniform(7.0, 12.0)
        ok = True
        for k in range(cavs):
            lane = int(rng.integers(LANES_PER_DIRECTION))
            dims = _vehicle_dims(rng) if k else np.array([2.3, 0.95, 0.78])
            dims = np.array([min(dims[0], 2.45), min(dims[1], 1.0), min(dims[2], 0.85)])
            spread = 35.0 if attempt < 100 else 15.0
            s = ROAD_LENGTH + rng.uniform(-spread, spread)
            speed = base_speed + (rng.uniform(-1.0, 1.0) if attempt < 100 else 0.0)
            color, refl = _vehicle_look(rng)
            v = Vehicle(0, _lane_path(0.0, lane), s, speed, dims, color, refl, is_cav=True)
            if not fits(v, trial_traj):
                ok = False
                break
            trial.append(v)
            trial_traj.append(_footprint_circles(v, frames))
        if ok and _max_pairwise_distance(trial, frames) < comm_range - 5.0:
            break
    else:  # pragma: no cover - 200 draws of at most 5 cars in a 70 m window practically always succeed
        raise RuntimeError("could not place the CAVs within the communication range")
    # CAV ids: same number of digits as the others so string sorting is numeric sorting
    for v in trial:
        v.vid = new_id()
        cav_ids.append(v.vid)
    vehicles.extend(trial)
    placed_traj.extend(trial_traj)

    # --- moving traffic (rejected when its trajectory would touch another vehicle's) -------------------
    headings = _road_axes(road)
    placed = 0
    tries = 0
    while placed < n_moving and tries < n_moving * 50:
        tries += 1
        heading = headings[int(rng.integers(len(headings)))]
        lane = int(rng.integers(LANES_PER_DIRECTION))
        turn = 0.0
        if road == "intersection" and rng.random() < 0.3:
            turn = float(np.pi / 2) if lane == 0 else float(-np.pi / 2)
        dims = _vehicle_dims(rng)
        # within ~110 m of the scene centre (where the CAVs are)
        s = ROAD_LENGTH + rng.uniform(-110.0, 110.0)
        if turn != 0.0:
            s = ROAD_LENGTH + rng.uniform(-60.0, -12.0)  # approaching the intersection
        color, refl = _vehicle_look(rng)
        speed = rng.uniform(6.0, 14.0) if turn == 0.0 else rng.uniform(4.0, 7.0)
        v = Vehicle(0, _lane_path(heading, lane, turn), s, speed, dims, color, refl)
        if not fits(v, placed_traj):
            continue
        v.vid = new_id()
        vehicles.append(v)
        placed_traj.append(_footprint_circles(v, frames))
        placed += 1

    # --- parked vehicles on the verge ----------------------------------------------------------------
    parked = 0
    tries = 0
    while parked < n_parked and tries < n_parked * 50:
        tries += 1
        dims = _vehicle_dims(rng)
        side = 1.0 if rng.random() < 0.5 else -1.0
        x = rng.uniform(-100.0, 100.0)
        if road == "intersection" and abs(x) < ROAD_HALF_WIDTH + 8.0:
            x += np.sign(x if x != 0 else 1.0) * 20.0
        y = side * (ROAD_HALF_WIDTH + 1.3)
        heading = 0.0 if side < 0 else np.pi
        heading += rng.normal(0.0, 0.05)
        color, refl = _vehicle_look(rng)
        path = Path(start=np.array([x, y]), heading_in=heading, l_in=0.0)
        v = Vehicle(0, path, 0.0, 0.0, dims, color, refl, parked=True)
        if not fits(v, placed_traj):
            continue
        v.vid = new_id()
        vehicles.append(v)
        placed_traj.append(_footprint_circles(v, frames))
        parked += 1

    # --- static clutter ----------------------------------------------------------------------------------
    statics: List[StaticObject] = []
    grey = np.array([0.55, 0.55, 0.55])

    def keep_out(x, y, margin=2.0) -> bool:  # True if (x, y) would block the crossing road
        return road == "intersection" and abs(x) < ROAD_HALF_WIDTH + margin

    for side in (-1.0, 1.0):
        # poles every ~25 m
        for x in np.arange(-120.0, 121.0, 25.0) + rng.uniform(-3, 3):
            if keep_out(x, 0, 3.0):
                continue
            statics.append(StaticObject(KIND_POLE, np.array([x, side * (ROAD_HALF_WIDTH + 3.2)]), 0.0,
                                        np.array([0.15, 0.15, 3.5]), 0.6, grey))
        # guard rails (20 m segments with gaps)
        for x in np.arange(-110.0, 111.0, 24.0):
            if keep_out(x, 0, 14.0):
                continue
            statics.append(StaticObject(KIND_RAIL, np.array([x, side * (ROAD_HALF_WIDTH + 2.6)]), 0.0,
                                        np.array([10.0, 0.08, 0.4]), 0.8, np.array([0.7, 0.7, 0.72])))
        # buildings behind the verge
        x = -130.0
        while x < 130.0:
            half_l = rng.uniform(6.0, 15.0)
            cx = x + half_l
            x = cx + half_l + rng.uniform(3.0, 12.0)
            if keep_out(cx, 0, half_l + 4.0):
                continue
            half_w = rng.uniform(5.0, 10.0)
            off = ROAD_HALF_WIDTH + rng.uniform(9.0, 16.0) + half_w
            shade = rng.uniform(0.45, 0.8)
            statics.append(StaticObject(KIND_BUILDING, np.array([cx, side * off]), 0.0,
                                        np.array([half_l, half_w, rng.uniform(4.0, 12.0)]), 0.45,
                                        np.array([shade, shade * 0.92, shade * 0.85])))
    if road == "intersection":
        for side in (-1.0, 1.0):
            for y in np.arange(20.0, 121.0, 25.0):
                statics.append(StaticObject(KIND_POLE, np.array([side * (ROAD_HALF_WIDTH + 3.2), np.sign(side) * y]),
                                            0.0, np.array([0.15, 0.15, 3.5]), 0.6, grey))
    params = {"road": road, "density": density, "moving_vehicles": placed, "parked_vehicles": parked,
              "static_objects": len(statics), "comm_range": float(comm_range),
              "checked_frames": frames}
    return Scene(road=road, vehicles=vehicles, statics=statics, cav_ids=cav_ids, params=params)
