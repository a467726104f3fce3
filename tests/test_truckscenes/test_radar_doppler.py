"""Radar on the tiny TruckScenes set: Eq. (1) with the ego velocity from the ego poses (+ yaw-rate lever arm)
brings static returns to ~0 m/s and moving returns to the target's radial speed; Eq. (2) moves history
returns of a moving car to where the car is now; time-lag channel from the sweep timestamps."""
from __future__ import annotations

import numpy as np
import pytest

DEVKIT_REASON = ("needs the optional package truckscenes-devkit (module truckscenes.truckscenes): "
                 "pip install 'opencood-radar[truckscenes]'")

pytest.importorskip("truckscenes.truckscenes", reason=DEVKIT_REASON)

from opencood_radar.registry import build_dataset  # noqa: E402
from opencood_radar.sim.truckscenes_writer import make_scene_spec  # noqa: E402



def _bev_outside_distance(p, box_lwh):
    """Distance (m) in BEV from points (N, 2+) to a box [x, y, z, l, w, h, yaw] (0 inside)."""
    c, s = np.cos(box_lwh[6]), np.sin(box_lwh[6])
    d = p[:, :2] - box_lwh[:2]
    lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return np.hypot(np.maximum(np.abs(lx) - box_lwh[3] / 2, 0), np.maximum(np.abs(ly) - box_lwh[4] / 2, 0))


def _per_sweep(ds, sample, T_ref):
    """[(features (N, 8), origin in the reference frame (3,), world points (N, 3), sweep time s)] per radar."""
    out = []
    Tinv = np.linalg.inv(T_ref)
    for ch in ds._channels(sample, "radar"):
        sd = ds.ts.get("sample_data", sample["data"][ch])
        f = ds.radar_sweep_features(sd, T_ref, 0.0)
        S, E = ds._sweep_to_ref(sd, T_ref)
        origin = (E @ S)[:3, 3]
        world = f[:, :3].astype(np.float64) @ Tinv[:3, :3].T + Tinv[:3, 3]
        out.append((f, origin, world, sd["timestamp"]))
    return out


@pytest.mark.parametrize("scene_index,ego_velocity", [(0, "backward"), (1, "backward"), (3, "backward"),
                                                      (1, "central"), (1, "chassis")])
def test_static_returns_compensate_to_zero_and_movers_to_their_radial_speed(ts_hypes, ts_db, scene_index,
                                                                            ego_velocity):
    """Scenes: straight; turning left (0.12 rad/s); turning right; ego velocity from the poses (causal backward
    twist, the default, or the offline central difference) or from ego_motion_chassis."""
    ds = build_dataset(ts_hypes("pp_lr", split_by="sample", ego_velocity=ego_velocity), train=True)
    spec = make_scene_spec(scene_index, 0)
    scene = next(s for s in ts_db.scene if s["name"] == spec.name)
    sample = ts_db.get("sample", ts_db.get("sample", scene["first_sample_token"])["next"])
    t0 = ts_db.get("sample", scene["first_sample_token"])["timestamp"]
    T_ref = ds.reference_pose(sample)
    R_ref = T_ref[:3, :3]
    n_static = n_moving = 0
    for f, origin, world, t_us in _per_sweep(ds, sample, T_ref):
        t = (t_us - t0) * 1e-6
        u = f[:, :3] - origin
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        for a in spec.actors:
            on = _bev_outside_distance(world, np.asarray(a.box(t))) < 0.02
            if not on.any():
                continue
            truth = (u[on] @ (R_ref @ a.velocity()))  # absolute radial speed of the target
            np.testing.assert_allclose(f[on, 4], truth, atol=0.05)
            if a.speed == 0:
                n_static += int(on.sum())
                assert np.abs(f[on, 4]).max() < 0.05
            else:
                n_moving += int(on.sum())
    assert n_static > 5 and n_moving > 5


def test_old_poses_name_is_the_causal_default(ts_hypes):
    with pytest.warns(DeprecationWarning, match="central"):
        ds = build_dataset(ts_hypes("pp_lr", split_by="sample", ego_velocity="poses"), train=True)
    assert ds.cfg.ego_velocity == "backward"
    assert build_dataset(ts_hypes("pp_lr", split_by="sample"), train=True).cfg.ego_velocity == "backward"


def test_lever_arm_matters_when_the_truck_turns(ts_hypes, ts_db):
    """Without the omega x r term, static returns of the turning scene keep a visible radial speed."""
    ds = build_dataset(ts_hypes("pp_lr", split_by="sample", lever_arm=False), train=True)
    spec = make_scene_spec(1, 0)
    scene = next(s for s in ts_db.scene if s["name"] == spec.name)
    sample = ts_db.get("sample", scene["first_sample_token"])
    T_ref = ds.reference_pose(sample)
    worst = 0.0
    for f, origin, world, t_us in _per_sweep(ds, sample, T_ref):
        t = (t_us - sample["timestamp"]) * 1e-6
        for a in spec.actors:
            if a.speed == 0:
                on = _bev_outside_distance(world, np.asarray(a.box(t))) < 0.02
                if on.any():
                    worst = max(worst, float(np.abs(f[on, 4]).max()))
    print("static |v_r| without lever arm: %.3f m/s" % worst)
    assert worst > 0.2


def test_history_sweeps_time_lag_and_eq2_compensation(ts_hypes, ts_db):
    """History sweeps come through the prev pointers with dt = key sweep time - sweep time; Eq. (2) moves the
    lead car's history returns onto its current position (the raw history returns lag behind)."""
    hist = 3
    ds_c = build_dataset(ts_hypes("pp_lr_a_vel_temp", split_by="sample"), train=True)
    ds_c.history_frames = hist
    ds_r = build_dataset(ts_hypes("pp_lr_a_vel_temp", split_by="sample"), train=True)
    ds_r.history_frames, ds_r.history_compensation = hist, False
    spec = make_scene_spec(0, 0)
    scene = next(s for s in ts_db.scene if s["name"] == spec.name)
    s0 = ts_db.get("sample", scene["first_sample_token"])
    sample = ts_db.get("sample", s0["next"])
    T_ref = ds_c.reference_pose(sample)
    fc, fr = ds_c.radar_features(sample, T_ref), ds_r.radar_features(sample, T_ref)
    assert fc.shape == fr.shape
    np.testing.assert_allclose(np.unique(fc[:, 7]), [0.0, 0.1, 0.2, 0.3], atol=1e-9)
    same = np.abs(fc[:, 4]) <= ds_c.dynamic_eps  # static points are never moved (Eq. 2)
    np.testing.assert_allclose(fc[same, :3], fr[same, :3], atol=1e-5)
    lead = spec.actors[0]
    t_now = (sample["timestamp"] - s0["timestamp"]) * 1e-6
    Tinv = np.linalg.inv(T_ref)
    world_r = fr[:, :3].astype(np.float64) @ Tinv[:3, :3].T + Tinv[:3, 3]
    world_c = fc[:, :3].astype(np.float64) @ Tinv[:3, :3].T + Tinv[:3, 3]
    errs_r, errs_c = [], []
    for dt in (0.1, 0.2, 0.3):
        sel = np.isclose(fr[:, 7], dt)
        was = _bev_outside_distance(world_r[sel], np.asarray(lead.box(t_now - dt))) < 0.6
        assert was.sum() > 0
        box_now = np.asarray(lead.box(t_now))
        errs_r.append(_bev_outside_distance(world_r[sel][was], box_now))
        errs_c.append(_bev_outside_distance(world_c[sel][was], box_now))
    er, ec = np.concatenate(errs_r).mean(), np.concatenate(errs_c).mean()
    print("Eq2 lead-car BEV error raw %.3f m, compensated %.3f m" % (er, ec))
    assert er > 1.0 and ec < 0.3 * er, (er, ec)


def test_first_sample_has_history_and_last_sweeps_stay_in_scene(ts_hypes, ts_db):
    ds = build_dataset(ts_hypes("pp_lr_a_vel_temp", split_by="sample"), train=True)
    ds.history_frames = 10  # more than exist before the first key frame (3 sweeps)
    s0 = ts_db.sample[0]
    f = ds.radar_features(s0, ds.reference_pose(s0))
    assert f[:, 7].max() == pytest.approx(0.3, abs=1e-9)
