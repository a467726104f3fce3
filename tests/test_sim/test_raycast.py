"""Ray caster: analytic cases and equality with a brute-force slab test (the culling is conservative)."""
from __future__ import annotations

import numpy as np
import pytest

from opencood_radar.sim.raycast import GROUND, MISS, cast_grid, spherical_grid


def _brute(origin, dirs, boxes, max_range):
    rays = dirs.reshape(-1, 3)
    t_best = np.full(rays.shape[0], np.inf)
    idx = np.full(rays.shape[0], MISS)
    with np.errstate(divide="ignore"):
        tg = np.where(rays[:, 2] < -1e-9, -origin[2] / rays[:, 2], np.inf)
    g = tg <= max_range
    t_best[g], idx[g] = tg[g], GROUND
    for m, (cx, cy, cz, hl, hw, hh, yaw) in enumerate(boxes):
        c, s = np.cos(yaw), np.sin(yaw)
        o = origin - [cx, cy, cz]
        ol = np.array([c * o[0] + s * o[1], -s * o[0] + c * o[1], o[2]])
        dl = np.stack([c * rays[:, 0] + s * rays[:, 1], -s * rays[:, 0] + c * rays[:, 1], rays[:, 2]], 1)
        dl = np.where(np.abs(dl) < 1e-12, 1e-12, dl)
        h = np.array([hl, hw, hh])
        t1, t2 = (-h - ol) / dl, (h - ol) / dl
        tn, tf = np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)
        hit = (tn <= tf) & (tn > 1e-3) & (tn < t_best) & (tn <= max_range)
        t_best[hit], idx[hit] = tn[hit], m
    return t_best.reshape(dirs.shape[:2]), idx.reshape(dirs.shape[:2])


def test_analytic_box_and_ground():
    dirs, col_az = spherical_grid(np.array([-1.0, 0.0, 1.0]), np.array([-10.0, 0.0]), yaw=0.0)
    boxes = np.array([[10.0, 0.0, 1.0, 2.0, 1.0, 1.0, 0.0]])  # front face at x = 8, z in [0, 2]
    h = cast_grid(np.array([0.0, 0.0, 1.0]), dirs, col_az, boxes, 100.0)
    assert h.index[1, 1] == 0 and h.t[1, 1] == pytest.approx(8.0) and h.cos_incidence[1, 1] == pytest.approx(1.0)
    # the -10 deg ray hits the ground at 1 / sin(10 deg) = 5.76 m, before the box
    assert h.index[0, 1] == GROUND and h.t[0, 1] == pytest.approx(1.0 / np.sin(np.radians(10.0)))
    h2 = cast_grid(np.array([0.0, 0.0, 1.0]), dirs, col_az, boxes, 7.0)  # box beyond max range
    assert h2.index[1, 1] == MISS and np.isinf(h2.t[1, 1])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_culling_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = 25
    boxes = np.stack([rng.uniform(-40, 40, n), rng.uniform(-40, 40, n), np.zeros(n), rng.uniform(0.2, 8, n),
                      rng.uniform(0.1, 4, n), rng.uniform(0.3, 6, n), rng.uniform(-np.pi, np.pi, n)], 1)
    boxes[:, 2] = boxes[:, 5]  # standing on the ground
    boxes[0] = [1.0, 0.5, 0.4, 2.0, 1.0, 0.4, 0.3]  # a low box under the sensor's footprint
    origin = np.array([0.0, 0.0, 1.9])
    for az, el, yaw in ((np.arange(-180, 180, 1.0), np.linspace(-25, 10, 16), 0.7),
                        (np.arange(-60, 60.1, 1.0), np.arange(-15, 15.1, 1.5), -2.0)):
        dirs, col_az = spherical_grid(az, el, yaw)
        h = cast_grid(origin, dirs, col_az, boxes, 60.0)
        t_ref, idx_ref = _brute(origin, dirs, boxes, 60.0)
        np.testing.assert_array_equal(h.index, idx_ref)
        np.testing.assert_allclose(h.t, t_ref)
        assert (idx_ref >= 0).sum() > 20 and (idx_ref == GROUND).sum() > 20
    # a level pinhole camera grid (rows are not of constant elevation)
    W, H, f = 48, 32, 20.0
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    body = np.stack([np.ones_like(u), -(u - W / 2) / f, -(v - H / 2) / f], -1)
    body /= np.linalg.norm(body, axis=-1, keepdims=True)
    yaw = 2.5
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    dirs = body @ R.T
    col_az = np.arctan2(dirs[0, :, 1], dirs[0, :, 0])
    h = cast_grid(origin, dirs, col_az, boxes, 60.0)
    t_ref, idx_ref = _brute(origin, dirs, boxes, 60.0)
    np.testing.assert_array_equal(h.index, idx_ref)
    np.testing.assert_allclose(h.t, t_ref)
    assert (idx_ref >= 0).sum() > 50


@pytest.mark.parametrize("yaw", [0.0, 1.5, np.pi, -3.0])
def test_cast_rays_equals_unculled_cast_grid(yaw):
    """Random rays (a CARLA radar's): the azimuth-sorted, per-box culled batch gives what the grid caster
    gives with no culling (one row of unsorted columns: the azimuth tolerance covers everything), also across
    the +-pi seam."""
    from opencood_radar.sim.raycast import cast_rays
    from opencood_radar.sim.writer import build_scene

    st = build_scene(0, "train", 0, 2, 2, "dense", road="intersection").state(1)
    rng = np.random.default_rng(1)
    o = np.array([st.boxes[0, 0], st.boxes[0, 1], 1.9])
    az = yaw + rng.uniform(-1.2, 1.2, 2000)
    el = rng.uniform(-0.5, 0.5, 2000)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    skip = np.zeros(len(st.boxes), bool)
    skip[0] = True
    a = cast_rays(o, d, st.boxes, 250.0, skip=skip)
    b = cast_grid(o, d[None], np.arctan2(d[:, 1], d[:, 0]), st.boxes, 250.0, skip=skip)
    assert np.array_equal(a.index, b.index[0]) and (a.index >= 0).sum() > 100
    assert np.allclose(a.t, b.t[0]) and np.allclose(a.cos_incidence, b.cos_incidence[0])
