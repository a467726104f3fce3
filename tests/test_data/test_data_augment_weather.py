"""lisa_weather (train-time LiDAR / camera weather, radar untouched) and radar_artefacts (Doppler noise,
dropout, ghosts, aliasing): determinism by seed, physics consistency, config errors."""
import copy

import numpy as np
import pytest

from opencood_radar.data import doppler
from opencood_radar.data.augment import build_augmentor
from opencood_radar.data.augment.radar_artefacts import alias, remeasure
from opencood_radar.errors import ConfigError

from test_data_augment import EPS, _features, _raw_scans, _sample

WEATHER = [{"NAME": "lisa_weather", "CONDITIONS": [{"condition": "clear", "p": 0.25},
                                                   {"condition": "heavy_rain", "p": 0.25},
                                                   {"condition": "fog", "p": 0.5, "visibility": 25.0}]}]
ARTEFACTS = [{"NAME": "radar_artefacts", "DOPPLER_NOISE_STD": 0.2, "DROPOUT_PROB": 0.1, "GHOST_RATE": 0.05,
              "GHOST_GEOMETRY": "double_bounce", "ALIAS_SPEED": 9.0}]


def _run(cfg, seed, sample=None):
    s = copy.deepcopy(sample if sample is not None else _sample())
    build_augmentor(cfg, context={"dynamic_eps": EPS})(s, np.random.default_rng(seed))
    return s


def _same(a, b):
    for x, y in zip(a["cavs"], b["cavs"]):
        if not (np.array_equal(x["lidar"], y["lidar"]) and np.array_equal(x["radar"], y["radar"])
                and np.array_equal(x["camera"]["imgs"], y["camera"]["imgs"])):
            return False
    return True


def test_lisa_weather_is_deterministic_by_seed_and_leaves_radar_untouched():
    base = _sample()
    a, b = _run(WEATHER, 11), _run(WEATHER, 11)
    assert _same(a, b) and a["weather"] == b["weather"]
    outs = [_run(WEATHER, s) for s in range(12)]
    assert len({o["weather"]["condition"] for o in outs}) >= 2
    assert any(not _same(outs[0], o) for o in outs[1:])
    for o in outs:
        for x, y in zip(o["cavs"], base["cavs"]):
            assert np.array_equal(x["radar"], y["radar"])          # radar never degraded (paper section 4.1)
        if o["weather"]["condition"] == "fog":
            assert all(len(x["lidar"]) < len(y["lidar"]) for x, y in zip(o["cavs"], base["cavs"]))
            cam_a, cam_b = o["cavs"][0]["camera"], base["cavs"][0]["camera"]
            assert not np.array_equal(cam_a["imgs"], cam_b["imgs"])
            # the sparse LiDAR depth of the cameras follows the degraded scan
            assert np.count_nonzero(cam_a["depth_map"]) < np.count_nonzero(cam_b["depth_map"])
        if o["weather"]["condition"] == "clear":
            assert _same(o, base)


def test_lisa_weather_draws_conditions_with_the_yaml_probabilities():
    cfg = [{"NAME": "lisa_weather", "CAMERA": False,
            "CONDITIONS": [{"condition": "clear", "p": 0.7}, {"condition": "soft_rain", "p": 0.3}]}]
    smp = _sample()
    for e in smp["cavs"]:
        e["lidar"] = e["lidar"][:50]
    n = 300
    rain = sum(_run(cfg, s, smp)["weather"]["condition"] == "soft_rain" for s in range(n))
    assert abs(rain / n - 0.3) < 4 * np.sqrt(0.3 * 0.7 / n)


@pytest.mark.parametrize("cfg,msg", [
    ([{"NAME": "lisa_weather", "CONDITIONS": [{"condition": "fog", "p": 0.6}]}], "sum to 0.6"),
    ([{"NAME": "lisa_weather", "CONDITIONS": [{"condition": "snow", "p": 1.0}]}], "condition: unknown 'snow'"),
    ([{"NAME": "lisa_weather", "CONDITIONS": [{"condition": "fog", "p": 1.0, "depth": 3}]}], "unknown key"),
    ([{"NAME": "lisa_weather", "CONDITIONS": [{"condition": "fog", "p": 1.0}], "FOG_CONVENTION": "x"}],
     "fog_convention"),
    ([{"NAME": "lisa_weather"}], "CONDITIONS"),
    ([{"NAME": "radar_artefacts", "DROPOUT_PROB": 1.5}], "DROPOUT_PROB"),
    ([{"NAME": "radar_artefacts", "GHOST_GEOMETRY": "triple"}], "GHOST_GEOMETRY"),
    ([{"NAME": "radar_artefacts", "DOPPLER_NOISE": 0.1}], "unknown key"),
])
def test_bad_entries_are_config_errors(cfg, msg):
    with pytest.raises(ConfigError, match=msg):
        build_augmentor(cfg)


def test_radar_artefacts_are_deterministic_by_seed():
    a, b, c = _run(ARTEFACTS, 5), _run(ARTEFACTS, 5), _run(ARTEFACTS, 6)
    assert _same(a, b)
    assert not all(np.array_equal(x["radar"], y["radar"]) for x, y in zip(a["cavs"], c["cavs"]))
    base = _sample()
    for x, y in zip(a["cavs"], base["cavs"]):                      # LiDAR and cameras untouched
        assert np.array_equal(x["lidar"], y["lidar"]) and np.array_equal(x["camera"]["imgs"], y["camera"]["imgs"])


def test_doppler_noise_is_measured_noise_re_derived_through_eq1_to_eq3():
    """Noise on the raw v_rel, then Eq. (1)-(4) from scratch (doppler.radar_frame_features), equals remeasure
    of the clean features: exactly for movers (line of sight known from (v_rx, v_ry)), Eq. (1) for all."""
    scans = _raw_scans(seed=21)
    rng = np.random.default_rng(0)
    noise = [rng.normal(0, 0.3, len(s["points"])) for s in scans]
    noisy = []
    for s, n in zip(scans, noise):
        p = s["points"].copy()
        p[:, 3] += n
        noisy.append(dict(s, points=p))
    f = _features(scans)
    ref = _features(noisy)
    out = remeasure(f, f[:, 3] + np.concatenate(noise), EPS)
    mover = np.abs(f[:, 4]) > 1e-3
    assert mover.sum() > 50
    np.testing.assert_allclose(out[mover], ref[mover], atol=5e-3)   # float32 line of sight: mm
    np.testing.assert_allclose(out[:, 4] - out[:, 3], f[:, 4] - f[:, 3], atol=1e-5)      # the ego term of Eq. (1)
    np.testing.assert_allclose(out[:, 3], ref[:, 3], atol=1e-5)
    np.testing.assert_allclose(out[:, 4], ref[:, 4], atol=1e-4)
    # the dynamic mask follows the noisy radial speed
    assert np.array_equal(doppler.dynamic_mask(out[:, 4], EPS), doppler.dynamic_mask(ref[:, 4], EPS))


def test_noise_std_dropout_share_aliasing_and_ghost_geometry():
    f = _features(_raw_scans(seed=30))
    smp = {"cavs": [{"radar": f.copy(), "is_ego": True}], "object_bbx_center": np.zeros((1, 7), np.float32),
           "object_bbx_mask": np.zeros(1, np.float32), "object_ids": [], "ego_pose": np.zeros(6)}
    s1 = copy.deepcopy(smp)
    build_augmentor([{"NAME": "radar_artefacts", "DOPPLER_NOISE_STD": 0.25}])(s1, np.random.default_rng(1))
    assert np.std(s1["cavs"][0]["radar"][:, 3] - f[:, 3]) == pytest.approx(0.25, rel=0.12)
    s2 = copy.deepcopy(smp)
    build_augmentor([{"NAME": "radar_artefacts", "DROPOUT_PROB": 0.2}])(s2, np.random.default_rng(2))
    kept = len(s2["cavs"][0]["radar"]) / len(f)
    assert abs(kept - 0.8) < 4 * np.sqrt(0.16 / len(f))
    v = np.array([-25.0, -9.5, -9.0, 0.0, 8.9, 9.0, 26.0])
    a = alias(v, 9.0)
    assert np.all((a >= -9.0) & (a < 9.0)) and np.allclose(np.mod(a - v, 18.0) % 18.0, 0.0, atol=1e-9)
    s3 = copy.deepcopy(smp)
    build_augmentor([{"NAME": "radar_artefacts", "ALIAS_SPEED": 4.0}])(s3, np.random.default_rng(3))
    assert np.abs(s3["cavs"][0]["radar"][:, 3]).max() <= 4.0 and np.abs(f[:, 3]).max() > 4.0
    s4 = copy.deepcopy(smp)
    build_augmentor([{"NAME": "radar_artefacts", "GHOST_RATE": 0.2}])(s4, np.random.default_rng(4))
    g = s4["cavs"][0]["radar"][len(f):]
    cur = int((f[:, 7] <= 0).sum())
    assert abs(len(g) - 0.2 * cur) < 5 * np.sqrt(0.2 * cur) and len(g) > 0
    assert np.all(g[:, 7] == 0)
    src_idx = [np.argmin(np.linalg.norm(f[:, :3] * 2 - p, axis=1)) for p in g[:, :3]]
    np.testing.assert_allclose(g[:, :3], 2 * f[src_idx, :3], atol=1e-4)          # double bounce: 2x range
    np.testing.assert_allclose(g[:, 3], 2 * f[src_idx, 3], atol=1e-4)            # and 2x the Doppler
    u = g[:, :3] / np.linalg.norm(g[:, :3], axis=1, keepdims=True)
    np.testing.assert_allclose(g[:, 4] - g[:, 3], u @ np.array([11.0, 0.4, 0.0]), atol=0.3)  # Eq. (1), true v_ego
    s5 = copy.deepcopy(smp)
    build_augmentor([{"NAME": "radar_artefacts", "GHOST_RATE": 0.2, "GHOST_GEOMETRY": "mirror",
                      "GHOST_WALL_Y": 5.0}])(s5, np.random.default_rng(4))
    gm = s5["cavs"][0]["radar"][len(f):]
    assert len(gm) > 0
    wall = (gm[:, 1][:, None] + f[f[:, 7] <= 0][:, 1][None, :]) / 2       # some source sits at 2 wall - y
    assert np.all(np.min(np.minimum(np.abs(wall - 5.0), np.abs(wall + 5.0)), axis=1) < 1e-3)


def test_flag_encoded_radar_keeps_its_flags_row_aligned():
    f = _features(_raw_scans(seed=31))
    flag = np.abs(f[:, 4]) > EPS
    smp = {"cavs": [{"radar": f.copy(), "radar_dynamic": flag.copy(), "is_ego": True}],
           "object_bbx_center": np.zeros((1, 7), np.float32), "object_bbx_mask": np.zeros(1, np.float32),
           "object_ids": [], "ego_pose": np.zeros(6)}
    build_augmentor([{"NAME": "radar_artefacts", "DOPPLER_NOISE_STD": 0.3, "DROPOUT_PROB": 0.2, "GHOST_RATE": 0.1,
                      "ALIAS_SPEED": 3.0}])(smp, np.random.default_rng(0))
    out, fl = smp["cavs"][0]["radar"], smp["cavs"][0]["radar_dynamic"]
    assert len(out) == len(fl) and len(out) != len(f)
    rows = {tuple(r): d for r, d in zip(np.round(f, 5), flag)}
    real = [tuple(r) in rows for r in np.round(out, 5)]
    assert sum(real) > 0.7 * len(f) and sum(real) < len(out)        # real rows kept unchanged, ghosts appended
    assert all(rows[tuple(r)] == d for r, d, ok in zip(np.round(out, 5), fl, real) if ok)   # speeds untouched, flags aligned
