import math

import numpy as np
import pytest

from opencood_radar.weather import augment_camera
from opencood_radar.weather.camera import GAMMA, koschmieder, rain_streaks, transmission


def _lin(img):
    return (img.astype(np.float64) / 255.0) ** GAMMA


def test_koschmieder_law_and_sky():
    j = np.full((2, 2, 3), 0.2)
    t = transmission(np.array([[0.0, 10.0], [100.0, np.inf]]), 0.01)
    assert t[0, 0] == 0.0 and t[1, 1] == 0.0                       # sky / no hit: pure airlight
    assert t[0, 1] == pytest.approx(math.exp(-0.1))
    out = koschmieder(j, t, 0.8)
    assert out[0, 0, 0] == pytest.approx(0.8)
    assert out[0, 1, 0] == pytest.approx(0.2 * math.exp(-0.1) + 0.8 * (1 - math.exp(-0.1)))


def test_fog_contrast_at_visibility_is_five_percent():
    vis = 150.0
    img = np.zeros((4, 8, 3), np.uint8)
    img[:, 4:] = 255
    out = augment_camera(img, "fog", depth=np.full((4, 8), vis), visibility=vis, airlight=0.5)
    lo, hi = _lin(out[0, 0]).mean(), _lin(out[0, 7]).mean()
    assert (hi - lo) / (1.0 - 0.0) == pytest.approx(0.05, abs=0.01)    # Koschmieder: contrast t = 1/20 at MOR


def test_fog_needs_depth_and_checks_shape():
    img = np.zeros((4, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="depth"):
        augment_camera(img, "fog")
    with pytest.raises(ValueError, match="depth: expected shape"):
        augment_camera(img, "fog", depth=np.ones((3, 8)))
    with pytest.raises(ValueError, match="image"):
        augment_camera(np.zeros((4, 8)), "fog", depth=1.0)
    with pytest.raises(ValueError, match="known"):
        augment_camera(img, "hail", depth=1.0)


def test_clear_unchanged_rain_seeded_and_grows_with_rate():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 120, (60, 80, 3), dtype=np.uint8)
    d = np.full((60, 80), 40.0)
    assert np.array_equal(augment_camera(img, "clear"), img)
    a = augment_camera(img, "soft_rain", depth=d, seed=3)
    b = augment_camera(img, "soft_rain", depth=d, seed=3)
    c = augment_camera(img, "soft_rain", depth=d, seed=4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    s_soft = (rain_streaks((60, 80), 12.0, np.random.default_rng(1)) > 0).sum()
    s_heavy = (rain_streaks((60, 80), 40.0, np.random.default_rng(1)) > 0).sum()
    assert s_heavy > 2 * s_soft > 0
    # contrast loss: heavy rain reduces the image's standard deviation more than soft rain
    h = augment_camera(img, "heavy_rain", depth=d, seed=3)
    assert _lin(h).std() < _lin(a).std() < _lin(img).std() * 1.05


def test_fog_rain_is_fog_then_rain():
    from opencood_radar.weather import physics as ph
    from opencood_radar.weather.camera import fog_image, rain_image
    img = np.random.default_rng(0).integers(0, 256, (30, 40, 3), dtype=np.uint8)
    d = np.full((30, 40), 80.0)
    fr = augment_camera(img, "fog_rain", depth=d, seed=2)
    f = fog_image(img, d, ph.fog_extinction("moderate_advection"))
    ref = rain_image(f, 40.0, ph.rain_extinction(40.0), np.random.default_rng(2), depth=d)
    assert np.array_equal(fr, ref) and not np.array_equal(fr, f)
