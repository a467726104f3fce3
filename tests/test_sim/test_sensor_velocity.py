"""Each simulated radar moves with its own velocity v + w x r (the lever arm of its mount), like the dataset
compensates it."""
from __future__ import annotations

import numpy as np

from opencood_radar.sim.scene import SceneState
from opencood_radar.sim.sensors import RADAR_MOUNTS, mount_pose
from opencood_radar.sim.writer import sensor_velocity_world, vehicle_pose


def _state(x, y, yaw, v, w):
    return SceneState(boxes=np.array([[x, y, 0.8, 2.2, 0.9, 0.8, yaw]]), vel=np.array([[v[0], v[1], 0.0]]),
                      ids=np.array([7]), kind=np.array([0]), refl=np.array([0.5]), color=np.zeros((1, 3)),
                      yaw_rate=np.array([w]))


def test_mount_velocity_equals_finite_difference_of_its_position():
    v, w, yaw, dt = np.array([8.0, 1.5]), 0.6, 0.3, 1e-4
    s0 = _state(10.0, -4.0, yaw, v, w)
    s1 = _state(10.0 + v[0] * dt, -4.0 + v[1] * dt, yaw + w * dt, v, w)
    for mount in RADAR_MOUNTS:
        p0 = np.array(mount_pose(vehicle_pose(s0, 0), mount)[:2])
        p1 = np.array(mount_pose(vehicle_pose(s1, 0), mount)[:2])
        fd = (p1 - p0) / dt
        got = sensor_velocity_world(s0, 0, mount_pose(vehicle_pose(s0, 0), mount))[:2]
        assert np.allclose(got, fd, atol=2e-3), (mount, got, fd)
        lever = np.hypot(mount[0], mount[1]) * w
        if lever > 0.3:  # the lever arm matters: the centre velocity alone is off by about w |r|
            assert np.linalg.norm(v - fd) > 0.5 * lever


def test_no_yaw_rate_means_centre_velocity():
    s = _state(0.0, 0.0, 1.0, np.array([5.0, 0.0]), 0.0)
    for mount in RADAR_MOUNTS:
        assert np.allclose(sensor_velocity_world(s, 0, mount_pose(vehicle_pose(s, 0), mount)), [5.0, 0.0, 0.0])
