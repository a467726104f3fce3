"""Drawing a scene (:func:`make_scene`): CAVs, moving and parked traffic placed without collisions, and the
static structure of the street and the town around it (poles, guard rails, trees, buildings).

Every draw comes from the one generator passed in, in a fixed order (CAVs, traffic, parked, street clutter,
far structure), so a scene is a pure function of its seed and parameters.
"""
from __future__ import annotations

from typing import List, Sequence

import numpy as np

from opencood_radar.sim.scene import (
    DENSITIES, KIND_BUILDING, KIND_POLE, KIND_RAIL, LANE_WIDTH, LANES_PER_DIRECTION, ROAD_HALF_WIDTH, ROAD_LENGTH,
    ROAD_TYPES, TURN_RADIUS_OFFSET, Path, Scene, StaticObject, Vehicle,
)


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


class _Placer:
    """Places vehicles of one scene: ids, and the rejection test against every trajectory placed so far."""

    def __init__(self, rng: np.random.Generator, frames: int):
        self.rng, self.frames = rng, frames
        self.next_id = 100
        self.vehicles: List[Vehicle] = []
        self.traj: List[tuple] = []  # (circle centres (T, 3, 2), radius) of every placed vehicle

    def new_id(self) -> int:
        self.next_id += int(self.rng.integers(1, 9))
        return self.next_id

    def fits(self, v: Vehicle, others: List[tuple]) -> bool:
        c, r = _footprint_circles(v, self.frames)
        for c2, r2 in others:
            d = np.linalg.norm(c[:, :, None, :] - c2[:, None, :, :], axis=-1)
            if (d < r + r2 + COLLISION_MARGIN).any():
                return False
        return True

    def add(self, v: Vehicle) -> None:
        v.vid = self.new_id()
        self.vehicles.append(v)
        self.traj.append(_footprint_circles(v, self.frames))


def _place_cavs(pl: _Placer, cavs: int, comm_range: float) -> List[int]:
    """CAVs: same travel direction (heading 0), both lanes, close speeds, all within ``comm_range - 5`` m of
    each other over every frame. Returns their ids."""
    rng = pl.rng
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
            if not pl.fits(v, trial_traj):
                ok = False
                break
            trial.append(v)
            trial_traj.append(_footprint_circles(v, pl.frames))
        if ok and _max_pairwise_distance(trial, pl.frames) < comm_range - 5.0:
            break
    else:  # pragma: no cover - 200 draws of at most 5 cars in a 70 m window practically always succeed
        raise RuntimeError("could not place the CAVs within the communication range")
    # CAV ids: same number of digits as the others so string sorting is numeric sorting
    for v in trial:
        v.vid = pl.new_id()
    pl.vehicles.extend(trial)
    pl.traj.extend(trial_traj)
    return [v.vid for v in trial]


def _place_traffic(pl: _Placer, road: str, n_moving: int) -> int:
    """Moving traffic within ~110 m of the scene centre (rejected when its trajectory would touch another
    vehicle's); at an intersection 30 % turn. Returns how many were placed."""
    rng = pl.rng
    headings = _road_axes(road)
    placed = tries = 0
    while placed < n_moving and tries < n_moving * 50:
        tries += 1
        heading = headings[int(rng.integers(len(headings)))]
        lane = int(rng.integers(LANES_PER_DIRECTION))
        turn = 0.0
        if road == "intersection" and rng.random() < 0.3:
            turn = float(np.pi / 2) if lane == 0 else float(-np.pi / 2)
        dims = _vehicle_dims(rng)
        s = ROAD_LENGTH + rng.uniform(-110.0, 110.0)
        if turn != 0.0:
            s = ROAD_LENGTH + rng.uniform(-60.0, -12.0)  # approaching the intersection
        color, refl = _vehicle_look(rng)
        speed = rng.uniform(6.0, 14.0) if turn == 0.0 else rng.uniform(4.0, 7.0)
        v = Vehicle(0, _lane_path(heading, lane, turn), s, speed, dims, color, refl)
        if pl.fits(v, pl.traj):
            pl.add(v)
            placed += 1
    return placed


def _place_parked(pl: _Placer, road: str, n_parked: int) -> int:
    """Parked vehicles on the verge (not inside the crossing). Returns how many were placed."""
    rng = pl.rng
    parked = tries = 0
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
        if pl.fits(v, pl.traj):
            pl.add(v)
            parked += 1
    return parked


GREY = np.array([0.55, 0.55, 0.55])
POLE_HALF = np.array([0.15, 0.15, 3.5])


def _building(rng: np.random.Generator, cx: float, cy: float, half_l: float, half_w: float, height) -> StaticObject:
    shade = rng.uniform(0.45, 0.8)
    return StaticObject(KIND_BUILDING, np.array([cx, cy]), 0.0, np.array([half_l, half_w, rng.uniform(*height)]),
                        0.45, np.array([shade, shade * 0.92, shade * 0.85]))


def _building_row(rng, side: float, x0: float, x1: float, offset, height, keep_out, gap=(3.0, 12.0)):
    """Buildings along the road between x0 and x1 on ``side``, their near face ``offset`` (m, drawn) beyond the
    road edge; ``keep_out(cx, half_l)`` skips those that would block the crossing road."""
    out = []
    x = x0
    while x < x1:
        half_l = rng.uniform(6.0, 15.0)
        cx = x + half_l
        x = cx + half_l + rng.uniform(*gap)
        if keep_out(cx, half_l):
            continue
        half_w = rng.uniform(5.0, 10.0)
        out.append(_building(rng, cx, side * (ROAD_HALF_WIDTH + rng.uniform(*offset) + half_w), half_l, half_w,
                             height))
    return out


def _street_clutter(rng: np.random.Generator, road: str) -> List[StaticObject]:
    """Poles every ~25 m, guard-rail segments and a row of buildings behind each verge (x within +-130 m)."""
    statics: List[StaticObject] = []

    def keep_out(x, margin=2.0) -> bool:  # True if x would block the crossing road
        return road == "intersection" and abs(x) < ROAD_HALF_WIDTH + margin

    for side in (-1.0, 1.0):
        for x in np.arange(-120.0, 121.0, 25.0) + rng.uniform(-3, 3):
            if not keep_out(x, 3.0):
                statics.append(StaticObject(KIND_POLE, np.array([x, side * (ROAD_HALF_WIDTH + 3.2)]), 0.0,
                                            POLE_HALF.copy(), 0.6, GREY))
        for x in np.arange(-110.0, 111.0, 24.0):
            if not keep_out(x, 14.0):
                statics.append(StaticObject(KIND_RAIL, np.array([x, side * (ROAD_HALF_WIDTH + 2.6)]), 0.0,
                                            np.array([10.0, 0.08, 0.4]), 0.8, np.array([0.7, 0.7, 0.72])))
        statics += _building_row(rng, side, -130.0, 130.0, (9.0, 16.0), (4.0, 12.0),
                                 lambda cx, hl: keep_out(cx, hl + 4.0))
    if road == "intersection":
        for side in (-1.0, 1.0):
            for y in np.arange(20.0, 121.0, 25.0):
                statics.append(StaticObject(KIND_POLE, np.array([side * (ROAD_HALF_WIDTH + 3.2), np.sign(side) * y]),
                                            0.0, POLE_HALF.copy(), 0.6, GREY))
    return statics


def _far_structure(rng: np.random.Generator, road: str) -> List[StaticObject]:
    """The town beyond the street (what CARLA's towns put in a radar's far field): the building rows continued
    to +-230 m, a second, taller row behind them, buildings along the crossing road of an intersection and
    trees / lamp posts (poles) every ~12 m along the far verge."""
    out: List[StaticObject] = []
    for side in (-1.0, 1.0):
        near = lambda cx, hl: road == "intersection" and abs(cx) < ROAD_HALF_WIDTH + hl + 4.0  # noqa: E731
        out += _building_row(rng, side, -235.0, -130.0, (9.0, 16.0), (4.0, 12.0), near)
        out += _building_row(rng, side, 130.0, 235.0, (9.0, 16.0), (4.0, 12.0), near)
        out += _building_row(rng, side, -235.0, 235.0, (40.0, 60.0), (8.0, 25.0), near, gap=(2.0, 8.0))
        for x in np.arange(-230.0, 231.0, 12.0) + rng.uniform(-2, 2):
            if abs(x) > 125.0 or abs(x) % 25.0 > 6.0:
                out.append(StaticObject(KIND_POLE, np.array([x, side * (ROAD_HALF_WIDTH + 5.5)]), 0.0,
                                        np.array([0.35, 0.35, 4.0]), 0.5, np.array([0.3, 0.45, 0.25])))
    if road == "intersection":  # the crossing road: buildings along x = const, away from the main road
        for side in (-1.0, 1.0):
            for b in _building_row(rng, side, -235.0, 235.0, (9.0, 16.0), (4.0, 12.0),
                                   lambda cy, hl: abs(cy) < ROAD_HALF_WIDTH + hl + 8.0):
                b.center_xy = b.center_xy[::-1].copy()
                b.yaw = float(np.pi / 2)
                out.append(b)
    return out


def make_scene(
    rng: np.random.Generator,
    road: str = "straight",
    density: str = "sparse",
    cavs: int = 3,
    frames: int = 10,
    comm_range: float = 70.0,
) -> Scene:
    """Draw a scene: ``cavs`` CAVs kept within ``comm_range`` of each other for all ``frames``, moving
    traffic (sparse ~10, dense ~40), parked vehicles on the verge, poles, guard rails, buildings and the
    far structure of :func:`_far_structure`.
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
    pl = _Placer(rng, frames)
    cav_ids = _place_cavs(pl, cavs, comm_range)
    placed = _place_traffic(pl, road, DENSITIES[density]["moving"])
    parked = _place_parked(pl, road, DENSITIES[density]["parked"])
    statics = _street_clutter(rng, road) + _far_structure(rng, road)
    params = {"road": road, "density": density, "moving_vehicles": placed, "parked_vehicles": parked,
              "static_objects": len(statics), "comm_range": float(comm_range),
              "checked_frames": frames}
    return Scene(road=road, vehicles=pl.vehicles, statics=statics, cav_ids=cav_ids, params=params)
