import math

import numpy as np
import pytest

from opencood_radar.weather import CONDITIONS, KEPT, LOST, MOVED, LidarParams, augment_lidar
from opencood_radar.weather import physics as ph

from weather_helpers import synthetic_scan


@pytest.fixture(scope="module")
def scan():
    return synthetic_scan(20000, seed=3)


def _ranges(p):
    return np.linalg.norm(p[:, :3].astype(np.float64), axis=1)


def test_unknown_condition_lists_known():
    with pytest.raises(ValueError) as e:
        augment_lidar(np.zeros((3, 4)), "snowstorm")
    for c in CONDITIONS:
        assert c in str(e.value)


def test_bad_options():
    p = synthetic_scan(10)
    with pytest.raises(ValueError, match="strong_advection"):
        augment_lidar(p, "fog", fog_model="pea_soup")
    with pytest.raises(ValueError, match="rain_rate"):
        augment_lidar(p, "rain")
    with pytest.raises(ValueError, match="rain_rate"):
        augment_lidar(p, "soft_rain", rain_rate=30.0)
    with pytest.raises(ValueError, match="not both"):
        augment_lidar(p, "fog", fog_model="chu_hogg", visibility=100.0)
    with pytest.raises(ValueError, match="shape"):
        augment_lidar(np.zeros((5, 3)), "fog")
    with pytest.raises(ValueError, match="NaN"):
        augment_lidar(np.full((2, 4), np.nan), "fog")
    with pytest.raises(ValueError, match="mode"):
        LidarParams(mode="first")
    with pytest.raises(ValueError, match="cone"):
        LidarParams(sampling="exact")


def test_clear_is_identity(scan):
    out, lab = augment_lidar(scan, "clear")
    assert np.array_equal(out, scan) and np.all(lab == KEPT)


@pytest.mark.parametrize("cond", ["soft_rain", "heavy_rain", "fog", "fog_rain"])
def test_seeded_labels_consistent(scan, cond):
    a, la = augment_lidar(scan, cond, seed=5)
    b, lb = augment_lidar(scan, cond, seed=5)
    c, lc = augment_lidar(scan, cond, seed=6)
    assert np.array_equal(a, b) and np.array_equal(la, lb)
    assert not np.array_equal(a, c[: len(a)]) if len(a) == len(c) else True
    assert a.dtype == np.float32 and a.shape == (int((la != LOST).sum()), 4)
    assert np.all((a[:, 3] >= 0) & (a[:, 3] <= 1))
    r_in = _ranges(scan)[la != LOST]
    r_out = _ranges(a)
    sub = la[la != LOST]
    kept = sub == KEPT
    # kept points: same direction, range noise of a few cm at most (sigma <= 0.09/sqrt(2))
    assert np.all(np.abs(r_out[kept] - r_in[kept]) < 0.5)
    dirs_in = scan[la != LOST, :3] / r_in[:, None]
    dirs_out = a[:, :3] / r_out[:, None]
    assert np.allclose(dirs_in, dirs_out, atol=1e-4)
    if "rain" in cond:
        moved = sub == MOVED
        assert moved.sum() > 0
        rc = ph.drop_critical_range(ph.D_MAX_RAIN * 1e-3, ph.detection_threshold())
        assert np.all(r_out[moved] < rc + 0.5) and np.all(r_out[moved] < r_in[moved] + 0.5)
    else:
        assert not np.any(la == MOVED)
    # intensity: kept points are attenuated, never amplified
    assert np.all(a[kept, 3] <= scan[la != LOST][kept, 3] + 1e-6)


def test_heavier_weather_loses_more(scan):
    lost = {c: float(np.mean(augment_lidar(scan, c, seed=1)[1] == LOST)) for c in
            ["soft_rain", "heavy_rain", "fog", "fog_rain"]}
    assert lost["soft_rain"] < lost["heavy_rain"] < lost["fog_rain"]
    assert lost["fog"] <= lost["fog_rain"]
    rates = [2.0, 10.0, 30.0, 60.0]
    l_r = [float(np.mean(augment_lidar(scan, "rain", rain_rate=r, seed=1)[1] == LOST)) for r in rates]
    assert np.all(np.diff(l_r) > 0)


@pytest.mark.parametrize("vis", [30.0, 60.0, 100.0, 200.0])
def test_fog_removes_most_returns_beyond_visibility(vis):
    p = synthetic_scan(20000, seed=1, r_min=1.0, r_max=3 * vis)
    _, lab = augment_lidar(p, "fog", visibility=vis)
    far = _ranges(p) > vis
    near = _ranges(p) < 0.1 * vis
    assert np.mean(lab[far] != LOST) < 0.05
    assert np.mean(lab[near] != LOST) > 0.5


def test_fog_model_equals_fog_with_its_visibility(scan):
    mor = ph.extinction_to_visibility(ph.fog_extinction("strong_advection"))
    a, la = augment_lidar(scan, "fog", fog_model="strong_advection", seed=2)
    b, lb = augment_lidar(scan, "fog", visibility=mor, seed=2)
    assert np.array_equal(la, lb) and np.allclose(a, b, atol=1e-5)


def _expected_drop_hit_probability(rate, r_beam, p=LidarParams()):
    """Independent quadrature: P(at least one drop >= P_min in the cone) = 1 - exp(-mu)."""
    alpha = ph.rain_extinction(rate)
    lam = ph.marshall_palmer_slope(rate)
    p_min = ph.detection_threshold(p.r_max)
    rho_w = ph.water_reflectivity()
    tan = math.tan(p.beam_divergence)
    r = np.linspace(1e-3, r_beam, 200001)
    d_star = r * tan * np.sqrt(p_min * r ** 2 * np.exp(2 * alpha * r) / rho_w) * 1e3        # mm
    possible = rho_w * np.exp(-2 * alpha * r) / r ** 2 >= p_min
    span = 1 - math.exp(-lam * (p.d_max_mm - p.d_min_mm))
    x = np.clip(d_star, p.d_min_mm, p.d_max_mm)
    surv = (np.exp(-lam * (x - p.d_min_mm)) - math.exp(-lam * (p.d_max_mm - p.d_min_mm))) / span
    surv = np.where(possible, surv, 0.0)
    dv = math.pi * (tan * r / 2) ** 2
    integrand = surv * dv
    mu = ph.rain_drop_density(rate) * float(np.sum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(r)))
    return 1 - math.exp(-mu)


@pytest.mark.parametrize("sampling", ["thinned", "cone"])
@pytest.mark.parametrize("rate,r_beam", [(12.0, 30.0), (40.0, 30.0), (40.0, 4.0)])
def test_monte_carlo_drop_hits_match_quadrature(rate, r_beam, sampling):
    n = 40000
    d = np.random.default_rng(0).normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = np.c_[d * r_beam, np.zeros(n)]          # black targets: only drops can return
    _, lab = augment_lidar(pts, "rain", rain_rate=rate, seed=11, params=LidarParams(sampling=sampling))
    frac = float(np.mean(lab == MOVED))
    expect = _expected_drop_hit_probability(rate, r_beam)
    sd = math.sqrt(expect * (1 - expect) / n)
    print(f"{sampling} rate {rate} R {r_beam}: MC {frac:.4f} vs quadrature {expect:.4f} (sd {sd:.4f})")
    assert abs(frac - expect) < 5 * sd + 1e-3
    assert expect > 0.02


def test_last_return_mode_moves_only_undetected_targets(scan):
    p = LidarParams(mode="last")
    out, lab = augment_lidar(scan, "heavy_rain", seed=4, params=p)
    r = _ranges(scan)
    alpha = ph.rain_extinction(40.0)
    p0 = ph.received_power(np.clip(scan[:, 3], 0, 1), r, alpha)
    p_min = ph.detection_threshold()
    assert np.all(p0[lab == MOVED] < p_min)
    assert np.all(lab[p0 >= p_min] == KEPT)
    _, lab_s = augment_lidar(scan, "heavy_rain", seed=4)
    assert (lab_s == MOVED).sum() > (lab == MOVED).sum()


@pytest.mark.parametrize("sampling", ["thinned", "cone"])
def test_truncated_cone_matches_full_cone_point_by_point_reference(sampling):
    """The vectorised Monte Carlo (drops only up to r_crit) has the statistics of LISA-style full-cone sampling."""
    from opencood_radar.bench.weather_reference import rain_point_by_point
    rng = np.random.default_rng(8)
    n = 3000
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = np.c_[d * rng.uniform(3, 60, n)[:, None], rng.uniform(0.0, 0.05, n)]
    ref, _ = rain_point_by_point(pts, 40.0, np.random.default_rng(1))
    fractions = []
    for s in range(4):   # average the vectorised version over seeds to shrink its noise
        _, lab = augment_lidar(pts, "heavy_rain", seed=s, params=LidarParams(sampling=sampling))
        fractions.append([np.mean(lab == k) for k in (KEPT, MOVED, LOST)])
    vec = np.mean(fractions, axis=0)
    refc = np.array([np.mean(ref == k) for k in (KEPT, MOVED, LOST)])
    sd = np.sqrt(refc * (1 - refc) / n * 1.25)
    print("kept/moved/lost vectorised", vec.round(4), "reference", refc.round(4))
    assert refc[MOVED] > 0.05
    assert np.all(np.abs(vec - refc) < 4 * sd + 2e-3)


def test_thinned_and_cone_sampling_give_same_drop_returns():
    n = 40000
    d = np.random.default_rng(2).normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = np.c_[d * 30.0, np.zeros(n)]
    stats = {}
    for sampling in ("thinned", "cone"):
        out, lab = augment_lidar(pts, "heavy_rain", seed=5, params=LidarParams(sampling=sampling))
        r = _ranges(out)
        stats[sampling] = (np.quantile(r, [0.25, 0.5, 0.75]), float(np.mean(out[:, 3])), len(r))
    (qa, ia, na), (qb, ib, nb) = stats["thinned"], stats["cone"]
    print("moved-drop range quartiles thinned", qa.round(2), "cone", qb.round(2), "mean intensity", ia, ib)
    assert np.allclose(qa, qb, rtol=0.06) and ia == pytest.approx(ib, rel=0.1)
