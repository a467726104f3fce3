"""The six 4D radars of the synthetic OPV2V-R generator, in two profiles (``radar_profile``):

* ``carla`` (default): CARLA's ``sensor.other.radar`` as CARLA 0.9.x implements it (``ARadar::SendLineTraces``
  in ``Unreal/CarlaUE4/Plugins/Carla/Source/Carla/Sensor/Radar.cpp``): every frame it casts
  ``points_per_second / frame_rate`` rays at random inside the field of view (end point
  ``Range * [1, tan(hfov/2) r cos(a), tan(vfov/2) r sin(a)]`` with ``r`` and ``a`` uniform, so the rays crowd
  towards the boresight), every ray that hits something is a detection (no radar cross-section, no detection
  probability, no multipath, no noise) and its velocity is the relative radial velocity
  ``(v_target - v_sensor) . u`` of the actor hit (its linear velocity; 0 for static things and the ground).
  The parameters are :class:`CarlaRadarParams` (CARLA's blueprint attributes; where each value comes from is
  written beside it). The benchmarks the paper uses (OPV2V-R, Adver-City-R, V2X-R) were recorded with it.
* ``realistic``: a real 4D radar's look (:class:`RadarParams`): a fixed internal scan, a detection probability
  by object kind, incidence and range, multipath ghosts, measurement noise in range / angles / Doppler;
  calibrated against View-of-Delft's front radar.

Both return the same dict (:func:`simulate_radar`, :func:`simulate_radar_carla`; :func:`simulate_radar_profile`
picks by the parameter type). Anchors and measured figures: docs/simulator.md.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Union

import numpy as np

from opencood_radar.sim.raycast import cast_grid, cast_rays, spherical_grid
from opencood_radar.sim.scene import SceneState
from opencood_radar.sim.sensors import RADAR_MOUNTS, mount_pose
from opencood_radar.utils.transforms import x_to_world

# ------------------------------------------------------------------------------------------------ realistic profile
@dataclass
class RadarParams:
    """The ``realistic`` profile (module docstring; equation in :func:`simulate_radar`)."""

    fov_azimuth_deg: float = 60.0  # +-
    fov_elevation_deg: float = 15.0  # +-
    scan_azimuth_step_deg: float = 1.0  # internal ray grid (before detection / noise)
    scan_elevation_step_deg: float = 1.5
    max_range: float = 150.0  # m
    range_50: float = 140.0  # m, range where the detection probability has halved (was 110 before VoD calibration)
    near_range: float = 12.0  # m, see simulate_radar
    p_detect: Dict[str, float] = field(default_factory=lambda: {
        "vehicle": 0.6, "pole": 0.6, "rail": 0.3, "building": 0.25, "ground": 0.02})  # VoD-calibrated (docs)
    range_noise: float = 0.25  # m
    azimuth_noise_deg: float = 1.0
    elevation_noise_deg: float = 2.0
    velocity_noise: float = 0.1  # m/s
    ghosts_mean: float = 3.0  # Poisson mean of multipath ghosts per sensor and frame


def _kind_name(kind: np.ndarray) -> np.ndarray:
    names = np.array(["vehicle", "pole", "rail", "building"])
    return names[kind]


def doppler_relative(v_target: np.ndarray, v_sensor: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Measured relative radial velocity v_rel = (v_target - v_sensor) . u (m/s, positive = receding),
    u = unit vector from the radar origin to the (true) point; the quantity a 4D radar reports, which
    the paper's Eq. (1) compensates with the ego velocity. (N, 3), (3,), (N, 3) -> (N,)."""
    return np.einsum("ij,ij->i", np.asarray(v_target) - np.asarray(v_sensor)[None], u)


def point_velocity(state: SceneState, idx: np.ndarray, points_w: np.ndarray) -> np.ndarray:
    """World velocity (N, 3) of surface points ``points_w`` (N, 3) of boxes ``idx`` (N,) (rigid body:
    v_centre + yaw_rate z x (p - centre)); 0 for the ground and static objects (idx < 0 or static boxes)."""
    k = np.maximum(idx, 0)
    v = state.vel[k].copy()
    w = state.yaw_rate[k]
    rel = points_w - state.boxes[k, :3]
    v[:, 0] -= w * rel[:, 1]
    v[:, 1] += w * rel[:, 0]
    v[idx < 0] = 0.0
    return v


def simulate_radar(state: SceneState, radar_pose, sensor_velocity, lidar_pose, rng: np.random.Generator,
                   params: RadarParams, skip=None):
    """One 4D radar. Returns a dict:
    ``points`` (N, 4) float32 [x, y, z, v_rel] in the LiDAR frame (measured, noisy);
    ``label`` (N,) int: box index into ``state`` (>= 0), GROUND (-2) or -3 for a ghost;
    ``true_world`` (N, 3) the true scattering points (world; ghosts: the ghost position without noise);
    ``u_true`` (N, 3) unit vectors radar -> true point (world) used for the Doppler.
    """
    Tr = x_to_world(radar_pose)
    Tl = x_to_world(lidar_pose)
    origin = Tr[:3, 3]
    fa, fe = params.fov_azimuth_deg, params.fov_elevation_deg
    az = np.arange(-fa, fa + 1e-9, params.scan_azimuth_step_deg)
    el = np.arange(-fe, fe + 1e-9, params.scan_elevation_step_deg)
    dirs, col_az = spherical_grid(az, el, np.radians(radar_pose[4]))
    hits = cast_grid(origin, dirs, col_az, state.boxes, params.max_range, skip=skip)
    ok = np.isfinite(hits.t)
    idx = hits.index[ok]
    t = hits.t[ok]
    d = dirs[ok]
    cosi = hits.cos_incidence[ok]
    pk = params.p_detect
    p0 = np.full(idx.shape, pk["ground"])
    is_box = idx >= 0
    kinds = _kind_name(state.kind[np.maximum(idx, 0)])
    for name in ("vehicle", "pole", "rail", "building"):
        p0[is_box & (kinds == name)] = pk[name]
    p0 = p0 * np.where(is_box, 0.4 + 0.6 * cosi, 1.0)
    # an object's number of scattering centres does not grow with its solid angle: below near_range the
    # per-ray probability falls with (t / near_range)^2 so a close car gives tens of returns, not hundreds
    p0 = p0 * np.where(is_box, np.minimum(1.0, (t / params.near_range) ** 2), 1.0)
    p = p0 / (1.0 + (t / params.range_50) ** 4)
    keep = rng.random(p.shape) < p
    idx, t, d = idx[keep], t[keep], d[keep]
    true_w = origin[None] + d * t[:, None]
    v_t = point_velocity(state, idx, true_w)
    u = d
    label = idx.copy()
    # multipath ghosts: a real return mirrored to a longer range, keeping its Doppler
    n_ghost = int(rng.poisson(params.ghosts_mean)) if t.size else 0
    if n_ghost:
        src = rng.integers(0, t.size, n_ghost)
        gr = np.minimum(t[src] * rng.uniform(1.3, 2.0, n_ghost), params.max_range)
        g_w = origin[None] + d[src] * gr[:, None]
        true_w = np.concatenate([true_w, g_w])
        v_t = np.concatenate([v_t, v_t[src]])
        u = np.concatenate([u, d[src]])
        label = np.concatenate([label, np.full(n_ghost, -3)])
    v_rel = doppler_relative(v_t, sensor_velocity, u) + rng.normal(0.0, params.velocity_noise, label.size)
    # measurement noise in the radar's spherical coordinates
    ps = (true_w - origin) @ Tr[:3, :3]
    r = np.linalg.norm(ps, axis=1)
    a = np.arctan2(ps[:, 1], ps[:, 0]) + np.radians(rng.normal(0.0, params.azimuth_noise_deg, r.size))
    e = np.arcsin(np.clip(ps[:, 2] / np.maximum(r, 1e-9), -1, 1)) + np.radians(
        rng.normal(0.0, params.elevation_noise_deg, r.size))
    r = np.maximum(r + rng.normal(0.0, params.range_noise, r.size), 0.1)
    ps_n = np.stack([r * np.cos(e) * np.cos(a), r * np.cos(e) * np.sin(a), r * np.sin(e)], axis=1)
    pw = ps_n @ Tr[:3, :3].T + origin
    pl = (pw - Tl[:3, 3]) @ Tl[:3, :3]
    pts = np.concatenate([pl, v_rel[:, None]], axis=1).astype(np.float32)
    return {"points": pts, "label": label, "true_world": true_w, "u_true": u}


# ------------------------------------------------------------------------------------------------ CARLA profile
@dataclass
class CarlaRadarParams:
    """CARLA ``sensor.other.radar`` blueprint attributes (CARLA's sensor reference gives the defaults
    ``horizontal_fov`` 30 deg, ``vertical_fov`` 30 deg, ``range`` 100 m, ``points_per_second`` 1500,
    ``sensor_tick`` 0 = every world tick). The values here are calibrated to V2X-R's CARLA front radar (five
    agents, docs/simulator.md: about 1,174 detections per frame, about +-55 deg wide, range median 24-42 m,
    p90 79-133 m, max 187-257 m) because OPV2V-R / Adver-City-R do not publish their settings:

    * ``horizontal_fov`` 110 deg: the azimuth span of V2X-R's points (+-55 deg); six of them overlap around
      the car (mounts every 60 deg), as the released six-radar sets do for 360 deg;
    * ``vertical_fov``: chosen so the ground returns give V2X-R's range distribution;
    * ``range``: V2X-R's farthest points (187-257 m) exceed CARLA's default 100 m;
    * ``mount_height``, ``mount_pitch``: not attributes of the sensor but of where it is attached (CARLA's
      transform); chosen with ``vertical_fov`` for the range distribution of the ground returns;
    * ``points_per_second`` / ``frame_rate`` rays per frame (CARLA: ``PointsPerSecond * DeltaTime`` of the
      world tick; OPV2V-style sets tick at 10 Hz): chosen for V2X-R's points per frame (only rays that hit
      something within ``range`` are detections).
    """

    horizontal_fov: float = 110.0  # deg, full width
    vertical_fov: float = 40.0  # deg, full height
    range: float = 250.0  # m
    points_per_second: float = 14000.0  # rays cast per second
    frame_rate: float = 10.0  # Hz, world ticks per second (rays per frame = points_per_second / frame_rate)
    mount_height: float = 1.9  # m above the ground (None: the bumper heights of sim.sensors.RADAR_MOUNTS)
    mount_pitch: float = 2.5  # deg, boresight above the horizon

    @property
    def rays_per_frame(self) -> int:
        return int(self.points_per_second / self.frame_rate)

    def check(self) -> "CarlaRadarParams":
        for name, lo, hi in (("horizontal_fov", 0.0, 180.0), ("vertical_fov", 0.0, 180.0)):
            v = getattr(self, name)
            if not lo < float(v) < hi:
                raise ValueError(f"radar.{name}: expected degrees in ({lo:g}, {hi:g}), got {v!r}")
        if not -45.0 < float(self.mount_pitch) < 45.0:
            raise ValueError(f"radar.mount_pitch: expected degrees in (-45, 45), got {self.mount_pitch!r}")
        if self.mount_height is not None and not 0.0 < float(self.mount_height) < 10.0:
            raise ValueError(f"radar.mount_height: expected metres in (0, 10) or None, got {self.mount_height!r}")
        for name in ("range", "points_per_second", "frame_rate"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"radar.{name}: expected a positive number, got {getattr(self, name)!r}")
        return self


def carla_ray_directions(params: CarlaRadarParams, rng: np.random.Generator):
    """Random rays of one CARLA radar frame in the sensor frame (x boresight, y left, z up): unit directions
    (N, 3) and each ray's length (N,) (m; CARLA traces from the sensor to ``Range * [1, ...]``, so a ray off
    the boresight reaches a little beyond ``range``)."""
    n = params.rays_per_frame
    radius = rng.random(n)
    angle = rng.uniform(0.0, 2.0 * np.pi, n)
    rx = np.tan(np.radians(params.horizontal_fov) / 2.0) * params.range
    ry = np.tan(np.radians(params.vertical_fov) / 2.0) * params.range
    end = np.stack([np.full(n, float(params.range)), rx * radius * np.cos(angle), ry * radius * np.sin(angle)], 1)
    length = np.linalg.norm(end, axis=1)
    return end / length[:, None], length


def simulate_radar_carla(state: SceneState, radar_pose, sensor_velocity, lidar_pose, rng: np.random.Generator,
                         params: CarlaRadarParams, skip=None):
    """One CARLA radar (module docstring): every ray hit is a detection, exact geometry, velocity
    ``(v_actor - v_sensor) . u`` (the hit actor's linear velocity, 0 for static objects and the ground).
    Returns the dict of :func:`simulate_radar` (no ghosts: labels are box indices or GROUND)."""
    Tr = x_to_world(radar_pose)
    Tl = x_to_world(lidar_pose)
    origin = Tr[:3, 3]
    d_s, length = carla_ray_directions(params, rng)
    d = d_s @ Tr[:3, :3].T
    hits = cast_rays(origin, d, state.boxes, float(length.max()), skip=skip)
    ok = np.isfinite(hits.t) & (hits.t <= length)
    idx, t, d = hits.index[ok], hits.t[ok], d[ok]
    true_w = origin[None] + d * t[:, None]
    v_t = np.where((idx >= 0)[:, None], state.vel[np.maximum(idx, 0)], 0.0)
    v_rel = doppler_relative(v_t, sensor_velocity, d)
    pl = (true_w - Tl[:3, 3]) @ Tl[:3, :3]
    pts = np.concatenate([pl, v_rel[:, None]], axis=1).astype(np.float32)
    return {"points": pts, "label": idx.copy(), "true_world": true_w, "u_true": d}


# ------------------------------------------------------------------------------------------------ profiles
#: ``radar_profile`` name -> parameter class
RADAR_PROFILES = {"carla": CarlaRadarParams, "realistic": RadarParams}
DEFAULT_RADAR_PROFILE = "carla"
AnyRadarParams = Union[CarlaRadarParams, RadarParams]


def radar_params(profile: str = DEFAULT_RADAR_PROFILE, **overrides) -> AnyRadarParams:
    """The parameters of ``profile`` ('carla' or 'realistic') with ``overrides`` (field names of its class)."""
    if profile not in RADAR_PROFILES:
        raise ValueError(f"radar_profile: expected one of {sorted(RADAR_PROFILES)}, got {profile!r}")
    cls = RADAR_PROFILES[profile]
    known = set(cls.__dataclass_fields__)
    bad = sorted(set(overrides) - known)
    if bad:
        raise ValueError(f"radar parameters {bad} unknown for radar_profile {profile!r}; known: {sorted(known)}")
    p = cls(**overrides)
    return p.check() if hasattr(p, "check") else p


def radar_mounts(params: AnyRadarParams):
    """The six radar mounts (x, y, z, yaw_deg) for ``params``: :data:`~opencood_radar.sim.sensors.RADAR_MOUNTS`
    with z replaced by the profile's ``mount_height`` when it has one."""
    h = getattr(params, "mount_height", None)
    return tuple(m if h is None else (m[0], m[1], float(h), m[3]) for m in RADAR_MOUNTS)


def radar_pose(vehicle_pose_world, mount, params: AnyRadarParams):
    """World pose [x, y, z, roll, yaw, pitch] of a radar at ``mount`` (one of :func:`radar_mounts`), pitched
    up by the profile's ``mount_pitch`` (level when it has none)."""
    pose = mount_pose(vehicle_pose_world, mount)
    pose[5] = float(getattr(params, "mount_pitch", 0.0))
    return pose


def profile_of(params: AnyRadarParams) -> str:
    """The ``radar_profile`` name of a parameter object."""
    for name, cls in RADAR_PROFILES.items():
        if isinstance(params, cls):
            return name
    raise TypeError(f"radar parameters: expected one of {[c.__name__ for c in RADAR_PROFILES.values()]}, "
                    f"got {type(params).__name__}")


def simulate_radar_profile(state: SceneState, radar_pose, sensor_velocity, lidar_pose, rng: np.random.Generator,
                           params: AnyRadarParams, skip=None):
    """:func:`simulate_radar_carla` or :func:`simulate_radar` by the type of ``params``."""
    fn = simulate_radar_carla if profile_of(params) == "carla" else simulate_radar
    return fn(state, radar_pose, sensor_velocity, lidar_pose, rng, params, skip=skip)
